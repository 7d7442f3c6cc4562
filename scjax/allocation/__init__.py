"""Joint capacity allocation of the five schemes (stage 5 of the data flow).

``allocate(scheme, ...)`` gives, per collaborator, its bandwidth share, power, capacity,
compression budget (Eq. 2) under No Fusion, TWD, TWF, C-AOL or SmartCooper;
``min_bandwidth_hz(scheme, ...)`` the least total bandwidth at which a scheme delivers
full-quality data. Two solvers reach the same optimum: batched JAX KKT solvers
(``solver="jax"``, :mod:`~scjax.allocation.kkt`, :mod:`~scjax.allocation.twd`) and the
cvxpy/Clarabel reference programs (``solver="cvxpy"``, :mod:`~scjax.allocation.cvx`).
:data:`SCHEMES` maps each scheme's name to its one :class:`Scheme` description (whether it
fuses, uses the judger, compresses, and its allocation and minimum-bandwidth rules), which
every stage reads instead of testing names; the readings are in
:mod:`~scjax.allocation.schemes` (C-AOL's and SmartCooper's two allocation readings,
:data:`ALLOCATION_READINGS`) and :mod:`~scjax.allocation.minbw` (the two readings of the
minimum bandwidth, :data:`MIN_BANDWIDTH_READINGS`).
"""

from scjax.allocation._common import SOLVERS, Allocation, jain_index
from scjax.allocation.minbw import MIN_BANDWIDTH_READINGS, min_bandwidth_hz
from scjax.allocation.schemes import (
    ALLOCATION_DEFAULT,
    ALLOCATION_READINGS,
    SCHEMES,
    AllocationReading,
    Scheme,
    allocate,
    allocation_reading,
)

__all__ = ["ALLOCATION_DEFAULT", "ALLOCATION_READINGS", "MIN_BANDWIDTH_READINGS", "SCHEMES", "SOLVERS", "Allocation",
           "AllocationReading", "Scheme", "allocate", "allocation_reading", "jain_index",
           "min_bandwidth_hz"]
