"""Join rule ``mitigated_count``: each fused collaborator counted in clean random
collaborators, read at the probe row its others' help matches.

A collaborator that delivers nothing (alpha = 0: not even the codec's smallest rung fits)
is not fused, so n counts the collaborators with alpha > 0. Collaborator k of quality
q_k = (d_k, alpha_k, tau_k) is worth, read from the probe cells of row m (it plus m - 1
clean random collaborators),

    w_k(m) = B^-1(P_m(q_k)) - (m - 1)

clean random collaborators (its probe cell read as a point on the baseline curve B, see
:mod:`~scjax.ap_table.rules.count_curve`), linear in m between the measured rows. The row
is the one whose m - 1 clean random others bring what this configuration's others bring,

    m_k = clip(1 + sum_{j != k} max(0, w_j(n)), 1, N),   AP = B(sum_k w_k(m_k)).

Reading: the fusion pools the collaborators' evidence, so a stale or garbled
collaborator's false evidence is diluted by the correct evidence the others bring near it.
A probe cell of row n holds its probe with n - 1 clean random others (about n - 1
collaborators' worth of correct evidence); a configuration whose others are far (worth
~0) or stale (worth < 0, counted as bringing nothing) gives less of that help, so its
collaborators are read from a lower row, down to the probe alone (m = 1). The rule is
exact for a single collaborator. Fitted: only the harm cap H of B (one per IoU), by least
squares of the rule's mean-field prediction for the uniform cells, each referenced to the
clean uniform cell of its own row (alpha = 1, age 0).

Needs probe rows n = 1..N, clean baselines 0..N rising in n, and uniform cells.
"""

from __future__ import annotations

import dataclasses
import threading
from typing import ClassVar

import numpy as np

from scjax.ap_table.grid import Cells
from scjax.ap_table.rules.base import Query
from scjax.ap_table.rules.count_curve import BaselineCurve, at_row
from scjax.ap_table.rules.mitigated_combine import combine
from scjax.ap_table.rules.probe_worth import probe_worth
from scjax.errors import TableError

__all__ = ["HARM_CAPS", "MitigatedCount", "check_count_baselines", "uniform_prediction"]

HARM_CAPS = np.geomspace(0.01, 1.0, 241)  # candidate caps of the least-squares fit


def check_count_baselines(cells: Cells, rule: str) -> np.ndarray:
    """The clean baselines ``[2, MAX + 1]`` a count rule reads (NaN above the largest probe
    row), checked: measured for n = 0..N and rising in n.

    Raises:
        TableError: a baseline row is missing, or AP does not rise with n (names both).
    """
    n_top = int(cells.n_values.max())
    base = cells.baseline.copy()
    missing = np.flatnonzero(np.isnan(base[:, :n_top + 1]).any(axis=0))
    if len(missing):
        raise TableError(f"{cells.source}: the {rule} rule needs the clean baseline row "
                         f"n_collaborators={int(missing[0])} (rows 0..{n_top})")
    if not (np.diff(base[:, :n_top + 1], axis=1) > 0).all():
        raise TableError(f"{cells.source}: the {rule} rule needs baseline rows for "
                         f"n_collaborators=0..{n_top} with AP rising in n, got "
                         f"{base[:, :n_top + 1].round(4).tolist()}")
    base[:, n_top + 1:] = np.nan
    return base


def uniform_prediction(probe_m: np.ndarray, baseline_m: np.ndarray, caps, n: int) -> np.ndarray:
    """The rule's AP of n collaborators all at one quality, mean field over distance: each
    read at row 1 + (n - 1) mean_d max(0, w(n)), worth averaged over the distance bins.

    probe_m ``[N, D, A, L]`` (one IoU, rows 1..N), caps a scalar or ``[C]`` ->
    ``[..., A, L]``.
    """
    c = np.asarray(caps, float)[..., None, None, None, None]
    rows = np.arange(1, probe_m.shape[0] + 1)[:, None, None, None]
    w = np.nanmean(BaselineCurve(baseline_m, c).count_of_ap(probe_m) - (rows - 1),
                   axis=-3)  # [..., N, A, L]
    help_ = np.nanmean(np.maximum(BaselineCurve(baseline_m, c[..., 0]).count_of_ap(
        probe_m[n - 1]) - (n - 1), 0.0), axis=-3)  # [..., A, L]
    return BaselineCurve(baseline_m, c[..., 0, 0]).ap_of_count(
        n * at_row(w, 1.0 + (n - 1) * help_, axis=-3))


def fit_harm_cap(cells: Cells, baseline: np.ndarray, model, rule: str) -> np.ndarray:
    """Harm cap ``[2]`` (AP@0.5, AP@0.7): the candidate of :data:`HARM_CAPS` that minimises
    the squared error of ``model(probe_m, baseline_m, caps, n) -> [C, A, L]`` against the
    uniform cells, both referenced to their row's clean cell (alpha = 1, age 0).

    Raises:
        TableError: no uniform cells, or a row's clean uniform cell is missing.
    """
    rows = [i for i, n in enumerate(cells.n_values)
            if n >= 2 and not np.isnan(cells.uniform[:, i]).all()]
    if not rows:
        raise TableError(f"{cells.source}: the {rule} rule needs role='uniform' rows "
                         "(n_collaborators >= 2)")
    a1, l0 = cells.grid_index(alpha=1.0, latency_ms=0.0)
    out = np.empty(cells.probe.shape[0])  # one per metric
    axes = (cells.n_values, cells.alpha, cells.latency_ms, cells.probe.shape[1:])
    for m in range(len(out)):
        key = (model, tuple(rows), *(a.tobytes() for a in axes[:3]), axes[3],
               *(a.tobytes() for a in (cells.probe[m], cells.uniform[m], baseline[m])))
        with _FITTED_LOCK:
            cap = _FITTED.get(key)
        if cap is not None:
            out[m] = cap
            continue
        sse = np.zeros(len(HARM_CAPS))
        for i in rows:
            n = int(cells.n_values[i])
            grid = cells.uniform[m, i]
            if np.isnan(grid[a1, l0]):
                raise TableError(f"{cells.source}: the {rule} rule needs the uniform cell "
                                 f"n_collaborators={n} alpha=1 latency_ms=0 (the reference "
                                 "of that row's uniform cells)")
            rel = grid - grid[a1, l0]
            mod = model(cells.probe[m], baseline[m], HARM_CAPS, n)  # [C, A, L]
            sse += np.nansum((mod - mod[:, a1, l0][:, None, None] - rel) ** 2, axis=(1, 2))
        out[m] = HARM_CAPS[np.argmin(sse)]
        with _FITTED_LOCK:
            _FITTED[key] = out[m]
            while len(_FITTED) > _FITTED_MAX:
                _FITTED.pop(next(iter(_FITTED)))
    return out


#: Fitted caps by everything a metric's fit reads (the model, the rows it fits, the grid
#: and that metric's probe, uniform and baseline cells): a table's AP rule, its BEV rule
#: (the BEV IoU's cells twice) and the rule of all three metrics at once fit seven
#: metrics' cells of which three differ, 0.05 s each (docs/performance.md).
_FITTED: dict = {}
_FITTED_MAX = 64
_FITTED_LOCK = threading.Lock()


@dataclasses.dataclass(frozen=True, eq=False)
class MitigatedCount:
    """The fitted rule: ``cells``, the checked ``baseline`` ``[2, MAX + 1]`` and the
    ``harm_cap`` ``[2]`` (AP@0.5, AP@0.7) of the baseline curve."""

    name: ClassVar[str] = "mitigated_count"
    binned_distance: ClassVar[bool] = True
    #: Fits and predicts cells of any number of metrics (the table reads all three at once).
    any_metrics: ClassVar[bool] = True

    cells: Cells
    baseline: np.ndarray
    harm_cap: np.ndarray

    @classmethod
    def fit(cls, cells: Cells) -> MitigatedCount:
        n_top = int(cells.n_values.max())
        if not np.array_equal(cells.n_values, np.arange(1, n_top + 1)):
            raise TableError(f"{cells.source}: the mitigated_count rule needs probe rows for "
                             f"n_collaborators=1..{n_top}, got {cells.n_values.tolist()}")
        base = check_count_baselines(cells, cls.name)
        return cls(cells, base, fit_harm_cap(cells, base, uniform_prediction, cls.name))

    def predict(self, query: Query) -> np.ndarray:
        """``[2, G]`` AP of the query's configurations (see the module docstring): each
        fused link's worth at every probe row (:func:`.probe_worth.probe_worth`), then each
        geometry's rows, worths and curve (:func:`.mitigated_combine.combine`), both
        compiled, with the NumPy references' bits."""
        fused = query.fused & (query.alpha > 0.0)  # nothing fits the budget: not fused at all
        row_n = self.cells.row_index(fused.sum(axis=1)) + 1.0  # [G] the configuration's row n
        # per-collaborator work on the fused entries only, addressed by their flat index
        # into [G, K] (one index array gathers faster than a (g, k) pair)
        flat = np.flatnonzero(fused)
        worth = probe_worth(self.cells.probe_interpolator, self.baseline, self.harm_cap, *(
            np.take(a, flat) for a in (query.distance_m, query.alpha, query.latency_ms)))
        return combine(worth, fused, row_n, self.baseline, self.harm_cap)
