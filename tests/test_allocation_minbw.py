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
from scjax.allocation import SCHEMES, allocate, min_bandwidth_hz
from scjax.allocation._synthetic import distance_keep, sample_links
from scjax.errors import InfeasibleError, InputError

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
        lat = np.where(fused, np.asarray(at.latency_s), 0.0)
        assert np.all(lat.max(1) <= units.FRAME_INTERVAL_S * (1 + 1e-9))
        lat_b = np.where(fused, np.asarray(below.latency_s), 0.0)
        assert np.all(lat_b.max(1) > units.FRAME_INTERVAL_S)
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
        out = np.asarray(min_bandwidth_hz(scheme, gain_linear=gain, tx_power_mw=P_MW))
        assert out.shape == (1,) and np.isfinite(out).all()
