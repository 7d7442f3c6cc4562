"""Persistent compilation cache: compile each XLA program once per machine, not per run;
and a faster compiler setting for the CPU (:func:`fast_compile`).

A cold default sweep spends most of its time compiling; JAX can keep the compiled
executables on disk and load them in later processes. ``enable_cache()`` points JAX's
persistent cache at the user's cache directory and lowers JAX's thresholds so that every
program is kept (by default JAX keeps only programs that took >= 1 s to compile, a handful
of the sweep's). Loading an executable from the cache gives the same program, so results
are byte-identical with and without it.

Where the cache lives, first match wins: the ``path`` argument; the ``SCJAX_CACHE_DIR``
environment variable; ``$XDG_CACHE_HOME/scjax/jax``; ``~/.cache/scjax/jax`` (the XDG base
directory specification's default). JAX's cache is trusted code: don't point it at a
directory that others can write to.

The same call turns on :mod:`scjax._jit`'s cache of the kernels' whole executables, in
the directory's ``executables`` folder: a warm start then neither traces nor lowers them.

Several processes share one cache (dask workers, two sweeps at once), and a process can
be stopped mid-write. JAX's own file cache writes an entry in place, so a process that
reads it meanwhile, or any process after a writer was killed, finds a truncated entry:
JAX then warns on stderr and compiles again, and because the damaged file stays, it warns
again on every later run. And it trusts what it reads: its zlib stream carries only an
Adler-32, its zstd frames no checksum at all, so a flipped bit on the disk can decompress
into another executable, which XLA loads (a wrong result, or a crash).
:class:`AtomicFileCache` replaces it (same directory, same file names): an entry is
JAX's bytes behind a header with their sha256, written to a temporary file and renamed
into place, so readers see it whole or not at all; an entry whose digest does not match
is deleted before JAX sees a byte of it, one line on stderr says so, and the next compile
writes it again. A write that fails (a full disk) is one line too, not JAX's warning per
program. (A JAX without the internals it is installed through keeps its own cache, and
with it JAX's own checks only: ``_install`` returns False.)
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import sys
from pathlib import Path

from scjax._files import (  # noqa: F401 (re-exported)
    _PASSED_BY,
    code_fingerprint,
    compiling_anew,
    warn_damaged,
    warn_unwritable,
    write_atomic,
)

__all__ = ["AtomicFileCache", "cache_dir", "code_fingerprint", "enable_cache", "fast_compile",
           "write_atomic"]

#: Environment variable that overrides the cache directory.
ENV_VAR = "SCJAX_CACHE_DIR"
#: The cache directory's folder of whole executables (:mod:`scjax._jit`: no tracing, no
#: lowering on a warm start).
EXECUTABLES = "executables"

_enabled: Path | None = None
_failed: set[Path] = set()  # directories already warned about (one warning each)


def cache_dir(path: str | os.PathLike | None = None) -> Path:
    """The directory :func:`enable_cache` uses (``path``, else ``$SCJAX_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/scjax/jax``, else ``~/.cache/scjax/jax``); nothing is created."""
    if path is not None and str(path) != "":
        return Path(path).expanduser()
    env = os.environ.get(ENV_VAR, "")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    # The XDG specification ignores a relative XDG_CACHE_HOME.
    base = Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".cache"
    return base / "scjax" / "jax"


def enable_cache(path: str | os.PathLike | None = None) -> Path | None:
    """Turn on JAX's persistent compilation cache for this process, every program cached.

    Call it before the first computation (later calls work too: programs compiled before
    it are just not on disk). Calling it again with the same directory does nothing (nor
    warns again); with another directory it moves the cache there.

    Args:
        path: cache directory; None = :func:`cache_dir`'s default
            (``SCJAX_CACHE_DIR``, then the XDG user cache directory).

    Returns:
        The cache directory, or None when it cannot be created or written: then one
        warning line goes to stderr and the run continues without the cache.
    """
    global _enabled
    target = cache_dir(path)
    if _enabled is not None and target == _enabled:
        return _enabled
    if target in _failed:
        return None
    try:
        target.mkdir(parents=True, exist_ok=True)
        if not os.access(target, os.W_OK | os.X_OK):
            raise PermissionError(f"not writable: {target}")
    except OSError as exc:
        reason = exc.strerror or str(exc)
        print(f"scjax: warning: compilation cache off ({target}: {reason})", file=sys.stderr)
        _failed.add(target)
        return None

    import jax
    from jax._src import compilation_cache as _cc  # reset_cache has no public alias

    opened = getattr(_cc, "_cache_initialized", False)
    if opened and jax.config.jax_compilation_cache_dir != str(target):
        _cc.reset_cache()  # JAX opens its cache once per process; re-point it
    jax.config.update("jax_enable_compilation_cache", True)
    jax.config.update("jax_compilation_cache_dir", str(target))
    # Every program: JAX's defaults keep only those that took >= 1 s to compile.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    # -1: no minimum entry size and no filesystem-dependent override of it (0 would let
    # JAX substitute its own minimum).
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    _install(_cc, target)
    from scjax import _jit

    _jit.set_directory(target / EXECUTABLES)
    _enabled = target
    return target


#: What JAX appends to a cache key to name its file (``jax/_src/lru_cache.py``).
ENTRY_SUFFIX = "-cache"


#: The first line of an entry :class:`AtomicFileCache` writes; then the sha256 of JAX's
#: bytes (hex) and a newline, then JAX's bytes.
ENTRY_FORMAT = b"scjax-jax-cache/1\n"

class AtomicFileCache:
    """JAX's persistent cache on disk, each entry written whole or not at all and checked
    on every read.

    One ``<key>-cache`` file per program, as JAX's own file cache names them. Each holds
    :data:`ENTRY_FORMAT`, the sha256 of JAX's (compressed) bytes, and those bytes: JAX's
    zlib stream carries only an Adler-32 and its zstd frames no checksum at all, so a
    flipped bit could otherwise decompress into another executable, which XLA would load
    (a wrong result, or a crash). :meth:`put` writes to a temporary file in the directory
    and renames it over the entry (``os.replace`` is atomic on POSIX and Windows); a write
    that fails (a full disk) says so once on stderr instead of JAX's warning per program.
    :meth:`get` returns ``None`` for an entry that is missing, unreadable or whose digest
    does not match, and deletes a damaged one (one line on stderr), so the next compile
    writes it again; an entry in JAX's own layout (an older scjax wrote it: nothing to
    check it by) is deleted and compiled again without a word.

    Args:
        path: the cache directory (exists).
        decompress: JAX's ``decompress_executable``; an entry it rejects is damaged too.
    """

    def __init__(self, path: Path, decompress):
        self._path = Path(path)
        self._decompress = decompress

    def _entry(self, key: str) -> Path:
        if not key:
            raise ValueError("key cannot be empty")
        return self._path / f"{key}{ENTRY_SUFFIX}"

    def get(self, key: str) -> bytes | None:
        if getattr(_PASSED_BY, "on", False):  # a compile whose executable is to be kept
            return None
        entry = self._entry(key)
        try:
            data = entry.read_bytes()
        except FileNotFoundError:
            return None
        except OSError as exc:
            warn_damaged(entry, exc.strerror or str(exc))
            return None
        if not data.startswith(ENTRY_FORMAT) and _decompresses(self._decompress, data):
            entry.unlink(missing_ok=True)  # JAX's own layout (an older scjax wrote it): no
            return None  # digest to trust it by; compiled again, without a word
        try:
            if not data.startswith(ENTRY_FORMAT):
                raise ValueError("not an entry of this format")
            digest, sep, value = data[len(ENTRY_FORMAT):].partition(b"\n")
            if not sep or digest != hashlib.sha256(value).hexdigest().encode():
                raise ValueError("digest mismatch")
            self._decompress(value)
        except Exception as exc:  # noqa: BLE001 (zlib.error, zstd.ZstdError, ...)
            with contextlib.suppress(OSError):
                entry.unlink()
            warn_damaged(entry, str(exc) or type(exc).__name__)
            return None
        return value

    def put(self, key: str, value: bytes) -> None:
        entry = self._entry(key)
        if entry.exists():
            return
        data = ENTRY_FORMAT + hashlib.sha256(value).hexdigest().encode() + b"\n" + value
        try:
            write_atomic(entry, data, prefix=f".{key}.")
        except OSError as exc:
            warn_unwritable(entry, exc)


def _decompresses(decompress, data: bytes) -> bool:
    try:
        decompress(data)
    except Exception:  # noqa: BLE001
        return False
    return True


def _install(cc, target: Path) -> bool:
    """Make :class:`AtomicFileCache` JAX's cache for this process; False (JAX's own cache
    stays) where this JAX does not have the internals it goes through."""
    mutex = getattr(cc, "_cache_initialized_mutex", None)
    decompress = getattr(cc, "decompress_executable", None)
    if mutex is None or decompress is None or not hasattr(cc, "_cache"):
        return False
    cache = AtomicFileCache(target, decompress)  # JAX calls get/put and reads _path only
    with mutex:
        cc._cache = cache
        cc._cache_initialized = True
    return True


#: The XLA flag :func:`fast_compile` sets (LLVM's optimisation level of XLA's CPU backend).
FAST_COMPILE_FLAG = "--xla_backend_optimization_level=1"


def fast_compile() -> bool:
    """Compile for the CPU with XLA's backend (LLVM) optimisation level 1 instead of its
    default 2, for this process and the ones it starts (``XLA_FLAGS``).

    Less compilation time for the same output bytes and the same compute time (the kernels'
    hot loops are vectorised either way; measurements in docs/performance.md). The command
    line calls it; call it in a notebook before the first JAX computation.

    It does nothing, and returns False, when ``XLA_FLAGS`` already names a backend
    optimisation level (the user's choice wins), when JAX's backends are already started
    (the flags are read once, at start), or when an accelerator plugin is installed (the
    level would also apply to GPU code generation, where it is not measured).
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_backend_optimization_level" in flags:
        return False
    try:
        from importlib.metadata import entry_points

        if list(entry_points(group="jax_plugins")):
            return False
        from jax._src import xla_bridge

        if xla_bridge.backends_are_initialized():
            return False
    except (ImportError, AttributeError):  # another JAX: leave its flags alone
        return False
    os.environ["XLA_FLAGS"] = f"{flags} {FAST_COMPILE_FLAG}".strip()
    return True
