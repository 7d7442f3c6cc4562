"""Executors and checkpoints on toy task functions (pure functions of their keys).

The dask tests start a local cluster of 2 worker processes on 127.0.0.1 and stop it; each
checks by process id that no worker (nor its nanny) outlives the test.
"""

from __future__ import annotations

import os
import pickle
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scjax.errors import InputError, ScjaxError
from scjax.sweep import checkpoint, executor
from scjax.sweep.checkpoint import Checkpoints, run_tasks

KEYS = [(n, c) for n in (3, 4) for c in range(10)]


def _toy(key):
    """A result of every type a checkpoint holds, drawn from the key alone."""
    n, c = key
    rng = np.random.default_rng([n, c])
    x = rng.standard_normal(17).astype(np.float32)
    return {"x": x, "sum": float(x.astype(np.float64).sum()), "count": int(n * c),
            "max": x.max(), "pair": (n, [c, None, "s"])}


def _slow_toy(key):
    time.sleep(0.25)
    return _toy(key)


def _same(a, b) -> bool:
    """Equal in value, type and bits (arrays: dtype, shape and bytes)."""
    if isinstance(a, np.ndarray | np.generic):
        return (type(a) is type(b) and a.dtype == b.dtype and np.shape(a) == np.shape(b)
                and np.asarray(a).tobytes() == np.asarray(b).tobytes())
    if isinstance(a, dict):
        return type(b) is dict and list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return type(a) is type(b) and len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, float):
        return type(b) is float and np.float64(a).tobytes() == np.float64(b).tobytes()
    return type(a) is type(b) and a == b


def _serial(fn=_toy, keys=KEYS):
    return dict(executor.SerialExecutor().map(fn, keys))


# --- dask -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def pickle_here():
    """Workers unpickle this module's task functions by value (tests/ is not importable)."""
    cloudpickle = pytest.importorskip("cloudpickle")
    mod = sys.modules[__name__]
    cloudpickle.register_pickle_by_value(mod)
    yield
    cloudpickle.unregister_pickle_by_value(mod)


def _pids(ex: executor.DaskExecutor) -> set[int]:
    """The worker processes (a local cluster's nannies live in this process)."""
    pids = set(ex.worker_pids().values())
    assert os.getpid() not in pids
    return pids


def _running(pid: int) -> bool:
    """The process exists and is not a zombie (psutil comes with dask.distributed)."""
    import psutil

    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def _assert_gone(pids: set[int], timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    alive = pids
    while alive and time.monotonic() < deadline:
        alive = {p for p in alive if _running(p)}
        time.sleep(0.2)
    assert not alive, f"worker processes still running: {sorted(alive)}"


def _local2():
    pytest.importorskip("distributed")
    ex = executor.DaskExecutor(workers=2)
    seen = _pids(ex)
    yield ex, seen
    seen |= _pids(ex)
    ex.close()
    _assert_gone(seen)


#: One cluster shared by the tests that leave it as they found it ...
local2 = pytest.fixture(scope="module")(_local2)
#: ... and one of its own for the test that kills a worker.
fresh_local2 = pytest.fixture(_local2)


def test_dask_local_cluster_equals_serial(pickle_here, local2):
    ex, _ = local2
    addrs = ex.client.scheduler_info()["workers"]
    assert len(addrs) == 2 and all(a.startswith("tcp://127.0.0.1:") for a in addrs)
    assert ex.client.scheduler.address.startswith("tcp://127.0.0.1:")
    serial = _serial()
    ordered = list(ex.map(_toy, KEYS))
    assert [k for k, _ in ordered] == KEYS
    assert all(_same(serial[k], r) for k, r in ordered)
    seen = []
    unordered = dict(ex.map(_toy, KEYS, ordered=False, progress=seen.append))
    assert sorted(seen) == sorted(KEYS) and sorted(unordered) == sorted(KEYS)
    assert all(_same(serial[k], unordered[k]) for k in KEYS)
    assert len(set(ex.worker_pids().values()) - {os.getpid()}) == 2  # separate processes


def test_dask_connects_to_a_running_scheduler(pickle_here, local2):
    ex, _ = local2
    address = ex.cluster.scheduler_address
    with executor.DaskExecutor(scheduler=address) as remote:
        assert remote.cluster is None and "scheduler " + address in remote.describe()
        out = dict(remote.map(_toy, KEYS, ordered=False))
    serial = _serial()
    assert all(_same(serial[k], out[k]) for k in KEYS)
    assert len(ex.client.scheduler_info()["workers"]) == 2  # closing a client leaves the cluster


def test_unreachable_scheduler_is_one_line():
    pytest.importorskip("distributed")
    with pytest.raises(InputError, match=r"^--scheduler=tcp://127.0.0.1:9: cannot connect"):
        executor.DaskExecutor(scheduler="tcp://127.0.0.1:9", connect_timeout_s=2)


def test_dask_task_error_is_raised_on_the_client(pickle_here, local2):
    ex, _ = local2

    with pytest.raises(ZeroDivisionError):
        list(ex.map(lambda k: 1 / 0 if k == KEYS[3] else k, KEYS))


def test_worker_killed_mid_run_changes_no_result(pickle_here, fresh_local2):
    ex, seen = fresh_local2
    killed = {}

    def kill_one(_key):
        if killed:
            return
        busy = {w: ks for w, ks in ex.client.processing().items() if ks}
        if not busy:  # between two tasks: try at the next finished one
            return
        victim = next(iter(busy))
        pid = ex.worker_pids()[victim]
        killed.update(worker=victim, pid=pid, tasks=len(busy[victim]))
        os.kill(pid, signal.SIGKILL)

    out = dict(ex.map(_slow_toy, KEYS, ordered=False, progress=kill_one))
    assert killed and killed["tasks"] >= 1  # the victim held work: dask had to rerun it
    assert not _running(killed["pid"])
    serial = _serial()
    assert sorted(out) == sorted(KEYS) and all(_same(serial[k], out[k]) for k in KEYS)
    seen |= _pids(ex)  # the nanny's replacement worker is checked at teardown too


def _suicide(key):
    if key == KEYS[0]:
        os.kill(os.getpid(), signal.SIGKILL)
    return _toy(key)


def test_a_task_that_kills_its_workers_is_one_scjax_error(pickle_here):
    dask = pytest.importorskip("dask")
    pytest.importorskip("distributed")
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        ex = executor.DaskExecutor(workers=1)
    pids = _pids(ex)
    try:
        with pytest.raises(ScjaxError, match=r"^dask: task \d+ of 20 could not finish \(KilledWorker: every worker") as e:
            list(ex.map(_suicide, KEYS))
        pids |= _pids(ex)
    finally:
        ex.close()
    _assert_gone(pids)
    # dask's logging went to a file, kept and named in the message, not to stderr
    log = Path(str(e.value).rsplit("the workers' log: ", 1)[1].rstrip(")"))
    try:
        assert "died" in log.read_text()
    finally:
        log.unlink()


def test_checkpoints_with_dask_equal_serial(pickle_here, local2, tmp_path):
    ex, _ = local2
    ck = Checkpoints(tmp_path / "ck", {"a": 1})
    out = dict(run_tasks(_toy, KEYS, executor=ex, checkpoints=ck))
    assert len(list((tmp_path / "ck").glob("*.ckpt"))) == len(KEYS)
    again = dict(run_tasks(_toy, KEYS, checkpoints=Checkpoints(tmp_path / "ck", {"a": 1},
                                                              resume=True, report=lambda s: None)))
    serial = _serial()
    assert all(_same(serial[k], out[k]) and _same(serial[k], again[k]) for k in KEYS)


def test_missing_dask_is_one_line_with_the_install_command(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    for make in (lambda: executor.DaskExecutor(workers=2),
                 lambda: executor.make_executor("dask"),
                 lambda: executor.make_executor(workers=2)):
        with pytest.raises(InputError) as info:
            make()
        msg = str(info.value)
        assert "\n" not in msg and "pip install 'scjax[distributed]'" in msg


@pytest.mark.parametrize("kwargs, needle", [
    (dict(executor="processes"), "--executor=processes"),
    (dict(executor="serial", workers=2), "--workers=2"),
    (dict(executor="threads", workers=2), "--workers=2"),
    (dict(executor="serial", threads=2), "--threads=2"),
    (dict(executor="threads", threads=0), "--threads=0"),
    (dict(executor="threads", threads=True), "--threads=True"),
    (dict(executor="serial", scheduler="tcp://127.0.0.1:1"), "--scheduler=tcp://127.0.0.1:1"),
])
def test_make_executor_rejects_bad_flags(kwargs, needle):
    with pytest.raises(InputError, match=needle):
        executor.make_executor(**kwargs)


@pytest.mark.parametrize("kwargs, needle", [
    (dict(executor="dask", workers=0), "--workers=0"),
    (dict(scheduler="tcp://127.0.0.1:1", workers=2), "--workers=2"),
    (dict(scheduler=" "), "--scheduler="),
])
def test_make_executor_rejects_bad_dask_flags(kwargs, needle):
    pytest.importorskip("distributed")
    with pytest.raises(InputError, match=needle):
        executor.make_executor(**kwargs)


def test_make_executor_default_is_threads():
    with executor.make_executor() as ex:
        assert isinstance(ex, executor.ThreadExecutor)
        assert ex.threads == executor.default_threads() >= 1
    with executor.make_executor("threads", threads=3) as ex:
        assert ex.threads == 3
    assert isinstance(executor.make_executor("serial"), executor.SerialExecutor)


# --- threads ----------------------------------------------------------------------------


def _jittery_toy(key):
    """The toy result after a sleep that depends on the key, so threads finish out of order."""
    time.sleep(0.002 * ((key[1] * 7) % 5))
    return _toy(key)


@pytest.mark.parametrize("ordered", [True, False])
def test_threads_equal_serial(ordered):
    serial = _serial()
    seen = []
    with executor.ThreadExecutor(3) as ex:
        out = list(ex.map(_jittery_toy, KEYS, ordered=ordered, progress=seen.append))
    keys = [k for k, _ in out]
    assert sorted(keys) == sorted(KEYS) and len(keys) == len(KEYS)
    assert seen == keys  # progress once per task, just before its pair
    if ordered:
        assert keys == KEYS
    assert all(_same(serial[k], r) for k, r in out)


def test_threads_run_tasks_at_once():
    with executor.ThreadExecutor(2) as ex:
        t0 = time.perf_counter()
        list(ex.map(_slow_toy, KEYS[:4]))
        elapsed = time.perf_counter() - t0
    assert elapsed < 0.9  # 4 tasks of 0.25 s on 2 threads: 0.5 s (serial: 1.0 s)


def test_threads_raise_a_task_error_and_start_nothing_more():
    started = []

    def fn(key):
        started.append(key)
        if key == KEYS[2]:
            raise ValueError("task 2 failed")
        time.sleep(0.01)
        return _toy(key)

    with executor.ThreadExecutor(2) as ex:
        with pytest.raises(ValueError, match="task 2 failed"):
            list(ex.map(fn, KEYS))
    assert len(started) <= 2 + 2 * 2  # the running ones and the window, never all 20
    assert KEYS[-1] not in started


def test_threads_abandoned_generator_stops_cleanly():
    started = []

    def fn(key):
        started.append(key)
        return _toy(key)

    with executor.ThreadExecutor(2) as ex:
        it = ex.map(fn, KEYS)
        next(it)
        it.close()
        n = len(started)
        time.sleep(0.05)
        assert len(started) == n < len(KEYS)


def test_threads_generator_closed_after_the_pool_returns():
    """A caller that fails while tasks are queued leaves the executor's ``with`` before the
    generator is closed (as an error in the sweep's reduction does): closing it then
    returns at once instead of waiting for queued tasks the shut-down pool never runs."""
    ex = executor.ThreadExecutor(1)
    it = ex.map(_slow_toy, KEYS)
    next(it)  # one task running, the window's others queued

    def leave():
        ex.close()
        it.close()

    closer = threading.Thread(target=leave, daemon=True)
    closer.start()
    closer.join(10)
    assert not closer.is_alive(), "closing the generator waited for cancelled tasks"


# --- checkpoints ------------------------------------------------------------------------


def test_checkpoint_round_trip_is_bit_exact(tmp_path):
    ck = Checkpoints(tmp_path / "ck", {"seed": 0})
    value = {"f": [0.1, -0.0, float("nan"), float("inf"), 1e-310], "i": 2**70, "b": True,
             "n": None, "s": "é", "t": (1, (2.5,)), "a": np.arange(6, dtype=np.float32).reshape(2, 3),
             "e": np.zeros((0, 4), bool), "sc": np.float32(0.3), "i8": np.int64(-5)}
    ck.save(("k", 1), value)
    ok, back = ck.load(("k", 1))
    assert ok and _same(value, back)
    ok, _ = ck.load(("k", 2))
    assert not ok
    with pytest.raises(TypeError):
        ck.save(("k", 3), {"x": object()})
    with pytest.raises(TypeError):
        ck.save(("k", 3), {1: 2})


def test_resume_reuses_finished_tasks_and_reports(tmp_path):
    d = tmp_path / "ck"
    calls = []

    def fn(key):
        calls.append(key)
        return _toy(key)

    first = run_tasks(fn, KEYS, checkpoints=Checkpoints(d, {"seed": 0}))
    for _ in range(7):  # a run killed after 7 tasks
        next(first)
    first.close()
    assert len(list(d.glob("*.ckpt"))) == 7
    calls.clear()
    lines = []
    ck = Checkpoints(d, {"seed": 0}, resume=True, report=lines.append)
    seen = []
    out = list(run_tasks(fn, KEYS, checkpoints=ck, ordered=True, progress=seen.append))
    assert lines == [f"resumed 7 of {len(KEYS)} chunks"]
    assert calls == KEYS[7:] and seen == KEYS and [k for k, _ in out] == KEYS
    serial = _serial()
    assert all(_same(serial[k], r) for k, r in out)
    ck.clear()
    assert not d.exists()


def test_changed_configuration_never_reuses(tmp_path):
    d = tmp_path / "ck"
    list(run_tasks(_toy, KEYS, checkpoints=Checkpoints(d, {"seed": 0, "power_w": 0.008})))
    lines = []
    calls = []

    def fn(key):
        calls.append(key)
        return _toy(key)

    ck = Checkpoints(d, {"seed": 0, "power_w": 0.004}, resume=True, report=lines.append)
    list(run_tasks(fn, KEYS, checkpoints=ck))
    assert lines == [f"resumed 0 of {len(KEYS)} chunks"] and calls == KEYS
    assert config_differs({"a": [1, 2]}, {"a": (1, 2, 3)})
    assert not config_differs({"a": 1, "b": 2.0}, {"b": 2.0, "a": 1})  # order-free


def config_differs(a, b) -> bool:
    return checkpoint.config_digest(a) != checkpoint.config_digest(b)


def test_a_file_not_holding_its_key_is_recomputed(tmp_path):
    d = tmp_path / "ck"
    ck = Checkpoints(d, {"seed": 0})
    ck.save(KEYS[0], _toy(KEYS[0]))
    ck.save(KEYS[1], _toy(KEYS[1]))
    os.replace(ck.path(KEYS[1]), ck.path(KEYS[2]))  # a file under another key's name
    ck.path(KEYS[3]).write_bytes(ck.path(KEYS[0]).read_bytes()[:100])  # torn (never by save)
    (d / ".x.tmp").write_bytes(b"partial")  # a temporary file of a killed save
    ck = Checkpoints(d, {"seed": 0}, resume=True, report=lambda s: None)
    assert ck.load(KEYS[0])[0]
    assert not ck.load(KEYS[1])[0] and not ck.load(KEYS[2])[0] and not ck.load(KEYS[3])[0]


def test_a_fresh_run_removes_what_a_killed_run_left(tmp_path):
    d = tmp_path / "ck"
    ck = Checkpoints(d, {"seed": 0})
    ck.save(KEYS[0], _toy(KEYS[0]))
    Checkpoints(d, {"seed": 0})  # no resume: starts afresh
    assert not d.exists()


def test_clearing_removes_only_checkpoint_files(tmp_path):
    d = tmp_path / "ck"
    ck = Checkpoints(d, {"seed": 0})
    ck.save(KEYS[0], _toy(KEYS[0]))
    (d / "notes.txt").write_text("the user's")
    ck.clear()
    assert sorted(p.name for p in d.iterdir()) == ["notes.txt"]


def test_checkpoint_dir_is_beside_out(tmp_path):
    assert checkpoint.checkpoint_dir(tmp_path / "runs" / "a") == tmp_path / "runs" / ".a.checkpoints"


@pytest.mark.parametrize("damage", ["zeros", "short"])
def test_a_checkpoint_a_crash_left_damaged_is_recomputed(tmp_path, damage):
    # Checkpoints are not fsynced: after a machine's crash a renamed file may hold zeros
    # where its data was, or less than all of it. The file's sha256 rejects it, and the
    # task runs again.
    d = tmp_path / "ck"
    ck = Checkpoints(d, {"seed": 0})
    value = {"a": np.arange(4096, dtype=np.float64), "b": [1.5, 2]}
    ck.save(KEYS[0], value)
    path = ck.path(KEYS[0])
    raw = bytearray(path.read_bytes())
    start = raw.index(np.arange(4096, dtype=np.float64)[1000:1008].tobytes())
    if damage == "zeros":
        raw[start : start + 4096] = bytes(4096)  # same length, a block of the array zeroed
    else:
        raw = raw[: start + 100]
    path.write_bytes(bytes(raw))
    assert Checkpoints(d, {"seed": 0}, resume=True, report=lambda s: None).load(KEYS[0]) == (
        False, None)


_VALUE = {"x": np.arange(50, dtype=np.float32) / 3, "n": 3, "f": 0.1,
          "t": (1, "s", None, [np.float64(2.5), True])}


def _same(a, b) -> bool:
    return pickle.dumps(a) == pickle.dumps(b)


def test_a_flipped_bit_anywhere_in_a_checkpoint_is_a_miss_never_an_error(tmp_path):
    # Without the digest, bits of the zip's central directory raised zipfile's
    # NotImplementedError ("compression method", "zip file version") or RuntimeError
    # ("encrypted") out of load: a traceback instead of the task run again.
    d = tmp_path / "ck"
    Checkpoints(d, {"seed": 0}).save(KEYS[0], _VALUE)
    ck = Checkpoints(d, {"seed": 0}, resume=True, report=lambda s: None)
    path = ck.path(KEYS[0])
    original = path.read_bytes()
    assert _same(ck.load(KEYS[0]), (True, _VALUE))
    wrong = []
    for offset in range(len(original)):
        for bit in (0, 4, 7):
            data = bytearray(original)
            data[offset] ^= 1 << bit
            path.write_bytes(bytes(data))
            try:
                if ck.load(KEYS[0]) != (False, None):
                    wrong.append((offset, bit))
            except Exception as exc:  # noqa: BLE001
                wrong.append((offset, bit, repr(exc)))
    assert wrong == []


@settings(max_examples=40, deadline=None)
@given(where=st.floats(0.0, 1.0, exclude_max=True), value=st.integers(0, 255),
       cut=st.booleans())
def test_any_byte_of_a_checkpoint_changed_is_the_value_or_a_miss(tmp_path_factory, where,
                                                                   value, cut):
    d = tmp_path_factory.mktemp("ck")
    Checkpoints(d, {"seed": 0}).save(KEYS[0], _VALUE)
    ck = Checkpoints(d, {"seed": 0}, resume=True, report=lambda s: None)
    data = bytearray(ck.path(KEYS[0]).read_bytes())
    at = int(where * len(data))
    changed = data[:at] if cut else data[:at] + bytes([value]) + data[at + 1:]
    ck.path(KEYS[0]).write_bytes(bytes(changed))
    ok, result = ck.load(KEYS[0])
    assert (ok and _same(result, _VALUE)) or (not ok and result is None)
    if bytes(changed) != bytes(data):
        assert not ok
