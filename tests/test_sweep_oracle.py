"""The oracle judger in the sweep (scjax.sweep.judgers): its AP@0.7 is at least C-AOL's and
SmartCooper's in every geometry of every setting tried, by construction; it is a row of
results.csv and contrasts.csv, not of Table II; links.csv comes with every comparison.

Independent reference: the pipeline's own C-AOL and SmartCooper rows of the same chunk
(the oracle's candidates include their subsets), and a brute-force loop over the subsets of
one small chunk, each allocated, delivered and read one geometry at a time.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from scjax import oracle
from scjax.sweep import cli, config, judgers, keys, pipeline

TINY = ["geometries=60", "coverage_samples=64", "bootstrap=50"]


def _chunks(tmp_path, overrides):
    plan = config.resolve(None, [*TINY, "bandwidth=100", *overrides], str(tmp_path / "o"))
    runner = pipeline.Runner(plan)
    runner.load_tables()
    s = keys.as_settings(plan.study("schemes").points[0])
    for n_cavs in (3, 4):
        for scene, n in runner.scenes(s, n_cavs, 30):
            yield runner, s, scene, n, runner._schemes_chunk(s, scene, n, pipeline.SCHEME_ROWS)


@pytest.mark.parametrize("overrides", [
    [],
    ["processing_latency=30"],
    ["processing_latency=30", "adjuster=deadline", "age_charge=sent"],
    ["processing_latency=10", "latency_jitter=20", "age=continuous", "allocation=weighted"],
])
def test_oracle_bounds_c_aol_and_smartcooper_in_every_geometry(tmp_path, overrides):
    for _, _, _, _, out in _chunks(tmp_path, overrides):
        best = out[judgers.ORACLE]["ap70"]
        assert np.all(best >= out["C-AOL"]["ap70"])
        assert np.all(best >= out["SmartCooper"]["ap70"])


def test_oracle_is_the_brute_force_best_subset(tmp_path):
    runner, s, scene, n, out = next(_chunks(tmp_path, ["processing_latency=30"]))
    table = runner.table(s.ap_table, s.ap_convention)
    masks = oracle.subset_masks(scene.present, scene.n_cavs - 1)
    want = np.full(n, -np.inf)
    for mask in masks:  # each subset as SmartCooper with that judger mask
        res = runner.delivered(s, "SmartCooper", scene, mask)
        _, ap70 = pipeline.predict(table, scene, res["fused"], res["alpha"], res["age_s"],
                                   clamp_latency=s.clamp_latency)
        want = np.maximum(want, ap70[:n])
    np.testing.assert_array_equal(out[judgers.ORACLE]["ap70"], want)


def test_oracle_row_links_csv_and_table2(tmp_path):
    out = tmp_path / "pt"
    assert cli.main(["--sweep", "point", *TINY, "processing_latency=30", "--out", str(out),
                     "--quiet"]) == 0
    res = pd.read_csv(out / "results.csv")
    assert list(res.scheme)[-1] == judgers.ORACLE
    assert judgers.ORACLE not in (out / "table2.md").read_text()
    con = pd.read_csv(out / "contrasts.csv")
    assert set(con[con.contrast == "oracle_vs_caol"].metric) == {"ap50", "ap70"}
    links = pd.read_csv(out / "links.csv")
    assert set(links.scheme) == set(res.scheme)
    assert (links.bin_high_m - links.bin_low_m == 21).all()
    # every link counted once per scheme, in the bins of the setting's collaborators
    counts = links.groupby("scheme").links.sum()
    assert counts.nunique() == 1
    # a median airtime, not a mean dominated by a dead link
    twd = res[res.scheme == "TWD"].median_transmit_ms.item()
    assert 0 < twd < 1e4


def test_judger_fit_reports_on_a_seed_it_did_not_fit_on(tmp_path):
    plan = config.resolve(None, ["geometries=80", *TINY[1:], "processing_latency=30"],
                          str(tmp_path / "o"))
    runner = pipeline.Runner(plan)
    point = plan.study("schemes").points[0]
    rows, grid = judgers.judger_fit_rows(runner, point, report_seed=1,
                                         thresholds=(0.0, 0.3, 0.6), factors=(0.0, 0.5))
    paper, fitted = rows
    assert paper["judger"] == "paper" and paper["threshold_3cav"] == 0.4
    assert fitted["fit_seed"] == 0 and fitted["report_seed"] == 1
    # the fit is the grid's best on the fit seed; the paper's point is no better there
    assert fitted["fit_ap70"] == max(g[3] for g in grid)
    # on the report seed the contrast is the scheme comparison's of the fitted settings
    res, con, _ = runner.scheme_point(dict(point, seed=1, **{k: fitted[k] for k in
                                                             judgers.FIT_KEYS}))
    want = next(c for c in con if c["contrast"] == "smartcooper_vs_caol" and c["metric"] == "ap70")
    assert fitted["smartcooper_vs_caol_ap70"] == want["difference"]
    with pytest.raises(Exception, match="report_seed=0: must differ"):
        judgers.judger_fit_rows(runner, point, report_seed=0)


def test_judger_fit_sweep_writes_its_tables(tmp_path):
    out = tmp_path / "jf"
    assert cli.main(["--sweep", "judger_fit", "geometries=40", "coverage_samples=64",
                     "bootstrap=20", "processing_latency=30", "--out", str(out), "--quiet"]) == 0
    fit = pd.read_csv(out / "judger_fit.csv")
    assert list(fit.judger) == ["paper", "fitted"]
    assert (fit.fit_seed == 0).all() and (fit.report_seed == 1).all()
    grid = pd.read_csv(out / "judger_fit_grid.csv")
    assert fit.fit_ap70.iloc[1] == grid.fit_ap70.max() >= fit.fit_ap70.iloc[0]
