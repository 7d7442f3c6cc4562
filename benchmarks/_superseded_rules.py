"""Join rules earlier AP tables used, kept for the benchmarks that still compare them
(``perception_join.py``, ``ap_table_sensitivity.py``). No table the library reads uses
them; each implements :class:`scjax.ap_table.rules.base.JoinRule` and is passed by class:
``scjax.ap_table.from_frame(frame, provenance, path, join_rule=EffectiveCount)``. They
build on the library's ``second_order`` rule (:mod:`scjax.ap_table.rules.second_order`,
which the builder records for small noisy tables).

``first_order``
    AP = B_n + sum_k (P_n(q_k) - B_n): ``second_order`` without the pairwise term.
``second_order_delivered``
    ``second_order`` with n counting only collaborators that deliver (alpha > 0) and the
    uniform cells referenced to their own clean cell (alpha = 1, age 0):
    eps_n = [(U_n(a, t) - U_n(1, 0)) - (M_n(a, t) - M_n(1, 0))] / C(n, 2), M_n the first
    order's prediction for the uniform cells; eps_n = 0 at alpha = 0.
``effective_count``
    the delivered n; every collaborator read at row n as w_k = B^-1(P_n(q_k)) - (n - 1)
    clean random collaborators on the baseline curve, AP = B(sum_k w_k) + the pairwise
    term, whose M_n is this count rule's own mean-field prediction; the harm cap of B
    fitted to the uniform cells. ``effective_count_first``: without the pairwise term.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from scjax.ap_table.grid import Cells, Interpolator
from scjax.ap_table.rules.base import Query
from scjax.ap_table.rules.count_curve import BaselineCurve
from scjax.ap_table.rules.mitigated_count import check_count_baselines, fit_harm_cap
from scjax.ap_table.rules.second_order import SecondOrder, at_rows

__all__ = ["RULES", "EffectiveCount", "EffectiveCountFirst", "FirstOrder",
           "SecondOrderDelivered"]


def _uniform_model(probe_mi, baseline_m, caps, n):
    """Effective-count AP of n collaborators all at one quality (worth averaged over the
    distance bins): probe_mi ``[D, A, L]`` (one IoU, row n), caps a scalar or ``[C]``."""
    c = np.asarray(caps, float)[..., None, None, None]
    w = np.nanmean(BaselineCurve(baseline_m, c).count_of_ap(probe_mi) - (n - 1), axis=-3)
    return BaselineCurve(baseline_m, c[..., 0]).ap_of_count(n * w)


def _paired_interactions(cells: Cells, baseline, model) -> Interpolator:
    """eps_n from the uniform cells and ``model(i, n) -> [2, A, L]`` (the rule's prediction
    for them), both referenced to their clean cell."""
    eps = np.zeros((2, len(cells.n_values), 1, len(cells.alpha), len(cells.latency_ms)))
    for i, n in enumerate(cells.n_values):
        if n < 2:
            continue
        grid = SecondOrder.uniform_row(cells, i)
        a1, l0 = cells.grid_index(alpha=1.0, latency_ms=0.0)
        mod = model(i, n)
        u_ref, m_ref = grid[:, a1, l0][:, None, None], mod[:, a1, l0][:, None, None]
        eps[:, i, 0] = ((grid - u_ref) - (mod - m_ref)) / (n * (n - 1) / 2)
        eps[:, i, 0, cells.alpha == 0.0] = 0.0  # delivers nothing: absent
    return Interpolator.of(eps, (np.zeros(1), cells.alpha, cells.latency_ms))


class FirstOrder(SecondOrder):
    name: ClassVar[str] = "first_order"

    @classmethod
    def fit(cls, cells: Cells):
        return cls(cells, cls.checked_baseline(cells), None)


class SecondOrderDelivered(SecondOrder):
    name: ClassVar[str] = "second_order_delivered"
    drops_undelivered: ClassVar[bool] = True

    @classmethod
    def interactions(cls, cells: Cells, baseline) -> Interpolator:
        def first_order(i, n):
            b = baseline[:, n][:, None, None]
            return b + n * (np.nanmean(cells.probe[:, i], axis=1) - b)

        return _paired_interactions(cells, baseline, first_order)


class EffectiveCount(SecondOrder):
    name: ClassVar[str] = "effective_count"
    drops_undelivered: ClassVar[bool] = True
    pairwise: ClassVar[bool] = True

    @classmethod
    def fit(cls, cells: Cells):
        base = check_count_baselines(cells, "effective_count")

        def model(probe_m, baseline_m, caps, n):
            return _uniform_model(probe_m[np.searchsorted(cells.n_values, n)], baseline_m,
                                  caps, n)

        cap = fit_harm_cap(cells, base, model, "effective_count")
        eps = None
        if cls.pairwise:
            eps = _paired_interactions(cells, base, lambda i, n: np.stack(
                [_uniform_model(cells.probe[m, i], base[m], cap[m], n) for m in range(2)]))
        return cls(cells, base, eps, cap)

    def predict(self, query: Query) -> np.ndarray:
        fused = self.fused_of(query)
        n = fused.sum(axis=1)
        row = self.cells.row_index(n)
        probe = at_rows(self.cells.probe_interpolator(query.distance_m, query.alpha,
                                                      query.latency_ms), row)  # [2, G, K]
        out = []
        for m in range(2):
            curve = BaselineCurve(self.baseline[m], self.harm_cap[m])
            # each collaborator's worth in clean random collaborators: its probe cell (it
            # and n - 1 clean ones) read as a point on the baseline curve
            w = curve.count_of_ap(probe[m]) - (n[:, None] - 1)
            out.append(curve.ap_of_count(np.where(fused, w, 0.0).sum(axis=-1)))
        out = np.stack(out)
        if self.eps is not None:
            out = out + self.pair_term(fused, row, query)
        return out


class EffectiveCountFirst(EffectiveCount):
    name: ClassVar[str] = "effective_count"  # the table rule it reads; no pairwise term
    pairwise: ClassVar[bool] = False


RULES = {"first_order": FirstOrder, "second_order": SecondOrder,
         "second_order_delivered": SecondOrderDelivered, "effective_count": EffectiveCount,
         "effective_count_first": EffectiveCountFirst}
