"""The measured cells of an AP table as dense arrays, and their interpolation.

:func:`build_cells` turns a table's tidy frame (one row per measured cell, see
:mod:`scjax.ap_table`) into :class:`Cells` for one AP convention, checking every defect a
join rule would otherwise trip over (a NaN cell, a missing or duplicated cell, a value
out of its domain) and naming the cell in one line. :class:`Interpolator` evaluates a
cell array multilinearly at per-collaborator (distance, alpha, latency) queries: distance
at the bin centres, alpha and latency at the grid points, each clamped to the grid's ends.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pandas as pd

from scjax.errors import TableError
from scjax.geometry import MAX_CAVS

__all__ = ["MAX_COLLABORATORS", "REQUIRED_COLUMNS", "ROLES", "Cells", "Interpolator",
           "axis_weights", "build_cells", "describe_cell"]

#: Collaborators a table's cells can fuse, the ego not counted: the scene limit less the ego.
MAX_COLLABORATORS = MAX_CAVS - 1
REQUIRED_COLUMNS = ("role", "n_collaborators", "alpha", "latency_ms", "ap50", "ap70",
                    "ap50_se", "ap70_se")
ROLES = ("baseline", "probe", "uniform")
_NUMERIC = ("n_collaborators", "alpha", "latency_ms", "distance_lo_m", "distance_hi_m")


def axis_weights(grid: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lower grid index ``i`` and weight ``w`` of x (x clamped to the grid's ends), so that
    x ~ (1 - w) grid[i] + w grid[i + 1]; a one-point grid gives i = w = 0. Shapes of x."""
    if len(grid) == 1:
        return np.zeros(x.shape, int), np.zeros(x.shape)
    xc = np.clip(x, grid[0], grid[-1])
    i = np.zeros(x.shape, np.intp)
    for gk in grid[1:-1]:  # = clip(searchsorted(grid, xc, "right") - 1, 0, len - 2), no sort
        i += xc >= gk
    return i, (xc - grid[i]) / np.diff(grid)[i]


@dataclasses.dataclass(frozen=True, eq=False)
class Interpolator:
    """Multilinear interpolation of ``values [*lead, D, A, L]`` on the grids
    ``(distance_m [D], alpha [A], latency_ms [L])``.

    The eight corner values of every grid cell are gathered once at construction
    (``corners [8, D*A*L, prod(lead)]``), so a query gathers contiguous rows.
    """

    grids: tuple[np.ndarray, np.ndarray, np.ndarray]
    lead: tuple[int, ...]
    corners: np.ndarray

    @classmethod
    def of(cls, values: np.ndarray, grids) -> Interpolator:
        grids = tuple(np.asarray(g, float) for g in grids)
        shape = tuple(len(g) for g in grids)
        lead = values.shape[:-3]
        flat = np.moveaxis(values.reshape((-1, *shape)), 0, -1)  # [D, A, L, C]
        corners = []
        for corner in range(8):
            idx = [np.minimum(np.arange(s) + ((corner >> b) & 1), s - 1)
                   for b, s in enumerate(shape)]
            corners.append(flat[np.ix_(*idx)].reshape(-1, flat.shape[-1]))
        return cls(grids, lead, np.ascontiguousarray(np.stack(corners)))

    def __call__(self, distance_m, alpha, latency_ms) -> np.ndarray:
        """Values at the queries (three arrays of one shape Q): ``[*Q, *lead]``.

        The weights multiply in the order distance, alpha, latency and the corners add in
        the order of their bits, so results repeat bit for bit.
        """
        _, n_a, n_l = (len(g) for g in self.grids)
        (i_d, w_d), (i_a, w_a), (i_l, w_l) = (
            axis_weights(g, np.asarray(x, float))
            for g, x in zip(self.grids, (distance_m, alpha, latency_ms), strict=True))
        flat = (i_d * n_a + i_a) * n_l + i_l
        wts = [(1.0 - w, w) for w in (w_d, w_a, w_l)]
        # in place, into two buffers (the same values as out = out + w * corner_value:
        # a temporary of this size per operation costs more than the arithmetic)
        out = np.zeros(flat.shape + self.corners.shape[-1:])
        part = np.empty_like(out)
        for corner in range(8):
            w = wts[0][corner & 1] * wts[1][(corner >> 1) & 1] * wts[2][(corner >> 2) & 1]
            np.take(self.corners[corner], flat, axis=0, out=part, mode="clip")  # in range
            part *= w[..., None]
            out += part
        return out.reshape(flat.shape + self.lead)


@dataclasses.dataclass(frozen=True, eq=False)
class Cells:
    """One AP convention's cells as arrays (index 0 of the leading axis: AP@0.5, 1: AP@0.7;
    2: the BEV IoU in the cells of a rule that reads all three at once; the shapes below
    write that axis as 2).

    Attributes:
        source: the table's path, for messages.
        n_values: ``[N]`` n_collaborators of the probe rows, increasing.
        distance_m: ``[D]`` distance bin centres, metres (``[0.]`` when not binned).
        alpha: ``[A]`` budgets (compressed / raw bits, 1 = raw), increasing.
        latency_ms: ``[L]`` data ages, milliseconds, increasing.
        probe: ``[2, N, D, A, L]`` probe cells.
        baseline: ``[2, MAX_COLLABORATORS + 1]`` clean baselines by n; NaN where not measured.
        uniform: ``[2, N, A, L]`` uniform cells (all collaborators at one quality) by probe
            row; NaN where not measured.
    """

    source: str
    n_values: np.ndarray
    distance_m: np.ndarray
    alpha: np.ndarray
    latency_ms: np.ndarray
    probe: np.ndarray
    baseline: np.ndarray
    uniform: np.ndarray

    @functools.cached_property
    def probe_interpolator(self) -> Interpolator:
        """Probe cells at a query: ``[*Q, 2, N]`` (every row)."""
        return Interpolator.of(self.probe, (self.distance_m, self.alpha, self.latency_ms))

    def row_index(self, n: np.ndarray) -> np.ndarray:
        """Index into ``n_values`` of each count n (n = 0 maps to row 0); ``[G]`` int.

        Raises:
            TableError: the table has no probe row for some n > 0.
        """
        want = np.maximum(n, 1)
        idx = np.minimum(np.searchsorted(self.n_values, want), len(self.n_values) - 1)
        bad = (self.n_values[idx] != want) & (n > 0)
        if bad.any():
            raise TableError(f"table {self.source} has no cells for n_collaborators="
                             f"{int(n[bad][0])} (it holds {self.n_values.tolist()})")
        return idx

    def grid_index(self, *, alpha: float, latency_ms: float) -> tuple[int, int]:
        """``(i_alpha, i_latency)`` of a grid point the rule needs (e.g. the clean cell).

        Raises:
            TableError: the point is not on the grid.
        """
        ia, il = np.searchsorted(self.alpha, alpha), np.searchsorted(self.latency_ms, latency_ms)
        if ia >= len(self.alpha) or self.alpha[ia] != alpha or il >= len(self.latency_ms) \
                or self.latency_ms[il] != latency_ms:
            raise TableError(f"table {self.source}: needs cells at alpha={alpha:g} and "
                             f"latency_ms={latency_ms:g} (grid alpha {self.alpha.tolist()}, "
                             f"latency_ms {self.latency_ms.tolist()})")
        return int(ia), int(il)


def describe_cell(row) -> str:
    """``role=probe n_collaborators=2 distance_m=[21, 42) alpha=0.0883 latency_ms=200``."""
    parts = [f"role={row['role']}", f"n_collaborators={_fmt(row['n_collaborators'])}"]
    lo, hi = row.get("distance_lo_m", np.nan), row.get("distance_hi_m", np.nan)
    if not (pd.isna(lo) and pd.isna(hi)):
        parts.append(f"distance_m=[{_fmt(lo)}, {_fmt(hi)})")
    parts += [f"alpha={_fmt(row['alpha'])}", f"latency_ms={_fmt(row['latency_ms'])}"]
    return " ".join(parts)


def _fmt(v) -> str:
    try:
        return f"{float(v):g}"
    except (TypeError, ValueError):
        return repr(v)


def build_cells(frame: pd.DataFrame, columns: tuple[str, ...], source, *,
                binned_distance: bool) -> Cells:
    """Check a table's frame and hold the cells of the metric columns ``columns`` (AP@0.5,
    AP@0.7, and the BEV IoU where a rule reads all three at once) as arrays, one entry of
    their leading axis per column. ``binned_distance``: probe cells are placed at their distance bin's
    centre (else every probe cell at distance 0, one bin).

    Raises:
        TableError: one line naming the first defect: a missing column, an unknown role, a
            value that is not a number or is out of its domain, a NaN AP cell, two rows for
            one cell, a probe cell missing from the grid, a uniform cell off the grid, or
            no ego-alone baseline.
    """
    need = list(REQUIRED_COLUMNS) + [c for c in columns if c not in REQUIRED_COLUMNS]
    if binned_distance:
        need += ["distance_lo_m", "distance_hi_m"]
    missing = [c for c in need if c not in frame.columns]
    if missing:
        raise TableError(f"{source}: missing columns {missing}")
    f = frame.copy()
    for col in [c for c in (*_NUMERIC, *columns) if c in f.columns]:
        num = pd.to_numeric(f[col], errors="coerce")
        bad = num.isna() & f[col].notna()
        if bad.any():
            i = int(np.flatnonzero(bad.to_numpy())[0])
            raise TableError(f"{source}: column {col} is not a number in data row {i + 1} "
                             f"({str(f[col].iloc[i])[:40]!r})")
        f[col] = num.astype(float)
    unknown = ~f["role"].isin(ROLES)
    if unknown.any():
        i = int(np.flatnonzero(unknown.to_numpy())[0])
        raise TableError(f"{source}: unknown role {str(f['role'].iloc[i])[:40]!r} in data row "
                         f"{i + 1} (known: {', '.join(ROLES)})")
    _check_values(f, columns, source, binned_distance)
    probe = f[f["role"] == "probe"]
    if probe.empty:
        raise TableError(f"{source}: no probe rows")
    centre = (0.5 * (probe["distance_lo_m"] + probe["distance_hi_m"]) if binned_distance
              else pd.Series(0.0, index=probe.index))
    n_vals = np.sort(probe["n_collaborators"].astype(int).unique())
    d_vals, a_vals, l_vals = (np.sort(v.unique()) for v in
                              (centre, probe["alpha"], probe["latency_ms"]))
    keys = [probe["n_collaborators"].astype(int), centre, probe["alpha"], probe["latency_ms"]]
    idx = tuple(np.searchsorted(g, k) for g, k in zip((n_vals, d_vals, a_vals, l_vals), keys,
                                                      strict=True))
    shape = (len(n_vals), len(d_vals), len(a_vals), len(l_vals))
    _check_complete(probe, idx, shape, source)
    arr = np.full((len(columns), *shape), np.nan)
    for m, col in enumerate(columns):
        arr[(m, *idx)] = probe[col].to_numpy(float)
    base = f[f["role"] == "baseline"]
    _check_unique(base, ["n_collaborators"], source)
    baseline = np.full((len(columns), MAX_COLLABORATORS + 1), np.nan)
    for m, col in enumerate(columns):
        baseline[m, base["n_collaborators"].astype(int).to_numpy()] = base[col].to_numpy(float)
    if np.isnan(baseline[:, 0]).any():
        raise TableError(f"{source}: missing the n_collaborators=0 baseline row")
    uni = _uniform_cells(f[f["role"] == "uniform"], columns, n_vals, a_vals, l_vals, source)
    return Cells(str(source), n_vals, d_vals, a_vals, l_vals, arr, baseline, uni)


def _check_values(f: pd.DataFrame, columns, source, binned_distance: bool) -> None:
    """Domains: n an integer in [0, 4] (probe >= 1), alpha in [0, 1], latency finite >= 0,
    probe distance bins finite with lo < hi, AP cells in [0, 1] and not NaN."""
    n = f["n_collaborators"]
    lo_n = np.where(f["role"] == "probe", 1, 0)
    checks = [
        ("n_collaborators", ~((n == np.round(n)) & (n >= lo_n) & (n <= MAX_COLLABORATORS)),
         f"is not an integer in [0 (1 for probe cells), {MAX_COLLABORATORS}]"),
        ("alpha", ~f["alpha"].between(0.0, 1.0), "is outside [0, 1]"),
        ("latency_ms", ~(np.isfinite(f["latency_ms"]) & (f["latency_ms"] >= 0)),
         "is not a finite age >= 0"),
    ]
    if binned_distance:
        p = f["role"] == "probe"
        lo, hi = f["distance_lo_m"], f["distance_hi_m"]
        checks.append(("distance_lo_m", p & ~(np.isfinite(lo) & np.isfinite(hi) & (lo >= 0)
                                              & (lo < hi)),
                       "is not a distance bin [lo, hi) with 0 <= lo < hi finite"))
    for col in columns:
        checks.append((col, f[col].isna(), "is NaN"))
        checks.append((col, ~f[col].between(0.0, 1.0) & f[col].notna(), "is outside [0, 1]"))
    for col, bad, what in checks:
        bad = np.asarray(bad, bool)
        if bad.any():
            row = f.iloc[int(np.flatnonzero(bad)[0])]
            if what == "is NaN":
                raise TableError(f"{source}: cell {describe_cell(row)}: {col} is NaN")
            value = (f"[{_fmt(row['distance_lo_m'])}, {_fmt(row['distance_hi_m'])})"
                     if col == "distance_lo_m" else _fmt(row[col]))
            raise TableError(f"{source}: cell {describe_cell(row)}: {col}={value} {what}")


def _check_unique(rows: pd.DataFrame, keys: list[str], source) -> None:
    dup = rows.duplicated(subset=keys, keep="first").to_numpy()
    if dup.any():
        raise TableError(f"{source}: two rows for the cell "
                         f"{describe_cell(rows.iloc[int(np.flatnonzero(dup)[0])])}")


def _check_complete(probe: pd.DataFrame, idx, shape, source) -> None:
    """Every combination of the probe grid's values measured exactly once."""
    flat = np.ravel_multi_index(idx, shape)
    dup = pd.Series(flat).duplicated().to_numpy()
    if dup.any():
        raise TableError(f"{source}: two rows for the cell "
                         f"{describe_cell(probe.iloc[int(np.flatnonzero(dup)[0])])}")
    count = np.bincount(flat, minlength=int(np.prod(shape))).reshape(shape)
    if (count == 0).any():
        hole = np.argwhere(count == 0)[0]
        # name the hole by a measured neighbour's coordinates with the hole's values
        near = probe.iloc[int(np.flatnonzero(idx[1] == hole[1])[0])]
        vals = {k: np.sort(probe[k].unique()) for k in ("n_collaborators", "alpha", "latency_ms")}
        cell = dict(near, role="probe", n_collaborators=vals["n_collaborators"][hole[0]],
                    alpha=vals["alpha"][hole[2]], latency_ms=vals["latency_ms"][hole[3]])
        raise TableError(f"{source}: no row for the cell {describe_cell(cell)} (the probe "
                         f"cells must cover every combination of n_collaborators, distance "
                         f"bin, alpha and latency_ms the table holds)")


def _uniform_cells(uni: pd.DataFrame, columns, n_vals, a_vals, l_vals, source) -> np.ndarray:
    """Uniform cells ``[2, N, A, L]`` on the probe grid (NaN where not measured)."""
    _check_unique(uni, ["n_collaborators", "alpha", "latency_ms"], source)
    out = np.full((len(columns), len(n_vals), len(a_vals), len(l_vals)), np.nan)
    for (col, grid), name in zip(((uni["n_collaborators"].astype(int), n_vals),
                                    (uni["alpha"], a_vals), (uni["latency_ms"], l_vals)),
                                   ("n_collaborators", "alpha", "latency_ms"), strict=True):
        on = np.isin(col.to_numpy(), grid)
        if not on.all():
            row = uni.iloc[int(np.flatnonzero(~on)[0])]
            raise TableError(f"{source}: cell {describe_cell(row)}: {name}={_fmt(row[name])} "
                             f"is not on the probe cells' grid ({grid.tolist()})")
    idx = (np.searchsorted(n_vals, uni["n_collaborators"].astype(int)),
           np.searchsorted(a_vals, uni["alpha"]), np.searchsorted(l_vals, uni["latency_ms"]))
    for m, col in enumerate(columns):
        out[(m, *idx)] = uni[col].to_numpy(float)
    return out
