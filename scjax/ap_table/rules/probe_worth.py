"""The count rules' per-link work in one compiled program: each fused link's probe cells
interpolated at its quality and read as worth on the baseline curve.

``worth[f, m, r] = B_m^-1(P_{m, r + 1}(d_f, alpha_f, tau_f)) - r``: link f's probe cell of
metric m and probe row r + 1 (:class:`~scjax.ap_table.grid.Interpolator`), read as a count
of clean random collaborators
(:meth:`~scjax.ap_table.rules.count_curve.BaselineCurve.count_of_ap`) less the row's r
clean others. :func:`probe_worth_reference` is those two NumPy functions, the reference;
:func:`probe_worth` gives the same bits, in one XLA loop over the links instead of NumPy's
dozens of passes with a temporary each (the default table's 12 cells a link, three
metrics x four rows: docs/performance.md). The kernel does the same arithmetic in the same
order (the weights multiply distance, alpha, latency; the eight corners add in the order
of their bits), with two provisions for the bits:

* XLA's CPU backend contracts a product and the sum it enters into one fused
  multiply-add, rounded once where NumPy rounds twice, and takes no option against it.
  Each corner's product passes through a select on its own NaN test
  (``where(isnan(p), nan, p)``, the same value) before it is added: the compiler cannot
  see through it, so the product is rounded on its own, as in NumPy.
* The kernel reads every cell by the linear branch of the curve's inverse and marks a
  cell below the clean baseline (a harmful collaborator: the log branch; 0.2-2% of the
  default table's cells in a 1M-geometry sweep) NaN; a link with such a cell is
  evaluated again by the reference: XLA's ``log1p`` is its own polynomial, not the C
  library's, and computing it for every cell (a select evaluates both branches) cost
  more than everything else in the kernel.

tests/test_probe_worth.py holds the kernel to the reference bit for bit, flagged links and
blocks included. The table's corner values are an argument (one device copy per
interpolator); its grids and clean baselines, a few dozen floats, are constants of the
program. Links are evaluated in blocks of :data:`BLOCK_LINKS` (the last one padded), so a
sweep compiles one program per table; a link's value depends on its own inputs only, not
on its block or its place in it, so the schemes and the Oracle's subsets read the same
bits for the same link.
"""

from __future__ import annotations

import threading
import weakref

import jax
import jax.numpy as jnp
import numpy as np

from scjax._jit import cached_jit
from scjax.ap_table.grid import Interpolator
from scjax.ap_table.rules.count_curve import BaselineCurve

__all__ = ["BLOCK_LINKS", "probe_worth", "probe_worth_reference"]

#: Links per evaluation block: 4,096 x 12 cells of float64 (0.4 MB of output); 2,048
#: cost a sixth more per link, 16,384 a tenth less; a query of a few links pays for one
#: block (about 0.2 ms).
BLOCK_LINKS = 1 << 12

_CORNERS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # interpolator -> device
_CORNERS_LOCK = threading.Lock()


def probe_worth_reference(interpolator: Interpolator, baseline: np.ndarray, caps: np.ndarray,
                          distance_m, alpha, latency_ms) -> np.ndarray:
    """:func:`probe_worth` in NumPy (the reference): ``[F, M, N]`` float64."""
    probe = interpolator(distance_m, alpha, latency_ms)  # [F, M, N]
    rows = np.arange(probe.shape[-1])
    return np.stack([BaselineCurve(baseline[m], caps[m]).count_of_ap(probe[:, m, :]) - rows
                     for m in range(probe.shape[1])], axis=1)


def probe_worth(interpolator: Interpolator, baseline: np.ndarray, caps: np.ndarray,
                distance_m, alpha, latency_ms) -> np.ndarray:
    """Worth ``[F, M, N]`` (float64) of F links at ``distance_m``, ``alpha``,
    ``latency_ms`` (``[F]`` each) from the probe cells of ``interpolator`` (lead axes
    ``[M, N]``), with the clean ``baseline`` ``[M, >= N + 1]`` (its finite entries, as
    :class:`BaselineCurve` reads them) and harm ``caps`` ``[M]`` (scalars); the values of
    :func:`probe_worth_reference`, bit for bit (see the module docstring)."""
    m_count, n_rows = interpolator.lead
    f = len(distance_m)
    links = [np.asarray(x, np.float64) for x in (distance_m, alpha, latency_ms)]
    if f == 0:
        return np.zeros((0, m_count, n_rows))
    base = [BaselineCurve(baseline[m], 0.0).baseline for m in range(m_count)]
    consts = dict(grids=tuple(tuple(map(float, g)) for g in interpolator.grids),
                  baseline=tuple(tuple(map(float, b)) for b in base))
    with jax.enable_x64(True):
        corners = _device_corners(interpolator)
        parts = [_worth(*(_block(x, i) for x in links), corners, **consts)
                 for i in range(0, f, BLOCK_LINKS)]
        worth = np.concatenate([np.asarray(c) for c in parts])[:f].reshape(f, m_count, n_rows)
    # a link's sum is NaN where a cell of it is (the others' bounded worths add up to a
    # finite sum; a matrix-vector product sums twelve values faster than NumPy's sum)
    again = np.flatnonzero(np.isnan(worth.reshape(f, -1) @ np.ones(m_count * n_rows)))
    if len(again):  # the log branch: the reference's own values
        worth[again] = probe_worth_reference(interpolator, baseline, caps,
                                             *(x[again] for x in links))
    return worth


def _block(x: np.ndarray, start: int) -> np.ndarray:
    """The links ``start:start + BLOCK_LINKS`` of ``x``, the last block padded with zeros
    (a view of ``x`` for every other block)."""
    part = x[start:start + BLOCK_LINKS]
    return part if len(part) == BLOCK_LINKS else np.pad(part, (0, BLOCK_LINKS - len(part)))


def _device_corners(interpolator: Interpolator):
    """The interpolator's corner values on the device (float64), copied once."""
    with _CORNERS_LOCK:
        corners = _CORNERS.get(interpolator)
        if corners is None:
            corners = _CORNERS[interpolator] = jnp.asarray(interpolator.corners, jnp.float64)
        return corners


def _segment(x, knots):
    """:func:`count_curve._segment`: the count of interior knots <= x (0 for NaN)."""
    i = jnp.zeros(x.shape, jnp.int32)
    for k in knots[1:-1]:
        i = i + (x >= k).astype(jnp.int32)
    return i


def pick(values, i):
    """``values[i]`` elementwise for a short sequence ``values`` (constants, or arrays that
    broadcast against the index array ``i``): a chain of selects (an XLA CPU gather costs
    more than the arithmetic around it). Shared with :mod:`.mitigated_combine`."""
    out = jnp.asarray(values[0])
    out = jnp.broadcast_to(out, jnp.broadcast_shapes(out.shape, i.shape))
    for k in range(1, len(values)):
        out = jnp.where(i == k, values[k], out)
    return out


def rounded(p):
    """``p`` itself, through a select on its own NaN test, which XLA cannot see through:
    a product so passed is rounded before the sum that takes it (no fused multiply-add,
    NumPy's two roundings). Shared with :mod:`.mitigated_combine`."""
    return jnp.where(jnp.isnan(p), jnp.nan, p)


def _axis(grid: np.ndarray, x):
    """:func:`scjax.ap_table.grid.axis_weights` on one constant grid."""
    if len(grid) == 1:
        return jnp.zeros(x.shape, jnp.int32), jnp.zeros(x.shape, x.dtype)
    xc = jnp.clip(x, grid[0], grid[-1])
    i = _segment(xc, grid)
    return i, (xc - pick(grid, i)) / pick(np.diff(grid), i)


@cached_jit(static_argnames=("grids", "baseline"))
def _worth(distance_m, alpha, latency_ms, corners, *, grids, baseline):
    """A block of B links: their worth ``[B, M * N]`` by the linear branch of
    count_of_ap, NaN where a cell is on the log branch (or NaN).
    ``corners [8, D*A*L, M*N]``; ``grids`` and ``baseline`` (M tuples of N + 1) tuples of
    floats (the harm caps only enter the log branch, which the reference evaluates)."""
    grids = [np.asarray(g) for g in grids]
    _, n_a, n_l = (len(g) for g in grids)
    (i_d, w_d), (i_a, w_a), (i_l, w_l) = (
        _axis(g, x) for g, x in zip(grids, (distance_m, alpha, latency_ms), strict=True))
    flat = (i_d * n_a + i_a) * n_l + i_l
    wts = [(1.0 - w, w) for w in (w_d, w_a, w_l)]
    probe = None
    for corner in range(8):  # Interpolator.__call__
        w = wts[0][corner & 1] * wts[1][(corner >> 1) & 1] * wts[2][(corner >> 2) & 1]
        part = rounded(jnp.take(corners[corner], flat, axis=0) * w[:, None])  # no FMA
        probe = part if probe is None else probe + part
    # count_of_ap's linear branch on [B, M*N] at once, each column against its metric's
    # baseline (the constants laid out [knot, column]): one loop with the gathers
    n_rows = len(baseline[0]) - 1
    knots = np.repeat(np.asarray(baseline, np.float64).T, n_rows, axis=1)  # [N + 1, M*N]
    i = _segment(probe, knots)
    count = i + (probe - pick(knots[:-1], i)) / pick(np.diff(knots, axis=0), i)
    rows = np.tile(np.arange(n_rows, dtype=np.float64), len(baseline))
    # NaN marks the log branch's cells: the count is >= 0 exactly where the cell reads at
    # or above the clean baseline (count_of_ap's test ap >= B_0; below it, it is (ap -
    # B_0) / (B_1 - B_0) < 0), and a NaN cell fails the test too
    return jnp.where(count >= 0.0, count - rows, jnp.nan)
