"""Benchmark of ``python -m scjax.sweep``: the default sweep's time (compilation vs compute)
and the memory of one million geometries streamed at one setting.

    python benchmarks/sweep.py                 # both, each in a fresh process
    python benchmarks/sweep.py default         # the default sweep (all products)
    python benchmarks/sweep.py stream [N]      # N geometries (default 1e6) at one setting

Compilation time is what JAX reports through :mod:`jax.monitoring` (tracing, lowering and
XLA compilation of every jitted function); compute is the rest of the wall time. The
streaming run also counts compilations after the first chunk: with fixed chunk shapes there
must be none. Peak memory is the process's maximum resident set size
(``resource.getrusage``) and the peak of Python-tracked allocations, NumPy arrays included
(``tracemalloc``).
"""

from __future__ import annotations

import logging
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc

_COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)


class _Compiles(logging.Handler):
    """Collects "Finished XLA compilation of jit(NAME)" log records."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.names: list[str] = []

    def emit(self, record):
        m = re.search(r"Finished XLA compilation of (\S+)", record.getMessage())
        if m:
            self.names.append(m.group(1))


def _instrument():
    import jax

    spent = {"s": 0.0}

    def listener(event, duration, **_):
        if event in _COMPILE_EVENTS:
            spent["s"] += duration

    jax.monitoring.register_event_duration_secs_listener(listener)
    jax.config.update("jax_log_compiles", True)
    handler = _Compiles()
    logging.getLogger("jax").addHandler(handler)
    logging.getLogger("jax").setLevel(logging.WARNING)
    logging.getLogger("jax").propagate = False
    return spent, handler


def run_default(extra: list[str]) -> None:
    t0 = time.perf_counter()
    spent, handler = _instrument()
    from scjax.sweep import config, outputs, pipeline

    t_import = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        plan = config.resolve(None, extra, os.path.join(tmp, "out"))
        t1 = time.perf_counter()
        results = pipeline.Runner(plan).run()
        with outputs.staged_directory(plan.out) as stage:
            outputs.render(plan, results, stage)
        t_run = time.perf_counter() - t1
    total = time.perf_counter() - t0
    n_set = sum(len(s.points) for s in plan.studies)
    print(f"default sweep ({n_set} settings, {plan.settings['geometries']} geometries each, "
          f"{os.cpu_count()} CPUs): total {total:.1f} s = import {t_import:.1f} s + "
          f"run {t_run:.1f} s (compilation {spent['s']:.1f} s, compute and I/O "
          f"{t_run - spent['s']:.1f} s); {len(handler.names)} compilations")


def run_stream(n_geometries: int, extra: list[str]) -> None:
    spent, handler = _instrument()
    from scjax.sweep import config, pipeline

    tracemalloc.start()
    with tempfile.TemporaryDirectory() as tmp:
        plan = config.resolve("point", [f"geometries={n_geometries}", *extra],
                              os.path.join(tmp, "out"))
        runner = pipeline.Runner(plan)
        marks = []

        def tick(n):
            marks.append(len(handler.names))

        runner.tick = tick
        t0 = time.perf_counter()
        res = runner.run()
        wall = time.perf_counter() - t0
    _, py_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB
    size = runner.chunk_size(plan.study("schemes").points[0])
    # Compilations after the first chunk of each scene stream (3-CAV, then 4-CAV scenes).
    per = len(marks) // 2
    late = (marks[per - 1] - marks[0]) + (marks[-1] - marks[per]) if per else 0
    print(f"stream: {n_geometries} geometries at one setting in {len(marks)} chunks of {size}: "
          f"{wall:.1f} s (compilation {spent['s']:.1f} s); peak RSS {rss_mib:.0f} MiB, "
          f"peak traced Python/NumPy allocations {py_peak / 2**20:.0f} MiB; compilations "
          f"after the first chunk of each stream: {late}")
    row = res.results[res.results.scheme == "SmartCooper"].iloc[0]
    print(f"  SmartCooper ap50 {row.ap50:.4f} [{row.ap50_ci_low:.4f}, {row.ap50_ci_high:.4f}]")


def main(argv: list[str]) -> None:
    if argv and argv[0] == "default":
        run_default(argv[1:])
    elif argv and argv[0] == "stream":
        n = int(float(argv[1])) if len(argv) > 1 else 1_000_000
        run_stream(n, argv[2:])
    else:
        for mode in (["default"], ["stream"]):
            subprocess.run([sys.executable, __file__, *mode], check=True)


if __name__ == "__main__":
    main(sys.argv[1:])
