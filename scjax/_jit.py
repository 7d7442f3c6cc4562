"""The sweep's kernels compiled once per machine, traced and lowered once too.

JAX's persistent compilation cache (:func:`scjax.enable_cache`) saves the compiling, but a
warm start still traces every kernel into a jaxpr and lowers it to StableHLO before it
can look the executable up: most of a warm start's CPU (docs/performance.md), nearly all of
it Python holding the interpreter's lock while the worker threads wait. :func:`cached_jit` is ``jax.jit`` plus a cache of the compiled
executable itself, keyed by everything the trace reads, so a warm start loads it without
tracing or lowering.

Off unless :func:`scjax.enable_cache` turned it on (``--no-cache`` keeps it off), and on
the CPU backend only (where it is tested; elsewhere JAX's own cache still saves the
compiling): otherwise a kernel is exactly its ``jax.jit``. On, a call is looked up by its *signature*:

* the kernel (module and qualified name) and the fingerprint of scjax's source files
  (any change to the code is a new key);
* its static arguments, by value: a dataclass by every field, a module-level function by
  its module and name, other values by ``repr`` (a closure, a lambda or a value whose
  ``repr`` shows a memory address is kept in memory only: no text would identify it in
  the next process);
* the pytree structure of the other arguments and each leaf's shape, dtype and weak type
  (their values are traced, not baked in);
* JAX's trace context (``jax_enable_x64`` and every other option a trace reads, as
  ``jax.jit`` keys its own cache), the versions of jax and jaxlib, the backend, its
  devices and this CPU (an executable is compiled for the host's instruction set), and
  ``XLA_FLAGS``.

The first call of a signature in a process loads ``<hash>.xla`` from the ``executables``
folder of the cache directory, or, when it is not there, lowers and compiles the kernel
with ``jax.jit`` and writes the file: a temporary file
renamed into place, so a reader sees it whole or not at all. Only an executable compiled
in this process is written: one that JAX loaded from its own cache serialises without its
code on XLA's CPU backend (a file of a few kB that loads and then fails to run, "Function
... not found"). So a kernel to be kept is compiled with JAX's cache passed by
(:func:`scjax._files.compiling_anew`): after a change to scjax's sources that left its
program as it was, JAX's cache would hand back its old executable, nothing could be
written, and the kernel would be traced and lowered again in every later process.
The file starts with a format line, the sha256 of its signature
text (which names the versions of jax and jaxlib, the backend, its devices, this CPU's
instruction set and scjax's code) and the sha256 of the rest, the payload: both are
checked before anything is unpickled or handed to XLA, so a flipped bit on the disk is
never loaded (XLA would run it: a wrong result, or a crash). The payload holds the whole
signature text, compared once more. A file that does not match, or that XLA refuses, is
compiled again and replaced, with one line on stderr (once per process). Later calls in the process use the loaded executable. It is the
executable ``jax.jit`` would run, so the results are the same bytes with the cache on or
off (tests/test_jit_cache.py).

On the CPU backend every kernel is compiled with :data:`COMPILER_OPTIONS`, with the cache
on or off and from any entry point (the command line, a notebook, a dask worker); on any
other backend (a GPU) a kernel is its plain ``jax.jit``, neither the options nor the
executables on disk (tests/test_jit_cache.py forces the backend's name). On the CPU a
kernel gives the same bytes wherever it is called from (inside another ``jax.jit``, where
JAX takes no options, it is compiled as part of that program): XLA's CPU backend
generates its loops with the classic elemental emitters instead of the newer fusion
emitters: the kernels compile in about half the time for the same compute time
(docs/performance.md). Not the same bits as the fusion emitters: they round the Rician
link gain's float32 arithmetic differently in the last bit on some links, so the values
downstream moved once, by float32 round-off, when this was introduced; the tables print
the same. An XLA that does not know an
option (an older jaxlib) compiles without it, once told so by its first compile.

The files are Python pickles of XLA executables (``jax.experimental.serialize_executable``):
like JAX's own cache, and like ``__pycache__``, they are trusted code. The cache directory
must not be writable by others.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import inspect
import os
import pickle
import platform
import sys
import threading
import types
from pathlib import Path

import jax

from scjax._files import (
    code_fingerprint,
    compiling_anew,
    warn_damaged,
    warn_unwritable,
    write_atomic,
)

__all__ = ["cached_jit", "directory", "set_directory"]

#: XLA options every :func:`cached_jit` kernel is compiled with (see the module docstring):
#: a CPU code-generation choice, which other backends ignore.
COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False}

#: This JAX's ``jax.jit`` takes ``compiler_options`` (older ones compile without them).
_JIT_TAKES_OPTIONS = "compiler_options" in inspect.signature(jax.jit).parameters

_FORMAT = b"scjax-executable/2\n"
_SUFFIX = ".xla"
_STATE: dict = {"dir": None, "host": None, "options": _JIT_TAKES_OPTIONS}
_LOCKS: dict = {}  # one per signature: two threads meeting it compile it once
_LOCKS_LOCK = threading.Lock()


def set_directory(path: Path | None) -> None:
    """Keep executables in ``path`` (created on the first write); None: off."""
    _STATE["dir"] = None if path is None else Path(path)


def directory() -> Path | None:
    """Where executables are kept, or None when the cache is off."""
    return _STATE["dir"]


def _on_cpu() -> bool:
    """The default backend is the CPU: the executables are kept there only (where they
    are tested); elsewhere a kernel is its ``jax.jit``, with JAX's own cache."""
    if "cpu" not in _STATE:
        _STATE["cpu"] = jax.default_backend() == "cpu"
    return _STATE["cpu"]


try:  # JAX's own trace context: what jax.jit keys its in-memory cache by
    from jax._src.config import trace_context as _jax_trace_context
except ImportError:  # another JAX: every kernel is its plain jax.jit
    _jax_trace_context = None


def _trace_context():
    """JAX's trace context, or None where this JAX does not have it."""
    return None if _jax_trace_context is None else _jax_trace_context()


class _Unfaithful(Exception):
    """A static argument no text identifies across processes."""


def _static_text(value) -> str:
    """Text that identifies a static argument in any process: a dataclass by its class
    and every field (``repr=False`` ones too), a module-level function by its module and
    name (its code is in the fingerprint), containers by their items, other values by
    ``repr``, or, where that shows a memory address, by its type and slots (JAX's axis
    environment, in the trace context). Raises :class:`_Unfaithful` for a closure, a
    lambda or another object whose ``repr`` shows a memory address."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return f"{type(value).__module__}.{type(value).__qualname__}(" + ", ".join(
            f"{f.name}={_static_text(getattr(value, f.name))}"
            for f in dataclasses.fields(value)) + ")"
    if isinstance(value, types.FunctionType):
        if value.__closure__ or "<" in value.__qualname__:
            raise _Unfaithful(value.__qualname__)
        return f"<function {value.__module__}.{value.__qualname__}>"
    if isinstance(value, (tuple, list, frozenset, set)):
        items = sorted(map(_static_text, value)) if isinstance(value, (set, frozenset)) \
            else [_static_text(v) for v in value]
        return f"{type(value).__name__}({', '.join(items)})"
    if isinstance(value, dict):
        return "dict(" + ", ".join(f"{_static_text(k)}: {_static_text(v)}"
                                   for k, v in value.items()) + ")"
    text = f"{type(value).__name__}:{value!r}"
    slots = [n for n in getattr(type(value), "__slots__", ()) if not n.startswith("__")]
    if " at 0x" in text and slots:  # e.g. JAX's axis environment in the trace context
        text = f"{type(value).__name__}(" + ", ".join(
            f"{n}={_static_text(getattr(value, n, None))}" for n in slots) + ")"
    if " at 0x" in text:
        raise _Unfaithful(text)
    return text


def _host() -> str:
    """The versions, backend, devices, CPU and XLA flags an executable depends on."""
    if _STATE["host"] is None:
        import jaxlib

        backend = jax.devices()[0].client
        cpu = platform.processor() or platform.machine()
        try:  # Linux: the model and the instruction-set extensions XLA compiles for
            with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
                lines = [ln for ln in fh if ln.startswith(("model name", "flags", "Features"))]
            cpu += "|" + "|".join(sorted(set(lines)))
        except OSError:
            pass
        _STATE["host"] = "\n".join([
            f"scjax {code_fingerprint()}",
            f"jax {jax.__version__} jaxlib {jaxlib.__version__} python {sys.version_info[:3]}",
            f"backend {backend.platform} {backend.platform_version}",
            "devices " + ",".join(f"{d.platform}:{d.device_kind}" for d in jax.devices()),
            f"cpu {hashlib.sha256(cpu.encode()).hexdigest()}",
            f"XLA_FLAGS {os.environ.get('XLA_FLAGS', '')}",
            f"options {sorted(COMPILER_OPTIONS.items()) if _STATE['options'] else []}",
        ])
    return _STATE["host"]


class CachedJit:
    """``jax.jit(fun, ...)`` with its executables kept on disk (see the module docstring).
    Every attribute of the jitted function (``lower``, ``trace``, ...) is passed through."""

    def __init__(self, fun, static_argnames=None, static_argnums=None):
        # None, not (): jax.jit infers the numbers of named statics (and the names of
        # numbered ones) from the signature only when the other is not given
        statics = dict(static_argnames=static_argnames, static_argnums=static_argnums)
        self._without = jax.jit(fun, **statics)
        self._with_options = (jax.jit(fun, **statics, compiler_options=COMPILER_OPTIONS)
                              if _JIT_TAKES_OPTIONS else self._without)
        self._name = f"{fun.__module__}.{fun.__qualname__}"
        self._signature = inspect.signature(fun)
        params = list(self._signature.parameters.values())
        kinds = {p.kind for p in params}
        self._plain = bool(kinds & {inspect.Parameter.VAR_POSITIONAL,
                                    inspect.Parameter.VAR_KEYWORD})  # not bound by name: jit only
        names = ((static_argnames,) if isinstance(static_argnames, str)
                 else tuple(static_argnames or ()))
        nums = (static_argnums,) if isinstance(static_argnums, int) else tuple(static_argnums or ())
        self._static = set(names) | {params[i].name for i in nums}
        self._memo: dict = {}
        functools.update_wrapper(self, fun)

    @property
    def _jit(self):
        """The kernel's ``jax.jit``: with :data:`COMPILER_OPTIONS` on the CPU backend unless
        XLA rejected them; on any other backend without them (they are CPU code-generation
        options, tested there only)."""
        return self._with_options if _STATE["options"] and _on_cpu() else self._without

    def __getattr__(self, name):
        # a dunder (inspect's __signature__, ...) is the same on both jits: looked up
        # without asking for the backend, which would start it at import time
        return getattr(self._without if name.startswith("__") else self._jit, name)

    def __call__(self, *args, **kwargs):
        if _STATE["dir"] is None or self._plain or not _on_cpu() or jax.config.jax_disable_jit:
            # (under disable_jit: eager, as jax.jit is)
            return self._call(args, kwargs)
        bound = self._signature.bind(*args, **kwargs)
        bound.apply_defaults()
        pos, kw, statics = [], {}, []
        for name, value in bound.arguments.items():
            kind = self._signature.parameters[name].kind
            if name in self._static:
                statics.append((name, value))
            elif kind == inspect.Parameter.KEYWORD_ONLY:
                kw[name] = value
            else:
                pos.append(value)
        leaves, tree = jax.tree.flatten((pos, kw))
        context = _trace_context()
        if context is None or any(isinstance(x, jax.core.Tracer) for x in leaves):
            return self._call(args, kwargs)  # inside another kernel's trace: inlined there
        memo_key = (tuple(statics), tree, tuple(jax.typeof(x) for x in leaves), context)
        compiled = self._memo.get(memo_key)
        if compiled is None:
            with _LOCKS_LOCK:
                lock = _LOCKS.setdefault((self._name, memo_key), threading.Lock())
            with lock:  # one compile per signature; other signatures compile meanwhile
                compiled = self._memo.get(memo_key)
                if compiled is None:
                    compiled = self._load_or_compile(bound, memo_key)
                    self._memo[memo_key] = compiled
        return compiled(*pos, **kw)

    def _call(self, args, kwargs):
        """The kernel's ``jax.jit`` called; inside another kernel's trace, where JAX takes
        no options (the outer kernel's apply to the code inlined there), without them.
        Under ``vmap`` or ``grad`` alone they still apply."""
        try:
            return _unless_unknown_options(lambda: self._jit(*args, **kwargs))
        except ValueError as exc:
            text = str(exc)
            if self._jit is self._without or "compiler_options" not in text \
                    or "top-level" not in text:
                raise
            return self._without(*args, **kwargs)

    def _load_or_compile(self, bound, memo_key):
        statics, tree, avals, context = memo_key
        try:
            text = "\n".join([
                self._name, _host(), "trace " + _static_text(context),
                "static " + _static_text(statics), f"tree {tree}", "avals " + repr(avals),
            ])
            on_disk = " at 0x" not in text  # (a tree's node data: no match elsewhere either)
        except _Unfaithful:  # no text identifies it in another process: memory only
            text, on_disk = "", False
        path = _STATE["dir"] / (hashlib.sha256(text.encode()).hexdigest()[:40] + _SUFFIX)
        if on_disk and (compiled := _load(path, text)) is not None:
            return compiled
        _watch_cache_hits()
        hits = getattr(_HITS, "n", 0)
        options = _STATE["options"]
        # compiled anew, not loaded from JAX's cache, where it is to be kept on disk: an
        # executable JAX loaded cannot be written (see the module docstring)
        with compiling_anew() if on_disk else contextlib.nullcontext():
            compiled = _unless_unknown_options(
                lambda: self._jit.lower(*bound.args, **bound.kwargs).compile())
        # written when compiled here, not loaded by JAX, and as ``text`` says (not in the
        # compile that found this XLA without the options: the text names them)
        if on_disk and getattr(_HITS, "n", 0) == hits and _STATE["options"] == options:
            _save(path, text, compiled)
        return compiled


def _unless_unknown_options(compile_):
    """``compile_()``; again without :data:`COMPILER_OPTIONS`, from then on for every
    kernel, when this XLA does not know one of them (its error names the option)."""
    try:
        return compile_()
    except Exception as exc:
        text = str(exc)
        if not (_STATE["options"] and ("No such compile option" in text
                                       or "While setting option" in text)
                and any(name in text for name in COMPILER_OPTIONS)):
            raise
        _STATE["options"] = False
        _STATE["host"] = None  # its signature text names the options
        return compile_()


_HITS = threading.local()  # this thread's hits in JAX's persistent cache


def _count_hit(event: str, **_) -> None:
    if event == "/jax/compilation_cache/cache_hits":  # recorded in the compiling thread
        _HITS.n = getattr(_HITS, "n", 0) + 1


def _watch_cache_hits() -> None:
    """Count JAX's persistent-cache hits per thread (the listener is registered once)."""
    with _LOCKS_LOCK:
        if not _STATE.get("listening"):
            jax.monitoring.register_event_listener(_count_hit)
            _STATE["listening"] = True


def _load(path: Path, text: str):
    """The executable in ``path`` when it holds ``text``'s signature and its bytes are the
    ones written (both digests checked before anything is unpickled or deserialized),
    else None: a missing file silently; a damaged, foreign or unloadable one is removed,
    with one line on stderr (:func:`scjax.warn_damaged`)."""
    from jax.experimental import serialize_executable

    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as exc:
        warn_damaged(path, exc.strerror or str(exc))
        return None
    try:
        payload = _verified(data, text)
        entry = pickle.loads(payload)
        if entry["signature"] != text:
            raise ValueError("another signature")
        return serialize_executable.deserialize_and_load(entry["executable"], entry["in_tree"],
                                                         entry["out_tree"])
    except Exception as exc:  # damaged, another build's, or XLA refused it: compiled again
        with contextlib.suppress(OSError):
            path.unlink()
        warn_damaged(path, str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
        return None


def _digest(data: bytes) -> bytes:
    return hashlib.sha256(data).hexdigest().encode()


def _verified(data: bytes, text: str) -> bytes:
    """The payload of a file's bytes ``data``: the format line, the sha256 of the signature
    ``text`` (the versions, backend, devices, CPU and code it was built for), the sha256 of
    the payload, then the payload. Raises ValueError naming what does not match."""
    if not data.startswith(_FORMAT):
        raise ValueError("not an executable of this format")
    head, sep, rest = data[len(_FORMAT):].partition(b"\n")
    signature, sep2, payload_digest = head.partition(b" ")
    if not sep or not sep2:
        raise ValueError("no digests")
    if signature != _digest(text.encode()):
        raise ValueError("built for another signature (code, versions, backend or CPU)")
    if payload_digest != _digest(rest):
        raise ValueError("payload digest mismatch")
    return rest


def _save(path: Path, text: str, compiled) -> None:
    """Write ``compiled`` to ``path`` whole or not at all: the format line, the digests of
    its signature and of its payload, the payload (a pickle). Nothing where it cannot be
    serialized; a write that fails (a full or read-only disk) says so once on stderr and
    the run goes on with the executable in memory."""
    from jax.experimental import serialize_executable

    try:
        blob, in_tree, out_tree = serialize_executable.serialize(compiled)
        payload = pickle.dumps({"signature": text, "executable": blob,
                                "in_tree": in_tree, "out_tree": out_tree},
                               protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:  # noqa: BLE001 (an executable this JAX cannot serialize)
        return
    data = _FORMAT + _digest(text.encode()) + b" " + _digest(payload) + b"\n" + payload
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(path, data)
    except OSError as exc:
        warn_unwritable(path, exc)


def cached_jit(fun=None, *, static_argnames=None, static_argnums=None):
    """``jax.jit`` whose executables are kept on disk when the cache is on (the module
    docstring); as a decorator, with or without arguments."""
    if fun is None:
        return functools.partial(cached_jit, static_argnames=static_argnames,
                                 static_argnums=static_argnums)
    return CachedJit(fun, static_argnames=static_argnames, static_argnums=static_argnums)
