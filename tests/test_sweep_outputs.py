"""The sweep's own code with stand-ins for the allocation and the AP table: composition,
aggregation, statistics, table layout, atomic writing, determinism, output schema.

The real pipeline end to end is tests/test_sweep_run.py."""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from scjax import allocation
from scjax.errors import OutputError
from scjax.sweep import (
    cli,
    config,
    outputs,
    pipeline,
    products,
    regimes,
    scenes,
    stages,
    stats,
    tables,
    writers,
)

RESULTS_COLUMNS = ["scheme", "power_mw", "bandwidth_mhz", "ap50", "ap70", "ap50_ci_low",
                   "ap50_ci_high", "ap70_ci_low", "ap70_ci_high", "mean_alpha",
                   "mean_bits_sent_mbit", "median_transmit_ms", "late_fraction",
                   "median_age_ms", "fused_fraction", "bandwidth_used_mhz"]
MIN_BANDWIDTH_COLUMNS = ["scheme", "power_mw", "reading", "min_bandwidth_mhz", "q25_mhz",
                         "q75_mhz", "infeasible_fraction", "reduction_vs_caol_pct"]
#: What a sweep without a complete power x bandwidth grid writes (no regime map).
NO_REGIMES = sorted(set(outputs.KNOWN_OUTPUTS) - {"regimes.csv", "regimes.png", "regimes.pdf",
                                                   "judger_fit.csv", "judger_fit_grid.csv"})
TINY = ["geometries=60", "coverage_samples=64", "bootstrap=50"]


# --- stand-ins (the product never uses them) ------------------------------------------

SCHEMES = allocation.SCHEMES


@dataclasses.dataclass(frozen=True)
class FakeAllocation:
    bandwidth_hz: np.ndarray
    tx_power_mw: np.ndarray
    capacity_bps: np.ndarray
    alpha: np.ndarray
    fused: np.ndarray


def _snr_hz(gain_linear, tx_power_mw, noise_psd_dbm_hz=-174.0, noise_figure_db=9.0):
    rho = 10 ** ((noise_psd_dbm_hz + noise_figure_db) / 10)
    return np.asarray(gain_linear, float) * tx_power_mw / rho


class FakeAllocationModule:
    """Equal split of W over the transmitting collaborators; weights are ignored."""

    SCHEMES = SCHEMES

    def __init__(self):
        self.calls = []

    def allocate(self, scheme, *, gain_linear, tx_power_mw, bandwidth_hz, weights=None, keep=None,
                 n_subchannels=3, frame_bits, frame_interval_s, noise_psd_dbm_hz=-174.0,
                 noise_figure_db=9.0, joint_power=False, power_cap_mw=None, solver="jax"):
        from scjax.allocation.schemes import scheme_of

        spec = scheme_of(scheme)
        self.calls.append(spec.name)
        g = np.asarray(gain_linear, float)
        fused = np.full(g.shape, spec.fuses)
        if spec.uses_judger and keep is not None:
            fused &= np.asarray(keep)
        n = np.maximum(fused.sum(axis=1, keepdims=True), 1)
        b = np.where(fused, bandwidth_hz / n, 0.0)
        s = _snr_hz(g, tx_power_mw, noise_psd_dbm_hz, noise_figure_db)
        with np.errstate(divide="ignore", invalid="ignore"):
            c = np.where(b > 0, b * np.log2(1 + s / np.where(b > 0, b, 1)), 0.0)
            if not spec.compresses:
                alpha = np.where(fused, 1.0, 0.0)
            else:
                alpha = np.where(fused, np.clip(c * frame_interval_s / frame_bits, 0, 1), 0.0)
        return FakeAllocation(b, np.where(fused, tx_power_mw, 0.0), c, alpha, fused)

    def min_bandwidth_hz(self, scheme, *, gain_linear, tx_power_mw, weights=None, keep=None,
                         alpha_target=1.0, frame_bits, frame_interval_s, noise_psd_dbm_hz=-174.0,
                         noise_figure_db=9.0, solver="jax", **_):
        g = np.asarray(gain_linear, float)
        lo = np.zeros(g.shape[0])
        hi = np.full(g.shape[0], 1e10)
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            res = self.allocate(scheme, gain_linear=g, tx_power_mw=tx_power_mw, bandwidth_hz=mid[:, None],
                                keep=keep, frame_bits=frame_bits, frame_interval_s=frame_interval_s,
                                noise_psd_dbm_hz=noise_psd_dbm_hz, noise_figure_db=noise_figure_db)
            ok = np.all(~res.fused | (res.capacity_bps * frame_interval_s >= alpha_target * frame_bits),
                        axis=1)
            hi = np.where(ok, mid, hi)
            lo = np.where(ok, lo, mid)
        return hi


class FakeTable:
    """AP grows with every fused collaborator's alpha, falls with latency and distance."""

    def __init__(self, path="fake"):
        self.path = Path(path)
        self.provenance = {"sha256": "f" * 64, "seed": 0, "n_scenes": 0, "code_version": "test"}

    def predict(self, *, fused, alpha, latency_ms, distance_m, clamp_latency=False):
        fused = np.asarray(fused, bool)
        gain = np.where(fused, np.asarray(alpha) * np.exp(-np.asarray(latency_ms) / 200.0)
                        * np.exp(-np.asarray(distance_m) / 100.0), 0.0)
        ap50 = 0.40 + 0.15 * gain.sum(axis=1)
        return ap50, 0.6 * ap50


class FakeTableModule:
    def load(self, name):
        from scjax.errors import TableError

        if name not in ("default", "fake"):
            raise TableError(f"ap_table={name}: no such table")
        return FakeTable(name)


@pytest.fixture
def doubles(monkeypatch):
    fake = FakeAllocationModule()
    monkeypatch.setattr(stages, "allocation", fake)
    monkeypatch.setattr(stages, "ap_table", FakeTableModule())
    return fake


def _run(tmp_path, *args, name="out"):
    """Run the command line (later overrides of a key win over earlier ones)."""
    args = list({a.split("=", 1)[0]: a for a in args}.values())
    out = tmp_path / name
    assert cli.main([*args, "--out", str(out), "--quiet"]) == 0
    return out


# --- statistics -----------------------------------------------------------------------


def test_bootstrap_interval_matches_the_normal_theory():
    rng = np.random.default_rng(1)
    x = rng.normal(0.5, 0.1, size=(4000, 1))
    lo, hi = stats.bootstrap_mean_ci(x, bootstrap_resamples=2000, ci_level=0.95, seed=0)
    half = 1.959964 * x.std(ddof=1) / np.sqrt(len(x))
    assert hi[0] - lo[0] == pytest.approx(2 * half, rel=0.1)
    assert lo[0] < x.mean() < hi[0]


def test_bootstrap_is_seeded_and_paired():
    x = np.random.default_rng(2).uniform(size=(300, 1))
    a = stats.bootstrap_mean_ci(np.hstack([x, x]), bootstrap_resamples=200, ci_level=0.9, seed=5)
    b = stats.bootstrap_mean_ci(np.hstack([x, x]), bootstrap_resamples=200, ci_level=0.9, seed=5)
    np.testing.assert_array_equal(a, b)
    assert a[0][0] == a[0][1] and a[1][0] == a[1][1]  # same resamples for both columns
    c = stats.bootstrap_mean_ci(x, bootstrap_resamples=200, ci_level=0.9, seed=6)
    assert c[0][0] != a[0][0]


def test_quantile_is_an_order_statistic_and_handles_inf():
    v = np.array([1.0, 2.0, 3.0, 4.0, np.inf])
    assert stats.quantile_over_geometries(v, 0.8) == 4.0
    assert stats.quantile_over_geometries(v, 0.81) == np.inf
    assert stats.quantile_over_geometries(np.arange(1, 101.0), 0.95) == 95.0


# --- chunking -------------------------------------------------------------------------


def test_scene_split_shares_and_remainder():
    assert pipeline.scene_split(10, (3, 4)) == [(3, 5), (4, 5)]
    assert pipeline.scene_split(11, (3, 4)) == [(3, 6), (4, 5)]
    assert pipeline.scene_split(1, (3, 4)) == [(3, 1)]


def test_streaming_uses_one_chunk_shape(tmp_path, doubles, monkeypatch):
    sizes = []
    real = scenes.compute_scene_chunk

    def spy(values, n_cavs, chunk_index, size):
        sizes.append((n_cavs, chunk_index, size))
        return real(values, n_cavs, chunk_index, size)

    monkeypatch.setattr(scenes, "compute_scene_chunk", spy)
    plan = config.resolve(None, ["power=4,8", "geometries=250", "chunk=30", "coverage_samples=64",
                                 "bootstrap=20"], str(tmp_path / "o"))
    res = pipeline.Runner(plan).run()
    # 125 scenes per scene size -> 5 equal chunks of 25 (at most chunk=30; no padding),
    # computed once and reused by the 2nd power.
    assert {s for _, _, s in sizes} == {25}
    assert sorted(sizes) == sorted((n, i, 25) for n in (3, 4) for i in range(5))
    assert len(res.results) == 2 * len(pipeline.SCHEME_ROWS)


# --- table layout ---------------------------------------------------------------------


def test_table2_layout_cross_power_only_band_only_and_other():
    cross = [(4, 200), (8, 200), (12, 200), (8, 100), (8, 150)]
    cols = tables.layout(cross)
    assert [(g, lab) for g, lab, _ in cols] == [
        ("Power (mW)", "4"), ("Power (mW)", "8"), ("Power (mW)", "12"),
        ("Bandwidth (MHz)", "100"), ("Bandwidth (MHz)", "150"), ("Bandwidth (MHz)", "200")]
    assert cols[-1][2] == (8, 200)
    assert [g for g, _, _ in tables.layout([(4, 200), (8, 200)])] == ["Power (mW)"] * 2
    assert [g for g, _, _ in tables.layout([(8, 100), (8, 200)])] == ["Bandwidth (MHz)"] * 2
    grid = tables.layout([(4, 100), (4, 200), (8, 100), (8, 200)])
    assert [g for g, _, _ in grid] == ["Setting"] * 4


# --- a whole run with the stand-ins ---------------------------------------------------


def test_default_sweep_writes_every_product_with_the_spec_columns(tmp_path, doubles):
    out = _run(tmp_path, *TINY)
    names = sorted(p.name for p in out.iterdir())
    assert names == NO_REGIMES
    res = pd.read_csv(out / "results.csv")
    assert list(res.columns) == RESULTS_COLUMNS
    assert len(res) == len(pipeline.SCHEME_ROWS) * 5  # the scheme rows x five settings
    pq = pd.read_parquet(out / "results.parquet")
    assert list(pq.columns) == RESULTS_COLUMNS and len(pq) == len(res)
    assert (res.ap50_ci_low <= res.ap50 + 1e-12).all() and (res.ap50 <= res.ap50_ci_high + 1e-12).all()
    nf = res[res.scheme == "No Fusion"]
    assert (nf.fused_fraction == 0).all() and (nf.bandwidth_used_mhz == 0).all()
    assert nf.mean_alpha.isna().all()
    t1 = pd.read_csv(out / "table1.csv")
    assert list(t1.columns) == ["n_cavs", "condition", "ap50", "ap70"]
    assert sorted(set(t1.n_cavs)) == [1, 2, 3, 4] and set(t1.condition) == {"ideal", "non-ideal"}
    one = t1[t1.n_cavs == 1]
    assert one.ap50.nunique() == 1  # the ego alone: the same under both conditions
    mb = pd.read_csv(out / "min_bandwidth.csv")
    assert list(mb.columns) == MIN_BANDWIDTH_COLUMNS
    assert set(mb.reading) == {"least", "own"}
    ct = pd.read_csv(out / "contrasts.csv")
    assert list(ct.columns) == ["contrast", "metric", "power_mw", "bandwidth_mhz", "difference",
                                "ci_low", "ci_high"]
    assert len(ct) == 5 * len(regimes.CONTRASTS) * 2 and (ct.ci_low <= ct.difference + 1e-12).all()
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["sweep"] == "default" and cfg["overrides"] == TINY
    assert cfg["ap_tables"]["default"]["sha256"] == "f" * 64
    assert cfg["settings"]["geometries"] == 60
    md = (out / "table2.md").read_text()
    assert "| SmartCooper |" in md and "4 mW" in md and "100 MHz" in md and "AP@0.5" in md
    assert r"\begin{tabular}" in (out / "table2.tex").read_text()


def test_rerun_writes_identical_files(tmp_path, doubles):
    a = _run(tmp_path, *TINY, name="a")
    b = _run(tmp_path, *TINY, name="b")
    for name in NO_REGIMES:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def test_schemes_share_geometries_and_settings_share_scenes(tmp_path, doubles):
    out = _run(tmp_path, "power=4,8", *TINY)
    res = pd.read_csv(out / "results.csv")
    # Common random numbers: No Fusion is the same at every setting.
    assert res[res.scheme == "No Fusion"].ap50.nunique() == 1
    assert res[res.scheme == "C-AOL"].set_index("power_mw").ap50.is_monotonic_increasing


def test_point_sweep_prints_table2_on_stdout_and_the_summary_on_stderr(tmp_path, doubles, capsys):
    out = tmp_path / "o"
    assert cli.main(["power=4,8,12", *TINY, "--out", str(out)]) == 0
    captured = capsys.readouterr()
    # stdout is the table alone: `... > table.md` captures exactly table2.md.
    assert captured.out == (out / "table2.md").read_text() + "\n"
    assert "| Scheme | 4 mW | 8 mW | 12 mW |" in captured.out
    assert "scjax.sweep:" not in captured.out
    last = captured.err.strip().splitlines()[-1]
    assert last.startswith("scjax.sweep:") and str(out) in last and ".scjax" not in last
    assert sorted(p.name for p in out.iterdir()) == [
        ".scjax-output", "config.json", "contrasts.csv", "links.csv", "results.csv",
        "results.parquet",
        "table2.md",
        "table2.tex"]


def test_varying_extra_keys_become_columns(tmp_path, doubles):
    out = _run(tmp_path, "threshold_3cav=0.2,0.6", *TINY)
    res = pd.read_csv(out / "results.csv")
    assert list(res.columns) == RESULTS_COLUMNS[:3] + ["threshold_3cav"] + RESULTS_COLUMNS[3:]
    assert "threshold_3cav=0.2" in (out / "table2.md").read_text()


def test_a_complete_grid_writes_the_regime_map(tmp_path, doubles):
    out = _run(tmp_path, "power=4,8", "bandwidth=50,200", "age=frames,continuous", *TINY)
    res = pd.read_csv(out / "results.csv")
    assert list(res.columns) == RESULTS_COLUMNS[:3] + ["age"] + RESULTS_COLUMNS[3:]
    reg = pd.read_csv(out / "regimes.csv")
    assert list(reg.columns) == ["claim", "quantity", "metric", "age", "allocation",
                                 "processing_latency_ms", "age_charge", "adjuster", "ap_table",
                                 "power_mw", "bandwidth_mhz", "value", "ci_low", "ci_high",
                                 "verdict"]
    assert len(reg) == 2 * 2 * 2 * 5 * 2  # powers x bandwidths x ages x contrasts x metrics
    assert set(reg.verdict) <= {"holds", "fails", "undecided"}
    ct = pd.read_csv(out / "contrasts.csv")
    row = ct[(ct.contrast == "smartcooper_vs_caol") & (ct.metric == "ap50")].iloc[0]
    cell = reg[(reg.quantity == "SmartCooper - C-AOL") & (reg.metric == "ap50")
               & (reg.power_mw == row.power_mw) & (reg.bandwidth_mhz == row.bandwidth_mhz)
               & (reg.age == row.age)]
    assert cell.value.item() == pytest.approx(100 * row.difference)
    assert (out / "regimes.png").stat().st_size > 0 and (out / "regimes.pdf").stat().st_size > 0


def test_ego_only_scenes(tmp_path, doubles):
    out = _run(tmp_path, "n_cavs=1", "power=4,8", *TINY, "geometries=30")
    res = pd.read_csv(out / "results.csv")
    assert res.ap50.nunique() == 1 and res.fused_fraction.isna().all()


def test_bad_table_exits_2_and_writes_nothing(tmp_path, doubles, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["ap_table=/no/such/table", *TINY]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "ap_table=/no/such/table" in err
    assert list(tmp_path.iterdir()) == []


# --- atomic writing -------------------------------------------------------------------


def _no_partials(parent: Path):
    return not [p for p in parent.iterdir() if ".partial-" in p.name]


def test_staged_directory_commits_whole_or_nothing(tmp_path):
    out = tmp_path / "o"
    with pytest.raises(RuntimeError):
        with outputs.staged_directory(out) as stage:
            (stage / "results.csv").write_text("half")
            raise RuntimeError("boom")
    assert not out.exists() and _no_partials(tmp_path)
    with outputs.staged_directory(out) as stage:
        (stage / "results.csv").write_text("new")
        assert not out.exists()  # nothing visible before the commit
    assert (out / "results.csv").read_text() == "new"


def test_a_write_into_the_stage_fails_naming_out_and_any_other_os_error_passes(tmp_path):
    out = tmp_path / "o"
    with pytest.raises(OutputError, match=r"cannot write .*o/results.csv: denied"):
        with outputs.staged_directory(out) as stage:
            raise PermissionError(13, "denied", str(stage / "results.csv"))
    elsewhere = tmp_path / "table.csv"  # a file the computing reads, say
    with pytest.raises(PermissionError) as info:
        with outputs.staged_directory(out):
            raise PermissionError(13, "denied", str(elsewhere))
    assert info.value.filename == str(elsewhere)
    assert not out.exists() and _no_partials(tmp_path)


def test_commit_into_existing_directory_replaces_ours_and_keeps_theirs(tmp_path):
    out = tmp_path / "o"
    with outputs.staged_directory(out) as stage:  # an earlier run wrote these two
        (stage / "results.csv").write_text("old")
        (stage / "table1.csv").write_text("stale product of another sweep")
    (out / "notes.txt").write_text("the user's")
    with pytest.raises(KeyboardInterrupt):
        with outputs.staged_directory(out) as stage:
            (stage / "results.csv").write_text("new")
            raise KeyboardInterrupt
    assert (out / "results.csv").read_text() == "old" and _no_partials(tmp_path)
    with outputs.staged_directory(out) as stage:
        (stage / "results.csv").write_text("new")
    assert (out / "results.csv").read_text() == "new"
    assert not (out / "table1.csv").exists() and (out / "notes.txt").read_text() == "the user's"
    assert json.loads((out / ".scjax-output").read_text())["files"] == ["results.csv"]


def test_interrupted_run_leaves_nothing(tmp_path, doubles, monkeypatch):
    calls = {"n": 0}
    comparison = type(products.PRODUCTS["schemes"])
    real = comparison.reduction

    def interrupt(self, *args):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(self, *args)

    monkeypatch.setattr(comparison, "reduction", interrupt)
    assert cli.main(["power=4,8", *TINY, "--out", str(tmp_path / "o")]) == 130
    assert list(tmp_path.iterdir()) == []


def test_failure_while_writing_leaves_previous_outputs(tmp_path, doubles, monkeypatch):
    out = _run(tmp_path, "power=4,8", *TINY)
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def broken(path, frame):
        raise OSError("disk full")

    monkeypatch.setattr(writers, "write_parquet", broken)
    assert cli.main(["power=4,12", *TINY, "--out", str(out), "--quiet"]) == 2
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert _no_partials(tmp_path)
    assert os.listdir(tmp_path) == ["out"]


def test_progress_bar_only_on_a_terminal(tmp_path, doubles, capsys, monkeypatch):
    assert cli.main(["power=4,8", *TINY, "--out", str(tmp_path / "a"), "--quiet"]) == 0
    err = capsys.readouterr().err  # the summary line alone, no progress bar
    assert err.count("\n") == 1 and err.startswith("scjax.sweep: sweep 'point'")
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    assert cli.main(["power=4,8", *TINY, "--out", str(tmp_path / "b"), "--quiet"]) == 0
    assert "sweep point" in capsys.readouterr().err
