"""The real pipeline end to end (core kernels, allocation, the shipped AP table) on a tiny
default sweep: every product written, the schemes' invariants hold, reruns are identical."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from scjax import ap_table
from scjax.sweep import cli, outputs

TINY = ["geometries=60", "coverage_samples=64", "bootstrap=50"]


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "default"
    assert cli.main([*TINY, "--out", str(out), "--quiet"]) == 0
    return out


def test_every_product_is_written(default_run):
    assert sorted(p.name for p in default_run.iterdir()) == sorted(outputs.KNOWN_OUTPUTS)


def test_results_hold_the_schemes_invariants(default_run):
    res = pd.read_csv(default_run / "results.csv")
    assert len(res) == 25 and not res[["ap50", "ap70", "ap50_ci_low", "ap50_ci_high"]].isna().any().any()
    assert ((0 <= res.ap50) & (res.ap50 <= 1) & (0 <= res.ap70) & (res.ap70 <= 1)).all()
    assert (res.ap50_ci_low <= res.ap50 + 1e-12).all() and (res.ap50 <= res.ap50_ci_high + 1e-12).all()
    nf = res[res.scheme == "No Fusion"]
    assert nf.ap50.nunique() == 1 and (nf.fused_fraction == 0).all()
    # No Fusion is the table's ego-alone baseline.
    table = ap_table.load("default")
    base50, _ = table.predict(fused=np.zeros((1, 4), bool), alpha=np.zeros((1, 4)),
                              latency_ms=np.zeros((1, 4)), distance_m=np.ones((1, 4)))
    assert nf.ap50.iloc[0] == pytest.approx(float(base50[0]), abs=1e-6)
    twd = res[res.scheme == "TWD"]
    assert np.allclose(twd.mean_alpha, 1.0)
    comp = res[res.scheme.isin(["TWF", "C-AOL", "SmartCooper"])]
    assert (comp.mean_alpha <= 1 + 1e-9).all()
    assert (comp.mean_latency_ms <= 100 + 1e-6).all()  # alpha V / C <= T for the compressing schemes
    for setting, rows in res.groupby(["power_mw", "bandwidth_mhz"]):
        by = rows.set_index("scheme")
        assert by.fused_fraction["SmartCooper"] <= by.fused_fraction["C-AOL"] + 1e-12, setting
        assert (by.bandwidth_used_mhz <= setting[1] + 1e-6).all()


def test_minimum_bandwidth_properties(default_run):
    mb = pd.read_csv(default_run / "min_bandwidth.csv")
    sc = mb[mb.scheme == "SmartCooper"].set_index("power_mw").min_bandwidth_mhz
    caol = mb[mb.scheme == "C-AOL"].set_index("power_mw").min_bandwidth_mhz
    # The judger only removes links, so SmartCooper never needs more than C-AOL ...
    assert (sc <= caol * (1 + 1e-6)).all()
    # ... and the unweighted rules need less as the power grows (per geometry, hence per
    # quantile). The weighted rules need not: more power makes bandwidth worth more to the
    # strong, heavily weighted links, which then take a larger share before the weakest
    # link reaches full quality.
    for _, rows in mb[mb.scheme.isin(["TWF", "TWD"])].groupby("scheme"):
        w = rows.sort_values("power_mw").min_bandwidth_mhz.to_numpy()
        assert (np.diff(w[np.isfinite(w)]) <= 1e-6 * w[np.isfinite(w)][:-1]).all()


def test_table1_ego_alone_is_the_same_under_both_conditions(default_run):
    t1 = pd.read_csv(default_run / "table1.csv")
    one = t1[t1.n_cavs == 1]
    assert len(one) == 2 and one.ap50.nunique() == 1
    res = pd.read_csv(default_run / "results.csv")
    assert one.ap50.iloc[0] == pytest.approx(res[res.scheme == "No Fusion"].ap50.iloc[0])


def test_config_records_the_table_provenance(default_run):
    cfg = json.loads((default_run / "config.json").read_text())
    prov = ap_table.load("default").provenance
    assert cfg["ap_tables"]["default"]["sha256"] == prov["sha256"]
    assert cfg["settings"]["coverage"] == "mc" and cfg["settings"]["geometries"] == 60


def test_rerun_is_identical(default_run, tmp_path):
    again = tmp_path / "again"
    assert cli.main([*TINY, "--out", str(again), "--quiet"]) == 0
    for name in ("results.csv", "table1.csv", "min_bandwidth.csv", "table2.md", "config.json"):
        assert (again / name).read_bytes() == (default_run / name).read_bytes(), name


def test_exact_coverage_is_recorded(tmp_path, capsys):
    out = tmp_path / "exact"
    assert cli.main(["power=4,8", "coverage=exact", *TINY, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| SmartCooper |" in printed and str(out) in printed.splitlines()[-1]
    assert json.loads((out / "config.json").read_text())["settings"]["coverage"] == "exact"
