"""Join rule ``second_order``: the baseline plus each collaborator's change plus a pairwise
term, for tables whose clean baselines do not rise with every added collaborator.

The count rules read a collaborator as a point on the baseline curve, which needs the
baselines to rise in n; a small noisy table (the builder's ``--quick`` tables) may not,
and :func:`scjax.perception.build_table.choose_join_rule` records this rule for it:

    AP = B_n + sum_k (P_n(q_k) - B_n) + sum_{j<k} I_jk,
    I_jk = -sqrt(e_j e_k) for eps < 0 (+sqrt(.) for eps > 0),  e_k = |eps_n(alpha_k, tau_k)|,
    eps_n(a, t) = [U_n(a, t) - B_n - n (mean_d P_n(d, a, t) - B_n)] / C(n, 2),

with B_n the clean baseline, P_n the probe cells of row n and U_n the uniform cells (all n
collaborators at (a, t)), eps_n interpolated bilinearly in (alpha, latency). Exact for a
single collaborator. It compares the uniform cells with the baseline of other scenes, so
their sampling offset enters every pair: a rule for testing the pipeline, not for
results (``provenance["join_mae"]`` says how far it is off).
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import numpy as np

from scjax.ap_table.grid import Cells, Interpolator
from scjax.ap_table.rules.base import Query
from scjax.errors import TableError

__all__ = ["SecondOrder", "at_rows"]


def at_rows(values: np.ndarray, row: np.ndarray) -> np.ndarray:
    """``values [G, K, 2, N]`` at each geometry's probe row ``row [G]`` -> ``[2, G, K]``."""
    idx = np.broadcast_to(row[:, None, None, None], (*values.shape[:3], 1))
    return np.moveaxis(np.take_along_axis(values, idx, axis=-1)[..., 0], -1, 0)


@dataclasses.dataclass(frozen=True, eq=False)
class SecondOrder:
    """The fitted rule: ``cells``, ``baseline`` ``[2, MAX + 1]`` and ``eps``, the pairwise
    interaction per pair at a query (``[*Q, 2, N]``; None: no pairwise term)."""

    name: ClassVar[str] = "second_order"
    binned_distance: ClassVar[bool] = True
    drops_undelivered: ClassVar[bool] = False  # alpha = 0 still counts in n

    cells: Cells
    baseline: np.ndarray
    eps: Interpolator | None = None
    harm_cap: np.ndarray | None = None

    @classmethod
    def fit(cls, cells: Cells) -> SecondOrder:
        return cls(cells, cls.checked_baseline(cells), cls.interactions(cells, cells.baseline))

    @staticmethod
    def checked_baseline(cells: Cells) -> np.ndarray:
        """The baselines ``[2, MAX + 1]``, measured for every n of the probe rows.

        Raises:
            TableError: a baseline row is missing (names it).
        """
        missing = [int(n) for n in cells.n_values if np.isnan(cells.baseline[:, n]).any()]
        if missing:
            raise TableError(f"{cells.source}: the join rule needs the clean baseline row "
                             f"n_collaborators={missing[0]}")
        return cells.baseline

    @staticmethod
    def uniform_row(cells: Cells, i: int) -> np.ndarray:
        """Uniform cells ``[2, A, L]`` of probe row i, every grid point measured.

        Raises:
            TableError: one is missing.
        """
        grid = cells.uniform[:, i]
        if np.isnan(grid).any():
            raise TableError(f"{cells.source}: the second-order rule needs role='uniform' rows "
                             f"for n_collaborators={cells.n_values[i]} at every alpha and "
                             "latency_ms")
        return grid

    @classmethod
    def interactions(cls, cells: Cells, baseline: np.ndarray) -> Interpolator:
        """eps_n(alpha, latency) per pair from the uniform cells (module docstring)."""
        eps = np.zeros((2, len(cells.n_values), 1, len(cells.alpha), len(cells.latency_ms)))
        for i, n in enumerate(cells.n_values):
            if n >= 2:
                b = baseline[:, n][:, None, None]
                p_mean = np.nanmean(cells.probe[:, i], axis=1)  # mean over distance bins
                u = cls.uniform_row(cells, i)
                eps[:, i, 0] = (u - b - n * (p_mean - b)) / (n * (n - 1) / 2)
        return Interpolator.of(eps, (np.zeros(1), cells.alpha, cells.latency_ms))

    def fused_of(self, query: Query) -> np.ndarray:
        """``[G, K]`` the collaborators the rule counts."""
        return query.fused & (query.alpha > 0.0) if self.drops_undelivered else query.fused

    def pair_term(self, fused: np.ndarray, row: np.ndarray, query: Query) -> np.ndarray:
        """sum_{j<k} I_jk: ``[2, G]``."""
        eps = at_rows(self.eps(np.zeros(fused.shape), query.alpha, query.latency_ms), row)
        eps = np.where(fused[None], eps, 0.0)
        neg, pos = np.sqrt(np.maximum(-eps, 0.0)), np.sqrt(np.maximum(eps, 0.0))

        def pair(v):  # sum_{j<k} v_j v_k
            return (v.sum(-1) ** 2 - (v**2).sum(-1)) / 2

        return pair(pos) - pair(neg)

    def predict(self, query: Query) -> np.ndarray:
        """``[2, G]`` AP of the query's configurations (module docstring)."""
        fused = self.fused_of(query)
        n = fused.sum(axis=1)
        base = self.baseline[:, n]  # [2, G]
        row = self.cells.row_index(n)
        probe = at_rows(self.cells.probe_interpolator(query.distance_m, query.alpha,
                                                      query.latency_ms), row)  # [2, G, K]
        delta = np.where(fused[None], probe - base[..., None], 0.0).sum(axis=-1)
        if self.eps is not None:
            delta = delta + self.pair_term(fused, row, query)
        return base + delta
