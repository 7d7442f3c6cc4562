"""AP lookup tables: load a cached table (default: the one shipped in ``scjax/data``) and
predict the AP of a fused configuration, vectorised over geometries.

A table is a directory holding ``table.csv`` (one row per measured cell) and
``provenance.json`` (what produced it; ``sha256`` is the checksum of ``table.csv``, checked
on every load). Rows:

``role == "baseline"``
    AP with ``n_collaborators`` clean collaborators drawn uniformly among the vehicles in
    communication range (``n_collaborators == 0``: the ego alone, No Fusion).
``role == "probe"``
    AP with ``n_collaborators`` fused collaborators of which one, the probe, sits in the
    distance bin ``[distance_lo_m, distance_hi_m)`` and is degraded to the budget
    ``alpha`` (compressed / raw bits, 1 = uncompressed) and the data age ``latency_ms``;
    the other ``n_collaborators - 1`` are clean and drawn as for the baseline.

``role == "uniform"``
    AP with ``n_collaborators`` fused collaborators (random distances, n >= 2) all at the
    same ``alpha`` and ``latency_ms``.

Join rule ``"mitigated_count"`` (the default table's): a fused collaborator that delivers
nothing (alpha = 0: not even the codec's smallest rung fits) is not fused at all, so n
counts the collaborators with alpha > 0. A fused collaborator k of quality
q_k = (d_k, alpha_k, tau_k) is worth, read from the probe cells of row m (it plus m - 1
clean random collaborators),

    w_k(m) = B^-1(P_m(q_k)) - (m - 1)

clean random collaborators (its probe cell read as a point on the baseline curve B(count),
see ``"effective_count"`` below), linear in m between the measured rows. The row is the one
whose m - 1 clean random others bring what this configuration's others bring,

    m_k = clip(1 + sum_{j != k} max(0, w_j(n)), 1, N),   AP = B(sum_k w_k(m_k)).

Reading: the fusion net pools the collaborators' evidence (their maximum and their mean
where they see), so a stale or garbled collaborator's false evidence is diluted by the
correct evidence the others bring near it, and a helpful one adds less where the others
already see. A probe cell of row n holds its probe with n - 1 clean random others, i.e.
about n - 1 collaborators' worth of correct evidence (a clean random collaborator is worth
1 on average); a configuration whose others are far (worth ~0) or stale (worth < 0, counted
as bringing nothing) gives its collaborators less of that help than the cell measured, so
they are read from a lower row, down to the probe alone (m = 1). For n clean random
collaborators m_k ~ n, and the rule is exact for a single collaborator. There is no
pairwise term; the uniform cells fix only the harm cap H of B below 0 (least squares of the
rule's mean-field prediction for them, each referenced to its own clean cell).

Join rule ``"effective_count"`` (the previous default table's): the same n, and every
fused collaborator k read at the configuration's own row (m_k = n), worth

    w_k = B^-1(P_n(q_k)) - (n - 1)

clean random collaborators: its probe cell (it plus n - 1 clean ones) read as a point on the
baseline curve B(count), and

    AP = B(sum_k w_k) + sum_{j<k} I_jk.

B(count) runs piecewise linearly through the baselines B_0..B_N (extended linearly above
N); below 0 (collaborators that do harm, e.g. stale ones whose boxes sit where vehicles
were) the loss saturates, B(c) = B_0 - H (1 - exp(s c / H)) with s = B_1 - B_0, the cap H
(one per IoU) fitted by least squares to the uniform cells. The count is the physical
reading of the cells: fused evidence has diminishing returns (B is concave in n), so a
collaborator's change to the AP depends on what the others already bring, and a far or
garbled collaborator adds little to a configuration whose others are far or garbled too.
The pairwise term is what the uniform cells still show beyond the count rule, with each
uniform cell referenced to the clean cell of its own scenes (differences within one set of
scenes, so the sampling offset between scene sets does not enter),

    I_jk = -sqrt(e_j e_k),  e_k = max(0, -eps_n(alpha_k, tau_k))  (+sqrt for positive eps),
    eps_n(a, t) = [(U_n(a, t) - U_n(1, 0)) - (M_n(a, t) - M_n(1, 0))] / C(n, 2),

M_n the count rule's prediction for n collaborators all at (a, t) (worth averaged over the
distance bins), eps_n = 0 at alpha = 0. The rule is exact for a single degraded
collaborator.

Join rule ``"second_order"`` (earlier tables): AP = B_n + sum_k (P_n(q_k) - B_n) +
sum_{j<k} I_jk with eps_n(a, t) = [U_n(a, t) - B_n - n (mean_d P_n(d, a, t) - B_n)] /
C(n, 2); it compares the uniform cells with the baseline of other scenes, whose sampling
offset enters every pair (about +0.01 per pair at n = 3 in the default table).
``"second_order_delivered"``: the same with the delivered-only n and the uniform cells
referenced to their own clean cell. ``"first_order"`` tables use the first two terms only.

P_n and eps_n are interpolated multilinearly between the cells (distance at the bin
centres, alpha and latency at the grid points); within half a bin of the distance range's
ends the distance is clamped to the outer bin centre, and the result is clipped to [0, 1].
These are the only clamps (besides the opt-in ``clamp_latency``). The rule's error is
measured on held-out mixed-quality configurations (``provenance["join_mae"]``;
``benchmarks/perception_join.py`` compares the rules on a fresh set).

Tables imported from OpenCOOD runs (:mod:`scjax.perception.opencood`) hold one run per
uniform degradation (every fused collaborator at the same alpha and latency) and carry
``join_rule == "uniform"``: AP is interpolated at n and the fused collaborators' mean
alpha and mean latency.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from importlib import resources
from pathlib import Path

import numpy as np
import pandas as pd

from scjax.errors import TableError

TABLE_FILE = "table.csv"
PROVENANCE_FILE = "provenance.json"
REQUIRED_COLUMNS = ("role", "n_collaborators", "alpha", "latency_ms", "ap50", "ap70",
                    "ap50_se", "ap70_se")
REQUIRED_PROVENANCE = ("sha256", "join_mae", "seed", "model_sha256", "n_scenes",
                       "code_version", "date", "join_rule")
MAX_COLLABORATORS = 4
JOIN_RULES = ("first_order", "second_order", "second_order_delivered", "effective_count",
              "mitigated_count", "uniform")
COUNT_RULES = ("effective_count", "mitigated_count")  # read cells on the baseline curve


def default_path() -> Path:
    """Directory of the table shipped with the package."""
    return Path(str(resources.files("scjax") / "data" / "ap_table_default"))


def sha256_of(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@dataclasses.dataclass(frozen=True)
class _Grid:
    """Probe cells of one join rule as dense arrays (built once on load)."""

    n_values: np.ndarray  # [N] n_collaborators
    distance_m: np.ndarray  # [D] bin centres
    alpha: np.ndarray  # [A]
    latency_ms: np.ndarray  # [L]
    probe: np.ndarray  # [2, N, D, A, L] (ap50, ap70); NaN where not measured
    baseline: np.ndarray  # [2, N + 1] indexed by n (0..4)
    eps: np.ndarray | None  # [2, N, 1, A, L] pairwise interaction per pair (second order)
    harm_cap: np.ndarray | None = None  # [2] largest AP loss below the ego alone (count rule)


class APTable:
    """A loaded AP lookup table: ``frame`` (tidy cells), ``provenance`` and ``path``."""

    def __init__(self, frame: pd.DataFrame, provenance: dict, path: Path):
        self.frame = frame
        self.provenance = provenance
        self.path = path
        self.join_rule = provenance.get("join_rule", "first_order")
        if self.join_rule not in JOIN_RULES:
            raise TableError(f"{path}: unknown join_rule {self.join_rule!r} in provenance")
        self._grid = _build_grid(frame, path, self.join_rule)

    def __repr__(self):
        return (f"APTable(path={str(self.path)!r}, cells={len(self.frame)}, "
                f"join_rule={self.join_rule!r}, join_mae={self.provenance.get('join_mae')})")

    @property
    def alpha_range(self) -> tuple[float, float]:
        return float(self._grid.alpha[0]), float(self._grid.alpha[-1])

    @property
    def latency_range_ms(self) -> tuple[float, float]:
        return float(self._grid.latency_ms[0]), float(self._grid.latency_ms[-1])

    @property
    def distance_range_m(self) -> tuple[float, float]:
        lo = float(self.frame["distance_lo_m"].min()) if "distance_lo_m" in self.frame else 0.0
        hi = float(self.frame["distance_hi_m"].max()) if "distance_hi_m" in self.frame else np.inf
        return lo, hi

    def predict(self, *, fused, alpha, latency_ms, distance_m, clamp_latency: bool = False):
        """AP (IoU 0.5, IoU 0.7) of each geometry's fused configuration.

        Args:
            fused: ``[G, K]`` bool, collaborators the ego fuses (K <= 4, nearest first).
            alpha: ``[G, K]`` compression ratio in [0, 1] (1 = uncompressed).
            latency_ms: ``[G, K]`` data age >= 0, milliseconds.
            distance_m: ``[G, K]`` collaborator-to-ego distance, metres.
            clamp_latency: take ages beyond the table's largest one (``inf`` included) as
                that one (the collaborator's data is then at least as stale as the stalest
                measured); off by default, so such a query raises.

        Only the fused entries are checked and used. Returns two float64 arrays ``[G]``.

        Raises:
            TableError: a fused entry is outside the table's range (names the field).
        """
        fused = np.asarray(fused, bool)
        if fused.ndim != 2 or fused.shape[1] > MAX_COLLABORATORS:
            raise TableError(f"fused must be [G, K] with K <= {MAX_COLLABORATORS}, "
                             f"got shape {fused.shape} (table {self.path})")
        arrs = {}
        for name, val in (("alpha", alpha), ("latency_ms", latency_ms),
                          ("distance_m", distance_m)):
            a = np.broadcast_to(np.asarray(val, float), fused.shape)
            ok = np.isfinite(a)
            if clamp_latency and name == "latency_ms":
                ok = ok | (a == np.inf)  # never delivered in time: as stale as it gets
            bad = fused & ~ok
            if bad.any():
                raise TableError(f"{name} must be finite where fused, got {a[bad][0]!r}")
            arrs[name] = np.where(fused, a, 0.0)
        g = self._grid
        self._check_range("alpha", arrs["alpha"], fused, g.alpha[0], g.alpha[-1])
        lat = arrs["latency_ms"]
        if clamp_latency:
            self._check_range("latency_ms", lat, fused, g.latency_ms[0], np.inf)
            lat = np.minimum(lat, g.latency_ms[-1])
        else:
            self._check_range("latency_ms", lat, fused, g.latency_ms[0], g.latency_ms[-1])
        d_lo, d_hi = self.distance_range_m
        self._check_range("distance_m", arrs["distance_m"], fused, d_lo, d_hi)
        if self.join_rule in ("second_order_delivered", *COUNT_RULES):
            fused = fused & (arrs["alpha"] > 0.0)  # nothing fits the budget: not fused at all
        n = fused.sum(axis=1)
        if self.join_rule == "uniform":
            return self._predict_uniform(fused, n, arrs["alpha"], lat)
        if self.join_rule == "effective_count":
            return self._predict_effective_count(fused, n, arrs["alpha"], lat,
                                                 arrs["distance_m"])
        if self.join_rule == "mitigated_count":
            return self._predict_mitigated_count(fused, n, arrs["alpha"], lat,
                                                 arrs["distance_m"])
        return self._predict_first_order(fused, n, arrs["alpha"], lat, arrs["distance_m"])

    def _finish(self, out):
        """``[2, G]`` (AP@0.5, AP@0.7) clipped to [0, 1] -> two float64 arrays ``[G]``."""
        if np.isnan(out).any():
            raise TableError(f"table {self.path}: a queried cell is missing (NaN)")
        out = np.clip(out, 0.0, 1.0)
        return out[0].astype(np.float64), out[1].astype(np.float64)

    def _check_range(self, name, a, fused, lo, hi):
        bad = fused & ((a < lo - 1e-9) | (a > hi + 1e-9))
        if bad.any():
            raise TableError(f"{name}={a[bad][0]!r} is outside the table's range [{lo}, {hi}] "
                             f"(table {self.path})")

    def _n_index(self, n):
        g = self._grid
        want = np.maximum(n, 1)
        n_idx = np.minimum(np.searchsorted(g.n_values, want), len(g.n_values) - 1)
        bad = (g.n_values[n_idx] != want) & (n > 0)
        if bad.any():
            raise TableError(f"table {self.path} has no cells for n_collaborators="
                             f"{int(n[bad][0])} (it holds {g.n_values.tolist()})")
        return n_idx

    def _predict_first_order(self, fused, n, alpha, lat, dist):
        g = self._grid
        base = g.baseline[:, n]  # [2, G]
        n_idx = self._n_index(n)
        probe = _interp3(g.probe, np.broadcast_to(n_idx[:, None], fused.shape),
                         (g.distance_m, dist), (g.alpha, alpha), (g.latency_ms, lat))  # [2, G, K]
        delta = np.where(fused[None], probe - base[..., None], 0.0).sum(axis=-1)
        if g.eps is not None:
            delta = delta + _pair_term(g.eps, n_idx, fused, alpha, lat, g)
        return self._finish(base + delta)

    def _predict_effective_count(self, fused, n, alpha, lat, dist):
        g = self._grid
        n_idx = self._n_index(n)
        probe = _interp3(g.probe, np.broadcast_to(n_idx[:, None], fused.shape),
                         (g.distance_m, dist), (g.alpha, alpha), (g.latency_ms, lat))  # [2, G, K]
        out = []
        for m in range(2):
            b, cap = g.baseline[m], g.harm_cap[m]
            # each fused collaborator's worth in clean random collaborators: the probe cell
            # (it and n - 1 clean ones) read as a point on the baseline curve B(count)
            w = _count_of_ap(probe[m], b, cap) - (n[:, None] - 1)
            count = np.where(fused, w, 0.0).sum(axis=-1)
            out.append(_ap_of_count(count, b, cap))
        out = np.stack(out)
        if g.eps is not None:
            out = out + _pair_term(g.eps, n_idx, fused, alpha, lat, g)
        return self._finish(out)

    def _predict_mitigated_count(self, fused, n, alpha, lat, dist):
        g = self._grid
        n_idx = np.broadcast_to(self._n_index(n)[:, None], fused.shape)  # row n - 1
        n_top = len(g.n_values)  # rows 1..N (checked on load)
        probe = _interp3(g.probe, None, (g.distance_m, dist), (g.alpha, alpha),
                         (g.latency_ms, lat))  # [2, N, G, K], every row
        out = []
        for m in range(2):
            b, cap = g.baseline[m], g.harm_cap[m]
            rows = np.arange(n_top)[:, None, None]
            worth = _count_of_ap(probe[m], b, cap) - rows  # [N, G, K]: w_k(row)
            help_ = np.where(fused, np.maximum(_at_row(worth, n_idx + 1.0, axis=0), 0.0), 0.0)
            row = 1.0 + help_.sum(axis=-1, keepdims=True) - help_
            w = _at_row(worth, row, axis=0)
            out.append(_ap_of_count(np.where(fused, w, 0.0).sum(axis=-1), b, cap))
        return self._finish(np.stack(out))

    def _predict_uniform(self, fused, n, alpha, lat):
        g = self._grid
        cnt = np.maximum(n, 1)
        a = np.where(n > 0, (alpha * fused).sum(1) / cnt, 1.0)
        t = np.where(n > 0, (lat * fused).sum(1) / cnt, 0.0)
        n_idx = self._n_index(n)
        vals = _interp3(g.probe, n_idx, (g.distance_m, np.zeros_like(a)), (g.alpha, a),
                        (g.latency_ms, t))
        return self._finish(np.where(n[None] > 0, vals, g.baseline[:, np.zeros_like(n)]))


def _pair_term(eps_grid, n_idx, fused, alpha, lat, g):
    """sum_{j<k} I_jk, I_jk = -sqrt(e_j e_k) for negative eps (+sqrt for positive): [2, G]."""
    eps = _interp3(eps_grid, np.broadcast_to(n_idx[:, None], fused.shape),
                   (np.zeros(1), np.zeros(fused.shape)), (g.alpha, alpha),
                   (g.latency_ms, lat))  # [2, G, K]
    eps = np.where(fused[None], eps, 0.0)
    neg, pos = np.sqrt(np.maximum(-eps, 0.0)), np.sqrt(np.maximum(eps, 0.0))
    pair = lambda v: (v.sum(-1) ** 2 - (v**2).sum(-1)) / 2  # noqa: E731 - sum_{j<k} v_j v_k
    return pair(pos) - pair(neg)


def _ap_of_count(count, b, cap):
    """The baseline curve B(count): piecewise linear through B_0..B_4 (extended linearly
    above 4); below 0 (harmful collaborators) a loss that saturates at ``cap``,
    B_0 - cap (1 - exp(s count / cap)), s = B_1 - B_0 (slope continuous at 0)."""
    b = b[np.isfinite(b)]  # rows 0..max n of the table
    counts = np.arange(len(b), dtype=float)
    s = b[1] - b[0]
    neg = b[0] - cap * (1.0 - np.exp(s * np.minimum(count, 0.0) / cap))
    return np.where(count >= 0, _piecewise_linear(count, counts, b), neg)


def _count_of_ap(ap, b, cap):
    """Inverse of :func:`_ap_of_count` (losses beyond the cap read as the cap)."""
    b = b[np.isfinite(b)]
    counts = np.arange(len(b), dtype=float)
    s = b[1] - b[0]
    frac = np.clip((b[0] - ap) / cap, 0.0, 1.0 - 1e-6)
    return np.where(ap >= b[0], _piecewise_linear(ap, b, counts), cap / s * np.log1p(-frac))


def _uniform_model(arr_i, b, cap, n):
    """Count-rule AP of n collaborators all at one quality (distance-averaged worth).

    arr_i ``[D, A, L]`` (one row of probe cells), cap a scalar or ``[C]`` -> ``[..., A, L]``.
    """
    c = np.asarray(cap, float)[..., None, None, None]
    return _ap_of_count(n * np.nanmean(_count_of_ap(arr_i, b, c) - (n - 1), axis=-3), b,
                        c[..., 0])


def _uniform_model_mitigated(arr_m, b, cap, n):
    """Mitigated-count AP of n collaborators all at one quality, mean field over distance:
    each one read at row 1 + (n - 1) * mean_d max(0, w(n)).

    arr_m ``[N, D, A, L]`` (rows 1..N), cap a scalar or ``[C]`` -> ``[..., A, L]``.
    """
    c = np.asarray(cap, float)[..., None, None, None, None]
    rows = np.arange(1, arr_m.shape[0] + 1)[:, None, None, None]
    w = np.nanmean(_count_of_ap(arr_m, b, c) - (rows - 1), axis=-3)  # [..., N, A, L]
    help_ = np.nanmean(np.maximum(_count_of_ap(arr_m[n - 1], b, c[..., 0]) - (n - 1), 0.0),
                       axis=-3)  # [..., A, L]
    return _ap_of_count(n * _at_row(w, 1.0 + (n - 1) * help_, axis=-3), b, c[..., 0, 0])


def _at_row(w, row, *, axis):
    """w (a quantity per probe row 1..N along ``axis``) at the fractional rows ``row``
    (clipped to [1, N]), linear between neighbouring rows; ``row`` has w's shape without
    ``axis``."""
    n_top = w.shape[axis]
    row = np.clip(row, 1.0, n_top)
    lo = np.minimum(np.floor(row).astype(int), max(n_top - 1, 1))  # rows lo, lo + 1 (1-based)
    frac = row - lo
    hi = np.minimum(lo, n_top - 1)
    take = lambda i: np.squeeze(  # noqa: E731
        np.take_along_axis(w, np.expand_dims(i, axis), axis), axis)
    return (1.0 - frac) * take(lo - 1) + frac * take(hi)


def _piecewise_linear(x, xs, ys):
    """Piecewise-linear y(x) through the points (xs, ys), xs increasing, extended linearly
    beyond both ends with the end segments' slopes."""
    i = np.clip(np.searchsorted(xs, x, side="right") - 1, 0, len(xs) - 2)
    return ys[i] + (x - xs[i]) * (ys[i + 1] - ys[i]) / (xs[i + 1] - xs[i])


def _axis_weights(grid, x):
    """Lower index and weight of x on a sorted grid, clamped to the grid's ends."""
    if len(grid) == 1:
        return np.zeros(x.shape, int), np.zeros(x.shape)
    xc = np.clip(x, grid[0], grid[-1])
    i = np.clip(np.searchsorted(grid, xc, side="right") - 1, 0, len(grid) - 2)
    w = (xc - grid[i]) / (grid[i + 1] - grid[i])
    return i, w


def _interp3(arr, n_idx, *axes):
    """Multilinear interpolation of arr [2, N, D, A, L] at n_idx and three (grid, x) axes;
    ``n_idx=None``: at every row n, ``[2, N, ...]`` (the weights computed once)."""
    (gd, xd), (ga, xa), (gl, xl) = axes
    idx, wts = zip(*(_axis_weights(g, x) for g, x in ((gd, xd), (ga, xa), (gl, xl))),
                   strict=True)
    out = 0.0
    for corner in range(8):
        bits = [(corner >> b) & 1 for b in range(3)]
        ii = [np.minimum(i + b, s - 1) for i, b, s in zip(idx, bits, arr.shape[2:], strict=True)]
        w = np.ones(xd.shape)
        for wt, b in zip(wts, bits, strict=True):
            w = w * (wt if b else 1.0 - wt)
        out = out + w * (arr[:, :, ii[0], ii[1], ii[2]] if n_idx is None
                         else arr[:, n_idx, ii[0], ii[1], ii[2]])
    return out


def _build_grid(frame: pd.DataFrame, path: Path, join_rule: str) -> _Grid:
    missing = [c for c in REQUIRED_COLUMNS if c not in frame.columns]
    if missing:
        raise TableError(f"{path}: missing columns {missing}")
    base = frame[frame["role"] == "baseline"]
    probe = frame[frame["role"] == "probe"]
    if probe.empty:
        raise TableError(f"{path}: no probe rows")
    baseline = np.full((2, MAX_COLLABORATORS + 1), np.nan)
    for _, r in base.iterrows():
        baseline[:, int(r["n_collaborators"])] = r["ap50"], r["ap70"]
    if np.isnan(baseline[:, 0]).any():
        raise TableError(f"{path}: missing the n_collaborators=0 baseline row")
    if join_rule != "uniform":
        if "distance_lo_m" not in frame or "distance_hi_m" not in frame:
            raise TableError(f"{path}: missing columns ['distance_lo_m', 'distance_hi_m']")
        centre = 0.5 * (probe["distance_lo_m"] + probe["distance_hi_m"])
    else:
        centre = pd.Series(0.0, index=probe.index)
    n_vals = np.sort(probe["n_collaborators"].astype(int).unique())
    d_vals = np.sort(centre.unique())
    a_vals = np.sort(probe["alpha"].astype(float).unique())
    l_vals = np.sort(probe["latency_ms"].astype(float).unique())
    arr = np.full((2, len(n_vals), len(d_vals), len(a_vals), len(l_vals)), np.nan)
    ni = np.searchsorted(n_vals, probe["n_collaborators"].astype(int))
    di = np.searchsorted(d_vals, centre)
    ai = np.searchsorted(a_vals, probe["alpha"].astype(float))
    li = np.searchsorted(l_vals, probe["latency_ms"].astype(float))
    arr[0, ni, di, ai, li] = probe["ap50"].to_numpy(float)
    arr[1, ni, di, ai, li] = probe["ap70"].to_numpy(float)
    if join_rule != "uniform" and np.isnan(baseline[:, n_vals]).any():
        raise TableError(f"{path}: missing baseline rows for n_collaborators in {list(n_vals)}")
    if join_rule in COUNT_RULES:
        n_top = int(n_vals.max())
        if join_rule == "mitigated_count" and not np.array_equal(n_vals, np.arange(1, n_top + 1)):
            raise TableError(f"{path}: the mitigated_count rule needs probe rows for "
                             f"n_collaborators=1..{n_top}, got {n_vals.tolist()}")
        if not (np.diff(baseline[:, :n_top + 1], axis=1) > 0).all():
            raise TableError(f"{path}: the {join_rule} rule needs baseline rows for "
                             f"n_collaborators=0..{n_top} with AP rising in n, got "
                             f"{baseline[:, :n_top + 1].round(4).tolist()}")
        baseline[:, n_top + 1:] = np.nan
    cap = None
    if join_rule == "effective_count":
        cap = _fit_harm_cap(frame, arr, baseline, n_vals, a_vals, l_vals, path,
                            lambda arr_m, i, b, c, n: _uniform_model(arr_m[i], b, c, n))
    if join_rule == "mitigated_count":
        cap = _fit_harm_cap(frame, arr, baseline, n_vals, a_vals, l_vals, path,
                            lambda arr_m, i, b, c, n: _uniform_model_mitigated(arr_m, b, c, n))
        return _Grid(n_vals, d_vals, a_vals, l_vals, arr, baseline, None, cap)
    eps = None
    if join_rule in ("second_order", "second_order_delivered", "effective_count"):
        paired = join_rule != "second_order"
        uni = frame[frame["role"] == "uniform"]
        eps = np.zeros((2, len(n_vals), 1, len(a_vals), len(l_vals)))
        for i, n in enumerate(n_vals):
            if n < 2:
                continue
            u = uni[uni["n_collaborators"] == n]
            grid = np.full((2, len(a_vals), len(l_vals)), np.nan)
            ua = np.searchsorted(a_vals, u["alpha"].astype(float))
            ul = np.searchsorted(l_vals, u["latency_ms"].astype(float))
            ok = (ua < len(a_vals)) & (ul < len(l_vals))
            grid[0, ua[ok], ul[ok]] = u["ap50"].to_numpy(float)[ok]
            grid[1, ua[ok], ul[ok]] = u["ap70"].to_numpy(float)[ok]
            if np.isnan(grid).any():
                raise TableError(f"{path}: the second-order rule needs role='uniform' rows for "
                                 f"n_collaborators={n} at every alpha and latency_ms")
            p_mean = np.nanmean(arr[:, i], axis=1)  # mean over distance bins
            if paired:
                # differences within each cell group's own scenes: the uniform cells and the
                # probe cells are referenced to their own clean cell (alpha = 1, age 0), so
                # the sampling offset between scene sets does not enter eps
                a1, l0 = np.searchsorted(a_vals, 1.0), np.searchsorted(l_vals, 0.0)
                if a1 >= len(a_vals) or a_vals[a1] != 1.0 or l_vals[l0] != 0.0:
                    raise TableError(f"{path}: the {join_rule} rule needs cells at alpha=1 "
                                     "and latency_ms=0")
                if join_rule == "effective_count":
                    # the count rule's own prediction for the uniform cells, distance-averaged
                    model = np.stack([_uniform_model(arr[m, i], baseline[m], cap[m], n)
                                      for m in range(2)])
                else:
                    model = baseline[:, n][:, None, None] + n * (p_mean - baseline[:, n][:, None, None])
                u_ref = grid[:, a1, l0][:, None, None]
                m_ref = model[:, a1, l0][:, None, None]
                eps[:, i, 0] = ((grid - u_ref) - (model - m_ref)) / (n * (n - 1) / 2)
                eps[:, i, 0, a_vals == 0.0] = 0.0  # a collaborator that delivers nothing is absent
            else:
                b = baseline[:, n][:, None, None]
                eps[:, i, 0] = (grid - b - n * (p_mean - b)) / (n * (n - 1) / 2)
    return _Grid(n_vals, d_vals, a_vals, l_vals, arr, baseline, eps, cap)


def _fit_harm_cap(frame, arr, baseline, n_vals, a_vals, l_vals, path, model):
    """Saturation of the loss below the ego alone, [2]: least squares over the uniform cells
    (each referenced to its own clean cell) of the count rule's prediction for them,
    ``model(arr_m [N, D, A, L], row index, baseline, caps [C], n) -> [C, A, L]``."""
    uni = frame[frame["role"] == "uniform"]
    caps = np.geomspace(0.01, 1.0, 241)
    out = np.empty(2)
    for m, col in enumerate(("ap50", "ap70")):
        sse = np.zeros(len(caps))
        for i, n in enumerate(n_vals):
            u = uni[uni["n_collaborators"] == n]
            if n < 2 or u.empty:
                continue
            grid = np.full((len(a_vals), len(l_vals)), np.nan)
            grid[np.searchsorted(a_vals, u["alpha"].astype(float)),
                 np.searchsorted(l_vals, u["latency_ms"].astype(float))] = u[col].to_numpy(float)
            a1, l0 = np.searchsorted(a_vals, 1.0), np.searchsorted(l_vals, 0.0)
            rel = grid - grid[a1, l0]
            mod = model(arr[m], i, baseline[m], caps, n)  # [C, A, L], every cap at once
            sse += np.nansum((mod - mod[:, a1, l0][:, None, None] - rel) ** 2, axis=(1, 2))
        if not sse.any():
            raise TableError(f"{path}: the count rules need role='uniform' rows")
        out[m] = caps[np.argmin(sse)]
    return out


def from_frame(frame: pd.DataFrame, provenance: dict, path: str | Path = "<memory>") -> APTable:
    """A table from an in-memory frame (the builder validates the join rule with it)."""
    return APTable(frame, dict(provenance), Path(path))


def load(name_or_path: str | Path = "default") -> APTable:
    """Load a table: ``"default"`` (shipped), or a table directory / its ``table.csv``.

    The checksum of ``table.csv`` must match ``provenance["sha256"]``.

    Raises:
        TableError: unknown name / missing file, checksum mismatch, missing columns or
            provenance fields (the message names the file and the field).
    """
    if str(name_or_path) == "default":
        root = default_path()
    else:
        p = Path(name_or_path)
        if p.suffix == ".csv":
            root = p.parent
        elif p.is_dir():
            root = p
        else:
            raise TableError(f"unknown AP table {str(name_or_path)!r}: not 'default', "
                             "a table directory or a table.csv")
    table_path, prov_path = root / TABLE_FILE, root / PROVENANCE_FILE
    for f in (table_path, prov_path):
        if not f.is_file():
            raise TableError(f"AP table file {f} does not exist")
    try:
        prov = json.loads(prov_path.read_text())
    except json.JSONDecodeError as exc:
        raise TableError(f"{prov_path}: not valid JSON ({exc})") from exc
    missing = [k for k in REQUIRED_PROVENANCE if k not in prov]
    if missing:
        raise TableError(f"{prov_path}: missing provenance fields {missing}")
    digest = sha256_of(table_path)
    if digest != prov["sha256"]:
        raise TableError(f"{table_path}: checksum mismatch (sha256 {digest}, provenance "
                         f"says {prov['sha256']})")
    frame = pd.read_csv(table_path)
    return APTable(frame, prov, table_path)


def write(frame: pd.DataFrame, provenance: dict, out_dir: str | Path) -> Path:
    """Write ``table.csv`` and ``provenance.json`` (with the table's sha256) to out_dir."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table_path = out / TABLE_FILE
    frame.to_csv(table_path, index=False, float_format="%.6g")
    prov = dict(provenance, sha256=sha256_of(table_path))
    (out / PROVENANCE_FILE).write_text(json.dumps(prov, indent=2, sort_keys=True) + "\n")
    return table_path
