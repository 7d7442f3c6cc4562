"""scjax: JAX-accelerated analytical sweeps for channel-aware collaborative perception.

Reproduces and extends SmartCooper (channel-aware compression, coverage-union judger)
with vectorised kernels over thousands of highway geometries.
"""

from scjax.errors import InfeasibleError, InputError, ScjaxError, SolverError, TableError

__version__ = "0.1.0"

__all__ = [
    "InfeasibleError",
    "InputError",
    "ScjaxError",
    "SolverError",
    "TableError",
    "__version__",
]
