"""Files the caches and checkpoints share: the fingerprint of scjax's own source, the
atomic write every cache entry, executable and checkpoint goes through, and the
thread's flag (:func:`compiling_anew`) by which :mod:`scjax._jit` has JAX's cache
(:mod:`scjax._cache`) passed by (layer 0: no scjax import but the version)."""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import sys
import tempfile
import threading
from pathlib import Path

from scjax._version import __version__

__all__ = ["code_fingerprint", "compiling_anew", "warn_damaged", "warn_unwritable",
           "write_atomic"]


@functools.cache
def code_fingerprint() -> str:
    """sha256 over the source files of the installed ``scjax`` package (paths and bytes):
    a result (a checkpoint) or an executable (:mod:`scjax._jit`) made by other code is
    never reused. Computed once per process."""
    root = Path(__file__).resolve().parent  # the package's own folder
    h = hashlib.sha256(__version__.encode())
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode() + b"\0")
        h.update(path.read_bytes())
    return h.hexdigest()


def write_atomic(path: Path, data, *, prefix: str | None = None) -> None:
    """Write ``data`` (bytes-like, or a list of bytes-like parts written one after the
    other) to ``path`` whole or not at all: into a temporary file
    in the same folder (``prefix``, default ``.<stem>.``; suffix ``.tmp``), renamed over
    ``path`` (``os.replace`` is atomic on POSIX and Windows). The temporary file is
    removed on any failure, which is raised. The cache's entries, the executables and the
    sweep's checkpoints are all written by it."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=prefix or f".{path.stem}.",
                               suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            for part in data if isinstance(data, list) else [data]:
                fh.write(part)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


_warned: set[str] = set()  # kinds of cache trouble already reported (one line each)


def warn_damaged(path: Path, reason: str) -> None:
    """One line on stderr, once per process, that a cache entry read back was damaged (or
    foreign) and was compiled again; later ones are replaced as quietly (each is)."""
    if "damaged" not in _warned:
        _warned.add("damaged")
        print(f"scjax: warning: damaged cache entry {path} ({reason}); compiled again and "
              "replaced", file=sys.stderr)


def warn_unwritable(path: Path, exc: OSError) -> None:
    """One line on stderr, once per process, that a cache entry could not be written (a
    full or read-only disk): the run goes on with what it compiled in memory."""
    if "unwritable" not in _warned:
        _warned.add("unwritable")
        reason = exc.strerror or str(exc)
        print(f"scjax: warning: compilation cache not written ({path.parent}: {reason}); "
              "the run goes on without it", file=sys.stderr)


_PASSED_BY = threading.local()  # this thread compiles anew: JAX's cache is not read


@contextlib.contextmanager
def compiling_anew():
    """While inside, in this thread, JAX's persistent cache
    (:class:`scjax._cache.AtomicFileCache`) is not read: a program is compiled, not
    loaded (and written there as usual).

    :mod:`scjax._jit` compiles so a kernel whose executable it is to keep on disk: one
    that JAX loaded from its own cache serialises without its code on XLA's CPU backend,
    so after a change to scjax's sources that leaves a kernel's program as it was, the
    kernel was otherwise traced and lowered again in every later process (a warm start a
    second slower, for as long as JAX's entry lasted)."""
    before = getattr(_PASSED_BY, "on", False)
    _PASSED_BY.on = True
    try:
        yield
    finally:
        _PASSED_BY.on = before
