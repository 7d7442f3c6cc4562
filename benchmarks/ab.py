"""A/B timing of ``python -m scjax.sweep``: this checkout against another revision, in
alternating rounds, on the same machine at the same time.

    python benchmarks/ab.py --base HEAD~1                  # default sweep, 3 rounds
    python benchmarks/ab.py --base 9959ae9 --rounds 5 -- --sweep point geometries=300000

This machine's speed drifts by up to a third between minutes, so two figures taken apart
say little about a change; figures taken in alternation, side by side, do. The base
revision is checked out into a temporary git worktree (removed at the end). Each round
runs, for the base and then for this checkout, a **cold** sweep (an empty cache directory
of its own, ``SCJAX_CACHE_DIR``) and ``--warm`` (default 1) **warm** sweeps with that
cache filled, each in a fresh ``python -m scjax.sweep`` process started in that tree's
root (so it imports that tree's scjax), timed from start to exit. Python writes its
bytecode, as it does by default (``PYTHONDONTWRITEBYTECODE`` is removed from the
children's environment). Each run is reported as its wall time, its CPU time (user +
system, of the process and its children) and the share of the machine's CPU time the
hypervisor took from this virtual machine while it ran (``steal`` in ``/proc/stat``): on a
shared host the wall time drifts with that steal, the CPU time much less, so a change that
moves both is a change of the code. At the end: each side's times, their means, and
whether the two sides wrote the same bytes (every output file but ``config.json``, which
names its folder).

Arguments after ``--`` go to both sweeps (default: the default sweep).
"""

from __future__ import annotations

import argparse
import filecmp
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _steal_jiffies() -> tuple[int, int] | None:
    """(steal, total) CPU jiffies of the machine so far, from ``/proc/stat`` (None where
    there is none)."""
    try:
        with open("/proc/stat") as f:
            fields = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    return (fields[7] if len(fields) > 7 else 0), sum(fields[:8])


def _sweep(tree: Path, cache: Path, out: Path, args: list[str]) -> tuple[float, float, float]:
    """``(wall s, CPU s, steal share)`` of one ``python -m scjax.sweep`` process in
    ``tree`` (steal NaN where the machine does not report it)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["SCJAX_CACHE_DIR"] = str(cache)
    shutil.rmtree(out, ignore_errors=True)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    steal0 = _steal_jiffies()
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "scjax.sweep", *args, "--out", str(out)],
                          cwd=tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    steal1 = _steal_jiffies()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        sys.exit(f"ab.py: the sweep in {tree} failed (exit {proc.returncode}):\n"
                 f"{proc.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    steal = float("nan")
    if steal0 is not None and steal1 is not None and steal1[1] > steal0[1]:
        steal = (steal1[0] - steal0[0]) / (steal1[1] - steal0[1])
    return wall, cpu, steal


def _run_text(run: tuple[float, float, float]) -> str:
    wall, cpu, steal = run
    return f"{wall:6.2f} s (cpu {cpu:5.2f} s, steal {100 * steal:3.0f}%)"


def _same_outputs(a: Path, b: Path) -> list[str]:
    """Output files whose bytes differ between the two folders (config.json aside)."""
    names = sorted({p.name for p in a.iterdir()} | {p.name for p in b.iterdir()})
    return [n for n in names if n != "config.json"
            and not ((a / n).is_file() and (b / n).is_file()
                     and filecmp.cmp(a / n, b / n, shallow=False))]


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    sweep_args: list[str] = []
    if "--" in argv:
        cut = argv.index("--")
        argv, sweep_args = argv[:cut], argv[cut + 1:]
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", required=True, help="git revision to compare against")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds (>= 1)")
    parser.add_argument("--warm", type=int, default=1, help="warm runs per side and round")
    opts = parser.parse_args(argv)
    if opts.rounds < 1 or opts.warm < 0:
        parser.error(f"--rounds must be >= 1 and --warm >= 0, got {opts.rounds}, {opts.warm}")
    rev = subprocess.run(["git", "rev-parse", "--verify", "--quiet", opts.base + "^{commit}"],
                         cwd=ROOT, capture_output=True, text=True)
    if rev.returncode != 0:
        parser.error(f"--base={opts.base}: not a revision of {ROOT}")
    with tempfile.TemporaryDirectory(prefix="scjax_ab_") as tmp:
        tmp = Path(tmp)
        base_tree = tmp / "base"
        subprocess.run(["git", "worktree", "add", "--detach", "--quiet", str(base_tree),
                        rev.stdout.strip()], cwd=ROOT, check=True)
        try:
            sides = {"base": base_tree, "this": ROOT}
            times = {(side, kind): [] for side in sides for kind in ("cold", "warm")}
            for r in range(opts.rounds):
                for side, tree in sides.items():
                    cache = tmp / f"cache-{side}-{r}"
                    out = tmp / f"out-{side}"
                    times[side, "cold"].append(_sweep(tree, cache, out, sweep_args))
                    for _ in range(opts.warm):
                        times[side, "warm"].append(_sweep(tree, cache, out, sweep_args))
                    shutil.rmtree(cache, ignore_errors=True)
                    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
                    print(f"round {r + 1} {side:4s} cold {_run_text(times[side, 'cold'][-1])}"
                          + "  warm " + "  ".join(_run_text(t) for t in
                                                  times[side, "warm"][-opts.warm:])
                          + f"  (load {load})", flush=True)
            for kind in ("cold", "warm"):
                if times["base", kind]:
                    parts = []
                    for i, what in ((0, "wall"), (1, "cpu")):
                        b = [run[i] for run in times["base", kind]]
                        t = [run[i] for run in times["this", kind]]
                        parts.append(f"{what} {statistics.mean(b):.2f} s ({min(b):.2f}-"
                                     f"{max(b):.2f}) -> {statistics.mean(t):.2f} s "
                                     f"({min(t):.2f}-{max(t):.2f})")
                    print(f"{kind}: base {opts.base} -> this checkout, mean (range): "
                          + "; ".join(parts))
            differ = _same_outputs(tmp / "out-base", tmp / "out-this")
            print("outputs: the same bytes" if not differ
                  else "outputs differ: " + ", ".join(differ))
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base_tree)], cwd=ROOT,
                           check=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
