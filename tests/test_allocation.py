"""Allocation stage: the batched JAX KKT solvers against Clarabel (cvxpy) and SciPy,
properties of each scheme's rule, and bad input.

Geometries: highway LOS path loss (3GPP TR 37.885) for d in [5, 70] m, 3 dB shadowing,
Rayleigh fading, 8 mW, 200 MHz; 500 per batch with 1..4 collaborators each (absent ones
have gain 0, which no scheme lets transmit).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

from scjax import channel, compression, delivery, units
from scjax.allocation import (
    SCHEMES,
    Allocation,
    Scheme,
    cvx,
    jain_index,
    kkt,
    min_bandwidth_hz,
    twd,
)
from scjax.allocation import allocate as allocate_default
from scjax.allocation import schemes as schemes_module
from scjax.allocation._common import phi_inverse_u, psi_inverse_u
from scjax.allocation._synthetic import distance_keep, sample_links
from scjax.errors import InputError, SolverError

# Most tests here exercise C-AOL's and SmartCooper's importance-weighted reading by name;
# the sweep's default reading (equal) has its own tests below.
allocate = functools.partial(allocate_default, allocation="weighted")

W_HZ = 200e6
P_MW = 8.0
N_GEOM = 500
K = 4
FIELDS = [f for f in Allocation.__dataclass_fields__]
SOLVED = tuple(name for name, s in SCHEMES.items() if s.fuses)
NS = kkt.newton_steps(jnp.float64)
NS_MM = kkt.newton_steps(jnp.float64, "maxmin")


@functools.cache
def batch(seed=11, n_geom=N_GEOM):
    """(gain [G, K] with 1..4 live links each, distance, weights, keep)."""
    gain, dist, w = sample_links(jax.random.PRNGKey(seed), n_geom, K)
    rng = np.random.default_rng(seed)
    n_live = rng.integers(1, K + 1, n_geom)
    live = np.argsort(rng.random((n_geom, K)), axis=1) < n_live[:, None]
    gain = np.where(live, gain, 0.0)
    return gain, dist, w, distance_keep(dist, w)


def run(scheme, solver, *, seed=11, x64=True, **kw):
    gain, dist, w, keep = batch(seed)
    args = dict(gain_linear=gain, tx_power_mw=P_MW, bandwidth_hz=W_HZ, weights=w, keep=keep,
                n_subchannels=K, solver=solver) | kw
    with jax.enable_x64(x64):
        res = allocate(scheme, **args)
    return jax.tree.map(np.asarray, res)


@functools.cache
def solved(scheme, solver):
    return run(scheme, solver)


def sigma_of(gain, power=P_MW, w_hz=W_HZ):
    return gain * power / float(units.noise_psd_mw_hz()) / w_hz


# --- scalar inverses -------------------------------------------------------------------


def _phi_u_ref(u):
    return u + np.expm1(-u) if u > 1e-3 else u * u / 2 - u**3 / 6 + u**4 / 24 - u**5 / 120


def _log_expm1_over_u_ref(u):
    if u > 1e-2:
        return np.log(np.expm1(u) / u)
    return u / 2 + u * u / 24 - u**4 / 2880 + u**6 / 181440


@pytest.mark.parametrize("dtype, tol", [("float64", 1e-12), ("float32", 2e-5)])
def test_scalar_inverses_match_brentq(dtype, tol):
    """Newton inverses of phi and of ln(1+x)/x against SciPy's brentq (float64)."""
    ms = np.logspace(-10, 1.5, 300)
    ls = np.logspace(-8, 1.5, 300)
    ref_phi = np.array([brentq(lambda u, m=m: _phi_u_ref(u) - m, 1e-12, m + 2, xtol=1e-300,
                               rtol=1e-15) for m in ms])
    ref_psi = np.array([
        brentq(lambda u, L=L: _log_expm1_over_u_ref(u) - L,
               1e-14, 200, xtol=1e-300, rtol=1e-15) for L in ls
    ])
    with jax.enable_x64(dtype == "float64"):
        got_phi = np.asarray(phi_inverse_u(jnp.asarray(ms, dtype)), float)
        got_psi = np.asarray(psi_inverse_u(jnp.asarray(ls, dtype)), float)
    np.testing.assert_allclose(got_phi, ref_phi, rtol=tol)
    np.testing.assert_allclose(got_psi, ref_psi, rtol=tol)


# --- JAX vs Clarabel --------------------------------------------------------------------


@pytest.mark.parametrize("scheme", SOLVED)
def test_jax_matches_clarabel(scheme):
    """Objective to 1e-6 relative, shares to 1e-4 of W, on 500 geometries (x64). The JAX
    solution is never worse than Clarabel's (both are feasible)."""
    a, b = solved(scheme, "jax"), solved(scheme, "cvxpy")
    assert a.objective.shape == (N_GEOM,)
    np.testing.assert_allclose(a.objective, b.objective, rtol=1e-6)
    assert np.all(a.objective >= b.objective * (1 - 1e-9))
    np.testing.assert_allclose(a.bandwidth_hz / W_HZ, b.bandwidth_hz / W_HZ, rtol=0, atol=1e-4)
    np.testing.assert_array_equal(a.fused, b.fused)
    np.testing.assert_allclose(a.alpha, b.alpha, rtol=0, atol=1e-3)


def _phi_ref(x):
    """ln(1+x) - x/(1+x), by its series below 1e-2 (float64)."""
    if x < 1e-2:
        return sum((-1) ** n * (n - 1) / n * x**n for n in range(2, 12))
    return np.log1p(x) - x / (1 + x)


def _weighted_ref(sig, w):
    """Nested brentq on the KKT conditions (float64 SciPy): shares of W."""
    def x_of(m):
        return np.exp(brentq(lambda lx: _phi_ref(np.exp(lx)) - m, -60, 600, xtol=1e-15, rtol=1e-15))

    def excess(lmu):
        return sum(s / x_of(np.exp(lmu) / wk) for s, wk in zip(sig, w, strict=True)) - 1

    if len(sig) == 1:
        return np.ones(1)
    lo = np.log(max(wk * _phi_ref(s) for s, wk in zip(sig, w, strict=True))) - 1e-9
    hi = np.log(max(wk * _phi_ref(len(sig) * s) for s, wk in zip(sig, w, strict=True))) + 1e-9
    lmu = brentq(excess, lo, hi, xtol=1e-15, rtol=1e-15)
    return np.array([s / x_of(np.exp(lmu) / wk) for s, wk in zip(sig, w, strict=True)])


def _maxmin_ref(sig):
    def beta_of(r, s):
        return np.exp(brentq(lambda lb: np.exp(lb) * np.log1p(s / np.exp(lb)) - r, -200, 60,
                             xtol=1e-15, rtol=1e-15))

    n = len(sig)
    lo, hi = min(np.log1p(n * sig) / n), min(np.log1p(sig))
    r = hi if n == 1 else brentq(lambda r: sum(beta_of(r, s) for s in sig) - 1, lo, hi,
                                 xtol=1e-300, rtol=1e-14)
    return np.array([beta_of(r, s) for s in sig])


def test_kkt_shares_match_scipy_reference(x64):
    """Weighted sum-rate and max-min shares against nested brentq (per-share relative)."""
    gain, _, w, _ = batch(seed=3, n_geom=40)
    sig = sigma_of(gain)
    act = sig > 0
    bw = np.asarray(kkt.weighted_shares(jnp.asarray(sig), jnp.asarray(w), jnp.asarray(act),
                                        n_steps=NS))
    bm = np.asarray(kkt.maxmin_shares(jnp.asarray(sig), jnp.asarray(act), n_steps=NS_MM))
    for g in range(sig.shape[0]):
        idx = np.flatnonzero(act[g])
        ref_w = _weighted_ref(sig[g, idx], w[g, idx] / w[g, idx].max())
        big = ref_w > 1e-9
        np.testing.assert_allclose(bw[g, idx][big], ref_w[big], rtol=1e-9)
        np.testing.assert_allclose(bw[g, idx][~big], ref_w[~big], atol=1e-9)
        np.testing.assert_allclose(bm[g, idx], _maxmin_ref(sig[g, idx]), rtol=1e-9)


#: One strong link and three ~1e9 times weaker ones: the weak links' SNRs x_k ~ 1e6 put
#: the Newton iterates where ``e^{-u}`` formed as ``1 + expm1(-u)`` cancels (the weighted
#: kernel then returned zeros for the second weight row; kkt._phi_and_slope forms it as
#: ``1 / (1 + x)``).
EXTREME_SIGMA = np.array([9.7e5, 3.7e-4, 1e-4, 4e-4])


@pytest.mark.parametrize("weights", [(1.0, 1.0, 1.0, 1.0), (1.0, 0.6, 0.3, 0.9),
                                     (0.2, 1.0, 0.5, 0.8)])
def test_kkt_shares_of_an_extreme_row_match_scipy(weights, x64):
    """Every share, however small (down to 1e-23 of W), to 1e-9 relative of nested brentq."""
    sig, w = EXTREME_SIGMA[None], np.asarray(weights)[None]
    act = np.ones(sig.shape, bool)
    bw = np.asarray(kkt.weighted_shares(jnp.asarray(sig), jnp.asarray(w), jnp.asarray(act),
                                        n_steps=NS))
    bm = np.asarray(kkt.maxmin_shares(jnp.asarray(sig), jnp.asarray(act), n_steps=NS_MM))
    assert bw.dtype == bm.dtype == np.float64
    ref_w = _weighted_ref(EXTREME_SIGMA, w[0] / w[0].max())
    assert np.all(ref_w > 0)
    np.testing.assert_allclose(bw[0], ref_w, rtol=1e-9, atol=0)
    np.testing.assert_allclose(bm[0], _maxmin_ref(EXTREME_SIGMA), rtol=1e-9, atol=0)


def test_kkt_conditions_hold(x64):
    """Weighted: w_k phi(x_k) is one price; TWF: one rate; TWD: one SNR (all to 1e-9)."""
    gain, _, w, keep = batch()
    sig = sigma_of(gain)
    live = sig > 0
    a = solved("C-AOL", "jax")
    beta = a.bandwidth_hz / W_HZ
    x = np.where(live, sig / np.where(beta > 0, beta, 1.0), 1.0)
    price = w * (np.log1p(x) - x / (1 + x))
    ok = live & (beta > 1e-12)
    hi = np.max(np.where(ok, price, -np.inf), 1)
    lo = np.min(np.where(ok, price, np.inf), 1)
    assert np.all((hi - lo) <= 1e-9 * hi)
    r = solved("TWF", "jax").capacity_bps
    rmax = np.max(np.where(live, r, -np.inf), 1)
    rmin = np.min(np.where(live, r, np.inf), 1)
    assert np.all(rmax - rmin <= 1e-9 * rmax)
    b = solved("TWD", "jax").bandwidth_hz
    xt = np.where(live, sig * W_HZ / np.where(b > 0, b, 1.0), np.nan)
    spread = np.nanmax(xt, 1) / np.nanmin(xt, 1) - 1
    assert np.all(spread <= 1e-9)


def test_vmap_equals_loop_and_jit_equals_eager(x64):
    gain, _, w, _ = batch()
    n = 8
    sig = jnp.asarray(sigma_of(gain[:n]))
    ww, act = jnp.asarray(w[:n]), jnp.asarray(gain[:n] > 0)
    one_w = jax.jit(kkt.weighted_one, static_argnums=3)
    one_m = jax.jit(kkt.maxmin_one, static_argnums=2)
    loop_w = jnp.stack([one_w(sig[i], ww[i], act[i], NS) for i in range(n)])
    loop_m = jnp.stack([one_m(sig[i], act[i], NS_MM) for i in range(n)])
    np.testing.assert_allclose(kkt.weighted_shares(sig, ww, act, n_steps=NS), loop_w, rtol=1e-12)
    np.testing.assert_allclose(kkt.maxmin_shares(sig, act, n_steps=NS_MM), loop_m, rtol=1e-12)
    with jax.disable_jit():
        eager = kkt.weighted_one(sig[2], ww[2], act[2], NS)
    np.testing.assert_allclose(eager, loop_w[2], rtol=1e-12)


# --- the scheme descriptions ------------------------------------------------------------


def test_one_description_per_scheme_in_table_order():
    assert list(SCHEMES) == ["No Fusion", "TWD", "TWF", "C-AOL", "SmartCooper"]
    assert all(isinstance(s, Scheme) and s.name == n for n, s in SCHEMES.items())
    assert SCHEMES["SmartCooper"].uses_judger is True
    assert SCHEMES["C-AOL"].uses_judger is False
    assert SCHEMES["TWD"].compresses is False
    assert SCHEMES["No Fusion"].fuses is False
    weighted = schemes_module.ALLOCATION_READINGS["weighted"]
    assert [n for n, s in SCHEMES.items() if s.under(weighted).weighted] == ["C-AOL",
                                                                              "SmartCooper"]
    assert not any(s.weighted for s in SCHEMES.values())  # the default reading: equal
    assert [n for n, s in SCHEMES.items() if s.uses_judger] == ["SmartCooper"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        SCHEMES["TWD"].compresses = True
    with pytest.raises(TypeError):
        SCHEMES["TWD"] = SCHEMES["TWF"]  # the mapping is read-only too
    with pytest.raises(ValueError, match="allocation_rule"):
        Scheme("X", fuses=True, uses_judger=False, compresses=True, allocation_rule="fair",
               min_bandwidth_rule="max_min")


@pytest.mark.parametrize("scheme", SOLVED)
def test_the_description_decides_who_transmits(scheme):
    """The judger's mask acts exactly when ``uses_judger``; zero weights exactly when
    ``weighted``; nothing else about the name matters."""
    spec = SCHEMES[scheme].under(schemes_module.ALLOCATION_READINGS["weighted"])
    gain, _, w, keep = batch()
    everyone = np.ones(gain.shape, bool)
    kw = dict(gain_linear=gain, tx_power_mw=P_MW, bandwidth_hz=W_HZ, n_subchannels=K)
    with jax.enable_x64(True):
        base = allocate(scheme, weights=w, keep=everyone, **kw)
        judged = allocate(scheme, weights=w, keep=keep, **kw)
        zero_w = np.where(np.arange(K) == 0, 0.0, w)
        unweighted = allocate(scheme, weights=zero_w, keep=everyone, **kw)
    live = gain > 0
    if spec.uses_judger:
        np.testing.assert_array_equal(np.asarray(judged.fused), live & keep)
    else:
        np.testing.assert_array_equal(np.asarray(judged.fused), np.asarray(base.fused))
    np.testing.assert_array_equal(np.asarray(base.fused), live)
    first = np.asarray(unweighted.fused)[:, 0]
    assert (not first[live[:, 0]].any()) if spec.weighted else first[live[:, 0]].all()


def test_a_new_description_needs_no_new_code(x64):
    """A judged max-min scheme (no such scheme in the paper) runs from its description alone
    and equals TWF over the links the judger keeps."""
    judged_twf = dataclasses.replace(SCHEMES["TWF"], name="TWF+judger", uses_judger=True)
    gain, _, w, keep = batch()
    kw = dict(tx_power_mw=P_MW, bandwidth_hz=W_HZ, n_subchannels=K)
    a = allocate(judged_twf, gain_linear=gain, keep=keep, **kw)
    b = allocate("TWF", gain_linear=np.where(keep, gain, 0.0), **kw)
    for f in FIELDS:
        np.testing.assert_array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)), f)


def test_caol_and_smartcooper_share_one_compiled_program():
    gain = batch()[0][:7, :3]  # a shape no other test compiles
    kw = dict(gain_linear=gain, tx_power_mw=P_MW, bandwidth_hz=W_HZ, n_subchannels=3)
    before = schemes_module._jax_allocate._cache_size()
    allocate("C-AOL", **kw)
    after_caol = schemes_module._jax_allocate._cache_size()
    allocate("SmartCooper", keep=np.ones(gain.shape, bool), **kw)
    assert after_caol == before + 1
    assert schemes_module._jax_allocate._cache_size() == after_caol


# --- properties of every scheme ---------------------------------------------------------


@pytest.mark.parametrize("solver", ["jax", "cvxpy"])
@pytest.mark.parametrize("scheme", SCHEMES)
def test_shares_within_total_and_outputs_finite(scheme, solver):
    res = solved(scheme, solver) if scheme != "No Fusion" else run(scheme, solver)
    assert np.all(res.bandwidth_hz.sum(1) <= W_HZ * (1 + 1e-9))
    assert np.all(res.bandwidth_hz >= 0)
    for f in FIELDS:
        assert np.all(np.isfinite(getattr(res, f))), f
    assert np.all((res.alpha >= 0) & (res.alpha <= 1))
    assert np.all(res.capacity_bps[~res.fused] == 0)
    assert np.all(res.bandwidth_hz[~res.fused] == 0)
    gain = batch()[0]
    assert not np.any(res.fused & (gain == 0))


@pytest.mark.parametrize("scheme", SOLVED)
def test_capacity_alpha_latency_match_core_kernels(scheme):
    """Capacity = channel.capacity_bps over the share; alpha = Eq. 2 (1 for TWD); the
    delivery of the allocation takes V / C (TWD) or alpha V / C <= T (the rest)."""
    res = solved(scheme, "jax")
    gain = batch()[0]
    with jax.enable_x64(True):
        cap = np.asarray(channel.capacity_bps(gain_linear=gain, tx_power_mw=P_MW,
                                              bandwidth_hz=res.bandwidth_hz))
        alpha = np.asarray(compression.compression_ratio(res.capacity_bps))
        sent = delivery.deliver(jnp.asarray(res.capacity_bps), jnp.asarray(res.fused),
                                compresses=SCHEMES[scheme].compresses, timing=delivery.Timing())
        t_send = units.FRAME_BITS / np.where(res.fused, res.capacity_bps, 1.0)
    np.testing.assert_allclose(res.capacity_bps, cap, rtol=1e-12)
    t = np.asarray(sent.transmit_time_s)
    if not SCHEMES[scheme].compresses:
        np.testing.assert_array_equal(res.alpha, res.fused.astype(float))
        np.testing.assert_allclose(t, np.where(res.fused, t_send, 0.0), rtol=1e-12)
    else:
        np.testing.assert_allclose(res.alpha, np.where(res.fused, alpha, 0.0), rtol=1e-12)
        np.testing.assert_allclose(sent.alpha, res.alpha, rtol=1e-12)
        np.testing.assert_allclose(t, np.where(res.fused, res.alpha * t_send, 0.0), rtol=1e-12)
        assert np.all(t <= units.FRAME_INTERVAL_S * (1 + 1e-12))


@pytest.mark.parametrize("scheme", SOLVED)
def test_invariant_to_collaborator_order(scheme):
    gain, dist, w, keep = batch()
    perm = np.random.default_rng(5).permutation(K)
    base = solved(scheme, "jax")
    with jax.enable_x64(True):
        res = allocate(scheme, gain_linear=gain[:, perm], tx_power_mw=P_MW, bandwidth_hz=W_HZ,
                       weights=w[:, perm], keep=keep[:, perm], n_subchannels=K)
    np.testing.assert_allclose(np.asarray(res.bandwidth_hz), base.bandwidth_hz[:, perm],
                               rtol=1e-10, atol=1e-6)
    np.testing.assert_allclose(np.asarray(res.objective), base.objective, rtol=1e-12)
    np.testing.assert_array_equal(np.asarray(res.fused), base.fused[:, perm])


def test_twf_is_equal_rate(x64):
    for solver in ("jax", "cvxpy"):
        res = solved("TWF", solver)
        assert np.all(res.jain_index >= 0.999)
    assert np.all(solved("TWF", "jax").jain_index >= 1 - 1e-12)
    # the max-min rate beats the best equal split's worst link (Eq. 1 with N = K live)
    gain = batch()[0]
    n_live = (gain > 0).sum(1)
    sig = sigma_of(gain)
    equal = np.where(gain > 0, np.log1p(sig * n_live[:, None]) / n_live[:, None], np.inf)
    worst = np.min(equal, 1) * W_HZ / np.log(2)
    assert np.all(solved("TWF", "jax").objective >= worst * (1 - 1e-12))


def test_twd_iterates_converge_to_centralised_optimum(x64):
    """The duality-gap certificate at the k-th price falls (quadratically) to round-off;
    the shares are the closed-form optimum ``b_k = W s_k / S`` (and Clarabel's)."""
    gain = batch()[0]
    sig = jnp.asarray(sigma_of(gain))
    act = jnp.asarray(gain > 0)
    gaps = np.array([np.asarray(twd.dual_decomposition(sig, act, 0.0, m)[2])
                     for m in (1, 2, 3, 4, 5, 6, 100)])
    worst = gaps.max(1)
    assert worst[0] > 1e-3  # the first price is far from clearing the band
    assert np.all((np.diff(worst) < 0) | (worst[1:] <= 1e-14))
    assert worst[3] < 1e-6 and worst[-1] <= 1e-12
    assert np.all(gaps >= 0)
    res = solved("TWD", "jax")
    central = np.asarray(twd.centralised_shares(sig, act))
    np.testing.assert_allclose(res.bandwidth_hz / W_HZ, central, atol=1e-12)
    assert np.all(res.gap <= 1e-12) and np.all(res.gap >= 0)
    n_live = (gain > 0).sum(1)
    assert np.all(res.iterations[n_live > 1] >= 2)
    assert np.all(res.iterations <= 10)
    np.testing.assert_allclose(res.objective, solved("TWD", "cvxpy").objective, rtol=1e-9)
    # the centralised optimum in closed form: W log2(1 + S / W)
    best = W_HZ * np.log2(1 + np.asarray(sig).sum(1))
    np.testing.assert_allclose(res.objective, best, rtol=1e-12)


@pytest.mark.parametrize("solver", ["jax", "cvxpy"])
def test_smartcooper_keep_all_equals_caol_exactly(solver):
    gain, _, w, _ = batch()
    kw = dict(gain_linear=gain, tx_power_mw=P_MW, bandwidth_hz=W_HZ, weights=w, n_subchannels=K,
              solver=solver)
    with jax.enable_x64(True):
        a = allocate("C-AOL", **kw)
        b = allocate("SmartCooper", keep=np.ones(gain.shape, bool), **kw)
    for f in FIELDS:
        np.testing.assert_array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)), f)


def test_a_judger_scheme_needs_its_keep_mask_named():
    """No silent "keep everyone": SmartCooper without keep= is a one-line InputError."""
    gain, _, w, _ = batch()
    for fn in (allocate, min_bandwidth_hz):
        with pytest.raises(InputError, match="keep=None: SmartCooper needs"):
            fn("SmartCooper", gain_linear=gain, tx_power_mw=P_MW, weights=w,
               **({"bandwidth_hz": W_HZ, "n_subchannels": K} if fn is allocate else {}))


def test_smartcooper_gives_freed_bandwidth_to_those_kept():
    gain, _, _, keep = batch()
    sc, ca = solved("SmartCooper", "jax"), solved("C-AOL", "jax")
    live = gain > 0
    assert np.all(~sc.fused[~keep])
    assert np.all(sc.fused[keep & live])
    kept = keep & live
    assert np.all(sc.bandwidth_hz[kept] >= ca.bandwidth_hz[kept] * (1 - 1e-12))
    dropped_any = (live & ~keep).any(1) & kept.any(1)
    np.testing.assert_allclose(sc.bandwidth_hz[dropped_any].sum(1), W_HZ, rtol=1e-12)


def test_caol_zero_weight_gets_nothing(x64):
    gain, _, w, _ = batch()
    w = w.copy()
    w[:, 0] = 0.0
    res = allocate("C-AOL", gain_linear=gain, tx_power_mw=P_MW, bandwidth_hz=W_HZ, weights=w,
                   n_subchannels=K)
    assert not np.asarray(res.fused)[:, 0].any()
    assert np.all(np.asarray(res.bandwidth_hz)[:, 0] == 0)


def test_no_fusion_sends_nothing(x64):
    res = run("No Fusion", "jax")
    for f in FIELDS:
        if f != "jain_index":
            assert not np.asarray(getattr(res, f)).any(), f
    np.testing.assert_array_equal(res.jain_index, 1.0)


@pytest.mark.parametrize("x64", [False, True])
def test_no_fusion_is_what_the_kernel_gives_for_nothing_to_solve(x64):
    """No Fusion skips the compiled kernel; its host-built zeros equal the kernel's output
    for the rule "none", value and dtype, leaf by leaf."""
    from scjax import units
    from scjax.allocation import schemes

    gain, _, w, _ = batch()
    with jax.enable_x64(x64):
        got = allocate("No Fusion", gain_linear=gain, tx_power_mw=P_MW, bandwidth_hz=W_HZ,
                       n_subchannels=K)
        dtype = jnp.float64 if x64 else jnp.float32
        g = gain.shape[0]
        scalars = np.array([units.FRAME_BITS, units.FRAME_INTERVAL_S,
                            units.THERMAL_NOISE_DBM_HZ, units.NOISE_FIGURE_DB], dtype)
        ref, _ = schemes._jax_allocate(
            gain.astype(dtype), np.full(gain.shape, P_MW, dtype), np.full(g, W_HZ, dtype),
            w.astype(dtype), np.zeros(gain.shape, bool), scalars, rule="none", compresses=False)
    for f in FIELDS:
        a, b = np.asarray(getattr(got, f)), np.asarray(getattr(ref, f))
        assert a.dtype == b.dtype and a.shape == b.shape, f
        np.testing.assert_array_equal(a, b, f)


def test_single_collaborator_takes_the_whole_band(x64):
    gain = batch()[0][:50, :1] + 1e-9
    for scheme in SOLVED:
        res = allocate(scheme, gain_linear=gain, tx_power_mw=P_MW, bandwidth_hz=W_HZ,
                       keep=np.ones(gain.shape, bool))
        np.testing.assert_allclose(np.asarray(res.bandwidth_hz)[:, 0], W_HZ, rtol=1e-12)


def test_k3_with_default_subchannels_and_array_power(x64):
    gain_all, _, w_all, _ = batch()
    for k in (3,):  # K = 1 and 4 are covered above; each K compiles anew
        gain = gain_all[:40, :k] + 1e-9
        p = np.full(gain.shape, P_MW)
        a = allocate("C-AOL", gain_linear=gain, tx_power_mw=P_MW, bandwidth_hz=W_HZ,
                     weights=w_all[:40, :k])
        b = allocate("C-AOL", gain_linear=gain, tx_power_mw=p, bandwidth_hz=W_HZ,
                     weights=w_all[:40, :k], solver="cvxpy")
        np.testing.assert_allclose(np.asarray(a.objective), np.asarray(b.objective), rtol=1e-6)
        assert a.bandwidth_hz.shape == (40, k)


def test_float32_without_x64():
    """Default precision: finite, feasible, close to the float64 result."""
    for scheme in SOLVED:
        res = run(scheme, "jax", x64=False)
        ref = solved(scheme, "jax")
        assert res.objective.dtype == np.float32
        for f in FIELDS:
            assert np.all(np.isfinite(getattr(res, f))), (scheme, f)
        assert np.all(res.bandwidth_hz.sum(1) <= W_HZ * (1 + 1e-6))
        np.testing.assert_allclose(res.objective, ref.objective, rtol=1e-4)
        np.testing.assert_allclose(res.bandwidth_hz / W_HZ, ref.bandwidth_hz / W_HZ, atol=1e-4)
        if SCHEMES[scheme].allocation_rule == "max_min":
            assert np.all(res.jain_index >= 0.999)
        if SCHEMES[scheme].allocation_rule == "sum_rate_dual":
            assert np.all(res.gap <= 1e-5)


def test_allocation_is_a_pytree(x64):
    res = run("TWF", "jax")
    leaves = jax.tree.leaves(res)
    assert len(leaves) == len(FIELDS)
    doubled = jax.tree.map(lambda x: x, res)
    assert isinstance(doubled, Allocation)


# --- joint bandwidth and power (cvxpy) --------------------------------------------------


def test_joint_power(x64):
    gain, _, w, _ = batch()
    gain, w = gain[:25], w[:25]
    kw = dict(gain_linear=gain, tx_power_mw=P_MW, bandwidth_hz=W_HZ, weights=w, n_subchannels=K,
              solver="cvxpy")
    for scheme in ("TWF", "TWD", "C-AOL"):
        fixed = allocate(scheme, **kw)
        capped = allocate(scheme, joint_power=True, power_cap_mw=P_MW, **kw)
        free = allocate(scheme, joint_power=True, **kw)
        # caps at the fixed power with the same budget: the fixed-power allocation again
        np.testing.assert_allclose(np.asarray(capped.objective), np.asarray(fixed.objective),
                                   rtol=1e-6)
        # (a link with a negligible share has no say in its power: compare the others)
        big = np.asarray(fixed.bandwidth_hz) > 1e-2 * W_HZ
        np.testing.assert_allclose(np.asarray(capped.tx_power_mw)[big], P_MW, rtol=1e-4)
        # freeing the powers never hurts, and they stay within the shared budget
        assert np.all(np.asarray(free.objective) >= np.asarray(fixed.objective) * (1 - 1e-7))
        budget = P_MW * (gain > 0).sum(1)
        assert np.all(np.asarray(free.tx_power_mw).sum(1) <= budget * (1 + 1e-9))
        assert np.all(np.asarray(free.bandwidth_hz).sum(1) <= W_HZ * (1 + 1e-9))
    twf = allocate("TWF", joint_power=True, **kw)
    assert np.all(np.asarray(twf.jain_index) >= 0.999)


def test_joint_power_needs_cvxpy():
    gain = batch()[0][:5] + 1e-9
    with pytest.raises(InputError, match="cvxpy"):
        allocate("TWF", gain_linear=gain, tx_power_mw=P_MW, bandwidth_hz=W_HZ, n_subchannels=K,
                 joint_power=True)


# --- cvxpy programs -------------------------------------------------------------------


def test_programs_are_dpp_and_cached():
    for kind in ("weighted", "maxmin", "weighted_joint", "maxmin_joint", "minbw_maxmin"):
        prog = cvx.program(kind, 3)
        assert prog.problem.is_dcp(dpp=True)
        assert cvx.program(kind, 3) is prog


def test_solver_failure_names_geometry_and_status(monkeypatch):
    monkeypatch.setitem(cvx.CLARABEL_SETTINGS, "max_iter", 1)
    gain = batch()[0][:3] + 1e-9
    with pytest.raises(SolverError) as info:
        allocate("C-AOL", gain_linear=gain, tx_power_mw=P_MW, bandwidth_hz=W_HZ,
                 n_subchannels=K, solver="cvxpy")
    assert info.value.geometry_index == 0
    assert "geometry 0" in str(info.value) and info.value.status


# --- Jain's index ---------------------------------------------------------------------


def test_jain_index_closed_forms():
    np.testing.assert_allclose(jain_index(np.array([[3.0, 3.0, 3.0]])), [1.0])
    np.testing.assert_allclose(jain_index(np.array([[5.0, 0.0, 0.0, 0.0]])), [0.25])
    x = np.array([[1.0, 2.0, 3.0, 100.0]])
    np.testing.assert_allclose(jain_index(x, mask=np.array([[True, True, True, False]])),
                               [36 / (3 * 14)], rtol=1e-6)
    np.testing.assert_allclose(jain_index(np.zeros((2, 3))), [1.0, 1.0])
    with pytest.raises(InputError, match="rates"):
        jain_index(np.array([[-1.0, 1.0]]))


# --- bad input --------------------------------------------------------------------------

GOOD = dict(tx_power_mw=P_MW, bandwidth_hz=W_HZ)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(bandwidth_hz=0.0), "bandwidth_hz"),
        (dict(bandwidth_hz=-1e6), "bandwidth_hz"),
        (dict(tx_power_mw=-1.0), "tx_power_mw"),
        (dict(gain_linear=np.array([[1e-8, np.nan]])), "gain_linear"),
        (dict(gain_linear=np.array([[1e-8, -1e-9]])), "gain_linear"),
        (dict(gain_linear=np.zeros((3, 0))), "no collaborators"),
        (dict(gain_linear=np.ones(3)), "2-d"),
        (dict(weights=np.array([[1.0, -0.5]])), "weights"),
        (dict(keep=np.array([[1, 0]])), "keep"),
        (dict(n_subchannels=1), "n_subchannels"),
        (dict(n_subchannels=0), "n_subchannels"),
        (dict(frame_bits=0.0), "frame_bits"),
        (dict(solver="mosek"), "solver"),
        (dict(scheme="TWX"), "scheme"),
    ],
)
def test_bad_input_raises(kwargs, match):
    kwargs = dict(kwargs)
    scheme = kwargs.pop("scheme", "SmartCooper")
    args = dict(GOOD, gain_linear=np.array([[1e-8, 2e-8]])) | kwargs
    with pytest.raises(InputError, match=match):
        allocate(scheme, **args)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, -1e-30])
@pytest.mark.parametrize("name", ["gain_linear", "tx_power_mw", "weights", "bandwidth_hz",
                                  "frame_bits", "frame_interval_s"])
def test_a_bad_value_anywhere_gets_the_full_checks_message(name, bad):
    """The boundary's fast test (one min and one max) lets no bad value through, and what it
    does not pass gets :mod:`scjax._validate`'s message, naming the first bad value."""
    from scjax import _validate

    gain = np.full((3, 2), 1e-8)
    args = dict(gain_linear=gain, tx_power_mw=np.full((3, 2), P_MW), weights=np.ones((3, 2)),
                bandwidth_hz=np.full(3, W_HZ), frame_bits=46e6, frame_interval_s=0.1)
    if np.ndim(args[name]):
        value = args[name].copy()
        value.flat[-1] = bad
    else:
        value = bad
    args[name] = value
    positive = name in ("bandwidth_hz", "frame_bits", "frame_interval_s")
    check = _validate.check_positive if positive else _validate.check_nonnegative
    with pytest.raises(InputError) as want:
        check(name, value)
    with pytest.raises(InputError) as got:
        allocate("SmartCooper", **args)
    assert str(got.value) == str(want.value)


def test_allocate_leaves_its_inputs_alone(x64):
    # 8 geometries: the 9th of this batch sits where Clarabel may stop at its iteration
    # limit, depending on the program's earlier solves (a solver matter, not this test's).
    gain, _, w, keep = batch(seed=5, n_geom=8)
    inputs = dict(gain_linear=gain.copy(), weights=w.copy(), keep=keep.copy(),
                  tx_power_mw=np.full(gain.shape, P_MW), bandwidth_hz=np.full(8, W_HZ))
    before = {k: v.copy() for k, v in inputs.items()}
    for solver in ("jax", "cvxpy"):
        allocate("SmartCooper", n_subchannels=K, solver=solver, **inputs)
    for k, v in inputs.items():
        np.testing.assert_array_equal(v, before[k], err_msg=k)


# --- the allocation readings of C-AOL and SmartCooper -----------------------------------


@pytest.mark.parametrize("scheme", ["C-AOL", "SmartCooper"])
@pytest.mark.parametrize("solver", ["jax", "cvxpy"])
def test_equal_gives_w_over_n_to_each_of_n_transmitters(scheme, solver):
    """Eq. 1 as written: each of the n transmitting collaborators of a geometry gets W / n
    (idle sub-channels lend their width); zero-weight links transmit too."""
    spec = SCHEMES[scheme].under(schemes_module.ALLOCATION_READINGS["equal"])
    assert spec.allocation_rule == "equal_split" and not spec.weighted
    n_geom = 500 if solver == "jax" else 40
    gain, _, w, keep = batch()
    with jax.enable_x64(True):
        res = jax.tree.map(np.asarray, allocate(
            spec, gain_linear=gain[:n_geom], tx_power_mw=P_MW, bandwidth_hz=W_HZ,
            weights=np.where(np.arange(K) == 0, 0.0, w[:n_geom]), keep=keep[:n_geom],
            n_subchannels=K, solver=solver))
    want_tx = gain[:n_geom] > 0
    if spec.uses_judger:
        want_tx &= keep[:n_geom]
    np.testing.assert_array_equal(res.fused, want_tx)
    n = want_tx.sum(1, keepdims=True)
    np.testing.assert_allclose(res.bandwidth_hz, np.where(want_tx, W_HZ / np.maximum(n, 1), 0.0),
                               rtol=1e-12)
    # each compresses to its own alpha* (Eq. 2) at its own capacity
    np.testing.assert_allclose(res.alpha, np.where(
        want_tx, np.minimum(1.0, res.capacity_bps * units.FRAME_INTERVAL_S / units.FRAME_BITS),
        0.0), rtol=1e-12)


def test_allocation_readings_change_only_the_schemes_that_follow_them():
    equal = schemes_module.allocation_reading("equal")
    weighted = schemes_module.allocation_reading("weighted")
    for name, spec in SCHEMES.items():
        if spec.follows_allocation_reading:
            assert spec.under(weighted).allocation_rule == "weighted_sum_rate"
            assert spec.under(equal) == spec  # the description's own rule: the default reading
        else:
            assert spec.under(equal) is spec and spec.under(weighted) is spec, name
    assert {n for n, s in SCHEMES.items() if s.follows_allocation_reading} == {"C-AOL",
                                                                               "SmartCooper"}
    with pytest.raises(InputError, match="allocation must be one of"):
        schemes_module.allocation_reading("fair")


@pytest.mark.parametrize("scale", [1e-9, 1e-13, 1e-18, 1e-25, 1e-35])
def test_weak_links_give_finite_optimal_shares(scale):
    """Links so weak that the price iteration's ``phi ~ sigma^2`` underflows in float32
    (below ~1e-19) take the low-SNR limit of the KKT conditions (kkt, "Low SNR"): float32
    shares stay finite and match the float64 nested-brentq reference to 1e-4, TWD's
    price iteration returns its centralised optimum, and every scheme's allocation is
    finite."""
    rng = np.random.default_rng(11)
    sig = scale * rng.uniform(0.1, 1.0, (8, 3))
    w = rng.uniform(0.2, 1.0, (8, 3))
    act = np.ones(sig.shape, bool)
    s32, w32 = jnp.asarray(sig, jnp.float32), jnp.asarray(w, jnp.float32)
    bw = np.asarray(kkt.weighted_shares(s32, w32, jnp.asarray(act), n_steps=NS))
    bt, _, gap = (np.asarray(a) for a in twd.dual_decomposition(
        s32, jnp.asarray(act), twd.default_tolerance(jnp.float32), 100))
    for g in range(sig.shape[0]):
        wn = w[g] / w[g].max()
        # the reference: nested brentq in float64 while its own phi ~ sigma^2 is
        # representable; below, the low-SNR limit sigma sqrt(w), exact to O(sigma)
        ref = (_weighted_ref(sig[g], wn) if scale >= 1e-25
               else sig[g] * np.sqrt(wn) / (sig[g] * np.sqrt(wn)).sum())
        np.testing.assert_allclose(bw[g], ref, rtol=1e-4)
        np.testing.assert_allclose(bt[g], sig[g] / sig[g].sum(), rtol=1e-4)
    assert np.all(np.isfinite(gap)) and np.all(gap >= 0)
    for name in SCHEMES:
        res = allocate(name, gain_linear=(sig * 1e-9).astype(np.float32), tx_power_mw=1.0,
                       bandwidth_hz=1.0, weights=w.astype(np.float32),
                       keep=np.ones(sig.shape, bool), noise_psd_dbm_hz=-90.0,
                       noise_figure_db=0.0)
        assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(res)), name


@pytest.mark.parametrize("narrow", [np.float16])
@pytest.mark.parametrize("scheme", ["TWF", "C-AOL"])
def test_gains_in_a_narrow_float_are_computed_in_float32(narrow, scheme, recwarn):
    # float16 ends at 65504: the shares came out all zero, with
    # NumPy's overflow warnings. The gains it holds are the gains computed with.
    rng = np.random.default_rng(4)
    gains = np.asarray((10 ** rng.uniform(-4, -3, (5, 3))).astype(narrow))
    kw = dict(tx_power_mw=8.0, bandwidth_hz=2e8)
    got = allocate(scheme, gain_linear=gains, **kw)
    want = allocate(scheme, gain_linear=gains.astype(np.float32), **kw)
    assert got.bandwidth_hz.dtype == np.float32 and np.asarray(got.bandwidth_hz).sum() > 0
    np.testing.assert_array_equal(got.bandwidth_hz, want.bandwidth_hz)
    np.testing.assert_array_equal(got.capacity_bps, want.capacity_bps)
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


@pytest.mark.parametrize("scheme", ["TWF", "TWD", "C-AOL", "SmartCooper"])
@pytest.mark.parametrize("keep, needle", [(np.ones((2, 2), bool), "shape"),
                                          (np.ones((4, 3)), "dtype")])
def test_a_keep_mask_of_the_wrong_shape_or_type_is_refused_by_every_scheme(scheme, keep,
                                                                           needle):
    gains = np.full((4, 3), 1e-9)
    with pytest.raises(InputError, match=rf"^keep must be .*{needle}"):
        allocate(scheme, gain_linear=gains, tx_power_mw=8.0, bandwidth_hz=2e8, keep=keep)


@pytest.mark.parametrize("joint", [False, True])
def test_two_threads_solving_one_program_each_get_their_own_answer(joint):
    """The cvxpy programs are shared by (kind, n): two threads using one at once (the
    sweep's two workers, solver=cvxpy) must neither fail ("Already mutably borrowed" in
    Clarabel, before programs were locked) nor read each other's parameters. (Clarabel
    reuses its solver between solves, so another order of solves moves the answers by
    ~1e-11 of W: well inside its 1e-10 tolerances.)"""
    import concurrent.futures

    from scjax.allocation import cvx

    rng = np.random.default_rng(5)
    jobs = [(rng.uniform(0.5, 40.0, (6, 3)), rng.uniform(0.1, 1.0, (6, 3))) for _ in range(8)]
    active = np.ones((6, 3), bool)

    def solve(job):
        a, w = job
        if joint:
            return cvx.joint_shares(a, w, active, np.ones_like(a), maxmin=False)
        return cvx.weighted_shares(a, w, active)

    alone = [solve(job) for job in jobs]
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        for _ in range(3):
            together = list(pool.map(solve, jobs))
            for one, other in zip(alone, together, strict=True):
                np.testing.assert_allclose(np.asarray(other), np.asarray(one), atol=1e-8)
