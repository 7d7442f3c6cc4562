"""The readings of one sweep setting, in one frozen object: how C-AOL and SmartCooper split
the band, the judger's rule, the delivery's timing and the AP table's clamp.

A sweep builds its :class:`Readings` from its keys (:meth:`scjax.sweep.keys.Settings.readings`);
the low-level entry points accept the same object (``allocate(..., readings=r)``,
``deliver(..., readings=r)``, ``APTable.predict(..., readings=r)``), so a geometry checked
by hand is read exactly as the sweep reads it. ``Readings()`` is the sweep's defaults: every
default here is the strategy module's own (``scjax.allocation.ALLOCATION_DEFAULT``,
``scjax.judger.THRESHOLD_3CAV`` ..., ``scjax.delivery.Timing()``,
``scjax.ap_table.CLAMP_LATENCY``), and the sweep's keys take their defaults from the same
names.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from scjax import _validate as v
from scjax import judger, units
from scjax.allocation import ALLOCATION_DEFAULT, ALLOCATION_READINGS, AllocationReading
from scjax.ap_table.table import CLAMP_LATENCY
from scjax.delivery import Timing
from scjax.errors import InputError

__all__ = ["Judger", "Readings"]


@dataclasses.dataclass(frozen=True)
class Judger:
    """SmartCooper's judger (Sec. V-C): a collaborator is dropped when its normalised
    score is below the scene's threshold and it is farther than ``distance_factor * d_max``.

    Attributes:
        threshold_3cav, threshold_4cav: score thresholds of 3- and 4-CAV scenes, in [0, 1].
        distance_factor: the distance condition's fraction of ``d_max_m``, in [0, 1].
        d_max_m: the MCSC radius, m.
    """

    threshold_3cav: float = judger.THRESHOLD_3CAV
    threshold_4cav: float = judger.THRESHOLD_4CAV
    distance_factor: float = judger.DISTANCE_FACTOR
    d_max_m: float = units.D_MAX_M

    def __post_init__(self):
        for name in ("threshold_3cav", "threshold_4cav", "distance_factor"):
            v.check_unit_interval(name, getattr(self, name))
        v.check_positive("d_max_m", self.d_max_m)

    def keep(self, *, score_norm, distance_m, n_cavs: int) -> np.ndarray:
        """``[G, K]`` bool keep mask (:func:`scjax.judger.judge`) of scenes of ``n_cavs``
        CAVs (ego included)."""
        return np.asarray(judger.judge(score_norm=score_norm, distance_m=distance_m,
                                       n_cavs=n_cavs, **dataclasses.asdict(self)))


@dataclasses.dataclass(frozen=True)
class Readings:
    """One setting's readings (defaults: the sweep's).

    Attributes:
        allocation: C-AOL's and SmartCooper's band split (the key ``allocation``).
        judger: the judger's thresholds and distance condition.
        timing: the delivery's readings, V and T (keys ``age``, ``late``, ``adjuster``,
            ``frame``, ``frame_interval``).
        clamp_latency: ages beyond the AP table's largest count as that one (the key
            ``clamp_latency``).
    """

    allocation: AllocationReading = ALLOCATION_READINGS[ALLOCATION_DEFAULT]
    judger: Judger = Judger()
    timing: Timing = Timing()
    clamp_latency: bool = CLAMP_LATENCY

    def __post_init__(self):
        if isinstance(self.allocation, str):  # a reading by its key value
            object.__setattr__(self, "allocation", _allocation(self.allocation))
        if not isinstance(self.allocation, AllocationReading):
            raise InputError(f"allocation must be one of {tuple(ALLOCATION_READINGS)}, "
                             f"got {self.allocation!r}")
        if not isinstance(self.clamp_latency, bool):
            raise InputError(f"clamp_latency must be a bool, got {self.clamp_latency!r}")


def _allocation(name: str) -> AllocationReading:
    from scjax.allocation import allocation_reading

    return allocation_reading(name)
