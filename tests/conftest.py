"""Shared fixtures. The library never flips x64 globally; tests that need float64 ask
for the ``x64`` fixture, which enables it only for that test."""

from __future__ import annotations

import jax
import pytest


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield
