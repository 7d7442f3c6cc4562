"""The allocation rules of the five schemes and the one entry point, :func:`allocate`.

Each scheme is described once, by a frozen :class:`Scheme` in :data:`SCHEMES` (looked up
by name at the boundary, :func:`scheme_of`): whether it fuses at all, whether the judger
acts, whether it compresses (Eq. 2), and its allocation and minimum-bandwidth rules. Each
allocation rule is one frozen :class:`AllocationRule` in :data:`RULES` (its JAX and Clarabel
shares and its objective). The code below reads those fields, never a name; the compiled
JAX program depends only on ``(allocation_rule, compresses)``. A scheme named by a string
is read under an allocation reading (``allocation=``, ``readings=``; default the sweep's);
a scheme whose judger acts needs its keep mask (no silent "keep everyone").

Readings (DESIGN.md, "Open readings"; the paper's Sec. III-A and V-B):

* Sub-channels. Each collaborator that transmits occupies one OFDM sub-channel of the
  band W, and the allocation sets the sub-channels' widths ``b_k`` (``sum_k b_k <= W``).
  Eq. 1's equal split ``b = W / N`` is one such allocation; the schemes differ in how they
  choose the widths. ``n_subchannels`` N therefore bounds how many collaborators transmit
  at once: more transmitting collaborators than N is an error (not silently merged), and
  sub-channels left idle (fewer collaborators than N) lend their width to the others.
* No Fusion: the ego alone; nobody transmits, every output is 0 and ``fused`` is False.
* TWF (transmission with fairness, after Magsino et al.'s Jain's-index fairness): the
  max-min fair allocation, i.e. equal rates for all collaborators (Jain's index 1), the
  data compressed to ``alpha* = min(1, C T / V)`` (Eq. 2).
* TWD (transmission with distribution, after Lyu et al.): the sum rate maximised by a
  distributed dual decomposition (:mod:`scjax.allocation.twd`); frames are sent
  uncompressed, so ``alpha = 1`` and the transmit time is ``V / C``, which may exceed T.
* C-AOL (channel-aware only): every collaborator is kept and compresses to its own
  ``alpha*``. Two readings of its allocation (:data:`ALLOCATION_READINGS`, the sweep's key
  ``allocation``): ``equal`` (:data:`ALLOCATION_DEFAULT`, the sweep's default and the rule
  of their descriptions in :data:`SCHEMES`), Eq. 1 as the paper's Sec. III-A writes it: each
  transmitting collaborator gets an equal share ``W / n`` of the band (idle sub-channels
  lend their width); ``weighted`` (the reading of the paper's discussion of results,
  ``Scheme.under``): the importance-weighted sum rate
  ``sum_k w_k C_k``, weights the caller's importance scores (the sweep passes the
  normalised coverage scores); a zero weight then gets no bandwidth.
* SmartCooper: the judger runs first (its scores depend only on where the vehicles are,
  which the ego knows before any image is sent), and C-AOL's rule is solved over the kept
  collaborators only, so the bandwidth of those dropped goes to those kept. With a judger
  that keeps everyone it runs the same computation as C-AOL and returns identical arrays.

What a delivered frame costs in time (bits the codec sends, transmit time, age at fusion,
whether it is fused) is decided by :mod:`scjax.delivery`; the allocation reports the
capacities, the shares and Eq. 2's budget ``alpha*``.

Joint power (``joint_power=True``). The powers become variables too. Without a shared
budget the rate is increasing in each CAV's own power and the answer would be trivially
"every CAV at its cap", so the powers share the budget of the fixed-power allocation,
``sum_k p_k <= sum_k P_k`` over the collaborators that transmit, with per-CAV caps
``0 <= p_k <= power_cap_mw`` (default: no cap beyond the budget). The rate
``b log2(1 + g p / (rho b))`` is jointly concave in ``(b, p)``. Solved with
``solver="cvxpy"``; the batched JAX solvers cover the fixed-power rules.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from types import MappingProxyType

import jax
import jax.numpy as jnp
import numpy as np

from scjax import _validate as v
from scjax import channel, compression, units
from scjax._jit import cached_jit
from scjax.allocation import kkt, twd
from scjax.allocation._common import (
    Allocation,
    _jain,
    broadcast_g,
    broadcast_gk,
    capacity_from_shares,
    check_subchannels,
    cvx_programs,
    link_inputs,
)
from scjax.errors import InputError, SolverError

#: Allocation rules (``Scheme.allocation_rule``): how the band W is split (:data:`RULES`).
ALLOCATION_RULES = ("none", "max_min", "sum_rate_dual", "weighted_sum_rate", "equal_split")
#: Minimum-bandwidth rules (``Scheme.min_bandwidth_rule``), see :mod:`scjax.allocation.minbw`.
MIN_BANDWIDTH_RULES = ("none", "max_min", "proportional", "weighted_sum_rate", "equal_split")


@dataclasses.dataclass(frozen=True)
class Scheme:
    """One scheme, described once: every stage (allocation, minimum bandwidth, the sweep)
    reads these fields instead of testing the scheme's name.

    Attributes:
        name: the scheme's name as in the paper's Table II.
        fuses: the ego fuses collaborators' data at all (False: No Fusion).
        uses_judger: only the collaborators the judger keeps may transmit (SmartCooper).
        compresses: each link's budget is Eq. 2's ``alpha* = min(1, C T / V)`` (the
            delivery's adjuster may choose another, :mod:`scjax.delivery`); False: frames
            go uncompressed (``alpha = 1``, TWD) or not at all (No Fusion).
        allocation_rule: how the band is split over the transmitting links, one of
            :data:`ALLOCATION_RULES`: ``max_min`` (equal rates, Jain's index 1),
            ``sum_rate_dual`` (sum rate by distributed dual decomposition),
            ``weighted_sum_rate`` (importance-weighted sum rate), ``equal_split`` (Eq. 1:
            ``W / n`` each), ``none``.
        min_bandwidth_rule: the least-bandwidth computation under that allocation, one of
            :data:`MIN_BANDWIDTH_RULES` (``proportional``: the sum-rate optimum's split
            ``b_k = W s_k / S``).
        follows_allocation_reading: the allocation key (:data:`ALLOCATION_READINGS`)
            chooses this scheme's rules (C-AOL, SmartCooper); see :meth:`under`.
    """

    name: str
    fuses: bool
    uses_judger: bool
    compresses: bool
    allocation_rule: str
    min_bandwidth_rule: str
    follows_allocation_reading: bool = False

    def __post_init__(self):
        if self.allocation_rule not in ALLOCATION_RULES:
            raise ValueError(f"{self.name}: allocation_rule {self.allocation_rule!r}")
        if self.min_bandwidth_rule not in MIN_BANDWIDTH_RULES:
            raise ValueError(f"{self.name}: min_bandwidth_rule {self.min_bandwidth_rule!r}")
        if self.fuses != (self.allocation_rule != "none"):
            raise ValueError(f"{self.name}: a scheme fuses exactly when it allocates")

    @property
    def weighted(self) -> bool:
        """The allocation reads the caller's importance weights (a zero weight: no share)."""
        return RULES[self.allocation_rule].weighted

    def under(self, reading: AllocationReading) -> Scheme:
        """This scheme under an allocation reading (itself if it does not follow one)."""
        if not self.follows_allocation_reading:
            return self
        return dataclasses.replace(self, allocation_rule=reading.allocation_rule,
                                   min_bandwidth_rule=reading.min_bandwidth_rule)


@dataclasses.dataclass(frozen=True)
class AllocationReading:
    """One reading of how C-AOL and SmartCooper split the band (the sweep key ``allocation``)."""

    name: str
    summary: str
    allocation_rule: str
    min_bandwidth_rule: str


#: The readings of C-AOL's and SmartCooper's allocation, by the ``allocation`` key's values.
ALLOCATION_READINGS: Mapping[str, AllocationReading] = MappingProxyType({
    r.name: r
    for r in (
        AllocationReading("equal", "Eq. 1 as written: each transmitting collaborator gets W/n "
                          "and compresses to its own alpha*", "equal_split", "equal_split"),
        AllocationReading("weighted", "the importance-weighted sum rate (the paper's discussion "
                          "of results)", "weighted_sum_rate", "weighted_sum_rate"),
    )
})


#: The sweep's default reading (the key ``allocation``): Eq. 1 as written.
ALLOCATION_DEFAULT = "equal"


def allocation_reading(name: str) -> AllocationReading:
    """The :class:`AllocationReading` named ``name`` (``InputError`` naming the key otherwise)."""
    try:
        return ALLOCATION_READINGS[name]
    except (KeyError, TypeError):
        raise InputError(f"allocation must be one of {tuple(ALLOCATION_READINGS)}, "
                         f"got {name!r}") from None


_DEFAULT_READING = ALLOCATION_READINGS[ALLOCATION_DEFAULT]

#: The five schemes of the paper's Table II, in its order (iteration gives the names); C-AOL
#: and SmartCooper under the default allocation reading (``Scheme.under`` gives the other).
SCHEMES: Mapping[str, Scheme] = MappingProxyType({
    s.name: s
    for s in (
        Scheme("No Fusion", fuses=False, uses_judger=False, compresses=False,
               allocation_rule="none", min_bandwidth_rule="none"),
        Scheme("TWD", fuses=True, uses_judger=False, compresses=False,
               allocation_rule="sum_rate_dual", min_bandwidth_rule="proportional"),
        Scheme("TWF", fuses=True, uses_judger=False, compresses=True,
               allocation_rule="max_min", min_bandwidth_rule="max_min"),
        Scheme("C-AOL", fuses=True, uses_judger=False, compresses=True,
               allocation_rule=_DEFAULT_READING.allocation_rule,
               min_bandwidth_rule=_DEFAULT_READING.min_bandwidth_rule,
               follows_allocation_reading=True),
        Scheme("SmartCooper", fuses=True, uses_judger=True, compresses=True,
               allocation_rule=_DEFAULT_READING.allocation_rule,
               min_bandwidth_rule=_DEFAULT_READING.min_bandwidth_rule,
               follows_allocation_reading=True),
    )
})


def scheme_of(scheme, allocation=None, readings=None) -> Scheme:
    """The :class:`Scheme` named ``scheme`` under an allocation reading, or ``scheme``
    itself when it is a :class:`Scheme` (a description is already read): the one lookup by
    name.

    ``allocation``: a name in :data:`ALLOCATION_READINGS` (or the reading); ``readings``: a
    :class:`scjax.readings.Readings` (its ``allocation``); neither: the sweep's default,
    :data:`ALLOCATION_DEFAULT`."""
    if isinstance(scheme, Scheme):
        return scheme
    try:
        spec = SCHEMES[scheme]
    except (KeyError, TypeError):
        raise InputError(f"scheme must be one of {tuple(SCHEMES)}, got {scheme!r}") from None
    if allocation is not None and readings is not None:
        raise InputError("allocation and readings: give one (readings.allocation is the "
                         "reading)")
    if readings is not None:
        reading = readings.allocation
    elif isinstance(allocation, AllocationReading):
        reading = allocation
    else:
        reading = allocation_reading(ALLOCATION_DEFAULT if allocation is None else allocation)
    return spec.under(reading)


def check_keep(spec: Scheme, keep) -> None:
    """A scheme whose judger acts needs its keep mask named (no silent "keep all")."""
    if spec.uses_judger and keep is None:
        raise InputError(f"keep=None: {spec.name} needs the judger's [G, K] keep mask "
                         "(scjax.readings.Judger.keep, or scjax.evaluate_scene)")


def active_links(scheme: Scheme, sigma, weights, keep):
    """``[G, K]`` bool: the collaborators ``scheme`` lets transmit."""
    if not scheme.fuses:
        return np.zeros(sigma.shape, bool)
    active = sigma > 0
    if scheme.weighted:
        active &= weights > 0
    if scheme.uses_judger:
        active &= keep
    return active


def _max_min_objective(capacity, fused, weights):
    return jnp.where(fused.any(-1), jnp.min(jnp.where(fused, capacity, jnp.inf), -1), 0.0)


def _sum_rate_objective(capacity, fused, weights):
    return jnp.sum(jnp.where(fused, capacity, 0.0), -1)


def _weighted_objective(capacity, fused, weights):
    return jnp.sum(weights * jnp.where(fused, capacity, 0.0), -1)


def _no_objective(capacity, fused, weights):
    return jnp.zeros(capacity.shape[0], capacity.dtype)


def _objective(rule: str, capacity, fused, weights):
    """``[G]`` the allocation rule's own objective at the returned capacities, bit/s."""
    return RULES[rule].objective(capacity, fused, weights)


@cached_jit(static_argnames=("rule", "compresses"))
def _assemble(beta, sigma, bandwidth_hz, power_mw, weights, active, iterations, gap,
              frame_bits, frame_interval_s, *, rule, compresses):
    """Per-collaborator outputs from the shares ``beta`` (fractions of W)."""
    share_hz = beta * bandwidth_hz[:, None]
    capacity = capacity_from_shares(beta, sigma, bandwidth_hz)
    fused = active & (beta > 0) & (capacity > 0)
    if compresses:
        alpha = jnp.where(fused, compression.alpha_star(capacity, frame_bits, frame_interval_s),
                          0.0)
    else:
        alpha = jnp.where(fused, 1.0, 0.0).astype(beta.dtype)
    c_fused = jnp.where(fused, capacity, 0.0)
    return Allocation(
        bandwidth_hz=jnp.where(fused, share_hz, 0.0),
        tx_power_mw=jnp.where(fused, power_mw, 0.0),
        capacity_bps=c_fused,
        alpha=alpha,
        fused=fused,
        objective=_objective(rule, capacity, fused, weights).astype(beta.dtype),
        jain_index=_jain(c_fused, fused),
        iterations=iterations.astype(jnp.int32),
        gap=gap.astype(beta.dtype),
    )


def _nothing_allocated(shape, dtype) -> Allocation:
    """The allocation of a scheme that fuses nothing (No Fusion), ``[G, K]`` zeros: the
    values the JAX kernel returns for the rule ``none``, as JAX arrays like every other
    scheme's (placed on the device, no program compiled)."""
    zeros, g = np.zeros(shape, dtype), shape[0]
    return jax.device_put(Allocation(
        bandwidth_hz=zeros, tx_power_mw=zeros.copy(), capacity_bps=zeros.copy(),
        alpha=zeros.copy(), fused=np.zeros(shape, bool), objective=np.zeros(g, dtype),
        jain_index=np.ones(g, dtype),  # _jain: 1 when none is fused
        iterations=np.zeros(g, np.int32), gap=np.zeros(g, dtype)))


def equal_shares(active):
    """Eq. 1's split, ``[G, K]``: ``1 / n`` of W to each of the n transmitting links of a
    geometry (idle sub-channels lend their width), 0 elsewhere."""
    n = jnp.sum(active, axis=-1, keepdims=True)
    return jnp.where(active, 1.0 / jnp.maximum(n, 1), 0.0)


def _check_finite_result(name, arr):
    """``arr``: values (finite expected) or a bool ``[G]`` "row is finite" flag."""
    arr = np.asarray(arr)
    bad = ~arr if arr.dtype == bool else ~np.isfinite(arr)
    if bad.any():
        g = int(np.argwhere(bad)[0][0])
        raise SolverError(f"{name} is not finite for geometry {g}", geometry_index=g,
                          status="nonfinite")


def allocate(
    scheme,
    *,
    gain_linear,
    tx_power_mw,
    bandwidth_hz,
    weights=None,
    keep=None,
    n_subchannels=units.N_SUBCHANNELS,
    frame_bits=units.FRAME_BITS,
    frame_interval_s=units.FRAME_INTERVAL_S,
    noise_psd_dbm_hz=units.THERMAL_NOISE_DBM_HZ,
    noise_figure_db=units.NOISE_FIGURE_DB,
    joint_power=False,
    power_cap_mw=None,
    solver="jax",
    allocation=None,
    readings=None,
) -> Allocation:
    """Bandwidth (and optionally power) allocation of ``scheme`` over a batch of geometries.

    Args:
        scheme: a name in :data:`SCHEMES` (or its :class:`Scheme`; see the module
            docstring for each reading).
        gain_linear: ``[G, K]`` linear channel power gains of the K collaborators (>= 0).
        tx_power_mw: scalar or ``[G, K]`` transmit power, mW (>= 0).
        bandwidth_hz: total bandwidth W > 0, Hz (scalar, or ``[G]``).
        weights: ``[G, K]`` importance >= 0 (C-AOL, SmartCooper); None = all 1.
        keep: ``[G, K]`` bool judger mask (SmartCooper only; None = keep all).
        n_subchannels: N, at most this many collaborators transmit (one sub-channel each).
        frame_bits: V, raw frame volume, bit. frame_interval_s: T, latency budget, s.
        noise_psd_dbm_hz, noise_figure_db: receiver noise (rho_n of Eq. 1).
        joint_power: also choose the powers (shared budget, per-CAV caps); cvxpy only.
        power_cap_mw: per-CAV power cap with ``joint_power`` (scalar or ``[G, K]``).
        solver: ``"jax"`` (batched KKT solvers) or ``"cvxpy"`` (Clarabel, the reference).
        allocation: C-AOL's and SmartCooper's reading (:data:`ALLOCATION_READINGS`) when
            ``scheme`` is a name; default the sweep's, :data:`ALLOCATION_DEFAULT`.
        readings: a :class:`scjax.readings.Readings` instead (its ``allocation``).

    Returns:
        :class:`Allocation` of JAX arrays (every scheme); float64 when x64 is enabled and
        the gains are float64.

    Raises:
        InputError: ``keep`` is None for a scheme whose judger acts (SmartCooper).
    """
    spec = scheme_of(scheme, allocation, readings)
    keep_given = keep
    gain, power, weights, keep, dtype = link_inputs(
        spec, solver, gain_linear, tx_power_mw, weights, keep, frame_bits, frame_interval_s
    )
    shape = gain.shape
    w_hz = broadcast_g("bandwidth_hz", bandwidth_hz, shape[0])
    v.check_finite("noise_psd_dbm_hz", noise_psd_dbm_hz)
    v.check_finite("noise_figure_db", noise_figure_db)
    if not isinstance(joint_power, bool):
        raise InputError(f"joint_power must be a bool, got {joint_power!r}")
    rule = spec.allocation_rule

    iterations = np.zeros(shape[0], np.int32)
    gap = np.zeros(shape[0])
    if joint_power:
        if solver != "cvxpy":
            raise InputError("joint_power=True is solved by solver='cvxpy' (got solver='jax')")
        rho = float(units.noise_psd_mw_hz(noise_psd_dbm_hz, noise_figure_db))
        active = active_links(spec, gain, weights, keep)
        budget = np.where(active, power, 0.0).sum(1)
        active &= budget[:, None] > 0
        cap = (np.full(shape, np.inf) if power_cap_mw is None
               else broadcast_gk("power_cap_mw", power_cap_mw, shape))
        active &= cap > 0
        check_subchannels(n_subchannels, active.sum(1), spec.name)
        check_keep(spec, keep_given)  # after the arguments' own checks
        sigma_budget = gain * np.maximum(budget, 1e-300)[:, None] / (rho * w_hz[:, None])
        cap_frac = np.minimum(cap / np.maximum(budget, 1e-300)[:, None], 1.0)
        if not spec.fuses:
            beta = q = np.zeros(shape)
        else:
            w_use = weights if spec.weighted else np.ones(shape)
            beta, q = cvx_programs().joint_shares(sigma_budget, w_use, active, cap_frac,
                                       maxmin=RULES[rule].maxmin)
        power = q * budget[:, None]
        sigma = gain * power / (rho * w_hz[:, None])
    elif solver == "jax":
        active = active_links(spec, gain * power, weights, keep)
        check_subchannels(n_subchannels, active.sum(1), spec.name)
        check_keep(spec, keep_given)  # after the arguments' own checks
        if not spec.fuses:  # nothing to solve: no program compiled for it
            return _nothing_allocated(shape, dtype)
        scalars = np.array([frame_bits, frame_interval_s, noise_psd_dbm_hz, noise_figure_db], dtype)
        res, finite = _jax_allocate(
            gain.astype(dtype), power.astype(dtype), w_hz.astype(dtype), weights.astype(dtype),
            active, scalars, rule=rule, compresses=spec.compresses,
        )
        _check_finite_result("allocation", np.asarray(finite))
        return res
    else:
        s_hz = np.asarray(channel.spectral_snr_hz(
            gain_linear=gain, tx_power_mw=power,
            noise_psd_dbm_hz=noise_psd_dbm_hz, noise_figure_db=noise_figure_db,
        ), float)
        sigma = s_hz / w_hz[:, None]
        active = active_links(spec, sigma, weights, keep)
        check_subchannels(n_subchannels, active.sum(1), spec.name)
        check_keep(spec, keep_given)  # after the arguments' own checks
        beta, iterations, gap = _solve_cvxpy(rule, sigma, weights, active)
    _check_finite_result("bandwidth share", beta)
    return _assemble(
        jnp.asarray(beta, dtype), jnp.asarray(sigma, dtype), jnp.asarray(w_hz, dtype),
        jnp.asarray(power, dtype), jnp.asarray(weights, dtype), jnp.asarray(active),
        jnp.asarray(iterations), jnp.asarray(gap, dtype),
        jnp.asarray(frame_bits, dtype), jnp.asarray(frame_interval_s, dtype),
        rule=rule, compresses=spec.compresses,
    )


@cached_jit(static_argnames=("rule", "compresses"))
def _jax_allocate(gain, power, bandwidth_hz, weights, active, scalars, *, rule, compresses):
    """The fixed-power JAX path in one compiled call: ``(Allocation, finite [G])``.

    ``scalars`` = (frame_bits, frame_interval_s, noise_psd_dbm_hz, noise_figure_db). The
    program depends on the scheme only through its rule and whether it compresses, so
    C-AOL and SmartCooper (whose judger acts through ``active``) share one.
    """
    dtype = gain.dtype
    frame_bits, frame_interval_s, noise_psd_dbm_hz, noise_figure_db = scalars
    s_hz = channel.spectral_snr_hz(gain_linear=gain, tx_power_mw=power,
                                   noise_psd_dbm_hz=noise_psd_dbm_hz,
                                   noise_figure_db=noise_figure_db)
    sigma = (s_hz / bandwidth_hz[:, None]).astype(dtype)
    G = gain.shape[0]
    iterations, gap = jnp.zeros(G, jnp.int32), jnp.zeros(G, dtype)
    beta, iterations, gap = RULES[rule].shares_jax(sigma, weights, active, iterations, gap)
    res = _assemble(beta, sigma, bandwidth_hz, power, weights, active, iterations, gap,
                    frame_bits, frame_interval_s, rule=rule, compresses=compresses)
    finite = jnp.ones(G, bool)
    for leaf in jax.tree.leaves(res):
        finite &= jnp.all(jnp.isfinite(leaf.reshape(G, -1)), axis=1)
    return res, finite


def _solve_cvxpy(rule, sigma, weights, active):
    """Clarabel shares ``[G, K]``, iterations ``[G]`` (0) and gap ``[G]`` (0) of ``rule``
    (the sum rate solved centrally: the reference TWD's gap is measured against)."""
    G = sigma.shape[0]
    return RULES[rule].shares_cvxpy(sigma, weights, active), np.zeros(G, np.int32), np.zeros(G)


# --- the allocation rules (one frozen description each) ------------------------------


def _none_jax(sigma, weights, active, iterations, gap):
    return jnp.zeros_like(sigma), iterations, gap


def _equal_jax(sigma, weights, active, iterations, gap):
    return equal_shares(active).astype(sigma.dtype), iterations, gap


def _maxmin_jax(sigma, weights, active, iterations, gap):
    return (kkt.maxmin_shares(sigma, active, n_steps=kkt.newton_steps(sigma.dtype, "maxmin")),
            iterations, gap)


def _dual_jax(sigma, weights, active, iterations, gap):
    return twd.dual_decomposition(sigma, active, twd.default_tolerance(sigma.dtype),
                                  twd.DEFAULT_MAX_ITERATIONS)


def _weighted_jax(sigma, weights, active, iterations, gap):
    return (kkt.weighted_shares(sigma, weights, active, n_steps=kkt.newton_steps(sigma.dtype)),
            iterations, gap)


def _none_cvxpy(sigma, weights, active):
    return np.zeros(sigma.shape)


def _equal_cvxpy(sigma, weights, active):  # a closed form: no program to solve
    return np.asarray(equal_shares(jnp.asarray(active)), float)


def _maxmin_cvxpy(sigma, weights, active):
    return cvx_programs().maxmin_shares(sigma, active)


def _sum_rate_cvxpy(sigma, weights, active):
    return cvx_programs().weighted_shares(sigma, np.ones_like(sigma), active)


def _weighted_cvxpy(sigma, weights, active):
    return cvx_programs().weighted_shares(sigma, weights, active)


@dataclasses.dataclass(frozen=True)
class AllocationRule:
    """How a scheme splits the band over its transmitting links (``Scheme.allocation_rule``
    names one).

    Attributes:
        name: the rule's name.
        summary: one line.
        shares_jax: ``(sigma, weights, active, iterations, gap) -> (beta, iterations, gap)``,
            the batched JAX shares ``[G, K]`` (fractions of W) inside the compiled program.
        shares_cvxpy: ``(sigma, weights, active) -> beta``, Clarabel's (the reference).
        objective: ``(capacity, fused, weights) -> [G]``, the rule's own objective, bit/s.
        weighted: the rule reads the caller's importance weights (a zero weight: no share).
        maxmin: the joint-power program maximises the least rate (else the weighted sum).
    """

    name: str
    summary: str
    shares_jax: Callable
    shares_cvxpy: Callable
    objective: Callable
    weighted: bool = False
    maxmin: bool = False


#: The allocation rules, by name.
RULES: Mapping[str, AllocationRule] = MappingProxyType({r.name: r for r in (
    AllocationRule("none", "nobody transmits", _none_jax, _none_cvxpy, _no_objective),
    AllocationRule("max_min", "equal rates (Jain's index 1)", _maxmin_jax, _maxmin_cvxpy,
                   _max_min_objective, maxmin=True),
    AllocationRule("sum_rate_dual", "the sum rate by distributed dual decomposition",
                   _dual_jax, _sum_rate_cvxpy, _sum_rate_objective),
    AllocationRule("weighted_sum_rate", "the importance-weighted sum rate", _weighted_jax,
                   _weighted_cvxpy, _weighted_objective, weighted=True),
    AllocationRule("equal_split", "Eq. 1: W / n to each of n transmitting links", _equal_jax,
                   _equal_cvxpy, _sum_rate_objective),
)})


__all__ = ["ALLOCATION_DEFAULT", "ALLOCATION_READINGS", "ALLOCATION_RULES", "MIN_BANDWIDTH_RULES",
           "RULES", "SCHEMES", "Allocation", "AllocationReading", "AllocationRule", "Scheme",
           "active_links", "allocate", "allocation_reading", "check_keep", "equal_shares",
           "scheme_of"]
