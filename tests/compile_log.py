"""The XLA programs a block of code compiles, read from JAX's compile log (shared by the
tests that check host-side calls compile nothing)."""

from __future__ import annotations

import contextlib
import logging

import jax


@contextlib.contextmanager
def compiles():
    """Yields a list that fills with one message per program compiled inside the block."""
    seen = []

    class _Collect(logging.Handler):
        def emit(self, record):
            if record.getMessage().startswith("Compiling"):
                seen.append(record.getMessage())

    log, handler = logging.getLogger("jax"), _Collect()
    level = log.level
    log.setLevel(logging.WARNING)
    log.addHandler(handler)
    try:
        with jax.log_compiles(True):
            yield seen
    finally:
        log.removeHandler(handler)
        log.setLevel(level)
