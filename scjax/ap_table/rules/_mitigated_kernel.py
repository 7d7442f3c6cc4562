"""The ``mitigated_count`` join rule as one JAX kernel (:func:`predict`), float64.

The same arithmetic as the NumPy reference (:meth:`MitigatedCount.predict_reference`,
the module docstring of :mod:`~scjax.ap_table.rules.mitigated_count`), in the same order
where the order can change a bit: the interpolation's weights multiply distance, alpha,
latency and its eight corners add in the order of their bits; sums over the collaborators
add them nearest first. Every slot of ``[G, K]`` is evaluated and the ones not fused are
masked out (the reference works on the fused ones only), so XLA fuses the rule's two
dozen elementwise steps into a few loops over the block instead of NumPy's temporaries.
The values equal the reference's up to the last bits of ``exp`` and ``log1p`` (XLA's
own, not the C library's): at most a few float64 ulps (tests/test_ap_table_kernel.py).

The table's arrays are arguments, not constants, so one program serves every table of the
same shapes. Each call evaluates blocks of a fixed size (:func:`padded_size`: the next
power of two from :data:`MIN_ROWS`, at most :data:`scjax.ap_table.table`'s block), so a
sweep compiles one program per block size, collaborator count and metric count.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from scjax._jit import cached_jit

__all__ = ["MIN_ROWS", "Arrays", "padded_size", "predict"]

#: The smallest block a call evaluates (a query of fewer geometries is padded to it).
MIN_ROWS = 1024


def padded_size(g: int, block: int) -> int:
    """The rows a block of ``g`` geometries is evaluated at: the next power of two from
    :data:`MIN_ROWS`, at most ``block``."""
    return min(block, max(MIN_ROWS, 1 << max(0, int(g) - 1).bit_length()))


class Arrays:
    """A fitted rule's arrays on the device, float64: the three grids, the interpolation
    corners ``[8, D*A*L, M*N]``, the clean baselines ``[M, N + 1]`` and the harm caps
    ``[M]``."""

    def __init__(self, grids, corners, baseline, cap):
        with jax.enable_x64(True):
            self.tree = dict(
                grids=tuple(jnp.asarray(np.asarray(g, np.float64)) for g in grids),
                corners=jnp.asarray(np.asarray(corners, np.float64)),
                baseline=jnp.asarray(np.asarray(baseline, np.float64)),
                cap=jnp.asarray(np.asarray(cap, np.float64)))


def _pick(values, i):
    """``values[i]`` for a short 1-D ``values`` and an index array ``i``, as a chain of
    selects (no gather: XLA's CPU gathers cost more than the arithmetic around them)."""
    out = jnp.broadcast_to(values[0], i.shape)
    for k in range(1, values.shape[0]):
        out = jnp.where(i == k, values[k], out)
    return out


def _pick_last(w, i):
    """``w[..., i]`` along the last (short) axis, ``i`` of ``w``'s shape less that axis."""
    out = w[..., 0]
    for k in range(1, w.shape[-1]):
        out = jnp.where(i == k, w[..., k], out)
    return out


def _axis(grid, x):
    """:func:`scjax.ap_table.grid.axis_weights`: lower index and weight on one grid."""
    if grid.shape[0] == 1:
        return jnp.zeros(x.shape, jnp.int32), jnp.zeros(x.shape, x.dtype)
    xc = jnp.clip(x, grid[0], grid[-1])
    i = _segment(xc, grid)
    return i, (xc - _pick(grid, i)) / _pick(grid[1:] - grid[:-1], i)


def _interpolate(grids, corners, distance_m, alpha, latency_ms):
    """``[G, K, M*N]``: :class:`scjax.ap_table.grid.Interpolator` at every slot."""
    n_a, n_l = grids[1].shape[0], grids[2].shape[0]
    (i_d, w_d), (i_a, w_a), (i_l, w_l) = (
        _axis(g, x) for g, x in zip(grids, (distance_m, alpha, latency_ms), strict=True))
    flat = (i_d * n_a + i_a) * n_l + i_l
    wts = [(1.0 - w, w) for w in (w_d, w_a, w_l)]
    out = None
    for corner in range(8):
        w = wts[0][corner & 1] * wts[1][(corner >> 1) & 1] * wts[2][(corner >> 2) & 1]
        part = corners[corner][flat] * w[..., None]
        out = part if out is None else out + part
    return out


def _segment(x, knots):
    """Segment index of x among ``knots`` (count of interior knots <= x)."""
    i = jnp.zeros(x.shape, jnp.int32)
    for k in range(1, knots.shape[0] - 1):
        i = i + (x >= knots[k]).astype(jnp.int32)
    return i


def _count_of_ap(ap, b, cap):
    """``BaselineCurve.count_of_ap``: an AP read as a count of clean collaborators."""
    s = b[1] - b[0]
    i = _segment(ap, b)
    out = i + (ap - _pick(b, i)) / _pick(b[1:] - b[:-1], i)
    harm = ~(ap >= b[0])
    frac = jnp.clip((b[0] - ap) / cap, 0.0, 1.0 - 1e-6)
    return jnp.where(harm, cap / s * jnp.log1p(-frac), out)


def _ap_of_count(count, b, cap):
    """``BaselineCurve.ap_of_count``: the baseline curve at a real count."""
    s = b[1] - b[0]
    neg = b[0] - cap * (1.0 - jnp.exp(s * jnp.minimum(count, 0.0) / cap))
    i = jnp.zeros(count.shape, jnp.int32)
    for k in range(1, b.shape[0] - 1):  # the knots 0, 1, 2, ...
        i = i + (count >= k).astype(jnp.int32)
    return jnp.where(count >= 0, _pick(b, i) + (count - i) * _pick(b[1:] - b[:-1], i), neg)


def _at_row(w, row):
    """``count_curve.at_row`` along the last axis: ``w [..., N]`` at rows ``row [...]``."""
    n_top = w.shape[-1]
    row = jnp.clip(row, 1.0, n_top)
    lo = jnp.minimum(jnp.floor(row).astype(jnp.int32), max(n_top - 1, 1))
    frac = row - lo
    hi = jnp.minimum(lo, n_top - 1)
    return (1.0 - frac) * _pick_last(w, lo - 1) + frac * _pick_last(w, hi)


def _sum_slots(x):
    """Sum over the collaborators, nearest first (NumPy's order for K <= 4)."""
    out = x[:, 0]
    for k in range(1, x.shape[1]):
        out = out + x[:, k]
    return out


@cached_jit
def _kernel(fused, alpha, latency_ms, distance_m, row_n, tree):
    """``[M, G]`` AP of the rule at ``[G, K]`` queries (``fused`` already excludes alpha =
    0), ``row_n [G]`` each geometry's own probe row n (1-based, float)."""
    m_count, n_top = tree["baseline"].shape[0], tree["baseline"].shape[1] - 1
    probe = _interpolate(tree["grids"], tree["corners"], distance_m, alpha, latency_ms)
    probe = probe.reshape(*fused.shape, m_count, n_top)  # [G, K, M, N]
    rows = jnp.arange(n_top, dtype=probe.dtype)
    out = []
    for m in range(m_count):
        b, cap = tree["baseline"][m], tree["cap"][m]
        worth = _count_of_ap(probe[:, :, m, :], b, cap) - rows  # [G, K, N]
        own = jnp.broadcast_to(row_n[:, None], fused.shape)
        help_ = jnp.where(fused, jnp.maximum(_at_row(worth, own), 0.0), 0.0)
        row = 1.0 + _sum_slots(help_)[:, None] - help_
        w = jnp.where(fused, _at_row(worth, row), 0.0)
        out.append(_ap_of_count(_sum_slots(w), b, cap))
    return jnp.stack(out)


def predict(arrays: Arrays, fused, alpha, latency_ms, distance_m, row_n, block: int
            ) -> np.ndarray:
    """``[M, G]`` float64 of the rule (NumPy in, NumPy out): ``fused [G, K]`` (alpha > 0
    already applied), the others ``[G, K]`` float, ``row_n [G]``; evaluated in padded
    blocks of at most ``block`` rows."""
    g = fused.shape[0]
    parts = []
    with jax.enable_x64(True):
        for start in range(0, g, block):
            stop = min(g, start + block)
            size = padded_size(stop - start, block)
            pad = ((0, size - (stop - start)), (0, 0))
            args = [np.pad(a[start:stop], pad) for a in (fused, alpha, latency_ms, distance_m)]
            rows = np.pad(row_n[start:stop], pad[:1], constant_values=1.0)
            parts.append(np.asarray(_kernel(*args, rows, arrays.tree))[:, : stop - start])
    m = arrays.tree["cap"].shape[0]
    return np.concatenate(parts, axis=1) if parts else np.zeros((m, 0))
