"""Benchmark: a sweep serial vs a local dask cluster, and what one task costs.

    python benchmarks/distributed.py [--workers 2] [--sweep NAME] [override ...]

Default: the regime sweep (``--sweep regimes``) when this scjax ships it, else a grid of 24
settings of the scheme comparison (power 2/4/8/12 mW x bandwidth 10-400 MHz, the default
10,000 geometries each; README's second row adds ``geometries=65536``). Each mode runs in a fresh process (so each compiles what it needs, or
loads it from the persistent compilation cache where one is enabled):

* ``serial``: the sweep in one process; every task timed (compute time per task, and the
  size of its result as dask ships it);
* ``dask``: the same sweep on ``--workers`` local worker processes (cluster start, run and
  close timed), then ``--noop`` empty tasks that ship and return as many bytes as a sweep
  task (its function with the AP tables, its median result): their time x workers / count
  is the per-task overhead of the executor on this machine.

Both write their outputs; the benchmark checks they are byte-identical. From the numbers a
user projects the run time on N workers (one process per core)::

    T(N) ~ start + compile + ceil(tasks / N) * (task + overhead) + reduce

where ``compile`` is each worker's first-task compilation (paid once per worker process,
or never with a warm compilation cache), ``task`` the mean compute time per task and
``reduce`` the client's work (bootstrap, tables, figures). The machine's load (``uptime``)
is printed beside the timings: on a shared machine the wall times move with it; the CPU
seconds (client and workers together) move less.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# Run as a script, this file's folder heads sys.path, and this file would shadow the
# `distributed` package: drop the folder.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]


def _load() -> str:
    with open("/proc/loadavg") as fh:
        return " ".join(fh.read().split()[:3])


def _cpu_s() -> float:
    """CPU seconds of this process and of its reaped children (the local workers)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _default_sweep() -> tuple[str | None, list[str]]:
    from scjax.sweep import config

    if "regimes" in config.known_sweeps():
        return "regimes", []
    return "point", ["power=2,4,8,12", "bandwidth=10,20,50,100,200,400"]


class _Timed:
    """A task function that records each task's compute time and result size (serial)."""

    def __init__(self, fn, log):
        self.fn, self.log = fn, log

    def __call__(self, key):
        t0 = time.perf_counter()
        result = self.fn(key)
        self.log.append((time.perf_counter() - t0, len(pickle.dumps(result, protocol=5))))
        return result


class _Noop:
    """An empty task shipped and answered with a sweep task's sizes (its function, carrying
    the AP tables, and its result)."""

    def __init__(self, fn_bytes: int, result_bytes: int):
        self.blob, self.result_bytes = b"\0" * fn_bytes, result_bytes

    def __call__(self, _key):
        return b"\0" * self.result_bytes


def _cloudpickle():
    import cloudpickle

    return cloudpickle


def child(mode: str, out: str, sweep: str | None, overrides: list[str], workers: int,
          n_noop: int, payload: tuple[int, int]) -> dict:
    from scjax.sweep import config, outputs, pipeline
    from scjax.sweep.executor import DaskExecutor

    try:
        from scjax import _cache

        _cache.enable_cache()
    except ImportError:
        pass
    plan = config.resolve(sweep, overrides, out)
    rec: dict = {"mode": mode, "load_before": _load()}
    t0 = time.perf_counter()
    if mode == "serial":
        log: list = []
        runner = pipeline.Runner(plan)
        real = runner.work
        runner.work = lambda: _Timed(real(), log)
        results = runner.run()
        rec["run_s"] = time.perf_counter() - t0
        times = [t for t, _ in log]
        rec.update(tasks=len(log), task_first_s=times[0], task_mean_s=statistics.fmean(times),
                   task_median_s=statistics.median(times),
                   task_total_s=sum(times),
                   result_median_bytes=int(statistics.median(b for _, b in log)),
                   work_bytes=len(_cloudpickle().dumps(real(), protocol=5)),
                   geometries_per_task=sorted({k.n_valid for k in runner.tasks()}))
    else:
        ex = DaskExecutor(workers=workers)
        rec["start_s"] = time.perf_counter() - t0
        t1 = time.perf_counter()
        runner = pipeline.Runner(plan, executor=ex)
        results = runner.run()
        rec["run_s"] = time.perf_counter() - t1
        rec["tasks"] = len(runner.tasks())
        t2 = time.perf_counter()
        noop = _Noop(*payload)
        list(ex.map(noop, range(n_noop), ordered=False))  # warm the path
        t2 = time.perf_counter()
        list(ex.map(noop, range(n_noop), ordered=False))
        rec["noop_s"] = time.perf_counter() - t2
        rec["noop_tasks"] = n_noop
        t3 = time.perf_counter()
        ex.close()
        rec["close_s"] = time.perf_counter() - t3
    t4 = time.perf_counter()
    with outputs.staged_directory(plan.out) as stage:
        outputs.render(plan, results, stage)
    rec["write_s"] = time.perf_counter() - t4
    rec["wall_s"] = time.perf_counter() - t0
    rec["cpu_s"] = _cpu_s()
    rec["load_after"] = _load()
    return rec


def _same_dirs(a: Path, b: Path) -> bool:
    names = sorted(p.name for p in a.iterdir())
    return names == sorted(p.name for p in b.iterdir()) and all(
        (a / n).read_bytes() == (b / n).read_bytes() for n in names)


def main(argv: list[str]) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--sweep", default=None)
    p.add_argument("--noop", type=int, default=200, help="empty tasks for the overhead")
    p.add_argument("--child", default=None, help=argparse.SUPPRESS)
    p.add_argument("--out", default=None, help=argparse.SUPPRESS)
    p.add_argument("--payload", type=int, nargs=2, default=(0, 0), help=argparse.SUPPRESS)
    p.add_argument("overrides", nargs="*")
    args = p.parse_args(argv)
    if args.child:
        rec = child(args.child, args.out, args.sweep, args.overrides, args.workers, args.noop,
                    args.payload)
        print("RESULT " + json.dumps(rec))
        return
    sweep, overrides = (args.sweep, args.overrides) if (args.sweep or args.overrides) \
        else _default_sweep()
    recs = {}
    with tempfile.TemporaryDirectory() as tmp:
        payload = (0, 0)
        for mode in ("serial", "dask"):
            cmd = [sys.executable, __file__, "--child", mode, "--out", f"{tmp}/{mode}",
                   "--workers", str(args.workers), "--noop", str(args.noop),
                   "--payload", *map(str, payload)]
            if sweep:
                cmd += ["--sweep", sweep]
            proc = subprocess.run(cmd + list(overrides), capture_output=True, text=True,
                                  env=dict(os.environ))
            line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
            if proc.returncode or not line:
                sys.exit(f"{mode} run failed:\n{proc.stderr[-3000:]}")
            recs[mode] = json.loads(line[-1][7:])
            payload = (recs["serial"]["work_bytes"], recs["serial"]["result_median_bytes"])
        same = _same_dirs(Path(tmp) / "serial", Path(tmp) / "dask")
    s, d = recs["serial"], recs["dask"]
    n = args.workers
    print(f"sweep {sweep or 'point'} {' '.join(overrides)}: {s['tasks']} tasks of "
          f"{'/'.join(map(str, s['geometries_per_task']))} geometries (setting x scene size x "
          f"chunk), "
          f"{os.cpu_count()} CPUs")
    print(f"  serial:     wall {s['wall_s']:.1f} s (run {s['run_s']:.1f} s, write "
          f"{s['write_s']:.1f} s), CPU {s['cpu_s']:.1f} s; load before/after {s['load_before']}"
          f" / {s['load_after']}")
    print(f"  workers={n}:  wall {d['wall_s']:.1f} s (cluster start {d['start_s']:.1f} s, run "
          f"{d['run_s']:.1f} s, close {d['close_s']:.1f} s, write {d['write_s']:.1f} s), CPU "
          f"{d['cpu_s']:.1f} s (client + workers); load before/after {d['load_before']} / "
          f"{d['load_after']}")
    print(f"  ratio serial / workers={n}: wall {s['wall_s'] / d['wall_s']:.2f}, run "
          f"{s['run_s'] / d['run_s']:.2f}")
    t = s["task_median_s"]
    compile_s = s["task_total_s"] - s["tasks"] * t
    print(f"  per task (serial): first {s['task_first_s']:.2f} s, median {t:.3f} s, mean "
          f"{s['task_mean_s']:.3f} s; compilation ~ sum - tasks x median = {compile_s:.1f} s; "
          f"reduce and score figure ~ run - sum = {s['run_s'] - s['task_total_s']:.1f} s; "
          f"result {s['result_median_bytes'] / 1e3:.0f} kB")
    per_worker = d["noop_s"] * n / d["noop_tasks"]
    print(f"  overhead of the dask executor: {d['noop_tasks']} empty tasks shipping "
          f"{s['work_bytes'] / 1e3:.0f} kB (the task function with the AP tables) and answering "
          f"{s['result_median_bytes'] / 1e3:.0f} kB in {d['noop_s']:.2f} s on {n} workers "
          f"= {1e3 * per_worker:.1f} ms per task per worker")
    print(f"  projection T(N) ~ start + compile + ceil({s['tasks']} / N) x ({t:.3f} + "
          f"{per_worker:.3f}) s + reduce; the overhead is {100 * per_worker / t:.1f}% of a task")
    print(f"  outputs byte-identical: {same}")
    if not same:
        sys.exit(1)


if __name__ == "__main__":
    main(sys.argv[1:])
