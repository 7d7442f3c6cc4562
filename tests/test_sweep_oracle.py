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

from scjax import ap_table, oracle
from scjax.sweep import cli, config, judgers, keys, pipeline, products
from scjax.sweep.products.schemes import SCHEME_ROWS

TINY = ["geometries=60", "coverage_samples=64", "bootstrap=50"]


def _chunks(tmp_path, overrides):
    plan = config.resolve(None, [*TINY, "bandwidth=100", *overrides], str(tmp_path / "o"))
    runner = pipeline.Runner(plan)
    runner.load_tables()
    ctx = runner.context
    s = keys.as_settings(plan.study("schemes").points[0])
    product = products.PRODUCTS["schemes"]
    for task in product.tasks(ctx, s, SCHEME_ROWS):
        scene = ctx.scenes.get(task.settings, task.n_cavs, task.chunk_index, task.size)
        yield runner, s, scene, task.n_valid, product.chunk(ctx, task, scene).ap


@pytest.mark.parametrize("overrides", [
    [],
    ["processing_latency=30"],
    ["processing_latency=30", "adjuster=deadline", "age_charge=sent"],
    ["processing_latency=10", "latency_jitter=20", "age=continuous", "allocation=weighted"],
])
def test_oracle_bounds_c_aol_and_smartcooper_in_every_geometry(tmp_path, overrides):
    for _, _, _, _, ap in _chunks(tmp_path, overrides):
        best = ap["ap70"][judgers.ORACLE]
        assert np.all(best >= ap["ap70"]["C-AOL"])
        assert np.all(best >= ap["ap70"]["SmartCooper"])


def test_oracle_is_the_brute_force_best_subset(tmp_path):
    runner, s, scene, n, ap = next(_chunks(tmp_path, ["processing_latency=30"]))
    masks = oracle.subset_masks(scene.present, scene.n_cavs - 1)
    want = np.full(n, -np.inf)
    for mask in masks:  # each subset as SmartCooper with that judger mask
        res = runner.stages.delivered(s, "SmartCooper", scene, mask)
        _, ap70 = runner.stages.predict(s, scene, res)
        want = np.maximum(want, ap70[:n])
    np.testing.assert_array_equal(ap["ap70"][judgers.ORACLE], want)


def test_oracle_reads_every_metric_of_its_chosen_subsets_own_delivery(tmp_path):
    # each metric of the oracle row is that of the subset it chose, read as that subset's
    # delivery is read on its own (its ages in their own dtype, as every scheme's are)
    runner, s, scene, n, ap = next(_chunks(tmp_path, ["processing_latency=30"]))
    masks = oracle.subset_masks(scene.present, scene.n_cavs - 1)
    reads = [runner.stages.predict_metrics(s, scene, runner.stages.delivered(
        s, "SmartCooper", scene, mask)) for mask in masks]
    chosen = np.argmax(np.stack([r["ap70"][:n] for r in reads]), axis=0)
    assert len(ap) == 3  # the shipped table's AP@0.5, AP@0.7 and BEV IoU
    for metric, got in ap.items():
        want = np.stack([r[metric][:n] for r in reads])[chosen, np.arange(n)]
        np.testing.assert_array_equal(got[judgers.ORACLE], want)


def test_oracle_row_links_csv_and_table2(tmp_path):
    out = tmp_path / "pt"
    assert cli.main(["--sweep", "point", *TINY, "processing_latency=30", "--out", str(out),
                     "--quiet"]) == 0
    res = pd.read_csv(out / "results.csv")
    assert list(res.scheme)[-1] == judgers.ORACLE
    assert judgers.ORACLE not in (out / "table2.md").read_text()
    con = pd.read_csv(out / "contrasts.csv")
    # every metric the shipped table has (AP@0.5, AP@0.7 and, since its third build, BEV IoU)
    assert set(con[con.contrast == "oracle_vs_caol"].metric) == set(
        ap_table.load("default").metrics)
    links = pd.read_csv(out / "links.csv")
    assert set(links.scheme) == set(res.scheme)
    assert (links.bin_high_m - links.bin_low_m == 21).all()
    # every link counted once per scheme, in the bins of the setting's collaborators
    counts = links.groupby("scheme").links.sum()
    assert counts.nunique() == 1
    # a median airtime, not a mean dominated by a dead link
    twd = res[res.scheme == "TWD"].median_transmit_ms.item()
    assert 0 < twd < 1e4


def test_judger_fit_sweep_writes_its_tables(tmp_path):
    out = tmp_path / "jf"
    assert cli.main(["--sweep", "judger_fit", "geometries=40", "coverage_samples=64",
                     "bootstrap=20", "processing_latency=30", "--out", str(out), "--quiet"]) == 0
    fit = pd.read_csv(out / "judger_fit.csv")
    assert list(fit.judger) == ["paper", "fitted"]
    assert (fit.fit_seed == 0).all() and (fit.report_seed == 1).all()
    grid = pd.read_csv(out / "judger_fit_grid.csv")
    assert fit.fit_ap70.iloc[1] == grid.fit_ap70.max() >= fit.fit_ap70.iloc[0]
    # the report is the scheme comparison of the fitted thresholds on the report seed
    plan = config.resolve("point", ["geometries=40", "coverage_samples=64", "bootstrap=20",
                                    "processing_latency=30"], str(tmp_path / "o"))
    point = dict(plan.study("schemes").points[0], seed=1,
                 **{k: fit[k].iloc[1] for k in ("threshold_3cav", "threshold_4cav",
                                                "distance_factor")})
    _, con, _ = pipeline.Runner(plan).scheme_point(point)
    want = next(c for c in con if c["contrast"] == "smartcooper_vs_caol" and c["metric"] == "ap70")
    assert fit.smartcooper_vs_caol_ap70.iloc[1] == pytest.approx(want["difference"], rel=1e-5)


@pytest.mark.parametrize("overrides", [{}, dict(allocation="weighted", latency_jitter=5.0,
                                                adjuster="rd", age="continuous")])
def test_the_subset_of_everyone_is_caols_delivery_bit_for_bit(overrides):
    """The comparison hands the oracle C-AOL's delivery for the subset that keeps every
    collaborator (``products.schemes.EVERYONE``): SmartCooper's rule with the present slots
    as its mask gives the same arrays, bit for bit, under either allocation reading and
    jitter."""
    from scjax.sweep import scenes
    from scjax.sweep.products.schemes import EVERYONE
    from scjax.sweep.stages import Stages

    assert EVERYONE == "C-AOL"
    s = keys.as_settings(dict(keys.defaults(), coverage_samples=64, **overrides))
    stages = Stages()
    for n_cavs in (2, 3, 4):
        scene = scenes.compute_scene_chunk(s, n_cavs, 0, 48)
        mask = oracle.subset_masks(scene.present, n_cavs - 1)[-1]
        np.testing.assert_array_equal(mask, scene.present)
        mine = stages.delivered(s, judgers.BASE, scene, mask)
        theirs = stages.delivered(s, EVERYONE, scene, stages.keep(s, scene))
        assert mine.keys() == theirs.keys()
        for k in mine:
            np.testing.assert_array_equal(mine[k], theirs[k], err_msg=f"{n_cavs} CAVs: {k}")


@pytest.mark.parametrize("overrides", [
    [],
    ["processing_latency=30", "adjuster=deadline", "age_charge=sent", "late=drop"],
    ["processing_latency=10", "latency_jitter=20", "age=continuous", "allocation=weighted"],
    ["n_cavs=2,3,4", "adjuster=rd"],
])
def test_smartcooper_read_off_the_oracles_subsets_is_smartcooper_delivered(tmp_path,
                                                                          overrides):
    """Where the oracle runs, SmartCooper's row is read off its subsets (each scene's
    subset its judger keeps): the arrays, dtypes and metrics of delivering SmartCooper
    itself, bit for bit, and its links.csv parts and sums."""
    from scjax.sweep.links import LinkBins
    from scjax.sweep.products.schemes import LinkSums, SchemeComparison
    from scjax.sweep.stages import nothing_fused

    plan = config.resolve(None, [*TINY, "bandwidth=100", *overrides], str(tmp_path / "o"))
    runner = pipeline.Runner(plan)
    runner.load_tables()
    ctx, product = runner.context, products.PRODUCTS["schemes"]
    for point in plan.study("schemes").points:
        s = keys.as_settings(point)
        for task in product.tasks(ctx, s, SCHEME_ROWS):
            scene = ctx.scenes.get(task.settings, task.n_cavs, task.chunk_index, task.size)
            if scene.n_cavs == 1:
                continue
            got = product.chunk(ctx, task, scene)
            keep = runner.stages.keep(s, scene)
            real = runner.stages.delivered(s, judgers.BASE, scene, keep)
            runs = judgers.subset_runs(
                scene.present, scene.n_cavs - 1,
                lambda mask, s=s, scene=scene: runner.stages.delivered(s, judgers.BASE, scene,
                                                                       mask),
                lambda scene=scene: nothing_fused(scene))
            values = runner.stages.predict_metrics_stacked(s, scene, runs)
            mine, metrics = products.schemes._judged_rows(keep, scene.present, runs, values)
            assert mine.keys() == real.keys()
            for k in real:
                assert mine[k].dtype == np.asarray(real[k]).dtype, k
                np.testing.assert_array_equal(mine[k], real[k], err_msg=k)
            n = task.n_valid
            want = runner.stages.predict_metrics(s, scene, real)
            for m, v in want.items():
                np.testing.assert_array_equal(got.ap[m][judgers.BASE], v[:n], err_msg=m)
                np.testing.assert_array_equal(metrics[m][:n], v[:n], err_msg=m)
            assert _same_tree(got.links[judgers.BASE], LinkSums.of(real, scene.present, n))
            part = LinkBins().part(scene.distance_m[:n], scene.present[:n],
                                   {k: np.asarray(v)[:n] for k, v in real.items()})
            assert _same_tree(got.bins[judgers.BASE], part)
            assert isinstance(product, SchemeComparison)


def _same_tree(a, b) -> bool:
    import pickle

    return pickle.dumps(a) == pickle.dumps(b)
