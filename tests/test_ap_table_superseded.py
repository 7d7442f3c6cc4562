"""The library's ``second_order`` rule (the builder's rule for small noisy tables) and the
superseded rules the benchmarks still compare (``benchmarks/_superseded_rules.py``), against
closed forms on the synthetic tables of ``ap_synthetic``, through the public ``from_frame``
(``join_rule=`` for the benchmarks' rules)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from ap_synthetic import (
    ALPHAS,
    CENTRES,
    LATS,
    PROV,
    ap_ref,
    base_fn,
    cell_frame,
    count_ref,
    mixed_queries,
    probe_fn,
)

from scjax import ap_table
from scjax.errors import TableError

_spec = importlib.util.spec_from_file_location(
    "_superseded_rules", Path(__file__).parents[1] / "benchmarks" / "_superseded_rules.py")
sup = sys.modules.setdefault("_superseded_rules", importlib.util.module_from_spec(_spec))
_spec.loader.exec_module(sup)


def _table(frame, rule):
    return ap_table.from_frame(frame, dict(PROV, join_rule=rule.name), join_rule=rule)


def _eps_fn(a, t):
    """Pairwise interaction (negative: harms compound), bilinear in (alpha, latency)."""
    return -0.002 - 0.004 * (1 - a) - 0.00001 * t


def _uniform_rows(value, shift70=0.1):
    return pd.DataFrame([dict(role="uniform", n_collaborators=n, distance_lo_m=np.nan,
                              distance_hi_m=np.nan, alpha=a, latency_ms=t, ap50=value(n, a, t),
                              ap70=value(n, a, t) - shift70, ap50_se=0.01, ap70_se=0.01)
                         for n in range(2, 5) for a in ALPHAS for t in LATS])


def _second_order_frame():
    def u(n, a, t):
        p_mean = np.mean([probe_fn(n, c, a, t) for c in CENTRES])
        return base_fn(n) + n * (p_mean - base_fn(n)) + n * (n - 1) / 2 * _eps_fn(a, t)

    # AP@0.7 = AP@0.5 here: the strongest pair term keeps the cells just above 0
    return pd.concat([cell_frame(shift70=0.0), _uniform_rows(u, shift70=0.0)], ignore_index=True)


def _first_order_ref(fused, dist, alpha, lat):
    n = fused.sum(1)
    return base_fn(n) + np.where(fused, probe_fn(n[:, None], dist, alpha, lat)
                                 - base_fn(n)[:, None], 0.0).sum(1)


def test_registry_names_every_superseded_rule():
    assert set(sup.RULES) == {*ap_table.rules.SUPERSEDED, "second_order", "effective_count_first"}
    assert sup.RULES["second_order"] is ap_table.JOIN_RULES["second_order"]


def test_first_order_matches_closed_form():
    """B_n + sum_k (P_n(q_k) - B_n) on an exactly multilinear table."""
    t = _table(cell_frame(), sup.FirstOrder)
    fused, dist, alpha, lat = mixed_queries(0, 500, 4, p_fused=0.6, p_dropped=0.0)
    p50, p70 = t.predict(fused=fused, alpha=alpha, latency_ms=lat, distance_m=dist)
    want = _first_order_ref(fused, dist, alpha, lat)
    np.testing.assert_allclose(p50, np.clip(want, 0, 1), atol=1e-9)
    np.testing.assert_allclose(p70, np.clip(want - 0.1, 0, 1), atol=1e-9)


def test_second_order_matches_closed_form():
    t = ap_table.from_frame(_second_order_frame(), dict(PROV, join_rule="second_order"))
    rng = np.random.default_rng(4)
    fused, dist, alpha, lat = mixed_queries(4, 300, 4, p_fused=0.7, p_dropped=0.0)
    clean = rng.uniform(size=fused.shape) < 0.3
    alpha, lat = np.where(clean, 1.0, alpha), np.where(clean, 0.0, lat)
    p50, _ = t.predict(fused=fused, alpha=alpha, latency_ms=lat, distance_m=dist)
    e = np.where(fused, -_eps_fn(alpha, lat), 0.0)
    k = fused.shape[1]
    pairs = np.array([sum(np.sqrt(e[i, a] * e[i, b]) for a in range(k) for b in range(a + 1, k))
                      for i in range(len(e))])
    want = _first_order_ref(fused, dist, alpha, lat) - pairs
    np.testing.assert_allclose(p50, np.clip(want, 0, 1), atol=1e-6)  # csv: 6 digits
    one = t.predict(fused=np.array([[True]]), alpha=np.array([[0.3]]),
                    latency_ms=np.array([[200.0]]), distance_m=np.array([[30.0]]))[0]
    assert one[0] == pytest.approx(probe_fn(1, 30.0, 0.3, 200.0))  # no pair: first order


def test_second_order_needs_uniform_rows():
    with pytest.raises(TableError, match="role='uniform'"):
        ap_table.from_frame(cell_frame(), dict(PROV, join_rule="second_order"))


def test_second_order_needs_no_rising_baseline():
    """The rule the builder records when the baselines do not rise."""
    f = _second_order_frame()
    f.loc[(f.role == "baseline") & (f.n_collaborators == 3), ["ap50", "ap70"]] = 0.9
    t = ap_table.from_frame(f, dict(PROV, join_rule="second_order"))
    nf = t.predict(fused=np.zeros((1, 3), bool), alpha=np.ones((1, 3)),
                   latency_ms=np.zeros((1, 3)), distance_m=np.ones((1, 3)))
    assert nf[0][0] == pytest.approx(base_fn(0))


def _uniform_ref(n, a, t, cap):
    w = np.mean([count_ref(probe_fn(n, c, a, t), cap) - (n - 1) for c in CENTRES])
    return ap_ref(n * w, cap)


def _count_frame(cap, kink=0.0):
    """Uniform cells that follow the effective-count rule with harm cap ``cap``, plus
    ``kink`` * (1 - alpha) per pair beyond it."""
    rows = _uniform_rows(lambda n, a, t: _uniform_ref(n, a, t, cap)
                         - kink * (1 - a) * n * (n - 1) / 2)
    return pd.concat([cell_frame(), rows], ignore_index=True)


def test_effective_count_fits_the_harm_cap():
    """Uniform cells made by the count rule with cap 0.25: the fit finds it, eps ~ 0."""
    t = _table(_count_frame(0.25), sup.EffectiveCount)
    assert t.rule.harm_cap[0] == pytest.approx(0.25, rel=0.02)
    eps = t.rule.eps(np.zeros(20), np.repeat(ALPHAS, 5), np.tile(np.linspace(0, 500, 5), 4))
    assert np.abs(eps[:, 0]).max() < 2e-3


def test_effective_count_matches_closed_form():
    """Count part (the variant without the pairwise term) against a loop."""
    t = _table(_count_frame(0.25), sup.EffectiveCountFirst)
    cap = t.rule.harm_cap[0]
    fused, dist, alpha, lat = mixed_queries(5, 200, 4, p_fused=0.7, p_dropped=0.2)
    p50, _ = t.predict(fused=fused, alpha=alpha, latency_ms=lat, distance_m=dist)
    want = []
    for i in range(len(fused)):
        live = [j for j in range(4) if fused[i, j] and alpha[i, j] > 0]
        n = len(live)
        want.append(ap_ref(sum(count_ref(probe_fn(n, dist[i, j], alpha[i, j], lat[i, j]), cap)
                               - (n - 1) for j in live), cap))
    np.testing.assert_allclose(p50, np.clip(want, 0, 1), atol=1e-6)  # csv: 6 digits


def test_effective_count_semantics():
    t = _table(_count_frame(0.25, kink=0.003), sup.EffectiveCount)
    q = dict(latency_ms=np.array([[300.0, 0.0, 0.0]]), distance_m=np.array([[30.0, 10.0, 50.0]]))
    with_zero = t.predict(fused=np.ones((1, 3), bool), alpha=np.array([[0.5, 0.0, 1.0]]), **q)
    without = t.predict(fused=np.array([[True, False, True]]), alpha=np.array([[0.5, 1.0, 1.0]]),
                        **q)
    np.testing.assert_allclose(with_zero, without, atol=1e-12)
    for a, lat in ((0.7, 0.0), (0.1, 500.0)):  # one collaborator: its probe cell exactly
        one = t.predict(fused=np.array([[True]]), alpha=np.array([[a]]),
                        latency_ms=np.array([[lat]]), distance_m=np.array([[30.0]]))[0]
        assert one[0] == pytest.approx(probe_fn(1, 30.0, a, lat), abs=1e-6)
    # n collaborators at the bin centres, all at one quality: the uniform cells relative to
    # the clean uniform cell (the pairwise term carries the kink); AP@0.7 (no clip)
    u = t.frame[t.frame.role == "uniform"]
    n = len(CENTRES)
    ref = u[(u.n_collaborators == n) & (u.alpha == 1.0) & (u.latency_ms == 0.0)].ap70.item()
    kw = dict(fused=np.ones((1, n), bool), distance_m=CENTRES[None])
    clean = t.predict(alpha=np.ones((1, n)), latency_ms=np.zeros((1, n)), **kw)[1][0]
    for _, r in u[(u.n_collaborators == n) & (u.alpha > 0)].iterrows():
        p = t.predict(alpha=np.full((1, n), r.alpha), latency_ms=np.full((1, n), r.latency_ms),
                      **kw)[1][0]
        assert p - clean == pytest.approx(r.ap70 - ref, abs=1e-5)


def test_effective_count_needs_rising_baselines():
    f = _count_frame(0.25)
    f.loc[(f.role == "baseline") & (f.n_collaborators == 3), "ap50"] = 0.9
    with pytest.raises(TableError, match="rising in n"):
        _table(f, sup.EffectiveCount)
