"""The oracle judger (beyond the paper): per geometry, the subset of its collaborators whose
fusion the AP table predicts best.

A judger chooses, per geometry, which collaborators may transmit; C-AOL's rule is then
solved over the chosen ones (the bandwidth of those dropped goes to those kept, as for
SmartCooper). With at most ``m`` collaborators a geometry has ``2^m`` choices (``m <= 4``
in scjax's scenes: 16 subsets), few enough to try them all. The oracle tries every one,
under the same allocation rule, the same delivery reading and the same AP table as the
other schemes, and keeps the subset with the highest predicted AP@0.7 (Table II's
metric). Every judger's choice is one of the subsets (C-AOL's: all of them; SmartCooper's:
those its thresholds keep), so the oracle's AP@0.7 is at least theirs in every geometry by
construction: it bounds what any judger can gain, and ``Oracle - C-AOL`` is the headroom
of judging at all.

Subsets are numbered by the collaborators a geometry *has* (its present slots in slot
order), not by slot: subset ``s`` keeps the ``i``-th present collaborator when bit ``i``
of ``s`` is set. Subset 0 keeps nobody (the ego alone), ``2^m - 1`` everybody (C-AOL).
:func:`subset_index` maps any keep mask (a judger's) to its number, so a table of the AP
of every subset answers what any judger would get (:mod:`scjax.judger_fit`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from scjax.errors import InputError

__all__ = ["MAX_MEMBERS", "choose", "oracle", "subset_index", "subset_masks"]

#: The most collaborators a geometry may have here (2^4 = 16 subsets).
MAX_MEMBERS = 4


def _check(present: np.ndarray, members: int) -> np.ndarray:
    present = np.asarray(present, bool)
    if present.ndim != 2:
        raise InputError(f"present must be [G, K] bool, got shape {present.shape}")
    if not (isinstance(members, (int, np.integer)) and 0 <= members <= MAX_MEMBERS):
        raise InputError(f"members must be an integer in [0, {MAX_MEMBERS}], got {members!r}")
    most = int(present.sum(1).max(initial=0))
    if most > members:
        raise InputError(f"members={members}: a geometry has {most} collaborators present")
    return present


def _ranks(present: np.ndarray) -> np.ndarray:
    """``[G, K]`` the rank of each present slot among the geometry's present slots."""
    return np.maximum(np.cumsum(present, axis=1) - 1, 0)


def subset_masks(present, members: int) -> np.ndarray:
    """Keep masks of every subset, ``[2^members, G, K]`` bool.

    Args:
        present: ``[G, K]`` bool, the slots holding a collaborator.
        members: the most collaborators any geometry has (``<= MAX_MEMBERS``; a geometry
            with fewer repeats some subsets, which is harmless: the same choice twice).

    Returns:
        ``masks[s, g, k]``: slot ``k`` of geometry ``g`` is present and the bit of its rank
        is set in ``s``.
    """
    present = _check(present, members)
    s = np.arange(2**members)[:, None, None]
    return present[None] & (((s >> _ranks(present)[None]) & 1) == 1)


def subset_index(keep, present) -> np.ndarray:
    """The subset number of each geometry's keep mask, ``[G]`` int (absent slots ignored).

    ``keep``, ``present``: ``[G, K]`` bool. The inverse of :func:`subset_masks`:
    ``subset_masks(present, m)[subset_index(keep, present), g] == keep & present``.
    """
    present = np.asarray(present, bool)
    keep = np.asarray(keep, bool)
    if keep.shape != present.shape:
        raise InputError(f"keep shape {keep.shape} != present shape {present.shape}")
    bits = np.where(keep & present, 1 << _ranks(present), 0)
    return bits.sum(1).astype(np.int64)


def choose(value) -> np.ndarray:
    """``[G]`` the subset of highest value per geometry (``value``: ``[S, G]``); on ties the
    lowest number (the fewest, nearest collaborators first)."""
    value = np.asarray(value)
    if value.ndim != 2 or value.shape[0] < 1:
        raise InputError(f"value must be [S, G] with S >= 1, got shape {value.shape}")
    if np.isnan(value).any():
        raise InputError("value must not hold NaN (a subset's predicted AP)")
    return np.argmax(value, axis=0)


def oracle(evaluate: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], present,
           members: int) -> dict[str, np.ndarray]:
    """The oracle judger over one batch of geometries.

    Args:
        evaluate: ``keep [S, G, K] bool -> (ap50, ap70)``, each ``[S, G]``: the predicted AP
            of every geometry when only the kept collaborators may transmit (the caller
            allocates, delivers and reads the AP table; one call, all subsets batched).
        present: ``[G, K]`` bool. members: as :func:`subset_masks`.

    Returns:
        ``ap50``, ``ap70`` (``[G]``, the chosen subset's), ``keep`` (``[G, K]``, the chosen
        mask), ``subset`` (``[G]``), ``ap50_subsets``, ``ap70_subsets`` (``[S, G]``).
    """
    masks = subset_masks(present, members)
    ap50, ap70 = (np.asarray(a, np.float64) for a in evaluate(masks))
    if ap50.shape != masks.shape[:2] or ap70.shape != masks.shape[:2]:
        raise InputError(f"evaluate must return two [S, G] = {masks.shape[:2]} arrays, got "
                         f"{ap50.shape} and {ap70.shape}")
    best = choose(ap70)
    g = np.arange(best.size)
    return dict(ap50=ap50[best, g], ap70=ap70[best, g], keep=masks[best, g], subset=best,
                ap50_subsets=ap50, ap70_subsets=ap70)
