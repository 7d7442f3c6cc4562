"""TWD (transmission with distribution): sum-rate allocation by dual decomposition.

Reading. The paper's TWD baseline follows Lyu et al.'s distributed optimisation of the
communication; here it is the classic price-based decomposition of the sum-rate problem

    maximise  sum_k b_k log2(1 + s_k / b_k)   s.t.  sum_k b_k <= W,

in which no node needs the others' channels. The ego broadcasts a bandwidth price
``lambda``; each CAV solves its own sub-problem ``max_b C_k(b) - lambda b`` (closed form up to
one scalar inversion: ``phi(s_k / b) = lambda ln 2``) and reports its demand ``b_k(lambda)``;
the ego only sees the total demand and moves the price until the demand fills W. TWD sends
its frames uncompressed (``alpha = 1``), so each takes ``V / C`` to send (scjax.delivery).

Price update. The dual function is convex in ``lambda`` and its derivative is
``W - sum_k b_k(lambda)``. With each demand every CAV also reports its local sensitivity
``d b_k / d ln lambda`` (a by-product of its own sub-problem), and the ego takes a Newton
step on ``ln(sum_k b_k / W)`` in ``ln lambda`` (a distributed Newton method on the dual),
falling back to bisection whenever the step leaves the bracket it keeps. The first
bracket comes from one round of local reports (each CAV's price at which it alone would
take all of W, and W/n). The ego stops when the total demand is within ``tol`` of W
(relative); a last message scales every demand by ``W / total`` so the allocation is
feasible and fills W. ``iterations`` counts price broadcasts, and ``gap`` is the
duality-gap certificate ``(g(lambda) - f(b)) / f(b)`` at the final price, where
``g(lambda) = sum_k [C_k(b_k(lambda)) - lambda b_k(lambda)] + lambda W`` is the dual
function: an upper bound on the centralised optimum that the ego can evaluate from the
CAVs' reports, so the returned allocation is within ``gap`` (relative) of the optimum.

With equal weights every CAV answers a price with the same SNR, so the demands are always
proportional to ``s_k`` and the final scaling already lands on the optimum; the price
iteration is what makes the total demand clear the band (and the certificate vanish).

Centralised optimum (the reference for the gap). With equal weights the KKT conditions give
every link the same SNR ``x = S / W`` with ``S = sum_k s_k``: ``b_k = W s_k / S`` and a sum
rate of ``W log2(1 + S / W)``. The tests also check it against Clarabel.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from scjax._jit import cached_jit
from scjax.allocation._common import one_minus_exp_neg, phi_inverse_u, phi_u, rate_nats, u_max
from scjax.allocation.kkt import is_low_snr, link_sum, masked_max

__all__ = ["DEFAULT_MAX_ITERATIONS", "centralised_shares", "default_tolerance",
           "dual_decomposition", "dual_decomposition_one"]


def default_tolerance(dtype) -> float:
    """Stopping tolerance on ``|ln(total demand / W)|`` per dtype."""
    return 1e-13 if jnp.dtype(dtype) == jnp.float64 else 2e-6


DEFAULT_MAX_ITERATIONS = 100


def _responses(t, sigma, active):
    """Each CAV's answer to the price ``lambda = e^t / ln 2``: its demand ``beta_k`` (share of
    W maximising ``C_k(b) - lambda b``) and that demand's sensitivity ``d beta_k / d t``."""
    m_cap = phi_u(jnp.asarray(u_max(sigma.dtype), sigma.dtype))
    m = jnp.minimum(jnp.exp(t), m_cap)
    u = phi_inverse_u(m)
    beta = jnp.where(active, sigma / jnp.expm1(u), 0.0)
    dbeta = jnp.where(active, -beta * m / one_minus_exp_neg(u) ** 2, 0.0)
    return beta, dbeta


def dual_decomposition_one(sigma, active, tol, max_iterations):
    """One geometry, ``[K]`` arrays: ``(beta [K], iterations, gap)``; shares in units of W.
    ``[K, G]`` arrays solve G geometries at once (every reduction is over the leading, link
    axis, and each geometry stops at its own iteration), giving ``[K, G]``, ``[G]``, ``[G]``."""
    active = active & (sigma > 0)
    sg = jnp.where(active, sigma, 1.0)
    n = link_sum(active).astype(sg.dtype)
    any_active = n > 0
    # One round of local reports: the price at which each CAV alone would take all of W,
    # and W/n; the ego keeps the largest of each, which brackets the clearing price.
    lo = jnp.log(masked_max(phi_u(jnp.log1p(sg)), active, axis=0))
    hi = jnp.log(masked_max(phi_u(jnp.log1p(n * sg)), active, axis=0))

    def broadcast(t):
        beta, dbeta = _responses(t, sg, active)
        total = jnp.where(any_active, link_sum(beta), 1.0)
        return beta, jnp.log(total), link_sum(dbeta) / total

    beta0, f0, df0 = broadcast(hi)
    it0 = jnp.where(any_active, 1, 0).astype(jnp.int32)

    def running(c):  # per geometry
        t, lo, hi, beta, f, df, it = c
        return (it < max_iterations) & (jnp.abs(f) > tol)

    def step(c):
        t, lo, hi, beta, f, df, it = c
        lo_n = jnp.where(f > 0, t, lo)  # demand above W: the price must rise
        hi_n = jnp.where(f > 0, hi, t)
        tn = t - f / jnp.where(df != 0, df, -1.0)
        tn = jnp.where((tn >= lo_n) & (tn <= hi_n) & jnp.isfinite(tn), tn, 0.5 * (lo_n + hi_n))
        beta_n, f_n, df_n = broadcast(tn)
        go = running(c)  # a geometry that has stopped keeps its state
        return tuple(jnp.where(go, new, old) for new, old in zip(
            (tn, lo_n, hi_n, beta_n, f_n, df_n, it + 1), c, strict=True))

    carry = (hi, lo, hi, beta0, f0, df0, it0)
    t, _, _, demand, _, _, it = jax.lax.while_loop(lambda c: jnp.any(running(c)), step, carry)
    # Last message: every CAV scales its demand by W / total demand (feasible, fills W).
    total = link_sum(demand)
    beta = jnp.where(total > 0, demand / jnp.where(total > 0, total, 1.0), 0.0)
    got = link_sum(jnp.where(active, rate_nats(beta, sg), 0.0))
    # Certificate: the dual function at the final price bounds the optimum from above,
    # g(mu) = sum_k [rho_k(beta_k(mu)) - mu beta_k(mu)] + mu >= f*, in nats per Hz of W.
    mu = jnp.exp(t)
    dual = link_sum(jnp.where(active, rate_nats(demand, sg) - mu * demand, 0.0)) + mu
    gap = jnp.where(any_active, jnp.maximum(dual - got, 0.0) / jnp.where(got > 0, got, 1.0), 0.0)
    # Low SNR (kkt, "Low SNR"): every demand is proportional to s_k at any price, and the
    # prices themselves (~ s^2) underflow; the first round of reports already fixes the
    # shares, and they are the optimum to round-off (centralised_shares, links last).
    low = is_low_snr(sg, active) & any_active
    beta = jnp.where(low, centralised_shares(sg.T, active.T).T, beta)
    return beta, jnp.where(low, it0, it), jnp.where(low, 0.0, gap).astype(gap.dtype)


@cached_jit
def dual_decomposition(sigma, active, tol, max_iterations):
    """Batched TWD: ``sigma, active [G, K]`` -> ``(beta [G, K], iterations [G], gap [G])``.

    ``sigma`` spectral SNR over the total bandwidth (``s_k / W``), ``tol`` the stopping
    tolerance on ``|ln(demand / W)|`` (see :func:`default_tolerance`), ``max_iterations``
    the most price broadcasts (pass a small number to inspect intermediate iterates). The
    geometries run side by side on the ``[K, G]`` layout (kkt's: XLA vectorises along G).
    """
    beta, it, gap = dual_decomposition_one(sigma.T, active.T, tol, max_iterations)
    return beta.T, it, gap


@cached_jit
def centralised_shares(sigma, active):
    """The sum-rate optimum in closed form: ``beta_k = sigma_k / sum_j sigma_j``."""
    act = active & (sigma > 0)
    s = jnp.where(act, sigma, 0.0)
    total = jnp.sum(s, axis=-1, keepdims=True)
    return jnp.where(total > 0, s / jnp.where(total > 0, total, 1.0), 0.0)
