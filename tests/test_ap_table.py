"""AP lookup table: loading, checksums, errors, the join rule, and the shipped default."""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from scjax import ap_table
from scjax.errors import TableError
from scjax.perception import opencood

FIXTURE = Path(__file__).parent / "fixtures" / "opencood"

D_EDGES = np.array([0.0, 20.0, 40.0, 70.0])
ALPHAS = np.array([0.0, 0.1, 0.4, 1.0])
LATS = np.array([0.0, 100.0, 500.0])


def _probe_fn(n, d, a, t):
    """A multilinear function of (d, a, t) per n: interpolation must reproduce it exactly."""
    return 0.4 + 0.05 * n + 0.2 * a - 0.0002 * t - 0.001 * d + 0.0001 * a * d - 0.0001 * a * t


def _base_fn(n):
    return 0.4 + 0.06 * n


def _synthetic_frame():
    rows = [dict(role="baseline", n_collaborators=n, distance_lo_m=np.nan, distance_hi_m=np.nan,
                 alpha=1.0, latency_ms=0.0, ap50=_base_fn(n), ap70=_base_fn(n) - 0.1,
                 ap50_se=0.01, ap70_se=0.01) for n in range(5)]
    for n in range(1, 5):
        for lo, hi in zip(D_EDGES[:-1], D_EDGES[1:], strict=True):
            c = 0.5 * (lo + hi)
            for a in ALPHAS:
                for t in LATS:
                    v = _probe_fn(n, c, a, t)
                    rows.append(dict(role="probe", n_collaborators=n, distance_lo_m=lo,
                                     distance_hi_m=hi, alpha=a, latency_ms=t, ap50=v,
                                     ap70=v - 0.1, ap50_se=0.01, ap70_se=0.01))
    return pd.DataFrame(rows)


PROV = dict(join_rule="first_order", join_mae=0.0, seed=0, model_sha256="x", n_scenes=1,
            code_version="test", date="2026-01-01")


@pytest.fixture
def table_dir(tmp_path):
    ap_table.write(_synthetic_frame(), PROV, tmp_path / "t")
    return tmp_path / "t"


def test_write_load_roundtrip(table_dir):
    t = ap_table.load(table_dir)
    assert t.path == table_dir / "table.csv"
    assert t.provenance["sha256"] == ap_table.sha256_of(t.path)
    assert {"alpha", "latency_ms", "ap50", "ap70", "ap50_se", "ap70_se"} <= set(t.frame.columns)
    assert ap_table.load(table_dir / "table.csv").provenance == t.provenance


def test_join_rule_matches_closed_form(table_dir):
    """First-order rule on an exactly multilinear table: B_n + sum_k (P_n(q_k) - B_n)."""
    t = ap_table.load(table_dir)
    rng = np.random.default_rng(0)
    g, k = 500, 4
    fused = rng.uniform(size=(g, k)) < 0.6
    centres = 0.5 * (D_EDGES[:-1] + D_EDGES[1:])
    dist = rng.uniform(centres[0], centres[-1], (g, k))
    alpha = rng.uniform(0, 1, (g, k))
    lat = rng.uniform(0, 500, (g, k))
    p50, p70 = t.predict(fused=fused, alpha=alpha, latency_ms=lat, distance_m=dist)
    n = fused.sum(1)
    want = _base_fn(n) + np.where(fused, _probe_fn(n[:, None], dist, alpha, lat)
                                  - _base_fn(n)[:, None], 0.0).sum(1)
    np.testing.assert_allclose(p50, np.clip(want, 0, 1), atol=1e-9)
    np.testing.assert_allclose(p70, np.clip(want - 0.1, 0, 1), atol=1e-9)
    assert p50.dtype == np.float64 and p50.shape == (g,)


def _eps_fn(a, t):
    """Pairwise interaction (negative: harms compound), bilinear in (alpha, latency)."""
    return -0.004 - 0.01 * (1 - a) - 0.00002 * t


def _second_order_frame():
    f = _synthetic_frame()
    centres = 0.5 * (D_EDGES[:-1] + D_EDGES[1:])
    rows = []
    for n in range(2, 5):
        for a in ALPHAS:
            for t in LATS:
                p_mean = np.mean([_probe_fn(n, c, a, t) for c in centres])
                u = _base_fn(n) + n * (p_mean - _base_fn(n)) + n * (n - 1) / 2 * _eps_fn(a, t)
                rows.append(dict(role="uniform", n_collaborators=n, distance_lo_m=np.nan,
                                 distance_hi_m=np.nan, alpha=a, latency_ms=t, ap50=u,
                                 ap70=u - 0.1, ap50_se=0.01, ap70_se=0.01))
    return pd.concat([f, pd.DataFrame(rows)], ignore_index=True)


def test_second_order_rule_matches_closed_form(tmp_path):
    ap_table.write(_second_order_frame(), dict(PROV, join_rule="second_order"), tmp_path / "s")
    t = ap_table.load(tmp_path / "s")
    rng = np.random.default_rng(4)
    g, k = 300, 4
    fused = rng.uniform(size=(g, k)) < 0.7
    centres = 0.5 * (D_EDGES[:-1] + D_EDGES[1:])
    dist = rng.uniform(centres[0], centres[-1], (g, k))
    clean = rng.uniform(size=(g, k)) < 0.3
    alpha = np.where(clean, 1.0, rng.uniform(0, 1, (g, k)))
    lat = np.where(clean, 0.0, rng.uniform(0, 500, (g, k)))
    p50, _ = t.predict(fused=fused, alpha=alpha, latency_ms=lat, distance_m=dist)
    n = fused.sum(1)
    first = _base_fn(n) + np.where(fused, _probe_fn(n[:, None], dist, alpha, lat)
                                   - _base_fn(n)[:, None], 0.0).sum(1)
    e = np.where(fused, -_eps_fn(alpha, lat), 0.0)
    pairs = np.array([sum(np.sqrt(e[i, a] * e[i, b]) for a in range(k) for b in range(a + 1, k))
                      for i in range(g)])
    np.testing.assert_allclose(p50, np.clip(first - pairs, 0, 1), atol=1e-6)  # csv: 6 digits
    # one degraded collaborator among clean ones: first order only (clean ones have e > 0
    # here, so compare a single fused collaborator instead)
    one = t.predict(fused=np.array([[True]]), alpha=np.array([[0.3]]),
                    latency_ms=np.array([[200.0]]), distance_m=np.array([[30.0]]))[0]
    assert one[0] == pytest.approx(_probe_fn(1, 30.0, 0.3, 200.0))


def test_second_order_needs_uniform_rows(tmp_path):
    ap_table.write(_synthetic_frame(), dict(PROV, join_rule="second_order"), tmp_path / "s")
    with pytest.raises(TableError, match="role='uniform'"):
        ap_table.load(tmp_path / "s")


def test_no_fusion_is_ego_baseline(table_dir):
    t = ap_table.load(table_dir)
    f = np.zeros((3, 4), bool)
    p50, p70 = t.predict(fused=f, alpha=np.nan * np.ones((3, 4)), latency_ms=np.ones((3, 4)),
                         distance_m=np.full((3, 4), 500.0))
    np.testing.assert_allclose(p50, _base_fn(0))
    np.testing.assert_allclose(p70, _base_fn(0) - 0.1)


def test_vectorised_equals_loop(table_dir):
    t = ap_table.load(table_dir)
    rng = np.random.default_rng(1)
    fused = rng.uniform(size=(40, 3)) < 0.7
    q = dict(alpha=rng.uniform(0, 1, (40, 3)), latency_ms=rng.uniform(0, 500, (40, 3)),
             distance_m=rng.uniform(0, 70, (40, 3)))
    full = t.predict(fused=fused, **q)[0]
    loop = [t.predict(fused=fused[i:i + 1], **{k: v[i:i + 1] for k, v in q.items()})[0][0]
            for i in range(40)]
    np.testing.assert_allclose(full, loop)


def test_distance_clamped_within_outer_half_bins(table_dir):
    t = ap_table.load(table_dir)
    f = np.ones((1, 1), bool)
    kw = dict(fused=f, alpha=np.ones((1, 1)), latency_ms=np.zeros((1, 1)))
    assert t.predict(distance_m=np.zeros((1, 1)), **kw)[0] == t.predict(
        distance_m=np.full((1, 1), 10.0), **kw)[0]
    assert t.predict(distance_m=np.full((1, 1), 70.0), **kw)[0] == t.predict(
        distance_m=np.full((1, 1), 55.0), **kw)[0]


@pytest.mark.parametrize("field,value", [("alpha", 1.2), ("alpha", -0.1), ("latency_ms", 600.0),
                                         ("latency_ms", -1.0), ("distance_m", 71.0)])
def test_out_of_range_names_field(table_dir, field, value):
    t = ap_table.load(table_dir)
    q = dict(alpha=np.ones((2, 2)), latency_ms=np.zeros((2, 2)), distance_m=np.full((2, 2), 30.0))
    q[field] = q[field].copy()
    q[field][1, 0] = value
    with pytest.raises(TableError, match=field):
        t.predict(fused=np.ones((2, 2), bool), **q)
    # not fused -> ignored
    fused = np.ones((2, 2), bool)
    fused[1, 0] = False
    t.predict(fused=fused, **q)


def test_latency_clamp_is_opt_in(table_dir):
    t = ap_table.load(table_dir)
    q = dict(fused=np.ones((1, 1), bool), alpha=np.ones((1, 1)), distance_m=np.full((1, 1), 30.0))
    far = t.predict(latency_ms=np.full((1, 1), 5000.0), clamp_latency=True, **q)[0]
    never = t.predict(latency_ms=np.full((1, 1), np.inf), clamp_latency=True, **q)[0]
    edge = t.predict(latency_ms=np.full((1, 1), 500.0), **q)[0]
    assert far == edge == never
    with pytest.raises(TableError, match="latency_ms"):
        t.predict(latency_ms=np.full((1, 1), np.inf), **q)


def test_too_many_collaborators(table_dir):
    t = ap_table.load(table_dir)
    with pytest.raises(TableError, match="fused"):
        t.predict(fused=np.ones((1, 5), bool), alpha=np.ones((1, 5)),
                  latency_ms=np.zeros((1, 5)), distance_m=np.ones((1, 5)))


def test_checksum_mismatch(table_dir):
    p = table_dir / "table.csv"
    p.write_text(p.read_text().replace("0.45", "0.46", 1))
    with pytest.raises(TableError, match="checksum mismatch") as e:
        ap_table.load(table_dir)
    assert "table.csv" in str(e.value)


def test_unknown_name_and_missing_files(tmp_path):
    with pytest.raises(TableError, match="unknown AP table 'nope'"):
        ap_table.load("nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(TableError, match="does not exist"):
        ap_table.load(tmp_path / "empty")


def test_missing_columns_and_provenance(table_dir):
    frame = pd.read_csv(table_dir / "table.csv").drop(columns=["ap70_se"])
    ap_table.write(frame, PROV, table_dir)
    with pytest.raises(TableError, match=r"missing columns \['ap70_se'\]"):
        ap_table.load(table_dir)
    prov = json.loads((table_dir / "provenance.json").read_text())
    del prov["join_mae"]
    (table_dir / "provenance.json").write_text(json.dumps(prov))
    with pytest.raises(TableError, match="join_mae"):
        ap_table.load(table_dir)


# --- the shipped default table ---------------------------------------------------------------

def test_default_loads_fast_and_verifies():
    t0 = time.perf_counter()
    t = ap_table.load("default")
    assert time.perf_counter() - t0 < 1.0
    prov = t.provenance
    for key in ("sha256", "join_mae", "seed", "model_sha256", "n_scenes", "code_version", "date"):
        assert key in prov
    assert prov["sha256"] == ap_table.sha256_of(t.path)
    assert not prov["quick"]
    weights = t.path.parent / prov["weights_file"]
    assert ap_table.sha256_of(weights) == prov["model_sha256"]
    assert np.isfinite(prov["join_mae"])


def test_default_trends():
    """AP rises with clean collaborators; falls as alpha falls and as data age grows."""
    t = ap_table.load("default")
    f = t.frame
    base = f[f.role == "baseline"].sort_values("n_collaborators")
    for col in ("ap50", "ap70"):
        assert base[col].iloc[-1] > base[col].iloc[0] + 3 * base[col + "_se"].max()
    probe = f[f.role == "probe"]
    lossy = probe[(probe.alpha > 0) & (probe.alpha < 1)]
    clean = probe[(probe.alpha == 1) & (probe.latency_ms == 0)]
    stalest = probe[(probe.alpha == 1) & (probe.latency_ms == probe.latency_ms.max())]
    most = lossy[lossy.alpha == lossy.alpha.min()]
    for col in ("ap50", "ap70"):
        assert clean[col].mean() > stalest[col].mean()
        assert clean[col].mean() > most[col].mean()


def test_default_predict_speed_and_semantics():
    t = ap_table.load("default")
    rng = np.random.default_rng(0)
    g = 10_000
    fused = rng.uniform(size=(g, 4)) < 0.6
    q = dict(alpha=rng.uniform(0, 1, (g, 4)),
             latency_ms=rng.uniform(0, t.latency_range_ms[1], (g, 4)),
             distance_m=rng.uniform(0, 70, (g, 4)))
    t.predict(fused=fused, **q)
    t0 = time.perf_counter()
    p50, p70 = t.predict(fused=fused, **q)
    assert time.perf_counter() - t0 < 0.5  # ~10 ms here; loose for a loaded 2-core machine
    assert np.all((p50 >= 0) & (p50 <= 1) & (p70 >= 0) & (p70 <= 1))
    assert np.all(p70 <= p50 + 0.05)
    # No Fusion = the ego-alone baseline row
    base0 = t.frame[(t.frame.role == "baseline") & (t.frame.n_collaborators == 0)].ap50.item()
    nf = t.predict(fused=np.zeros((2, 4), bool), **{k: v[:2] for k, v in q.items()})[0]
    np.testing.assert_allclose(nf, base0)


# --- OpenCOOD importer ------------------------------------------------------------------------

def test_read_eval_yaml():
    ev = opencood.read_eval_yaml(FIXTURE / "runs" / "n2_a0.25_t200" / "eval.yaml")
    assert ev == {"ap30": 0.581, "ap50": 0.551, "ap70": 0.309}


def test_import_fixture_and_predict(tmp_path):
    t = opencood.import_runs(FIXTURE / "manifest.csv", out_dir=tmp_path / "oc")
    assert t.provenance["join_rule"] == "uniform"
    assert t.provenance["n_scenes"] == 9 * 40
    f = t.frame
    assert set(f.role) == {"baseline", "probe"}
    # a grid point returns the run's own numbers
    p50, p70 = t.predict(fused=np.array([[True, True, False]]), alpha=np.full((1, 3), 0.25),
                         latency_ms=np.full((1, 3), 200.0), distance_m=np.full((1, 3), 30.0))
    assert p50[0] == pytest.approx(0.551) and p70[0] == pytest.approx(0.309)
    nf = t.predict(fused=np.zeros((1, 3), bool), alpha=np.ones((1, 3)),
                   latency_ms=np.zeros((1, 3)), distance_m=np.ones((1, 3)))
    assert nf[0][0] == pytest.approx(0.581)
    # midway in alpha interpolates linearly
    mid = t.predict(fused=np.array([[True]]), alpha=np.array([[0.625]]),
                    latency_ms=np.array([[0.0]]), distance_m=np.array([[10.0]]))[0][0]
    lo = f[(f.role == "probe") & (f.n_collaborators == 1) & (f.latency_ms == 0)]
    assert mid == pytest.approx(lo.ap50.mean())
    with pytest.raises(TableError, match="n_collaborators=3"):
        t.predict(fused=np.ones((1, 3), bool), alpha=np.ones((1, 3)),
                  latency_ms=np.zeros((1, 3)), distance_m=np.ones((1, 3)))


def test_import_errors(tmp_path):
    shutil.copytree(FIXTURE, tmp_path / "oc")
    y = tmp_path / "oc" / "runs" / "ego_only" / "eval.yaml"
    y.write_text(y.read_text().replace("ap_70", "ap_71"))
    with pytest.raises(TableError, match="ego_only/eval.yaml: missing field 'ap_70'"):
        opencood.import_runs(tmp_path / "oc" / "manifest.csv")
    with pytest.raises(TableError, match="does not exist"):
        opencood.import_runs(tmp_path / "nope.csv")


# --- effective-count rule ---------------------------------------------------------------------

def _count_ref(ap, cap):
    """Independent inverse of the synthetic baseline curve B(c) = 0.4 + 0.06 c (c >= 0),
    B(c) = 0.4 - cap (1 - exp(0.06 c / cap)) below 0."""
    if ap >= 0.4:
        return (ap - 0.4) / 0.06
    return cap / 0.06 * np.log(1.0 - (0.4 - ap) / cap)


def _ap_ref(c, cap):
    return 0.4 + 0.06 * c if c >= 0 else 0.4 - cap * (1.0 - np.exp(0.06 * c / cap))


def _uniform_ref(n, a, t, cap):
    centres = 0.5 * (D_EDGES[:-1] + D_EDGES[1:])
    w = np.mean([_count_ref(_probe_fn(n, c, a, t), cap) - (n - 1) for c in centres])
    return _ap_ref(n * w, cap)


def _count_frame(cap, kink=0.0):
    """Probe cells of the synthetic table plus uniform cells that follow the count rule with
    harm cap ``cap`` (ap50), plus ``kink`` * (1 - alpha) per pair beyond it."""
    f = _synthetic_frame()
    rows = []
    for n in range(2, 5):
        for a in ALPHAS:
            for t in LATS:
                u = _uniform_ref(n, a, t, cap) - kink * (1 - a) * n * (n - 1) / 2
                rows.append(dict(role="uniform", n_collaborators=n, distance_lo_m=np.nan,
                                 distance_hi_m=np.nan, alpha=a, latency_ms=t, ap50=u,
                                 ap70=u - 0.1, ap50_se=0.01, ap70_se=0.01))
    return pd.concat([f, pd.DataFrame(rows)], ignore_index=True)


def _mixed_queries(seed, g, k, *, p_fused, p_dropped):
    """Random mixed-quality queries on the synthetic table: fused, distance (between the
    outer bin centres), alpha (0 with probability p_dropped), latency; each [g, k]."""
    rng = np.random.default_rng(seed)
    fused = rng.uniform(size=(g, k)) < p_fused
    centres = 0.5 * (D_EDGES[:-1] + D_EDGES[1:])
    dist = rng.uniform(centres[0], centres[-1], (g, k))
    alpha = np.where(rng.uniform(size=(g, k)) < p_dropped, 0.0, rng.uniform(0, 1, (g, k)))
    return fused, dist, alpha, rng.uniform(0, 500, (g, k))


def _count_table(tmp_path, frame):
    ap_table.write(frame, dict(PROV, join_rule="effective_count"), tmp_path / "c")
    return ap_table.load(tmp_path / "c")


def test_effective_count_fits_the_harm_cap(tmp_path):
    """Uniform cells made by the count rule with cap 0.25: the fit finds it, eps ~ 0."""
    t = _count_table(tmp_path, _count_frame(0.25))
    assert t._grid.harm_cap[0] == pytest.approx(0.25, rel=0.02)
    assert np.abs(t._grid.eps[0]).max() < 2e-3


def test_effective_count_matches_closed_form(tmp_path):
    """Count part against a loop over configurations (pairwise term off)."""
    t = _count_table(tmp_path, _count_frame(0.25))
    t._grid = dataclasses.replace(t._grid, eps=None)
    cap = t._grid.harm_cap[0]
    g, k = 200, 4
    fused, dist, alpha, lat = _mixed_queries(5, g, k, p_fused=0.7, p_dropped=0.2)
    p50, _ = t.predict(fused=fused, alpha=alpha, latency_ms=lat, distance_m=dist)
    want = []
    for i in range(g):
        live = [j for j in range(k) if fused[i, j] and alpha[i, j] > 0]
        n = len(live)
        c = sum(_count_ref(_probe_fn(n, dist[i, j], alpha[i, j], lat[i, j]), cap) - (n - 1)
                for j in live)
        want.append(_ap_ref(c, cap))
    np.testing.assert_allclose(p50, np.clip(want, 0, 1), atol=1e-6)  # csv: 6 digits


def test_effective_count_semantics(tmp_path):
    t = _count_table(tmp_path, _count_frame(0.25, kink=0.003))
    q = dict(latency_ms=np.array([[300.0, 0.0, 0.0]]), distance_m=np.array([[30.0, 10.0, 50.0]]))
    # a collaborator that delivers nothing is the same as one not fused
    with_zero = t.predict(fused=np.ones((1, 3), bool), alpha=np.array([[0.5, 0.0, 1.0]]), **q)
    without = t.predict(fused=np.array([[True, False, True]]), alpha=np.array([[0.5, 1.0, 1.0]]),
                        **q)
    np.testing.assert_allclose(with_zero, without, atol=1e-12)
    # one collaborator, helpful or harmful: its probe cell exactly
    for a, lat in ((0.7, 0.0), (0.1, 500.0)):
        one = t.predict(fused=np.array([[True]]), alpha=np.array([[a]]),
                        latency_ms=np.array([[lat]]), distance_m=np.array([[30.0]]))[0]
        assert one[0] == pytest.approx(_probe_fn(1, 30.0, a, lat), abs=1e-6)
    assert _probe_fn(1, 30.0, 0.1, 500.0) < _base_fn(0)  # the harmful branch was exercised
    # n collaborators at the bin centres, all at one quality: the uniform cells, each
    # relative to the clean uniform cell (the pairwise term carries the kink); AP@0.7, whose
    # synthetic clean cell stays below 1 (no clip)
    u = t.frame[t.frame.role == "uniform"]
    centres = 0.5 * (D_EDGES[:-1] + D_EDGES[1:])
    n = len(centres)
    ref = u[(u.n_collaborators == n) & (u.alpha == 1.0) & (u.latency_ms == 0.0)].ap70.item()
    assert ref < 1
    clean = t.predict(fused=np.ones((1, n), bool), alpha=np.ones((1, n)),
                      latency_ms=np.zeros((1, n)), distance_m=centres[None])[1][0]
    for _, r in u[(u.n_collaborators == n) & (u.alpha > 0)].iterrows():
        p = t.predict(fused=np.ones((1, n), bool), alpha=np.full((1, n), r.alpha),
                      latency_ms=np.full((1, n), r.latency_ms), distance_m=centres[None])[1][0]
        assert p - clean == pytest.approx(r.ap70 - ref, abs=1e-5)


def test_effective_count_needs_rising_baselines(tmp_path):
    f = _count_frame(0.25)
    f.loc[(f.role == "baseline") & (f.n_collaborators == 3), "ap50"] = 0.9
    ap_table.write(f, dict(PROV, join_rule="effective_count"), tmp_path / "c")
    with pytest.raises(TableError, match="rising in n"):
        ap_table.load(tmp_path / "c")


# --- mitigated_count: each collaborator read at the row its others' help matches ---------

def _worth_ref(n_row, d, a, t, cap):
    """Worth of one collaborator read on (fractional) probe row n_row, by hand."""
    lo = min(int(np.floor(n_row)), 3)
    f = n_row - lo
    w = lambda r: _count_ref(_probe_fn(r, d, a, t), cap) - (r - 1)  # noqa: E731
    return (1 - f) * w(lo) + f * w(lo + 1)


def _mitigated_uniform_ref(n, a, t, cap):
    centres = 0.5 * (D_EDGES[:-1] + D_EDGES[1:])
    help_ = np.mean([max(0.0, _count_ref(_probe_fn(n, c, a, t), cap) - (n - 1)) for c in centres])
    row = min(max(1.0 + (n - 1) * help_, 1.0), 4.0)
    return _ap_ref(n * np.mean([_worth_ref(row, c, a, t, cap) for c in centres]), cap)


def _mitigated_table(tmp_path, cap=0.25):
    f = _synthetic_frame()
    rows = [dict(role="uniform", n_collaborators=n, distance_lo_m=np.nan, distance_hi_m=np.nan,
                 alpha=a, latency_ms=t, ap50=_mitigated_uniform_ref(n, a, t, cap),
                 ap70=_mitigated_uniform_ref(n, a, t, cap) - 0.1, ap50_se=0.01, ap70_se=0.01)
            for n in range(2, 5) for a in ALPHAS for t in LATS]
    ap_table.write(pd.concat([f, pd.DataFrame(rows)], ignore_index=True),
                   dict(PROV, join_rule="mitigated_count"), tmp_path / "m")
    return ap_table.load(tmp_path / "m")


def test_mitigated_count_fits_the_harm_cap(tmp_path):
    """Uniform cells made by the rule's mean field with cap 0.25: the fit finds it."""
    t = _mitigated_table(tmp_path)
    assert t._grid.harm_cap[0] == pytest.approx(0.25, rel=0.02)
    assert t._grid.eps is None


def test_mitigated_count_matches_closed_form(tmp_path):
    """Against a loop over configurations and collaborators."""
    t = _mitigated_table(tmp_path)
    cap = t._grid.harm_cap[0]
    g, k = 300, 4
    fused, dist, alpha, lat = _mixed_queries(11, g, k, p_fused=0.75, p_dropped=0.15)
    p50, _ = t.predict(fused=fused, alpha=alpha, latency_ms=lat, distance_m=dist)
    want = []
    for i in range(g):
        live = [j for j in range(k) if fused[i, j] and alpha[i, j] > 0]
        n = len(live)
        q = {j: (dist[i, j], alpha[i, j], lat[i, j]) for j in live}
        help_ = {j: max(0.0, _worth_ref(n, *q[j], cap)) for j in live}
        c = sum(_worth_ref(min(max(1 + sum(help_[o] for o in live if o != j), 1), 4), *q[j], cap)
                for j in live)
        want.append(_ap_ref(c, cap))
    np.testing.assert_allclose(p50, np.clip(want, 0, 1), atol=1e-6)  # csv: 6 digits
    # the rows the others' help selects are not the configurations' own: reading every
    # collaborator at row n (the effective-count sum) gives other answers
    own_row = []
    for i in range(g):
        live = [j for j in range(k) if fused[i, j] and alpha[i, j] > 0]
        own_row.append(_ap_ref(sum(_worth_ref(len(live), dist[i, j], alpha[i, j], lat[i, j],
                                              cap) for j in live), cap))
    assert np.abs(np.clip(own_row, 0, 1) - p50).max() > 0.01


def test_mitigated_count_semantics(tmp_path):
    t = _mitigated_table(tmp_path)
    q = dict(latency_ms=np.array([[300.0, 0.0, 0.0]]), distance_m=np.array([[30.0, 10.0, 50.0]]))
    with_zero = t.predict(fused=np.ones((1, 3), bool), alpha=np.array([[0.5, 0.0, 1.0]]), **q)
    without = t.predict(fused=np.array([[True, False, True]]), alpha=np.array([[0.5, 1.0, 1.0]]),
                        **q)
    np.testing.assert_allclose(with_zero, without, atol=1e-12)
    for a, lat in ((0.7, 0.0), (0.1, 500.0)):  # one collaborator: its probe cell exactly
        one = t.predict(fused=np.array([[True]]), alpha=np.array([[a]]),
                        latency_ms=np.array([[lat]]), distance_m=np.array([[30.0]]))[0]
        assert one[0] == pytest.approx(_probe_fn(1, 30.0, a, lat), abs=1e-6)
    # the order of the collaborators does not matter
    rng = np.random.default_rng(3)
    alpha, lat, dist = rng.uniform(0.05, 1, (50, 4)), rng.uniform(0, 500, (50, 4)), \
        rng.uniform(10, 55, (50, 4))
    perm = rng.permutation(4)
    a = t.predict(fused=np.ones((50, 4), bool), alpha=alpha, latency_ms=lat, distance_m=dist)
    b = t.predict(fused=np.ones((50, 4), bool), alpha=alpha[:, perm], latency_ms=lat[:, perm],
                  distance_m=dist[:, perm])
    np.testing.assert_allclose(a, b, atol=1e-12)


def test_mitigated_count_needs_rows_one_to_n(tmp_path):
    f = _synthetic_frame()
    f = f[~((f.role == "probe") & (f.n_collaborators == 2))]
    ap_table.write(f, dict(PROV, join_rule="mitigated_count"), tmp_path / "m")
    with pytest.raises(TableError, match="n_collaborators=1..4"):
        ap_table.load(tmp_path / "m")
