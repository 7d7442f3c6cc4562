"""Minimum required bandwidth: least-ness against the allocations themselves, the JAX closed
forms against Clarabel, the ordering SmartCooper <= C-AOL, infeasible targets.

Same random highway links as tests/test_allocation.py (500 geometries, 1..4 live links).
"""

from __future__ import annotations

import functools

import jax
import numpy as np
import pytest

from scjax import units
from scjax.allocation import SCHEMES
from scjax.allocation import allocate as allocate_default
from scjax.allocation import min_bandwidth_hz as min_bandwidth_default
from scjax.allocation._synthetic import distance_keep, sample_links
from scjax.errors import InfeasibleError, InputError

# C-AOL's and SmartCooper's importance-weighted reading by name (the sweep's default is
# equal, tested with its own rule here too).
allocate = functools.partial(allocate_default, allocation="weighted")
min_bandwidth_hz = functools.partial(min_bandwidth_default, allocation="weighted")

P_MW = 8.0
K = 4
N_GEOM = 500
SOLVED = tuple(name for name, s in SCHEMES.items() if s.fuses)


@functools.cache
def batch(seed=21, n_geom=N_GEOM):
    gain, dist, w = sample_links(jax.random.PRNGKey(seed), n_geom, K)
    rng = np.random.default_rng(seed)
    live = np.argsort(rng.random((n_geom, K)), axis=1) < rng.integers(1, K + 1, n_geom)[:, None]
    gain = np.where(live, gain, 0.0)
    return gain, w, distance_keep(dist, w)


@functools.cache
def need(scheme, solver="jax", alpha_target=1.0, n_geom=N_GEOM):
    gain, w, keep = batch(21, N_GEOM)
    with jax.enable_x64(True):
        out = min_bandwidth_hz(scheme, gain_linear=gain[:n_geom], tx_power_mw=P_MW,
                               weights=w[:n_geom], keep=keep[:n_geom], alpha_target=alpha_target,
                               solver=solver, on_infeasible="inf")
    return np.asarray(out)


def test_smartcooper_needs_no_more_than_caol():
    sc, ca = need("SmartCooper"), need("C-AOL")
    finite = np.isfinite(ca)
    assert finite.mean() > 0.5
    assert np.all(sc <= ca * (1 + 1e-12))  # every geometry (inf where C-AOL cannot reach it)
    assert np.all(np.isfinite(sc[finite]))
    assert np.any(np.isfinite(sc) & ~finite)  # dropping a hopeless link can make it feasible
    gain, _, keep = batch()
    dropped = ((gain > 0) & ~keep).any(1) & finite
    assert np.all(sc[dropped] < ca[dropped])


def test_smartcooper_keeping_all_equals_caol_exactly():
    gain, w, _ = batch()
    kw = dict(gain_linear=gain, tx_power_mw=P_MW, weights=w, on_infeasible="inf")
    with jax.enable_x64(True):
        a = np.asarray(min_bandwidth_hz("C-AOL", **kw))
        b = np.asarray(min_bandwidth_hz("SmartCooper", keep=np.ones(gain.shape, bool), **kw))
    np.testing.assert_array_equal(a, b)


def test_equal_rate_is_the_least_total_for_every_rule():
    """TWF's least W is the least total bandwidth at which every link reaches R, a lower
    bound on every rule that fuses the same links."""
    twf = need("TWF")
    for scheme in ("TWD", "C-AOL"):
        other = need(scheme)
        ok = np.isfinite(other)
        assert np.all(twf[ok] <= other[ok] * (1 + 1e-12))


@pytest.mark.parametrize("scheme", SOLVED)
def test_min_bandwidth_is_the_least(scheme):
    """At W* every fused link meets the target; 1e-6 below it some link misses it."""
    gain, w, keep = batch()
    w_min = need(scheme, alpha_target=0.5)
    ok = np.isfinite(w_min) & (w_min > 0)
    assert ok.mean() > 0.5
    kw = dict(gain_linear=gain[ok], tx_power_mw=P_MW, weights=w[ok], keep=keep[ok],
              n_subchannels=K)
    with jax.enable_x64(True):
        at = allocate(scheme, bandwidth_hz=w_min[ok], **kw)
        below = allocate(scheme, bandwidth_hz=w_min[ok] * (1 - 1e-6), **kw)
    fused = np.asarray(at.fused)
    if not SCHEMES[scheme].compresses:  # TWD: the whole frame within one interval
        def send_s(res):  # the raw frame's transmit time, V / C
            c = np.asarray(res.capacity_bps)
            return np.where(fused, units.FRAME_BITS / np.where(fused, c, 1.0), 0.0)

        assert np.all(send_s(at).max(1) <= units.FRAME_INTERVAL_S * (1 + 1e-9))
        assert np.all(send_s(below).max(1) > units.FRAME_INTERVAL_S)
    else:
        alpha = np.where(fused, np.asarray(at.alpha), 1.0)
        assert np.all(alpha.min(1) >= 0.5 * (1 - 1e-9))
        alpha_b = np.where(fused, np.asarray(below.alpha), 1.0)
        assert np.all(alpha_b.min(1) < 0.5)


@pytest.mark.parametrize("scheme, n_geom, rtol", [("TWF", 100, 1e-6), ("TWD", 100, 1e-6),
                                                  ("C-AOL", 6, 1e-3), ("SmartCooper", 6, 1e-3)])
def test_jax_matches_clarabel(scheme, n_geom, rtol):
    """Closed forms vs Clarabel: convex programs for TWF and TWD; for the weighted rules a
    bisection on W over Clarabel's allocations, which resolve a share only to ~1e-5 of W,
    so the least W is matched to 1e-3 when the binding link's share is small (the exact
    check of those rules is test_min_bandwidth_is_the_least)."""
    a = need(scheme, n_geom=n_geom)
    b = need(scheme, "cvxpy", n_geom=n_geom)
    np.testing.assert_array_equal(np.isfinite(a), np.isfinite(b))
    ok = np.isfinite(a)
    assert ok.sum() >= 3
    np.testing.assert_allclose(a[ok], b[ok], rtol=rtol)


def test_lower_target_needs_less_and_no_fusion_needs_nothing():
    full, half = need("C-AOL"), need("C-AOL", alpha_target=0.5)
    ok = np.isfinite(full)
    assert np.all(half[ok] < full[ok])
    assert np.isfinite(half).sum() >= ok.sum()
    np.testing.assert_array_equal(need("No Fusion"), 0.0)


def test_infeasible_target_raises_naming_the_geometry():
    gain, w, _ = batch()
    inf_rows = np.flatnonzero(~np.isfinite(need("TWF")))
    assert inf_rows.size > 0
    with pytest.raises(InfeasibleError) as info:
        min_bandwidth_hz("TWF", gain_linear=gain, tx_power_mw=P_MW)
    assert info.value.geometry_index == inf_rows[0]
    assert f"geometry {inf_rows[0]}" in str(info.value)


def test_float32_close_to_float64():
    gain, w, keep = batch()
    for scheme in SOLVED:
        got = np.asarray(min_bandwidth_hz(scheme, gain_linear=gain, tx_power_mw=P_MW, weights=w,
                                          keep=keep, on_infeasible="inf"))
        ref = need(scheme)
        ok = np.isfinite(ref) & (ref < 1e13)
        assert np.all(np.isfinite(got[ok]))
        np.testing.assert_allclose(got[ok], ref[ok], rtol=1e-4)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(alpha_target=0.0), "alpha_target"),
        (dict(alpha_target=1.5), "alpha_target"),
        (dict(on_infeasible="nan"), "on_infeasible"),
        (dict(tx_power_mw=-2.0), "tx_power_mw"),
        (dict(gain_linear=np.array([[np.nan, 1e-8]])), "gain_linear"),
        (dict(gain_linear=np.zeros((2, 0))), "no collaborators"),
        (dict(solver="scs"), "solver"),
    ],
)
def test_bad_input_raises(kwargs, match):
    args = dict(gain_linear=np.array([[1e-8, 2e-8]]), tx_power_mw=P_MW) | kwargs
    with pytest.raises(InputError, match=match):
        min_bandwidth_hz("C-AOL", **args)
    with pytest.raises(InputError, match="scheme"):
        min_bandwidth_hz("Fusion", gain_linear=np.array([[1e-8]]), tx_power_mw=P_MW)


def test_every_scheme_name_is_accepted():
    gain = np.array([[1e-7, 2e-7]])
    for scheme in SCHEMES:
        out = np.asarray(min_bandwidth_hz(scheme, gain_linear=gain, tx_power_mw=P_MW,
                                          keep=np.ones(gain.shape, bool)))
        assert out.shape == (1,) and np.isfinite(out).all()


# --- the two readings: least and own ------------------------------------------------------

READINGS = ("equal", "weighted")


@functools.cache
def need_under(scheme, allocation, reading, solver="jax"):
    from scjax.allocation import allocation_reading

    spec = SCHEMES[scheme].under(allocation_reading(allocation))
    gain, w, keep = batch()
    with jax.enable_x64(True):
        out = min_bandwidth_hz(spec, gain_linear=gain, tx_power_mw=P_MW, weights=w, keep=keep,
                               on_infeasible="inf", reading=reading, solver=solver)
    return np.asarray(out)


def _per_link_minimum_hz(s_hz, rate_bps):
    """The least width b with b log2(1 + s / b) = R, by SciPy's brentq (inf if s/ln2 <= R)."""
    from scipy.optimize import brentq

    if s_hz / np.log(2.0) <= rate_bps:
        return np.inf
    f = lambda b: b * np.log2(1.0 + s_hz / b) - rate_bps  # noqa: E731
    hi = rate_bps
    while f(hi) < 0:
        hi *= 2.0
    return brentq(f, 1e-9 * rate_bps, hi, xtol=1e-6, rtol=1e-13)


def _reference(n_geom=60):
    """Per-link minima [G, K] (Hz) of the first geometries, inf where unreachable."""
    from scjax import channel

    gain, _, _ = batch()
    with jax.enable_x64(True):
        s = np.asarray(channel.spectral_snr_hz(gain_linear=gain[:n_geom], tx_power_mw=P_MW))
    rate = units.FRAME_BITS / units.FRAME_INTERVAL_S
    return np.array([[_per_link_minimum_hz(x, rate) if x > 0 else 0.0 for x in row] for row in s])


@pytest.mark.parametrize("allocation", READINGS)
@pytest.mark.parametrize("scheme", SOLVED)
def test_least_never_exceeds_own(scheme, allocation):
    least, own = need_under(scheme, allocation, "least"), need_under(scheme, allocation, "own")
    assert np.isfinite(least).mean() > 0.3
    assert np.all(least <= own * (1 + 1e-12))  # every geometry; inf <= inf
    np.testing.assert_array_equal(np.isfinite(least), np.isfinite(own))


@pytest.mark.parametrize("allocation", READINGS)
def test_smartcooper_least_never_exceeds_caol_least(allocation):
    sc, ca = need_under("SmartCooper", allocation, "least"), need_under("C-AOL", allocation,
                                                                        "least")
    assert np.all(sc <= ca * (1 + 1e-12))
    assert np.any(sc < ca * (1 - 1e-6))


def test_least_is_the_sum_of_per_link_minima_and_twf_own():
    """least = sum over the fused links of SciPy's per-link minima; for TWF it is TWF's own
    (equal rates at the least total), here against the same reference."""
    ref = _reference()
    gain = batch()[0][: len(ref)]
    want = np.where(np.isinf(ref).any(1), np.inf, np.where(gain > 0, ref, 0.0).sum(1))
    for scheme in ("TWF", "TWD"):
        np.testing.assert_allclose(need_under(scheme, "equal", "least")[: len(ref)], want,
                                   rtol=1e-9)
    np.testing.assert_allclose(need_under("TWF", "equal", "own")[: len(ref)], want, rtol=1e-9)
    np.testing.assert_allclose(need_under("C-AOL", "equal", "least")[: len(ref)], want,
                               rtol=1e-9)


def test_equal_own_is_n_times_the_widest_per_link_minimum():
    ref = _reference()
    gain = batch()[0][: len(ref)]
    n = (gain > 0).sum(1)
    widest = np.where(gain > 0, ref, 0.0).max(1)
    want = np.where(np.isinf(ref).any(1), np.inf, n * widest)
    np.testing.assert_allclose(need_under("C-AOL", "equal", "own")[: len(ref)], want, rtol=1e-9)
    # Clarabel's path computes the same closed form
    np.testing.assert_allclose(need_under("C-AOL", "equal", "own", "cvxpy")[: len(ref)], want,
                               rtol=1e-9)


def test_unknown_reading_names_the_argument():
    with pytest.raises(InputError, match="reading must be one of"):
        min_bandwidth_hz("TWF", gain_linear=np.ones((1, 1)), tx_power_mw=1.0, reading="median")
