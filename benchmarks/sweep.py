"""Benchmark of ``python -m scjax.sweep``: cold and warm starts, one large setting, and the
plain NumPy + cvxpy loop that scjax replaces.

    python benchmarks/sweep.py                          # default sweep cold/warm + baseline
    python benchmarks/sweep.py --geometries 1000000     # ... and one setting of 1e6 geometries
    python benchmarks/sweep.py --only stream --geometries 1000000

Every run is a fresh interpreter started by this script (``python -c``), which enables the
persistent compilation cache in a directory of its own (``SCJAX_CACHE_DIR``, a new
temporary directory), launches the figures' helper before it imports JAX, calls the
command line's ``main`` and leaves as ``python -m scjax.sweep`` does (``os._exit`` once
flushed):

* **cold**: the default sweep with that cache directory empty; **warm**: the same again,
  the cache now filled. Each prints the wall time of the whole process (interpreter start
  to exit), the import time, the time JAX reports for tracing, lowering and compiling
  (``jax.monitoring`` durations; on a warm start "compiling" is loading from the cache),
  the rest (compute, host work, I/O), the number of XLA programs compiled or loaded (the
  "Finished XLA compilation" records of ``jax_log_compiles``), the cache hits, and the
  kernels loaded whole from scjax's own executables (:mod:`scjax._jit`: neither traced,
  lowered nor compiled; their loading counts under the rest).
* **stream** (``--geometries N``): the scheme comparison at one setting (8 mW, 200 MHz) of
  N geometries, twice: compiling its chunk shapes, then loading them from the cache: wall
  time, peak resident memory (``ru_maxrss``).
* **baseline**: one Table II setting (8 mW, 200 MHz, the five schemes) the way one would
  write it without scjax: a loop over ``--baseline-geometries`` geometries (default 500)
  that, per geometry, solves each scheme's allocation with cvxpy/Clarabel (the DPP
  programs of :mod:`scjax.allocation.cvx`, built once and re-solved: the fastest use of
  cvxpy), applies Eq. 2 and the latency in NumPy, and looks the geometry up in the same AP
  table. Its inputs (gains, distances, scores, the judger's mask) are drawn by scjax's
  scene stage beforehand and not timed, so the ratio understates the gap. scjax's side is
  the command line's sweep of the same setting (``--sweep point``, default 10,000
  geometries) in a fresh process without the persistent cache: the first call includes
  compilation, a second call in the same process excludes it. The ratio is per geometry.

Figures move with the machine's load: each line ends with the load average.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# The child: instruments JAX, enables the cache (BENCH_CACHE=1), runs the CLI's main once
# or more, prints one JSON line.
_CHILD = r"""
import json, logging, os, resource, sys, time
t0 = time.perf_counter()
from scjax.sweep.figure_process import start_early
start_early()  # the figures' helper, as python -m scjax.sweep launches it: before JAX
import jax
acc = {"trace_s": 0.0, "lower_s": 0.0, "compile_s": 0.0, "hits": 0, "programs": 0,
       "whole": 0}
_DUR = {"/jax/core/compile/jaxpr_trace_duration": "trace_s",
        "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
        "/jax/core/compile/backend_compile_duration": "compile_s"}
def _dur(event, duration, **_):
    if event in _DUR:
        acc[_DUR[event]] += duration
def _ev(event, **_):
    if event == "/jax/compilation_cache/cache_hits":
        acc["hits"] += 1
jax.monitoring.register_event_duration_secs_listener(_dur)
jax.monitoring.register_event_listener(_ev)
class _Programs(logging.Handler):
    def emit(self, record):
        if record.getMessage().startswith("Finished XLA compilation"):
            acc["programs"] += 1
log = logging.getLogger("jax")
log.addHandler(_Programs(logging.WARNING))
log.setLevel(logging.WARNING)
log.propagate = False
jax.config.update("jax_log_compiles", True)
import scjax
if os.environ.get("BENCH_CACHE") == "1":
    scjax.enable_cache()
from scjax import _jit
_real_load = _jit._load
def _counted_load(path, text):
    out = _real_load(path, text)
    acc["whole"] += out is not None
    return out
_jit._load = _counted_load  # kernels loaded whole (scjax._jit): neither traced nor lowered
from scjax.sweep.cli import main
out = {"import_s": time.perf_counter() - t0, "calls": []}
for argv in json.loads(sys.argv[1]):
    before = dict(acc)
    t1 = time.perf_counter()
    rc = main(argv)
    call = {k: acc[k] - before[k] for k in acc}
    call.update(rc=rc, wall_s=time.perf_counter() - t1)
    out["calls"].append(call)
out["maxrss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print("BENCH " + json.dumps(out))
from scjax.sweep.__main__ import leave
leave(0)  # as python -m scjax.sweep leaves: no interpreter teardown
"""


def _load() -> str:
    return "load " + " ".join(f"{x:.2f}" for x in os.getloadavg())


#: Whether the children may write Python's bytecode cache (``__pycache__``), as Python does
#: by default: a warm start then reads scjax's modules compiled. ``--no-bytecode`` runs
#: them with ``PYTHONDONTWRITEBYTECODE=1`` instead, which some sandboxes set for every
#: process (measured: 0.2-0.3 s more per start, scjax's sources compiled each time).
BYTECODE = {"write": True}


def _child(argvs: list[list[str]], cache_dir: str | None) -> tuple[dict, float]:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("SCJAX_CACHE_DIR", None)
    if BYTECODE["write"]:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
    else:
        env["PYTHONDONTWRITEBYTECODE"] = "1"
    env["BENCH_CACHE"] = "0"
    if cache_dir is not None:
        env.update(SCJAX_CACHE_DIR=cache_dir, BENCH_CACHE="1")
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(argvs)], env=env,
                          cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"benchmark child failed:\n{proc.stderr[-4000:]}")
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("BENCH ")][-1]
    return json.loads(line[6:]), wall


def _describe(name: str, res: dict, wall: float) -> str:
    c = res["calls"][0]
    jax_s = c["trace_s"] + c["lower_s"] + c["compile_s"]
    rest = c["wall_s"] - jax_s
    return (f"{name}: total {wall:.1f} s (process) = import {res['import_s']:.1f} s + sweep "
            f"{c['wall_s']:.1f} s [trace {c['trace_s']:.1f} + lower {c['lower_s']:.1f} + "
            f"compile/load {c['compile_s']:.1f} s; compute, host work and I/O {rest:.1f} s]; "
            f"{c['programs']} XLA programs, {c['hits']} cache hits, {c['whole']} kernels "
            f"loaded whole; "
            f"peak RSS {res['maxrss_mib']:.0f} MiB; {_load()}")


def bench_default(cache_dir: str) -> None:
    out = os.path.join(cache_dir, "..", "out_default")
    argv = ["--out", out, "--quiet"]
    cold, wall = _child([argv], cache_dir)
    print(_describe("default sweep, cold (empty cache)", cold, wall), flush=True)
    warm, wall = _child([argv], cache_dir)
    print(_describe("default sweep, warm (filled cache)", warm, wall), flush=True)


def bench_stream(cache_dir: str, n_geometries: int) -> None:
    out = os.path.join(cache_dir, "..", "out_stream")
    argv = ["--sweep", "point", f"geometries={n_geometries}", "power=8", "bandwidth=200",
            "--out", out, "--quiet", "--force"]
    # its chunk shapes are not the default sweep's: the first run compiles them
    for state in ("its programs compiled", "its programs loaded"):
        res, wall = _child([argv], cache_dir)
        print(_describe(f"one setting, {n_geometries} geometries, {state}", res, wall),
              flush=True)


# --- the loop without scjax -------------------------------------------------------------


def _baseline_inputs(n_geometries: int):
    """Per-geometry inputs of the point setting at 8 mW / 200 MHz, drawn by scjax's scene
    stage (not timed): ``(settings, scenes)`` with one (chunk, keep) per scene size."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from scjax.sweep import config, pipeline
    from scjax.sweep.keys import SCENE_STAGES

    plan = config.resolve("point", ["power=8", "bandwidth=200",
                                    f"geometries={n_geometries}"], None)
    s = pipeline.as_settings(plan.study("schemes").points[0])
    scenes = []
    for n_cavs, n in pipeline.scene_split(s.n_geometries, s.n_cavs):
        chunk = pipeline.compute_scene_chunk(s.view(*SCENE_STAGES), n_cavs, 0, n)
        scenes.append((chunk, pipeline.keep_mask(s, chunk)))
    return s, scenes


def _loop(s, scenes, table) -> tuple[dict, int]:
    """The plain per-geometry loop: cvxpy/Clarabel allocations, Eq. 1-2 and the default
    delivery readings (fill adjuster through the table's codec curve, whole-frame ages,
    late frames fused stale) in NumPy, then the AP lookup."""
    import numpy as np

    from scjax import units
    from scjax.allocation import cvx

    w_hz, p_mw, v_bits, t_s = s.bandwidth_hz, s.tx_power_mw, s.frame_bits, s.frame_interval_s
    rho = float(units.noise_psd_mw_hz(s.noise_psd_dbm_hz, s.noise_figure_db))
    codec_alpha, codec_used = table.alpha_used_curve
    ap = {name: [] for name in ("No Fusion", "TWD", "TWF", "C-AOL", "SmartCooper")}
    count = 0
    for chunk, keep in scenes:
        for g in range(chunk.distance_m.shape[0]):
            present = chunk.present[g]
            gain = np.where(present, chunk.gain_linear[g], 0.0)
            sigma = gain * p_mw / (rho * w_hz)
            score = chunk.score_norm[g]
            dist = chunk.distance_m[g]
            for scheme in ap:
                active = present & (sigma > 0)
                if scheme in ("C-AOL", "SmartCooper"):
                    active &= score > 0
                if scheme == "SmartCooper":
                    active &= keep[g]
                if scheme == "No Fusion" or not active.any():
                    beta = np.zeros_like(sigma)
                elif scheme == "TWF":
                    beta = cvx.maxmin_shares(sigma[None], active[None])[0]
                elif scheme == "TWD":
                    beta = cvx.weighted_shares(sigma[None], np.ones_like(sigma)[None],
                                               active[None])[0]
                else:  # allocation=equal (the default): Eq. 1's equal split
                    beta = np.where(active, 1.0 / active.sum(), 0.0)
                safe = np.where(beta > 0, beta, 1.0)
                cap = np.where(beta > 0, w_hz * safe * np.log1p(sigma / safe) / np.log(2), 0.0)
                on = active & (beta > 0) & (cap > 0)
                q = np.where(on, cap * t_s / v_bits, 1.0)
                alpha = np.ones_like(q) if scheme == "TWD" else np.minimum(q, 1.0)
                sent = (alpha if scheme == "TWD"
                        else np.minimum(np.interp(alpha, codec_alpha, codec_used), alpha))
                r = sent / q
                fused = on & (sent > 0)
                age_ms = np.where(fused, np.maximum(np.ceil(r) - 1.0, 0.0) * t_s * 1e3, 0.0)
                a50, _ = table.predict(fused=fused[None], alpha=np.where(fused, alpha, 0.0)[None],
                                       latency_ms=age_ms[None], distance_m=dist[None],
                                       clamp_latency=s.clamp_latency)
                ap[scheme].append(float(a50[0]))
            count += 1
    return {name: float(np.mean(v)) for name, v in ap.items()}, count


def bench_baseline(n_baseline: int, n_scjax: int) -> None:
    with tempfile.TemporaryDirectory(prefix="scjax_bench_") as tmp:
        _bench_baseline(n_baseline, n_scjax, tmp)


def _bench_baseline(n_baseline: int, n_scjax: int, tmp: str) -> None:
    from scjax import ap_table

    values, scenes = _baseline_inputs(n_baseline)
    table = ap_table.load(values.ap_table)
    from scjax.allocation import cvx

    for k in range(1, 5):  # build the DPP programs before timing (a user would, too)
        cvx.program("weighted", k)
        cvx.program("maxmin", k)
    t0 = time.perf_counter()
    means, count = _loop(values, scenes, table)
    loop_s = time.perf_counter() - t0
    per_loop = loop_s / count
    print(f"baseline (NumPy + cvxpy/Clarabel per geometry, 5 schemes, 8 mW, 200 MHz): "
          f"{count} geometries in {loop_s:.1f} s = {per_loop * 1e3:.2f} ms per geometry; "
          f"mean AP50 " + ", ".join(f"{s} {m:.3f}" for s, m in means.items()) + f"; {_load()}",
          flush=True)
    # The same geometries through scjax (the loop's inputs are its first chunk of each
    # scene size): the mean AP must agree to the solvers' tolerance.
    import pandas as pd

    from scjax.sweep import cli

    same = os.path.join(tmp, "same")
    with contextlib.redirect_stdout(io.StringIO()):
        cli.main(["--sweep", "point", "power=8", "bandwidth=200",
                  f"geometries={n_baseline}", "--out", same, "--quiet"])
    rows = pd.read_parquet(os.path.join(same, "results.parquet")).set_index("scheme")["ap50"]
    diff = max(abs(float(rows[s]) - m) for s, m in means.items())
    print(f"  the same {count} geometries through scjax: largest mean-AP50 difference "
          f"{diff:.1e}")
    argv = ["--sweep", "point", "power=8", "bandwidth=200", f"geometries={n_scjax}",
            "--quiet"]
    if any("--no-cache" in a.option_strings for a in cli.build_parser()._actions):
        argv.append("--no-cache")  # once the command line caches by default
    res, _ = _child([argv + ["--out", os.path.join(tmp, "a")],
                     argv + ["--out", os.path.join(tmp, "b")]], None)
    first, second = res["calls"]
    with_compile = (first["wall_s"] + res["import_s"]) / n_scjax
    without = second["wall_s"] / n_scjax
    print(f"scjax sweep of the same setting, {n_scjax} geometries, no persistent cache: "
          f"{first['wall_s']:.2f} s with compilation (+ import {res['import_s']:.1f} s), "
          f"{second['wall_s']:.2f} s without (second call, {second['programs']} programs "
          f"compiled); per geometry {with_compile * 1e6:.0f} us with compilation and import, "
          f"{without * 1e6:.0f} us without; {_load()}")
    print(f"per-geometry ratio baseline / scjax: {per_loop / with_compile:.0f}x with "
          f"compilation and import, {per_loop / without:.0f}x without")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--geometries", type=int, default=0,
                        help="also time one setting of this many geometries (e.g. 1000000)")
    parser.add_argument("--only", choices=("default", "stream", "baseline"), default=None)
    parser.add_argument("--baseline-geometries", type=int, default=500)
    parser.add_argument("--scjax-geometries", type=int, default=10_000,
                        help="geometries of scjax's sweep in the baseline comparison")
    parser.add_argument("--no-bytecode", action="store_true",
                        help="run the sweeps with PYTHONDONTWRITEBYTECODE=1 (default: Python "
                             "writes and reads its bytecode cache, as it does unless told not to)")
    args = parser.parse_args(argv)
    BYTECODE["write"] = not args.no_bytecode
    with tempfile.TemporaryDirectory(prefix="scjax_bench_") as tmp:
        cache = os.path.join(tmp, "cache")
        print(f"# {os.cpu_count()} CPUs; cache directory {cache} (starts empty); Python's "
              f"bytecode cache {'on' if BYTECODE['write'] else 'off'}; {_load()}")
        if args.only in (None, "default"):
            bench_default(cache)
        if args.geometries and args.only in (None, "stream"):
            bench_stream(cache, args.geometries)
        if args.only in (None, "baseline"):
            bench_baseline(args.baseline_geometries, args.scjax_geometries)


if __name__ == "__main__":
    main()
