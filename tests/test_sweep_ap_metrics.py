"""What the sweep takes from an AP table beyond AP: the map-view vehicle IoU columns where
the table measured it, one warning per sweep for data ages clamped to the table's range,
and a config.json that strict JSON parsers read (no NaN) whatever the table's provenance."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from ap_synthetic import PROV, mitigated_frame

from scjax import ap_table
from scjax.sweep import cli

TINY = ["geometries=60", "coverage_samples=64", "bootstrap=50", "--sweep", "point",
        "collaborator_range=70", "ap_convention=global"]  # the synthetic tables: 70 m, global


def _strict(text):
    def refuse(name):
        raise ValueError(f"config.json holds {name}")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def bev_run(tmp_path_factory):
    """A tiny sweep on a synthetic table with a BEV IoU column (AP@0.5 less 0.05)."""
    root = tmp_path_factory.mktemp("bev")
    f = mitigated_frame()
    f["bev_iou"], f["bev_iou_se"] = f["ap50"] - 0.05, 0.005
    ap_table.write(f, PROV, root / "table")
    out = root / "out"
    assert cli.main([*TINY, f"ap_table={root / 'table'}", "--out", str(out), "--quiet"]) == 0
    return out, ap_table.load(root / "table")


def test_results_carry_the_bev_iou(bev_run):
    out, table = bev_run
    res = pd.read_csv(out / "results.csv")
    cols = list(res.columns)
    i = cols.index([c for c in cols if c.startswith("ap")][-1])  # right after AP's columns
    assert cols[i + 1:i + 4] == ["bev_iou", "bev_iou_ci_low", "bev_iou_ci_high"]
    assert not res[["bev_iou", "bev_iou_ci_low", "bev_iou_ci_high"]].isna().any().any()
    assert (res.bev_iou_ci_low <= res.bev_iou + 1e-12).all()
    assert (res.bev_iou <= res.bev_iou_ci_high + 1e-12).all()
    nf = res[res.scheme == "No Fusion"]
    alone = table.predict_bev_iou(fused=np.zeros((1, 1), bool), alpha=np.zeros((1, 1)),
                                  latency_ms=np.zeros((1, 1)), distance_m=np.ones((1, 1)))
    assert nf.bev_iou.iloc[0] == pytest.approx(float(alone[0]), abs=1e-6)
    # the cells are AP@0.5 less 0.05: the count rule reads a shifted curve the same way
    np.testing.assert_allclose(res.bev_iou, res.ap50 - 0.05, atol=1e-9)


def test_table2_under_the_bev_iou(bev_run):
    out, _ = bev_run
    md = (out / "table2.md").read_text()
    assert md.count("**Table II, ") == 3 and "**Table II, BEV vehicle IoU**" in md
    assert "map-view IoU of the vehicles' occupancy" in md
    res = pd.read_csv(out / "results.csv")
    sc = res[res.scheme == "SmartCooper"].bev_iou.iloc[0]
    assert f"| SmartCooper | {100 * sc:.2f} |" in md
    assert "BEV vehicle IoU" in (out / "table2.tex").read_text()


def test_a_clamped_age_warns_once(tmp_path, capsys):
    """TWD sends whole frames: at a narrow bandwidth its ages pass the synthetic table's
    500 ms, and the sweep says so once, with the share of links, on stderr."""
    ap_table.write(mitigated_frame(), PROV, tmp_path / "table")
    assert cli.main([*TINY, f"ap_table={tmp_path / 'table'}", "bandwidth=20",
                     "--out", str(tmp_path / "out"), "--quiet"]) == 0
    err = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(err) == 1, err
    assert "% of the fused links read from it (" in err[0] and "beyond its 500 ms" in err[0]
    assert "clamp_latency" in err[0]


def test_shipped_tables_need_no_bev_columns(bev_run, tmp_path):
    """A table without the BEV IoU (every shipped one so far) writes the columns it always
    wrote."""
    ap_table.write(mitigated_frame(), PROV, tmp_path / "table")
    assert cli.main([*TINY, f"ap_table={tmp_path / 'table'}", "--out", str(tmp_path / "out"),
                     "--quiet"]) == 0
    res = pd.read_csv(tmp_path / "out" / "results.csv")
    assert not any(c.startswith("bev_iou") for c in res.columns)


def test_config_json_is_strict_json(tmp_path):
    """A table whose provenance holds NaN (an older import's join_mae) gives a config.json
    without NaN: null, with the reason under statistics."""
    ap_table.write(mitigated_frame(), dict(PROV, join_mae=float("nan")), tmp_path / "table")
    assert cli.main([*TINY, f"ap_table={tmp_path / 'table'}", "--out", str(tmp_path / "out"),
                     "--quiet"]) == 0
    text = (tmp_path / "out" / "config.json").read_text()
    cfg = _strict(text)
    (name,) = cfg["ap_tables"]
    assert cfg["ap_tables"][name]["join_mae"] is None
    why = cfg["statistics"]["null values"]
    assert f"ap_tables.{name}.join_mae" in why and "NaN" in why[f"ap_tables.{name}.join_mae"]


def test_contrasts_under_the_bev_iou_leave_ap_bytes(bev_run, tmp_path):
    """Under a table with the BEV IoU every contrast is also taken under it (the regime
    map's verdict per metric), and the AP contrasts and intervals are the bytes of the same
    table without the column (its resampled columns come after all of AP's)."""
    out, _ = bev_run
    con = pd.read_csv(out / "contrasts.csv")
    assert set(con.metric) == {"ap50", "ap70", "bev_iou"}
    res = pd.read_csv(out / "results.csv")
    bev = con[con.metric == "bev_iou"].set_index("contrast").difference
    by = res.set_index("scheme").bev_iou
    # (the CSV's values carry 6 significant digits)
    assert bev["smartcooper_vs_caol"] == pytest.approx(by["SmartCooper"] - by["C-AOL"],
                                                       abs=1e-6)
    ap_table.write(mitigated_frame(), PROV, tmp_path / "table")
    plain = tmp_path / "out"
    assert cli.main([*TINY, f"ap_table={tmp_path / 'table'}", "--out", str(plain),
                     "--quiet"]) == 0
    base = pd.read_csv(plain / "contrasts.csv")
    pd.testing.assert_frame_equal(con[con.metric != "bev_iou"].reset_index(drop=True), base)
    ap_cols = [c for c in pd.read_csv(plain / "results.csv").columns if c.startswith("ap")]
    pd.testing.assert_frame_equal(res[ap_cols], pd.read_csv(plain / "results.csv")[ap_cols])


def test_the_api_contrast_reads_the_bev_iou(tmp_path):
    import scjax

    f = mitigated_frame()
    f["bev_iou"], f["bev_iou_se"] = f["ap50"] - 0.05, 0.005
    ap_table.write(f, PROV, tmp_path / "table")
    kw = dict(geometries=60, coverage_samples=64, bootstrap=50, collaborator_range=70,
              ap_convention="global", ap_table=str(tmp_path / "table"))
    res = scjax.run(**kw)
    got = res.contrast("SmartCooper", "C-AOL", "bev_iou")
    assert len(got) >= 1 and set(got.metric) == {"bev_iou"}
    assert "**Table II, BEV vehicle IoU**" in res.table2("bev_iou")
    ap_table.write(mitigated_frame(), PROV, tmp_path / "plain")
    plain = scjax.run(**(kw | dict(ap_table=str(tmp_path / "plain"))))
    for call in (lambda: plain.contrast("SmartCooper", "C-AOL", "bev_iou"),
                 lambda: plain.table2("bev_iou")):
        with pytest.raises(scjax.InputError,
                           match="metric='bev_iou': this sweep's AP table has no"):
            call()
