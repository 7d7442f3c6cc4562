"""The XLA programs the default sweep compiles: one per distinct computation, and as many
for six settings as for one (shapes are fixed across settings and scene sizes).

Each count comes from a fresh interpreter (the jit caches are per process) run with
``--no-cache`` (so every program is compiled, not loaded) and JAX's compile log
(``JAX_LOG_COMPILES``: one "Compiling" record per program).
"""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: Programs the default sweep compiles (documented in docs/design.md, "Invariants"): 15 of
#: the project's kernels (the allocation kernel of TWF, of TWD and the one C-AOL and
#: SmartCooper share, No Fusion needing none; min_bandwidth_units for its three rules; the
#: scene stage's keys, sampler, link gain, coverage scores and blockage test; delivery
#: twice, compressed and not; the AP-table join's per-link and per-geometry kernels) and 2
#: of JAX's own (staging of host values). Counted on the
#: serial executor: on threads a kernel two threads meet first is compiled once (one jit;
#: hence the chunk keys are one program rather than JAX's per-operation ones), but JAX's
#: own staging programs can, rarely, be compiled twice.
DEFAULT_SWEEP_PROGRAMS = 17


def _programs(tmp_path, *overrides):
    env = dict(os.environ, JAX_LOG_COMPILES="1", JAX_PLATFORMS="cpu")
    tmp_path.mkdir(parents=True, exist_ok=True)
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "scjax.sweep", "geometries=400", *overrides, "--no-cache",
         "--executor", "serial", "--out", str(out)], cwd=tmp_path, env=env,
        capture_output=True, text=True,
        timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return sorted(line.split("Compiling ", 1)[1].split(" ")[0]
                  for line in proc.stderr.splitlines() if "Compiling " in line)


def test_default_sweep_compiles_at_most_the_documented_programs(tmp_path):
    programs = _programs(tmp_path)
    assert len(programs) <= DEFAULT_SWEEP_PROGRAMS, programs
    # no single-operation program from a jnp call outside a jit
    assert not [p for p in programs if p.startswith(("jit(_where", "jit(sum", "jit(arccos"))]


def test_more_settings_compile_no_more_programs(tmp_path):
    one = _programs(tmp_path / "one", "--sweep", "point", "power=8")
    six = _programs(tmp_path / "six", "--sweep", "point", "power=2,4,6,8,10,12",
                    "bandwidth=100,200")
    assert six == one, (one, six)


def test_fast_compile_changes_no_byte(tmp_path):
    """The command line compiles at XLA's backend optimisation level 1 (scjax.fast_compile);
    at the default level 2, set by the user, the outputs are the same bytes."""
    def run(out, flags):
        env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS=flags)
        proc = subprocess.run(
            [sys.executable, "-m", "scjax.sweep", "--sweep", "point", "geometries=400",
             "power=4,8", "--no-cache", "--out", str(out)], cwd=tmp_path, env=env,
            capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-2000:]
        return {p.name: p.read_bytes() for p in sorted(out.iterdir())}

    fast = run(tmp_path / "fast", "")
    default = run(tmp_path / "default", "--xla_backend_optimization_level=2")
    assert fast == default
