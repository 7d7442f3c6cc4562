"""Tests of scjax.judger_fit: the grid search over the judger's parameters.

Independent reference: a brute-force loop that, for every grid point, re-judges every
scene with :func:`scjax.judger.judge` and reads the chosen subset's AP by comparing keep
masks slot by slot with every subset's (no subset numbering).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from scjax import judger, judger_fit, oracle
from scjax.errors import InputError


def _scenes(seed):
    r = np.random.default_rng(seed)
    out = []
    for n_cavs in (3, 4):
        g, k = 40, 4
        present = np.zeros((g, k), bool)
        for i in range(g):
            present[i, r.choice(k, n_cavs - 1, replace=False)] = True
        dist = np.where(present, r.uniform(5, 70, (g, k)), 0.0)
        score = np.where(present, r.uniform(0, 1, (g, k)), 0.0)
        masks = oracle.subset_masks(present, n_cavs - 1)
        # harm from far, low-score collaborators: dropping them helps
        contrib = np.where(score > 0.45, 0.05, -0.03) * (dist > 30) + 0.02 * (dist <= 30)
        ap70 = 0.3 + (masks * contrib).sum(-1)
        out.append(judger_fit.FitScenes(n_cavs, score, dist, present, ap70))
    return out


def _brute_mean(scenes, t3, t4, f):
    total, n = 0.0, 0
    for sc in scenes:
        keep = judger.judge(score_norm=sc.score_norm, distance_m=sc.distance_m, n_cavs=sc.n_cavs,
                            d_max_m=70.0, threshold_3cav=t3, threshold_4cav=t4,
                            distance_factor=f) & sc.present
        masks = oracle.subset_masks(sc.present, sc.n_cavs - 1)
        for g in range(sc.present.shape[0]):
            s = next(s for s in range(masks.shape[0]) if np.array_equal(masks[s, g], keep[g]))
            total += sc.ap70_subsets[s, g]
            n += 1
    return total / n


def test_fit_is_the_brute_force_best():
    scenes = _scenes(1)
    thr, fac = (0.0, 0.3, 0.5, 0.7), (0.0, 0.5, 1.0)
    got = judger_fit.fit(scenes, d_max_m=70.0, thresholds=thr, factors=fac)
    brute = {(f, t3, t4): _brute_mean(scenes, t3, t4, f)
             for f, t3, t4 in itertools.product(fac, thr, thr)}
    for f, t3, t4, mean in got["grid"]:
        assert mean == pytest.approx(brute[f, t3, t4], abs=1e-12)
    best = max(brute.values())
    assert got["ap70"] == pytest.approx(best, abs=1e-12)
    assert brute[got["distance_factor"], got["threshold_3cav"], got["threshold_4cav"]] == \
        pytest.approx(best, abs=1e-12)
    # the synthetic harm sits beyond 30 m at scores below 0.45: the fit drops some of it
    assert got["distance_factor"] == 0.5 and min(got["threshold_3cav"],
                                                 got["threshold_4cav"]) > 0


def test_a_judger_that_keeps_everyone_is_c_aol():
    for sc in _scenes(2):
        ap = judger_fit.judger_ap(sc, d_max_m=70.0, threshold_3cav=0.0, threshold_4cav=0.0,
                                  distance_factor=0.0)
        np.testing.assert_array_equal(ap, sc.ap70_subsets[-1])


def test_bad_grids_are_named():
    with pytest.raises(InputError, match="thresholds must be an increasing grid"):
        judger_fit.fit(_scenes(0), d_max_m=70.0, thresholds=(0.5, 0.2))
    with pytest.raises(InputError, match="at least one scene size"):
        judger_fit.fit([], d_max_m=70.0)
