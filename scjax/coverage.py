"""Coverage-union scores of the judger (SmartCooper Eq. 3-6).

Every CAV senses a disk of radius ``d_single``; the ego collaborates inside its maximum
collaborative sensing coverage (MCSC), a disk of radius ``d_max > d_single`` around it.
A collaborator's usable coverage is its disk clipped to the MCSC (Eq. 4,
``s = pi d_single^2 - s_otr``) and its score is what that adds to the ego's own disk
(Eq. 5): ``score = |s_cav U s_ego| - |s_ego| = |(C_cav n D_max) \\ C_ego|``.

Because ``C_ego`` lies inside ``D_max`` the score has a closed form in two lens areas,
``lens(d_single, d_max, D) - lens(d_single, d_single, D)``, used as the exact reference.
:func:`coverage_scores` is the Monte Carlo estimator (randomised quasi-Monte Carlo: a
rank-1 lattice with independent Cranley-Patterson shifts per replicate), which returns an
honest standard error from the spread of the replicates and generalises to coverage shapes
without a closed form.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from scjax import _validate as v
from scjax import units
from scjax._jit import cached_jit
from scjax.errors import InputError

__all__ = ["D_MAX_M", "D_SINGLE_M", "METHODS", "coverage_scores", "coverage_scores_iid", "exact_scores_m2",
           "lens_area_m2", "peak_score_m2"]

D_SINGLE_M = units.D_SINGLE_M  # defaults and their reading: scjax.units, README "Judger defaults"
D_MAX_M = units.D_MAX_M
#: How the sweep scores collaborators (its key ``coverage``): ``mc``, the RQMC estimate
#: (:func:`coverage_scores`), or ``exact``, the closed form (:func:`exact_scores_m2`).
METHODS = ("mc", "exact")
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0  # generator of the rank-1 lattice


def _check_radii(d_single_m, d_max_m):
    v.check_positive("d_single_m", d_single_m)
    v.check_positive("d_max_m", d_max_m)
    v.check_less("d_single_m", d_single_m, "d_max_m", d_max_m)


def lens_area_m2(r1_m, r2_m, distance_m):
    """Area of the intersection of two disks with radii r1, r2 at centre distance d, m^2.

    Closed form (e.g. Weisstein, "Circle-Circle Intersection", MathWorld); broadcasts.
    NumPy/Python input is computed in NumPy (no XLA program), JAX input in ``jax.numpy``;
    both return the default float dtype (float32 unless ``jax_enable_x64``).
    """
    if units._is_host(r1_m, r2_m, distance_m):
        return _lens(np, r1_m, r2_m, distance_m)
    return _lens(jnp, r1_m, r2_m, distance_m)


def _lens(xp, r1_m, r2_m, distance_m):
    """:func:`lens_area_m2` with the array namespace ``xp`` (``numpy`` or ``jax.numpy``)."""
    dtype = jnp.result_type(float)
    r1, r2, d = xp.broadcast_arrays(*(xp.asarray(x, dtype=dtype) for x in (r1_m, r2_m, distance_m)))
    one = dtype.type(1.0) if xp is np else 1.0
    disjoint = d >= r1 + r2
    nested = d <= xp.abs(r1 - r2)
    partial = ~(disjoint | nested)
    ds = xp.where(partial, d, one)
    r1s = xp.where(partial, r1, one)
    r2s = xp.where(partial, r2, one)
    # The host evaluates arccos in float64 and rounds once (XLA's float32 arccos is within
    # 1 ulp of that); every other step is the same IEEE operation in both namespaces.
    acos = (lambda x: units._host_exact(np.arccos, x, dtype)) if xp is np else jnp.arccos
    a1 = acos(xp.clip((ds**2 + r1s**2 - r2s**2) / (2 * ds * r1s), -1.0, 1.0))
    a2 = acos(xp.clip((ds**2 + r2s**2 - r1s**2) / (2 * ds * r2s), -1.0, 1.0))
    k = (-ds + r1s + r2s) * (ds + r1s - r2s) * (ds - r1s + r2s) * (ds + r1s + r2s)
    area = r1s**2 * a1 + r2s**2 * a2 - 0.5 * xp.sqrt(xp.maximum(k, 0.0))
    small = xp.minimum(r1, r2)
    zero = dtype.type(0.0) if xp is np else 0.0
    return xp.where(disjoint, zero, xp.where(nested, xp.pi * small**2, area))


def exact_scores_m2(distance_m, *, d_single_m: float = D_SINGLE_M, d_max_m: float = D_MAX_M):
    """Closed-form Eq. 5 score, m^2, for collaborators at ``distance_m`` (any shape) from the ego.

    ``lens(d_single, d_max, D) - lens(d_single, d_single, D)``: 0 at D = 0, a single
    interior maximum, 0 for D >= d_max + d_single (the four cases of Fig. 2). NumPy/Python
    input is computed in NumPy (no XLA program), JAX input in ``jax.numpy``.
    """
    v.check_nonnegative("distance_m", distance_m)
    _check_radii(d_single_m, d_max_m)
    xp = np if units._is_host(distance_m) else jnp
    return _exact(xp, xp.asarray(distance_m), d_single_m, d_max_m)


def _exact(xp, distance_m, d_single_m, d_max_m):
    score = _lens(xp, d_single_m, d_max_m, distance_m) - _lens(
        xp, d_single_m, d_single_m, distance_m
    )
    return xp.maximum(score, 0.0)


def peak_score_m2(*, d_single_m: float = D_SINGLE_M, d_max_m: float = D_MAX_M, n_grid: int = 2049):
    """``(max_D score, argmax D)`` of the exact score: three nested grid refinements.

    Computed on the host (NumPy) in the default float dtype; compiles nothing.
    """
    _check_radii(d_single_m, d_max_m)
    lo, hi = 0.0, float(d_single_m + d_max_m)
    for _ in range(3):
        grid = np.linspace(lo, hi, n_grid)
        vals = _exact(np, grid, d_single_m, d_max_m)
        i = int(np.argmax(vals))
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, n_grid - 1)]
    return float(vals[i]), float(grid[i])


def _lattice(n: int, dtype):
    """``[n, 2]`` rank-1 lattice in [0, 1)^2 with a golden-ratio generator (Fibonacci-like)."""
    i = jnp.arange(n, dtype=dtype)
    return jnp.stack([(i + 0.5) / n, jnp.mod(i * _GOLDEN, 1.0)], axis=-1)


def coverage_scores(
    key,
    ego_xy,
    cav_xy,
    *,
    d_single_m: float = D_SINGLE_M,
    d_max_m: float = D_MAX_M,
    coverage_samples: int = 1024,
    n_replicates: int = 16,
    slots=None,
):
    """Monte Carlo Eq. 5 score of every collaborator, with its standard error.

    Args:
        key: PRNG key (fixes the random shifts).
        ego_xy: ``[G, 2]`` ego positions, metres.
        cav_xy: ``[G, K, 2]`` collaborator positions, metres.
        d_single_m: single-CAV sensing radius (< ``d_max_m``).
        d_max_m: MCSC radius around the ego.
        coverage_samples: points per collaborator in total (split over the replicates; rounded
            up to a multiple of ``n_replicates``).
        n_replicates: independent randomly shifted lattices; the standard error is their
            spread over sqrt(n_replicates) (>= 2).
        slots: ``[G, J]`` integer indices into the collaborator axis: score only these
            collaborators (the sweep's removed slots cost nothing). Each is scored with
            the random shifts the call without ``slots`` gives it, so the result is the
            same numbers as scoring all K and taking these. ``None``: all K.

    Returns:
        ``(score_m2, stderr_m2)``, each ``[G, K]`` (``[G, J]`` with ``slots``): the
        estimate of ``|(C_cav n D_max) \\ C_ego|`` in m^2 and its standard error.
    """
    v.check_key("key", key)
    ego_xy, cav_xy = v.float_array("ego_xy", ego_xy), v.float_array("cav_xy", cav_xy)
    v.check_shape("ego_xy", ego_xy, 2, trailing=(2,))
    v.check_shape("cav_xy", cav_xy, 3, trailing=(2,))
    if np.shape(cav_xy)[0] != np.shape(ego_xy)[0]:
        raise InputError(
            f"cav_xy has {np.shape(cav_xy)[0]} geometries, ego_xy {np.shape(ego_xy)[0]}"
        )
    v.check_finite("ego_xy", ego_xy)
    v.check_finite("cav_xy", cav_xy)
    _check_radii(d_single_m, d_max_m)
    coverage_samples = v.check_int_range("coverage_samples", coverage_samples, 2, 1 << 24)
    n_replicates = v.check_int_range("n_replicates", n_replicates, 2, 4096)
    n_per = -(-coverage_samples // n_replicates)
    if slots is not None:
        slots = _check_slots(slots, np.shape(cav_xy)[:2])
    return _scores(  # arrays go to the jitted kernel as they are (no staging program)
        key,
        ego_xy,
        cav_xy,
        float(d_single_m),
        float(d_max_m),
        n_per,
        n_replicates,
        slots,
    )


def _check_slots(slots, shape: tuple[int, int]):
    """``slots`` as an int32 ``[G, J]`` array of indices below K (``shape = (G, K)``)."""
    arr = np.asarray(slots)
    if arr.dtype.kind not in "iu":
        raise InputError(f"slots must hold integers, got dtype {arr.dtype}")
    v.check_shape("slots", arr, 2)
    if arr.shape[0] != shape[0]:
        raise InputError(f"slots has {arr.shape[0]} geometries, cav_xy {shape[0]}")
    if arr.size and (arr.min() < 0 or arr.max() >= shape[1]):
        raise InputError(f"slots must lie in [0, {shape[1]}): got {arr.min()}..{arr.max()}")
    return arr.astype(np.int32, copy=False)


def wrap_unit(x):
    """``x mod 1`` for ``x`` in [0, 2) (a lattice point plus a shift, both in [0, 1)): one
    subtraction where x reaches 1, the same bits as ``jnp.mod`` (x - 1 is exact there, by
    Sterbenz's lemma) without its remainder and sign fix-ups."""
    return jnp.where(x >= 1.0, x - 1.0, x)


def _score_one(ego, cav, shift, base, d_single_m, d_max_m):
    """RQMC estimate for one collaborator: ``ego, cav`` ``[2]``, ``shift`` ``[R, 2]``,
    ``base`` ``[n, 2]`` lattice. Replicate r is the lattice shifted by ``shift[r]``
    (mod 1) and mapped to the CAV's disk by the area-preserving polar map
    ``(u, w) -> (d sqrt(u), 2 pi w)``. The angular shift is a rotation, applied with the
    angle-sum identity so the lattice's cos/sin are computed once for every pair."""
    dtype = base.dtype
    n_replicates = shift.shape[0]
    rad = d_single_m * jnp.sqrt(wrap_unit(base[None, :, 0] + shift[:, 0:1]))  # [R, n]
    cos_b, sin_b = jnp.cos(2 * jnp.pi * base[:, 1]), jnp.sin(2 * jnp.pi * base[:, 1])  # [n]
    cos_s, sin_s = (
        jnp.cos(2 * jnp.pi * shift[:, 1:2]),
        jnp.sin(2 * jnp.pi * shift[:, 1:2]),
    )  # [R, 1]
    dx, dy = cav[0] - ego[0], cav[1] - ego[1]
    # |rel + rad * dir|^2 with dir = rotation of the lattice direction by the shift angle.
    proj = dx * (cos_b * cos_s - sin_b * sin_s) + dy * (sin_b * cos_s + cos_b * sin_s)
    r2 = dx * dx + dy * dy + rad * rad + 2.0 * rad * proj
    hit = (r2 <= d_max_m**2) & (r2 > d_single_m**2)
    frac = jnp.mean(hit.astype(dtype), axis=1)  # [R]
    disk_m2 = jnp.pi * d_single_m**2
    est = disk_m2 * jnp.mean(frac)
    se = disk_m2 * jnp.std(frac, ddof=1) / jnp.sqrt(n_replicates)
    return est, se


_PAIRS_PER_BLOCK = 1024  # pairs per lax.map step: keeps the working set in cache, memory flat


@cached_jit(static_argnums=(3, 4, 5, 6))
def _scores(key, ego_xy, cav_xy, d_single_m, d_max_m, n_per, n_replicates, slots=None):
    dtype = cav_xy.dtype
    base = _lattice(n_per, dtype)
    n_geom, n_cav = cav_xy.shape[:2]
    # every collaborator's shifts, drawn for all K: a subset keeps the numbers it had
    shifts = jax.random.uniform(key, (n_geom, n_cav, n_replicates, 2), dtype)
    if slots is not None:
        cav_xy = jnp.take_along_axis(cav_xy, slots[:, :, None], axis=1)
        shifts = jnp.take_along_axis(shifts, slots[:, :, None, None], axis=1)
        n_cav = slots.shape[1]
    one = functools.partial(_score_one, base=base, d_single_m=d_single_m, d_max_m=d_max_m)
    # Flatten (geometry, collaborator) pairs and stream them in blocks (vmapped inside).
    pairs = (
        jnp.repeat(ego_xy, n_cav, axis=0),
        cav_xy.reshape(-1, 2),
        shifts.reshape(-1, n_replicates, 2),
    )
    est, se = jax.lax.map(lambda a: one(*a), pairs, batch_size=_PAIRS_PER_BLOCK)
    return est.reshape(n_geom, n_cav), se.reshape(n_geom, n_cav)


def coverage_scores_iid(
    key, ego_xy, cav_xy, *, d_single_m=D_SINGLE_M, d_max_m=D_MAX_M, coverage_samples=1024
):
    """Plain Monte Carlo (i.i.d. uniform points in each CAV's disk) of the Eq. 5 score.

    Same contract as :func:`coverage_scores`; the standard error is the binomial one,
    ``pi d^2 sqrt(p (1 - p) / n)``. Kept as the textbook estimator the benchmark compares.
    """
    v.check_key("key", key)
    ego_xy, cav_xy = v.float_array("ego_xy", ego_xy), v.float_array("cav_xy", cav_xy)
    v.check_shape("ego_xy", ego_xy, 2, trailing=(2,))
    v.check_shape("cav_xy", cav_xy, 3, trailing=(2,))
    _check_radii(d_single_m, d_max_m)
    coverage_samples = v.check_int_range("coverage_samples", coverage_samples, 2, 1 << 24)
    return _scores_iid(key, ego_xy, cav_xy, float(d_single_m), float(d_max_m), coverage_samples)


@cached_jit(static_argnums=(3, 4, 5))
def _scores_iid(key, ego_xy, cav_xy, d_single_m, d_max_m, coverage_samples):
    dtype = cav_xy.dtype
    u = jax.random.uniform(key, cav_xy.shape[:2] + (coverage_samples, 2), dtype)
    rad = d_single_m * jnp.sqrt(u[..., 0])
    ang = 2.0 * jnp.pi * u[..., 1]
    rel = cav_xy - ego_xy[:, None, :]
    px = rel[..., 0:1] + rad * jnp.cos(ang)
    py = rel[..., 1:2] + rad * jnp.sin(ang)
    r2 = px**2 + py**2
    p = jnp.mean(((r2 <= d_max_m**2) & (r2 > d_single_m**2)).astype(dtype), axis=-1)
    disk_m2 = jnp.pi * d_single_m**2
    return disk_m2 * p, disk_m2 * jnp.sqrt(p * (1 - p) / (coverage_samples - 1))
