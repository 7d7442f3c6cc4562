"""scjax: JAX-accelerated analytical sweeps for channel-aware collaborative perception.

Reproduces and extends SmartCooper (channel-aware compression, coverage-union judger)
with vectorised kernels over thousands of highway geometries. The core kernels are
imported here; ``scjax.allocation`` (cvxpy), ``scjax.ap_table``, ``scjax.perception``
(training stack) and ``scjax.sweep`` are imported on demand.
"""

from scjax import channel, compression, coverage, geometry, judger, units
from scjax.errors import InfeasibleError, InputError, ScjaxError, SolverError, TableError

__version__ = "0.1.0"

__all__ = [
    "InfeasibleError",
    "InputError",
    "ScjaxError",
    "SolverError",
    "TableError",
    "__version__",
    "channel",
    "compression",
    "coverage",
    "geometry",
    "judger",
    "units",
]
