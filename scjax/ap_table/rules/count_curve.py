"""The baseline curve B(count) of the count join rules, its inverse, and fractional rows.

A table's clean baselines B_0..B_N (AP with 0..N clean random collaborators) read as a
curve in the number of collaborators: piecewise linear through them, extended linearly
above N; below 0 (collaborators that do harm, e.g. stale ones whose boxes sit where
vehicles were) the loss saturates at the harm cap H,

    B(c) = B_0 - H (1 - exp(s c / H)),  s = B_1 - B_0  (slope continuous at 0).

Inverting it reads an AP as a count of clean random collaborators ("worth").
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["BaselineCurve", "at_row", "piecewise_linear"]


def _segment(x: np.ndarray, xs: np.ndarray) -> np.ndarray:
    """Segment index of x among the knots xs: clip(#{xs <= x} - 1, 0, len - 2), without a
    sort (a few knots); 0 for NaN."""
    i = np.zeros(x.shape, np.intp)
    for xk in xs[1:-1]:
        i += x >= xk
    return i


def piecewise_linear(x: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Piecewise-linear y(x) through the points (xs, ys), xs strictly increasing (a few
    points), extended linearly beyond both ends with the end segments' slopes; x's shape."""
    x = np.asarray(x, float)
    i = _segment(x, xs)
    return ys[i] + (x - xs[i]) * (ys[1:] - ys[:-1])[i] / (xs[1:] - xs[:-1])[i]


@dataclasses.dataclass(frozen=True, eq=False)
class BaselineCurve:
    """B(count) for one IoU: ``baseline`` ``[M + 1]`` the clean baselines by n (its
    finite entries, at least two, rising, are used), ``cap`` the harm cap H (a scalar, or
    an array that broadcasts against the queries, e.g. ``[C, 1, 1]`` for many caps)."""

    baseline: np.ndarray
    cap: np.ndarray | float

    def __post_init__(self):  # rows beyond the table's largest n are NaN in Cells.baseline
        b = np.asarray(self.baseline, float)
        object.__setattr__(self, "baseline", b[np.isfinite(b)])

    @property
    def counts(self) -> np.ndarray:
        return np.arange(len(self.baseline), dtype=float)

    def ap_of_count(self, count: np.ndarray) -> np.ndarray:
        """B(count) for any real count (negative: harmful collaborators)."""
        b, cap = self.baseline, self.cap
        s = b[1] - b[0]
        neg = b[0] - cap * (1.0 - np.exp(s * np.minimum(count, 0.0) / cap))
        # piecewise_linear(count, self.counts, b) with the knots at 0, 1, 2, ...: xs[i] = i
        # and a unit step, so the same values without gathering them (x / 1.0 is x)
        count = np.asarray(count, float)
        i = _segment(count, self.counts)
        return np.where(count >= 0, b[i] + (count - i) * np.diff(b)[i], neg)

    def count_of_ap(self, ap: np.ndarray) -> np.ndarray:
        """B^-1(ap); losses beyond the cap read as (just inside) the cap."""
        b, cap = self.baseline, self.cap
        s = b[1] - b[0]
        # piecewise_linear(ap, b, self.counts) with the values 0, 1, 2, ...: ys[i] = i and a
        # unit rise, so the same values without gathering them (x * 1.0 is x)
        ap = np.asarray(ap, float)
        i = _segment(ap, b)
        out = i + (ap - b[i]) / np.diff(b)[i]
        harm = ~(ap >= b[0])
        if np.ndim(cap) == 0:  # the log only where it is taken (same values)
            frac = np.clip((b[0] - ap[harm]) / cap, 0.0, 1.0 - 1e-6)
            out[harm] = cap / s * np.log1p(-frac)
            return out
        frac = np.clip((b[0] - ap) / cap, 0.0, 1.0 - 1e-6)
        return np.where(harm, cap / s * np.log1p(-frac), out)


def at_row(w: np.ndarray, row: np.ndarray, *, axis: int) -> np.ndarray:
    """w (a quantity per probe row 1..N along ``axis``) at the fractional rows ``row``
    (clipped to [1, N]), linear between neighbouring rows; ``row`` has w's shape without
    ``axis``."""
    n_top = w.shape[axis]
    row = np.broadcast_to(np.clip(row, 1.0, n_top), np.delete(w.shape, axis))
    lo = np.minimum(np.floor(row).astype(int), max(n_top - 1, 1))  # rows lo, lo + 1 (1-based)
    frac = row - lo
    hi = np.minimum(lo, n_top - 1)
    # gather from the rows laid out last and flat (no copy for axis=-1 of a C-ordered w):
    # the values of take_along_axis at a third of its cost
    flat = np.ascontiguousarray(np.moveaxis(w, axis, -1)).reshape(-1)
    base = np.arange(lo.size).reshape(lo.shape) * n_top
    return (1.0 - frac) * flat[base + (lo - 1)] + frac * flat[base + hi]
