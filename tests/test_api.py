"""The Python API (scjax.sweep.api): ``scjax.run`` is the command line's sweep from Python
values, ``Results.save`` writes its bytes, and ``evaluate_scene`` reads a geometry exactly as
the sweep does (issue 24's done-when list)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import scjax
from scjax import allocation
from scjax.errors import InputError
from scjax.sweep import cli, keys, scenes
from scjax.sweep.api import overrides_of
from scjax.sweep.stages import Stages

SMALL = dict(geometries=500)  # the done-when of issue 24, as written


@pytest.fixture(scope="module")
def power_run():
    return scjax.run(power=[4, 8], progress=False, **SMALL)


def _files(d):
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())}


def test_save_writes_the_bytes_of_the_command_line(power_run, tmp_path):
    """scjax.run(power=[4, 8], geometries=500).save(d) == python -m scjax.sweep power=4,8
    geometries=500 --out d2 (figures, tables and config.json included)."""
    power_run.save(tmp_path / "api")
    args = ["power=4,8", *(f"{k}={v}" for k, v in SMALL.items())]
    assert cli.main([*args, "--out", str(tmp_path / "cli"), "--quiet"]) == 0
    api, ref = _files(tmp_path / "api"), _files(tmp_path / "cli")
    assert list(api) == list(ref) and "results.csv" in api
    for name in ref:
        assert api[name] == ref[name], name


def test_results_frames_and_intervals(power_run):
    res = power_run.results
    assert {"ap70_ci_low", "ap70_ci_high", "ap50_ci_low", "ap50_ci_high"} <= set(res.columns)
    for m in ("ap50", "ap70"):
        assert ((res[f"{m}_ci_low"] <= res[m] + 1e-12) & (res[m] <= res[f"{m}_ci_high"] + 1e-12)).all()
    assert power_run.table1 is None and power_run.min_bandwidth is None
    assert power_run.regimes is None  # one bandwidth: no complete grid
    assert power_run.config["overrides"] == ["power=4,8", "geometries=500"]
    with pytest.raises(AttributeError, match="frames"):
        power_run.no_such_frame  # noqa: B018


def test_contrast_either_order(power_run):
    ab = power_run.contrast("SmartCooper", "C-AOL", "ap70")
    ba = power_run.contrast("C-AOL", "SmartCooper", "ap70")
    assert len(ab) == 2 and np.allclose(ab.difference, -ba.difference)
    assert np.allclose(ab.ci_low, -ba.ci_high) and (ab.ci_low <= ab.difference + 1e-12).all()
    means = power_run.results.set_index(["scheme", "power_mw"]).ap70
    for r in ab.itertuples():
        want = means["SmartCooper", r.power_mw] - means["C-AOL", r.power_mw]
        assert r.difference == pytest.approx(want, abs=1e-12)
    with pytest.raises(InputError, match="not a paired contrast"):
        power_run.contrast("TWF", "No Fusion")
    with pytest.raises(InputError, match="metric="):
        power_run.contrast("SmartCooper", "C-AOL", "ap90")


def test_table2_markdown_and_figures(power_run, tmp_path):
    md = power_run.table2("ap70")
    assert "AP@0.7" in md or "ap70" in md.lower()
    assert "| SmartCooper |" in md and md.count("**Table II") == 1
    assert power_run.figures() == {}  # the scheme comparison alone draws no figure


def test_to_xarray_is_the_grid(power_run):
    pytest.importorskip("xarray")
    ds = power_run.to_xarray()
    assert ds.sizes["scheme"] == 6 and ds.sizes["power_mw"] == 2
    assert ds.ap70.sel(scheme="TWF", power_mw=8.0).item() == pytest.approx(
        power_run.results.query("scheme == 'TWF' and power_mw == 8").ap70.iloc[0])


def test_nothing_is_written_unless_asked(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    scjax.run(power=6, sweep="point", progress=False, geometries=40, coverage_samples=32,
              bootstrap=20, executor="serial")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("kwargs, message", [
    (dict(powr=4), "unknown key 'powr'; did you mean `power`?"),
    (dict(power="x"), "power=x: not a number"),
    (dict(power=[]), "power=[]: empty list"),
    (dict(power={"a": 1}), "power={'a': 1}: expected a number"),
    (dict(threshold_4cav=[0.2, 2.0]), "threshold_4cav=2: must be in"),
])
def test_bad_keys_get_the_command_lines_one_line_message(kwargs, message):
    with pytest.raises(InputError, match=message.replace("[", r"\[").replace("]", r"\]")
                       .replace("(", r"\(").replace(")", r"\)").replace("?", r"\?")) as e:
        scjax.run(progress=False, **kwargs)
    assert "\n" not in str(e.value)


def test_the_command_line_suggests_the_near_key(capsys):
    assert cli.main(["powr=4"]) == 2
    assert "did you mean `power`?" in capsys.readouterr().err


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(1e-3, 1e4, allow_nan=False), min_size=1, max_size=4, unique=True))
def test_python_values_parse_as_the_command_line_reads_them(powers):
    """A Python float reaches the key parser as text that parses back to the same value."""
    (text,) = overrides_of({"power": powers})
    name, _, values = text.partition("=")
    assert [keys.KEYS[name].parse(v) for v in values.split(",")] == [float(p) for p in powers]


def test_evaluate_scene_agrees_with_the_sweep_for_a_drawn_geometry():
    """A geometry the sweep drew, handed over by its distances, gains and scores: every
    scheme's AP and per-link delivery are the sweep's for that geometry."""
    s = keys.as_settings(keys.defaults() | {"coverage_samples": 64, "bandwidth": 50.0})
    chunk = scenes.compute_scene_chunk(s.view(*keys.SCENE_STAGES), 3, 0, 32)
    g = int(np.argmax(chunk.present.sum(1) == 2))  # a scene with its two collaborators
    cols = np.nonzero(chunk.present[g])[0]  # nearest first (an absent slot may sit between)
    frame = scjax.evaluate_scene(distances_m=chunk.distance_m[g, cols],
                                 gains_linear=chunk.gain_linear[g, cols],
                                 scores_norm=chunk.score_norm[g, cols], bandwidth=50,
                                 coverage_samples=64)
    stages = Stages()
    keep = stages.keep(s, chunk)
    for name, rows in frame.groupby("scheme", sort=False):
        res = stages.delivered(s, name, chunk, keep)
        ap50, ap70 = stages.predict(s, chunk, res)
        assert rows.ap50.iloc[0] == pytest.approx(ap50[g], rel=1e-6, abs=1e-9), name
        assert rows.ap70.iloc[0] == pytest.approx(ap70[g], rel=1e-6, abs=1e-9), name
        np.testing.assert_allclose(rows.budget, res["alpha"][g, cols], rtol=1e-5)
        np.testing.assert_array_equal(rows.fused, res["fused"][g, cols])
        np.testing.assert_allclose(rows.bandwidth_hz, res["bandwidth_hz"][g, cols], rtol=1e-5)
        np.testing.assert_array_equal(rows.keep, keep[g, cols])
    assert list(dict.fromkeys(frame.scheme)) == list(allocation.SCHEMES)


def test_evaluate_scene_defaults_and_errors():
    frame = scjax.evaluate_scene(distances_m=[12.0, 40.0, 65.0], schemes=["TWF", "SmartCooper"])
    assert list(frame.columns[:3]) == ["scheme", "geometry", "collaborator"]
    assert len(frame) == 6 and frame.fused.any()
    twf = frame[frame.scheme == "TWF"]
    assert twf.share.sum() == pytest.approx(1.0)
    assert isinstance(frame, pd.DataFrame)
    with pytest.raises(InputError, match="distances_m: must be finite and > 0"):
        scjax.evaluate_scene(distances_m=[[-1.0, 2.0]])
    with pytest.raises(InputError, match="scheme must be one of"):
        scjax.evaluate_scene(distances_m=[10.0], schemes=["Oracle9"])
    with pytest.raises(InputError, match="one value per key"):
        scjax.evaluate_scene(distances_m=[10.0], power=[4, 8])


def test_results_carry_the_links_and_the_oracle_row(power_run):
    links = power_run.links
    assert isinstance(links, pd.DataFrame) and len(links)
    assert set(links.scheme) <= set(power_run.results.scheme)
    assert "Oracle" in set(power_run.results.scheme)
    assert {"ap70_ci_low", "ap70_ci_high"} <= set(power_run.results.columns)


def test_bootstrap_blocks_above_reaches_the_comparison():
    """Above ``bootstrap_blocks_above`` the intervals come from the block bootstrap (more
    geometries than its 4,096 blocks, so the blocks hold more than one): the same means,
    other intervals, of the same width within the Monte Carlo error."""
    keys = dict(sweep="point", power=8, geometries=4400, coverage_samples=32, bootstrap=40,
                progress=False, executor="serial")
    full = scjax.run(**keys).results.set_index("scheme")
    blocks = scjax.run(bootstrap_blocks_above=0, **keys).results.set_index("scheme")
    pd.testing.assert_series_equal(full.ap70, blocks.ap70)
    assert not np.array_equal(full.ap70_ci_low.to_numpy(), blocks.ap70_ci_low.to_numpy())
    width = lambda r: (r.ap70_ci_high - r.ap70_ci_low).drop("No Fusion")  # noqa: E731
    np.testing.assert_allclose(width(blocks), width(full), rtol=0.5)
