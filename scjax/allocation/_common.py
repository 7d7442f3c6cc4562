"""Shared pieces of the allocation stage: the result type, Jain's index, input checks,
and the scalar inverses every solver is built on.

Units. A collaborator ``k`` with spectral SNR ``s_k = g_k p_k / rho_n`` (Hz) given the
bandwidth share ``b_k`` (Hz) carries ``C_k = b_k log2(1 + s_k / b_k)`` bit/s (Eq. 1 with
the equal split ``b = W/N`` generalised to any share). The solvers work per geometry in
units of the total bandwidth W: ``beta_k = b_k / W``, ``sigma_k = s_k / W`` and rates in
nats per Hz of W, ``rho_k = beta_k ln(1 + sigma_k / beta_k)``. With ``x = sigma / beta``
(the SNR) and ``u = ln(1 + x)`` two scalar functions appear:

* the marginal rate ``d rho / d beta = phi(x) = ln(1 + x) - x / (1 + x) = u + expm1(-u)``
  (increasing, 0 at x = 0), inverted by :func:`phi_inverse_u`;
* the rate per unit SNR-bandwidth ``rho / sigma = ln(1 + x) / x = u / expm1(u)``
  (decreasing from 1), inverted through ``L = ln(sigma / rho)`` by :func:`psi_inverse_u`.

Both inverses are two Halley steps from asymptotic starting points (the derivatives come
free with the function), accurate to ~1e-14 relative in float64 over the whole range the
solvers visit (checked against SciPy's brentq in the tests).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from scjax import _validate as v
from scjax.errors import InputError

SOLVERS = ("jax", "cvxpy")

LN2 = math.log(2.0)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Allocation:
    """Result of one scheme over a batch of geometries (a pytree; all leaves are arrays).

    Attributes (``[G, K]`` unless noted; K collaborators, the ego excluded):
        bandwidth_hz: share ``b_k`` of the total bandwidth W given to each collaborator, Hz
            (0 where not fused; ``sum_k b_k <= W``).
        tx_power_mw: transmit power used, mW (the input power, or the solved power with
            ``joint_power=True``; 0 where not fused).
        capacity_bps: ``b_k log2(1 + g_k p_k / (rho_n b_k))``, bit/s (0 where not fused).
        alpha: Eq. 2's budget ``alpha* = min(1, C T / V)`` for the compressing schemes, 1
            for TWD (uncompressed), 0 where not fused. What the codec sends, when it
            arrives and whether it is fused is :func:`scjax.delivery.deliver`'s.
        fused: bool, the collaborator transmits (has a share and a positive capacity).
        objective: ``[G]`` the scheme's own objective at the returned allocation, bit/s:
            ``sum_k w_k C_k`` (the weighted sum rate), ``sum_k C_k`` (TWD, and the equal
            split), ``min_k C_k`` over the fused (TWF), 0 (No Fusion).
        jain_index: ``[G]`` Jain's index of the fused collaborators' capacities (1 when
            none or one is fused).
        iterations: ``[G]`` int32, price broadcasts of TWD's distributed algorithm (0 for
            the other schemes and for the centralised cvxpy solution).
        gap: ``[G]`` TWD's relative objective gap to the centralised optimum, >= 0
            (0 for the other schemes).
    """

    bandwidth_hz: jax.Array
    tx_power_mw: jax.Array
    capacity_bps: jax.Array
    alpha: jax.Array
    fused: jax.Array
    objective: jax.Array
    jain_index: jax.Array
    iterations: jax.Array
    gap: jax.Array


def jain_index(rates, mask=None):
    """Jain's fairness index ``(sum x)^2 / (n sum x^2)`` over the last axis, in [1/n, 1].

    ``rates``: ``[..., K]`` >= 0; ``mask``: ``[..., K]`` bool, the entries that count
    (default all). Returns ``[...]``; 1 where fewer than one entry counts or all counted
    rates are 0 (nobody is starved relative to anybody else).
    """
    v.check_nonnegative("rates", rates)
    return _jain(jnp.asarray(rates), None if mask is None else jnp.asarray(mask, bool))


def _jain(rates, mask):
    if mask is None:
        mask = jnp.ones(rates.shape, bool)
    x = jnp.where(mask, rates, 0.0)
    n = jnp.sum(mask, axis=-1)
    s1 = jnp.sum(x, axis=-1)
    s2 = jnp.sum(x * x, axis=-1)
    ok = (n > 1) & (s2 > 0)
    return jnp.where(ok, s1 * s1 / jnp.where(ok, n * s2, 1.0), 1.0).astype(rates.dtype)


# --- scalar inverses (elementwise, any dtype) ------------------------------------------


def phi_u(u):
    """``phi = u + expm1(-u) = ln(1+x) - x/(1+x)`` for ``u = ln(1+x) >= 0`` (series near 0)."""
    ser = u * u * (0.5 - u * (1 / 6 - u * (1 / 24 - u * (1 / 120 - u * (1 / 720 - u / 5040)))))
    return jnp.where(u < 0.02, ser, u + jnp.expm1(-u))


def one_minus_exp_neg(u):
    """``1 - e^{-u}`` (accurate near 0)."""
    return -jnp.expm1(-u)


def phi_inverse_u(m, n_iter: int = 2):
    """``u = ln(1 + x)`` with ``phi(x) = m`` (m > 0): Halley's method on the convex
    ``h(u) = u + expm1(-u) - m`` (``h' = 1 - e^{-u}``, ``h'' = e^{-u}``: one ``expm1`` a step)."""
    a = jnp.sqrt(2.0 * m)
    u = jnp.where(m < 1.0, a * (1.0 + a / 6.0), m + 1.0 - jnp.exp(-(m + 1.0)))
    for _ in range(n_iter):
        em = jnp.expm1(-u)
        ser = u * u * (0.5 - u * (1 / 6 - u * (1 / 24 - u * (1 / 120 - u * (1 / 720 - u / 5040)))))
        h = jnp.where(u < 0.02, ser, u + em) - m
        d1, d2 = -em, 1.0 + em
        u = u - 2.0 * h * d1 / (2.0 * d1 * d1 - h * d2)
    return u


def _psi_halley_step(u, L):
    """One Halley step on ``f(u) = ln(expm1(u) / u) = L`` (convex, increasing); two
    transcendentals a step (``f = u + ln((1 - e^{-u}) / u)``), series below u = 0.05."""
    small = u < 0.05
    us = jnp.maximum(u, 0.05)
    em = jnp.expm1(-us)
    f = jnp.where(small, u * (0.5 + u * (1 / 24 - u * u * (1 / 2880 - u * u / 181440))),
                  us + jnp.log(-em / us))
    d1 = jnp.where(small, 0.5 + u * (1 / 12 - u * u / 720 * (1 - u * u / 42)),
                   1.0 / (-em) - 1.0 / us)
    d2 = jnp.where(small, 1 / 12 - u * u / 240, -(1.0 + em) / (em * em) + 1.0 / (us * us))
    r = f - L
    return u - 2.0 * r * d1 / (2.0 * d1 * d1 - r * d2)


def psi_inverse_u(log_ratio, n_iter: int = 2):
    """``u = ln(1 + x)`` with ``ln(1+x)/x = rho/sigma``, given ``L = ln(sigma/rho) > 0``.

    This is the SNR at which a link of spectral SNR sigma reaches the rate rho; its
    bandwidth is then ``rho / u``. Halley's method from the asymptotes
    ``u ~ 2L - L^2/3 + L^3/27`` (small L) and ``u ~ L + ln(1 + L + ln(1 + L))`` (large L).
    """
    L = log_ratio
    small = 2.0 * L - L * L / 3.0 + L**3 / 27.0
    big = L + jnp.log(L + 1.0 + jnp.log1p(L))
    u = jnp.where(L < 0.7, small, big)
    for _ in range(n_iter):
        u = _psi_halley_step(u, L)
    return u


def capacity_from_shares(beta, sigma, bandwidth_hz):
    """Eq. 1 over allocated shares in the solvers' units: ``C_k = W rho_k / ln 2``, bit/s.

    ``beta, sigma``: ``[G, K]`` shares and spectral SNRs in units of W; ``bandwidth_hz``:
    ``[G]`` W. The same quantity as :func:`scjax.channel.capacity_bps` over the share
    ``b_k = beta_k W`` (equal to rounding; tests/test_allocation.py checks it), evaluated
    from the quantities the solvers return so that the allocation is reported exactly as
    solved. Every capacity the allocation stage reports comes from here.
    """
    return bandwidth_hz[:, None] * rate_nats(beta, sigma) / LN2


def rate_nats(beta, sigma):
    """``beta ln(1 + sigma/beta)`` (0 at beta = 0), the rate per Hz of W in nats."""
    safe = jnp.where(beta > 0, beta, 1.0)
    return jnp.where(beta > 0, safe * jnp.log1p(sigma / safe), 0.0)


def low_snr(dtype) -> float:
    """Below this total spectral SNR (``n max_k sigma_k``, in units of W) the solvers use
    the low-SNR limit of their KKT conditions instead of iterating: there ``phi(u) = u^2/2``
    to a relative ``u/3`` (below the dtype's resolution), while the iteration's
    ``phi ~ sigma^2`` underflows (float32 near ``sigma = 1e-19``)."""
    return 1e-8 if jnp.dtype(dtype) == jnp.float32 else 1e-16


def u_max(dtype) -> float:
    """Largest ``u = ln(1+x)`` the solvers use: beyond it ``beta = sigma / expm1(u)`` is
    below every tolerance, and ``expm1`` stays finite."""
    return 60.0 if jnp.dtype(dtype) == jnp.float64 else 30.0


# --- host-side input handling ----------------------------------------------------------


def cvx_programs():
    """:mod:`scjax.allocation.cvx`, imported on first use: cvxpy takes about a second to
    import, and neither the JAX solvers nor ``--help`` need it."""
    from scjax.allocation import cvx

    return cvx


def float_dtype(gain_linear) -> np.dtype:
    """float64 when the caller enabled x64 and passes float64 data, else float32: never
    a narrower float (float16, bfloat16), whose range ends at 65504 (a bandwidth in Hz,
    a rate in bit/s overflow it) and whose smallest normal is 6e-5 (a link gain is
    1e-13..1e-3): the gains it holds are computed with in float32."""
    dt = np.asarray(gain_linear).dtype
    if not np.issubdtype(dt, np.floating) or dt.itemsize < 4:
        dt = np.dtype(float)
    return np.dtype(jax.dtypes.canonicalize_dtype(dt))


def check_solver(solver):
    if solver not in SOLVERS:
        raise InputError(f"solver must be one of {SOLVERS}, got {solver!r}")


def _concrete(name, value, what) -> np.ndarray:
    arr = v.as_float_array(name, value)
    if arr is None:
        raise InputError(f"{name} must be {what} (call allocate outside jit)")
    return arr


def _check_values(name, value, arr, *, positive: bool) -> None:
    """``arr`` (the float view of ``value``) finite and >= 0 (> 0 with ``positive``).

    The fast test is one min and one max (NaN propagates into both): enough to pass a valid
    array. Anything it does not pass goes to the full check of :mod:`scjax._validate`,
    which raises its one-line message naming the first bad value (or passes: a max
    that overflowed to inf never comes out of finite data)."""
    if arr.size:
        lo, hi = arr.min(), arr.max()
        fmax, tiny = v._limits()  # the float type JAX computes in bounds what passes
        if (lo >= tiny if positive else lo >= 0) and hi <= fmax:
            return
    (v.check_positive if positive else v.check_nonnegative)(name, value)


def _scalar(value) -> float | None:
    """``value`` as a float when it is a Python or NumPy float/int scalar, else None."""
    if isinstance(value, float | int | np.floating | np.integer):
        return float(value)
    return None


def check_positive_scalar(name, value) -> None:
    """:func:`scjax._validate.check_positive` with a fast path for a plain number."""
    x = _scalar(value)
    fmax, tiny = v._limits()
    if x is None or not (tiny <= x <= fmax):
        v.check_positive(name, value)


def check_gains(gain_linear) -> np.ndarray:
    arr = _concrete("gain_linear", gain_linear, "a concrete array")
    if arr.ndim != 2:
        raise InputError(
            f"gain_linear must be 2-d [n_geometries, n_collaborators], got shape {arr.shape}"
        )
    if arr.shape[0] < 1:
        raise InputError(f"gain_linear has no geometries (shape {arr.shape})")
    if arr.shape[1] < 1:
        raise InputError(f"gain_linear has no collaborators (shape {arr.shape}); K >= 1 required")
    _check_values("gain_linear", gain_linear, arr, positive=False)
    return arr


def broadcast_gk(name, value, shape, *, default=None) -> np.ndarray:
    """A scalar or ``[G, K]`` argument as a float ``[G, K]`` NumPy array (checked >= 0).

    The array is the caller's own (converted to float64 only if it is not already) or a
    read-only broadcast view of it: the allocation never writes into its inputs."""
    if value is None:
        value = default
    x = _scalar(value)
    if x is not None and 0 <= x <= v._limits()[0]:
        return np.full(shape, x)
    arr = _concrete(name, value, "a concrete array")
    _check_values(name, value, arr, positive=False)
    if arr.shape == shape:
        return arr
    try:
        return np.broadcast_to(arr, shape)
    except ValueError as exc:
        raise InputError(f"{name} must be a scalar or of shape {shape}, got {arr.shape}") from exc


def broadcast_g(name, value, n_geometries) -> np.ndarray:
    """A scalar or ``[G]`` argument (checked finite and > 0) as a float ``[G]`` array."""
    x = _scalar(value)
    if x is not None and x > 0 and x < math.inf:
        return np.full(n_geometries, x)
    arr = _concrete(name, value, "concrete")
    _check_values(name, value, arr, positive=True)
    if arr.shape == (n_geometries,):
        return arr
    try:
        return np.broadcast_to(arr, (n_geometries,))
    except ValueError as exc:
        raise InputError(
            f"{name} must be a scalar or of shape ({n_geometries},), got {arr.shape}"
        ) from exc


def keep_mask(keep, shape) -> np.ndarray:
    if keep is None:
        return np.ones(shape, bool)
    arr = np.asarray(keep)
    if arr.dtype != bool:
        raise InputError(f"keep must be a bool mask of shape {shape}, got dtype {arr.dtype}")
    if arr.shape == shape:
        return arr
    try:
        return np.broadcast_to(arr, shape)
    except ValueError as exc:
        raise InputError(f"keep must be of shape {shape}, got {arr.shape}") from exc


def check_subchannels(n_subchannels, n_transmitting: np.ndarray, scheme: str) -> int:
    """Each fused collaborator occupies one sub-channel: at most N transmit at once."""
    n = v.check_int_range("n_subchannels", n_subchannels, 1, 1 << 16)
    worst = int(n_transmitting.max(initial=0))
    if worst > n:
        g = int(np.argmax(n_transmitting))
        raise InputError(
            f"n_subchannels={n} is fewer than the {worst} collaborators that transmit under "
            f"{scheme!r} in geometry {g}; each transmitting collaborator occupies one "
            "sub-channel, so pass n_subchannels >= that count"
        )
    return n


def link_inputs(scheme, solver, gain_linear, tx_power_mw, weights, keep, frame_bits,
                frame_interval_s):
    """The boundary checks :func:`allocate` and :func:`min_bandwidth_hz` share.

    ``scheme``: the :class:`~scjax.allocation.schemes.Scheme` (already looked up).
    Returns ``(gain, power, weights, keep, dtype)``: gains ``[G, K]``, powers, weights and
    the judger mask broadcast to ``[G, K]`` (the mask all True unless the scheme uses the
    judger), and the float dtype of the outputs.
    """
    check_solver(solver)
    gain = check_gains(gain_linear)
    shape = gain.shape
    power = broadcast_gk("tx_power_mw", tx_power_mw, shape)
    weights = broadcast_gk("weights", weights, shape, default=1.0)
    keep = keep_mask(keep, shape)  # checked for every scheme, used by the judger's only
    if not scheme.uses_judger:
        keep = np.ones(shape, bool)
    check_positive_scalar("frame_bits", frame_bits)
    check_positive_scalar("frame_interval_s", frame_interval_s)
    return gain, power, weights, keep, float_dtype(gain_linear)
