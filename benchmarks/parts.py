"""Where a sweep's time goes: its computation alone, and each of its figure files.

    python benchmarks/parts.py                      # the default sweep
    python benchmarks/parts.py --preset grid        # ab.py's 96-setting grid
    python benchmarks/parts.py -- --sweep point power=4,8,12

The command line's sweep runs its figures in a helper interpreter beside the computation
(``scjax.sweep.figure_process``), so its wall time mixes the two. This script takes them
apart, in three fresh processes one after the other (nothing else should run beside it):

1. **compute**: ``scjax.run`` with the sweep's keys (the same numbers, no file written),
   timed from the interpreter's start: its imports, its run, its CPU time.
2. **figures**: the sweep's figure jobs (``scjax.sweep.outputs.figure_jobs``, what the
   helper is handed), pickled by step 1, replayed in a fresh interpreter as the helper
   replays them: the helper's imports and warm-up, then every file built, laid out and
   saved on its own (``regimes.png``: the figure built, its layout, its PNG).
3. **figures again**, in the same interpreter a second time: the cost of each file once
   matplotlib's caches are warm.

A figure that can only be drawn once every setting is in (the regime map) sets a floor
under the sweep's wall time that no computing speed removes: step 2's time for it.
Uses the compile cache as the sweep does (``SCJAX_CACHE_DIR``), so run the sweep once
first for a warm figure.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _ab():
    """benchmarks/ab.py, loaded from its path: this folder is not put on ``sys.path``,
    where its ``distributed.py`` would hide dask's ``distributed`` package."""
    module = sys.modules.get("ab")
    if module is None:
        spec = importlib.util.spec_from_file_location("ab", ROOT / "benchmarks" / "ab.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules["ab"] = module  # (dataclasses look their module up)
        spec.loader.exec_module(module)
    return module


PRESETS = _ab().PRESETS  # the same sweeps as the A/B benchmark

_COMPUTE = r"""
import pickle, sys, time
t0 = time.perf_counter()
import scjax
from scjax.sweep import outputs
t1 = time.perf_counter()
sweep, keys = pickle.loads(bytes.fromhex(sys.argv[1]))
results = scjax.run(sweep, progress=False, **keys)
t2 = time.perf_counter()
stage = sys.argv[2]
jobs = outputs.figure_jobs(results.plan, results._raw, __import__("pathlib").Path(stage))
with open(sys.argv[3], "wb") as f:
    pickle.dump(jobs, f)
print(f"compute: imports {t1 - t0:.2f} s, run {t2 - t1:.2f} s, "
      f"CPU {time.process_time():.2f} s, {len(jobs)} figure job(s)")
"""

_FIGURES = r"""
import dataclasses, pickle, sys, time
t0, c0 = time.perf_counter(), time.process_time()
from scjax.sweep import figure_process
figure_process._warm_up()
import scjax.sweep.figures, scjax.sweep.regimes, scjax.sweep.writers
t1, c1 = time.perf_counter(), time.process_time()
print(f"figures: helper imports and warm-up {t1 - t0:.2f} s (CPU {c1 - c0:.2f} s)")
with open(sys.argv[1], "rb") as f:
    jobs = pickle.load(f)
for label in ("first", "again"):
    for job in jobs:
        for fmt in job.formats:
            c, t = time.process_time(), time.perf_counter()
            figure_process.draw(dataclasses.replace(job, formats=(fmt,)))
            print(f"  {label}: {job.stem.name}.{fmt} {time.perf_counter() - t:.2f} s "
                  f"(CPU {time.process_time() - c:.2f} s)")
print(f"figures: CPU {time.process_time() - c0:.2f} s in all")
"""


def sweep_keys(args: list[str]) -> tuple[str | None, dict]:
    """``["--sweep", "point", "power=4,8"]`` -> ``("point", {"power": ["4", "8"]})``."""
    sweep, keys, rest = None, {}, list(args)
    while rest:
        arg = rest.pop(0)
        if arg == "--sweep":
            if not rest:
                raise SystemExit("--sweep needs a name")
            sweep = rest.pop(0)
        elif "=" in arg:
            name, _, value = arg.partition("=")
            values = value.split(",")
            keys[name] = values if len(values) > 1 else values[0]
        else:
            raise SystemExit(f"{arg}: expected key=value or --sweep NAME")
    return sweep, keys


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", choices=sorted(PRESETS), default="default")
    parser.add_argument("args", nargs="*", help="after --: the sweep's arguments")
    ns = parser.parse_args(argv)
    sweep, keys = sweep_keys(ns.args or list(PRESETS[ns.preset].args))
    import pickle

    payload = pickle.dumps((sweep, keys)).hex()
    with tempfile.TemporaryDirectory() as tmp:
        jobs = Path(tmp) / "jobs.pkl"
        subprocess.run([sys.executable, "-c", _COMPUTE, payload, str(Path(tmp) / "stage"),
                        str(jobs)], cwd=ROOT, check=True)
        (Path(tmp) / "stage").mkdir(exist_ok=True)
        subprocess.run([sys.executable, "-c", _FIGURES, str(jobs)], cwd=ROOT, check=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
