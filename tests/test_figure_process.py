"""The figures' helper process: the same bytes as drawing here, a fallback for every way it
can fail, and no process left behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from scjax.sweep import cli, config, figure_process, pipeline, products
from scjax.sweep.figure_process import FigureJob, FigureProcess

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["--sweep", "default", "geometries=60", "coverage_samples=64", "bootstrap=50", "power=4,8"]
#: One bandwidth: no regime map, so the figures are handed over while the scheme tasks run.
EARLY = [*SMALL, "bandwidth=200"]
#: A figure any matplotlib can build: the Figure class itself, 1 x 1 inch.
PLAIN = ("matplotlib.figure:Figure", (), {"figsize": (1.0, 1.0)})


def _job(tmp_path, name="plain"):
    return FigureJob(*PLAIN, stem=tmp_path / name)


def _helper(code: str) -> FigureProcess:
    """A FigureProcess around a stand-in helper running ``code``."""
    return FigureProcess(subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                                          stdout=subprocess.PIPE, stderr=subprocess.DEVNULL))


def _counting_draw(monkeypatch) -> list[str]:
    calls: list[str] = []
    real = figure_process.draw

    def draw(job):
        calls.append(job.target)
        return real(job)

    monkeypatch.setattr(figure_process, "draw", draw)
    return calls


@pytest.mark.parametrize("sweep, figures", [
    (SMALL, ["min_bandwidth", "regimes", "score_distance"]),  # handed over at the end
    (EARLY, ["min_bandwidth", "score_distance"]),  # handed over while the schemes run
])
def test_the_helper_draws_the_bytes_this_process_would(tmp_path, monkeypatch, sweep, figures):
    assert pipeline.early_figures(config.resolve(sweep[1], sweep[2:], None)) == (sweep is EARLY)
    calls = _counting_draw(monkeypatch)
    assert cli.main([*sweep, "--out", str(tmp_path / "helper"), "--quiet"]) == 0
    assert calls == []  # every figure came from the helper
    monkeypatch.setattr(FigureProcess, "start", classmethod(lambda cls, split=False: None))
    assert cli.main([*sweep, "--out", str(tmp_path / "here"), "--quiet"]) == 0
    builders = {"min_bandwidth": "figures:min_bandwidth_figure", "regimes": "regimes:regime_figure",
                "score_distance": "figures:score_distance_figure"}
    assert sorted(calls) == sorted(f"scjax.sweep.{builders[f]}" for f in figures)
    helper = {p.name: p.read_bytes() for p in (tmp_path / "helper").iterdir()}
    here = {p.name: p.read_bytes() for p in (tmp_path / "here").iterdir()}
    assert {f"{f}.png" for f in figures} | {f"{f}.pdf" for f in figures} <= set(helper)
    assert helper == here


def test_the_figures_data_arrives_before_the_scheme_tasks_end(tmp_path):
    plan = config.resolve(EARLY[1], EARLY[2:], str(tmp_path / "o"))
    ticks, seen = [], []
    runner = pipeline.Runner(plan, tick=ticks.append)
    results = runner.run(figure_data=lambda early: seen.append((sum(ticks), early)))
    assert len(seen) == 1
    finished, early = seen[0]
    assert 0 < finished < runner.total_chunks()  # the minimum-bandwidth tasks ran first
    assert early.results is None and early.regimes is None
    for name in ("min_bandwidth", "score_distance", "score_scatter"):
        pd.testing.assert_frame_equal(getattr(early, name), getattr(results, name))
    full = config.resolve(SMALL[1], SMALL[2:], str(tmp_path / "g"))  # a regime map: none early
    called = []
    pipeline.Runner(full).run(figure_data=called.append)
    assert called == []


def test_a_run_that_fails_after_the_handover_leaves_no_helper_and_no_files(tmp_path,
                                                                             monkeypatch):
    started = []
    real_start = FigureProcess.start.__func__
    monkeypatch.setattr(FigureProcess, "start",
                        classmethod(lambda cls, split=False: started.append(
                            real_start(cls, split)) or started[-1]))

    def fail(self, ctx, study, rows):
        raise RuntimeError("the schemes failed")

    monkeypatch.setattr(type(products.PRODUCTS["schemes"]), "frame", fail)
    with pytest.raises(RuntimeError, match="the schemes failed"):
        cli.main([*EARLY, "--out", str(tmp_path / "o"), "--quiet"])
    assert started and started[0].submitted and started[0]._proc.poll() is not None
    assert list(tmp_path.iterdir()) == []  # no staging folder, no --out


def _laid_out_figure():
    """A figure whose constrained layout depends on its text (labels, a title, a legend)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.0, 3.0), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    for i, ax in enumerate(axes):
        ax.plot([1, 10, 100], [3, 30, 300], marker="o", label=f"line {i}, a longer label")
        ax.set_yscale("log")
        ax.set_xlabel("transmit power per CAV (mW)")
        ax.legend(fontsize=7)
    axes[0].set_ylabel("minimum bandwidth (MHz)")
    fig.suptitle("a title that takes room\non two lines", fontsize=9)
    return fig


def test_a_pdf_alone_is_the_pdf_written_after_the_png(tmp_path):
    from scjax.sweep.writers import save_figure

    assert save_figure(_laid_out_figure(), tmp_path / "both") == ["both.png", "both.pdf"]
    assert save_figure(_laid_out_figure(), tmp_path / "alone", ("pdf",)) == ["alone.pdf"]
    assert save_figure(_laid_out_figure(), tmp_path / "png", ("png",)) == ["png.png"]
    assert not (tmp_path / "alone.png").exists() and not (tmp_path / "png.pdf").exists()
    assert (tmp_path / "alone.pdf").read_bytes() == (tmp_path / "both.pdf").read_bytes()
    assert (tmp_path / "png.png").read_bytes() == (tmp_path / "both.png").read_bytes()
    # the PNG's layout is what makes them equal: the PDF's own (at 72 dpi) is another page
    fig = _laid_out_figure()
    fig.savefig(tmp_path / "own.pdf", metadata={"CreationDate": None, "ModDate": None,
                                                "Producer": None, "Creator": None})
    assert (tmp_path / "own.pdf").read_bytes() != (tmp_path / "both.pdf").read_bytes()
    with pytest.raises(ValueError, match="formats=\\('svg',\\)"):
        save_figure(_laid_out_figure(), tmp_path / "x", ("svg",))


def test_each_format_is_drawn_once_and_the_png_is_matplotlibs_own(tmp_path, monkeypatch):
    """The layout is run once, then frozen: each savefig draws the figure once (with a
    layout engine, even the placeholder "none", matplotlib draws it twice), and the PNG
    is the bytes of matplotlib's own savefig under the constrained engine."""
    import matplotlib
    from matplotlib.figure import Figure

    from scjax.sweep.writers import PNG_DPI, save_figure

    fig = _laid_out_figure()
    fig.savefig(tmp_path / "own.png", dpi=PNG_DPI, metadata={"Software": None})
    draws = []
    real_draw = Figure.draw
    monkeypatch.setattr(Figure, "draw", lambda self, r: draws.append(1) or real_draw(self, r))
    with matplotlib.rc_context({"figure.autolayout": True}):  # a user's rc: no re-layout
        assert save_figure(_laid_out_figure(), tmp_path / "ours") == ["ours.png", "ours.pdf"]
    assert len(draws) == 2
    assert (tmp_path / "ours.png").read_bytes() == (tmp_path / "own.png").read_bytes()


def test_split_formats_gives_the_pngs_and_the_pdfs(tmp_path):
    both, png = _job(tmp_path, "a"), FigureJob(*PLAIN, stem=tmp_path / "b", formats=("png",))
    pdf = FigureJob(*PLAIN, stem=tmp_path / "c", formats=("pdf",))
    first, second = figure_process.split_formats([both, png, pdf])
    assert [(j.stem.name, j.formats) for j in first] == [("a", ("png",)), ("b", ("png",)),
                                                         ("c", ("pdf",))]
    assert [(j.stem.name, j.formats) for j in second] == [("a", ("pdf",))]


def test_a_split_pair_of_helpers_draws_the_pngs_and_the_pdfs_at_once(tmp_path):
    helper = FigureProcess.start(split=True)
    assert helper is not None and helper._partner is not None
    partner = helper._partner
    helper.submit([_job(tmp_path, "a"), _job(tmp_path, "b")])
    assert [j.formats for j in helper._jobs] == [("png",), ("png",)]
    assert [j.formats for j in partner._jobs] == [("pdf",), ("pdf",)]
    assert helper.finish() == ["a.png", "b.png", "a.pdf", "b.pdf"]
    assert helper._proc.returncode == 0 and partner._proc.returncode == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.pdf", "a.png", "b.pdf", "b.png"]


def test_a_failed_partner_leaves_its_pdfs_to_this_process(tmp_path, monkeypatch):
    calls = _counting_draw(monkeypatch)
    helper = FigureProcess.start()
    helper._partner = _helper("import sys; sys.exit(3)")
    helper.submit([_job(tmp_path)])
    assert helper.finish() == ["plain.png", "plain.pdf"]
    assert calls == [PLAIN[0]]  # the PDF, drawn here
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plain.pdf", "plain.png"]


def test_a_real_helper_returns_the_files_and_exits(tmp_path):
    helper = FigureProcess.start()
    assert helper is not None
    helper.submit([_job(tmp_path, "a"), _job(tmp_path, "b")])
    assert helper.finish() == ["a.png", "a.pdf", "b.png", "b.pdf"]
    assert helper._proc.returncode == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.pdf", "a.png", "b.pdf", "b.png"]


@pytest.mark.parametrize("code", [
    "import sys; sys.exit(3)",                                   # dies at once
    "import sys; sys.stdin.buffer.read(); sys.stdout.write('x')",  # replies garbage
    "import pickle, sys; sys.stdin.buffer.read(); "
    "sys.stdout.buffer.write(pickle.dumps({'ok': False, 'error': 'E'}))",  # reports failure
])
def test_a_failed_helper_leaves_the_figures_to_this_process(tmp_path, monkeypatch, code):
    calls = _counting_draw(monkeypatch)
    helper = _helper(code)
    helper.submit([_job(tmp_path)])
    assert helper.finish() == ["plain.png", "plain.pdf"]
    assert calls == [PLAIN[0]] and helper._proc.poll() is not None
    assert (tmp_path / "plain.png").stat().st_size > 0


class _Dpi(float):
    """A dpi that pickle refuses."""

    def __reduce__(self):
        raise TypeError("not picklable")


def test_a_figure_that_cannot_be_sent_is_drawn_here(tmp_path, monkeypatch):
    calls = _counting_draw(monkeypatch)
    helper = FigureProcess.start()
    job = FigureJob("matplotlib.figure:Figure", (), {"figsize": (1.0, 1.0), "dpi": _Dpi(50)},
                    tmp_path / "odd")
    helper.submit([_job(tmp_path), job])
    assert helper.finish() == ["plain.png", "plain.pdf", "odd.png", "odd.pdf"]
    assert calls == [PLAIN[0], PLAIN[0]] and helper._proc.poll() is not None


def test_no_figures_end_the_helper_at_once():
    helper = FigureProcess.start()
    helper.submit([])
    t0 = time.monotonic()
    assert helper.finish() == []
    assert time.monotonic() - t0 < 5 and helper._proc.poll() is not None


def test_a_stuck_helper_is_killed_after_the_timeout(tmp_path, monkeypatch):
    monkeypatch.setattr(figure_process, "TIMEOUT_S", 1.0)
    helper = _helper("import time; time.sleep(120)")
    t0 = time.monotonic()
    helper.submit([_job(tmp_path)])
    assert helper.finish() == ["plain.png", "plain.pdf"]
    assert time.monotonic() - t0 < 30 and helper._proc.poll() is not None


def test_an_error_in_a_figure_surfaces_from_this_process(tmp_path):
    helper = FigureProcess.start()
    bad = FigureJob("scjax.sweep.figures:min_bandwidth_figure", ("not a frame",),
                    {"statistic": "median"}, tmp_path / "bad")
    helper.submit([bad])
    with pytest.raises(AttributeError):  # drawn again here, it fails with its own error
        helper.finish()
    assert helper._proc.poll() is not None


def test_nothing_submitted_close_ends_the_helper():
    helper = FigureProcess.start()
    helper.close()
    helper.close()  # idempotent
    assert helper._proc.poll() is not None


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_the_helper_dies_with_a_killed_parent():
    psutil = pytest.importorskip("psutil")
    parent = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; sys.path.insert(0, sys.argv[1]); "
         "from scjax.sweep.figure_process import FigureProcess; "
         "h = FigureProcess.start(); print(h._proc.pid, flush=True); time.sleep(120)",
         str(ROOT)], stdout=subprocess.PIPE, text=True)
    try:
        child = int(parent.stdout.readline())
        assert psutil.pid_exists(child)
    finally:
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(30)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            if psutil.Process(child).status() == psutil.STATUS_ZOMBIE:
                break
        except psutil.NoSuchProcess:
            break
        time.sleep(0.1)
    else:
        os.kill(child, signal.SIGKILL)
        pytest.fail(f"the helper {child} outlived its killed parent")


def test_the_helper_imports_what_it_draws_with_and_not_jax():
    # JAX's import is half a second of CPU that the helper, drawing beside the sweep on
    # the same cores, would take from it; the figures need matplotlib and pandas only.
    code = ("import sys; from scjax.sweep import figure_process as fp; fp._warm_up(); "
            "import scjax.sweep.figures, scjax.sweep.outputs, scjax.sweep.regimes; "
            "print(sorted(m for m in ('jax', 'jaxlib', 'scipy', 'cvxpy') if m in sys.modules),"
            " 'matplotlib.backends.backend_pdf' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout.split()
    assert out == ["[]", "True"]


def test_the_early_helper_is_the_one_the_run_takes():
    figure_process.start_early()
    figure_process.start_early()  # one helper, however often asked
    early = figure_process._EARLY[0]
    assert len(figure_process._EARLY) == 1 and early._proc.poll() is None
    taken = FigureProcess.start()
    again = FigureProcess.start()  # taken once: the next one is new
    try:
        assert taken is early and figure_process._EARLY == []
        assert again is not early and again._proc.poll() is None
    finally:
        taken.close()
        again.close()


def test_an_early_helper_no_run_takes_is_ended():
    figure_process.start_early()
    early = figure_process._EARLY[0]
    figure_process.discard_early()
    assert figure_process._EARLY == [] and early._proc.poll() is not None
    figure_process.start_early()  # one that died meanwhile is replaced by a new one
    dead = figure_process._EARLY[0]
    dead._proc.kill()
    dead._proc.wait()
    fresh = FigureProcess.start()
    try:
        assert fresh is not dead and fresh._proc.poll() is None
    finally:
        fresh.close()


@pytest.mark.parametrize("argv, draws", [
    (["power=4,8,12"], True), ([], True), (["--sweep", "table1", "--out", "x"], True),
    (["--help"], False), (["--he"], False), (["-h"], False), (["power=4", "--help"], False),
])
def test_the_command_launches_the_helper_unless_asked_for_help(argv, draws):
    from scjax.sweep import __main__ as command

    assert command._may_draw(argv) is draws


def test_a_read_only_home_leaves_no_matplotlib_folder_in_the_temporary_directory(tmp_path):
    # matplotlib makes a temporary config folder where HOME cannot be written, and removes
    # it at exit; the command and its helper leave with os._exit: one folder a run was left.
    blocker = tmp_path / "file"
    blocker.write_text("HOME below a file: nothing there can be made, even by root")
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {k: v for k, v in os.environ.items()
           if k not in ("SCJAX_CACHE_DIR", "XDG_CACHE_HOME", "XDG_CONFIG_HOME", "MPLCONFIGDIR")}
    env.update(HOME=str(blocker / "home"), TMPDIR=str(tmp), JAX_PLATFORMS="cpu",
               PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    args = ["--sweep", "default", "geometries=40", "coverage_samples=32", "bootstrap=20",
            "power=4,8", "bandwidth=200", "--quiet", "--no-cache", "--out", str(tmp_path / "o")]
    res = subprocess.run([sys.executable, "-m", "scjax.sweep", *args], env=env,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    assert any(p.suffix == ".png" for p in (tmp_path / "o").iterdir())  # figures were drawn
    left = sorted(p.name for p in tmp.iterdir())
    assert not [n for n in left if "matplotlib" in n], left
    assert "matplotlib" not in res.stderr.lower(), res.stderr[-2000:]
