"""scjax: JAX-accelerated analytical sweeps for channel-aware collaborative perception.

Reproduces and extends SmartCooper (channel-aware compression, coverage-union judger)
with vectorised kernels over thousands of highway geometries. The core kernels are
imported here; ``scjax.allocation``, ``scjax.ap_table``, ``scjax.perception`` (training
stack) and ``scjax.sweep`` are imported on demand (cvxpy only when the cvxpy solver is
asked for, matplotlib only when a figure is drawn). ``scjax.enable_cache()`` keeps the
compiled XLA programs on disk across runs and ``scjax.fast_compile()`` compiles them
faster on the CPU (:mod:`scjax._cache`).

The Python API: ``scjax.run(power=[4, 8])`` runs a sweep and returns its
:class:`~scjax.sweep.api.Results`; ``scjax.evaluate_scene(distances_m=...)`` reads
hand-made geometries exactly as the sweep does (:mod:`scjax.sweep.api`).
"""

import importlib

from scjax._cache import enable_cache, fast_compile
from scjax._version import __version__
from scjax.errors import InfeasibleError, InputError, ScjaxError, SolverError, TableError

# The kernels (and with them JAX) load on first use, so that `python -m scjax.sweep` sets
# up its signal handling before JAX is imported (PEP 562).
_KERNELS = ("channel", "compression", "coverage", "geometry", "judger", "units")


#: The Python API (scjax.sweep.api), loaded on first use.
_API = ("Results", "evaluate_scene", "run")


def __getattr__(name):
    if name in _KERNELS:
        return importlib.import_module(f"scjax.{name}")
    if name in _API:
        return getattr(importlib.import_module("scjax.sweep.api"), name)
    raise AttributeError(f"module 'scjax' has no attribute {name!r}")


def __dir__():
    return sorted(__all__)


__all__ = [
    "InfeasibleError",
    "Results",
    "InputError",
    "ScjaxError",
    "SolverError",
    "TableError",
    "__version__",
    "channel",
    "compression",
    "coverage",
    "enable_cache",
    "evaluate_scene",
    "fast_compile",
    "geometry",
    "judger",
    "run",
    "units",
]
