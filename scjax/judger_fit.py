"""Judger thresholds fitted honestly (beyond the paper): a grid search on one sample of
geometries, reported on another.

The paper sets its thresholds "guided by experimental data ... based on the experience"
(Sec. V-C): chosen on the data they are then reported on. Here the three parameters
(``threshold_3cav``, ``threshold_4cav``, ``distance_factor``) are chosen on one seed's
geometries and the sweep reports the contrast on a disjoint seed's.

The search is exact and cheap: a judger's keep mask is one of the geometry's collaborator
subsets (:mod:`scjax.oracle`), and C-AOL's rule over the kept ones is what SmartCooper
runs, so a table of every subset's predicted AP per geometry (the oracle's) gives every
candidate's per-geometry AP by indexing, with no further allocation. The objective is the
mean AP@0.7 (Table II's metric) over the fit sample's scenes.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Sequence

import numpy as np

from scjax import judger, oracle
from scjax.errors import InputError

__all__ = ["FitScenes", "GRID_FACTOR", "GRID_THRESHOLD", "fit", "judger_ap"]

#: The default grids: thresholds of a normalised score, distance factors of d_max.
GRID_THRESHOLD = tuple(np.round(np.arange(0.0, 1.0001, 0.05), 2))
GRID_FACTOR = tuple(np.round(np.arange(0.0, 1.0001, 0.125), 3))


@dataclasses.dataclass(frozen=True)
class FitScenes:
    """The scenes of one scene size, with the predicted AP@0.7 of each collaborator subset.

    Attributes:
        n_cavs: CAVs per scene, ego included.
        score_norm, distance_m: ``[G, K]`` the judger's inputs (0 where absent).
        present: ``[G, K]`` bool.
        ap70_subsets: ``[2^m, G]`` predicted AP@0.7 of each subset (:func:`oracle.oracle`).
    """

    n_cavs: int
    score_norm: np.ndarray
    distance_m: np.ndarray
    present: np.ndarray
    ap70_subsets: np.ndarray

    def __post_init__(self):
        g = np.shape(self.present)[0]
        if np.shape(self.ap70_subsets)[1:] != (g,):
            raise InputError(f"ap70_subsets must be [S, {g}], got {np.shape(self.ap70_subsets)}")


def judger_ap(scenes: FitScenes, *, d_max_m: float, threshold_3cav: float,
              threshold_4cav: float, distance_factor: float) -> np.ndarray:
    """``[G]`` predicted AP@0.7 of SmartCooper with these judger parameters."""
    keep = judger.judge(score_norm=scenes.score_norm, distance_m=scenes.distance_m,
                        n_cavs=scenes.n_cavs, d_max_m=d_max_m, threshold_3cav=threshold_3cav,
                        threshold_4cav=threshold_4cav, distance_factor=distance_factor)
    idx = oracle.subset_index(keep, scenes.present)
    return np.asarray(scenes.ap70_subsets)[idx, np.arange(idx.size)]


def fit(scenes: Sequence[FitScenes], *, d_max_m: float,
        thresholds: Sequence[float] = GRID_THRESHOLD,
        factors: Sequence[float] = GRID_FACTOR) -> dict:
    """The grid point of highest mean AP@0.7 over all ``scenes`` (every scene counts once).

    Ties go to the first grid point in the order ``(distance_factor, threshold_3cav,
    threshold_4cav)``, each ascending: the one that drops the fewest collaborators.

    Returns:
        ``threshold_3cav``, ``threshold_4cav``, ``distance_factor``, ``ap70`` (the fitted
        mean) and ``grid`` (a list of ``(factor, t3, t4, mean AP@0.7)`` for every point).
    """
    if not scenes:
        raise InputError("judger fit needs at least one scene size")
    for name, grid, lo in (("thresholds", thresholds, 0.0), ("factors", factors, 0.0)):
        g = np.asarray(grid, float)
        if g.ndim != 1 or g.size == 0 or np.any((g < lo) | (g > 1)) or np.any(np.diff(g) <= 0):
            raise InputError(f"{name} must be an increasing grid in [0, 1], got {list(grid)!r}")
    total = sum(np.shape(s.present)[0] for s in scenes)
    # A scene reads one threshold (judger.scene_threshold): its sum over the grid is a
    # function of (factor, that threshold) alone, so each scene size is judged once per
    # (factor, threshold) and the full grid is a sum of those tables.
    sums = np.zeros((len(factors), len(thresholds), len(thresholds)))
    for sc in scenes:  # in order: the same sum for the same inputs
        reads_3cav = judger.scene_threshold(sc.n_cavs, threshold_3cav=1.0,
                                            threshold_4cav=0.0) == 1.0
        for i, f in enumerate(factors):
            for j, t in enumerate(thresholds):
                ap = judger_ap(sc, d_max_m=d_max_m, threshold_3cav=float(t),
                               threshold_4cav=float(t), distance_factor=float(f))
                if reads_3cav:
                    sums[i, j, :] += float(ap.sum())
                else:
                    sums[i, :, j] += float(ap.sum())
    means = sums / total
    flat = int(np.argmax(means))  # the first maximum in (factor, t3, t4) order
    i, j, k = np.unravel_index(flat, means.shape)
    grid_rows = [(float(f), float(t3), float(t4), float(means[a, b, c]))
                 for (a, f), (b, t3), (c, t4) in itertools.product(
                     enumerate(factors), enumerate(thresholds), enumerate(thresholds))]
    return dict(threshold_3cav=float(thresholds[j]), threshold_4cav=float(thresholds[k]),
                distance_factor=float(factors[i]), ap70=float(means[i, j, k]), grid=grid_rows)
