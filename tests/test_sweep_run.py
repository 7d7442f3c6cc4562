"""The real pipeline end to end (core kernels, allocation, the shipped AP table) on a tiny
default sweep: every product written, the schemes' invariants hold, reruns are identical;
each stage reads only the keys declared for it, and each key reaches the kernels under its
settings field's name."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

from scjax import allocation, ap_table, coverage, geometry
from scjax.allocation import SCHEMES
from scjax.sweep import cli, config, keys, outputs, pipeline

TINY = ["geometries=60", "coverage_samples=64", "bootstrap=50"]


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "default"
    assert cli.main([*TINY, "--out", str(out), "--quiet"]) == 0
    return out


def test_every_product_is_written(default_run):
    regime_map = {"regimes.csv", "regimes.png", "regimes.pdf"}  # a complete grid's only
    regime_map |= {"judger_fit.csv", "judger_fit_grid.csv"}  # --sweep judger_fit's only
    assert sorted(p.name for p in default_run.iterdir()) == sorted(
        set(outputs.KNOWN_OUTPUTS) - regime_map)


def test_results_hold_the_schemes_invariants(default_run):
    res = pd.read_csv(default_run / "results.csv")
    assert len(res) == 5 * len(pipeline.SCHEME_ROWS) and not res[["ap50", "ap70", "ap50_ci_low", "ap50_ci_high"]].isna().any().any()
    assert ((0 <= res.ap50) & (res.ap50 <= 1) & (0 <= res.ap70) & (res.ap70 <= 1)).all()
    assert (res.ap50_ci_low <= res.ap50 + 1e-12).all() and (res.ap50 <= res.ap50_ci_high + 1e-12).all()
    # every metric has its interval (AP@0.7 too), from the same paired resamples
    assert (res.ap70_ci_low <= res.ap70 + 1e-12).all() and (res.ap70 <= res.ap70_ci_high + 1e-12).all()
    assert not res[["ap70_ci_low", "ap70_ci_high"]].isna().any().any()
    nf = res[res.scheme == "No Fusion"]
    assert nf.ap50.nunique() == 1 and (nf.fused_fraction == 0).all()
    # No Fusion is the table's ego-alone baseline.
    table = ap_table.load("default")
    base50, _ = table.predict(fused=np.zeros((1, 4), bool), alpha=np.zeros((1, 4)),
                              latency_ms=np.zeros((1, 4)), distance_m=np.ones((1, 4)))
    assert nf.ap50.iloc[0] == pytest.approx(float(base50[0]), abs=1e-6)
    twd = res[res.scheme == "TWD"]
    assert np.allclose(twd.mean_alpha, 1.0)
    comp = res[res.scheme.isin([n for n, s in SCHEMES.items() if s.compresses])]
    assert (comp.mean_alpha <= 1 + 1e-9).all()
    # Eq. 2's budget always fits the interval (age_charge=budget: exactly, at L = 0): never late
    assert (comp.median_transmit_ms <= 100 + 1e-6).all() and (comp.late_fraction == 0).all()
    assert (comp.median_age_ms == 0).all()  # age=frames: on time is synchronous
    assert (comp.mean_bits_sent_mbit <= comp.mean_alpha * 46.08 * (1 + 1e-5)).all()
    assert np.allclose(twd.mean_bits_sent_mbit, 46.08) and (twd.late_fraction > 0).all()
    for setting, rows in res.groupby(["power_mw", "bandwidth_mhz"]):
        by = rows.set_index("scheme")
        assert by.fused_fraction["SmartCooper"] <= by.fused_fraction["C-AOL"] + 1e-12, setting
        assert by.ap70["Oracle"] >= max(by.ap70["C-AOL"], by.ap70["SmartCooper"]), setting
        assert (by.bandwidth_used_mhz <= setting[1] + 1e-6).all()


def test_minimum_bandwidth_properties(default_run):
    mb = pd.read_csv(default_run / "min_bandwidth.csv")
    assert set(mb.reading) == {"least", "own"}
    assert np.isfinite(mb.min_bandwidth_mhz).all()  # statistics over feasible geometries only
    assert ((mb.q25_mhz <= mb.min_bandwidth_mhz) & (mb.min_bandwidth_mhz <= mb.q75_mhz)).all()
    least = mb[mb.reading == "least"].set_index(["scheme", "power_mw"])
    own = mb[mb.reading == "own"].set_index(["scheme", "power_mw"])
    # the same geometries are feasible under both readings; least is TWF's own for TWF
    np.testing.assert_allclose(least.infeasible_fraction, own.infeasible_fraction)
    np.testing.assert_allclose(least.loc["TWF"].min_bandwidth_mhz, own.loc["TWF"].min_bandwidth_mhz)
    # The judger only removes links: SmartCooper is feasible at least as often as C-AOL, and
    # its reduction (on the geometries feasible for both) is >= 0 under the least reading.
    for part in (least, own):
        assert (part.loc["SmartCooper"].infeasible_fraction
                <= part.loc["C-AOL"].infeasible_fraction + 1e-12).all()
    assert (least.loc["SmartCooper"].reduction_vs_caol_pct >= -1e-9).all()
    # More power: every per-link minimum falls, so no geometry becomes infeasible (the
    # per-geometry orderings least <= own and SmartCooper <= C-AOL are
    # tests/test_allocation_minbw.py's).
    for _, rows in mb.groupby(["scheme", "reading"]):
        f = rows.sort_values("power_mw").infeasible_fraction.to_numpy()
        assert (np.diff(f) <= 1e-12).all()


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
    printed = capsys.readouterr()
    assert "| SmartCooper |" in printed.out and str(out) in printed.err.splitlines()[-1]
    assert json.loads((out / "config.json").read_text())["settings"]["coverage"] == "exact"


# --- settings: declared stages, names kept from the command line to the kernels -----------


class Poison:
    """A settings value no stage may use: any use fails, naming the field."""

    def __init__(self, name):
        self.name = name

    def _fail(self, *args, **kwargs):
        raise AssertionError(f"read {self.name!r}, which is not declared for this stage")

    __eq__ = __ne__ = __lt__ = __le__ = __gt__ = __ge__ = __hash__ = __bool__ = _fail
    __float__ = __int__ = __index__ = __str__ = __format__ = __len__ = __iter__ = _fail
    __add__ = __radd__ = __sub__ = __rsub__ = __mul__ = __rmul__ = _fail
    __truediv__ = __rtruediv__ = __neg__ = __getitem__ = __array__ = _fail


def _poisoned(settings, stages):
    declared = {f.name for f in dataclasses.fields(settings.view(*stages))}
    return dataclasses.replace(settings, **{f.name: Poison(f.name) for f in dataclasses.fields(settings)
                                            if f.name not in declared})


@pytest.mark.parametrize("coverage", ["mc", "exact"])
def test_the_scene_stage_reads_only_the_keys_declared_for_it(coverage):
    """Fails when compute_scene_chunk reads a key that is not declared as a scene key (the
    scene cache is keyed by the declared ones, so such a key would silently reuse stale
    chunks)."""
    s = keys.as_settings(keys.defaults() | {"coverage": coverage, "coverage_samples": 32})
    got = pipeline.compute_scene_chunk(_poisoned(s, keys.SCENE_STAGES), 3, 0, 8)
    ref = pipeline.compute_scene_chunk(s, 3, 0, 8)
    for f in ("distance_m", "present", "gain_linear", "score_m2", "score_norm"):
        np.testing.assert_array_equal(getattr(got, f), getattr(ref, f), f)


@pytest.mark.parametrize("n_cavs", [2, 3, 4, 5])
def test_the_scene_stage_scores_the_kept_slots_as_scoring_all_would(n_cavs):
    # The scene stage scores only the slots it keeps (and the next in line): each gets
    # the numbers of scoring all four, and the removed ones score 0.
    s = keys.as_settings(keys.defaults() | {"coverage_samples": 32})
    scene = pipeline.compute_scene_chunk(s, n_cavs, 0, 40)
    k_geo, _, k_cov = pipeline._stage_keys(s.seed, n_cavs, 0)
    geo = geometry.sample_highway(k_geo, 40, n_cavs=pipeline.SLOTS + 1,
                                  config=pipeline.highway_config(s))
    every, _ = coverage.coverage_scores(k_cov, geo.ego_xy_m, geo.cav_xy_m, coverage_samples=32,
                                        d_single_m=s.d_single_m, d_max_m=s.d_max_m)
    want = np.where(scene.present, np.asarray(every), 0.0).astype(scene.score_m2.dtype)
    assert scene.score_m2.tobytes() == want.tobytes()
    assert (scene.present.sum(axis=1) <= n_cavs - 1).all() and scene.present.any()


def test_the_judger_and_score_curve_read_only_their_keys():
    s = keys.as_settings(keys.defaults() | {"coverage_samples": 32})
    scene = pipeline.compute_scene_chunk(s, 4, 0, 8)
    np.testing.assert_array_equal(pipeline.keep_mask(_poisoned(s, ["judger"]), scene),
                                  pipeline.keep_mask(s, scene))
    pd.testing.assert_frame_equal(pipeline.score_curve(_poisoned(s, ["score_curve"]), None, 11),
                                  pipeline.score_curve(s, None, 11))


class Recorder:
    """The allocation stage and AP table, recording what they are called with."""

    def __init__(self):
        self.calls = []
        self.tables = {}

    def allocate(self, scheme, **kwargs):
        self.calls.append(("allocate", kwargs | {"scheme": scheme}))
        return allocation.allocate(scheme, **kwargs)

    def min_bandwidth_hz(self, scheme, **kwargs):
        self.calls.append(("min_bandwidth_hz", kwargs))
        return allocation.min_bandwidth_hz(scheme, **kwargs)

    def load_table(self, name):
        table = ap_table.load(name)
        recorder = self

        class Table:
            def predict(self, **kwargs):
                recorder.calls.append(("predict", kwargs))
                return table.predict(**kwargs)

        return Table()


def test_each_key_reaches_the_kernels_under_its_field_name(tmp_path):
    """power=5 arrives as tx_power_mw=5.0 (mW), bandwidth=120 as bandwidth_hz=1.2e8, ...:
    every key of the allocation and minimum-bandwidth stages is passed under its Settings
    field's name with its Settings value, and clamp_latency reaches the AP table."""
    plan = config.resolve(None, ["power=5", "bandwidth=120", "frame_interval=80", "frame=40",
                                 "noise_figure=7", "clamp_latency=true", *TINY],
                          str(tmp_path / "o"))
    rec = Recorder()
    runner = pipeline.Runner(plan, allocator=rec, load_table=rec.load_table)
    point = plan.study("schemes").points[0]
    runner.scheme_point(point)
    runner.min_bandwidth_point(point, ("TWF",))
    s = keys.as_settings(point)
    for stage, kernel in (("allocation", "allocate"), ("min_bandwidth", "min_bandwidth_hz"),
                          ("ap_table", "predict")):
        fields = [f.name for f in dataclasses.fields(s.view(stage))]
        kwargs = next(kw for name, kw in rec.calls if name == kernel)
        passed = [f for f in fields if f in kwargs]
        assert {f: kwargs[f] for f in passed} == {f: getattr(s, f) for f in passed}, stage
        # Not passed: the statistic over geometries, the table's name and AP convention (the
        # loader's: Runner.table(ap_table, ap_convention)) and the allocation reading
        # (applied to the scheme's description, checked below).
        assert set(fields) - set(passed) <= {"min_bandwidth_quantile", "ap_table",
                                             "ap_convention", "allocation"}, stage
    first = next(kw for name, kw in rec.calls if name == "allocate")
    assert first["tx_power_mw"] == 5.0 and first["bandwidth_hz"] == 120e6
    assert first["frame_bits"] == 40e6 and first["frame_interval_s"] == pytest.approx(0.08)
    # the default allocation reading (equal) reaches C-AOL and SmartCooper as their rule
    rules = {kw["scheme"].name: kw["scheme"].allocation_rule for name, kw in rec.calls
             if name == "allocate"}
    assert rules["C-AOL"] == rules["SmartCooper"] == "equal_split"
    assert rules["TWF"] == "max_min" and rules["TWD"] == "sum_rate_dual"


def test_the_delivery_keys_reach_the_ap_table(tmp_path):
    """age=continuous charges TWD its transmit time; frames charges whole frames only."""
    ages = {}
    for age in ("frames", "continuous"):
        plan = config.resolve(None, [f"age={age}", "bandwidth=50", *TINY], str(tmp_path / age))
        rec = Recorder()
        runner = pipeline.Runner(plan, allocator=rec, load_table=rec.load_table)
        runner.scheme_point(plan.study("schemes").points[0], ("TWD",))
        ages[age] = np.concatenate([np.asarray(kw["latency_ms"])[np.asarray(kw["fused"])]
                                    for name, kw in rec.calls if name == "predict"])
    assert len(ages["frames"]) == len(ages["continuous"]) > 0
    whole = 100.0 * np.round(ages["frames"] / 100.0)  # whole frames, to float32 rounding
    np.testing.assert_allclose(ages["frames"], whole, rtol=1e-6, atol=1e-6)
    assert np.all(ages["frames"] <= ages["continuous"] + 1e-3)
    assert np.all(ages["continuous"] - ages["frames"] <= 100.0 + 1e-3)


def test_scene_chunks_are_shared_by_settings_that_differ_outside_the_scene_stages(tmp_path):
    plan = config.resolve(None, TINY, str(tmp_path / "o"))
    runner = pipeline.Runner(plan, allocator=Recorder())
    point = plan.study("schemes").points[0]
    a, _ = next(runner.scenes(point, 3, 10))
    b, _ = next(runner.scenes(dict(point, power=2.0, threshold_3cav=0.1), 3, 10))
    c, _ = next(runner.scenes(dict(point, shadowing=4.0), 3, 10))
    assert a is b and c is not a


def test_rd_never_predicts_less_than_fill_on_the_shipped_table():
    """The rd adjuster on the default table's single-link prediction and codec: per link,
    the table's own single-link AP at rd's budget and age is >= at fill's (every reading)."""
    import jax.numpy as jnp

    from scjax import delivery

    table = ap_table.load("default")
    link, codec = pipeline.link_table_of(table), pipeline.codec_of(table)
    rng = np.random.default_rng(0)
    c = jnp.asarray(rng.uniform(1e6, 2e9, (64, 4)))
    dist = rng.uniform(0.0, 80.0, (64, 4))
    for age in delivery.AGE_READINGS:
        for late in delivery.LATE_READINGS:
            value = {}
            for adjuster in ("fill", "rd"):
                timing = delivery.Timing.from_names(age=age, late=late, adjuster=adjuster)
                d = delivery.deliver(c, c > 0, compresses=True, timing=timing, codec=codec,
                                     distance_m=jnp.asarray(dist), link_table=link)
                fused = np.asarray(d.fused)
                ap = table.predict(fused=fused.reshape(-1, 1),
                                   alpha=np.asarray(d.alpha).reshape(-1, 1),
                                   latency_ms=1e3 * np.asarray(d.age_s).reshape(-1, 1),
                                   distance_m=dist.reshape(-1, 1), clamp_latency=True)[1]
                value[adjuster] = ap
            assert np.all(value["rd"] >= value["fill"] - 1e-6), (age, late)
            if age == "continuous":  # the raw frame at alpha* = 1 is not always worth its age
                assert np.any(value["rd"] > value["fill"] + 1e-3)


def test_balanced_chunks_pad_little():
    """Streams longer than one chunk split into equal chunks: the padding is below one
    geometry per chunk (the old rule padded 100,000 geometries by 31%), no chunk exceeds
    the bound, and a stream that fits is one chunk of its own length."""
    import math

    from scjax.sweep.pipeline import balanced_chunk

    for n in (1, 7, 5000, 16_384, 16_385, 50_000, 500_000, 999_999, 5_000_000):
        for bound in (1, 1000, 4096, 16_384):
            size = balanced_chunk(n, bound)
            chunks = math.ceil(n / size)
            assert size <= bound and chunks == math.ceil(n / bound)
            assert chunks * size - n < chunks
    assert balanced_chunk(5000, 16_384) == 5000
    assert balanced_chunk(50_000, 16_384) == 12_500


def test_the_scene_cache_is_an_object_the_runner_is_handed(tmp_path, monkeypatch):
    """No process-wide scene cache: a Runner fills the SceneCache it is handed, and a
    second Runner handed the same cache computes no scene again (the same results)."""
    from scjax.sweep import scenes

    plan = config.resolve(None, ["power=4,8", *TINY], str(tmp_path / "o"))
    cache = scenes.SceneCache()
    first = pipeline.Runner(plan, scenes=cache).run()
    assert cache._chunks

    def no_new_scene(*args):
        raise AssertionError("computed a scene the cache holds")

    monkeypatch.setattr(scenes, "compute_scene_chunk", no_new_scene)
    again = pipeline.Runner(plan, scenes=cache).run()
    pd.testing.assert_frame_equal(first.results, again.results)
    with pytest.raises(AssertionError, match="computed a scene"):
        pipeline.Runner(plan, scenes=scenes.SceneCache()).run()


def test_the_scene_cache_holds_a_chunk_only_while_it_is_announced_again():
    """SceneCache.expect: a chunk asked for once is never held, one announced twice is held
    after the first request and let go after the second, one never announced is held."""
    from scjax.sweep import scenes

    s = keys.as_settings(dict(keys.defaults(), coverage_samples=64))
    cache = scenes.SceneCache()
    sig = lambda i: scenes.SceneCache.signature(s, 3, i, 8)  # noqa: E731
    cache.expect({sig(0): 1, sig(1): 2})
    a = cache.get(s, 3, 0, 8)
    assert sig(0) not in cache._chunks
    b = cache.get(s, 3, 1, 8)
    assert cache._chunks[sig(1)] is b
    assert cache.get(s, 3, 1, 8) is b and sig(1) not in cache._chunks
    cache.get(s, 3, 2, 8)
    assert sig(2) in cache._chunks
    np.testing.assert_array_equal(a.gain_linear, cache.get(s, 3, 0, 8).gain_linear)
    assert cache._bytes == cache._chunks[sig(2)].nbytes + cache._chunks[sig(0)].nbytes


def test_a_run_computes_each_scene_chunk_once_and_holds_none_after(tmp_path, monkeypatch):
    """The default sweep (every product, the score-distance scatter's own read included)
    computes each chunk once on its own cache and ends holding none that it announced."""
    from scjax.sweep import scenes

    computed = []
    compute = scenes.compute_scene_chunk
    monkeypatch.setattr(scenes, "compute_scene_chunk",
                        lambda *a: computed.append(a) or compute(*a))
    plan = config.resolve(None, TINY, str(tmp_path / "o"))
    runner = pipeline.Runner(plan)
    runner.run()
    assert computed and len(computed) == len(set(computed))
    assert not runner.context.scenes._uses and not runner.context.scenes._chunks
