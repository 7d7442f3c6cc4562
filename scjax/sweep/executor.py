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
  closes it when done. A worker lost mid-run is replaced and dask reruns its tasks.

Workers turn on JAX's persistent compilation cache (``scjax.enable_cache``, when this
version of scjax has it) before their first task, so the kernels are compiled once per
machine rather than once per worker process and run.

:func:`make_executor` builds one from the command line's ``--executor``, ``--scheduler``
and ``--workers`` and checks them.
"""

from __future__ import annotations

import collections
import concurrent.futures
import os
import sys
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
    "default_threads",
    "make_executor",
]

#: The executor names ``--executor`` accepts.
EXECUTORS = ("serial", "threads", "dask")

#: At most this many threads by default (a task's host work holds Python's lock a little;
#: beyond a few cores a dask cluster of processes scales further).
_MAX_DEFAULT_THREADS = 8

_INSTALL = "pip install 'scjax[distributed]'"
_QUIET_TRACKER = "ignore:resource_tracker:UserWarning"
_CONNECT_TIMEOUT_S = 30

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

    Raises:
        InputError: dask.distributed is not installed, ``workers`` < 1, or the scheduler
            cannot be reached.
    """

    name = "dask"

    def __init__(self, scheduler: str | None = None, workers: int | None = None, *,
                 compilation_cache: bool = True, cache_path: str | None = None,
                 connect_timeout_s: float = _CONNECT_TIMEOUT_S):
        distributed = _import_distributed()
        if scheduler is not None and workers is not None:
            raise InputError(f"--workers={workers}: only without --scheduler (the scheduler's "
                             "workers run the tasks)")
        if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                    or workers < 1):
            raise InputError(f"--workers={workers!r}: must be an integer >= 1")
        self._cache = (compilation_cache, cache_path)
        self.scheduler = scheduler
        self.cluster = None
        if scheduler is None:
            n = workers if workers is not None else (os.cpu_count() or 1)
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

    def describe(self) -> str:
        if self.cluster is not None:
            return f"dask, {self.workers} local worker processes"
        n = len(self.client.scheduler_info().get("workers", {}))
        return f"dask, scheduler {self.scheduler} ({n} workers)"

    def worker_pids(self) -> dict[str, int]:
        """``{worker address: process id}`` of the workers now connected."""
        return self.client.run(os.getpid)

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
        try:
            for fut in distributed.as_completed(futures, loop=self.client.loop):
                i = index[fut.key]
                try:
                    result = fut.result()  # a task's own exception is raised here as it is
                except tuple(lost) as exc:
                    why = next(v for k, v in lost.items() if isinstance(exc, k))
                    raise ScjaxError(f"dask: task {i} of {len(keys)} could not finish "
                                     f"({type(exc).__name__}: {why}; see the workers' logs)"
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
        finally:  # an error, an interrupt or an abandoned generator cancels what is left
            left = [f for f in futures if f is not None]
            if left:
                self.client.cancel(left)

    def close(self) -> None:
        client, cluster = getattr(self, "client", None), self.cluster
        self.client = self.cluster = None
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


def make_executor(executor: str | None = None, *, scheduler: str | None = None,
                  workers: int | None = None, threads: int | None = None,
                  compilation_cache: bool = True) -> Executor:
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
    if executor in ("serial", "threads"):
        if scheduler is not None:
            raise InputError(f"--scheduler={scheduler}: needs --executor dask")
        if workers is not None:
            raise InputError(f"--workers={workers}: needs --executor dask")
        return SerialExecutor() if executor == "serial" else ThreadExecutor(threads)
    if scheduler is not None and not scheduler.strip():
        raise InputError("--scheduler=: empty address")
    return DaskExecutor(scheduler=scheduler, workers=workers, compilation_cache=compilation_cache)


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
