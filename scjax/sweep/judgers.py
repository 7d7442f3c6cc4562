"""The sweep's judgers beyond the paper's rule: the oracle (a scheme row, ``Oracle``) and
the honest fit of the rule's thresholds (``--sweep judger_fit``).

Both read the AP of every collaborator subset of a geometry (:mod:`scjax.oracle`): the
subset's collaborators are allocated with SmartCooper's rule (C-AOL's rule over the kept
ones), delivered under the setting's timing and read from the setting's AP table, exactly
as SmartCooper is with its judger's mask. The subsets are allocated and delivered one at a
time in the chunk's own shape, so every one is the same compiled program as the other
schemes' and a subset equal to SmartCooper's (or C-AOL's: all of them) gives its AP bit for
bit: the oracle's AP@0.7 is at least theirs in every geometry. Their AP is read from the
table in one call over all subsets stacked (the host join is per geometry, so stacking
changes no value, only the number of calls). The subset of every collaborator is C-AOL's
delivery, taken from the scheme comparison's own (``everyone``) where it has it.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from scjax import oracle

__all__ = ["BASE", "ORACLE", "choose_delivery", "oracle_delivery", "rows_of", "subset_runs"]

#: The scheme row of the oracle judger, and the scheme whose rule runs over its subset.
ORACLE = "Oracle"
BASE = "SmartCooper"



def subset_runs(present: np.ndarray, members: int, delivered: Callable[[np.ndarray], dict],
                nothing: Callable[[], dict], everyone: dict | None = None) -> list[dict]:
    """The deliveries of every subset of one chunk, in :func:`scjax.oracle.subset_masks`'
    order (``2^members`` of them); the arguments as :func:`oracle_delivery`, ``everyone``
    the delivery of the last subset (every collaborator) where the caller has it."""
    masks = oracle.subset_masks(present, members)
    last = len(masks) - 1
    return [everyone if i == last and everyone is not None
            else delivered(mask) if mask.any() else nothing() for i, mask in enumerate(masks)]


def rows_of(runs: list[dict], index: np.ndarray, dtypes: dict | None = None) -> dict:
    """Each geometry's row of the run ``index`` names: ``{k: [c, K]}`` with row ``g`` of
    ``runs[index[g]][k]``, in the dtype NumPy stacks the runs' arrays to (``dtypes``: the
    dtype of each key instead). Only the rows taken are copied."""
    index = np.asarray(index)
    # each run's rows as indices, found once (a boolean mask is searched again per key)
    taken = [(s, np.flatnonzero(index == s)) for s in np.unique(index).tolist()]
    out = {}
    for k in runs[0]:
        parts = [np.asarray(r[k]) for r in runs]
        a = np.empty(parts[0].shape, np.result_type(*parts) if dtypes is None else dtypes[k])
        for s, rows in taken:
            a[rows] = parts[s][rows]
        out[k] = a
    return out


def choose_delivery(present: np.ndarray, members: int, runs: list[dict], ap50, ap70) -> dict:
    """The oracle's choice over one chunk from its subsets' deliveries ``runs``
    (:func:`subset_runs`) and their AP ``ap50``, ``ap70`` (``[2^members, c]`` each): the
    dictionary of :func:`oracle_delivery`."""
    best = oracle.oracle(lambda _masks: (ap50, ap70), present, members)
    chosen = rows_of(runs, best["subset"])
    return dict(delivery=chosen, ap50=best["ap50"], ap70=best["ap70"], subset=best["subset"],
                ap70_subsets=best["ap70_subsets"])


def oracle_delivery(present: np.ndarray, members: int,
                    delivered: Callable[[np.ndarray], dict],
                    predict: Callable[[list[dict]], tuple[np.ndarray, np.ndarray]],
                    nothing: Callable[[], dict],
                    everyone: tuple[dict, tuple[np.ndarray, np.ndarray]] | None = None) -> dict:
    """The oracle over one chunk of scenes.

    Args:
        present: ``[c, K]`` bool, the collaborators of each scene.
        members: the most collaborators a scene of the chunk has (``n_cavs - 1``).
        delivered: ``keep [c, K] -> delivery`` (``[c, K]`` arrays: ``fused``, ``alpha``,
            ``age_s``, ... as :meth:`Runner.delivered` returns them) under :data:`BASE`'s
            rule with that judger mask.
        predict: ``[delivery] * S -> (ap50, ap70)``, ``[S, c]`` each: the AP of each of
            ``S`` deliveries from the setting's AP table (one call for all the subsets).
        nothing: the delivery of a chunk in which nobody transmits (the empty subset).
        everyone: ``(delivery, (ap50, ap70))`` of the subset that keeps every collaborator
            when the caller has it (C-AOL's: :data:`BASE`'s rule without its judger), used
            instead of computing it.

    Returns:
        ``delivery`` (the chosen subset's, per scene), ``ap50``, ``ap70`` (``[c]``),
        ``subset`` (``[c]``), ``ap70_subsets`` (``[2^members, c]``).
    """
    runs = subset_runs(present, members, delivered, nothing,
                       None if everyone is None else everyone[0])
    if everyone is None:
        ap50, ap70 = predict(runs)
    else:
        none = np.zeros((0, present.shape[0]))
        parts = predict(runs[:-1]) if len(runs) > 1 else (none, none)
        ap50, ap70 = (np.concatenate([np.asarray(part, np.float64),
                                      np.asarray(known, np.float64)[None]])
                      for part, known in zip(parts, everyone[1], strict=True))
    return choose_delivery(present, members, runs, np.asarray(ap50, np.float64),
                           np.asarray(ap70, np.float64))
