"""Minimum required bandwidth of each scheme (the paper's Fig. "minimum required bandwidth").

The target: every collaborator the scheme fuses gets full-quality data, or a stated
quality: ``alpha* >= alpha_target``, i.e. a capacity of at least ``R = alpha_target V / T``.
TWD does not compress; its criterion is its data arriving within one frame interval
(``V / C <= T``, so ``R = V / T`` whatever ``alpha_target``). No Fusion sends nothing and
needs 0 Hz. Two readings (:data:`MIN_BANDWIDTH_READINGS`, argument ``reading``):

* ``least``: the least total bandwidth at which *some* allocation gives every fused link
  the target: the sum of the per-link minima (the ``max_min`` rule below over the links
  the scheme fuses). A scheme enters only through whom it fuses, so SmartCooper's never
  exceeds C-AOL's, and it never exceeds the scheme's ``own``.
* ``own``: the least total bandwidth at which the scheme's own allocation rule does, the
  scheme's :attr:`~scjax.allocation.schemes.Scheme.min_bandwidth_rule`.
Every scheme's per-link capacities grow with W, so the least W is where the last link
reaches R. With ``U = R ln 2`` and ``u_k`` the log-SNR at which link k of spectral SNR
``s_k`` reaches R (``s_k ln(1+x)/x = U``, :func:`~scjax.allocation._common.psi_inverse_u`):

* ``max_min`` (TWF, equal rates): every link exactly at R, ``W = sum_k U / u_k``.
* ``proportional`` (TWD's sum rate, ``b_k = W s_k / S``, a common SNR ``x = S / W``): the
  weakest link binds, ``W = S / min_k expm1(u_k)``.
* ``equal_split`` (Eq. 1, ``W / n`` each): the link needing the widest sub-channel binds,
  ``W = n max_k U / u_k``.
* ``weighted_sum_rate`` (C-AOL, SmartCooper; common price ``mu = w_k phi(x_k)``): W grows as
  mu falls, so the binding link is the one with the smallest ``w_k phi(expm1(u_k))``;
  at that price ``W = sum_j s_j / phi^{-1}(mu / w_j)``. SmartCooper sums over fewer links
  at a price no lower than C-AOL's, so its least W never exceeds C-AOL's.

A link with ``s_k <= U`` cannot reach R at any bandwidth (``C -> s / ln 2`` as
``b -> inf``): the target is infeasible for that geometry.

``solver="cvxpy"`` computes the same quantities with Clarabel: a convex program for TWF
(least total width with every rate >= R) and TWD (least width of the proportional split),
and for the weighted schemes a bisection on W over Clarabel's allocations (their least W
is not itself a convex program); the equal split is a closed form under both solvers.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Mapping
from types import MappingProxyType

import jax
import jax.numpy as jnp
import numpy as np

from scjax import _validate as v
from scjax import channel, units
from scjax._jit import cached_jit
from scjax.allocation._common import (
    cvx_programs,
    link_inputs,
    phi_inverse_u,
    phi_u,
    psi_inverse_u,
    rate_nats,
)
from scjax.allocation.kkt import masked_max, masked_min
from scjax.allocation.schemes import Scheme, active_links, check_keep, scheme_of
from scjax.errors import InfeasibleError, InputError, SolverError

__all__ = ["MIN_BANDWIDTH_READINGS", "MIN_BANDWIDTH_RULES_BY_NAME", "MinBandwidthReading",
           "MinBandwidthRule", "min_bandwidth_hz", "min_bandwidth_units"]


def _maxmin_units(sr, u, weights, ok):
    return jnp.sum(jnp.where(ok, 1.0 / u, 0.0))


def _equal_units(sr, u, weights, ok):
    return jnp.sum(ok) / masked_min(u, ok)


def _proportional_units(sr, u, weights, ok):
    x_min = masked_min(jnp.expm1(u), ok)
    return jnp.sum(jnp.where(ok, sr, 0.0)) / x_min


def _weighted_units(sr, u, weights, ok):
    wmax = masked_max(weights, ok)
    wn = jnp.where(ok, weights / wmax, 1.0)
    mu = masked_min(wn * phi_u(u), ok)
    u_at = phi_inverse_u(mu / wn)
    return jnp.sum(jnp.where(ok, sr / jnp.expm1(u_at), 0.0))


def _minbw_one(sigma_r, weights, active, *, rule: str):
    """One geometry, ``sigma_r = s / U``: least W in units of U (inf when infeasible).

    ``rule``: a :attr:`~scjax.allocation.schemes.Scheme.min_bandwidth_rule` other than
    ``none`` (a key of :data:`MIN_BANDWIDTH_RULES_BY_NAME`)."""
    dtype = sigma_r.dtype
    feasible = jnp.all(~active | (sigma_r > 1.0))
    ok = active & (sigma_r > 1.0)
    sr = jnp.where(ok, sigma_r, 2.0)
    u = psi_inverse_u(jnp.log(sr))
    total = MIN_BANDWIDTH_RULES_BY_NAME[rule].units(sr, u, weights, ok)
    total = jnp.where(jnp.any(ok), total, 0.0)
    return jnp.where(feasible, total, jnp.inf).astype(dtype)


@cached_jit(static_argnames=("rule",))
def min_bandwidth_units(sigma_r, weights, active, *, rule: str):
    """Batched least bandwidth ``[G]`` in units of ``U = R ln 2`` (see the module docstring)."""
    return jax.vmap(functools.partial(_minbw_one, rule=rule))(sigma_r, weights, active)


@dataclasses.dataclass(frozen=True)
class MinBandwidthReading:
    """One reading of a scheme's minimum bandwidth: ``rule_of(scheme)`` names the rule."""

    name: str
    summary: str
    rule_of: Callable[[Scheme], str]


#: The two readings (the ``reading`` column of the sweep's min_bandwidth.csv).
MIN_BANDWIDTH_READINGS: Mapping[str, MinBandwidthReading] = MappingProxyType({
    r.name: r
    for r in (
        MinBandwidthReading("least", "sum of the per-link minima over the links the scheme "
                            "fuses (some allocation reaches the target)",
                            lambda spec: "max_min" if spec.fuses else spec.min_bandwidth_rule),
        MinBandwidthReading("own", "the scheme's own allocation rule reaches the target",
                            lambda spec: spec.min_bandwidth_rule),
    )
})


def _bisect_weighted_cvxpy(s_hz, weights, active, rate_u, lower_hz):
    """Least W of the weighted rule by bisection over Clarabel allocations, ``[G]`` Hz."""
    cvx = cvx_programs()
    out = np.zeros(s_hz.shape[0])
    for g in range(s_hz.shape[0]):
        if not active[g].any():
            continue
        sl, wl, al = s_hz[g : g + 1], weights[g : g + 1], active[g : g + 1]

        def meets(w_hz, sl=sl, wl=wl, al=al):
            beta = cvx.weighted_shares(sl / w_hz, wl, al)
            cap = w_hz * rate_nats(beta, sl / w_hz)
            return bool(np.all(cap[al] >= rate_u * (1 - 1e-9)))

        lo = hi = lower_hz[g]
        while not meets(hi):
            lo, hi = hi, 2.0 * hi
            if hi > 1e6 * lower_hz[g]:
                raise InfeasibleError(
                    f"no bandwidth below {hi:.3g} Hz meets the target in geometry {g}",
                    geometry_index=g, status="bisection_bracket",
                )
        for _ in range(60):
            if hi / lo - 1.0 < 1e-10:
                break
            mid = math.sqrt(lo * hi)
            lo, hi = (lo, mid) if meets(mid) else (mid, hi)
        out[g] = hi
    return out


def min_bandwidth_hz(
    scheme,
    *,
    gain_linear,
    tx_power_mw,
    weights=None,
    keep=None,
    alpha_target=1.0,
    frame_bits=units.FRAME_BITS,
    frame_interval_s=units.FRAME_INTERVAL_S,
    noise_psd_dbm_hz=units.THERMAL_NOISE_DBM_HZ,
    noise_figure_db=units.NOISE_FIGURE_DB,
    solver="jax",
    on_infeasible="raise",
    reading="own",
    allocation=None,
    readings=None,
):
    """Least total bandwidth W, Hz (NumPy ``[G]``), at which ``scheme`` meets the quality
    target.

    Arguments as :func:`~scjax.allocation.allocate`; ``alpha_target`` in (0, 1] (ignored
    by TWD, which needs ``V / C <= T``). ``on_infeasible``: ``"raise"`` (default) raises
    :class:`~scjax.errors.InfeasibleError` naming the first geometry and collaborator that
    cannot reach the target at any bandwidth; ``"inf"`` returns ``inf`` for them instead.
    ``reading``: ``"own"`` (default: the scheme's own allocation rule) or ``"least"`` (the
    sum of the per-link minima over the links it fuses), see :data:`MIN_BANDWIDTH_READINGS`.
    ``allocation``, ``readings``: C-AOL's and SmartCooper's allocation reading when
    ``scheme`` is a name, as :func:`~scjax.allocation.allocate` (default the sweep's).
    """
    spec = scheme_of(scheme, allocation, readings)
    keep_given = keep
    try:
        rule = MIN_BANDWIDTH_READINGS[reading].rule_of(spec)
    except (KeyError, TypeError):
        raise InputError(f"reading must be one of {tuple(MIN_BANDWIDTH_READINGS)}, "
                         f"got {reading!r}") from None
    gain, power, weights, keep, dtype = link_inputs(
        spec, solver, gain_linear, tx_power_mw, weights, keep, frame_bits, frame_interval_s
    )
    shape = gain.shape
    if on_infeasible not in ("raise", "inf"):
        raise InputError(f"on_infeasible must be 'raise' or 'inf', got {on_infeasible!r}")
    v.check_unit_interval("alpha_target", alpha_target)
    v.check_positive("alpha_target", alpha_target)
    check_keep(spec, keep_given)  # after the arguments' own checks
    s_hz = np.asarray(channel.spectral_snr_hz(
        gain_linear=gain, tx_power_mw=power,
        noise_psd_dbm_hz=noise_psd_dbm_hz, noise_figure_db=noise_figure_db,
    ), float)
    # A scheme that does not compress needs its whole frame within one interval.
    target = float(alpha_target) if spec.compresses else 1.0
    rate_u = target * float(frame_bits) / float(frame_interval_s) * math.log(2.0)  # U, Hz nats
    active = active_links(spec, s_hz, weights, keep)
    sigma_r = s_hz / rate_u
    bad = active & (sigma_r <= 1.0)
    if bad.any() and on_infeasible == "raise":
        g, k = (int(i) for i in np.argwhere(bad)[0])
        raise InfeasibleError(
            f"{spec.name}: collaborator {k} of geometry {g} reaches at most "
            f"{s_hz[g, k] / math.log(2.0):.4g} bit/s at any bandwidth, below the target "
            f"{rate_u / math.log(2.0):.4g} bit/s (alpha_target={target})",
            geometry_index=g, status="infeasible_target",
        )
    if not spec.fuses:  # it sends nothing: it needs no bandwidth
        return np.zeros(shape[0], dtype)
    if solver == "jax":
        # Host arrays go to the compiled kernel as they are and U multiplies on the host:
        # one XLA program a call (no staging, conversion or scaling programs), the same
        # IEEE product in ``dtype``.
        out = np.asarray(min_bandwidth_units(
            sigma_r.astype(dtype, copy=False), weights.astype(dtype, copy=False), active,
            rule=rule,
        )) * dtype.type(rate_u)
        nan = np.isnan(out)
        if nan.any():
            g = int(np.argmax(nan))
            raise SolverError(f"minimum bandwidth is NaN for geometry {g}", geometry_index=g,
                              status="nonfinite")
        return out
    infeasible = bad.any(1)
    ok = active & ~infeasible[:, None]
    out = MIN_BANDWIDTH_RULES_BY_NAME[rule].cvxpy(sigma_r, weights, ok, s_hz, rate_u)
    return np.where(infeasible, np.inf, out).astype(dtype)


# --- the minimum-bandwidth rules (one frozen description each) -----------------------


def _maxmin_cvxpy(sigma_r, weights, ok, s_hz, rate_u):
    return cvx_programs().minbw_maxmin(sigma_r, ok) * rate_u


def _equal_cvxpy(sigma_r, weights, ok, s_hz, rate_u):  # a closed form: n times the widest
    return np.asarray(min_bandwidth_units(jnp.asarray(sigma_r), jnp.asarray(weights),
                                          jnp.asarray(ok), rule="equal_split")) * rate_u


def _proportional_cvxpy(sigma_r, weights, ok, s_hz, rate_u):
    return cvx_programs().minbw_proportional(sigma_r, ok) * rate_u


def _weighted_cvxpy(sigma_r, weights, ok, s_hz, rate_u):
    lower = cvx_programs().minbw_maxmin(sigma_r, ok) * rate_u
    return _bisect_weighted_cvxpy(s_hz, weights, ok, rate_u, lower)


@dataclasses.dataclass(frozen=True)
class MinBandwidthRule:
    """The least-bandwidth computation under one allocation (``Scheme.min_bandwidth_rule``).

    Attributes:
        name: the rule's name (:data:`~scjax.allocation.schemes.MIN_BANDWIDTH_RULES`).
        units: ``(sr, u, weights, ok) -> []`` one geometry's least W in units of U, JAX
            (``sr = s / U`` with the links that cannot reach R set to 2, ``u`` their
            log-SNR at R, ``ok`` the links that count).
        cvxpy: ``(sigma_r, weights, ok, s_hz, rate_u) -> [G]`` Hz, Clarabel's.
    """

    name: str
    units: Callable
    cvxpy: Callable


#: The minimum-bandwidth rules other than ``none`` (which needs 0 Hz), by name.
MIN_BANDWIDTH_RULES_BY_NAME: Mapping[str, MinBandwidthRule] = MappingProxyType({r.name: r for r in (
    MinBandwidthRule("max_min", _maxmin_units, _maxmin_cvxpy),
    MinBandwidthRule("equal_split", _equal_units, _equal_cvxpy),
    MinBandwidthRule("proportional", _proportional_units, _proportional_cvxpy),
    MinBandwidthRule("weighted_sum_rate", _weighted_units, _weighted_cvxpy),
)})
