"""AP lookup table: loading, checksums, query checks, the mitigated-count and uniform join
rules against hand-written references (``ap_synthetic``), and the shipped default."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from ap_synthetic import (
    CAP,
    PROV,
    ap_ref,
    base_fn,
    mitigated_frame,
    mixed_queries,
    probe_fn,
    worth_ref,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scjax import ap_table
from scjax.errors import InputError, TableError
from scjax.perception import opencood

FIXTURE = Path(__file__).parent / "fixtures" / "opencood"


@pytest.fixture(scope="module")
def table_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("ap") / "t"
    ap_table.write(mitigated_frame(), PROV, out)
    return out


@pytest.fixture(scope="module")
def table(table_dir):
    return ap_table.load(table_dir)


def test_write_load_roundtrip(table_dir, table):
    assert table.path == table_dir / "table.csv"
    assert table.provenance["sha256"] == ap_table.sha256_of(table.path)
    assert {"alpha", "latency_ms", "ap50", "ap70", "ap50_se", "ap70_se"} <= set(table.frame.columns)
    assert ap_table.load(table_dir / "table.csv").provenance == table.provenance
    assert table.join_rule == "mitigated_count"
    assert table.alpha_range == (0.0, 1.0) and table.latency_range_ms == (0.0, 500.0)
    assert table.distance_range_m == (0.0, 70.0)


def test_no_fusion_is_ego_baseline(table):
    f = np.zeros((3, 4), bool)
    p50, p70 = table.predict(fused=f, alpha=np.nan * np.ones((3, 4)), latency_ms=np.ones((3, 4)),
                             distance_m=np.full((3, 4), 500.0))
    np.testing.assert_allclose(p50, base_fn(0))
    np.testing.assert_allclose(p70, base_fn(0) - 0.1)
    assert p50.dtype == np.float64 and p50.shape == (3,)


def test_vectorised_equals_loop(table):
    rng = np.random.default_rng(1)
    fused = rng.uniform(size=(40, 3)) < 0.7
    q = dict(alpha=rng.uniform(0, 1, (40, 3)), latency_ms=rng.uniform(0, 500, (40, 3)),
             distance_m=rng.uniform(0, 70, (40, 3)))
    full = table.predict(fused=fused, **q)
    loop = [table.predict(fused=fused[i:i + 1], **{k: v[i:i + 1] for k, v in q.items()})
            for i in range(40)]
    np.testing.assert_array_equal(full[0], [p[0][0] for p in loop])
    np.testing.assert_array_equal(full[1], [p[1][0] for p in loop])


def test_blocks_do_not_change_results(table):
    """Large queries run in blocks of geometries: the same bits as one geometry at a time."""
    fused, dist, alpha, lat = mixed_queries(2, 40_000, 4, p_fused=0.7, p_dropped=0.1)
    big = table.predict(fused=fused, alpha=alpha, latency_ms=lat, distance_m=dist)
    sel = np.r_[0:3, 16_383:16_386, 39_997:40_000]
    small = table.predict(fused=fused[sel], alpha=alpha[sel], latency_ms=lat[sel],
                          distance_m=dist[sel])
    np.testing.assert_array_equal(big[0][sel], small[0])
    np.testing.assert_array_equal(big[1][sel], small[1])


def test_distance_clamped_within_outer_half_bins(table):
    f = np.ones((1, 1), bool)
    kw = dict(fused=f, alpha=np.ones((1, 1)), latency_ms=np.zeros((1, 1)))
    assert table.predict(distance_m=np.zeros((1, 1)), **kw)[0] == table.predict(
        distance_m=np.full((1, 1), 10.0), **kw)[0]
    assert table.predict(distance_m=np.full((1, 1), 70.0), **kw)[0] == table.predict(
        distance_m=np.full((1, 1), 55.0), **kw)[0]


@pytest.mark.parametrize("field,value", [("alpha", 1.2), ("alpha", -0.1), ("latency_ms", 600.0),
                                         ("latency_ms", -1.0), ("distance_m", 71.0)])
def test_out_of_range_names_field(table, field, value):
    q = dict(alpha=np.ones((2, 2)), latency_ms=np.zeros((2, 2)), distance_m=np.full((2, 2), 30.0))
    q[field] = q[field].copy()
    q[field][1, 0] = value
    with pytest.raises(TableError, match=f"{field}={value} is outside") as e:
        table.predict(fused=np.ones((2, 2), bool), clamp_latency=False, **q)
    assert "\n" not in str(e.value)
    fused = np.ones((2, 2), bool)  # not fused -> ignored
    fused[1, 0] = False
    table.predict(fused=fused, clamp_latency=False, **q)


def test_latency_clamp_is_the_sweeps_default(table):
    """Ages beyond the table's largest count as that one by default (the sweep's
    ``clamp_latency=true``, ap_table.CLAMP_LATENCY); clamp_latency=False refuses them."""
    q = dict(fused=np.ones((1, 1), bool), alpha=np.ones((1, 1)), distance_m=np.full((1, 1), 30.0))
    far = table.predict(latency_ms=np.full((1, 1), 5000.0), **q)[0]
    never = table.predict(latency_ms=np.full((1, 1), np.inf), clamp_latency=True, **q)[0]
    edge = table.predict(latency_ms=np.full((1, 1), 500.0), **q)[0]
    assert far == edge == never
    with pytest.raises(TableError, match="latency_ms must be finite where fused, got inf"):
        table.predict(latency_ms=np.full((1, 1), np.inf), clamp_latency=False, **q)


def test_too_many_collaborators(table):
    with pytest.raises(TableError, match="fused"):
        table.predict(fused=np.ones((1, 5), bool), alpha=np.ones((1, 5)),
                      latency_ms=np.zeros((1, 5)), distance_m=np.ones((1, 5)))


def test_checksum_mismatch(tmp_path, table_dir):
    shutil.copytree(table_dir, tmp_path / "t")
    p = tmp_path / "t" / "table.csv"
    p.write_text(p.read_text().replace("0.45", "0.46", 1))
    with pytest.raises(TableError, match="checksum mismatch") as e:
        ap_table.load(tmp_path / "t")
    assert "table.csv" in str(e.value)


def test_unknown_name_and_missing_files(tmp_path):
    with pytest.raises(TableError, match="unknown AP table 'nope'"):
        ap_table.load("nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(TableError, match="does not exist"):
        ap_table.load(tmp_path / "empty")
    with pytest.raises(TableError, match=r"AP table 'x+\.\.\.': File name too long") as e:
        ap_table.load("x" * 300)  # a name too long for the file system: one short line
    assert len(str(e.value)) < 200


def test_missing_columns_and_provenance(tmp_path, table_dir):
    frame = pd.read_csv(table_dir / "table.csv").drop(columns=["ap70_se"])
    ap_table.write(frame, PROV, tmp_path / "t")
    with pytest.raises(TableError, match=r"missing columns \['ap70_se'\]"):
        ap_table.load(tmp_path / "t")
    prov = json.loads((tmp_path / "t" / "provenance.json").read_text())
    del prov["join_mae"]
    (tmp_path / "t" / "provenance.json").write_text(json.dumps(prov))
    with pytest.raises(TableError, match="join_mae"):
        ap_table.load(tmp_path / "t")


def test_superseded_and_unknown_rules_are_refused():
    for rule, msg in (("effective_count", "superseded; the library reads mitigated_count, "
                                          "uniform"), ("magic", "unknown join_rule 'magic'")):
        with pytest.raises(TableError, match=msg):
            ap_table.from_frame(mitigated_frame(), dict(PROV, join_rule=rule))


# --- mitigated_count: each collaborator read at the row its others' help matches ---------

def test_mitigated_count_fits_the_harm_cap(table):
    """Uniform cells made by the rule's mean field with cap 0.25: the fit finds it (the
    candidates are 1 % apart)."""
    np.testing.assert_allclose(table.rule.harm_cap, CAP, rtol=0.02)


def test_a_fitted_cap_is_reused_only_for_the_same_cells():
    """The fits are kept by the cells they read: a table whose uniform cells follow
    another cap fits that cap (never a kept one), and a kept cap is what fitting afresh
    gives (the three-metric rule's caps are the AP rule's and the BEV rule's)."""
    from scjax.ap_table.rules import mitigated_count

    first = ap_table.from_frame(mitigated_frame(cap=0.25), PROV).rule.harm_cap
    other = ap_table.from_frame(mitigated_frame(cap=0.5), PROV).rule.harm_cap
    again = ap_table.from_frame(mitigated_frame(cap=0.25), PROV).rule.harm_cap
    np.testing.assert_allclose(first, 0.25, rtol=0.02)
    np.testing.assert_allclose(other, 0.5, rtol=0.02)
    mitigated_count._FITTED.clear()
    fresh = ap_table.from_frame(mitigated_frame(cap=0.25), PROV).rule.harm_cap
    np.testing.assert_array_equal(again, fresh)
    np.testing.assert_array_equal(first, fresh)
    t = ap_table.load("default")
    all_caps = t._all_rule.harm_cap
    np.testing.assert_array_equal(all_caps, [*t.rule.harm_cap, t.bev_rule.harm_cap[0]])
    mitigated_count._FITTED.clear()
    np.testing.assert_array_equal(mitigated_count.MitigatedCount.fit(t._all_rule.cells).harm_cap,
                                  all_caps)


def test_mitigated_count_matches_closed_form(table):
    """Against a loop over configurations and collaborators."""
    cap = table.rule.harm_cap[0]
    g, k = 300, 4
    fused, dist, alpha, lat = mixed_queries(11, g, k, p_fused=0.75, p_dropped=0.15)
    p50, _ = table.predict(fused=fused, alpha=alpha, latency_ms=lat, distance_m=dist)
    want = []
    for i in range(g):
        live = [j for j in range(k) if fused[i, j] and alpha[i, j] > 0]
        n = len(live)
        q = {j: (dist[i, j], alpha[i, j], lat[i, j]) for j in live}
        help_ = {j: max(0.0, worth_ref(n, *q[j], cap)) for j in live}
        c = sum(worth_ref(min(max(1 + sum(help_[o] for o in live if o != j), 1), 4), *q[j], cap)
                for j in live)
        want.append(ap_ref(c, cap))
    np.testing.assert_allclose(p50, np.clip(want, 0, 1), atol=1e-6)  # csv: 6 digits
    # the rows the others' help selects are not the configurations' own: reading every
    # collaborator at row n (the effective-count sum) gives other answers
    own_row = []
    for i in range(g):
        live = [j for j in range(k) if fused[i, j] and alpha[i, j] > 0]
        own_row.append(ap_ref(sum(worth_ref(len(live), dist[i, j], alpha[i, j], lat[i, j],
                                            cap) for j in live), cap))
    assert np.abs(np.clip(own_row, 0, 1) - p50).max() > 0.01


def test_mitigated_count_semantics(table):
    q = dict(latency_ms=np.array([[300.0, 0.0, 0.0]]), distance_m=np.array([[30.0, 10.0, 50.0]]))
    with_zero = table.predict(fused=np.ones((1, 3), bool), alpha=np.array([[0.5, 0.0, 1.0]]), **q)
    without = table.predict(fused=np.array([[True, False, True]]),
                            alpha=np.array([[0.5, 1.0, 1.0]]), **q)
    np.testing.assert_array_equal(with_zero, without)
    for a, lat in ((0.7, 0.0), (0.1, 500.0)):  # one collaborator: its probe cell exactly
        one = table.predict(fused=np.array([[True]]), alpha=np.array([[a]]),
                            latency_ms=np.array([[lat]]), distance_m=np.array([[30.0]]))[0]
        assert one[0] == pytest.approx(probe_fn(1, 30.0, a, lat), abs=1e-6)
    assert probe_fn(1, 30.0, 0.1, 500.0) < base_fn(0)  # the harmful branch was exercised
    rng = np.random.default_rng(3)  # the order of the collaborators does not matter
    alpha, lat, dist = (rng.uniform(0.05, 1, (50, 4)), rng.uniform(0, 500, (50, 4)),
                        rng.uniform(10, 55, (50, 4)))
    perm = rng.permutation(4)
    a = table.predict(fused=np.ones((50, 4), bool), alpha=alpha, latency_ms=lat, distance_m=dist)
    b = table.predict(fused=np.ones((50, 4), bool), alpha=alpha[:, perm],
                      latency_ms=lat[:, perm], distance_m=dist[:, perm])
    np.testing.assert_allclose(a, b, atol=1e-12)


def test_mitigated_count_needs_rows_one_to_n():
    f = mitigated_frame()
    f = f[~((f.role.isin(["probe", "uniform"])) & (f.n_collaborators == 2))]
    with pytest.raises(TableError, match="n_collaborators=1..4"):
        ap_table.from_frame(f, PROV)


def test_mitigated_count_needs_rising_baselines():
    f = mitigated_frame()
    f.loc[(f.role == "baseline") & (f.n_collaborators == 3), "ap50"] = 0.9
    with pytest.raises(TableError, match="rising in n"):
        ap_table.from_frame(f, PROV)


def test_mitigated_count_needs_uniform_cells():
    f = mitigated_frame()
    with pytest.raises(TableError, match="needs role='uniform' rows"):
        ap_table.from_frame(f[f.role != "uniform"], PROV)
    clean = (f.role == "uniform") & (f.n_collaborators == 3) & (f.alpha == 1) & (f.latency_ms == 0)
    with pytest.raises(TableError, match="uniform cell n_collaborators=3 alpha=1 latency_ms=0"):
        ap_table.from_frame(f[~clean], PROV)


# --- the shipped default table ---------------------------------------------------------------

def test_default_loads_and_verifies():
    t = ap_table.load("default")
    prov = t.provenance
    for key in ("sha256", "join_mae", "seed", "model_sha256", "n_scenes", "code_version", "date"):
        assert key in prov
    assert prov["sha256"] == ap_table.sha256_of(t.path)
    assert not prov["quick"]
    weights = t.path.parent / prov["weights_file"]
    assert ap_table.sha256_of(weights) == prov["model_sha256"]
    assert np.isfinite(prov["join_mae"])
    assert t.join_rule == prov["join_rule"] == "mitigated_count"


def test_default_trends():
    """AP rises with clean collaborators; falls as alpha falls and as data age grows."""
    f = ap_table.load("default").frame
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


def test_default_predict_semantics():
    t = ap_table.load("default")
    rng = np.random.default_rng(0)
    g = 2_000
    fused = rng.uniform(size=(g, 4)) < 0.6
    q = dict(alpha=rng.uniform(0, 1, (g, 4)),
             latency_ms=rng.uniform(0, t.latency_range_ms[1], (g, 4)),
             distance_m=rng.uniform(0, 70, (g, 4)))
    p50, p70 = t.predict(fused=fused, **q)
    assert np.all((p50 >= 0) & (p50 <= 1) & (p70 >= 0) & (p70 <= 1))
    assert np.all(p70 <= p50 + 0.05)
    base0 = t.frame[(t.frame.role == "baseline") & (t.frame.n_collaborators == 0)].ap50.item()
    nf = t.predict(fused=np.zeros((2, 4), bool), **{k: v[:2] for k, v in q.items()})[0]
    np.testing.assert_allclose(nf, base0)  # No Fusion = the ego-alone baseline row
    f = t.frame
    one = f[(f.role == "probe") & (f.n_collaborators == 1) & (f.alpha == 1)
            & (f.latency_ms == 200)].iloc[2]
    got = t.predict(fused=np.array([[True]]), alpha=np.array([[one.alpha]]),
                    latency_ms=np.array([[one.latency_ms]]),
                    distance_m=np.array([[0.5 * (one.distance_lo_m + one.distance_hi_m)]]))
    assert got[0][0] == pytest.approx(one.ap50, abs=1e-9)  # a single collaborator: its cell


# --- OpenCOOD importer and the uniform rule -------------------------------------------------

def test_read_eval_yaml():
    ev = opencood.read_eval_yaml(FIXTURE / "runs" / "n2_a0.25_t200" / "eval.yaml")
    assert ev == {"ap30": 0.581, "ap50": 0.551, "ap70": 0.309}


def test_import_fixture_and_predict(tmp_path):
    t = opencood.import_runs(FIXTURE / "manifest.csv", out_dir=tmp_path / "oc")
    assert t.provenance["join_rule"] == t.join_rule == "uniform"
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
    # midway in alpha interpolates linearly; the rule reads the mean alpha and mean age
    mid = t.predict(fused=np.array([[True]]), alpha=np.array([[0.625]]),
                    latency_ms=np.array([[0.0]]), distance_m=np.array([[10.0]]))[0][0]
    lo = f[(f.role == "probe") & (f.n_collaborators == 1) & (f.latency_ms == 0)
           & f.alpha.isin([0.25, 1.0])]
    assert mid == pytest.approx(lo.ap50.mean())
    pair = t.predict(fused=np.ones((1, 2), bool), alpha=np.array([[0.25, 1.0]]),
                     latency_ms=np.array([[0.0, 200.0]]), distance_m=np.array([[5.0, 60.0]]))
    same = t.predict(fused=np.ones((1, 2), bool), alpha=np.full((1, 2), 0.625),
                     latency_ms=np.full((1, 2), 100.0), distance_m=np.full((1, 2), 30.0))
    np.testing.assert_array_equal(pair, same)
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


# --- bad arguments and files the tool reads back --------------------------------------


@pytest.mark.parametrize("bad", [None, 3, ["default"], b"default"])
def test_load_of_something_that_is_no_name_or_path_is_one_line(bad):
    with pytest.raises(InputError, match=r"^AP table: name_or_path must be a") as e:
        ap_table.load(bad)
    assert "\n" not in str(e.value)


def test_a_provenance_nested_too_deeply_is_one_line_naming_the_file(tmp_path, table_dir):
    shutil.copytree(table_dir, tmp_path / "t")
    p = tmp_path / "t" / "provenance.json"
    p.write_text("[" * 100_000 + "]" * 100_000)  # a RecursionError traceback before
    with pytest.raises(TableError, match="nested too deeply") as e:
        ap_table.load(tmp_path / "t")
    assert str(p) in str(e.value)


@pytest.mark.parametrize("value", [np.nan, -0.25, 1.5, "lots"])
def test_a_resealed_table_with_a_bad_alpha_used_names_the_file_and_column(tmp_path, value):
    # A NaN was skipped by the curve's mean and moved the transmit columns; a negative one
    # failed later naming neither the file nor the column.
    frame = mitigated_frame()
    frame["alpha_used"] = frame["alpha_used"].astype(object)
    row = int(np.flatnonzero(frame["role"].eq("probe"))[3])
    frame.loc[row, "alpha_used"] = value
    ap_table.write(frame, PROV, tmp_path / "t")  # re-sealed: the checksum matches
    with pytest.raises(TableError, match=rf"column alpha_used, line {row + 2}: ") as e:
        ap_table.load(tmp_path / "t")
    assert str(tmp_path / "t" / "table.csv") in str(e.value) and "[0, 1]" in str(e.value)


_SHIPPED: dict = {}


def _shipped():
    """The default table's frame, provenance and its predictions under every convention."""
    if not _SHIPPED:
        from scjax.ap_table import files

        root = files.default_path()
        table = ap_table.load(root)
        _SHIPPED.update(frame=pd.read_csv(root / "table.csv"),
                        prov=json.loads((root / "provenance.json").read_text()),
                        predictions=_predictions(table))
    return _SHIPPED


def _predictions(table) -> dict:
    rng = np.random.default_rng(5)
    g, k = 6, 4
    query = dict(fused=rng.random((g, k)) < 0.6, alpha=rng.choice([0.0132, 0.2, 0.7, 1.0], (g, k)),
                 latency_ms=rng.choice([0.0, 100.0, 250.0], (g, k)),
                 distance_m=rng.uniform(5.0, 100.0, (g, k)))
    out = {}
    for name in table.conventions:
        got = table.with_convention(name).predict(**query)
        out[name] = [np.asarray(x).tobytes() for x in (got if isinstance(got, tuple) else [got])]
    return out


_INVALID = [np.nan, -1.0, -1e-9, 1e300, "x", "inf", ""]


def _perturbed_table_gives_an_error_naming_it_or_the_same_predictions(tmp_path, frame, prov,
                                                                      names):
    ap_table.write(frame, {k: v for k, v in prov.items() if k != "sha256"}, tmp_path)
    shipped = _shipped()
    try:
        table = ap_table.load(tmp_path)
        got = _predictions(table)
    except TableError as exc:
        text = str(exc)
        assert "\n" not in text and str(tmp_path) in text, text
        assert any(n in text for n in names), (names, text)
        return
    assert got == shipped["predictions"], names  # the value was in a column no AP reads


@settings(max_examples=20, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_table_with_one_cell_made_invalid_names_file_and_column_or_predicts_the_same(
        tmp_path_factory, data):
    shipped = _shipped()
    frame = shipped["frame"].copy()
    column = data.draw(st.sampled_from(list(frame.columns)))
    row = data.draw(st.integers(0, len(frame) - 1))
    value = data.draw(st.sampled_from(_INVALID))
    frame[column] = frame[column].astype(object)
    frame.loc[row, column] = value
    # the message names the column, or the cell by its key columns (a bin's both edges)
    names = [column] + (["distance_m=", "distance_lo_m"] if column.startswith("distance")
                        else []) + (["row", "cell"] if column in ("role", "n_collaborators")
                                    else [])
    _perturbed_table_gives_an_error_naming_it_or_the_same_predictions(
        tmp_path_factory.mktemp("t"), frame, shipped["prov"], names)


@settings(max_examples=15, deadline=None)
@given(data=st.data())
def test_a_table_with_one_provenance_field_made_invalid_names_file_and_field_or_predicts_the_same(
        tmp_path_factory, data):
    shipped = _shipped()
    prov = dict(shipped["prov"])
    field = data.draw(st.sampled_from(sorted(k for k in prov if k != "sha256")))
    prov[field] = data.draw(st.sampled_from([None, -1, "x", [], {}, 1e300, ["nope"]]))
    _perturbed_table_gives_an_error_naming_it_or_the_same_predictions(
        tmp_path_factory.mktemp("t"), shipped["frame"], prov, [field, "provenance"])


# --- the optional BEV IoU metric and clamped ages --------------------------------------------

def _with_bev(frame):
    """The synthetic cells with a BEV IoU column equal to their AP@0.5."""
    f = frame.copy()
    f["bev_iou"], f["bev_iou_se"] = f["ap50"], 0.005
    return f


def test_bev_iou_is_joined_by_the_tables_rule(tmp_path):
    """A table whose bev_iou cells equal its AP@0.5 cells predicts the BEV IoU equal to
    AP@0.5 (same rule, same fit) everywhere; the column is checked and named like AP's."""
    ap_table.write(_with_bev(mitigated_frame()), PROV, tmp_path / "b")
    t = ap_table.load(tmp_path / "b")
    assert t.metrics == ("ap50", "ap70", "bev_iou")
    fused, dist, alpha, lat = mixed_queries(5, 200, 4, p_fused=0.7, p_dropped=0.1)
    q = dict(fused=fused, distance_m=dist, alpha=alpha, latency_ms=lat)
    np.testing.assert_array_equal(t.predict_bev_iou(**q), t.predict(**q)[0])
    bad = _with_bev(mitigated_frame())
    bad.loc[bad.index[7], "bev_iou"] = np.nan
    ap_table.write(bad, PROV, tmp_path / "nan")
    nan = ap_table.load(tmp_path / "nan")  # AP still works
    nan.predict(**q)
    with pytest.raises(TableError, match=r"cell role=probe .*: bev_iou is NaN$"):
        nan.predict_bev_iou(**q)


def test_table_without_bev_iou_says_so(table):
    assert table.metrics == ("ap50", "ap70")
    with pytest.raises(TableError, match="has no map-view vehicle IoU .*rebuild it") as e:
        table.predict_bev_iou(fused=np.ones((1, 1), bool), alpha=np.ones((1, 1)),
                              latency_ms=np.zeros((1, 1)), distance_m=np.full((1, 1), 30.0))
    assert "\n" not in str(e.value)


def test_clamped_ages_are_counted(table):
    heard = [table.clamp_count(fused=np.array([[True, True, False]]),
                               latency_ms=np.array([[5000.0, 100.0, 9e9]])),
             table.clamp_count(fused=np.array([[True, True, False]]),
                               latency_ms=np.array([[np.inf, 600.0, 0.0]])),
             table.clamp_count(fused=np.ones((1, 2), bool), latency_ms=500.0)]
    total = sum(heard, ap_table.ClampCount())
    assert (total.links, total.latency) == (6, 3)  # the unfused 9e9 is not a link
    assert total.latency_max_ms == 500.0 and total.worst_ms == np.inf
    msg = total.warning("t")
    assert msg.startswith("warning: AP table t: 50% of the fused links read from it (3 of 6) "
                          "had a data age beyond its 500 ms (some never delivered)")
    assert "\n" not in msg
    late = ap_table.ClampCount(10, 1, 1000.0, 3.8e7).warning("t")
    assert "(up to 38000 s)" in late
    assert ap_table.ClampCount(links=4).warning("t") is None
    # the links counted are the ones predict reads at the table's largest age
    q = dict(fused=np.ones((1, 2), bool), alpha=np.ones((1, 2)), distance_m=np.full((1, 2), 30.0))
    far = table.predict(latency_ms=np.array([[5000.0, 100.0]]), clamp_latency=True, **q)
    edge = table.predict(latency_ms=np.array([[500.0, 100.0]]), **q)
    assert far == edge


def test_predict_metrics_is_predict_and_predict_bev_iou_bit_for_bit(tmp_path):
    """One query, one pass of the rule over the three metrics' cells: the values of
    ``predict`` and ``predict_bev_iou``, and those of the AP rule and the BEV rule fitted
    on their own (each metric's cells are read on their own, so reading all three at once,
    as all three methods do, changes no bit)."""
    f = mitigated_frame()
    f["bev_iou"], f["bev_iou_se"] = (f["ap50"] * 0.9 + 0.05).clip(0, 1), 0.005
    ap_table.write(f, PROV, tmp_path / "t")
    t = ap_table.load(tmp_path / "t")
    rng = np.random.default_rng(3)
    g = 3000
    q = dict(fused=rng.uniform(size=(g, 4)) < 0.7,
             alpha=rng.choice(t.cells.alpha, (g, 4)), latency_ms=rng.uniform(0, 600, (g, 4)),
             distance_m=rng.uniform(*t.distance_range_m, (g, 4)))
    got = t.predict_metrics(**q)
    assert list(got) == ["ap50", "ap70", "bev_iou"]
    ap50, ap70 = t.predict(**q)
    for name, want in (("ap50", ap50), ("ap70", ap70), ("bev_iou", t.predict_bev_iou(**q))):
        assert got[name].dtype == np.float64
        assert got[name].tobytes() == want.tobytes(), name
    query = t._query(q["fused"], q["alpha"], q["latency_ms"], q["distance_m"], True)
    alone = {"ap50": t._run(t.rule, query)[0], "ap70": t._run(t.rule, query)[1],
             "bev_iou": t._run(t.bev_rule, query)[0]}
    for name, want in alone.items():
        assert got[name].tobytes() == want.astype(np.float64).tobytes(), name
    plain = ap_table.load(tmp_path / "t")
    plain_frame = mitigated_frame()
    ap_table.write(plain_frame, PROV, tmp_path / "p")
    only_ap = ap_table.load(tmp_path / "p").predict_metrics(**q)
    assert list(only_ap) == ["ap50", "ap70"]
    assert plain.metrics == ("ap50", "ap70", "bev_iou")
