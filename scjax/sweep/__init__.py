"""Sweeps: Table I, Table II, the minimum-bandwidth curve and the score figure in one command.

``python -m scjax.sweep`` (see :mod:`scjax.sweep.cli`), or from Python :func:`run`
(:mod:`scjax.sweep.api`, also ``scjax.run``). A sweep is data: a TOML file in ``sweeps/``
resolved once and validated once by :func:`resolve`, run by :class:`Runner` (the tasks of
its products, :data:`PRODUCTS`), and written atomically beside its resolved configuration.
"""

import importlib

# Loaded on first use, so that `python -m scjax.sweep` sets up its signal handling before
# JAX is imported (PEP 562).
_FROM = {"SCHEMES": "scjax.allocation", "Plan": "scjax.sweep.config",
         "Study": "scjax.sweep.config", "find_sweep": "scjax.sweep.config",
         "known_sweeps": "scjax.sweep.config", "parse_overrides": "scjax.sweep.config",
         "resolve": "scjax.sweep.config", "KEYS": "scjax.sweep.keys",
         "Key": "scjax.sweep.keys", "Settings": "scjax.sweep.keys",
         "PRODUCTS": "scjax.sweep.products", "Runner": "scjax.sweep.pipeline",
         "Results": "scjax.sweep.api", "evaluate_scene": "scjax.sweep.api",
         "run": "scjax.sweep.api"}


def __getattr__(name):
    if name in _FROM:
        return getattr(importlib.import_module(_FROM[name]), name)
    raise AttributeError(f"module 'scjax.sweep' has no attribute {name!r}")


def __dir__():
    return sorted(__all__)

__all__ = [
    "KEYS",
    "PRODUCTS",
    "SCHEMES",
    "Key",
    "Plan",
    "Results",
    "Runner",
    "Settings",
    "Study",
    "evaluate_scene",
    "find_sweep",
    "known_sweeps",
    "parse_overrides",
    "resolve",
    "run",
]
