"""The kernels' whole executables on disk (``scjax._jit.cached_jit``): a warm start neither
traces nor lowers, the signature covers everything a trace reads, and the results are the
bytes ``jax.jit`` gives.

A trace is counted by a side effect of the traced Python function (it runs only when
JAX traces it); "a new process" is a new :class:`~scjax._jit.CachedJit` of the same
function (its in-memory table empty), and, at the end, a new interpreter running a sweep.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scjax import _cache, _files, _jit, channel
from scjax.channel import ChannelConfig

ROOT = Path(__file__).resolve().parents[1]
TRACES: list[str] = []


def _kernel(x, y, *, n: int, scale: float = 2.0):
    TRACES.append("kernel")
    return {"sum": jnp.sin(x) * n + y.sum(-1, keepdims=True), "scaled": x * scale}


def _fresh(fun):
    """A new function object with ``fun``'s code, module and name: JAX's own caches, keyed
    by the function object, have never seen it (as in a new process), while the
    executable's signature names the same kernel."""
    new = type(fun)(fun.__code__, fun.__globals__, fun.__name__, fun.__defaults__,
                    fun.__closure__)
    new.__kwdefaults__ = fun.__kwdefaults__
    new.__qualname__, new.__module__ = fun.__qualname__, fun.__module__
    return new


@dataclasses.dataclass(frozen=True)
class _Config:
    gain: float
    reading: object = None


def _configured(x, config: _Config):
    TRACES.append("configured")
    return x * config.gain


def _reading_one(x):
    return x + 1.0


def _make(fun=_kernel, **statics):
    """A CachedJit of a fresh copy of ``fun``: what a new process holds."""
    return _jit.CachedJit(_fresh(fun), **statics)


def _jax_cache(directory: Path | None) -> None:
    """JAX's persistent cache at ``directory`` (None: off), re-opened for this process."""
    from jax._src import compilation_cache as cc

    cc.reset_cache()
    jax.config.update("jax_enable_compilation_cache", directory is not None)
    if directory is not None:
        jax.config.update("jax_compilation_cache_dir", str(directory))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    # JAX's own persistent cache off: a program another test compiled would come back
    # from it (see test_an_executable_jax_loaded_from_its_cache_is_not_written)
    before = (jax.config.jax_enable_compilation_cache, jax.config.jax_compilation_cache_dir)
    _jax_cache(None)
    monkeypatch.setitem(_jit._STATE, "dir", tmp_path / "executables")
    TRACES.clear()
    yield tmp_path / "executables"
    from jax._src import compilation_cache as cc

    cc.reset_cache()
    jax.config.update("jax_enable_compilation_cache", before[0])
    jax.config.update("jax_compilation_cache_dir", before[1])
    if before[0] and before[1]:
        _cache._install(cc, Path(before[1]))


def _args():
    x = jnp.linspace(0.0, 3.0, 24, dtype=jnp.float32).reshape(4, 6)
    return x, np.arange(24, dtype=np.float32).reshape(4, 6)


def _bytes(tree) -> list[bytes]:
    return [np.asarray(leaf).tobytes() for leaf in jax.tree.leaves(tree)]


def test_off_it_is_jax_jit_and_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.setitem(_jit._STATE, "dir", None)
    TRACES.clear()
    f = _make(static_argnames=("n",))
    x, y = _args()
    out = f(x, y, n=3)
    assert _bytes(out) == _bytes(jax.jit(_kernel, static_argnames=("n",))(x, y, n=3))
    assert f.lower(x, y, n=3).compile() is not None  # jax.jit's attributes pass through
    assert not any(tmp_path.iterdir())


def test_a_new_process_loads_the_executable_without_tracing(cache_dir):
    x, y = _args()
    first = _make(static_argnames=("n",))(x, y, n=3)
    assert TRACES == ["kernel"] and len(list(cache_dir.glob("*.xla"))) == 1
    second = _make(static_argnames=("n",))(x, y, n=3)  # a new in-memory table: from disk
    again = _make(static_argnames=("n",))(x, y, n=3)
    assert TRACES == ["kernel"]
    reference = jax.jit(_kernel, static_argnames=("n",))(x, y, n=3)
    assert _bytes(first) == _bytes(second) == _bytes(again) == _bytes(reference)
    assert jax.tree.structure(second) == jax.tree.structure(reference)


@pytest.mark.parametrize("change", ["static", "default_static", "shape", "dtype", "weak_type",
                                    "x64", "code"])
def test_every_input_of_the_trace_is_in_the_signature(cache_dir, monkeypatch, change):
    x, y = _args()
    call = dict(n=3)
    _make(static_argnames=("n", "scale"))(x, y, **call)
    assert TRACES == ["kernel"]
    if change == "static":
        call = dict(n=4)
    elif change == "default_static":
        call = dict(n=3, scale=2.5)
    elif change == "shape":
        x, y = x[:2], y[:2]
    elif change == "dtype":
        y = y.astype(np.int32)
    elif change == "weak_type":
        x = 1.5  # a Python float: a weakly typed scalar, not an f32 array
    elif change == "code":  # another version of scjax's sources (or of jax, the CPU...)
        monkeypatch.setitem(_jit._STATE, "host", _jit._host() + "\nchanged")
    if change == "x64":  # the same arguments, another trace context
        with jax.enable_x64(True):
            _make(static_argnames=("n", "scale"))(x, y, **call)
    else:
        _make(static_argnames=("n", "scale"))(x, y, **call)
    assert TRACES == ["kernel", "kernel"], change  # traced again, not loaded
    assert len(list(cache_dir.glob("*.xla"))) == 2


def test_a_dataclass_static_counts_by_every_field_and_a_module_function_by_name(cache_dir):
    x = jnp.ones(5)
    f = functools.partial(_make, _configured, static_argnames=("config",))
    assert float(f()(x, _Config(2.0))[0]) == 2.0
    assert float(f()(x, _Config(3.0))[0]) == 3.0  # another field value: another program
    f()(x, _Config(2.0, _reading_one))
    f()(x, _Config(2.0, _reading_one))  # a module-level function: on disk, loaded
    assert TRACES == ["configured"] * 3
    assert len(list(cache_dir.glob("*.xla"))) == 3


def test_a_static_no_text_identifies_is_kept_in_memory_only(cache_dir):
    x = jnp.ones(5)
    offset = 4.0
    config = _Config(2.0, lambda v: v + offset)  # a closure: its repr shows an address
    out = _make(_configured, static_argnames=("config",))(x, config)
    assert float(out[0]) == 2.0 and TRACES == ["configured"]
    assert not cache_dir.exists() or not list(cache_dir.glob("*.xla"))


@pytest.mark.parametrize("damage", ["truncated", "garbage", "another_signature"])
def test_a_damaged_or_foreign_file_is_compiled_again_and_rewritten(cache_dir, damage):
    x, y = _args()
    good = _make(static_argnames=("n",))(x, y, n=3)
    _make(static_argnames=("n",))(x, y, n=4)
    paths = sorted(cache_dir.glob("*.xla"), key=os.path.getmtime)
    target, other = paths
    if damage == "truncated":
        target.write_bytes(target.read_bytes()[:200])
    elif damage == "garbage":
        target.write_bytes(b"scjax-executable/1\n" + b"\0" * 64)
    else:  # a whole, valid file under another signature's name (a hash collision)
        target.write_bytes(other.read_bytes())
    TRACES.clear()
    out = _make(static_argnames=("n",))(x, y, n=3)
    assert TRACES == ["kernel"] and _bytes(out) == _bytes(good)
    TRACES.clear()
    _make(static_argnames=("n",))(x, y, n=3)  # rewritten whole: loaded now
    assert TRACES == []


def test_an_executable_jax_loaded_from_its_cache_is_not_written(cache_dir, tmp_path):
    # XLA's CPU backend serialises an executable JAX loaded from its persistent cache
    # without its code: such a file loads, then fails to run ("Function ... not found").
    _jax_cache(tmp_path / "jax")
    x, y = _args()
    first = _make(static_argnames=("n",))(x, y, n=3)  # compiled here: written
    (written,) = cache_dir.glob("*.xla")
    written.unlink()
    again = _make(static_argnames=("n",))(x, y, n=3)  # JAX's cache has it: not written
    assert TRACES == ["kernel", "kernel"] and not list(cache_dir.glob("*.xla"))
    third = _make(static_argnames=("n",))(x, y, n=3)  # so it is compiled (loaded) again
    assert _bytes(first) == _bytes(again) == _bytes(third)


def test_a_kernel_jaxs_cache_holds_is_compiled_anew_and_written(cache_dir, tmp_path):
    # after a change to scjax's sources that left a program as it was, JAX's cache (the
    # project's own, _cache.AtomicFileCache) holds it but the executables folder does not:
    # the kernel is compiled anew, JAX's cache passed by, so that it can be written, and
    # the next process loads it without tracing
    from jax._src import compilation_cache as cc

    (tmp_path / "jax").mkdir()
    _jax_cache(tmp_path / "jax")
    assert _cache._install(cc, tmp_path / "jax")
    x, y = _args()
    first = _make(static_argnames=("n",))(x, y, n=3)
    assert list((tmp_path / "jax").glob("*-cache"))  # JAX's cache holds the program
    (written,) = cache_dir.glob("*.xla")
    written.unlink()
    hits = []
    jax.monitoring.register_event_listener(
        lambda event, **_: hits.append(event) if event.endswith("cache_hits") else None)
    again = _make(static_argnames=("n",))(x, y, n=3)
    assert hits == [] and TRACES == ["kernel", "kernel"]  # compiled, not loaded
    assert len(list(cache_dir.glob("*.xla"))) == 1  # so written
    TRACES.clear()
    third = _make(static_argnames=("n",))(x, y, n=3)
    assert TRACES == []
    assert _bytes(first) == _bytes(again) == _bytes(third)
    with _cache.compiling_anew():  # in this thread only, and undone on leaving
        assert _cache._PASSED_BY.on
    assert not _cache._PASSED_BY.on


def test_under_disable_jit_it_runs_eagerly_as_jax_jit_does(cache_dir):
    x, y = _args()
    with jax.disable_jit():
        out = _make(static_argnames=("n",))(x, y, n=3)
    assert not isinstance(out["sum"], jax.core.Tracer) and not cache_dir.exists()


def test_inside_another_kernel_it_is_inlined_not_compiled_apart(cache_dir):
    inner = _make(static_argnames=("n",))

    @jax.jit
    def outer(x, y):
        return inner(x, y, n=2)["sum"] * 2.0

    x, y = _args()
    np.testing.assert_array_equal(outer(x, y), (jnp.sin(x) * 2 + y.sum(-1, keepdims=True)) * 2)
    assert not cache_dir.exists()


# --- compiler options -----------------------------------------------------------------
# XLA's two CPU emitters round the Rician link gains' float32 arithmetic differently in
# the last bit on about a fifth of the links (measured: 4185 of 20000), so the bytes tell
# which one compiled a program.

_RICIAN = ChannelConfig(fading="rician", blockage="los")


def _gain_kernel(key, distance_m):
    return channel._link_gain.__wrapped__(key, distance_m, None, _RICIAN)


def _gain_input():
    return jax.random.key(3), jnp.linspace(5.0, 300.0, 4096, dtype=jnp.float32)


def _with_options(fun):
    return jax.jit(fun, compiler_options=_jit.COMPILER_OPTIONS)


@pytest.mark.parametrize("cache", ["off", "on"])
def test_a_kernel_is_compiled_with_the_options_cache_on_or_off(cache, tmp_path, monkeypatch):
    monkeypatch.setitem(_jit._STATE, "dir", None if cache == "off" else tmp_path)
    x = _gain_input()
    plain, optioned = _bytes(jax.jit(_gain_kernel)(*x)), _bytes(_with_options(_gain_kernel)(*x))
    assert plain != optioned  # else this test could not tell the two apart
    f = _make(_gain_kernel)
    assert _bytes(f(*x)) == optioned
    assert _bytes(f.lower(*x).compile()(*x)) == optioned  # jax.jit's attributes: the same
    assert _bytes(_make(_gain_kernel)(*x)) == optioned  # (loaded from disk when on)
    assert _bytes(channel.link_gain_from_distance(*x, config=_RICIAN)) == optioned


def test_under_vmap_the_options_apply_and_inside_another_jit_the_outer_ones(cache_dir):
    key, d = _gain_input()
    keys, d = jax.random.split(key, 64), d.reshape(64, 64)
    f = _make(_gain_kernel)
    batched = _bytes(jax.vmap(f)(keys, d))
    assert batched == _bytes(_with_options(jax.vmap(_gain_kernel))(keys, d))
    assert batched != _bytes(jax.jit(jax.vmap(_gain_kernel))(keys, d))
    # JAX takes options on top-level programs only: inlined, the kernel is the outer's code
    assert _bytes(jax.jit(lambda k, v: f(k, v))(key, d[0])) == _bytes(
        jax.jit(_gain_kernel)(key, d[0]))


def test_an_option_this_xla_does_not_know_is_dropped_once_for_every_kernel(
        tmp_path, monkeypatch):
    monkeypatch.setitem(_jit._STATE, "dir", None)
    monkeypatch.setitem(_jit._STATE, "options", True)
    monkeypatch.setitem(_jit._STATE, "host", None)
    monkeypatch.setattr(_jit, "COMPILER_OPTIONS", {"xla_scjax_no_such_option": True})
    x = _gain_input()
    first, second = _make(_gain_kernel), _make(_gain_kernel)
    assert _bytes(first(*x)) == _bytes(jax.jit(_gain_kernel)(*x))
    assert _jit._STATE["options"] is False
    assert _bytes(second(*x)) == _bytes(jax.jit(_gain_kernel)(*x))


def test_the_compile_that_drops_an_option_writes_no_file(cache_dir, monkeypatch):
    # its signature text was made with the options: the file would not say how it was built
    monkeypatch.setitem(_jit._STATE, "options", True)
    monkeypatch.setitem(_jit._STATE, "host", None)
    monkeypatch.setattr(_jit, "COMPILER_OPTIONS", {"xla_scjax_no_such_option": True})
    x = _gain_input()
    assert _bytes(_make(_gain_kernel)(*x)) == _bytes(jax.jit(_gain_kernel)(*x))
    assert not list(cache_dir.glob("*.xla"))
    assert _bytes(_make(_gain_kernel)(*x)) == _bytes(jax.jit(_gain_kernel)(*x))
    assert len(list(cache_dir.glob("*.xla"))) == 1  # the next compile, without: written


def test_an_error_that_is_not_about_the_options_is_raised(cache_dir):
    def bad(x):
        return x.reshape(7, -1)  # 4096 is no multiple of 7

    with pytest.raises(TypeError, match="reshape"):
        _make(bad)(_gain_input()[1])
    assert _jit._STATE["options"] is _jit._JIT_TAKES_OPTIONS


def test_two_threads_meeting_a_signature_compile_it_once(cache_dir):
    f = _make(static_argnames=("n",))
    x, y = _args()
    barrier = threading.Barrier(2)
    out = []

    def call():
        barrier.wait()
        out.append(_bytes(f(x, y, n=5)))

    threads = [threading.Thread(target=call) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert TRACES == ["kernel"] and out[0] == out[1]


_SWEEP = r"""
import json, sys
import jax
traced = []
jax.monitoring.register_event_duration_secs_listener(
    lambda event, duration, **kw: traced.append(kw.get("fun_name", "?"))
    if event == "/jax/core/compile/jaxpr_trace_duration" else None)
from scjax.sweep.cli import main
rc = main(sys.argv[1:])
print(json.dumps({"rc": rc, "traced": traced}))
"""


def test_a_warm_sweep_traces_no_kernel_and_writes_the_same_bytes(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != _cache.ENV_VAR}
    env.update(PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu", HOME=str(tmp_path / "home"),
               **{_cache.ENV_VAR: str(tmp_path / "cache")})
    small = ["geometries=60", "coverage_samples=64", "bootstrap=50", "power=4,8",
             "bandwidth=200", "--sweep", "default", "--quiet"]

    def run(out, *extra):
        proc = subprocess.run([sys.executable, "-c", _SWEEP, *small, "--out", str(out), *extra],
                              env=env, cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-3000:]
        return json.loads(proc.stdout.strip().splitlines()[-1])

    cold = run(tmp_path / "cold")
    assert "_sample" in cold["traced"] and list((tmp_path / "cache" / "executables").glob("*.xla"))
    warm = run(tmp_path / "warm")
    kernels = {"_sample", "_link_gain", "_blocked", "_scores", "_stage_keys", "_jax_allocate",
               "min_bandwidth_units", "_deliver"}
    assert not kernels & set(warm["traced"]), warm["traced"]
    run(tmp_path / "plain", "--no-cache")
    names = sorted(p.name for p in (tmp_path / "plain").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "warm").iterdir())
    for name in names:  # figures and config.json included
        for other in ("cold", "warm"):
            assert (tmp_path / other / name).read_bytes() == \
                (tmp_path / "plain" / name).read_bytes(), (other, name)


# --- a damaged file never gives a wrong result nor a crash ----------------------------

_FLIPS = r"""
import json, sys
from pathlib import Path
import jax, jax.numpy as jnp, numpy as np
from scjax import _cache, _jit

traces, warned = [], []
_jit.warn_damaged = lambda path, reason: warned.append(reason)

def kernel(x, y, *, n):
    traces.append(1)
    return {"a": jnp.sin(x) * n + jnp.cumsum(y), "b": (x * y).sum()}

def fresh():  # what a new process holds: a new function object, the same kernel
    f = type(kernel)(kernel.__code__, kernel.__globals__, "kernel")
    f.__qualname__, f.__module__ = kernel.__qualname__, kernel.__module__
    return _jit.CachedJit(f, static_argnames=("n",))

def out_bytes(tree):
    return [np.asarray(v).tobytes().hex() for v in jax.tree.leaves(tree)]

_jit.set_directory(Path(sys.argv[1]))
x = jnp.linspace(0.0, 3.0, 64, dtype=jnp.float32)
y = jnp.arange(64, dtype=jnp.float32) / 7
good = out_bytes(fresh()(x, y, n=3))
path, = Path(sys.argv[1]).glob("*.xla")
original = path.read_bytes()
size = len(original)
rng = np.random.default_rng(0)
# the header (format line, the two digests) and the pickle's start, its body, its end
offsets = sorted(set(range(0, 160)) | set(rng.integers(160, size - 32, 50).tolist())
                 | set(range(size - 32, size)))
wrong = []
for i, offset in enumerate(offsets):
    data = bytearray(original)
    data[offset] ^= 1 << (i % 8)
    path.write_bytes(bytes(data))
    before = (len(traces), len(warned))
    if out_bytes(fresh()(x, y, n=3)) != good:
        wrong.append(offset)
    if (len(traces), len(warned)) != (before[0] + 1, before[1] + 1):
        wrong.append(("not compiled again with one warning", offset))
    before = len(traces)
    if out_bytes(fresh()(x, y, n=3)) != good or len(traces) != before:  # replaced: loaded
        wrong.append(("not replaced", offset))
print(json.dumps({"tried": len(offsets), "size": size, "wrong": wrong}))
"""


def test_a_flipped_bit_anywhere_in_an_executable_is_caught_before_it_is_loaded(tmp_path):
    # In a subprocess: a damaged executable that XLA loaded could crash the interpreter.
    env = {k: v for k, v in os.environ.items() if k != _cache.ENV_VAR}
    env.update(PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu", HOME=str(tmp_path / "home"))
    proc = subprocess.run([sys.executable, "-c", _FLIPS, str(tmp_path / "executables")],
                          env=env, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["tried"] > 230 and out["wrong"] == [], out


def test_a_damaged_executable_says_so_once_on_stderr(cache_dir, capsys, monkeypatch):
    monkeypatch.setattr(_files, "_warned", set())
    x, y = _args()
    good = _bytes(_make(static_argnames=("n",))(x, y, n=3))
    _make(static_argnames=("n",))(x, y, n=4)
    for path in cache_dir.glob("*.xla"):
        data = bytearray(path.read_bytes())
        data[len(data) // 2] ^= 0x10
        path.write_bytes(bytes(data))
    assert _bytes(_make(static_argnames=("n",))(x, y, n=3)) == good
    _make(static_argnames=("n",))(x, y, n=4)
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "damaged cache entry" in err[0] and "digest" in err[0], err


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(where=st.floats(0.0, 1.0, exclude_max=True), value=st.integers(0, 255))
def test_any_byte_of_an_executable_changed_gives_the_same_result(cache_dir, where, value):
    x, y = _args()
    good = _bytes(jax.jit(_kernel, static_argnames=("n",))(x, y, n=3))
    _make(static_argnames=("n",))(x, y, n=3)
    (path,) = cache_dir.glob("*.xla")
    data = bytearray(path.read_bytes())
    data[int(where * len(data))] = value
    path.write_bytes(bytes(data))
    assert _bytes(_make(static_argnames=("n",))(x, y, n=3)) == good


def _another_backend(monkeypatch, name="gpu"):
    """What _jit reads to decide the backend, answering ``name`` (its memo forgotten; both
    restored after the test)."""
    monkeypatch.setattr(jax, "default_backend", lambda: name)
    monkeypatch.setitem(_jit._STATE, "cpu", None)
    monkeypatch.delitem(_jit._STATE, "cpu")


@pytest.mark.parametrize("cache", ["off", "on"])
def test_on_another_backend_it_is_plain_jax_jit_without_the_cpu_options_or_the_store(
        cache, tmp_path, monkeypatch):
    x = _gain_input()
    on_cpu = _bytes(_make(_gain_kernel)(*x))  # the CPU path: with the options
    plain = _bytes(jax.jit(_gain_kernel)(*x))
    assert on_cpu == _bytes(_with_options(_gain_kernel)(*x)) and on_cpu != plain
    monkeypatch.setitem(_jit._STATE, "dir", None if cache == "off" else tmp_path)
    _another_backend(monkeypatch)

    def store(*args, **kwargs):
        raise AssertionError("the executable store was used off the CPU")

    monkeypatch.setattr(_jit, "_load", store)
    monkeypatch.setattr(_jit, "_save", store)
    monkeypatch.setattr(_jit, "_host", store)
    f = _make(_gain_kernel)

    class NoOptions:
        def __getattr__(self, name):
            raise AssertionError(f"the CPU options' jit was used off the CPU ({name})")

        def __call__(self, *args, **kwargs):
            raise AssertionError("the CPU options' jit was called off the CPU")

    f._with_options = NoOptions()
    assert f._jit is f._without
    assert _bytes(f(*x)) == plain  # the plain jax.jit's executable
    assert _bytes(f.lower(*x).compile()(*x)) == plain  # jax.jit's attributes: the same
    keys, d = jax.random.split(x[0], 2), jnp.stack([x[1], x[1]])
    assert _bytes(jax.vmap(f)(keys, d)) == _bytes(jax.jit(jax.vmap(_gain_kernel))(keys, d))
    assert not any(tmp_path.iterdir())
    assert _jit._STATE["cpu"] is False  # it did ask the backend
    # the results equal the CPU path's within float32 round-off (the options only move
    # the last bit of the Rician gain on some links)
    for a, b in zip(jax.tree.leaves(f(*x)), jax.tree.leaves(_with_options(_gain_kernel)(*x)),
                    strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=4e-7, atol=0)


def test_a_dunder_lookup_does_not_ask_for_the_backend(monkeypatch):
    _another_backend(monkeypatch)

    def no_backend():
        raise AssertionError("asked for the backend")

    monkeypatch.setattr(jax, "default_backend", no_backend)
    f = _make(_gain_kernel)
    assert not hasattr(f, "__no_such_dunder__")
    import inspect

    assert list(inspect.signature(f).parameters) == ["key", "distance_m"]
