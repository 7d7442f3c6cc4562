"""TWD (transmission with distribution): sum-rate allocation by dual decomposition.

Reading. The paper's TWD baseline follows Lyu et al.'s distributed optimisation of the
communication; here it is the classic price-based decomposition of the sum-rate problem

    maximise  sum_k b_k log2(1 + s_k / b_k)   s.t.  sum_k b_k <= W,

in which no node needs the others' channels. The ego broadcasts a bandwidth price
``lambda``; each CAV solves its own sub-problem ``max_b C_k(b) - lambda b`` (closed form up to
one scalar inversion: ``phi(s_k / b) = lambda ln 2``) and reports its demand ``b_k(lambda)``;
the ego only sees the total demand and moves the price until the demand fills W. TWD sends
its frames uncompressed (``alpha = 1``), so its cost is the data age ``V / C``.

Price update. The dual function is convex in ``lambda`` and its derivative is
``W - sum_k b_k(lambda)``; the ego runs the Illinois variant of regula falsi on
``ln(sum_k b_k / W)`` in ``ln lambda``. The starting bracket comes from one round of
local reports (each CAV's price at which it would take all of W alone, and W/n), so every
iterate stays bracketed. The allocation returned is the demand at the bracket's feasible
end (total demand <= W), and it moves monotonically toward the optimum, so the objective
gap to the centralised optimum never increases. ``iterations`` counts price broadcasts
(the two bracket ends included).

Centralised optimum (the reference for the gap). With equal weights the KKT conditions give
every link the same SNR ``x = S / W`` with ``S = sum_k s_k``: ``b_k = W s_k / S`` and a sum
rate of ``W log2(1 + S / W)``. The tests also check it against Clarabel.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from scjax.allocation._common import phi_inverse_u, phi_u, rate_nats
from scjax.allocation.kkt import masked_max


def default_tolerance(dtype) -> float:
    """Stopping tolerance on ``|ln(total demand / W)|`` per dtype."""
    return 1e-13 if jnp.dtype(dtype) == jnp.float64 else 2e-6


DEFAULT_MAX_ITERATIONS = 100


def _demand(t, sigma, active):
    """Each CAV's answer to the price ``lambda = e^t / ln 2``: its share of W."""
    u = phi_inverse_u(jnp.exp(t))
    return jnp.where(active, sigma / jnp.expm1(u), 0.0)


def dual_decomposition_one(sigma, active, tol, max_iterations):
    """One geometry: ``(beta [K], iterations, gap)``; shares in units of W."""
    active = active & (sigma > 0)
    sg = jnp.where(active, sigma, 1.0)
    n = jnp.sum(active).astype(sg.dtype)
    any_active = n > 0
    lo = jnp.log(masked_max(phi_u(jnp.log1p(sg)), active))
    hi = jnp.log(masked_max(phi_u(jnp.log1p(n * sg)), active))

    def log_demand(t):
        beta = _demand(t, sg, active)
        return jnp.log(jnp.where(any_active, jnp.sum(beta), 1.0)), beta

    fa, _ = log_demand(lo)
    fb, beta_b = log_demand(hi)
    fa = jnp.maximum(fa, 0.0)  # demand >= W at lo, up to rounding
    fb = jnp.minimum(fb, 0.0)
    it0 = jnp.where(any_active, 2, 0).astype(jnp.int32)

    def not_done(c):
        a, fa, b, fb, side, it, beta_b = c
        return (it < max_iterations) & (-fb > tol) & (fa - fb > 0)

    def step(c):
        a, fa, b, fb, side, it, beta_b = c
        t = (a * fb - b * fa) / (fb - fa)
        t = jnp.where((t > a) & (t < b), t, 0.5 * (a + b))
        ft, beta_t = log_demand(t)
        feasible = ft <= 0
        # Illinois: halve the retained end's value when the same side moves twice.
        fa = jnp.where(feasible & (side == -1), 0.5 * fa, fa)
        fb = jnp.where(~feasible & (side == 1), 0.5 * fb, fb)
        a, fa = jnp.where(feasible, a, t), jnp.where(feasible, fa, ft)
        b, fb = jnp.where(feasible, t, b), jnp.where(feasible, ft, fb)
        beta_b = jnp.where(feasible, beta_t, beta_b)
        side = jnp.where(feasible, -1, 1).astype(jnp.int32)
        return a, fa, b, fb, side, it + 1, beta_b

    carry = (lo, fa, hi, fb, jnp.int32(0), it0, beta_b)
    _, _, _, fb_end, _, it, beta = jax.lax.while_loop(not_done, step, carry)
    del fb_end
    best = jnp.log1p(jnp.sum(jnp.where(active, sg, 0.0)))
    got = jnp.sum(jnp.where(active, rate_nats(beta, sg), 0.0))
    gap = jnp.where(any_active, jnp.maximum(best - got, 0.0) / jnp.where(any_active, best, 1.0), 0.0)
    return beta, it, gap


@jax.jit
def dual_decomposition(sigma, active, tol, max_iterations):
    """Batched TWD: ``sigma, active [G, K]`` -> ``(beta [G, K], iterations [G], gap [G])``.

    ``sigma`` spectral SNR over the total bandwidth (``s_k / W``), ``tol`` the stopping
    tolerance on ``|ln(demand / W)|`` (see :func:`default_tolerance`), ``max_iterations``
    the most price broadcasts (pass a small number to inspect intermediate iterates).
    """
    fn = functools.partial(dual_decomposition_one, tol=tol, max_iterations=max_iterations)
    return jax.vmap(fn)(sigma, active)


@jax.jit
def centralised_shares(sigma, active):
    """The sum-rate optimum in closed form: ``beta_k = sigma_k / sum_j sigma_j``."""
    act = active & (sigma > 0)
    s = jnp.where(act, sigma, 0.0)
    total = jnp.sum(s, axis=-1, keepdims=True)
    return jnp.where(total > 0, s / jnp.where(total > 0, total, 1.0), 0.0)
