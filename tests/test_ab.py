"""benchmarks/ab.py: its presets and argument handling, the ratio arithmetic (against
values worked by hand and Student's t quantile from a table, t_{0.975, 2} = 4.302653),
and a whole run on a tiny fake sweep command (no real sweep): per-child CPU and peak
memory, the alternating order, and the byte check of the outputs."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("ab", ROOT / "benchmarks" / "ab.py")
ab = importlib.util.module_from_spec(_spec)
sys.modules["ab"] = ab  # (dataclasses look their module up)
_spec.loader.exec_module(ab)


def test_presets_give_the_issues_sweeps():
    opts, args = ab._parse(["--base", "HEAD", "--preset", "grid"])
    assert args == ["--sweep", "point", "power=2,4,8,12", "bandwidth=10,20,50,100,200,400",
                    "age=frames,continuous", "allocation=equal,weighted", "geometries=4000"]
    assert ab.PRESETS["grid"].targets == {"warm": 0.27}
    _, args = ab._parse(["--base", "HEAD", "--preset", "1m"])
    assert args == ["--sweep", "point", "geometries=1000000"]
    assert ab.PRESETS["1m"].max_rss_mib == 1024
    _, args = ab._parse(["--base", "HEAD", "--preset", "default", "--rounds", "5"])
    assert args == [] and ab.PRESETS["default"].targets == {"warm": 0.68, "cold": 0.75}
    opts, args = ab._parse(["--base", "HEAD", "--", "--sweep", "point", "geometries=300"])
    assert args == ["--sweep", "point", "geometries=300"] and opts.preset is None
    assert (opts.rounds, opts.warm) == (3, 1)


@pytest.mark.parametrize(("argv", "message"), [
    ([], "one of the arguments --base --base-tree is required"),
    (["--base", "HEAD", "--base-tree", "."], "not allowed with"),
    (["--base", "HEAD", "--preset", "grid", "--", "--sweep", "point"], "not both"),
    (["--base", "HEAD", "--rounds", "0"], "--rounds must be >= 1"),
    (["--base", "HEAD", "--warm", "-1"], "--warm >= 0"),
    (["--base", "HEAD", "--preset", "grid", "--warm", "0"], "target is a warm run"),
    (["--base", "HEAD", "--preset", "huge"], "invalid choice"),
    (["--base-tree", "/nonexistent/tree"], "not a checkout of scjax"),
])
def test_bad_arguments_are_refused_with_a_reason(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        ab._parse(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_the_ratio_is_the_geometric_mean_of_the_paired_ratios():
    r = ab.ratio([2.0, 4.0], [1.0, 2.0])
    assert (r.mean, r.min, r.max, r.n) == (0.5, 0.5, 0.5, 2)
    assert r.low == pytest.approx(0.5) and r.high == pytest.approx(0.5)  # no spread
    # log ratios 0, ln 2, ln 4: mean ln 2, sd ln 2, half-width t_{.975,2} ln 2 / sqrt 3
    r = ab.ratio([1.0, 1.0, 1.0], [1.0, 2.0, 4.0])
    assert r.mean == pytest.approx(2.0) and (r.min, r.max) == (1.0, 4.0)
    half = 4.302653 * math.log(2) / math.sqrt(3)
    assert r.low == pytest.approx(2 * math.exp(-half), rel=1e-6)
    assert r.high == pytest.approx(2 * math.exp(half), rel=1e-6)
    one = ab.ratio([3.0], [2.0])
    assert one.mean == pytest.approx(2 / 3) and math.isnan(one.low) and "95%" not in one.text()
    with pytest.raises(ValueError, match="not paired"):
        ab.ratio([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="non-positive"):
        ab.ratio([0.0], [1.0])


_FAKE = r"""
import os, sys, time
from pathlib import Path
out = Path(sys.argv[sys.argv.index("--out") + 1])
if "--fail" in sys.argv:
    sys.exit("fake sweep: told to fail")
mib = int(sys.argv[sys.argv.index("--mib") + 1]) if "--mib" in sys.argv else 60
ballast = b"x" * (mib << 20)  # resident: the peak memory of the run
t = time.process_time()
while time.process_time() - t < 0.05:  # some CPU time
    pass
(out / "sub").mkdir(parents=True, exist_ok=True)
(out / "results.csv").write_text("a,b\n1,2\n")
(out / "config.json").write_text(str(out))  # names its folder: not compared
tag = Path.cwd().name if "--tree-dependent" in sys.argv else "same"
(out / "sub" / "x.txt").write_text(tag)
"""


@pytest.fixture
def fake(tmp_path, monkeypatch):
    script = tmp_path / "fake_sweep.py"
    script.write_text(_FAKE)
    monkeypatch.setattr(ab, "SWEEP_COMMAND", [sys.executable, str(script)])
    base = tmp_path / "base"
    (base / "scjax").mkdir(parents=True)
    return base


def test_a_run_on_a_fake_command_reports_each_child_and_compares_the_bytes(fake, capsys):
    assert ab.main(["--base-tree", str(fake), "--rounds", "2", "--preset", "default"]) == 0
    out = capsys.readouterr().out.splitlines()
    rounds = [line.split()[:3] for line in out if line.startswith("round")]
    # the sides take turns going first
    assert rounds == [["round", "1", "base"], ["round", "1", "this"],
                      ["round", "2", "this"], ["round", "2", "base"]]
    for line in out[:4]:
        assert line.count(" MiB") == 2 and "warm" in line and "steal" in line
    summary = {tuple(line.split(":")[0].split()): line for line in out[4:-1]}
    assert set(summary) == {(k, m) for k in ("cold", "warm") for m in ("wall", "cpu", "rss")}
    assert "target <= 0.68" in summary["warm", "wall"] and "target <= 0.75" in summary[
        "cold", "wall"]
    assert "2 pairs" in summary["warm", "cpu"]
    # per child, not the parent's running figures (RUSAGE_CHILDREN's peak is the largest
    # child so far): a small run after a large one reports its own peak, and each run's
    # CPU is its own 0.05 s and more, not the sum of several
    runs = [ab._sweep(fake, fake / "c", fake / "o", ["--mib", str(mib)]) for mib in (200, 20)]
    assert runs[0].rss >= 200 and runs[1].rss < 150
    assert all(0.05 <= r.cpu < 5 for r in runs)
    assert out[-1] == "outputs: the same bytes"


def test_outputs_that_differ_are_named_by_their_path(fake, capsys):
    assert ab.main(["--base-tree", str(fake), "--rounds", "1", "--warm", "0", "--",
                    "--tree-dependent"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[-1] == "outputs differ: sub/x.txt"
    assert not any(line.startswith("warm") for line in out)


def test_a_failing_sweep_stops_the_comparison_with_its_message(fake):
    with pytest.raises(SystemExit, match="told to fail"):
        ab.main(["--base-tree", str(fake), "--rounds", "1", "--", "--fail"])
