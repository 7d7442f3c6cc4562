"""Shared fixtures. The library never flips x64 globally; tests that need float64 ask
for the ``x64`` fixture, which enables it only for that test.

The command line keeps compiled programs on disk by default; the suite points that cache
at a directory of its own (inherited by the subprocesses it starts), so a test run never
writes into the user's cache and starts from an empty one."""

from __future__ import annotations

import os
import tempfile

import jax
import pytest

os.environ.setdefault("SCJAX_CACHE_DIR", tempfile.mkdtemp(prefix="scjax-test-cache-"))


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield
