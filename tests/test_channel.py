"""Channel: TR 37.885 terms against closed forms, SciPy distributions and shapely."""

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import shapely
from compile_log import compiles
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from scjax import _jit, channel, geometry, units
from scjax.errors import InputError

NF_DB = 9.0
EPS32 = float(np.finfo(np.float32).eps)


def _ref_path_loss_db(d_m, fc_ghz=5.9):
    # TR 37.885 Table 6.2.1-1, highway LOS, written out independently with math.log10.
    return 32.4 + 20 * math.log10(d_m) + 20 * math.log10(fc_ghz)


@pytest.mark.parametrize("d_m, expected_db", [(10.0, 67.8), (100.0, 87.8)])
def test_path_loss_design_values(d_m, expected_db):
    assert float(channel.path_loss_db(d_m)) == pytest.approx(expected_db, abs=0.05)
    assert float(channel.path_loss_db(d_m)) == pytest.approx(_ref_path_loss_db(d_m), abs=1e-4)


@pytest.mark.parametrize("d_m, snr_db, cap_mbps", [(70.0, 11.1, 252.0), (10.0, 28.0, 620.0)])
def test_eq1_worked_check(d_m, snr_db, cap_mbps, x64):
    # docs/design.md, Channel, worked check of Eq. 1: no gains, no fading, NF 9 dB, W/N = 200/3 MHz, 8 mW.
    gain = 10 ** (-_ref_path_loss_db(d_m) / 10)
    w_n = 200e6 / 3
    noise_mw = 10 ** ((-174 + NF_DB) / 10) * w_n
    snr = gain * 8.0 / noise_mw
    assert 10 * math.log10(snr) == pytest.approx(snr_db, abs=0.1)
    ref = w_n * math.log2(1 + snr)
    cap = channel.subchannel_capacity_bps(
        gain_linear=gain, tx_power_mw=8.0, bandwidth_hz=200e6, n_subchannels=3
    )
    assert float(cap) == pytest.approx(ref, rel=1e-12)
    assert float(cap) / 1e6 == pytest.approx(cap_mbps, abs=2.0)


def test_capacity_share_generalises_eq1(x64):
    g = jnp.array([1e-8, 3e-9, 2e-7])
    eq1 = channel.subchannel_capacity_bps(
        gain_linear=g, tx_power_mw=8.0, bandwidth_hz=150e6, n_subchannels=3
    )
    share = channel.capacity_bps(gain_linear=g, tx_power_mw=8.0, bandwidth_hz=50e6)
    np.testing.assert_allclose(eq1, share, rtol=1e-14)


def test_capacity_wideband_limit(x64):
    # b log2(1 + s/b) -> s / ln 2 as b -> infinity (closed form).
    g, p = 1e-9, 8.0
    s = float(channel.spectral_snr_hz(gain_linear=g, tx_power_mw=p))
    cap = float(channel.capacity_bps(gain_linear=g, tx_power_mw=p, bandwidth_hz=1e6 * s))
    assert cap == pytest.approx(s / math.log(2), rel=1e-6)


def test_zero_share_carries_nothing():
    cap = channel.capacity_bps(
        gain_linear=jnp.array([1e-8, 1e-8]), tx_power_mw=8.0, bandwidth_hz=jnp.array([0.0, 1e6])
    )
    assert float(cap[0]) == 0.0 and float(cap[1]) > 0


@settings(max_examples=50, deadline=None)
@given(
    p1=st.floats(0.1, 100.0),
    p2=st.floats(0.1, 100.0),
    b1=st.floats(1e5, 1e9),
    b2=st.floats(1e5, 1e9),
    gain_db=st.floats(-120.0, -40.0),
)
def test_capacity_monotone_in_power_and_bandwidth(p1, p2, b1, b2, gain_db):
    with jax.enable_x64(True):
        g = 10 ** (gain_db / 10)
        lo_p, hi_p = sorted((p1, p2))
        lo_b, hi_b = sorted((b1, b2))
        c = lambda p, b: float(channel.capacity_bps(gain_linear=g, tx_power_mw=p, bandwidth_hz=b))  # noqa: E731
        assert c(hi_p, lo_b) >= c(lo_p, lo_b)
        assert c(lo_p, hi_b) >= c(lo_p, lo_b)


def test_capacity_jit_equals_eager_and_vmap_equals_loop():
    g = jnp.logspace(-11, -6, 12).reshape(3, 4)
    b = jnp.linspace(1e6, 1e8, 12).reshape(3, 4)
    eager = channel._capacity(g * 8.0 / units.noise_psd_mw_hz(), b)
    jitted = jax.jit(channel._capacity)(g * 8.0 / units.noise_psd_mw_hz(), b)
    np.testing.assert_allclose(eager, jitted, rtol=1e-6)
    vm = jax.vmap(
        lambda gi, bi: channel.capacity_bps(gain_linear=gi, tx_power_mw=8.0, bandwidth_hz=bi)
    )(g, b)
    loop = jnp.stack(
        [
            channel.capacity_bps(gain_linear=g[i], tx_power_mw=8.0, bandwidth_hz=b[i])
            for i in range(3)
        ]
    )
    np.testing.assert_allclose(vm, loop, rtol=1e-6)


def _ref_los_probability(d):
    # TR 37.885 Table 6.2-1, highway, written out independently.
    if d <= 475.0:
        return min(1.0, 2.1013e-6 * d**2 - 0.002 * d + 1.0193)
    return max(0.0, 0.54 - 0.001 * (d - 475.0))


def test_los_probability_closed_form():
    d = np.array([0.0, 50.0, 100.0, 300.0, 475.0, 475.5, 600.0, 1000.0, 1015.0, 2000.0])
    ref = np.array([_ref_los_probability(x) for x in d])
    np.testing.assert_allclose(channel.los_probability(d), ref, rtol=1e-6, atol=1e-7)
    assert float(channel.los_probability(0.0)) == 1.0
    # Beyond 475 m the standard's line keeps falling (no clamp at the 475 m value).
    assert float(channel.los_probability(800.0)) == pytest.approx(0.54 - 0.325, abs=1e-6)
    assert float(channel.los_probability(1500.0)) == 0.0


# ns-3 snapshot the reference values below come from: nsnam/ns-3-dev-git at commit
# 140646449a337d54deb474da299a9c0e2eb5a576.
NS3_COMMIT = "140646449a337d54deb474da299a9c0e2eb5a576"


@pytest.mark.parametrize("d_m, rx_power_dbm", [(10.0, -66.3794), (100.0, -86.3794),
                                                (1000.0, -106.3794)])
def test_path_loss_matches_ns3_highway_test_vectors(d_m, rx_power_dbm):
    """ns-3's own test vectors for ``ThreeGppV2vHighwayPropagationLossModel``:
    ``src/propagation/test/three-gpp-propagation-loss-model-test-suite.cc``
    (``ThreeGppV2vHighwayPropagationLossModelTestCase``, nsnam/ns-3-dev-git at commit
    140646449a337d54deb474da299a9c0e2eb5a576): nodes at 1.6 m, 5 GHz, 0 dBm transmitted,
    shadowing off, always-LOS channel condition (the LOS/NLOSv path loss without the
    vehicle blockage term). ns-3 checks to 5e-2 dB; the vectors carry 4 decimals, so this
    checks to their rounding plus float32. Its NLOS vectors (-80.0605 dB at 10 m ...) use
    the building-blocked NLOS law, a state the highway model here does not have."""
    assert float(channel.path_loss_db(d_m, fc_ghz=5.0)) == pytest.approx(-rx_power_dbm,
                                                                          abs=1e-4)


def test_shadowing_and_decorrelation_match_ns3_highway():
    """ns-3 ``ThreeGppShadowingTestCase`` vector for ``ThreeGppV2vHighwayPropagationLossModel``
    (same test file and commit as above): shadowing std 3 dB in LOS (and NLOSv:
    ``GetShadowingStd`` of the urban class the highway inherits); its
    ``GetShadowingCorrelationDistance``: 10 m LOS, 13 m NLOSv."""
    assert channel.ChannelConfig().shadowing_sigma_db == 3.0
    assert units.SHADOWING_DECORRELATION_LOS_M == 10.0
    assert units.SHADOWING_DECORRELATION_NLOSV_M == 13.0


@pytest.mark.parametrize("d_m", [10.0, 100.0, 1000.0])
def test_los_probability_matches_ns3_channel_condition_test_vectors(d_m):
    """ns-3's ``ThreeGppV2vHighwayLosNlosvChCondModelTestCase``
    (``src/buildings/test/three-gpp-v2v-channel-condition-model-test.cc``, same commit):
    nodes 10, 100 and 1000 m apart at 1.6 m; expected P_LOS written there as
    ``min(1, 0.0000021013 d^2 - 0.002 d + 1.0193)`` up to 475 m and
    ``max(0, 0.54 - 0.001 (d - 475))`` at 1000 m."""
    expected = (min(1.0, 0.0000021013 * d_m * d_m - 0.002 * d_m + 1.0193) if d_m <= 475
                else max(0.0, 0.54 - 0.001 * (d_m - 475)))
    assert float(channel.los_probability(d_m)) == pytest.approx(expected, abs=1e-6)


@pytest.mark.parametrize(
    "antenna, blocker, case",
    [
        (1.5, 1.6, "below"),  # scjax's defaults: both antennas under the cars' roofs
        (2.0, 1.6, "above"),
        ((1.5, 2.0), 1.6, "otherwise"),  # exactly one antenna above: ns-3's "otherwise"
        ((2.0, 1.5), 1.6, "otherwise"),
        (1.6, 1.6, "otherwise"),  # level with the blocker: neither strict inequality holds
        ((1.6, 1.7), 1.6, "otherwise"),
        ((1.5, 1.6), 1.6, "otherwise"),
        (1.5, 3.0, "below"),  # a truck (ns-3's type-3 vehicle, 3 m) blocks cars
        (3.5, 3.0, "above"),
    ],
)
def test_nlosv_case_rule(antenna, blocker, case):
    """TR 37.885 Table 6.2.1-1 note / ns-3 ``GetAdditionalNlosvLoss``: min(h) > blocker ->
    no loss; max(h) < blocker -> 9 dB, sigma 4.5; otherwise 5 dB, sigma 4."""
    kw = dict(antenna_height_m=antenna, vehicle_height_m=blocker)
    assert channel.nlosv_case(**kw) == case
    base, sigma = {"above": (0.0, 0.0), "below": (9.0, 4.5), "otherwise": (5.0, 4.0)}[case]
    assert channel.nlosv_loss_sigma_db(**kw) == sigma
    for d in (50.0, 543.0, 1000.0, 3000.0):
        ref = 0.0 if case == "above" else base + max(0.0, 15 * math.log10(d) - 41)
        assert float(channel.nlosv_loss_mean_db(d, **kw)) == pytest.approx(ref, abs=1e-5)
        assert float(channel.nlosv_loss_mean_db(jnp.asarray(d), **kw)) == pytest.approx(
            ref, abs=1e-5)
    if case == "above":
        draws = channel.nlosv_loss_db(jax.random.key(0), jnp.full((100,), 80.0), **kw)
        assert np.all(np.asarray(draws) == 0.0)


def test_default_case_follows_units_heights():
    assert units.ANTENNA_HEIGHT_M < units.VEHICLE_HEIGHT_M
    assert channel.ChannelConfig().nlosv_case == "below"
    assert float(channel.nlosv_loss_mean_db(100.0)) == pytest.approx(9.0)
    assert channel.nlosv_loss_sigma_db() == 4.5


def _lognormal_params(mu, sigma):
    # ns-3's parametrisation: ln A ~ N(m, s^2) with mean mu and sd sigma of A itself.
    s2 = math.log(1 + sigma**2 / mu**2)
    return math.log(mu**2 / math.sqrt(sigma**2 + mu**2)), math.sqrt(s2)


@pytest.mark.parametrize("d_m, antenna, mu, sigma", [
    (100.0, 1.5, 9.0, 4.5),  # "below", flat part of the mean
    (1000.0, 1.5, 9.0 + 15 * 3 - 41, 4.5),  # "below", distance term 4 dB
    (100.0, (1.5, 2.0), 5.0, 4.0),  # "otherwise"
])
def test_blockage_loss_is_lognormal_with_the_standards_moments(d_m, antenna, mu, sigma):
    """Monte Carlo: mean and sd of A within 4 standard errors of TR 37.885's mu and sigma
    (SE of the mean sigma / sqrt(n); of the sd sqrt(mu_4 - sigma^4) / (2 sigma sqrt(n)) with
    the log-normal's fourth central moment), A > 0 always, and the law is SciPy's
    ``lognorm(s, scale=e^m)`` with ns-3's (m, s) (KS test)."""
    n = 400_000
    a = np.asarray(channel.nlosv_loss_db(jax.random.key(11), jnp.full((n,), d_m),
                                         antenna_height_m=antenna), float)
    assert a.min() > 0.0
    m, s = _lognormal_params(mu, sigma)
    ref = stats.lognorm(s=s, scale=math.exp(m))
    assert ref.mean() == pytest.approx(mu) and ref.std() == pytest.approx(sigma)
    se_mean = sigma / math.sqrt(n)
    w = math.exp(s**2)
    mu4 = sigma**4 * (w**4 + 2 * w**3 + 3 * w**2 - 3)  # kurtosis (excess + 3) times sigma^4
    se_sd = math.sqrt(mu4 - sigma**4) / (2 * sigma * math.sqrt(n))
    assert abs(a.mean() - mu) < 4 * se_mean
    assert abs(a.std() - sigma) < 4 * se_sd
    assert stats.kstest(a[:50_000], ref.cdf).pvalue > 1e-3
    # The former draw, a normal truncated at 0, sits at exactly 0 dB in a few % of draws.
    assert np.mean(a < 0.05) < 1e-3


def test_blockage_loss_monotone_in_distance_and_jit_equals_eager():
    d = jnp.geomspace(1.0, 5000.0, 257)
    for antenna in (1.5, (1.5, 2.0)):
        mean = np.asarray(channel.nlosv_loss_mean_db(d, antenna_height_m=antenna))
        assert np.all(np.diff(mean) >= 0)
        jitted = jax.jit(functools.partial(channel.nlosv_loss_db, antenna_height_m=antenna))
        np.testing.assert_allclose(jitted(jax.random.key(4), d),
                                   channel.nlosv_loss_db(jax.random.key(4), d,
                                                         antenna_height_m=antenna), rtol=1e-6)
    p = np.asarray(channel.los_probability(jnp.linspace(0.0, 2000.0, 4001)))
    assert np.all(np.diff(p) <= 0) and p[0] == 1.0 and p[-1] == 0.0
    np.testing.assert_allclose(jax.jit(channel._los_probability)(d), channel.los_probability(d),
                               rtol=1e-6, atol=1e-6)


@given(st.floats(1.0, 3000.0), st.floats(1.0, 3000.0))
@settings(max_examples=50, deadline=None)
def test_path_loss_and_mean_blockage_monotone(d1, d2):
    lo, hi = sorted((d1, d2))
    assert float(channel.path_loss_db(lo)) <= float(channel.path_loss_db(hi))
    assert float(channel.nlosv_loss_mean_db(lo)) <= float(channel.nlosv_loss_mean_db(hi))
    assert float(channel.los_probability(lo)) >= float(channel.los_probability(hi))


def test_k_factor_spread_per_link():
    """K in dB is normal around 9 dB with sigma 3.5 dB (TR 37.885 highway LOS; ns-3
    ``ThreeGppChannelModel`` "V2V-Highway" LOS ``m_uK = 9``, ``m_sigK = 3.5``), one per
    link: mean and sd within 4 standard errors (sigma / sqrt(n), sigma / sqrt(2 n))."""
    n = 200_000
    k = np.asarray(channel.rician_k_factor_db(jax.random.key(5), (n,)), float)
    assert abs(k.mean() - 9.0) < 4 * 3.5 / math.sqrt(n)
    assert abs(k.std() - 3.5) < 4 * 3.5 / math.sqrt(2 * n)
    assert channel.ChannelConfig().k_factor_sigma_db == 3.5


def test_link_fading_mixes_rician_over_the_k_spread():
    """The LOS fade |h|^2 of :func:`link_gain_from_distance` is Rician with a per-link K ~
    N(9, 3.5^2) dB: two-sample KS against an independent NumPy/SciPy draw of that mixture,
    and distinguishable from the fixed-K law (sigma_K = 0)."""
    n = 40_000
    cfg = channel.ChannelConfig(fading="rician", blockage="los", shadowing_sigma_db=0.0,
                                antenna_gain_dbi=0.0)
    d = jnp.full((n,), 50.0)
    pl = 10 ** (-_ref_path_loss_db(50.0) / 10)
    fade = np.asarray(channel.link_gain_from_distance(jax.random.key(6), d, config=cfg), float) / pl
    rng = np.random.default_rng(7)
    k = 10 ** (rng.normal(9.0, 3.5, n) / 10)
    scale = np.sqrt(1 / (2 * (k + 1)))
    amp = stats.rice.rvs(b=np.sqrt(k / (k + 1)) / scale, scale=scale, random_state=rng)
    assert stats.ks_2samp(fade, amp**2).pvalue > 1e-3
    assert fade.mean() == pytest.approx(1.0, abs=4 * fade.std() / math.sqrt(n))
    k9 = 10 ** 0.9
    scale9 = math.sqrt(1 / (2 * (k9 + 1)))
    fixed_law = stats.rice(b=math.sqrt(k9 / (k9 + 1)) / scale9, scale=scale9)
    assert stats.kstest(np.sqrt(fade), fixed_law.cdf).pvalue < 1e-6  # K does spread
    fixed = dataclasses.replace(cfg, k_factor_sigma_db=0.0)
    fade0 = np.asarray(channel.link_gain_from_distance(jax.random.key(6), d, config=fixed)) / pl
    assert stats.kstest(np.sqrt(fade0), fixed_law.cdf).pvalue > 1e-3
    np.testing.assert_allclose(  # sigma_K = 0 is the fixed-K fading, same stream
        fade0, np.asarray(channel.fading_power(
            jax.random.split(jax.random.key(6), 4)[3], (n,), k_factor_db=9.0)), rtol=2e-5)


def test_shadowing_std():
    x = channel.shadowing_db(jax.random.key(1), (200_000,), sigma_db=3.0)
    assert float(x.std()) == pytest.approx(3.0, rel=0.01)
    assert abs(float(x.mean())) < 0.03


def test_rayleigh_fading_is_exponential():
    x = np.asarray(channel.fading_power(jax.random.key(2), (20_000,)))
    assert stats.kstest(x, stats.expon().cdf).pvalue > 1e-3
    assert x.mean() == pytest.approx(1.0, rel=0.03)


def test_rician_fading_matches_scipy_rice():
    k = 10 ** (9.0 / 10)
    x = np.asarray(channel.fading_power(jax.random.key(3), (20_000,), k_factor_db=9.0))
    amp = np.sqrt(x)
    scale = math.sqrt(1 / (2 * (k + 1)))
    ref = stats.rice(b=math.sqrt(k / (k + 1)) / scale, scale=scale)
    assert stats.kstest(amp, ref.cdf).pvalue > 1e-3
    assert x.mean() == pytest.approx(1.0, rel=0.02)


def _box(cx, cy, heading, length, width):
    c, s = math.cos(heading), math.sin(heading)
    pts = [(dx * length / 2, dy * width / 2) for dx, dy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    return shapely.Polygon([(cx + c * x - s * y, cy + s * x + c * y) for x, y in pts])


def test_segment_box_intersection_matches_shapely():
    rng = np.random.default_rng(0)
    n = 2000
    p0 = rng.uniform(-10, 10, (n, 2))
    p1 = rng.uniform(-10, 10, (n, 2))
    centre = rng.uniform(-5, 5, (n, 2))
    head = rng.uniform(-math.pi, math.pi, n)
    got = np.asarray(
        jax.vmap(channel.segment_hits_box, in_axes=(0, 0, 0, 0, None, None))(
            p0, p1, centre, head, 4.5, 1.9
        )
    )
    ref = np.empty(n, bool)
    margin = np.empty(n)
    for i in range(n):
        box = _box(*centre[i], head[i], 4.5, 1.9)
        seg = shapely.LineString([p0[i], p1[i]])
        ref[i] = seg.intersects(box)
        margin[i] = box.exterior.distance(seg) if ref[i] else seg.distance(box)
    clear = margin > 1e-4  # grazing contacts are ill-posed in float32
    assert ref.mean() > 0.2 and (~ref).mean() > 0.2
    np.testing.assert_array_equal(got[clear | ~ref], ref[clear | ~ref])


def test_line_of_sight_blocked_matches_shapely():
    geo = geometry.sample_highway(jax.random.key(4), 20, n_cavs=5)
    got = np.asarray(channel.line_of_sight_blocked(geo))
    xy = np.asarray(geo.vehicle_xy_m)
    hd = np.asarray(geo.vehicle_heading_rad)
    idx = np.asarray(geo.cav_index)
    for g in range(20):
        for k in range(idx.shape[1]):
            seg = shapely.LineString([xy[g, 0], xy[g, idx[g, k]]])
            hit = any(
                seg.intersects(_box(*xy[g, v], hd[g, v], 4.5, 1.9))
                for v in range(1, xy.shape[1])
                if v != idx[g, k]
            )
            assert got[g, k] == hit, (g, k)
    assert 0 < got.mean() < 1


def test_line_of_sight_blocked_equals_segment_hits_box_per_link():
    """The [G, K, V] blockage kernel and the one-box ``segment_hits_box`` (which the sensor
    model's ray casting shares) decide every link alike, at any heading."""
    import dataclasses

    geo = geometry.sample_highway(jax.random.key(5), 300, n_cavs=5)
    rng = np.random.default_rng(5)
    geo = dataclasses.replace(geo, vehicle_heading_rad=jax.numpy.asarray(
        rng.uniform(-math.pi, math.pi, np.shape(geo.vehicle_heading_rad)), np.float32))
    got = np.asarray(channel.line_of_sight_blocked(geo))
    xy, hd = np.asarray(geo.vehicle_xy_m), np.asarray(geo.vehicle_heading_rad)
    idx = np.asarray(geo.cav_index)
    per_box = jax.jit(jax.vmap(channel.segment_hits_box, in_axes=(None, None, 0, 0, None, None)))
    ref = np.zeros_like(got)
    for g in range(xy.shape[0]):
        for k in range(idx.shape[1]):
            hits = np.array(per_box(xy[g, 0], xy[g, idx[g, k]], xy[g], hd[g], 4.5, 1.9))
            hits[[0, idx[g, k]]] = False
            ref[g, k] = hits.any()
    np.testing.assert_array_equal(got, ref)
    assert 0.05 < got.mean() < 0.95


def test_link_gain_deterministic_part_is_path_loss(x64):
    cfg = channel.ChannelConfig(
        shadowing_sigma_db=0.0, fading="none", blockage="los", antenna_gain_dbi=3.0
    )
    d = jnp.array([[10.0, 50.0, 100.0]])
    gain = channel.link_gain_from_distance(jax.random.key(0), d, config=cfg)
    ref = np.array([[10 ** ((6.0 - _ref_path_loss_db(x)) / 10) for x in (10.0, 50.0, 100.0)]])
    np.testing.assert_allclose(gain, ref, rtol=1e-10)


def test_link_gain_statistics():
    # Mean of the dB gain under shadowing + no fading equals -PL + 2 G_ant (shadowing zero-mean).
    cfg = channel.ChannelConfig(fading="none", blockage="los", antenna_gain_dbi=0.0)
    d = jnp.full((100_000,), 50.0)
    gain_db = 10 * jnp.log10(channel.link_gain_from_distance(jax.random.key(5), d, config=cfg))
    assert float(gain_db.mean()) == pytest.approx(-_ref_path_loss_db(50.0), abs=0.05)
    assert float(gain_db.std()) == pytest.approx(3.0, rel=0.02)


def test_link_gain_on_geometry_shape_and_blockage_effect():
    geo = geometry.sample_highway(jax.random.key(6), 2000, n_cavs=4)
    cfg = channel.ChannelConfig(fading="none", shadowing_sigma_db=0.0)
    gain = channel.link_gain_linear(jax.random.key(7), geo, config=cfg)
    assert gain.shape == (2000, 3)
    blocked = np.asarray(channel.line_of_sight_blocked(geo))
    pl = np.asarray(channel.path_loss_db(geo.cav_distance_m))
    extra = -10 * np.log10(np.asarray(gain)) - pl + 2 * units.ANTENNA_GAIN_DBI
    assert np.all(np.abs(extra[~blocked]) < 1e-3)
    # NLOSv: log-normal, mean 9 dB, sd 4.5 dB for links < 543 m (1.5 m antennas, 1.6 m cars).
    n = int(blocked.sum())
    assert n > 100
    assert abs(extra[blocked].mean() - 9.0) < 4 * 4.5 / math.sqrt(n)
    assert extra[blocked].min() > 0


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(gain_linear=-1.0, tx_power_mw=8.0, bandwidth_hz=1e6, n_subchannels=3), "gain_linear"),
        (
            dict(gain_linear=1e-9, tx_power_mw=float("nan"), bandwidth_hz=1e6, n_subchannels=3),
            "tx_power_mw",
        ),
        (
            dict(gain_linear=1e-9, tx_power_mw=-2.0, bandwidth_hz=1e6, n_subchannels=3),
            "tx_power_mw",
        ),
        (
            dict(gain_linear=1e-9, tx_power_mw=8.0, bandwidth_hz=0.0, n_subchannels=3),
            "bandwidth_hz",
        ),
        (
            dict(gain_linear=1e-9, tx_power_mw=8.0, bandwidth_hz=float("nan"), n_subchannels=3),
            "bandwidth_hz",
        ),
        (
            dict(gain_linear=1e-9, tx_power_mw=8.0, bandwidth_hz=1e6, n_subchannels=0),
            "n_subchannels",
        ),
    ],
)
def test_bad_input_names_argument(kwargs, name):
    with pytest.raises(InputError, match=name):
        channel.subchannel_capacity_bps(**kwargs)


@pytest.mark.parametrize("bad", [-1.0, float("nan"), 0.0])
def test_path_loss_bad_distance(bad):
    with pytest.raises(ValueError, match="distance_m"):
        channel.path_loss_db(jnp.array([10.0, bad]))


def test_channel_config_validation():
    with pytest.raises(InputError, match="fading"):
        channel.ChannelConfig(fading="nakagami")
    with pytest.raises(InputError, match="shadowing_sigma_db"):
        channel.ChannelConfig(shadowing_sigma_db=-1.0)
    with pytest.raises(InputError, match="k_factor_sigma_db"):
        channel.ChannelConfig(k_factor_sigma_db=-0.5)
    with pytest.raises(InputError, match="antenna_height_m"):
        channel.ChannelConfig(antenna_height_m=-1.5)
    with pytest.raises(InputError, match="antenna_height_m"):
        channel.ChannelConfig(antenna_height_m=(1.5, 1.5, 1.5))
    with pytest.raises(InputError, match="vehicle_height_m"):
        channel.ChannelConfig(vehicle_height_m=float("nan"))
    with pytest.raises(InputError, match="vehicle_height_m"):
        channel.nlosv_loss_mean_db(100.0, vehicle_height_m=0.0)


# --- Host (NumPy) path: the JAX path's results, no XLA program --------------------------


def _gains(shape, seed):
    rng = np.random.default_rng(seed)
    return (10 ** rng.uniform(-12, -6, shape)).astype(np.float32)


def test_host_snr_and_noise_equal_jax_bitwise():
    gain, power = _gains((499, 4), 0), np.float32(8.0)
    host = channel.spectral_snr_hz(gain_linear=gain, tx_power_mw=power)
    dev = channel.spectral_snr_hz(gain_linear=jnp.asarray(gain), tx_power_mw=jnp.asarray(power))
    assert isinstance(host, np.ndarray) and host.dtype == np.asarray(dev).dtype
    np.testing.assert_array_equal(host, np.asarray(dev))
    for args in [(-174.0, 9.0), (-174.0, 7.0), (-170.5, 5.0)]:
        host_rho = units.noise_psd_mw_hz(*args)
        dev_rho = units.noise_psd_mw_hz(*(jnp.asarray(a) for a in args))
        assert np.asarray(host_rho).dtype == np.asarray(dev_rho).dtype
        # 10^x: the host's power is float64 rounded once, XLA's float32 within 1 ulp of it.
        assert abs(np.asarray(host_rho).view(np.int32) - np.asarray(dev_rho).view(np.int32)) <= 1


def test_host_deterministic_terms_equal_jax_within_1ulp_of_each_step():
    d = np.geomspace(1.0, 2000.0, 997).astype(np.float32)
    gain = _gains((997,), 1)
    for fn, tol in [
        (channel.path_loss_db, 4 * EPS32 * 200.0),
        (channel.los_probability, 4 * EPS32),
        (channel.nlosv_loss_mean_db, 4 * EPS32 * 100.0),
    ]:
        host, dev = fn(d), np.asarray(fn(jnp.asarray(d)))
        assert isinstance(host, np.ndarray) and host.dtype == dev.dtype, fn.__name__
        np.testing.assert_allclose(host, dev, rtol=0, atol=tol, err_msg=fn.__name__)
    kw = dict(gain_linear=gain, tx_power_mw=8.0, bandwidth_hz=200e6, n_subchannels=3)
    host = channel.subchannel_capacity_bps(**kw)
    dev = channel.subchannel_capacity_bps(**{**kw, "gain_linear": jnp.asarray(gain)})
    np.testing.assert_allclose(host, np.asarray(dev), rtol=4 * EPS32)
    db = np.linspace(-40.0, 40.0, 997).astype(np.float32)
    np.testing.assert_allclose(units.db_to_linear(db), units.db_to_linear(jnp.asarray(db)),
                               rtol=2 * EPS32)
    np.testing.assert_allclose(units.linear_to_db(gain), units.linear_to_db(jnp.asarray(gain)),
                               rtol=0, atol=4 * EPS32 * 120)


def test_host_path_compiles_nothing():
    d, gain = np.linspace(5.0, 300.0, 53), _gains((53, 3), 2)  # shapes of their own
    with compiles() as seen:
        channel.path_loss_db(d)
        channel.los_probability(d)
        channel.nlosv_loss_mean_db(d)
        units.noise_psd_mw_hz(-173.0, 8.0)
        s = channel.spectral_snr_hz(gain_linear=gain, tx_power_mw=6.0)
        c = channel.subchannel_capacity_bps(gain_linear=gain, tx_power_mw=6.0,
                                            bandwidth_hz=150e6, n_subchannels=3)
    assert seen == []
    assert s.shape == c.shape == (53, 3)
    with compiles() as seen:  # the counter does see the JAX path compile
        channel.path_loss_db(jnp.asarray(d))
    assert len(seen) > 0


def _reference_link_gain(key, distance_m, blocked, config):
    """The link gain written with ``jax.random``'s own calls through the public draw
    functions (a split into four keys, a fold-in for the K-factor, one draw per key): the
    straightforward formulation the kernel must reproduce bit for bit."""
    k_block, k_nlos, k_shadow, k_fade = jax.random.split(key, 4)
    k_kfactor = jax.random.fold_in(k_fade, 1)
    d = jnp.maximum(distance_m, units.MIN_LINK_DISTANCE_M)
    if config.blockage == "probabilistic":
        blocked = jax.random.uniform(k_block, d.shape, d.dtype) >= channel._los_probability(d)
    elif config.blockage == "los":
        blocked = jnp.zeros(d.shape, bool)
    heights = dict(antenna_height_m=config.antenna_height_m,
                   vehicle_height_m=config.vehicle_height_m)
    loss_db = channel._path_loss_db(d, config.fc_ghz) + jnp.where(
        blocked, channel.nlosv_loss_db(k_nlos, d, **heights), 0.0)
    loss_db = loss_db + channel.shadowing_db(k_shadow, d.shape,
                                             sigma_db=config.shadowing_sigma_db, dtype=d.dtype)
    k_db = channel.rician_k_factor_db(k_kfactor, d.shape, mean_db=config.rician_k_db,
                                      sigma_db=config.k_factor_sigma_db, dtype=d.dtype)
    if config.fading == "none":
        fade = jnp.ones_like(d)
    elif config.fading == "rayleigh":
        fade = channel.fading_power(k_fade, d.shape, dtype=d.dtype)
    else:
        if config.fading == "auto":
            k_db = jnp.where(blocked, -jnp.inf, k_db)
        fade = channel.fading_power(k_fade, d.shape, k_factor_db=k_db, dtype=d.dtype)
    return units.db_to_linear(2.0 * config.antenna_gain_dbi - loss_db) * fade


def _link_gain_case(key, shape, dtype, config):
    rng = np.random.default_rng(3)
    d = jnp.asarray(rng.uniform(0.5, 400.0, shape), dtype)
    blocked = jnp.asarray(rng.random(shape) < 0.4)
    got = channel.link_gain_from_distance(key, d, blocked, config=config)
    # compiled as the kernels are (the emitters round the Rician gain differently)
    reference = jax.jit(_reference_link_gain, static_argnums=3,
                        compiler_options=_jit.COMPILER_OPTIONS)
    want = reference(key, d, blocked, config)
    assert got.dtype == want.dtype == dtype
    assert np.asarray(got).tobytes() == np.asarray(want).tobytes()


@pytest.mark.parametrize(("fading", "blockage"), [
    ("auto", "geometric"), ("rician", "geometric"), ("rayleigh", "geometric"),
    ("none", "geometric"), ("auto", "probabilistic"), ("rician", "los")])
def test_link_gain_equals_the_straightforward_formulation_bitwise(fading, blockage):
    cfg = channel.ChannelConfig(fading=fading, blockage=blockage)
    _link_gain_case(jax.random.PRNGKey(21), (300, 4), jnp.float32, cfg)


def test_link_gain_equals_the_formulation_for_a_typed_key_and_an_odd_shape():
    _link_gain_case(jax.random.key(4), (2, 3, 5), jnp.float32,
                    channel.ChannelConfig(blockage="probabilistic"))


def test_link_gain_refuses_a_batch_of_keys_and_another_generator():
    d = jnp.full((3, 2), 50.0)
    with pytest.raises(InputError, match=r"key: one key is needed, got a batch of shape \(2,\)"):
        channel.link_gain_from_distance(jax.random.split(jax.random.key(0)), d,
                                        config=channel.ChannelConfig(blockage="los"))
    with pytest.raises(InputError, match="threefry2x32 key is needed.*rbg"):
        channel.link_gain_from_distance(jax.random.key(0, impl="rbg"), d,
                                        config=channel.ChannelConfig(blockage="los"))


def test_link_gain_equals_the_formulation_in_float64(x64):
    # 64-bit words: the blockage's uniforms and every normal in float64
    _link_gain_case(jax.random.PRNGKey(8), (50, 4), jnp.float64,
                    channel.ChannelConfig(blockage="probabilistic"))


@pytest.mark.parametrize("bad, needle", [(0.0, "> 0"), (-1.0, "> 0"), (math.nan, "finite"),
                                         (1e39, "at most"), (np.array([5.0, 0.0]), "index 1")])
@pytest.mark.parametrize("which", ["mean", "draw"])
def test_the_nlosv_loss_refuses_a_distance_the_other_functions_refuse(bad, needle, which):
    call = (channel.nlosv_loss_mean_db if which == "mean" else
            functools.partial(channel.nlosv_loss_db, jax.random.key(0)))
    with pytest.raises(InputError, match=rf"^distance_m must .*{needle}"):
        call(bad)
    with pytest.raises(InputError, match=rf"^distance_m must .*{needle}"):
        channel.path_loss_db(bad)  # the same rule, the same words
