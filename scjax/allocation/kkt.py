"""Batched JAX solvers of the bandwidth allocations from their KKT conditions.

Each kernel is written for one geometry (arrays ``[K]`` in units of the total bandwidth W,
see :mod:`scjax.allocation._common`) with every reduction over the leading (link) axis, so
the same function runs on ``[K, G]`` arrays: the batched entry points transpose ``[G, K]``
to ``[K, G]`` so that the geometries are the contiguous axis (XLA:CPU vectorises along it;
with K = 3 as the minor axis ``expm1`` costs ~4x more, measured). The number of Newton
steps is static (:func:`newton_steps`), so a batch costs the same whatever its data.
Float32 and float64 run the same steps; the tests hold float64 to round-off and float32
to 1e-4 of the float64 answer.

Weighted sum-rate (C-AOL, SmartCooper; TWD's centralised optimum with unit weights)::

    maximise  sum_k w_k beta_k ln(1 + sigma_k / beta_k)   s.t.  sum_k beta_k <= 1.

The objective is strictly concave and its marginal is infinite at ``beta_k = 0``, so every
active link (``w_k > 0``, ``sigma_k > 0``) gets a share and the KKT conditions are
``w_k phi(x_k) = mu`` with ``x_k = sigma_k / beta_k`` and one price ``mu`` for the
bandwidth: ``beta_k(mu) = sigma_k / phi^{-1}(mu / w_k)`` and ``sum_k beta_k(mu) = 1``.

Max-min rate (TWF)::

    maximise  r   s.t.  beta_k ln(1 + sigma_k / beta_k) >= r,  sum_k beta_k <= 1.

At the optimum all rates are equal (a link above the minimum could hand bandwidth to the
others), so ``r`` solves ``sum_k beta_k(r) = 1`` with ``beta_k(r)`` the share at which link
k reaches ``r``: ``psi(u_k) = ln(sigma_k / r)`` with ``psi(u) = ln(expm1(u) / u)``.

Both are solved the same way, by Newton's method on the whole KKT system at once (the
nested solve of docs/design.md, "Allocation": outer price or rate and inner per-link
inverse, with both levels linearised together): unknowns ``t`` (``ln mu`` or ``ln r``)
and ``u_k = ln(1 + x_k)``, equations ``phi(u_k) = e^t / w_k`` (weighted) or
``psi(u_k) = ln sigma_k - t`` (max-min), per link, and
``ln sum_k sigma_k / expm1(u_k) = 0``. The Jacobian is an arrow (each link's equation
involves only its ``u_k`` and ``t``), so a step eliminates the ``u_k`` and solves one
scalar equation for ``dt``: one ``expm1`` per link a step (and a ``log`` for max-min),
against the five or so of a nested solve. The start is the upper end
of the bracket of ``t`` (weighted ``[max_k w_k phi(sigma_k), max_k w_k phi(n sigma_k)]``:
at the lower end the best link alone takes all of W, at the upper one every link takes
at most W/n; max-min ``[min_k ln(1 + n sigma_k)/n, min_k ln(1 + sigma_k)]``), with the
``u_k`` from one Halley step of the per-link inverse there. Safeguards: ``t`` stays in its
bracket, a ``u_k`` at most halves in one step and stays below a cap (weighted:
:func:`u_max`, beyond which a share is below every tolerance; max-min: where ``expm1``
would overflow).

Low SNR. When every link's SNR is tiny (``n max_k sigma_k`` below :func:`low_snr`),
``phi(u) = u^2 / 2`` to below the dtype's resolution and the weighted KKT conditions solve
in closed form: ``u_k = sqrt(2 mu / w_k)``, so ``beta_k`` is proportional to
``sigma_k sqrt(w_k)``. That limit is returned there (the iteration's ``phi ~ sigma^2``
would underflow: float32 near ``sigma = 1e-19``).

Both return shares rescaled to sum exactly to 1 (the constraint is active at the
optimum), so ``sum_k b_k <= W`` holds to rounding.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from scjax._jit import cached_jit
from scjax.allocation._common import (
    low_snr,
    phi_inverse_u,
    phi_u,
    psi_inverse_u,
    u_max,
)

__all__ = [
    "is_low_snr",
    "link_sum",
    "masked_max",
    "masked_min",
    "maxmin_one",
    "maxmin_shares",
    "newton_steps",
    "weighted_bracket",
    "weighted_one",
    "weighted_shares",
]


def newton_steps(dtype, rule: str = "weighted") -> int:
    """Newton steps of ``rule`` ("weighted" or "maxmin"), enough for round-off in either
    dtype."""
    # Measured from the upper bracket end against the nested solver run to 12 steps, on
    # 500,000 random highway geometries (K = 2..4, 4/8/12 mW, 100/200 MHz): weighted 3e-8
    # after 5 steps, 3e-14 after 6; max-min 7e-10 after 4, 4e-12 after 5 (the max-min
    # shares of links far below the others are conditioned no better). On 200,000
    # geometries with sigma over 1e-6..1e7 and weights over 0.05..1, weighted needs 7
    # (2e-11 after 6, 2e-14 after 7); max-min 7e-10 after 5, as after 7.
    del dtype
    return 7 if rule == "weighted" else 5


def _rows(op, x):
    """``op`` folded over the leading (link) axis, row by row: K is small and static, so
    the fold stays elementwise and XLA fuses it with the arithmetic around it (a reduce
    would end the fusion: one loop per reduction per Newton step)."""
    out = x[0]
    for k in range(1, x.shape[0]):
        out = op(out, x[k])
    return out


def link_sum(x):
    """Sum over the leading (link) axis (a count for a bool mask, as ``jnp.sum``)."""
    return _rows(jnp.add, x.astype(jnp.int32) if x.dtype == bool else x)


def _fold(op, reduce, x, axis):
    """``reduce(x, axis)``; along the leading axis by :func:`_rows` (fused) instead."""
    return _rows(op, x) if axis == 0 else reduce(x, axis)


def masked_max(x, mask, empty=1.0, axis=None):
    """Max of ``x`` over ``mask`` (``empty`` when the mask is all False) along ``axis``."""
    return jnp.where(_fold(jnp.logical_or, jnp.any, mask, axis),
                     _fold(jnp.maximum, jnp.max, jnp.where(mask, x, -jnp.inf), axis), empty)


def masked_min(x, mask, empty=1.0, axis=None):
    """Min of ``x`` over ``mask`` (``empty`` when the mask is all False) along ``axis``."""
    return jnp.where(_fold(jnp.logical_or, jnp.any, mask, axis),
                     _fold(jnp.minimum, jnp.min, jnp.where(mask, x, jnp.inf), axis), empty)


def _phi_and_slope(u):
    """``phi(u) = u - x / (1 + x)``, ``phi'(u) = x / (1 + x)`` and ``x = expm1(u)``
    (series for phi near 0); ``e^{-u} = 1 / (1 + x)`` is never formed as ``1 + expm1(-u)``,
    which cancels for large u."""
    x = jnp.expm1(u)
    slope = x / (1.0 + x)
    ser = u * u * (0.5 - u * (1 / 6 - u * (1 / 24 - u * (1 / 120 - u * (1 / 720 - u / 5040)))))
    return jnp.where(u < 0.02, ser, u - slope), slope, x


def _psi_and_slope(u):
    """``psi(u) = ln(expm1(u) / u)``, ``psi'(u) = (1 + x) / x - 1 / u`` and ``x = expm1(u)``
    (series below u = 0.05, where both cancel)."""
    x = jnp.expm1(u)
    small = u < 0.05
    us = jnp.where(small, 1.0, u)
    xs = jnp.where(small, 1.0, x)
    f = jnp.where(small, u * (0.5 + u * (1 / 24 - u * u * (1 / 2880 - u * u / 181440))),
                  jnp.log(xs / us))
    d1 = jnp.where(small, 0.5 + u * (1 / 12 - u * u / 720 * (1 - u * u / 42)),
                   (1.0 + xs) / xs - 1.0 / us)
    return f, d1, x


def _arrow_newton(residual, t0, u0, lo, hi, active, n_steps, u_cap):
    """``n_steps`` Newton steps on ``residual(t, u) -> (r_k, dr_k/du_k, dr_k/dt, beta_k,
    dbeta_k/du_k)`` (per-link equations ``r_k = 0``) and ``ln sum_k beta_k = 0``.

    The per-link equations are eliminated: ``du_k = -(r_k + c_k dt) / d_k`` with
    ``d_k = dr_k/du_k`` and ``c_k = dr_k/dt``, which leaves one scalar equation for ``dt``.
    (A fixed count: under batching a convergence test would make the whole batch wait
    for its slowest geometry.)
    """

    def body(_, carry):
        t, u = carry
        r, d, c, beta, dbeta = residual(t, u)
        total = link_sum(beta)
        g = jnp.log(total)
        a = jnp.where(active, dbeta / (total * d), 0.0)  # d ln(sum beta) / d r_k
        dt = (link_sum(a * r) - g) / link_sum(-a * c)
        tn = jnp.clip(t + dt, lo, hi)
        un = u - (r + c * (tn - t)) / d
        un = jnp.where(active, jnp.clip(un, 0.5 * u, u_cap), 1.0)
        return tn, un

    return jax.lax.fori_loop(0, n_steps, body, (t0, u0))


def _prepare(sigma, weights, active):
    active = active & (sigma > 0) & (weights > 0)
    sg = jnp.where(active, sigma, 1.0)
    wmax = masked_max(weights, active, axis=0)
    wn = jnp.where(active, weights / wmax, 1.0)
    return sg, wn, active


def _normalise(beta):
    total = link_sum(beta)
    return jnp.where(total > 0, beta / jnp.where(total > 0, total, 1.0), 0.0)


def weighted_bracket(sigma, w_norm, active):
    """``ln mu`` bracket: best link alone takes all of W / every link takes <= W/n."""
    n = link_sum(active).astype(sigma.dtype)
    lo = masked_max(w_norm * phi_u(jnp.log1p(sigma)), active, axis=0)
    hi = masked_max(w_norm * phi_u(jnp.log1p(n * sigma)), active, axis=0)
    return jnp.log(lo), jnp.log(hi)


def weighted_one(sigma, weights, active, n_steps: int):
    """Weighted sum-rate shares ``beta [K]`` of one geometry (see the module docstring);
    ``[K, G]`` inputs give ``[K, G]`` (every reduction is over the leading axis)."""
    sg, wn, active = _prepare(sigma, weights, active)
    lo, hi = weighted_bracket(sg, wn, active)
    cap = jnp.asarray(u_max(sg.dtype), sg.dtype)
    inv_w = 1.0 / wn
    u0 = phi_inverse_u(jnp.minimum(jnp.exp(hi) * inv_w, phi_u(cap)), n_iter=1)

    def residual(t, u):  # phi(u_k) - mu / w_k
        f, slope, x = _phi_and_slope(u)
        m = jnp.exp(t) * inv_w
        beta = jnp.where(active, sg / x, 0.0)
        # d beta / d u = -sigma e^u / x^2 = -beta (1 + x) / x
        return (jnp.where(active, f - m, 0.0), slope, -m, beta, -beta * (1.0 + x) / x)

    _, u = _arrow_newton(residual, hi, jnp.where(active, u0, 1.0), lo, hi, active, n_steps, cap)
    newton = _normalise(jnp.where(active, sg / jnp.expm1(u), 0.0))
    limit = _normalise(jnp.where(active, sg * jnp.sqrt(wn), 0.0))
    return jnp.where(is_low_snr(sg, active), limit, newton)


def is_low_snr(sigma, active):
    """``n max_k sigma_k < low_snr(dtype)`` (see "Low SNR" in the module docstring)."""
    n = link_sum(active).astype(sigma.dtype)
    return n * masked_max(sigma, active, empty=0.0, axis=0) < low_snr(sigma.dtype)


def maxmin_one(sigma, active, n_steps: int):
    """Max-min (equal-rate) shares ``beta [K]`` of one geometry; ``[K, G]`` inputs give
    ``[K, G]``."""
    active = active & (sigma > 0)
    sg = jnp.where(active, sigma, 1.0)
    n = link_sum(active).astype(sg.dtype)
    nn = jnp.maximum(n, 1.0)
    lo = jnp.log(masked_min(jnp.log1p(nn * sg) / nn, active, axis=0))
    hi = jnp.log(masked_min(jnp.log1p(sg), active, axis=0))
    log_sg = jnp.log(sg)
    cap = jnp.asarray(0.9 * np.log(np.finfo(sg.dtype).max), sg.dtype)  # expm1 stays finite
    u0 = psi_inverse_u(jnp.maximum(log_sg - hi, jnp.finfo(sg.dtype).tiny), n_iter=1)

    def residual(t, u):  # psi(u_k) - ln(sigma_k / r)
        f, d1, x = _psi_and_slope(u)
        beta = jnp.where(active, sg / x, 0.0)
        return (jnp.where(active, f + t - log_sg, 0.0), d1, jnp.ones_like(u), beta,
                -beta * (1.0 + x) / x)

    _, u = _arrow_newton(residual, hi, jnp.where(active, u0, 1.0), lo, hi, active, n_steps, cap)
    return _normalise(jnp.where(active, sg / jnp.expm1(u), 0.0))


@cached_jit(static_argnames=("n_steps",))
def weighted_shares(sigma, weights, active, *, n_steps: int):
    """Batched weighted sum-rate shares: ``[G, K]`` -> ``[G, K]`` fractions of W."""
    return weighted_one(sigma.T, weights.T, active.T, n_steps).T


@cached_jit(static_argnames=("n_steps",))
def maxmin_shares(sigma, active, *, n_steps: int):
    """Batched max-min (equal-rate) shares: ``[G, K]`` -> ``[G, K]`` fractions of W."""
    return maxmin_one(sigma.T, active.T, n_steps).T
