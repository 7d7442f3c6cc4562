"""Join rule ``uniform``: tables of uniform degradations (OpenCOOD imports).

Such a table holds one measured AP per (n, distance bin, alpha, latency): every fused
collaborator at that alpha and latency, in that distance bin (:mod:`scjax.perception.opencood`
writes them as probe rows; runs not binned by distance are one bin spanning the whole
communication range). A configuration is read at its n and its fused collaborators' mean
distance, mean alpha and mean latency, interpolated linearly (distance between the bin
centres); with nothing fused, the ego-alone baseline. With one bin, distance does not
enter.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import numpy as np

from scjax.ap_table.grid import Cells
from scjax.ap_table.rules.base import Query

__all__ = ["Uniform"]


@dataclasses.dataclass(frozen=True, eq=False)
class Uniform:
    """The fitted rule (nothing to fit: the cells themselves)."""

    name: ClassVar[str] = "uniform"
    binned_distance: ClassVar[bool] = True

    cells: Cells

    @classmethod
    def fit(cls, cells: Cells) -> Uniform:
        return cls(cells)

    def predict(self, query: Query) -> np.ndarray:
        """``[2, G]`` AP at each geometry's n, mean distance, mean alpha and mean latency."""
        fused = query.fused
        n = fused.sum(axis=1)
        cnt = np.maximum(n, 1)
        a = np.where(n > 0, (query.alpha * fused).sum(1) / cnt, 1.0)
        t = np.where(n > 0, (query.latency_ms * fused).sum(1) / cnt, 0.0)
        d = np.where(n > 0, (query.distance_m * fused).sum(1) / cnt, 0.0)
        row = self.cells.row_index(n)
        vals = self.cells.probe_interpolator(d, a, t)  # [G, 2, N]
        vals = np.take_along_axis(vals, row[:, None, None], axis=-1)[..., 0].T  # [2, G]
        return np.where(n[None] > 0, vals, self.cells.baseline[:, np.zeros_like(n)])
