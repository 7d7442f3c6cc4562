"""The judger of SmartCooper Sec. III-C / V-C: normalised coverage score and drop rule.

Rule (Sec. V-C): in a scene of ``n_cavs`` CAVs (ego included) a collaborator is dropped
when its normalised score is below the scene's threshold (0.4 for three CAVs, 0.3 for
four) **and** its distance to the ego exceeds ``distance_factor * d_max`` (0.5 d_max).
Scenes of two CAVs use the three-CAV threshold and scenes of five the four-CAV one (the
paper sets only these two; a sparser scene keeps the stricter value).

Normalisation (an open reading of the paper, see README "Judger defaults"):
``"disk"`` divides by the largest area a collaborator could ever cover, ``pi d_single^2``
(the default: a fixed, geometry-free scale, so a threshold means "adds at least this
fraction of a full sensing disk"); ``"peak"`` by the largest score reachable for these
radii (the Fig. 2(b) maximum); ``"peer"`` by the best collaborator of the same scene.
"""

from __future__ import annotations

import math
from typing import Literal

import jax.numpy as jnp
import numpy as np

from scjax import _validate as v
from scjax import units
from scjax.coverage import D_MAX_M, D_SINGLE_M, peak_score_m2
from scjax.errors import InputError
from scjax.geometry import MAX_CAVS

__all__ = [
    "CURVE_NORMALISATION",
    "DISTANCE_FACTOR",
    "NORMALISATIONS",
    "THRESHOLD_3CAV",
    "THRESHOLD_4CAV",
    "judge",
    "normalised_score",
    "scene_threshold",
]

Normalisation = Literal["disk", "peak", "peer"]
#: The score normalisations (the sweep key ``normalisation``): of the disk pi d_single^2,
#: of the peak score, of the scene's best peer.
NORMALISATIONS = ("disk", "peak", "peer")
#: The normalisation of a lone collaborator's score curve under each normalisation (a
#: curve has no peers: ``peer`` reads as ``disk``).
CURVE_NORMALISATION = {"disk": "disk", "peak": "peak", "peer": "disk"}
THRESHOLD_3CAV = 0.4
THRESHOLD_4CAV = 0.3
DISTANCE_FACTOR = 0.5


def normalised_score(
    score_m2,
    *,
    d_single_m: float = D_SINGLE_M,
    d_max_m: float = D_MAX_M,
    normalisation: Normalisation = "disk",
):
    """Eq. 5 score scaled to [0, 1]. ``score_m2``: ``[..., K]`` m^2 (K last for ``"peer"``).

    NumPy/Python input is computed in NumPy (no XLA program), JAX input in ``jax.numpy``;
    the results are the same IEEE operations, bit for bit.
    """
    v.check_nonnegative("score_m2", score_m2)
    v.check_positive("d_single_m", d_single_m)
    v.check_positive("d_max_m", d_max_m)
    v.check_less("d_single_m", d_single_m, "d_max_m", d_max_m)
    if units._is_host(score_m2):
        xp = np
        s = np.asarray(score_m2, units._host_float(score_m2))  # the dtype jnp would compute in
    else:
        xp = jnp
        s = jnp.asarray(score_m2)
    # s * (1 / scale), the reciprocal rounded in s's dtype: what XLA makes of a division by
    # a broadcast scale, written out so both namespaces round identically.
    one = s.dtype.type(1.0)
    if normalisation == "disk":
        inv = one / s.dtype.type(math.pi * d_single_m**2)
    elif normalisation == "peak":
        inv = one / s.dtype.type(peak_score_m2(d_single_m=d_single_m, d_max_m=d_max_m)[0])
    elif normalisation == "peer":
        best = xp.max(s, axis=-1, keepdims=True)
        inv = one / xp.where(best > 0, best, one)
    else:
        raise InputError(f"normalisation must be disk/peak/peer, got {normalisation!r}")
    return xp.clip(s * inv, 0.0, 1.0)


def scene_threshold(
    n_cavs: int, *, threshold_3cav=THRESHOLD_3CAV, threshold_4cav=THRESHOLD_4CAV
) -> float:
    """The score threshold that applies to a scene of ``n_cavs`` CAVs (ego included)."""
    n_cavs = v.check_int_range("n_cavs", n_cavs, 1, MAX_CAVS)
    return float(threshold_3cav if n_cavs <= 3 else threshold_4cav)


def judge(
    *,
    score_norm,
    distance_m,
    n_cavs: int,
    d_max_m: float = D_MAX_M,
    threshold_3cav: float = THRESHOLD_3CAV,
    threshold_4cav: float = THRESHOLD_4CAV,
    distance_factor: float = DISTANCE_FACTOR,
):
    """Keep mask of the judger, ``[G, K]`` bool (True = fused).

    NumPy/Python input is computed in NumPy (no XLA program), JAX input in ``jax.numpy``.

    Args:
        score_norm: ``[G, K]`` normalised scores in [0, 1].
        distance_m: ``[G, K]`` collaborator-to-ego distances, metres (>= 0).
        n_cavs: CAVs in the scene, ego included (1..5); picks the threshold.
        d_max_m: MCSC radius, metres.
        threshold_3cav, threshold_4cav: score thresholds in [0, 1].
        distance_factor: the distance condition ``distance > factor * d_max``, in [0, 1].
    """
    v.check_unit_interval("score_norm", score_norm)
    v.check_nonnegative("distance_m", distance_m)
    v.check_positive("d_max_m", d_max_m)
    v.check_unit_interval("threshold_3cav", threshold_3cav)
    v.check_unit_interval("threshold_4cav", threshold_4cav)
    v.check_unit_interval("distance_factor", distance_factor)
    if np.shape(score_norm) != np.shape(distance_m):
        raise InputError(
            f"score_norm shape {np.shape(score_norm)} != distance_m shape {np.shape(distance_m)}"
        )
    thr = scene_threshold(n_cavs, threshold_3cav=threshold_3cav, threshold_4cav=threshold_4cav)
    if units._is_host(score_norm, distance_m):
        # Each array in the dtype jnp would give it, compared with the bound cast to it.
        score = np.asarray(score_norm, units._host_float(score_norm))
        dist = np.asarray(distance_m, units._host_float(distance_m))
        drop = (score < score.dtype.type(thr)) & (
            dist > dist.dtype.type(distance_factor * d_max_m)
        )
    else:
        drop = (jnp.asarray(score_norm) < thr) & (
            jnp.asarray(distance_m) > distance_factor * d_max_m
        )
    return ~drop
