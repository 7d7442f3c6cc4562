"""AP conventions of a table (``opencood`` / ``global``, see
:mod:`scjax.ap_table.conventions`): what a table declares and holds, predicting from
another convention's columns, named tables, and the OpenCOOD importer's marking."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from ap_synthetic import PROV, mitigated_frame, mixed_queries

from scjax import ap_table
from scjax.errors import TableError
from scjax.perception import opencood

FIXTURE = Path(__file__).parent / "fixtures" / "opencood"
NEW_PROV = dict(PROV, ap_convention="opencood", ap_conventions=["opencood", "global"],
                pose_noise={"position_m": 0.2, "yaw_deg": 0.2})


def two_convention_frame() -> pd.DataFrame:
    """Declared (opencood) cells from harm cap 0.25, global cells from harm cap 0.4."""
    f, g = mitigated_frame(cap=0.25), mitigated_frame(cap=0.4)
    for col in ("ap50", "ap70"):
        f[f"{col}_opencood"], f[f"{col}_opencood_se"] = f[col], f[f"{col}_se"]
        f[f"{col}_global"], f[f"{col}_global_se"] = g[col], g[f"{col}_se"]
    return f


@pytest.fixture(scope="module")
def new_table(tmp_path_factory):
    out = tmp_path_factory.mktemp("conv") / "t"
    ap_table.write(two_convention_frame(), NEW_PROV, out)
    return ap_table.load(out)


def _queries():
    fused, dist, alpha, lat = mixed_queries(21, 200, 4, p_fused=0.8, p_dropped=0.1)
    return dict(fused=fused, distance_m=dist, alpha=alpha, latency_ms=lat)


def test_legacy_table_reads_as_global_only(tmp_path):
    ap_table.write(mitigated_frame(), PROV, tmp_path / "t")
    t = ap_table.load(tmp_path / "t")
    assert t.convention == "global" and t.conventions == ("global",)
    assert t.with_convention("global") is t
    with pytest.raises(TableError, match=r"ap_convention='opencood': AP table .* holds only "
                                         r"global$") as e:
        t.with_convention("opencood")
    assert "\n" not in str(e.value)


def test_shipped_default_is_a_legacy_global_table():
    t = ap_table.load("default")
    if "ap_convention" in t.provenance:  # a rebuilt table declares its convention
        assert t.convention == t.provenance["ap_convention"]
    else:
        assert t.convention == "global" and t.conventions == ("global",)


def test_declared_and_available(new_table):
    assert new_table.convention == "opencood"
    assert new_table.conventions == ("opencood", "global")
    assert new_table.provenance["pose_noise"] == {"position_m": 0.2, "yaw_deg": 0.2}
    assert new_table.with_convention("opencood") is new_table


def test_with_convention_predicts_from_its_columns(new_table):
    g = new_table.with_convention("global")
    assert g.convention == "global" and g.with_convention("opencood") is new_table
    assert g.with_convention("global") is g
    np.testing.assert_allclose(new_table.rule.harm_cap, 0.25, rtol=0.02)
    np.testing.assert_allclose(g.rule.harm_cap, 0.4, rtol=0.02)  # fitted on the global cells
    # the same as a table whose declared columns are the global ones
    f = new_table.frame.copy()
    f["ap50"], f["ap70"] = f["ap50_global"], f["ap70_global"]
    f = f.drop(columns=[c for c in f.columns if c.endswith(("_opencood", "_opencood_se"))])
    direct = ap_table.from_frame(f, dict(PROV, ap_convention="global",
                                         ap_conventions=["global"]))
    q = _queries()
    np.testing.assert_array_equal(g.predict(**q), direct.predict(**q))
    assert not np.array_equal(g.predict(**q), new_table.predict(**q))


def test_missing_convention_is_one_line(new_table):
    with pytest.raises(TableError, match=r"ap_convention='voc': AP table .* holds only "
                                         r"opencood, global$"):
        new_table.with_convention("voc")


@pytest.mark.parametrize("prov,drop,message", [
    (dict(ap_convention="global"), (), r"lacks its columns \['ap50_opencood'"),
    (dict(ap_convention="voc", ap_conventions=["voc"]), (), "unknown AP convention 'voc'"),
    (dict(ap_conventions=["global"]), (), "ap_convention 'opencood' is not among"),
    ({}, ("ap70_global_se",), r"lacks its columns \['ap70_global_se'\]"),
    (dict(ap_conventions="opencood"), (), "must be a list of names"),
])
def test_provenance_defects(prov, drop, message):
    f = two_convention_frame().drop(columns=list(drop))
    if prov.get("ap_convention") == "global":  # declares global, lists opencood without columns
        prov = dict(prov, ap_conventions=["global", "opencood"])
        f = f.drop(columns=[c for c in f.columns if "_opencood" in c])
    with pytest.raises(TableError, match=message) as e:
        ap_table.from_frame(f, dict(NEW_PROV, **prov))
    assert "\n" not in str(e.value)


def test_declared_copy_must_agree():
    f = two_convention_frame()
    f.loc[5, "ap70_opencood"] += 0.01
    with pytest.raises(TableError, match="ap70 .* differs from ap70_opencood in data row 6"):
        ap_table.from_frame(f, NEW_PROV)


def test_named_tables_resolve_into_the_package():
    assert ap_table.named_path("pose_noise").name == "ap_table_pose_noise"
    assert ap_table.named_path("pose_noise").parent == ap_table.default_path().parent
    assert "pose_noise" in ap_table.NAMED_TABLES
    if ap_table.named_path("pose_noise").is_dir():
        t = ap_table.load("pose_noise")
        assert {"position_m", "yaw_deg"} <= set(t.provenance["pose_noise"])
    else:
        with pytest.raises(TableError, match=r"^AP table 'pose_noise' is not installed \(.*"
                                             r"ap_table_pose_noise does not exist\)$"):
            ap_table.load("pose_noise")


# --- the importer marks what it read ---------------------------------------------------------

def _with_global_sort(tmp_path, *, drop_opencood=False, skip=()):
    """The fixture runs plus an ``eval_global_sort.yaml`` beside each ``eval.yaml``, its AP
    0.02 lower (``skip``: runs left without one)."""
    root = tmp_path / "oc"
    shutil.copytree(FIXTURE, root)
    for run in (root / "runs").iterdir():
        ev = run / "eval.yaml"
        if run.name not in skip:
            vals = opencood.read_eval_yaml(ev)
            (run / "eval_global_sort.yaml").write_text(
                f"ap30: {vals['ap30'] - 0.02}\nap_50: {vals['ap50'] - 0.02}\n"
                f"ap_70: {vals['ap70'] - 0.02}\n")
        if drop_opencood:
            ev.unlink()
    return root / "manifest.csv"


def test_import_eval_yaml_is_opencood(tmp_path):
    t = opencood.import_runs(FIXTURE / "manifest.csv", out_dir=tmp_path / "t")
    assert t.provenance["ap_convention"] == t.convention == "opencood"
    assert t.conventions == ("opencood",)
    f = t.frame
    np.testing.assert_array_equal(f["ap50_opencood"], f["ap50"])
    np.testing.assert_array_equal(f["ap70_opencood"], f["ap70"])
    assert f["ap50_opencood_se"].isna().all()
    with pytest.raises(TableError, match="holds only opencood$"):
        t.with_convention("global")


def test_import_both_conventions(tmp_path):
    t = opencood.import_runs(_with_global_sort(tmp_path), out_dir=tmp_path / "t")
    assert t.convention == "opencood" and t.conventions == ("opencood", "global")
    q = dict(fused=np.array([[True, True, False]]), alpha=np.full((1, 3), 0.25),
             latency_ms=np.full((1, 3), 200.0), distance_m=np.full((1, 3), 30.0))
    assert t.predict(**q)[0][0] == pytest.approx(0.551)  # the run's eval.yaml
    assert t.with_convention("global").predict(**q)[0][0] == pytest.approx(0.531)
    g = opencood.import_runs(tmp_path / "oc" / "manifest.csv", convention="global")
    assert g.convention == "global" and g.predict(**q)[0][0] == pytest.approx(0.531)


def test_import_global_sort_only_is_global(tmp_path):
    t = opencood.import_runs(_with_global_sort(tmp_path, drop_opencood=True))
    assert t.provenance["ap_convention"] == "global" and t.conventions == ("global",)
    assert t.frame["ap50"].iloc[0] == pytest.approx(0.581 - 0.02)
    with pytest.raises(TableError, match="convention='opencood': the runs of .* hold only global"):
        opencood.import_runs(tmp_path / "oc" / "manifest.csv", convention="opencood")


def test_import_keeps_only_shared_conventions(tmp_path):
    t = opencood.import_runs(_with_global_sort(tmp_path, skip=("n1_a1.0_t0",)))
    assert t.conventions == ("opencood",)


def test_import_eval_file_named_directly(tmp_path):
    manifest = _with_global_sort(tmp_path)
    runs = pd.read_csv(manifest)
    runs["run"] = runs["run"] + "/eval_global_sort.yaml"
    runs.to_csv(manifest, index=False)
    assert opencood.import_runs(manifest).convention == "global"
    (tmp_path / "oc" / "runs" / "ego_only" / "eval_global_sort.yaml").rename(
        tmp_path / "oc" / "runs" / "ego_only" / "mine.yaml")
    runs.loc[0, "run"] = "runs/ego_only/mine.yaml"
    runs.to_csv(manifest, index=False)
    with pytest.raises(TableError, match="cannot tell the AP convention of 'mine.yaml'") as e:
        opencood.import_runs(manifest)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize(("name", "level"), [("default", 0.0), ("pose_noise", 0.2),
                                             ("pose_noise_strong", 0.6)])
def test_every_shipped_table_loads_with_its_pose_noise_and_bev_iou(name, level):
    """The three shipped tables of the third build: each loads (its checksum verified), says
    its localisation error and carries the map-view vehicle IoU; the noisy ones evaluate
    the default's weights."""
    t = ap_table.load(name)
    assert t.provenance["pose_noise"] == {"position_m": level, "yaw_deg": level}
    assert t.metrics == ("ap50", "ap70", "bev_iou")
    assert t.provenance["max_cell_se"]["all"] <= 0.01
    for m in ("", "_bev_iou"):
        assert t.provenance[f"join_mae{m}"] <= 0.02
    if level:
        default = ap_table.load("default").provenance["model_sha256"]
        assert t.provenance["weights_reused_from"]["sha256"] == default
