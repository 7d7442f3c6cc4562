"""Batched JAX solvers of the bandwidth allocations from their KKT conditions.

Each kernel is written for one geometry (arrays ``[K]`` in units of the total bandwidth W,
see :mod:`scjax.allocation._common`) and batched with ``jax.vmap``; the number of Newton
steps is static (:func:`newton_steps`), so a batch costs the same whatever its data.
Float32 and float64 run the same steps; the tests hold float64 to round-off and float32
to 1e-4 of the float64 answer.

Weighted sum-rate (C-AOL, SmartCooper; TWD's centralised optimum with unit weights)::

    maximise  sum_k w_k beta_k ln(1 + sigma_k / beta_k)   s.t.  sum_k beta_k <= 1.

The objective is strictly concave and its marginal is infinite at ``beta_k = 0``, so every
active link (``w_k > 0``, ``sigma_k > 0``) gets a share and the KKT conditions are
``w_k phi(x_k) = mu`` with ``x_k = sigma_k / beta_k`` and one price ``mu`` for the
bandwidth: ``beta_k(mu) = sigma_k / phi^{-1}(mu / w_k)`` and ``sum_k beta_k(mu) = 1``. The
price is found by a safeguarded Newton iteration on ``ln sum beta(e^t)`` (nearly linear in
``t = ln mu``), started at the upper end of the bracket
``[max_k w_k phi(sigma_k), max_k w_k phi(n sigma_k)]`` (at the lower end the best link
alone would take all of W, at the upper one every link takes at most W/n); each step
inverts ``phi`` per link by two Halley steps (the nested solve of DESIGN.md, with Newton
and Halley in place of the two bisections).

Max-min rate (TWF)::

    maximise  r   s.t.  beta_k ln(1 + sigma_k / beta_k) >= r,  sum_k beta_k <= 1.

At the optimum all rates are equal (a link above the minimum could hand bandwidth to the
others), so ``r`` solves ``sum_k beta_k(r) = 1`` with ``beta_k(r)`` the share at which link
k reaches ``r``; safeguarded Newton on ``ln sum beta(e^t)`` in ``t = ln r`` within
``[min_k ln(1 + n sigma_k)/n, min_k ln(1 + sigma_k)]``, started at the upper end (the
function is convex there, so Newton descends monotonically).

Both return shares rescaled to sum exactly to 1 (the constraint is active at the
optimum), so ``sum_k b_k <= W`` holds to rounding.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from scjax.allocation._common import (
    one_minus_exp_neg,
    phi_inverse_u,
    phi_u,
    psi_inverse_u,
    u_max,
)


def newton_steps(dtype, rule: str = "weighted") -> int:
    """Outer safeguarded-Newton steps of ``rule`` ("weighted" or "maxmin"), enough for
    round-off in either dtype."""
    # Measured from the upper bracket end on 900,000 random highway geometries (K = 2..4,
    # 4/8/12 mW, 100/200 MHz), worst share error against 12 steps: weighted 3e-5 after 4
    # steps, 4e-10 after 5, 8e-16 after 6; max-min 8e-11 after 4, 3e-15 after 5.
    del dtype
    return 6 if rule == "weighted" else 5


def masked_max(x, mask, empty=1.0):
    """Max of ``x`` over ``mask`` (``empty`` when the mask is all False)."""
    return jnp.where(jnp.any(mask), jnp.max(jnp.where(mask, x, -jnp.inf)), empty)


def masked_min(x, mask, empty=1.0):
    """Min of ``x`` over ``mask`` (``empty`` when the mask is all False)."""
    return jnp.where(jnp.any(mask), jnp.min(jnp.where(mask, x, jnp.inf)), empty)


def _safeguarded_newton(fn, t0, lo, hi, n_steps, increasing):
    """Root of ``fn(t) -> (f, df)`` in ``[lo, hi]``: ``n_steps`` Newton steps, bisecting
    whenever a step leaves the bracket. (A fixed count: under ``vmap`` a convergence test
    would make the whole batch wait for its slowest geometry, and cost twice as much.)"""

    def body(_, carry):
        t, lo, hi = carry
        f, df = fn(t)
        above = f > 0 if increasing else f < 0
        lo = jnp.where(above, lo, t)
        hi = jnp.where(above, t, hi)
        safe_df = jnp.where(df != 0, df, 1.0)
        tn = t - f / safe_df
        ok = (df != 0) & (tn >= lo) & (tn <= hi) & jnp.isfinite(tn)
        return jnp.where(ok, tn, 0.5 * (lo + hi)), lo, hi

    t, _, _ = jax.lax.fori_loop(0, n_steps, body, (t0, lo, hi))
    return t


def weighted_demand(t, sigma, w_norm, active):
    """Shares ``beta_k(mu)`` at the price ``mu = e^t`` and ``d beta_k / d t``."""
    dtype = sigma.dtype
    m_cap = phi_u(jnp.asarray(u_max(dtype), dtype))
    m = jnp.minimum(jnp.exp(t) / w_norm, m_cap)
    u = phi_inverse_u(m)
    beta = jnp.where(active, sigma / jnp.expm1(u), 0.0)
    # d beta / d t = -beta * phi(x) (1 + x)^2 / x^2, and (1 + x) / x = 1 / (1 - e^{-u}).
    dbeta = jnp.where(active, -beta * m / one_minus_exp_neg(u) ** 2, 0.0)
    return beta, dbeta


def weighted_bracket(sigma, w_norm, active):
    """``ln mu`` bracket: best link alone takes all of W / every link takes <= W/n."""
    n = jnp.sum(active).astype(sigma.dtype)
    lo = masked_max(w_norm * phi_u(jnp.log1p(sigma)), active)
    hi = masked_max(w_norm * phi_u(jnp.log1p(n * sigma)), active)
    return jnp.log(lo), jnp.log(hi)


def _prepare(sigma, weights, active):
    active = active & (sigma > 0) & (weights > 0)
    sg = jnp.where(active, sigma, 1.0)
    wmax = masked_max(weights, active)
    wn = jnp.where(active, weights / wmax, 1.0)
    return sg, wn, active


def _normalise(beta):
    total = jnp.sum(beta)
    return jnp.where(total > 0, beta / jnp.where(total > 0, total, 1.0), 0.0)


def weighted_one(sigma, weights, active, n_steps: int):
    """Weighted sum-rate shares ``beta [K]`` of one geometry (see the module docstring)."""
    sg, wn, active = _prepare(sigma, weights, active)
    lo, hi = weighted_bracket(sg, wn, active)

    def fn(t):
        beta, dbeta = weighted_demand(t, sg, wn, active)
        total = jnp.sum(beta)
        return jnp.log(total), jnp.sum(dbeta) / total

    t = _safeguarded_newton(fn, hi, lo, hi, n_steps, increasing=False)
    beta, _ = weighted_demand(t, sg, wn, active)
    return _normalise(beta)


def maxmin_demand(t, log_sigma, active):
    """Shares at which each link reaches the rate ``r = e^t`` and ``d beta_k / d t``
    (``= r / phi``, the inverse of the link's marginal rate)."""
    r = jnp.exp(t)
    L = jnp.maximum(log_sigma - t, jnp.finfo(log_sigma.dtype).tiny)
    u = psi_inverse_u(L)
    beta = jnp.where(active, r / u, 0.0)
    dbeta = jnp.where(active, r / phi_u(u), 0.0)
    return beta, dbeta


def maxmin_one(sigma, active, n_steps: int):
    """Max-min (equal-rate) shares ``beta [K]`` of one geometry."""
    active = active & (sigma > 0)
    sg = jnp.where(active, sigma, 1.0)
    n = jnp.sum(active).astype(sg.dtype)
    nn = jnp.maximum(n, 1.0)
    lo = jnp.log(masked_min(jnp.log1p(nn * sg) / nn, active))
    hi = jnp.log(masked_min(jnp.log1p(sg), active))

    log_sg = jnp.log(sg)

    def fn(t):
        beta, dbeta = maxmin_demand(t, log_sg, active)
        total = jnp.sum(beta)
        return jnp.log(total), jnp.sum(dbeta) / total

    # ln sum beta is convex and increasing in t: Newton from the upper end converges
    # monotonically (from the midpoint it overshoots past hi when the root sits near hi).
    t = _safeguarded_newton(fn, hi, lo, hi, n_steps, increasing=True)
    beta, _ = maxmin_demand(t, log_sg, active)
    return _normalise(beta)


@functools.partial(jax.jit, static_argnames=("n_steps",))
def weighted_shares(sigma, weights, active, *, n_steps: int):
    """Batched weighted sum-rate shares: ``[G, K]`` -> ``[G, K]`` fractions of W."""
    return jax.vmap(functools.partial(weighted_one, n_steps=n_steps))(sigma, weights, active)


@functools.partial(jax.jit, static_argnames=("n_steps",))
def maxmin_shares(sigma, active, *, n_steps: int):
    """Batched max-min (equal-rate) shares: ``[G, K]`` -> ``[G, K]`` fractions of W."""
    return jax.vmap(functools.partial(maxmin_one, n_steps=n_steps))(sigma, active)
