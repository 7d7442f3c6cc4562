"""The interface every join rule implements: fit once from a table's cells, then predict
the AP of fused configurations from per-collaborator qualities."""

from __future__ import annotations

import dataclasses
from typing import ClassVar, Protocol

import numpy as np

from scjax.ap_table.grid import Cells

__all__ = ["JoinRule", "Query"]


@dataclasses.dataclass(frozen=True, eq=False)
class Query:
    """Checked per-collaborator qualities of ``G`` geometries, ``K <= 4`` collaborators.

    Attributes:
        fused: ``[G, K]`` bool, collaborators the ego fuses.
        alpha: ``[G, K]`` budget (compressed / raw bits) in the table's range; 0 where
            not fused.
        latency_ms: ``[G, K]`` data age in the table's range (clamped when asked),
            milliseconds; 0 where not fused.
        distance_m: ``[G, K]`` collaborator-to-ego distance, metres; 0 where not fused.
    """

    fused: np.ndarray
    alpha: np.ndarray
    latency_ms: np.ndarray
    distance_m: np.ndarray

    def __getitem__(self, rows: slice) -> Query:
        """The geometries ``rows`` (a slice) of the query."""
        return Query(*(getattr(self, f.name)[rows] for f in dataclasses.fields(self)))


class JoinRule(Protocol):
    """A join rule: ``fit(cells)`` returns the fitted rule, whose ``predict(query)`` gives
    ``[2, G]`` float64 AP (AP@0.5, AP@0.7), unclipped; NaN only where a cell is missing.

    ``name`` is the provenance's ``join_rule``; ``binned_distance`` says whether the rule
    reads the probe cells by distance bin (else all probe cells sit at one distance).
    """

    name: ClassVar[str]
    binned_distance: ClassVar[bool]
    cells: Cells

    @classmethod
    def fit(cls, cells: Cells) -> JoinRule: ...

    def predict(self, query: Query) -> np.ndarray: ...
