"""The real sweep on other executors and across a crash: the output files are byte-identical
to a serial, uninterrupted run.

* serial == threads (the command line's default) == a local dask cluster of 2 worker
  processes (127.0.0.1), every product;
* a run killed with SIGKILL part-way, then resumed from its checkpoints;
* a worker killed with SIGKILL mid-sweep (dask reruns its tasks).

Worker processes are checked gone by process id at the end of each dask test.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from scjax.sweep import checkpoint, cli, config, outputs, pipeline, products
from scjax.sweep import scenes as scenes_module
from scjax.sweep.checkpoint import Checkpoints
from scjax.sweep.executor import DaskExecutor, SerialExecutor

#: The scheme comparison at two powers in 32 tasks (8 chunks per scene stream). A sweep of
#: one product keeps the tests short: each new process compiles the kernels it runs.
SMALL = ["power=4,8", "geometries=160", "chunk=10", "coverage_samples=64", "bootstrap=50"]
#: The same in 8 tasks: what the dask workers run.
POINT = ["power=4,8", "geometries=40", "chunk=10", "coverage_samples=64", "bootstrap=50"]

def sweep(out: Path, executor=None, checkpoints=None, tick=None, overrides=SMALL) -> Path:
    """What ``python -m scjax.sweep OVERRIDES --out out`` does, on the given executor."""
    plan = config.resolve(None, overrides, str(out))
    runner = pipeline.Runner(plan, tick=tick, executor=executor, checkpoints=checkpoints)
    results = runner.run()
    with outputs.staged_directory(plan.out) as stage:
        outputs.render(plan, results, stage)
    return out


def files(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())}


def cli_sweep(out: Path, *args: str) -> Path:
    assert cli.main([*args, "--out", str(out), "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict[str, bytes]:
    return files(cli_sweep(tmp_path_factory.mktemp("serial") / "out", *SMALL,
                           "--executor", "serial"))


@pytest.fixture(scope="module")
def point_reference(tmp_path_factory) -> dict[str, bytes]:
    return files(cli_sweep(tmp_path_factory.mktemp("serial") / "out", *POINT,
                           "--executor", "serial"))


@pytest.mark.parametrize("args", [(), ("--threads", "3")])
def test_threads_write_the_serial_bytes(reference, tmp_path, args):
    out = cli_sweep(tmp_path / "o", *SMALL, *args)  # the default executor: threads
    assert files(out) == reference


def test_threads_write_the_serial_bytes_when_the_bootstrap_goes_by_tiles(tmp_path):
    """Above one tile (stats.TILE_GEOMETRIES) a comparison's bootstrap runs tile by tile as
    its chunks arrive; on threads they arrive out of order, and the bytes stay serial's."""
    from scjax.sweep import stats

    big = ["--sweep", "point", f"geometries={3 * stats.TILE_GEOMETRIES}", "chunk=3000",
           "coverage_samples=32", "bootstrap=20"]
    serial = files(cli_sweep(tmp_path / "serial", *big, "--executor", "serial"))
    assert files(cli_sweep(tmp_path / "threads", *big, "--threads", "3")) == serial


def test_one_task_per_setting_scene_size_and_chunk():
    plan = config.resolve(None, SMALL, "unused")
    keys = pipeline.Runner(plan).tasks()
    assert len(keys) == pipeline.Runner(plan).total_chunks() == 2 * 2 * 8
    assert len(set(keys)) == len(keys)
    assert {(k.n_cavs, k.chunk_index, k.size, k.n_valid) for k in keys} == {
        (n, i, 10, 10) for n in (3, 4) for i in range(8)}


def _running(pid: int) -> bool:
    """The process exists and is not a zombie (psutil comes with dask.distributed)."""
    import psutil

    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def _gone(pids: set[int], timeout_s: float = 30.0) -> set[int]:
    deadline = time.monotonic() + timeout_s
    alive = set(pids)
    while alive and time.monotonic() < deadline:
        alive = {p for p in alive if _running(p)}
        time.sleep(0.2)
    return alive


def test_two_dask_workers_write_the_same_bytes_and_survive_a_killed_worker(point_reference,
                                                                          tmp_path):
    pytest.importorskip("distributed")
    ex = DaskExecutor(workers=2)
    pids = set(ex.worker_pids().values())
    killed = {}
    try:
        out = sweep(tmp_path / "dask", ex, overrides=POINT)
        assert files(out) == point_reference  # the command's own files, marker included

        def kill_one(_n):  # after the first finished task: SIGKILL a worker holding tasks
            if killed:
                return
            busy = [w for w, ks in ex.client.processing().items() if ks]
            if busy:
                pid = ex.worker_pids()[busy[0]]
                killed.update(pid=pid, tasks=len(ex.client.processing()[busy[0]]))
                os.kill(pid, signal.SIGKILL)

        out = sweep(tmp_path / "killed", ex, tick=kill_one, overrides=POINT)
        assert killed and killed["tasks"] >= 1
        assert files(out) == point_reference
        pids |= set(ex.worker_pids().values())  # the replacement worker
    finally:
        ex.close()
    assert os.getpid() not in pids and not _gone(pids)


def test_command_line_workers_2_writes_the_serial_bytes(point_reference, tmp_path):
    pytest.importorskip("distributed")
    out = cli_sweep(tmp_path / "o", *POINT, "--workers", "2")
    assert files(out) == point_reference
    assert not checkpoint.checkpoint_dir(out).exists()  # a finished run removes them


def test_sigkill_then_resume_writes_the_same_bytes(reference, tmp_path):
    out = tmp_path / "out"
    ckdir = checkpoint.checkpoint_dir(out)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(Path(__file__).resolve().parents[1]), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-m", "scjax.sweep", *SMALL, "--out", str(out),
                             "--quiet"], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None:
            if len(list(ckdir.glob("*.ckpt"))) >= 5:
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
    assert not out.exists()  # killed before writing anything
    done = len(list(ckdir.glob("*.ckpt")))
    res = subprocess.run([sys.executable, "-m", "scjax.sweep", *SMALL, "--out", str(out),
                          "--quiet", "--resume"], env=env, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert f"scjax.sweep: resumed {done} of 32 chunks" in res.stderr.splitlines()
    assert 5 <= done < 32
    assert files(out) == reference
    assert not ckdir.exists()


@pytest.mark.parametrize("earlier, reused", [
    (["seed=1"], 0),  # another seed: other scenes, no chunk is this run's
    (["power=4,12"], 16),  # the power=4 chunks are this run's own; power=12 is stale
])
def test_resume_after_a_changed_setting_reuses_only_identical_chunks(reference, tmp_path,
                                                                     earlier, reused):
    out = tmp_path / "out"
    ckdir = checkpoint.checkpoint_dir(out)
    names = {a.split("=")[0] for a in earlier}
    plan = config.resolve(None, [a for a in SMALL if a.split("=")[0] not in names] + earlier,
                          str(out))
    runner = pipeline.Runner(plan, checkpoints=Checkpoints(ckdir))
    runner.load_tables()
    runner.prefetch(runner.tasks())  # an earlier run, killed before writing its outputs
    lines = []
    sweep(out, SerialExecutor(), Checkpoints(ckdir, resume=True, report=lines.append))
    assert lines == [f"resumed {reused} of 32 chunks"]
    assert files(out) == reference


def test_a_point_is_reduced_as_its_tasks_finish(tmp_path):
    """A scheme comparison takes each task's result into its reduction as it arrives (in
    key order): no task result waits in the runner, and each point is reduced by its
    16th task and lets go of its per-geometry results."""
    plan = config.resolve(None, SMALL, str(tmp_path / "o"))
    runner = pipeline.Runner(plan)
    held, fed = [], []
    runner.tick = lambda _n: (held.append(sum(len(p.pending) for p in runner.live)),
                              fed.append(sorted(p.fed for p in runner.live if not p.done)))
    res = runner.run()
    assert len(held) == 32 and max(held) == 0
    # ticks come as a task finishes, just before it is fed: the first point has taken 15
    # chunks at the 16th tick, and is reduced by the 17th
    assert fed[0] == [0, 0] and fed[15] == [0, 15] and fed[16] == [0] and fed[31] == [15]
    assert len(res.results) == 2 * 6  # five schemes and the oracle
    assert all(p.done and p.reduction is None and not p.pending for p in runner.live)


def test_sigterm_with_local_workers_leaves_no_process_and_resumes(reference, tmp_path):
    """SIGTERM to ``python -m scjax.sweep --workers 2`` mid-sweep: exit 143 with one line, no
    worker process left, the finished chunks kept; ``--resume`` (serial) then writes the
    bytes of an uninterrupted run."""
    pytest.importorskip("distributed")
    import psutil

    out = tmp_path / "out"
    ckdir = checkpoint.checkpoint_dir(out)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(Path(__file__).resolve().parents[1]), os.environ.get("PYTHONPATH", "")]))
    cmd = [sys.executable, "-m", "scjax.sweep", *SMALL, "--out", str(out), "--quiet"]
    proc = subprocess.Popen([*cmd, "--workers", "2"], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    kids: set[int] = set()
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None:
            kids |= {p.pid for p in psutil.Process(proc.pid).children(recursive=True)}
            if len(list(ckdir.glob("*.ckpt"))) >= 3:
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.stderr.read()[-2000:]
        os.kill(proc.pid, signal.SIGTERM)
        err = proc.communicate(timeout=60)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
    assert proc.returncode == 143
    # dask's logging and warnings (the workers' and the nannies') go to a log file, not
    # to the command's stderr, and the signal removes it
    assert err.strip().splitlines() == ["python -m scjax.sweep: interrupted; nothing written"]
    assert len(kids) >= 2 and not _gone(kids)
    import tempfile

    assert not list(Path(tempfile.gettempdir()).glob(f"scjax-dask-{proc.pid}-*.log"))
    done = len(list(ckdir.glob("*.ckpt")))
    assert 3 <= done < 32 and not out.exists()
    res = subprocess.run([*cmd, "--resume"], env=env, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert f"scjax.sweep: resumed {done} of 32 chunks" in res.stderr.splitlines()
    assert files(out) == reference and not ckdir.exists()


def _same_bytes(a, b) -> bool:
    """Equal dicts (keys in the same order) of equal arrays, bit for bit."""
    if isinstance(a, dict):
        return (isinstance(b, dict) and list(a) == list(b)
                and all(_same_bytes(a[k], b[k]) for k in a))
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def test_the_order_a_task_takes_its_steps_in_changes_no_byte(monkeypatch):
    """Tasks take their schemes (and the scene stage its channel and coverage) forwards or
    backwards by their turn, so that two workers compile different kernels at once; each
    result is the same bytes, keys in the same order, either way."""
    plan = config.resolve("default", SMALL, "unused")
    tasks = pipeline.Runner(plan).tasks()
    assert {pipeline.task_turn(k.n_cavs, k.chunk_index) % 2 for k in tasks} == {0, 1}
    keys = [next(k for k in tasks if k.product == name) for name in ("schemes", "min_bandwidth")]

    def results(turn):
        for module in (scenes_module, products.schemes, products.min_bandwidth):
            monkeypatch.setattr(module, "task_turn", lambda n_cavs, chunk_index: turn)
        scenes = [pipeline.compute_scene_chunk(k.settings.view(*pipeline.SCENE_STAGES),
                                               k.n_cavs, k.chunk_index, k.size) for k in keys]
        return scenes, [pipeline.Runner(plan).chunk_task(k).to_tree() for k in keys]

    (scenes_a, a), (scenes_b, b) = results(0), results(1)
    assert all(_same_bytes(x, y) for x, y in zip(a, b, strict=True))
    assert len(a[0]["links"]) == 6  # five schemes and the oracle
    assert sum(len(v) for v in a[1]["need_hz"].values()) == 8  # four x two readings
    for x, y in zip(scenes_a, scenes_b, strict=True):
        assert all(_same_bytes(getattr(x, f), getattr(y, f))
                   for f in ("distance_m", "present", "gain_linear", "score_m2", "score_norm"))


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(Path(__file__).resolve().parents[1]), os.environ.get("PYTHONPATH", "")]))


def _stop(procs) -> None:
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait(30)


def test_a_sweep_whose_last_worker_died_fails_after_the_worker_timeout(tmp_path):
    """A real ``dask scheduler`` and one ``dask worker`` (no nanny: nobody restarts it),
    the worker SIGKILLed mid-sweep: exit 1 with one line after --worker-timeout, not a
    wait forever."""
    pytest.importorskip("distributed")
    env, procs = _env(), []
    sched_file = tmp_path / "scheduler.json"
    try:
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
             "--port", "0", "--dashboard-address", "127.0.0.1:0", "--scheduler-file",
             str(sched_file)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        import json

        address = json.loads(sched_file.read_text())["address"]
        worker = subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
             "--no-nanny", "--no-dashboard", "--host", "127.0.0.1"], env=env,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        procs.append(worker)
        out = tmp_path / "out"
        ckdir = checkpoint.checkpoint_dir(out)
        sweep_proc = subprocess.Popen(
            [sys.executable, "-m", "scjax.sweep", *SMALL, "--out", str(out), "--quiet",
             "--scheduler", address, "--worker-timeout", "4"], env=env,
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        procs.append(sweep_proc)
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and sweep_proc.poll() is None:
            if len(list(ckdir.glob("*.ckpt"))) >= 2:
                break
            time.sleep(0.05)
        assert sweep_proc.poll() is None, sweep_proc.stderr.read()[-2000:]
        os.kill(worker.pid, signal.SIGKILL)
        killed_at = time.monotonic()
        err = sweep_proc.communicate(timeout=120)[1]
        waited = time.monotonic() - killed_at
    finally:
        _stop(procs)
    assert sweep_proc.returncode == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "no worker connected to scheduler" in lines[0], err
    assert "--worker-timeout" in lines[0] and "tasks not finished" in lines[0]
    assert 4 <= waited < 60 and not out.exists()


@pytest.mark.parametrize("how", ["garbage", "nothing_listening", "not_dask"])
def test_a_scheduler_that_is_not_one_is_one_line_exit_2_in_bounded_time(tmp_path, how):
    pytest.importorskip("distributed")
    import socket

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    port = server.getsockname()[1]
    if how == "not_dask":
        server.listen(4)  # accepts (the kernel's backlog), never speaks dask
    address = {"garbage": "garbage", "nothing_listening": f"tcp://127.0.0.1:{port}",
               "not_dask": f"tcp://127.0.0.1:{port}"}[how]
    try:
        t0 = time.monotonic()
        res = subprocess.run([sys.executable, "-m", "scjax.sweep", *POINT, "--quiet", "--out",
                              str(tmp_path / "o"), "--scheduler", address], env=_env(),
                             capture_output=True, text=True, timeout=120)
        took = time.monotonic() - t0
    finally:
        server.close()
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        f"python -m scjax.sweep: error: --scheduler={address}: "), res.stderr
    assert took < 60 and not (tmp_path / "o").exists()


def test_workers_beyond_the_machine_are_refused_before_any_process_starts(tmp_path):
    pytest.importorskip("distributed")
    from scjax.sweep import executor

    res = subprocess.run([sys.executable, "-m", "scjax.sweep", *POINT, "--quiet", "--out",
                          str(tmp_path / "o"), "--workers", "1000"], env=_env(),
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    bound = executor.max_local_workers()
    assert res.stderr.strip().splitlines() == [
        f"python -m scjax.sweep: error: --workers=1000: at most {bound} on this machine (one "
        f"per CPU, 1 GiB of available memory each)"]
    helped = subprocess.run([sys.executable, "-m", "scjax.sweep", "--help"], env=_env(),
                            capture_output=True, text=True, timeout=120).stdout
    assert "--worker-timeout" in helped and "per 1 GiB of available memory" in " ".join(
        helped.split())
