"""Executors: map a pure task function over task keys, on this process or on a dask cluster.

A sweep is split into tasks, each a pure function of its key (``fn(key) -> result``: the
scenes of a chunk are drawn from a PRNG key folded from the seed, the scene size and the
chunk index, and nothing else). An executor runs them and yields ``(key, result)`` pairs,
either in the order of the keys or as they finish; the caller reduces them. Because every
task is pure, where and in which order the tasks ran cannot change a result: the serial
executor and a dask cluster give the same bytes on machines of one CPU type (XLA may pick
other instructions, hence other rounding, on another CPU).

* :class:`SerialExecutor`: the tasks one after the other in this process.
* :class:`ThreadExecutor` (the command line's default): the tasks on a pool of threads in
  this process, one per CPU. A task's time is spent in compiled XLA programs and NumPy
  array operations, which release Python's lock, so the threads keep every core busy;
  the compiled kernels, AP tables and scene chunks are shared, and a kernel two threads
  ask for at once is compiled once.
* :class:`DaskExecutor`: ``dask.distributed``. ``scheduler=ADDRESS`` connects to a running
  scheduler (``dask scheduler`` and ``dask worker ADDRESS`` on other machines, or a
  cluster manager such as dask-jobqueue or dask-kubernetes); ``workers=N`` starts a local
  cluster of ``N`` worker processes bound to 127.0.0.1 (one thread each, no dashboard) and
  closes it when done, ``N`` at most :func:`max_local_workers`. A worker lost mid-run is
  replaced and dask reruns its tasks; with no worker left for ``--worker-timeout``
  seconds the run fails with one line (exit 1) instead of waiting forever. A scheduler
  address is checked before any work: malformed, nothing listening, or a server that
  does not answer dask's handshake in time, each one line (exit 2).

Workers turn on JAX's persistent compilation cache (``scjax.enable_cache``, when this
version of scjax has it) before their first task, so the kernels are compiled once per
machine rather than once per worker process and run.

:func:`make_executor` builds one from the command line's ``--executor``, ``--scheduler``
and ``--workers`` and checks them.
"""

from __future__ import annotations

import collections
import concurrent.futures
import contextlib
import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Hashable, Iterable, Iterator
from typing import Any

from scjax.errors import InputError, ScjaxError

__all__ = [
    "EXECUTORS",
    "DaskExecutor",
    "Executor",
    "SerialExecutor",
    "ThreadExecutor",
    "WORKER_TIMEOUT_S",
    "abandon_logs",
    "check_scheduler_address",
    "default_threads",
    "make_executor",
    "max_local_workers",
]

#: The executor names ``--executor`` accepts.
EXECUTORS = ("serial", "threads", "dask")

#: At most this many threads by default (a task's host work holds Python's lock a little;
#: beyond a few cores a dask cluster of processes scales further).
_MAX_DEFAULT_THREADS = 8

_INSTALL = "pip install 'scjax[distributed]'"
_QUIET_TRACKER = "ignore:resource_tracker:UserWarning"
_CONNECT_TIMEOUT_S = 30
#: How long a server that accepted the connection has to answer dask's handshake: a
#: scheduler answers in milliseconds; a server that is no dask scheduler never does.
_HANDSHAKE_TIMEOUT_S = 10.0
#: ``--worker-timeout``'s default, seconds: how long a sweep waits with no worker
#: connected to the scheduler before it fails. A worker restarted by its nanny is back in
#: a few seconds and a cluster manager's replacement on an idle cluster in well under a
#: minute; a sweep nobody can run fails in a minute instead of waiting forever.
WORKER_TIMEOUT_S = 60.0
#: Memory one local worker process may take: JAX, the compiled kernels and a chunk's
#: arrays (0.42 GiB resident at most, measured on the default point sweep with
#: ``--workers 2``), with headroom for larger chunks and other sweeps' kernels.
WORKER_MEMORY_BYTES = 1 << 30
#: How often the task loop looks at the cluster while no task finishes, seconds.
_POLL_S = 1.0
#: The scheduler address schemes of dask's comms.
_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx", "inproc")

Progress = Callable[[Hashable], None]


class Executor:
    """Runs ``fn(key)`` for every key; subclasses say where.

    ``map`` yields ``(key, result)`` pairs, in the order of ``keys`` when ``ordered`` (the
    default), else as the tasks finish, and calls ``progress(key)`` once per finished task,
    just before its pair is yielded. An exception raised by a task is raised by ``map``;
    a task the executor itself could not finish raises :class:`~scjax.errors.ScjaxError`.
    Use as a context manager (``close`` releases what the executor started).
    """

    name = "executor"

    def map(self, fn: Callable[[Any], Any], keys: Iterable[Hashable], *, ordered: bool = True,
            progress: Progress | None = None) -> Iterator[tuple[Hashable, Any]]:
        raise NotImplementedError

    def describe(self) -> str:
        """One line for a status message: where the tasks run."""
        return self.name

    def close(self) -> None:
        """Release what the executor started (nothing by default)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class SerialExecutor(Executor):
    """The tasks one after the other in this process (results always in key order)."""

    name = "serial"

    def map(self, fn, keys, *, ordered=True, progress=None):
        for key in keys:
            result = fn(key)
            if progress is not None:
                progress(key)
            yield key, result


def max_local_workers() -> int:
    """The most worker processes ``--workers`` may start here: one per CPU this process
    may use, and no more than the available memory holds at
    :data:`WORKER_MEMORY_BYTES` each (at least 1)."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        cpus = os.cpu_count() or 1
    try:
        import psutil  # comes with dask.distributed

        by_memory = int(psutil.virtual_memory().available // WORKER_MEMORY_BYTES)
    except (ImportError, OSError, AttributeError):
        by_memory = cpus
    return max(1, min(cpus, by_memory))


def check_scheduler_address(address: str) -> str:
    """``address`` as dask writes it (``tcp://HOST:PORT``; a bare ``HOST:PORT`` is TCP).

    Raises:
        InputError: no host, no port, a port outside 1-65535, or a scheme dask has no
            comm for (one line naming the value).
    """
    text = address.strip()
    scheme, sep, rest = text.partition("://")
    if not sep:
        scheme, rest = "tcp", text
    what = f"--scheduler={_short(address)}"
    if scheme not in _SCHEMES:
        raise InputError(f"{what}: unknown scheme {scheme!r} (known: {', '.join(_SCHEMES)}; "
                         "e.g. tcp://HOST:8786)")
    if scheme == "inproc":
        return f"{scheme}://{rest}"
    host, colon, port = rest.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not colon or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise InputError(f"{what}: not an address (expected tcp://HOST:PORT, the port 1-65535)")
    return f"{scheme}://{rest}"


def _short(text: str, limit: int = 120) -> str:
    return text if len(text) <= limit else text[:limit] + "..."


def _probe_scheduler(address: str, connect_timeout_s: float, handshake_timeout_s: float) -> None:
    """Connect to ``address`` and ask for its identity, every step bounded in time.

    Raises:
        InputError: nothing listens there, the host does not resolve, or the server does not
            answer as a dask scheduler within ``handshake_timeout_s`` (one line).
    """
    import asyncio
    import socket

    scheme, _, rest = address.partition("://")
    if scheme != "tcp":  # (tls and the others need their own security settings)
        return
    host, _, port = rest.rpartition(":")
    host = host.strip("[]")
    try:
        socket.create_connection((host, int(port)), timeout=connect_timeout_s).close()
    except socket.gaierror as exc:
        raise InputError(f"--scheduler={address}: cannot resolve {host!r} ({exc.strerror})"
                         ) from None
    except TimeoutError:
        raise InputError(f"--scheduler={address}: cannot connect (no answer in "
                         f"{connect_timeout_s:g} s)") from None
    except OSError as exc:
        raise InputError(f"--scheduler={address}: cannot connect "
                         f"({exc.strerror or exc}: is a dask scheduler running there?)") from None

    async def identity():
        from distributed.comm import connect

        comm = await asyncio.wait_for(connect(address, timeout=handshake_timeout_s),
                                      handshake_timeout_s)
        try:
            await asyncio.wait_for(comm.write({"op": "identity", "reply": True}),
                                   handshake_timeout_s)
            return await asyncio.wait_for(comm.read(), handshake_timeout_s)
        finally:
            comm.abort()

    try:
        reply = asyncio.run(identity())
    except Exception:  # noqa: BLE001 (a timeout, a closed or garbled connection)
        reply = None
    if not isinstance(reply, dict) or reply.get("type") != "Scheduler":
        raise InputError(f"--scheduler={address}: not a dask scheduler (no dask handshake in "
                         f"{handshake_timeout_s:g} s)")


def default_threads() -> int:
    """Threads of :class:`ThreadExecutor` by default: the CPUs this process may use, at most
    8."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        n = os.cpu_count() or 1
    return max(1, min(n, _MAX_DEFAULT_THREADS))


class ThreadExecutor(Executor):
    """Tasks on ``threads`` threads of this process (default: :func:`default_threads`).

    At most ``2 * threads`` tasks are started ahead of the one the caller waits for, so
    the results held at once stay bounded. A task's exception is raised by ``map`` once
    the tasks already running have finished; the tasks not yet started are dropped.

    Raises:
        InputError: ``threads`` is not an integer >= 1.
    """

    name = "threads"

    def __init__(self, threads: int | None = None):
        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int)
                                    or threads < 1):
            raise InputError(f"--threads={threads!r}: must be an integer >= 1")
        self.threads = default_threads() if threads is None else threads
        self._pool = concurrent.futures.ThreadPoolExecutor(self.threads,
                                                           thread_name_prefix="scjax-task")

    def describe(self) -> str:
        return f"threads, {self.threads} in this process"

    def map(self, fn, keys, *, ordered=True, progress=None):
        keys = iter(keys)
        window = 2 * self.threads
        pending: collections.deque = collections.deque()  # (key, future), submission order

        def refill() -> None:
            while len(pending) < window:
                key = next(keys, _END)
                if key is _END:
                    return
                pending.append((key, self._pool.submit(fn, key)))

        try:
            refill()
            while pending:
                if ordered:
                    key, fut = pending.popleft()
                else:
                    concurrent.futures.wait([f for _, f in pending],
                                            return_when=concurrent.futures.FIRST_COMPLETED)
                    i = next(i for i, (_, f) in enumerate(pending) if f.done())
                    key, fut = pending[i]
                    del pending[i]
                result = fut.result()
                refill()
                if progress is not None:
                    progress(key)
                yield key, result
        finally:  # an error, an interrupt or an abandoned generator: start nothing more
            # and wait for the tasks already running. A task cancelled before it started
            # is not waited for: once the pool is shut down (the caller's error left its
            # ``with`` first, and the generator is closed later) no thread marks it
            # finished, and ``wait`` on it would never return.
            concurrent.futures.wait([f for _, f in pending if not f.cancel()])

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


_END = object()


class DaskExecutor(Executor):
    """Tasks on a ``dask.distributed`` cluster.

    Args:
        scheduler: address of a running scheduler (``tcp://host:8786``); or ``None`` to start
            a local cluster.
        workers: worker processes of the local cluster (default: the CPU count); only
            without ``scheduler``.
        compilation_cache: turn on the persistent JAX compilation cache on each worker
            before its first task.
        cache_path: the cache's folder, passed to ``scjax.enable_cache``; ``None`` is its
            default. Name one only where every worker sees the same file system.
        connect_timeout_s: how long to try to reach the scheduler.
        handshake_timeout_s: how long a server that accepted the connection has to answer
            as a dask scheduler.
        worker_timeout_s: how long :meth:`map` waits with no worker connected (or no
            answer from the scheduler) before it raises :class:`~scjax.errors.ScjaxError`
            (``--worker-timeout``, default :data:`WORKER_TIMEOUT_S`).

    While it lives, dask's logging (this process's and the local workers') goes to a file
    in the temporary directory (:attr:`log_path`), not to stderr; it is removed on close,
    and kept, named in the message, when the tasks of a local cluster could not finish.

    Raises:
        InputError: dask.distributed is not installed, ``workers`` < 1 or more than
            :func:`max_local_workers`, a malformed address, nothing listening there, or a
            server that does not answer as a dask scheduler (each one line).
    """

    name = "dask"

    def __init__(self, scheduler: str | None = None, workers: int | None = None, *,
                 compilation_cache: bool = True, cache_path: str | None = None,
                 connect_timeout_s: float = _CONNECT_TIMEOUT_S,
                 handshake_timeout_s: float = _HANDSHAKE_TIMEOUT_S,
                 worker_timeout_s: float = WORKER_TIMEOUT_S):
        distributed = _import_distributed()
        if scheduler is not None and workers is not None:
            raise InputError(f"--workers={workers}: only without --scheduler (the scheduler's "
                             "workers run the tasks)")
        if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                    or workers < 1):
            raise InputError(f"--workers={workers!r}: must be an integer >= 1")
        check_worker_timeout(worker_timeout_s)
        bound = max_local_workers()
        if scheduler is None and workers is not None and workers > bound:
            raise InputError(f"--workers={workers}: at most {bound} on this machine (one per "
                             f"CPU, {WORKER_MEMORY_BYTES >> 30} GiB of available memory each)")
        self._cache = (compilation_cache, cache_path)
        self.worker_timeout_s = float(worker_timeout_s)
        self.scheduler = scheduler
        self.cluster = self.client = None
        self.log_path: str | None = None  # where dask's logging goes while this runs
        self._routed: list = []
        if scheduler is not None:
            scheduler = self.scheduler = check_scheduler_address(scheduler)
            _probe_scheduler(scheduler, connect_timeout_s, handshake_timeout_s)
        self._route_logs()
        if scheduler is None:
            n = workers if workers is not None else bound
            import logging

            # A process ended by a signal (os._exit) leaves the cluster's semaphores to
            # multiprocessing's resource tracker, which unlinks them and would print a
            # warning after the command's one line; the tracker takes its -W options from
            # sys.warnoptions when it starts.
            if _QUIET_TRACKER not in sys.warnoptions:
                sys.warnoptions.append(_QUIET_TRACKER)

            self.cluster = distributed.LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                dashboard_address=None, silence_logs=logging.ERROR,
                preload=[__name__],  # dask_setup: the worker's stderr to the log file
                # the scheduler's HTTP endpoint (health, metrics) on a free loopback port
                scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
            )
            self.workers = n
            address = self.cluster.scheduler_address
        else:
            address = scheduler
            self.workers = None
        try:
            self.client = distributed.Client(address, timeout=connect_timeout_s,
                                             set_as_default=False)
        except (OSError, TimeoutError) as exc:
            self.close()
            raise InputError(f"--scheduler={address}: cannot connect ({exc})") from None

    def _route_logs(self) -> None:
        """dask's logging and warnings, of this process and of the local workers, go to a
        file in the temporary directory while the executor lives, not to stderr: the
        command's stderr is its own lines (a worker that logs while a signal ends the run
        wrote after "interrupted; nothing written"). The file is removed on close, and
        kept, named in the error, when the tasks could not finish."""
        import logging
        import tempfile

        fd, path = tempfile.mkstemp(prefix=f"scjax-dask-{os.getpid()}-", suffix=".log")
        os.close(fd)
        self.log_path = path
        _LOGS.add(path)
        handler = logging.FileHandler(path, encoding="utf-8", delay=True)
        handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s %(message)s"))
        roots = ("distributed", "tornado", "asyncio")
        # dask gives some children handlers of their own (distributed.client's warnings
        # went to stderr beside the file): those are routed too
        children = [n for n, lg in list(logging.root.manager.loggerDict.items())
                    if n.split(".")[0] in roots and n not in roots
                    and isinstance(lg, logging.Logger) and lg.handlers]
        for name in (*roots, *children):
            logger = logging.getLogger(name)
            self._routed.append((logger, list(logger.handlers), logger.propagate))
            logger.handlers = [handler]
            logger.propagate = False
        # the local workers (and a nanny's replacements) read these when they start
        config = {"version": 1, "incremental": False, "disable_existing_loggers": False,
                  "handlers": {"file": {"class": "logging.FileHandler", "filename": path,
                                        "level": "WARNING"}},
                  "loggers": {n: {"handlers": ["file"], "level": "WARNING", "propagate": False}
                              for n in ("distributed", "tornado", "asyncio")}}
        self._environ = {k: os.environ.get(k)
                         for k in ("DASK_LOGGING", "PYTHONWARNINGS", _LOG_ENV)}
        os.environ["DASK_LOGGING"] = repr(config)
        os.environ["PYTHONWARNINGS"] = "ignore"
        os.environ[_LOG_ENV] = path  # the workers' stderr too (dask_setup, below)
        # dask's own warnings in this process (the nannies' scratch directories, say)
        shown = warnings.showwarning
        self._shown = shown

        def showwarning(message, category, filename, lineno, file=None, line=None):
            if any(f"{os.sep}{lib}{os.sep}" in str(filename)
                   for lib in ("distributed", "tornado", "dask")):
                handler.emit(logging.makeLogRecord({
                    "name": "py.warnings", "levelname": "WARNING", "levelno": logging.WARNING,
                    "msg": warnings.formatwarning(message, category, filename, lineno, line)}))
                return
            shown(message, category, filename, lineno, file, line)

        warnings.showwarning = showwarning

    def _restore_logs(self, keep: bool) -> None:
        if getattr(self, "_shown", None) is not None:
            warnings.showwarning = self._shown
            self._shown = None
        for logger, handlers, propagate in self._routed:
            for h in logger.handlers:
                h.close()
            logger.handlers, logger.propagate = handlers, propagate
        self._routed = []
        for key, value in getattr(self, "_environ", {}).items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        self._environ = {}
        if self.log_path is not None and not keep:
            _LOGS.discard(self.log_path)
            with contextlib.suppress(OSError):
                os.unlink(self.log_path)

    def describe(self) -> str:
        if self.cluster is not None:
            return f"dask, {self.workers} local worker processes"
        n = len(self.client.scheduler_info().get("workers", {}))
        return f"dask, scheduler {self.scheduler} ({n} workers)"

    def worker_pids(self) -> dict[str, int]:
        """``{worker address: process id}`` of the workers now connected."""
        return self.client.run(os.getpid)

    def _workers_now(self) -> int | None:
        """Workers connected to the scheduler now (asked, not cached); None when the
        scheduler does not answer within a few seconds."""
        import asyncio

        try:
            return len(self.client.sync(
                lambda: asyncio.wait_for(self.client.scheduler.ncores(), 5.0)))
        except Exception:  # noqa: BLE001 (the connection closed, a timeout)
            return None

    def map(self, fn, keys, *, ordered=True, progress=None):
        import distributed

        keys = list(keys)
        task = _WithCache(fn, *self._cache)
        # pure=False: a fresh task id per submission, so two runs sharing a scheduler never
        # share (or cancel) each other's tasks.
        futures = self.client.map(task, keys, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        done: dict[int, Any] = {}
        nxt = 0
        lost = {distributed.KilledWorker: "every worker that ran it died",
                distributed.comm.core.CommClosedError: "the connection to the scheduler closed",
                distributed.client.FutureCancelledError: "the cluster cancelled it"}
        pending = set(futures)
        alone_since = None  # when the scheduler was first seen without a worker
        reachable = True
        try:
            while pending:
                try:
                    with self.client.as_current():  # (not the default client)
                        finished, _ = distributed.wait(list(pending), timeout=_POLL_S,
                                                       return_when="FIRST_COMPLETED")
                except TimeoutError:  # (dask's is Python's since 3.11)
                    finished = ()
                if not finished:  # nothing finished for a while: is anyone there?
                    alone_since, reachable = self._alone(alone_since, len(pending), len(keys))
                    continue
                alone_since = None
                for fut in sorted(finished, key=lambda f: index[f.key]):
                    pending.discard(fut)
                    i = index[fut.key]
                    try:
                        # a task's own exception is raised as it is
                        result = self._result(fut, len(pending) + 1, len(keys))
                    except tuple(lost) as exc:
                        why = next(v for k, v in lost.items() if isinstance(exc, k))
                        raise ScjaxError(f"dask: task {i} of {len(keys)} could not finish "
                                         f"({type(exc).__name__}: {why}; {self._logs_hint()})"
                                         ) from None
                    fut.release()
                    futures[i] = None
                    if not ordered:
                        if progress is not None:
                            progress(keys[i])
                        yield keys[i], result
                        continue
                    done[i] = result
                    if progress is not None:
                        progress(keys[i])
                    while nxt in done:
                        yield keys[nxt], done.pop(nxt)
                        nxt += 1
        except ScjaxError:
            self._failed = True
            raise
        finally:  # an error, an interrupt or an abandoned generator cancels what is left
            left = [f for f in futures if f is not None]
            if left and reachable:
                with contextlib.suppress(Exception):
                    self.client.cancel(left)

    def _result(self, fut, left: int, total: int):
        """A finished future's result. Its data may sit on a worker that has just died: the
        client then reschedules the task and waits for a worker to compute it again, so the
        wait is bounded as :meth:`map`'s is, by ``worker_timeout_s`` with no worker."""
        alone_since = None
        while True:
            try:
                return fut.result(timeout=_POLL_S)
            except TimeoutError:
                if fut.status == "error":  # the task's own TimeoutError
                    raise
            alone_since, _ = self._alone(alone_since, left, total)

    def _alone(self, since: float | None, left: int, total: int) -> tuple[float | None, bool]:
        """One poll that found nothing finished: ``(since, reachable)``, ``since`` the time
        the scheduler was first seen without a worker (None while it has one).

        Raises:
            ScjaxError: no worker for ``worker_timeout_s`` (one line, :meth:`_no_workers`).
        """
        n = self._workers_now()
        if n:
            return None, True
        now = time.monotonic()
        since = now if since is None else since
        if now - since >= self.worker_timeout_s:
            raise ScjaxError(self._no_workers(left, total, n is not None))
        return since, n is not None

    def _no_workers(self, left: int, total: int, reachable: bool) -> str:
        where = (f"scheduler {self.scheduler}" if self.scheduler is not None
                 else "the local cluster")
        state = ("no worker connected to" if reachable else "no answer from")
        return (f"dask: {state} {where} for {self.worker_timeout_s:g} s (--worker-timeout); "
                f"{left} of {total} tasks not finished ({self._logs_hint()})")

    def _logs_hint(self) -> str:
        if self.cluster is not None and self.log_path is not None:
            return f"the workers' log: {self.log_path}"
        return "see the workers' logs"

    def close(self) -> None:
        client, cluster = getattr(self, "client", None), getattr(self, "cluster", None)
        self.client = self.cluster = None
        keep = getattr(self, "_failed", False) and cluster is not None  # named in the error
        try:
            if client is not None:
                with contextlib.suppress(Exception):
                    client.close(timeout=10)
            if cluster is not None:
                with contextlib.suppress(Exception):
                    cluster.close(timeout=10)
        finally:
            self._restore_logs(keep=keep)


def check_worker_timeout(seconds) -> float:
    """``--worker-timeout``: a number of seconds > 0 (InputError otherwise)."""
    if isinstance(seconds, bool) or not isinstance(seconds, int | float) \
            or not math.isfinite(seconds) or seconds <= 0:
        raise InputError(f"--worker-timeout={seconds!r}: must be a number of seconds > 0")
    return float(seconds)


#: The environment variable that names the log file to a local worker.
_LOG_ENV = "SCJAX_DASK_LOG"


def dask_setup(worker) -> None:
    """dask's preload hook, run in each local worker process as it starts: its stderr
    (what bypasses logging: a traceback printed at exit) goes to the executor's log file."""
    path = os.environ.get(_LOG_ENV)
    if not path:
        return
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o600)
    except OSError:
        return
    sys.stderr.flush()
    os.dup2(fd, 2)
    os.close(fd)


#: The log files of executors alive in this process (:func:`abandon_logs` removes them).
_LOGS: set[str] = set()


def abandon_logs() -> None:
    """Remove the dask log files of this process (a signal ends it: no close runs)."""
    for path in list(_LOGS):
        with contextlib.suppress(OSError):
            os.unlink(path)
    _LOGS.clear()


def make_executor(executor: str | None = None, *, scheduler: str | None = None,
                  workers: int | None = None, threads: int | None = None,
                  compilation_cache: bool = True,
                  worker_timeout_s: float | None = None) -> Executor:
    """The executor the command line asks for (default: ``threads``).

    ``--scheduler`` or ``--workers`` alone imply ``--executor dask``; with
    ``--executor serial`` or ``threads`` they are an error, as are both together.
    ``--threads`` goes with ``threads`` alone. ``compilation_cache``: the dask workers turn
    on the persistent compilation cache (``--no-cache``: they don't).
    """
    if executor is None:
        executor = "dask" if scheduler is not None or workers is not None else "threads"
    if executor not in EXECUTORS:
        raise InputError(f"--executor={executor}: unknown executor (known: {', '.join(EXECUTORS)})")
    if threads is not None and executor != "threads":
        raise InputError(f"--threads={threads}: needs --executor threads")
    if worker_timeout_s is not None:
        check_worker_timeout(worker_timeout_s)
        if executor != "dask":
            raise InputError(f"--worker-timeout={worker_timeout_s:g}: needs --executor dask")
    if executor in ("serial", "threads"):
        if scheduler is not None:
            raise InputError(f"--scheduler={scheduler}: needs --executor dask")
        if workers is not None:
            raise InputError(f"--workers={workers}: needs --executor dask")
        return SerialExecutor() if executor == "serial" else ThreadExecutor(threads)
    if scheduler is not None and not scheduler.strip():
        raise InputError("--scheduler=: empty address")
    return DaskExecutor(scheduler=scheduler, workers=workers, compilation_cache=compilation_cache,
                        worker_timeout_s=(WORKER_TIMEOUT_S if worker_timeout_s is None
                                          else worker_timeout_s))


def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise InputError(f"--executor=dask: dask.distributed is not installed ({_INSTALL})"
                         ) from None
    return distributed


# --- On the worker ------------------------------------------------------------------

_CACHE_STATE: dict[str, Any] = {}  # per process: the cache is turned on once


class _WithCache:
    """``fn`` behind a one-time ``scjax.enable_cache`` per worker process (picklable)."""

    def __init__(self, fn: Callable[[Any], Any], enabled: bool, path: str | None):
        self.fn, self.enabled, self.path = fn, enabled, path

    def __call__(self, key):
        if self.enabled and "done" not in _CACHE_STATE:
            _CACHE_STATE["done"] = _enable_cache(self.path)
        return self.fn(key)


def _enable_cache(path: str | None) -> bool:
    """Call ``scjax.enable_cache(path)`` where this scjax has it; ``True`` when it ran."""
    try:
        from scjax import _cache
    except ImportError:
        return False
    enable = getattr(_cache, "enable_cache", None)
    if enable is None:
        return False
    try:
        enable(path=path)
    except Exception as exc:  # a cache is an optimisation: a worker runs on without one
        warnings.warn(f"compilation cache not enabled on this worker ({exc})", stacklevel=2)
        return False
    return True
