"""The mitigated_count rule's per-geometry part in one compiled program: each fused
collaborator's row from its others' help, its worth there, and the curve at their sum.

Given each fused link's worth ``w_k(row)`` at the probe rows (:mod:`.probe_worth`), the
rule (:mod:`.mitigated_count`'s docstring) is, per geometry and metric,

    h_k = max(0, w_k(n)),  m_k = 1 + sum_j h_j - h_k,  AP = B(sum_k w_k(m_k)),

with ``w_k`` read at a fractional row by :func:`~.count_curve.at_row` and ``B`` the
baseline curve (:meth:`~.count_curve.BaselineCurve.ap_of_count`). :func:`combine_reference`
is that in NumPy (the reference, the rule's code until this module); :func:`combine` gives
its bits in one XLA loop over the geometries instead of a dozen NumPy passes a metric,
with the provisions of :mod:`.probe_worth` (its ``pick`` and ``rounded``): every product
that a sum takes next passes through ``where(isnan(p), nan, p)``, so XLA cannot fuse the two into one multiply-add
(rounded once where NumPy rounds twice); the sums over a geometry's collaborators add them
in NumPy's order (first to last: ``sum`` over an axis of at most four does); and a
geometry whose sum is negative (harmful collaborators: the curve's ``exp`` branch, which
XLA rounds otherwise than the C library) is marked NaN and evaluated by the reference
(tests/test_probe_worth.py holds the two to the same bits).

The geometries go in blocks of :data:`BLOCK_GEOMETRIES` (the last one padded), so a
sweep compiles one program per table and collaborator count.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from scjax._jit import cached_jit
from scjax.ap_table.rules.count_curve import BaselineCurve, at_row
from scjax.ap_table.rules.probe_worth import pick, rounded

__all__ = ["BLOCK_GEOMETRIES", "combine", "combine_reference"]

#: Geometries per evaluation block (4,096 x 4 collaborators x 12 cells of float64, 1.6 MB,
#: the most a call holds beside its arguments).
BLOCK_GEOMETRIES = 1 << 12


def combine_reference(worth: np.ndarray, fused: np.ndarray, row_n: np.ndarray,
                      baseline: np.ndarray, caps: np.ndarray) -> np.ndarray:
    """``[M, G]`` AP of the rule, NumPy: ``worth [F, M, N]`` of the fused links (row-major
    order of ``fused [G, K]``), ``row_n [G]`` each geometry's own probe row n (1-based,
    float), ``baseline [M, >= N + 1]`` and ``caps [M]`` the curves'."""
    flat = np.flatnonzero(fused)
    row_link = row_n[flat // fused.shape[1]]
    out = []
    for m in range(worth.shape[1]):  # each metric of the cells in turn
        curve = BaselineCurve(baseline[m], caps[m])
        w_m = worth[:, m, :]  # [F, N]: w_k(row)
        help_ = np.zeros(fused.size)
        help_[flat] = np.maximum(at_row(w_m, row_link, axis=-1), 0.0)
        help_ = help_.reshape(fused.shape)
        row = 1.0 + help_.sum(axis=-1, keepdims=True) - help_  # [G, K]
        w = np.zeros(fused.size)
        w[flat] = at_row(w_m, np.take(row, flat), axis=-1)
        out.append(curve.ap_of_count(w.reshape(fused.shape).sum(axis=-1)))
    return np.stack(out) if out else np.zeros((0, fused.shape[0]))


def combine(worth: np.ndarray, fused: np.ndarray, row_n: np.ndarray,
            baseline: np.ndarray, caps: np.ndarray) -> np.ndarray:
    """:func:`combine_reference`'s values, bit for bit, from one compiled program (see the
    module docstring); the same arguments."""
    g, k = fused.shape
    m_count, n_rows = worth.shape[1:]
    if g == 0 or k == 0:  # (no collaborator slots: the ego alone, B(0), all the same)
        return combine_reference(worth, fused, row_n, baseline, caps)
    flat = np.flatnonzero(fused)  # row-major: a block's links are a run of them
    cells = worth.reshape(len(flat), m_count * n_rows)
    row_n = np.asarray(row_n, np.float64)
    consts = dict(baseline=tuple(tuple(map(float, BaselineCurve(baseline[m], 0.0).baseline))
                                 for m in range(m_count)), n_rows=int(n_rows))
    parts = []
    with jax.enable_x64(True):
        for i in range(0, g, BLOCK_GEOMETRIES):
            stop = min(i + BLOCK_GEOMETRIES, g)
            lo, hi = np.searchsorted(flat, [i * k, stop * k])
            dense = np.zeros((BLOCK_GEOMETRIES * k, m_count * n_rows))  # padded: nothing fused
            dense[flat[lo:hi] - i * k] = cells[lo:hi]
            fused_b, row_b = np.zeros((BLOCK_GEOMETRIES, k), bool), np.ones(BLOCK_GEOMETRIES)
            fused_b[:stop - i], row_b[:stop - i] = fused[i:stop], row_n[i:stop]
            parts.append(_combine(dense.reshape(BLOCK_GEOMETRIES, k, -1), fused_b, row_b,
                                  **consts))
        out = np.concatenate([np.asarray(p) for p in parts], axis=1)[:, :g]
    again = np.flatnonzero(np.isnan(out).any(axis=0))
    if len(again):  # a negative sum (the curve's exp branch) or a NaN cell: the reference
        links = np.isin(flat // k, again)
        out[:, again] = combine_reference(worth[links], fused[again], row_n[again],
                                          baseline, caps)
    return out


def _at_row(cols, row):
    """:func:`~.count_curve.at_row` over the rows ``cols`` (N arrays) at ``row``."""
    n_top = len(cols)
    row = jnp.clip(row, 1.0, n_top)
    lo = jnp.minimum(jnp.floor(row).astype(jnp.int32), max(n_top - 1, 1))
    frac = row - lo
    hi = jnp.minimum(lo, n_top - 1)
    return rounded((1.0 - frac) * pick(cols, lo - 1)) + rounded(frac * pick(cols, hi))


def _slot_sum(xs):
    """A geometry's sum over its collaborators in NumPy's order (first to last)."""
    out = xs[0]
    for x in xs[1:]:
        out = out + x
    return out


@cached_jit(static_argnames=("baseline", "n_rows"))
def _combine(worth, fused, row_n, *, baseline, n_rows):
    """``[M, B]`` AP of a block of B geometries, NaN where the sum is negative (or a cell
    NaN): ``worth [B, K, M*N]`` (0 where not fused), ``fused [B, K]``, ``row_n [B]``;
    ``baseline`` M tuples of the clean baselines (N + 1 floats each). The metrics are
    the leading axis of every step (one program a third the size of one per metric)."""
    b_count, k_count = fused.shape
    m_count = len(baseline)
    cells = worth.reshape(b_count, k_count, m_count, n_rows).transpose(1, 3, 2, 0)  # [K,N,M,B]
    slot = fused.T[:, None, :]  # [K, 1, B]
    help_ = [jnp.where(slot[k], jnp.maximum(_at_row(list(cells[k]), row_n), 0.0), 0.0)
             for k in range(k_count)]  # [M, B] each
    total_help = _slot_sum(help_)
    w = [jnp.where(slot[k], _at_row(list(cells[k]), (1.0 + total_help) - help_[k]), 0.0)
         for k in range(k_count)]
    count = _slot_sum(w)
    # BaselineCurve.ap_of_count's branch for count >= 0 (knots at 0, 1, 2, ...), each
    # metric's baseline a column of constants
    b = np.asarray(baseline, np.float64)  # [M, N + 1]
    i = jnp.zeros(count.shape, jnp.int32)
    for knot in range(1, b.shape[1] - 1):
        i = i + (count >= knot).astype(jnp.int32)
    lo = pick(list(b[:, :-1, None].transpose(1, 0, 2)), i)  # each knot a [M, 1] column
    step = pick(list(np.diff(b, axis=1)[:, :, None].transpose(1, 0, 2)), i)
    return jnp.where(count >= 0.0, lo + rounded((count - i) * step), jnp.nan)
