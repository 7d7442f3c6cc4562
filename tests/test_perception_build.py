"""The ``--quick`` table build end to end (CLI), and what it writes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from scjax import ap_table
from scjax.errors import InputError
from scjax.perception import build_table, cells, evaluate, nn, pipeline


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("quick_table")
    assert build_table.main(["--out", str(out), "--quick"]) == 0
    return out


def test_outputs_and_provenance(built):
    for name in ("table.csv", "provenance.json", "weights.npz", "validation.csv", "rd_curve.csv",
                 "figures/rd_curve.png", "figures/table_build.png", "figures/training.png"):
        assert (built / name).is_file(), name
    t = ap_table.load(built)
    prov = t.provenance
    assert prov["quick"] is True
    assert prov["sha256"] == ap_table.sha256_of(built / "table.csv")
    assert prov["model_sha256"] == nn.sha256_file(built / "weights.npz")
    assert prov["join_rule"] == build_table.choose_join_rule(t.frame)
    assert np.isfinite(prov["join_mae"]) and prov["join_n_configs"] == build_table.QUICK.n_validation_configs
    for name in ("codec", "fusion"):  # training ran and lowered its loss
        hist = prov["training_history"][name]
        assert len(hist) >= 2 and hist[-1][1] < hist[0][1]
    assert prov["ap_convention"] == "opencood"
    assert prov["ap_conventions"] == list(evaluate.CONVENTIONS)
    assert prov["pose_noise"] == {"position_m": 0.0, "yaw_deg": 0.0}
    assert prov["metrics"] == ["ap50", "ap70", "bev_iou"]
    assert prov["latency_grid_ms"] == list(build_table.QUICK.latency_ms)
    assert prov["weights_reused"] is False and prov["weights_reused_from"] is None
    params = nn.load_params(built / "weights.npz")
    assert any(k.startswith("codec/") for k in params) and any(k.startswith("fusion/") for k in params)


def test_bev_iou_measured_and_validated(built):
    """Every cell carries the map-view vehicle IoU with its SE; the builder validates its
    join like AP's, and the table predicts it (validation rows reproduce)."""
    t = ap_table.load(built)
    f, prov = t.frame, t.provenance
    assert t.metrics == ("ap50", "ap70", "bev_iou")
    assert f.bev_iou.between(0, 1).all() and (f.bev_iou_se >= 0).all()
    assert prov["bev_iou"]["score_threshold"] == 0.5
    assert prov["bev_iou"]["resolution_m"] == pytest.approx(100 / 256)
    assert prov["max_cell_se"]["bev_iou"] == pytest.approx(f.bev_iou_se.max(), rel=1e-5)
    val = pd.read_csv(built / "validation.csv")
    assert {"bev_iou", "bev_iou_se", "pred_bev_iou"} <= set(val.columns)
    assert prov["join_mae_bev_iou"] == pytest.approx(
        np.abs(val.pred_bev_iou - val.bev_iou).mean(), abs=1e-4)
    for _, r in val.iterrows():
        q = {k: np.array([[float(x) for x in str(r[k]).split()]])
             for k in ("distance_m", "alpha", "latency_ms")}
        got = t.predict_bev_iou(fused=np.ones(q["alpha"].shape, bool), **q)
        assert got[0] == pytest.approx(r.pred_bev_iou, abs=2e-3)  # csv rounds the inputs


def test_table_recipes(tmp_path, capsys):
    """``--table NAME`` sets the shipped table's pose noise and weights; a conflicting
    ``--pose-noise`` or a missing ``--out`` is one line."""
    import argparse

    args = argparse.Namespace(table="pose_noise_strong", out=None, pose_noise=None, weights=None)
    build_table._apply_recipe(args)
    assert args.pose_noise == "0.6,0.6"
    assert args.out == str(ap_table.named_path("pose_noise_strong"))
    assert args.weights == str(ap_table.default_path() / "weights.npz")
    assert build_table._pose_noise(args.pose_noise) == build_table.TABLES[
        "pose_noise_strong"]["pose_noise"]
    assert build_table.main(["--table", "pose_noise_strong", "--pose-noise", "0.2,0.2",
                             "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--pose-noise 0.2,0.2" in err[0] and "0.6,0.6" in err[0]
    assert build_table.main(["--quick"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0]


def test_pose_noise_strong_recipe_reaches_the_build(tmp_path, monkeypatch):
    """``--table pose_noise_strong`` hands the build the 0.6 m / 0.6 deg setup and the
    default's weights; the provenance records the level (``provenance.pose_noise``)."""
    from scjax.perception import provenance

    seen = {}
    monkeypatch.setattr(build_table, "build", lambda out, **kw: seen.update(kw, out=out))
    assert build_table.main(["--table", "pose_noise_strong", "--out", str(tmp_path)]) == 0
    sensor = seen["setup"].sensor
    assert (sensor.pose_sigma_m, sensor.pose_yaw_sigma_deg) == (0.6, 0.6)
    assert seen["weights"] == str(ap_table.default_path() / "weights.npz")
    assert Path(seen["out"]) == tmp_path and seen["seed"] == 0
    assert provenance.pose_noise(seen["setup"]) == {"position_m": 0.6, "yaw_deg": 0.6}


def test_a_recipe_replaces_a_table_only_once_it_is_whole(tmp_path, monkeypatch):
    """``--table`` over an existing table builds beside it and swaps it in at the end (the
    README kept, the old files gone); a build that fails leaves the old table as it was."""
    old = tmp_path / "ap_table_pose_noise"
    (old / "figures").mkdir(parents=True)
    for name, text in (("table.csv", "old"), ("README.md", "notes"), ("figures/x.png", "x")):
        (old / name).write_text(text)

    def fake_build(out, **kw):
        assert Path(out).name == ".ap_table_pose_noise.partial" and not Path(out).exists()
        Path(out).mkdir()
        (Path(out) / "table.csv").write_text("new")

    monkeypatch.setattr(build_table, "build", fake_build)
    assert build_table.main(["--table", "pose_noise", "--out", str(old)]) == 0
    assert (old / "table.csv").read_text() == "new" and (old / "README.md").read_text() == "notes"
    assert not (old / "figures").exists() and sorted(p.name for p in tmp_path.iterdir()) == [
        "ap_table_pose_noise"]

    def failing_build(out, **kw):
        Path(out).mkdir()
        raise InputError("stopped")

    monkeypatch.setattr(build_table, "build", failing_build)
    assert build_table.main(["--table", "pose_noise", "--out", str(old)]) == 2
    assert (old / "table.csv").read_text() == "new"


def test_reusing_cells_without_bev_iou_is_refused(built, tmp_path, capsys):
    old = pd.read_csv(built / "table.csv").drop(columns=["bev_iou", "bev_iou_se"])
    old.to_csv(tmp_path / "old.csv", index=False)
    assert build_table.main(["--out", str(tmp_path / "t"), "--quick", "--weights",
                             str(built / "weights.npz"), "--reuse-cells",
                             str(tmp_path / "old.csv")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--reuse-cells" in err[0] and "bev_iou" in err[0]


def test_join_rule_choice_follows_the_baselines():
    def frame(ap50):
        return pd.DataFrame(dict(role="baseline", n_collaborators=range(len(ap50)), ap50=ap50,
                                 ap70=[a - 0.05 for a in ap50]))

    assert build_table.choose_join_rule(frame([0.5, 0.57, 0.65])) == "mitigated_count"
    assert build_table.choose_join_rule(frame([0.5, 0.57, 0.56])) == "second_order"
    gap = pd.concat([frame([0.5, 0.57, 0.65]),  # probe rows for n = 2 only: no row 1
                     pd.DataFrame(dict(role="probe", n_collaborators=[2], ap50=[0.6], ap70=[0.55]))])
    assert build_table.choose_join_rule(gap) == "effective_count"


def test_table_cells(built):
    f = ap_table.load(built).frame
    plan = build_table.QUICK
    base = f[f.role == "baseline"]
    assert sorted(base.n_collaborators) == list(range(max(plan.n_values) + 1))
    probe = f[f.role == "probe"]
    n_alpha = probe.alpha.nunique()
    assert len(probe) == len(plan.n_values) * (len(plan.distance_edges_m) - 1) * n_alpha * len(
        plan.latency_ms)
    assert {0.0, 0.99, 1.0} <= set(probe.alpha)
    assert (probe[probe.alpha == 0].delivered == 0).all()
    assert (probe[probe.alpha == 1].delivered == 1).all()
    lossy = probe[(probe.alpha > 0) & (probe.alpha < 1)]
    assert (lossy.alpha_used <= lossy.alpha + 1e-9).all()
    for c in ("ap30", "ap50", "ap70", "ap50_opencood", "ap70_opencood", "ap50_global",
              "ap70_global"):
        assert f[c].between(0, 1).all() and (f[c + "_se"] >= 0).all()
    assert set(pipeline.AP_COLUMNS) <= set(f.columns)
    # the declared convention's columns are the opencood ones
    np.testing.assert_array_equal(f.ap50, f.ap50_opencood)
    np.testing.assert_array_equal(f.ap70_se, f.ap70_opencood_se)
    uni = f[f.role == "uniform"]
    assert sorted(uni.n_collaborators.unique()) == [n for n in plan.n_values if n >= 2]
    assert len(uni) == sum(n >= 2 for n in plan.n_values) * n_alpha * len(plan.latency_ms)
    # a dropped probe (alpha = 0) does not depend on its age: the same scenes, nothing sent
    drop = probe[probe.alpha == 0].groupby(["n_collaborators", "distance_lo_m"]).ap50.nunique()
    assert (drop == 1).all()


def test_validation_rows_reproduce(built):
    t = ap_table.load(built)
    val = pd.read_csv(built / "validation.csv")
    for _, r in val.iterrows():
        d = np.array([float(x) for x in str(r.distance_m).split()])
        a = np.array([float(x) for x in str(r.alpha).split()])
        lat = np.array([float(x) for x in str(r.latency_ms).split()])
        p50, _ = t.predict(fused=np.ones((1, len(d)), bool), alpha=a[None], latency_ms=lat[None],
                           distance_m=d[None])
        assert p50[0] == pytest.approx(r.pred_ap50, abs=2e-3)  # csv rounds the inputs
    prov = json.loads((built / "provenance.json").read_text())
    assert prov["join_mae"] == pytest.approx(max(
        np.abs(val.pred_ap50 - val.ap50).mean(), np.abs(val.pred_ap70 - val.ap70).mean()), abs=1e-4)


def test_rd_curve_recorded(built):
    rd = pd.read_csv(built / "rd_curve.csv")
    assert {"log10_lambda", "alpha", "psnr_db"} <= set(rd.columns)
    assert (rd.alpha >= 0).all() and len(rd) == 10


def test_default_latency_grid_is_every_frame():
    assert build_table.BuildPlan().latency_ms == tuple(100.0 * k for k in range(11))


def test_cell_groups_cover_every_role():
    plan = build_table.QUICK
    groups = build_table.cell_groups(plan)
    assert [g.role for g in groups].count("baseline") == max(plan.n_values) + 1
    probes = [g for g in groups if g.role == "probe"]
    assert len(probes) == len(plan.n_values) * (len(plan.distance_edges_m) - 1)
    assert all(g.degraded == (0,) and g.distance_m is not None for g in probes)
    assert all(g.degraded == tuple(range(g.n)) for g in groups if g.role == "uniform")
    with pytest.raises(ValueError, match="role"):
        cells.CellGroup("other", 1, 8)


@pytest.mark.parametrize("bad", ["0.2", "a,b", "-1,0.2", "0.2,nan"])
def test_pose_noise_flag_rejects_bad_input(tmp_path, capsys, bad):
    assert build_table.main(["--out", str(tmp_path), "--quick", f"--pose-noise={bad}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--pose-noise" in err[0]


def test_missing_weights_file_is_one_line(tmp_path, capsys):
    assert build_table.main(["--out", str(tmp_path), "--quick", "--weights",
                             str(tmp_path / "none.npz")]) == 2
    assert "--weights" in capsys.readouterr().err


def test_measure_group_is_reproducible_and_dropped_cells_shared():
    """Same key, same cells bit for bit; a budget that drops every degraded collaborator
    gives one set of flags for every age (measured once)."""
    import jax

    from scjax.perception import codec, fusion

    pf = fusion.init(jax.random.PRNGKey(0))
    pc = codec.init(jax.random.PRNGKey(1))
    g = cells.CellGroup.uniform(2, 4)  # one chunk: one shape to compile
    run = [cells.measure_group(jax.random.PRNGKey(3), g, pf, pc, [0.0, 1.0], [0.0, 200.0],
                               chunk=4, n_boot=5) for _ in range(2)]
    assert pd.DataFrame(run[0]).equals(pd.DataFrame(run[1]))
    rows = pd.DataFrame(run[0])
    assert len(rows) == 4 and set(rows.latency_ms) == {0.0, 200.0}
    drop = rows[rows.alpha == 0.0]
    assert (drop.delivered == 0).all() and drop.ap50_global_se.nunique() == 1
    assert drop.bev_iou.nunique() == 1 and drop.bev_iou_se.nunique() == 1
    assert (rows[rows.alpha == 1.0].delivered == 1).all()


def test_top_up_continues_the_same_scene_stream():
    """A group topped up past its standard-error target is the group measured with more
    scenes from the start (the same chunks of the same key stream); without a target it
    keeps its count, and a target it meets adds nothing."""
    import jax

    from scjax.perception import codec, fusion

    pf = fusion.init(jax.random.PRNGKey(0))
    pc = codec.init(jax.random.PRNGKey(1))
    args = (pf, pc, [0.0, 1.0], [0.0, 100.0])
    key = jax.random.PRNGKey(4)
    # chunks of 4 throughout (one shape to compile): 8 scenes, topped up by 4 to 12
    grown = pd.DataFrame(cells.measure_group(key, cells.CellGroup.probe(1, 8, 0, 50), *args,
                                             chunk=4, n_boot=5, se_target=-1.0, top_up=4,
                                             max_scenes=12))
    direct = pd.DataFrame(cells.measure_group(key, cells.CellGroup.probe(1, 12, 0, 50), *args,
                                              chunk=4, n_boot=5))
    assert (grown.n_scenes == 12).all()
    pd.testing.assert_frame_equal(grown, direct)
    kept = pd.DataFrame(cells.measure_group(key, cells.CellGroup.probe(1, 8, 0, 50), *args,
                                            chunk=4, n_boot=5, se_target=1.0, top_up=4))
    assert (kept.n_scenes == 8).all() and not kept.equals(grown)
