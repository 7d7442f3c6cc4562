"""Nothing lost, nothing crashes: the user's files next to --out, signals at any moment,
staging folders of killed runs, OS errors while writing, odd input files.

The runs in this process use the stand-ins of tests/test_sweep_outputs.py (fast); the
signal and resource-limit checks run ``python -m scjax.sweep`` in a child process on the
real pipeline with a tiny sweep.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import resource
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pandas as pd
import pytest
from test_sweep_outputs import TINY, FakeAllocationModule, FakeTableModule

from scjax.sweep import cli, files, outputs, pipeline, stages

ROOT = Path(__file__).resolve().parents[1]
ONE_LINE_PREFIX = "python -m scjax.sweep: error: "


@pytest.fixture
def stand_ins(monkeypatch):
    monkeypatch.setattr(stages, "allocation", FakeAllocationModule())
    monkeypatch.setattr(stages, "ap_table", FakeTableModule())


def _main(*argv) -> int:
    return cli.main([*argv, "--quiet"])


def _one_line(err: str, *needles: str) -> str:
    assert err.count("\n") == 1 and err.startswith(ONE_LINE_PREFIX), err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in err, (needle, err)
    return err


def _snapshot(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.is_file()}


def _partials(parent: Path) -> list[str]:
    return [p.name for p in parent.iterdir() if ".partial-" in p.name]


def _user_dir(tmp_path: Path) -> Path:
    d = tmp_path / "mine"
    d.mkdir()
    (d / "table1.md").write_text("my own table\n")
    (d / "results.csv").write_text("my,own\n1,2\n")
    (d / "notes.txt").write_text("notes\n")
    return d


# --- --out: the user's files ------------------------------------------------------------


def test_a_directory_of_the_users_is_refused(tmp_path, stand_ins, capsys):
    mine = _user_dir(tmp_path)
    before = _snapshot(mine)
    assert _main(*TINY, "--out", str(mine)) == 2
    _one_line(capsys.readouterr().err, f"--out={mine}", "not empty", "--force")
    assert _snapshot(mine) == before and _partials(tmp_path) == []


def test_out_dot_in_the_users_directory_is_refused(tmp_path, stand_ins, capsys, monkeypatch):
    mine = _user_dir(tmp_path)
    before = _snapshot(mine)
    monkeypatch.chdir(mine)
    assert _main(*TINY, "--out", ".") == 2
    _one_line(capsys.readouterr().err, "--out=.")
    assert _snapshot(mine) == before and sorted(os.listdir(mine)) == sorted(before)


def test_force_never_replaces_or_deletes_a_users_file(tmp_path, stand_ins, capsys):
    mine = _user_dir(tmp_path)
    before = _snapshot(mine)
    # The default sweep writes table1.md and results.csv: both names are taken by the user.
    assert _main(*TINY, "--out", str(mine), "--force") == 2
    _one_line(capsys.readouterr().err, "results.csv", "did not write")
    assert _snapshot(mine) == before and _partials(tmp_path) == []


def test_force_writes_beside_the_users_files(tmp_path, stand_ins, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("notes\n")
    assert _main("power=4,8", *TINY, "--out", str(mine), "--force") == 0
    assert (mine / "notes.txt").read_text() == "notes\n"
    assert (mine / "results.csv").is_file()
    ours = json.loads((mine / files.MARKER).read_text())["files"]
    assert ours == ["config.json", "contrasts.csv", "links.csv", "results.csv", "results.parquet", "table2.md",
                    "table2.tex"]
    # Now marked: a later run needs no --force, and still leaves notes.txt alone.
    assert _main("power=4,12", *TINY, "--out", str(mine)) == 0
    assert (mine / "notes.txt").read_text() == "notes\n"
    assert "12" in (mine / "table2.md").read_text()


def test_only_the_tools_own_stale_files_are_removed(tmp_path, stand_ins, capsys):
    both = tmp_path / "both.toml"
    both.write_text("[[schemes]]\npower = [4]\n[table1]\ncavs = [1, 2]\n")
    out = tmp_path / "o"
    assert _main("--sweep", str(both), *TINY, "--out", str(out)) == 0
    assert (out / "table1.md").exists()
    (out / "notes.txt").write_text("notes\n")
    assert _main("power=4,8", *TINY, "--out", str(out)) == 0  # schemes only
    # table1.* were the tool's (listed in the marker): a different sweep removes them ...
    assert not (out / "table1.md").exists() and not (out / "table1.csv").exists()
    assert (out / "notes.txt").read_text() == "notes\n"
    # ... but a table1.md the user puts there afterwards is theirs and is never replaced.
    (out / "table1.md").write_text("the user's table\n")
    capsys.readouterr()
    assert _main("--sweep", str(both), *TINY, "--out", str(out)) == 2
    _one_line(capsys.readouterr().err, "table1.md")
    assert (out / "table1.md").read_text() == "the user's table\n"


def test_empty_out_is_an_error(tmp_path, stand_ins, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for value in ("", "  "):
        assert _main(*TINY, "--out", value) == 2
        _one_line(capsys.readouterr().err, "--out=: empty value")
    assert list(tmp_path.iterdir()) == []


def test_a_corrupt_marker_is_refused(tmp_path, stand_ins, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / files.MARKER).write_bytes(b"\xff\xfe not json")
    (out / "results.csv").write_text("x\n")
    assert _main(*TINY, "--out", str(out)) == 2
    _one_line(capsys.readouterr().err, files.MARKER)
    assert (out / "results.csv").read_text() == "x\n"


def test_an_empty_directory_is_used(tmp_path, stand_ins):
    out = tmp_path / "empty"
    out.mkdir()
    assert _main("power=4,8", *TINY, "--out", str(out)) == 0
    assert (out / files.MARKER).is_file() and (out / "results.csv").is_file()


# --- staging folders left by killed runs ------------------------------------------------


def _stage(parent: Path, name: str, *, lock: bool = True, files_in=("results.csv",)) -> Path:
    d = parent / name
    d.mkdir()
    for f in files_in:
        (d / f).write_text("half\n")
    if lock:
        (d / files.LOCK_FILE).write_text("")
    return d


def test_stale_staging_folders_are_removed_and_live_ones_kept(tmp_path, stand_ins):
    out = tmp_path / "o"
    dead = _stage(tmp_path, ".o.partial-dead0000")  # its run was killed: the lock is free
    live = _stage(tmp_path, ".o.partial-live0000")
    young = _stage(tmp_path, ".o.partial-young000", lock=False)  # just made by a live run
    old = _stage(tmp_path, ".o.partial-old00000", lock=False)  # left by an older version
    os.utime(old, (1e9, 1e9))
    user = _stage(tmp_path, ".o.partial-user0000", files_in=("thesis.tex",))
    other = _stage(tmp_path, ".other.partial-dead0000")  # another --out's
    fd = os.open(live / files.LOCK_FILE, os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX)  # a concurrent run still writing there
    try:
        assert _main("power=4,8", *TINY, "--out", str(out)) == 0
    finally:
        os.close(fd)
    left = set(_partials(tmp_path))
    assert dead.name not in left and old.name not in left
    assert {live.name, young.name, user.name, other.name} <= left
    assert not any(n.startswith(".o.partial-") and n not in {live.name, young.name, user.name}
                   for n in left)


# --- OS errors while writing ------------------------------------------------------------


def test_permission_denied_while_writing_names_the_file(tmp_path, stand_ins, capsys,
                                                       monkeypatch):
    out = tmp_path / "o"

    def refuse(self, path, *args, **kwargs):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))

    monkeypatch.setattr(pd.DataFrame, "to_csv", refuse)
    assert _main("power=4,8", *TINY, "--out", str(out)) == 2
    err = _one_line(capsys.readouterr().err, "Permission denied", str(out / "results.csv"))
    assert ".partial-" not in err
    assert list(tmp_path.iterdir()) == []


def test_disk_full_while_committing_leaves_the_previous_outputs(tmp_path, stand_ins, capsys,
                                                               monkeypatch):
    out = tmp_path / "o"
    assert _main("power=4,8", *TINY, "--out", str(out)) == 0
    before = _snapshot(out)
    real = outputs._write_marker

    def full(path, names):
        if path.name.endswith(".next"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        real(path, names)

    monkeypatch.setattr(outputs, "_write_marker", full)
    capsys.readouterr()
    assert _main("power=4,12", *TINY, "--out", str(out)) == 2
    _one_line(capsys.readouterr().err, "No space left on device", str(out / files.MARKER))
    assert _snapshot(out) == before and _partials(tmp_path) == []


def test_names_longer_than_the_file_system_allows(tmp_path, stand_ins, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    long = "a" * 300
    cases = [
        (["--out", str(tmp_path / long)], "longer than the file system allows"),
        (["--out", str(tmp_path / ("b" * 250))], "at most 237"),  # no room for the staging suffix
        (["--out", str(tmp_path / long / "sub")], "longer than the file system allows"),
        (["--sweep", long], "File name too long"),
        (["--sweep", str(tmp_path / long)], "File name too long"),
    ]
    for argv, needle in cases:
        assert _main(*TINY, *argv) == 2, argv
        err = _one_line(capsys.readouterr().err, needle)
        assert len(err) < 300, err  # the name is cut in the message
    assert list(tmp_path.iterdir()) == []


def test_an_ap_table_name_too_long_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert _main("power=4,8", *TINY, "ap_table=" + "t" * 300, "--out", str(tmp_path / "o")) == 2
    err = _one_line(capsys.readouterr().err, "File name too long")
    assert len(err) < 300
    assert list(tmp_path.iterdir()) == []


# --- odd sweep files --------------------------------------------------------------------


@pytest.mark.parametrize(("content", "needle"), [
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "not UTF-8 text (byte 0x89 on line 1, offset 0)"),
    (b"[[schemes]]\npower = [4, 8]\n# caf\xe9\n", "not UTF-8 text (byte 0xe9 on line 3, offset 32)"),
    (b"#" * (2 << 20), "larger than"),
    (b"\x00\x00\x00", "not valid TOML"),
])
def test_a_sweep_file_that_is_not_utf8_toml_is_one_line(tmp_path, stand_ins, capsys, content,
                                                        needle):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(content)
    assert _main("--sweep", str(bad), "--out", str(tmp_path / "o")) == 2
    _one_line(capsys.readouterr().err, f"--sweep={bad}", needle)
    assert sorted(os.listdir(tmp_path)) == ["bad.toml"]


def test_a_directory_or_fifo_as_sweep_is_no_such_sweep(tmp_path, stand_ins, capsys):
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)  # reading it would block forever
    for path in (tmp_path, fifo):
        assert _main("--sweep", str(path), "--out", str(tmp_path / "o")) == 2
        _one_line(capsys.readouterr().err, "no such sweep")


# --- signals, killed runs, resource limits (child processes, real pipeline) -------------

#: --no-cache: the child compiles for real (a warm cache would let it finish before a signal
#: sent seconds in, and a cache entry written past RLIMIT_FSIZE would print a warning).
CHILD_ARGS = ["power=4,8", *TINY, "--no-cache"]
#: For the checks of the writing stage: the least work that still writes every file.
WRITE_ARGS = ["power=4,8", "n_cavs=1", "geometries=10", "coverage_samples=32", "bootstrap=10"]


@pytest.fixture(scope="module")
def jax_cache(tmp_path_factory):
    """A persistent compilation cache shared by the children that only need to get to the
    writing stage (the second and later ones skip XLA compilation)."""
    d = tmp_path_factory.mktemp("jax_cache")
    return {"JAX_COMPILATION_CACHE_DIR": str(d), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
            "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}

# The child runs ``python -m scjax.sweep`` through runpy, with a hook that sends the signal
# at a chosen moment: while JAX is being imported, when the first XLA compilation starts
# (the moment ``python -m scjax.sweep`` used to segfault), some seconds into the work,
# or right after the first file is written into the staging folder.
_CHILD = textwrap.dedent("""
    import os, runpy, signal, sys, threading
    # SIGINT as a terminal's foreground job starts with it, whatever the test run inherited
    # (one started in the background by a script inherits SIGINT ignored, which the command
    # keeps ignored, as it should); T_SIGINT=ignored: as nohup starts it
    signal.signal(signal.SIGINT, signal.SIG_IGN if os.environ.get("T_SIGINT") == "ignored"
                  else signal.default_int_handler)
    # SIGHUP as a terminal's session starts with it (a test run under nohup inherits it
    # ignored, which the command keeps ignored, as it should)
    signal.signal(signal.SIGHUP, signal.SIG_DFL)
    sig = getattr(signal, os.environ["T_SIGNAL"])
    when = os.environ["T_WHEN"]
    delay = float(os.environ.get("T_DELAY", "0"))

    def fire():
        if delay:
            threading.Timer(delay, os.kill, (os.getpid(), sig)).start()
        else:
            os.kill(os.getpid(), sig)

    if when == "import":
        class Hook:
            def find_spec(self, name, path=None, target=None):
                if name == "jaxlib.xla_client":
                    sys.meta_path.remove(self)
                    fire()
                return None
        sys.meta_path.insert(0, Hook())
    elif when == "compile":
        import jax.monitoring
        state = {"fired": False}
        def listener(event, duration, **kwargs):
            if not state["fired"] and event.endswith("jaxpr_to_mlir_module_duration"):
                state["fired"] = True
                fire()
        jax.monitoring.register_event_duration_secs_listener(listener)
    elif when == "write":
        from scjax.sweep import writers
        real = writers.write_csv
        def write_csv(path, frame):
            real(path, frame)
            fire()
        writers.write_csv = write_csv
    sys.argv = ["scjax.sweep", *sys.argv[1:]]
    runpy.run_module("scjax.sweep", run_name="__main__", alter_sys=True)
""")


def _child(tmp_path, signame, when, *, delay=0.0, args=CHILD_ARGS, preexec_fn=None,
           timeout=240, env=None):
    env = dict(os.environ, **(env or {}), T_SIGNAL=signame, T_WHEN=when, T_DELAY=str(delay),
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run([sys.executable, "-c", _CHILD, *args, "--out", str(tmp_path / "o")],
                          cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=timeout, preexec_fn=preexec_fn)


def _interrupted(proc, tmp_path, code):
    assert proc.returncode == code, (proc.returncode, proc.stderr[-2000:])
    assert proc.stderr == "python -m scjax.sweep: interrupted; nothing written\n"
    assert proc.stdout == ""
    assert os.listdir(tmp_path) == [], os.listdir(tmp_path)  # no --out, no staging folder


@pytest.mark.parametrize(("signame", "code", "delay"), [
    ("SIGINT", 130, 0.0), ("SIGTERM", 143, 0.0), ("SIGHUP", 129, 0.0),
    ("SIGINT", 130, 3.0), ("SIGTERM", 143, 3.0),
])
def test_a_signal_while_compiling_or_working_exits_cleanly(tmp_path, tmp_path_factory, signame,
                                                          code, delay):
    # An empty cache of its own: from a filled one the kernels' executables load whole, and
    # the first lowering this test waits for would never come.
    cold = {"SCJAX_CACHE_DIR": str(tmp_path_factory.mktemp("cold_cache"))}
    _interrupted(_child(tmp_path, signame, "compile", delay=delay, env=cold), tmp_path, code)


@pytest.mark.parametrize(("signame", "code"), [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_signal_while_writing_exits_cleanly(tmp_path, jax_cache, signame, code):
    _interrupted(_child(tmp_path, signame, "write", args=WRITE_ARGS, env=jax_cache), tmp_path,
                 code)


@pytest.mark.parametrize(("signame", "code"), [("SIGINT", 130)])
def test_a_signal_while_jax_is_imported_exits_cleanly(tmp_path, signame, code):
    _interrupted(_child(tmp_path, signame, "import"), tmp_path, code)


def test_an_ignored_sigint_stays_ignored(tmp_path, jax_cache):
    # nohup, or a job started in the background by a script: the run goes on to the end
    proc = _child(tmp_path, "SIGINT", "write", args=WRITE_ARGS,
                  env=dict(jax_cache, T_SIGINT="ignored"))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (tmp_path / "o" / "results.csv").is_file() and _partials(tmp_path) == []


def test_the_staging_folder_of_a_killed_run_is_removed_by_the_next(tmp_path, jax_cache,
                                                                  stand_ins):
    proc = _child(tmp_path, "SIGKILL", "write", args=WRITE_ARGS, env=jax_cache)
    assert proc.returncode == -signal.SIGKILL
    left = _partials(tmp_path)
    assert len(left) == 1 and not (tmp_path / "o").exists()
    assert (tmp_path / left[0] / "results.csv").is_file()
    assert _main("power=4,8", *TINY, "--out", str(tmp_path / "o")) == 0
    assert _partials(tmp_path) == [] and (tmp_path / "o" / "results.csv").is_file()


def test_a_full_disk_is_one_line_and_writes_nothing(tmp_path):
    # RLIMIT_FSIZE stands in for a full disk: a write past the limit fails with EFBIG
    # (Python ignores SIGXFSZ) exactly where ENOSPC would.
    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))

    proc = _child(tmp_path, "SIGINT", "none", args=[*WRITE_ARGS, "--no-cache"], preexec_fn=limit)
    assert proc.returncode == 2, proc.stderr[-2000:]
    line = proc.stderr.strip().splitlines()
    assert len(line) == 1 and line[0].startswith(ONE_LINE_PREFIX + "cannot write ")
    assert "File too large" in line[0] and str(tmp_path / "o") in line[0]
    assert ".partial-" not in line[0]
    assert proc.stdout == "" and os.listdir(tmp_path) == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_a_read_only_directory_is_refused_before_any_work(tmp_path, stand_ins, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    marked = tmp_path / "marked"
    marked.mkdir()
    (marked / files.MARKER).write_text(files.marker_text(["results.csv"]))
    (marked / "results.csv").write_text("old\n")
    for d in (ro, marked):
        d.chmod(0o555)
    try:
        for out in (ro / "out", marked):
            assert _main(*CHILD_ARGS, "--out", str(out)) == 2
            _one_line(capsys.readouterr().err, f"--out={out}", "Permission denied")
        assert list(ro.iterdir()) == []
        assert (marked / "results.csv").read_text() == "old\n"
    finally:
        for d in (ro, marked):
            d.chmod(0o755)


def test_a_collaborator_range_beyond_the_table_is_refused_before_any_work(tmp_path, capsys):
    # The default table's cells reach 105 m: a collaborator drawn farther has no AP cell.
    out = tmp_path / "o"
    assert _main("power=8", "collaborator_range=200", "--out", str(out)) == 2
    _one_line(capsys.readouterr().err, "collaborator_range=200 (m)", "105 m")
    assert not out.exists()


#: Every radio key at the end of its range that weakens (or strengthens) the links most.
RADIO_CORNERS = {
    "weakest": ("power=0.001", "bandwidth=10000", "noise_psd=-100", "noise_figure=30",
                "antenna_gain=-30", "frame=1000000", "frame_interval=0.01"),
    "strongest": ("power=10000", "bandwidth=0.001", "noise_psd=-200", "noise_figure=0",
                  "antenna_gain=30", "frame=0.000001", "frame_interval=100000"),
}


@pytest.mark.parametrize("corner", sorted(RADIO_CORNERS))
def test_the_corners_of_the_radio_ranges_run(corner, tmp_path):
    """The real kernels at the stacked ends of the documented ranges: exit 0 and every
    scheme's AP finite and within [0, 1] (the weakest corner's spectral SNRs, ~1e-30,
    underflowed the allocation kernels' float32 price iteration before the low-SNR limit
    of kkt)."""
    out = tmp_path / "out"
    assert _main("--sweep", "point", *RADIO_CORNERS[corner], "geometries=40",
                 "--out", str(out)) == 0
    res = pd.read_csv(out / "results.csv")
    assert len(res) == 6 and res.ap50.between(0, 1).all() and res.ap70.between(0, 1).all()


def test_a_file_where_the_checkpoints_go_is_refused_before_any_work(tmp_path, capsys,
                                                                    monkeypatch):
    # Refused before, but after the tasks had started, with the OS's "File exists".
    (tmp_path / ".F.checkpoints").write_text("the user's own")
    ran = []
    monkeypatch.setattr(pipeline.Runner, "run", lambda self, **kw: ran.append(1))
    assert _main(*TINY, "--out", str(tmp_path / "F")) == 2
    _one_line(capsys.readouterr().err, str(tmp_path / ".F.checkpoints"),
              "is not a directory", "--out")
    assert not ran and (tmp_path / ".F.checkpoints").read_text() == "the user's own"
    assert sorted(p.name for p in tmp_path.iterdir()) == [".F.checkpoints"]


def test_an_out_name_the_locale_cannot_read_is_refused_before_any_work(tmp_path):
    # LC_ALL=C without Python's UTF-8 mode: the name's bytes are surrogates, which the
    # Parquet writer refused with a UnicodeEncodeError traceback after all the work.
    env = {k: v for k, v in os.environ.items() if not k.startswith("LC_")}
    env.update(LC_ALL="C", LANG="C", PYTHONUTF8="0", JAX_PLATFORMS="cpu",
               PYTHONPATH=str(ROOT), HOME=str(tmp_path / "home"))
    env.pop("PYTHONIOENCODING", None)
    out = tmp_path / "r\u00e9s2"
    res = subprocess.run([sys.executable, "-X", "utf8=0", "-m", "scjax.sweep", *TINY,
                          "power=4,8", "--quiet", "--out", os.fsencode(out)], env=env,
                         capture_output=True, timeout=300)
    err = res.stderr.decode("ascii", "backslashreplace")
    assert res.returncode == 2, err
    _one_line(err, "--out=", "r\\xc3\\xa9s2", "LC_ALL=C.UTF-8")
    assert not any("s2" in p.name for p in tmp_path.iterdir())
