"""Start-up: the persistent compilation cache (``scjax.enable_cache``) and lazy imports.

Each check runs in a fresh interpreter (``subprocess``): the cache is per process and is
opened once, and ``sys.modules`` must not see what this test process already imported.
The cache's hits are read from JAX's own monitoring events
(``/jax/compilation_cache/cache_hits``, recorded in ``jax/_src/compiler.py``).
"""

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from scjax import _cache, _files

ROOT = Path(__file__).resolve().parents[1]

# A small jitted computation; prints the cache hits it saw and its result's bytes.
_PROGRAM = r"""
import json, sys
import jax, jax.numpy as jnp
import numpy as np
hits = []
jax.monitoring.register_event_listener(
    lambda name, **kw: hits.append(name) if name == "/jax/compilation_cache/cache_hits" else None)
import scjax
if sys.argv[1] == "on":
    first = scjax.enable_cache()
    again = scjax.enable_cache()          # idempotent: same directory, nothing redone
    assert first == again, (first, again)
jax.config.update("jax_enable_x64", True)

@jax.jit
def f(x):
    return jnp.sin(x) * jnp.exp(-x) + jnp.cumsum(x) / 7.0

x = jnp.linspace(0.0, 3.0, 101)
out = np.asarray(f(x))
print(json.dumps({"hits": len(hits), "bytes": out.tobytes().hex(),
                  "dir": str(first) if sys.argv[1] == "on" else None}))
"""


def _run(mode, env_extra, tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in (_cache.ENV_VAR, "XDG_CACHE_HOME")}
    env["HOME"] = str(tmp_path / "home")  # never the user's real cache
    env["PYTHONPATH"] = str(ROOT)
    env["JAX_PLATFORMS"] = "cpu"
    env.update(env_extra)
    proc = subprocess.run([sys.executable, "-c", _PROGRAM, mode], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1]), proc.stderr


def test_second_fresh_process_loads_from_cache_and_results_are_identical(tmp_path):
    cache = tmp_path / "cache"
    env = {_cache.ENV_VAR: str(cache)}
    cold, _ = _run("on", env, tmp_path)
    assert cold["hits"] == 0
    assert cold["dir"] == str(cache)
    files = sorted(p.name for p in cache.iterdir())
    assert files, "nothing was written to the cache"
    warm, _ = _run("on", env, tmp_path)
    assert warm["hits"] >= 1
    assert sorted(p.name for p in cache.iterdir()) == files  # nothing new compiled
    plain, _ = _run("off", env, tmp_path)
    assert plain["hits"] == 0
    assert cold["bytes"] == warm["bytes"] == plain["bytes"]


def _payload(data: bytes) -> bytes:
    """JAX's bytes in an entry :class:`~scjax._cache.AtomicFileCache` wrote (its digest checked)."""
    assert data.startswith(_cache.ENTRY_FORMAT)
    digest, _, value = data[len(_cache.ENTRY_FORMAT):].partition(b"\n")
    assert digest == hashlib.sha256(value).hexdigest().encode()
    return value


def test_a_truncated_entry_is_one_line_a_miss_and_is_written_again(tmp_path):
    """An entry cut short (a disk error, or an older scjax's writer killed mid-write): the
    next run says so in one line, compiles again, rewrites the entry whole, and the run
    after that loads it without a word."""
    cache = tmp_path / "cache"
    env = {_cache.ENV_VAR: str(cache)}
    cold, _ = _run("on", env, tmp_path)
    whole = {p.name: p.read_bytes() for p in cache.iterdir() if p.is_file()}
    assert whole and all(name.endswith(_cache.ENTRY_SUFFIX) for name in whole)
    for name, data in whole.items():
        (cache / name).write_bytes(data[: len(data) // 2])
    healed, err = _run("on", env, tmp_path)
    assert "persistent compilation cache" not in err, err
    assert len(err.strip().splitlines()) == 1 and "damaged cache entry" in err, err
    assert healed["hits"] == 0 and healed["bytes"] == cold["bytes"]
    # Rewritten whole (the same program decompresses to the same executable).
    from jax._src import compilation_cache as cc
    for name, data in whole.items():
        assert len(cc.decompress_executable(_payload((cache / name).read_bytes()))) == len(
            cc.decompress_executable(_payload(data)))
    warm, err = _run("on", env, tmp_path)
    assert warm["hits"] >= 1 and err.strip() == "", err
    assert sorted(p.name for p in cache.iterdir() if p.is_file()) == sorted(whole)  # no temporary


def _codec():
    from jax._src import compilation_cache as cc
    return cc.compress_executable, cc.decompress_executable


def test_atomic_cache_put_is_whole_or_nothing(tmp_path, monkeypatch, capsys):
    compress, decompress = _codec()
    store = _cache.AtomicFileCache(tmp_path, decompress)
    value = compress(b"executable" * 1000)
    entry = tmp_path / f"k{_cache.ENTRY_SUFFIX}"
    real_replace = os.replace

    def check_then_replace(src, dst):
        assert not entry.exists()                       # nobody could read a partial entry
        assert _payload(Path(src).read_bytes()) == value  # the temporary is complete
        real_replace(src, dst)

    monkeypatch.setattr(_cache.os, "replace", check_then_replace)
    store.put("k", value)
    assert store.get("k") == value
    store.put("k", compress(b"other"))                  # an entry is never overwritten
    assert store.get("k") == value

    def failing_replace(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(_cache.os, "replace", failing_replace)
    monkeypatch.setattr(_files, "_warned", set())
    store.put("j", value)                               # a full disk: one line, no raise
    store.put("i", value)
    assert sorted(p.name for p in tmp_path.iterdir()) == [entry.name]  # no temp, no "j"
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "No space left on device" in err[0], err


def test_atomic_cache_get_drops_a_damaged_entry(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(_files, "_warned", set())
    compress, decompress = _codec()
    store = _cache.AtomicFileCache(tmp_path, decompress)
    assert store.get("missing") is None
    good = compress(b"x" * 5000)
    store.put("bad", good)
    whole = (tmp_path / f"bad{_cache.ENTRY_SUFFIX}").read_bytes()
    (tmp_path / f"bad{_cache.ENTRY_SUFFIX}").write_bytes(whole[:-7])
    (tmp_path / f"junk{_cache.ENTRY_SUFFIX}").write_bytes(b"not compressed at all")
    (tmp_path / f"raw{_cache.ENTRY_SUFFIX}").write_bytes(good)  # JAX's own layout: no digest
    assert store.get("bad") is None and store.get("junk") is None and store.get("raw") is None
    assert list(tmp_path.iterdir()) == []
    err = capsys.readouterr().err.splitlines()  # an older scjax's entry: no word of it
    assert len(err) == 1 and "damaged cache entry" in err[0], err
    store.put("bad", good)
    assert store.get("bad") == good
    with pytest.raises(ValueError, match="key"):
        store.get("")


def test_xdg_cache_home_is_the_default_location(tmp_path):
    xdg = tmp_path / "xdg"
    out, _ = _run("on", {"XDG_CACHE_HOME": str(xdg)}, tmp_path)
    assert out["dir"] == str(xdg / "scjax" / "jax")
    assert any((xdg / "scjax" / "jax").iterdir())


def test_unusable_directory_warns_once_and_runs_on(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    out, err = _run("on", {_cache.ENV_VAR: str(blocker / "cache")}, tmp_path)
    assert out["dir"] == "None"
    lines = [ln for ln in err.splitlines() if "compilation cache off" in ln]
    assert len(lines) == 1 and str(blocker / "cache") in lines[0]
    plain, _ = _run("off", {}, tmp_path)
    assert out["bytes"] == plain["bytes"]


def test_cache_dir_precedence(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.delenv(_cache.ENV_VAR, raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    assert _cache.cache_dir() == tmp_path / ".cache" / "scjax" / "jax"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/ignored")  # XDG: relative is invalid
    assert _cache.cache_dir() == tmp_path / ".cache" / "scjax" / "jax"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "x"))
    assert _cache.cache_dir() == tmp_path / "x" / "scjax" / "jax"
    monkeypatch.setenv(_cache.ENV_VAR, str(tmp_path / "env"))
    assert _cache.cache_dir() == tmp_path / "env"
    assert _cache.cache_dir(tmp_path / "arg") == tmp_path / "arg"


# --- lazy imports ---------------------------------------------------------------------

_IMPORTS = r"""
import json, sys
import numpy as np
from scjax.sweep import cli
try:
    cli.main(["--help"])
except SystemExit:
    pass
seen = {"help": [m for m in ("cvxpy", "matplotlib") if m in sys.modules]}
import scjax.allocation, scjax.sweep.pipeline, scjax.sweep.outputs, scjax.sweep.figures
import scjax.sweep.tables
from scjax.allocation import allocate, min_bandwidth_hz
gain = np.array([[1e-9, 3e-10], [2e-9, 5e-10]])
for scheme in ("TWF", "C-AOL"):
    allocate(scheme, gain_linear=gain, tx_power_mw=8.0, bandwidth_hz=2e8)
min_bandwidth_hz("TWF", gain_linear=gain, tx_power_mw=8.0, alpha_target=0.1)
seen["jax_solver"] = [m for m in ("cvxpy", "matplotlib") if m in sys.modules]
seen["after_figure_module"] = [m for m in ("matplotlib",) if m in sys.modules]
allocate("TWF", gain_linear=gain, tx_power_mw=8.0, bandwidth_hz=2e8, solver="cvxpy")
seen["cvxpy_solver"] = [m for m in ("cvxpy",) if m in sys.modules]
print(json.dumps(seen))
"""


def test_cvxpy_and_matplotlib_are_imported_only_when_used():
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-c", _IMPORTS], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    seen = json.loads(proc.stdout.strip().splitlines()[-1])
    assert seen == {"help": [], "jax_solver": [], "after_figure_module": [],
                    "cvxpy_solver": ["cvxpy"]}


@pytest.mark.parametrize("module", ["cvxpy", "matplotlib"])
def test_help_imports_neither_cvxpy_nor_matplotlib(module):
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-X", "importtime", "-m", "scjax.sweep", "--help"],
                          env=env, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    imported = [ln.rsplit("|", 1)[-1].strip() for ln in proc.stderr.splitlines()
                if ln.startswith("import time:")]
    assert "scjax.sweep.cli" in imported  # the trace is read at all
    assert not [m for m in imported if m.split(".")[0] == module]


# --- fast_compile ---------------------------------------------------------------------

_FAST = r"""
import json, os, sys
import scjax
first = scjax.fast_compile()
again = scjax.fast_compile()  # the flag is there now: nothing added twice
import jax, jax.numpy as jnp
jax.jit(lambda x: x + 1)(1.0)
late = scjax.fast_compile()   # the backend has started: too late, nothing changed
print(json.dumps({"first": first, "again": again, "late": late,
                  "flags": os.environ.get("XLA_FLAGS", "")}))
"""


@pytest.mark.parametrize("user_flags, added", [
    ("", True),
    ("--xla_cpu_enable_fast_math=false", True),
    ("--xla_backend_optimization_level=2", False),  # the user's level wins
])
def test_fast_compile_sets_the_flag_once_and_never_overrides_the_user(user_flags, added):
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu", XLA_FLAGS=user_flags)
    proc = subprocess.run([sys.executable, "-c", _FAST], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["first"] is added and out["again"] is False and out["late"] is False
    expected = f"{user_flags} {_cache.FAST_COMPILE_FLAG}".strip() if added else user_flags
    assert out["flags"] == expected


# --- a damaged entry never gives a wrong result nor a crash ----------------------------

_FLIPS = r"""
import hashlib, json, sys
from pathlib import Path
import jax, jax.numpy as jnp, numpy as np
import scjax
from scjax import _cache

warned = []
_cache.warn_damaged = lambda path, reason: warned.append(reason)
cache = scjax.enable_cache(sys.argv[1])

def f(x):
    return jnp.sin(x) * jnp.exp(-x) + jnp.cumsum(x) / 7.0

x = jnp.linspace(0.0, 3.0, 101, dtype=jnp.float32)
before = set(cache.glob("*" + _cache.ENTRY_SUFFIX))  # linspace's programs
good = np.asarray(jax.jit(f)(x)).tobytes()
path, = set(cache.glob("*" + _cache.ENTRY_SUFFIX)) - before
original = path.read_bytes()
size = len(original)
rng = np.random.default_rng(1)
# the header (format line, digest) and JAX's zlib header, the stream, its Adler-32
offsets = sorted(set(range(0, 48)) | set(rng.integers(48, size - 16, 30).tolist())
                 | set(range(size - 16, size)))
wrong = []
for i, offset in enumerate(offsets):
    data = bytearray(original)
    data[offset] ^= 1 << (i % 8)
    path.write_bytes(bytes(data))
    jax.clear_caches()  # JAX's in-memory caches: the next call reads the file
    before = len(warned)
    if np.asarray(jax.jit(f)(x)).tobytes() != good:
        wrong.append(offset)
    now = path.read_bytes()  # replaced: whole, its digest right (its compile time differs)
    digest, _, value = now[len(_cache.ENTRY_FORMAT):].partition(b"\n")
    if len(warned) != before + 1 or digest != hashlib.sha256(value).hexdigest().encode():
        wrong.append(("not caught once and replaced", offset))
print(json.dumps({"tried": len(offsets), "size": size, "wrong": wrong}))
"""


def test_a_flipped_bit_anywhere_in_a_jax_cache_entry_is_caught_before_it_is_loaded(tmp_path):
    # JAX's zlib stream has only an Adler-32 (its zstd frames none): without the digest a
    # flipped bit can decompress into another executable. In a subprocess: it could crash.
    env = {k: v for k, v in os.environ.items() if k != _cache.ENV_VAR}
    env.update(PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu", HOME=str(tmp_path / "home"))
    proc = subprocess.run([sys.executable, "-c", _FLIPS, str(tmp_path / "cache")], env=env,
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["tried"] > 85 and out["wrong"] == [], out
    assert "persistent compilation cache" not in proc.stderr, proc.stderr[-3000:]


_FULL = r"""
import os, sys, tempfile
from scjax.sweep.cli import main

cache, real_mkstemp = os.environ["SCJAX_CACHE_DIR"], tempfile.mkstemp

def full(*args, dir=None, **kw):  # the cache's disk is full; the output's is not
    if dir is not None and str(dir).startswith(cache):
        raise OSError(28, "No space left on device")
    return real_mkstemp(*args, dir=dir, **kw)

tempfile.mkstemp = full
sys.exit(main(sys.argv[1:]))
"""


def test_a_full_disk_under_the_cache_is_one_line(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != _cache.ENV_VAR}
    env.update(PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu", HOME=str(tmp_path / "home"),
               **{_cache.ENV_VAR: str(tmp_path / "cache")})
    args = ["geometries=20", "coverage_samples=32", "bootstrap=20", "power=8",
            "bandwidth=200", "--sweep", "point", "--quiet", "--out", str(tmp_path / "out")]
    proc = subprocess.run([sys.executable, "-c", _FULL, *args], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    warnings = [ln for ln in proc.stderr.splitlines()
                if "warning" in ln.lower() and "AP table" not in ln]  # the clamp note is the table's
    assert len(warnings) == 1 and "No space left on device" in warnings[0], proc.stderr
