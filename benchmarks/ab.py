"""A/B timing of ``python -m scjax.sweep``: this checkout against another revision, in
alternating rounds, on the same machine at the same time, each figure a ratio this/base.

    python benchmarks/ab.py --base HEAD~1                      # default sweep, 3 rounds
    python benchmarks/ab.py --base 28ff9bf --preset grid --rounds 5
    python benchmarks/ab.py --base 28ff9bf --preset 1m
    python benchmarks/ab.py --base-tree /work/main --rounds 5 -- --sweep point geometries=300000

This machine's speed drifts by up to a third between minutes, so two figures taken apart
say little about a change; figures taken in alternation, side by side, do. The base
revision is checked out into a temporary git worktree (removed at the end), or
``--base-tree`` names a checkout that is already there. Each round runs, for both sides, a
**cold** sweep (an empty cache directory of its own, ``SCJAX_CACHE_DIR``) and ``--warm``
(default 1) **warm** sweeps with that cache filled, each in a fresh ``python -m
scjax.sweep`` process started in that tree's root (so it imports that tree's scjax),
timed from start to exit. The sides take turns going first (base first in odd rounds,
this checkout in even ones), so a drift within a round weighs on both alike. Python
writes its bytecode, as it does by default (``PYTHONDONTWRITEBYTECODE`` is removed from
the children's environment).

Presets (``--preset``) are the figures of issue 28, each with its targets:

* ``default``: the default sweep; warm <= 0.68, cold <= 0.75 of the base.
* ``grid``: ``--sweep point power=2,4,8,12 bandwidth=10,20,50,100,200,400
  age=frames,continuous allocation=equal,weighted geometries=4000`` (96 settings);
  warm <= 0.27.
* ``1m``: one setting of 1,000,000 geometries; warm <= 0.60, and a peak resident memory
  of at most 1 GiB.

Each run is reported as its wall time, its CPU time (user + system of the sweep's process
and the processes it waited for, from ``os.wait4`` of that one process, in a small
launcher process of its own), its peak resident memory (``ru_maxrss`` of the same call:
the largest of those processes) and the
share of the machine's CPU time the hypervisor took from this virtual machine while it
ran (``steal`` in ``/proc/stat``): on a shared host the wall time drifts with that steal,
the CPU time much less, so a change that moves both is a change of the code. At the end,
per kind (cold, warm) and measure (wall, CPU, peak memory): each side's mean and range,
and the ratio this/base as the geometric mean of the rounds' paired ratios (a round's
i-th run of one side against the other's) with its range and, from two rounds on, a 95%
interval (Student's t over the paired log ratios); then whether the two sides wrote the
same bytes (every output file, in every folder, but the top ``config.json``, which names
its folder).

Arguments after ``--`` go to both sweeps (default: the preset's, or the default sweep).
Measure alone: nothing else running beside a timing.
"""

from __future__ import annotations

import argparse
import dataclasses
import filecmp
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: The command a side runs (``--out DIR`` and the sweep's arguments follow).
SWEEP_COMMAND = [sys.executable, "-m", "scjax.sweep"]

GRID = ["--sweep", "point", "power=2,4,8,12", "bandwidth=10,20,50,100,200,400",
        "age=frames,continuous", "allocation=equal,weighted", "geometries=4000"]


@dataclasses.dataclass(frozen=True)
class Preset:
    """One figure of the issue: the sweep's arguments, target ratios this/base by kind
    (``{"warm": 0.68}``) and the most peak resident memory a run may take (MiB)."""

    args: tuple[str, ...]
    targets: dict
    max_rss_mib: float | None = None


PRESETS = {
    "default": Preset((), {"warm": 0.68, "cold": 0.75}),
    "grid": Preset(tuple(GRID), {"warm": 0.27}),
    "1m": Preset(("--sweep", "point", "geometries=1000000"), {"warm": 0.60},
                 max_rss_mib=1024.0),
}

KINDS = ("cold", "warm")
MEASURES = (("wall", "s"), ("cpu", "s"), ("rss", "MiB"))


@dataclasses.dataclass(frozen=True)
class Run:
    """One sweep process: wall and CPU seconds, peak resident MiB, steal share."""

    wall: float
    cpu: float
    rss: float
    steal: float

    def text(self) -> str:
        return (f"{self.wall:6.2f} s (cpu {self.cpu:5.2f} s, {self.rss:6.0f} MiB, "
                f"steal {100 * self.steal:3.0f}%)")


@dataclasses.dataclass(frozen=True)
class Ratio:
    """The ratio this/base of paired runs: geometric mean, range, 95% interval (NaN with
    fewer than two pairs)."""

    mean: float
    low: float
    high: float
    min: float
    max: float
    n: int

    def text(self) -> str:
        interval = (f", 95% {self.low:.3f}-{self.high:.3f}" if self.n >= 2 else "")
        return f"{self.mean:.3f} (range {self.min:.3f}-{self.max:.3f}{interval}, {self.n} pairs)"


def ratio(base: list[float], this: list[float]) -> Ratio:
    """The ratio this/base of the pairs ``(base[i], this[i])``: the geometric mean of the
    paired ratios, their range, and the 95% Student-t interval of the mean log ratio
    (exponentiated). Raises ValueError for unpaired or non-positive figures."""
    if len(base) != len(this) or not base:
        raise ValueError(f"{len(base)} base and {len(this)} figures: not paired")
    if min(base) <= 0 or min(this) <= 0:
        raise ValueError("a ratio of non-positive figures")
    logs = [math.log(t / b) for b, t in zip(base, this, strict=True)]
    n = len(logs)
    mean = statistics.fmean(logs)
    if n >= 2:
        from scipy import stats as sps

        half = sps.t.ppf(0.975, n - 1) * statistics.stdev(logs) / math.sqrt(n)
        low, high = math.exp(mean - half), math.exp(mean + half)
    else:
        low = high = float("nan")
    return Ratio(math.exp(mean), low, high, math.exp(min(logs)), math.exp(max(logs)), n)


def _steal_jiffies() -> tuple[int, int] | None:
    """(steal, total) CPU jiffies of the machine so far, from ``/proc/stat`` (None where
    there is none)."""
    try:
        with open("/proc/stat") as f:
            fields = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    return (fields[7] if len(fields) > 7 else 0), sum(fields[:8])


def _rss_mib(maxrss: int) -> float:
    """``ru_maxrss`` in MiB (kilobytes on Linux, bytes on macOS)."""
    return maxrss / (2**20 if sys.platform == "darwin" else 2**10)


#: Runs the command given after the report's path in a process of its own and writes
#: ``wall user system maxrss`` of it there (``os.wait4`` on that one process). Linux
#: counts in a process's peak the memory of the process it was forked from, up to its
#: ``exec``: measured from this small launcher that floor is the launcher's few MiB, not
#: the whole benchmark's (``/usr/bin/time`` does the same).
_LAUNCHER = """
import os, sys, time
t0 = time.perf_counter()
pid = os.fork()
if pid == 0:
    try:
        os.execvp(sys.argv[2], sys.argv[2:])
    finally:
        os._exit(127)
_, status, ru = os.wait4(pid, 0)
wall = time.perf_counter() - t0
with open(sys.argv[1], "w") as f:
    f.write(f"{wall!r} {ru.ru_utime!r} {ru.ru_stime!r} {ru.ru_maxrss}")
code = os.waitstatus_to_exitcode(status)
sys.exit(code if code >= 0 else 128 - code)
"""


def _sweep(tree: Path, cache: Path, out: Path, args: list[str]) -> Run:
    """One sweep process in ``tree``, measured alone (:data:`_LAUNCHER`; steal NaN where
    the machine does not report it)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["SCJAX_CACHE_DIR"] = str(cache)
    shutil.rmtree(out, ignore_errors=True)
    with tempfile.TemporaryDirectory(prefix="scjax_ab_run_") as tmp:
        report = Path(tmp) / "usage"
        steal0 = _steal_jiffies()
        proc = subprocess.run([sys.executable, "-S", "-c", _LAUNCHER, str(report),
                               *SWEEP_COMMAND, *args, "--out", str(out)], cwd=tree, env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        steal1 = _steal_jiffies()
        if proc.returncode != 0:
            text = proc.stderr.decode(errors="replace")
            sys.exit(f"ab.py: the sweep in {tree} failed (exit {proc.returncode}):\n"
                     f"{text[-2000:]}")
        wall, user, system, maxrss = report.read_text().split()
    steal = float("nan")
    if steal0 is not None and steal1 is not None and steal1[1] > steal0[1]:
        steal = (steal1[0] - steal0[0]) / (steal1[1] - steal0[1])
    return Run(float(wall), float(user) + float(system), _rss_mib(int(maxrss)), steal)


def _differing_outputs(a: Path, b: Path) -> list[str]:
    """Output files (relative paths, every folder) whose bytes differ between the two
    folders or that only one has; the top ``config.json`` aside."""
    files = {p.relative_to(root).as_posix() for root in (a, b) if root.is_dir()
             for p in root.rglob("*") if p.is_file()}
    return sorted(n for n in files if n != "config.json"
                  and not ((a / n).is_file() and (b / n).is_file()
                           and filecmp.cmp(a / n, b / n, shallow=False)))


def _parse(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    """The options and the sweep's arguments (after ``--``, else the preset's)."""
    sweep_args: list[str] | None = None
    if "--" in argv:
        cut = argv.index("--")
        argv, sweep_args = argv[:cut], argv[cut + 1:]
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    base = parser.add_mutually_exclusive_group(required=True)
    base.add_argument("--base", help="git revision to compare against (a temporary worktree)")
    base.add_argument("--base-tree", type=Path, help="a checkout to run as the base")
    parser.add_argument("--preset", choices=sorted(PRESETS),
                        help="one of the issue's figures, with its sweep and targets")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds (>= 1)")
    parser.add_argument("--warm", type=int, default=1, help="warm runs per side and round")
    opts = parser.parse_args(argv)
    if opts.rounds < 1 or opts.warm < 0:
        parser.error(f"--rounds must be >= 1 and --warm >= 0, got {opts.rounds}, {opts.warm}")
    if opts.preset is not None and sweep_args is not None:
        parser.error(f"--preset {opts.preset} names its own sweep: give it or arguments "
                     "after --, not both")
    if opts.preset is not None and opts.warm < 1 and "warm" in PRESETS[opts.preset].targets:
        parser.error(f"--preset {opts.preset}'s target is a warm run: --warm must be >= 1")
    if opts.base_tree is not None and not (opts.base_tree / "scjax").is_dir():
        parser.error(f"--base-tree={opts.base_tree}: not a checkout of scjax")
    if sweep_args is None:
        sweep_args = list(PRESETS[opts.preset].args) if opts.preset else []
    return opts, sweep_args


def _summary(times: dict, preset: Preset | None, base_name: str) -> list[str]:
    """The closing lines: per kind and measure each side's mean (range) and the ratio."""
    lines = []
    for kind in KINDS:
        if not times["base", kind]:
            continue
        for measure, unit in MEASURES:
            b = [getattr(run, measure) for run in times["base", kind]]
            t = [getattr(run, measure) for run in times["this", kind]]
            r = ratio(b, t)
            line = (f"{kind} {measure}: base {base_name} {statistics.fmean(b):.2f} {unit} "
                    f"({min(b):.2f}-{max(b):.2f}) -> this {statistics.fmean(t):.2f} {unit} "
                    f"({min(t):.2f}-{max(t):.2f}); ratio {r.text()}")
            target = preset.targets.get(kind) if preset and measure == "wall" else None
            if target is not None:
                line += (f"; target <= {target}: "
                         + ("met" if r.mean <= target else "not met")
                         + (f" (interval's upper end {'below' if r.high <= target else 'above'})"
                            if r.n >= 2 else ""))
            if preset and preset.max_rss_mib and measure == "rss":
                line += (f"; at most {preset.max_rss_mib:.0f} MiB: "
                         + ("met" if max(t) <= preset.max_rss_mib else "not met"))
            lines.append(line)
    return lines


def main(argv: list[str] | None = None) -> int:
    opts, sweep_args = _parse(sys.argv[1:] if argv is None else argv)
    preset = PRESETS[opts.preset] if opts.preset else None
    with tempfile.TemporaryDirectory(prefix="scjax_ab_") as tmp:
        tmp = Path(tmp)
        worktree = None
        if opts.base_tree is not None:
            base_tree, base_name = opts.base_tree.resolve(), str(opts.base_tree)
        else:
            rev = subprocess.run(["git", "rev-parse", "--verify", "--quiet",
                                  opts.base + "^{commit}"], cwd=ROOT, capture_output=True,
                                 text=True)
            if rev.returncode != 0:
                sys.exit(f"ab.py: --base={opts.base}: not a revision of {ROOT}")
            base_tree = worktree = tmp / "base"
            base_name = opts.base
            subprocess.run(["git", "worktree", "add", "--detach", "--quiet", str(base_tree),
                            rev.stdout.strip()], cwd=ROOT, check=True)
        try:
            sides = {"base": base_tree, "this": ROOT}
            times = {(side, kind): [] for side in sides for kind in KINDS}
            for r in range(opts.rounds):
                order = list(sides) if r % 2 == 0 else list(sides)[::-1]
                for side in order:
                    tree = sides[side]
                    cache = tmp / f"cache-{side}-{r}"
                    out = tmp / f"out-{side}"
                    times[side, "cold"].append(_sweep(tree, cache, out, sweep_args))
                    for _ in range(opts.warm):
                        times[side, "warm"].append(_sweep(tree, cache, out, sweep_args))
                    shutil.rmtree(cache, ignore_errors=True)
                    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
                    print(f"round {r + 1} {side:4s} cold {times[side, 'cold'][-1].text()}"
                          + "".join("  warm " + t.text() for t in
                                    times[side, "warm"][len(times[side, "warm"]) - opts.warm:])
                          + f"  (load {load})", flush=True)
            for line in _summary(times, preset, base_name):
                print(line)
            differ = _differing_outputs(tmp / "out-base", tmp / "out-this")
            print("outputs: the same bytes" if not differ
                  else "outputs differ: " + ", ".join(differ))
        finally:
            if worktree is not None:
                subprocess.run(["git", "worktree", "remove", "--force", str(worktree)],
                               cwd=ROOT, check=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
