"""Tests of scjax.delivery: budgets, bits sent, transmit time, age at fusion, fused flag.

Independent references:
* OpenCOOD's whole-frame delay (DerrickXuNu/OpenCOOD,
  ``opencood/data_utils/datasets/basedataset.py``, ``time_delay_calculation``): a delay of
  ``d`` ms is ``d // 100`` frames at 10 Hz; ``frames`` must agree with it away from exact
  multiples of T and count a frame received exactly at the end of its interval as on time.
* Closed forms: ``t = alpha_used V / C``, ``alpha* = min(1, C T / V)`` (Eq. 2).
* ``numpy.interp`` for the codec curve, SciPy's ``RegularGridInterpolator`` for the
  single-link table, and a brute-force NumPy search over the candidates for ``rd``.
"""

from __future__ import annotations

import hypothesis.extra.numpy as hnp
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import RegularGridInterpolator

from scjax import delivery as dl
from scjax.errors import InputError

V = 46.08e6  # the default frame, bit
T = 0.1  # the default frame interval, s
G, K = 6, 4  # fixed shapes for the property tests (one compilation)

# A stand-in for ``APTable.alpha_used``: the codec's mean sent fraction at each budget of
# the default table (alpha 0.0424 -> ~0.033, ... 0.99 -> ~0.14, 1 -> 1: raw).
STANDIN_ALPHA = np.array([0.0, 0.0424, 0.0883, 0.1873, 0.2322, 0.99, 1.0])
STANDIN_USED = np.array([0.0, 0.0329, 0.0737, 0.1323, 0.1436, 0.1440, 1.0])


def standin_alpha_used(alpha):
    return np.minimum(np.interp(alpha, STANDIN_ALPHA, STANDIN_USED), alpha)


CODEC = dl.Codec.from_callable(standin_alpha_used, STANDIN_ALPHA)


def link_table():
    """A synthetic single-link table: AP falls with age, rises with alpha, falls with distance;
    a late frame can be worse than none (ap_alone = 0.44 above the 1000 ms value)."""
    dist = np.array([10.5, 31.5, 52.5, 73.5])
    alpha = STANDIN_ALPHA
    age = np.array([0.0, 100.0, 200.0, 400.0, 1000.0])

    def predict(d, a, t):
        gain = 0.2 * np.exp(-d / 40.0) * (1 - np.exp(-a / 0.05))
        return 0.44 + gain - 0.06 * (1 - np.exp(-t / 150.0))

    return dl.LinkTable.from_callable(predict, distance_m=dist, alpha=alpha, age_ms=age,
                                      ap_alone=0.44), (dist, alpha, age, predict)


def run(c, transmits=None, *, age="frames", late="stale", adjuster="fill", codec=None,
        distance_m=None, table=None, frame_bits=V, frame_interval_s=T, charge="sent"):
    """A delivery charged (by default) for the bits the codec sends: the budget charge and
    the latency are tested in test_delivery_latency.py."""
    timing = dl.Timing.from_names(age=age, late=late, adjuster=adjuster, frame_bits=frame_bits,
                                  frame_interval_s=frame_interval_s, age_charge=charge)
    c = jnp.asarray(c)
    transmits = c > 0 if transmits is None else jnp.asarray(transmits)
    return dl.deliver(c, transmits, compresses=True, timing=timing, codec=codec, distance_m=distance_m,
                      link_table=table)


def raw(c, **kw):
    """Uncompressed delivery (t = V / C), which lets a test set t directly."""
    timing = dl.Timing.from_names(**kw).uncompressed()
    c = jnp.asarray(c)
    return dl.deliver(c, c > 0, compresses=True, timing=timing)


def opencood_frames(delay_ms):
    """OpenCOOD's frame count of a delay (``int(ms) // 100`` at 10 Hz)."""
    return np.floor(delay_ms).astype(int) // 100


capacities = hnp.arrays(np.float64, (G, K), elements=st.one_of(
    st.just(0.0), st.floats(1e5, 5e9, allow_nan=False, allow_infinity=False)))


# --- age readings --------------------------------------------------------------------------


def test_frames_age_zero_within_the_interval(x64):
    t = np.array([[1e-3, 0.05, 0.0999, 0.1]])  # s, all within T
    d = raw(V / t)
    np.testing.assert_allclose(d.transmit_time_s, t, rtol=1e-12)
    assert not np.asarray(d.late).any()
    np.testing.assert_array_equal(d.age_s, 0.0)


def test_frames_age_whole_frames_beyond(x64):
    t_ms = np.array([[100.5, 150.0, 199.9, 250.0, 999.0, 1234.5]])
    d = raw(V / (t_ms * 1e-3))
    want = np.ceil(t_ms / 100.0) - 1
    np.testing.assert_allclose(np.asarray(d.age_s) / T, want, atol=1e-9)
    # OpenCOOD's delay // 100 agrees away from the exact multiples of T
    np.testing.assert_allclose(np.asarray(d.age_s) / T, opencood_frames(t_ms), atol=1e-9)
    assert np.asarray(d.late).all()


@pytest.mark.parametrize("k", [1, 2, 4, 8, 16])
def test_frames_exact_multiples_of_the_interval(x64, k):
    # binary-exact numbers, so t is exactly k T: on time for k = 1, k - 1 frames old beyond
    v_bits, t_s = 2.0**20, 0.125
    d = raw(jnp.full((1, 1), v_bits / (k * t_s)), frame_bits=v_bits, frame_interval_s=t_s)
    assert float(d.transmit_time_s[0, 0]) == k * t_s
    assert float(d.age_s[0, 0]) == (k - 1) * t_s
    assert bool(d.late[0, 0]) == (k > 1)
    assert opencood_frames(k * t_s * 800.0) == k  # OpenCOOD (10 Hz, scaled) counts k here


@settings(max_examples=60, deadline=None)
@given(capacities)
def test_continuous_age_is_the_transmit_time(c):
    with jax.enable_x64(True):
        d = raw(c, age="continuous")
        on = c > 0
        t = np.where(on, V / np.where(on, c, 1.0), 0.0)
        np.testing.assert_allclose(d.transmit_time_s, t, rtol=1e-12)
        np.testing.assert_allclose(d.age_s, t, rtol=1e-12)
        np.testing.assert_array_equal(d.late, on & (t > T))


@settings(max_examples=60, deadline=None)
@given(capacities)
def test_frames_property_against_closed_form(c):
    with jax.enable_x64(True):
        d = raw(c)
        on = c > 0
        r = np.where(on, V / np.where(on, c, 1.0), 0.0) / T
        want = np.where(on, np.maximum(np.ceil(r) - 1, 0), 0.0) * T
        np.testing.assert_allclose(d.age_s, want, atol=1e-12)
        assert np.all(np.asarray(d.age_s) <= np.asarray(d.transmit_time_s) + 1e-15)
        assert np.all(np.asarray(d.transmit_time_s) - np.asarray(d.age_s) <= T * (1 + 1e-12))


# --- late readings -------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(capacities, st.sampled_from(["frames", "continuous"]))
def test_drop_removes_exactly_the_late_frames(c, age):
    with jax.enable_x64(True):
        stale, drop = raw(c, age=age, late="stale"), raw(c, age=age, late="drop")
        np.testing.assert_array_equal(stale.fused, c > 0)
        np.testing.assert_array_equal(stale.late, drop.late)
        np.testing.assert_array_equal(drop.fused, np.asarray(stale.fused) & ~np.asarray(stale.late))
        # what is fused under drop is fused at the same age, and it is fresh under frames
        f = np.asarray(drop.fused)
        np.testing.assert_array_equal(np.asarray(drop.age_s)[f], np.asarray(stale.age_s)[f])
        if age == "frames":
            np.testing.assert_array_equal(np.asarray(drop.age_s)[f], 0.0)
        np.testing.assert_array_equal(np.asarray(drop.age_s)[~f], 0.0)


# --- the fill adjuster and the codec -------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(capacities, st.sampled_from(["identity", "standin"]))
def test_fill_is_eq2_and_never_late(c, codec_name):
    codec = None if codec_name == "identity" else CODEC
    with jax.enable_x64(True):
        d = run(c, codec=codec)
        on = c > 0
        np.testing.assert_allclose(d.alpha, np.where(on, np.minimum(1.0, c * T / V), 0.0),
                                   rtol=1e-12)
        assert not np.asarray(d.late).any()  # the budget's bits fit the interval
        np.testing.assert_array_equal(d.age_s, 0.0)
        np.testing.assert_array_equal(d.fused, on)


def test_fill_with_the_identity_codec_lands_exactly_on_the_interval():
    # float32, the sweep's dtype: t / T is exactly 1 where the budget is below 1
    c = jnp.asarray(np.geomspace(1e5, V / T * 0.999, 64, dtype=np.float32).reshape(8, 8))
    for age in ("frames", "continuous"):
        d = run(c, age=age)
        assert not np.asarray(d.late).any()
        np.testing.assert_allclose(d.transmit_time_s, T, rtol=1e-6)
    assert np.all(np.asarray(run(c).age_s) == 0.0)


@settings(max_examples=60, deadline=None)
@given(capacities, st.sampled_from(["fill", "uncompressed"]))
def test_bits_charged_are_alpha_used_v_and_within_the_budget(c, adjuster):
    with jax.enable_x64(True):
        timing = dl.Timing(frame_bits=V, frame_interval_s=T, charge=dl.SENT)
        if adjuster == "uncompressed":
            timing = timing.uncompressed()
        d = dl.deliver(jnp.asarray(c), jnp.asarray(c > 0), compresses=True, timing=timing, codec=CODEC)
        alpha = np.asarray(d.alpha)
        bits = np.asarray(d.bits_sent)
        np.testing.assert_allclose(bits, standin_alpha_used(alpha) * V, rtol=1e-12, atol=1e-6)
        assert np.all(bits <= alpha * V * (1 + 1e-12))
        on = c > 0
        t = np.where(on, bits / np.where(on, c, 1.0), 0.0)
        np.testing.assert_allclose(d.transmit_time_s, t, rtol=1e-12)


def test_uncompressed_sends_the_raw_frame(x64):
    c = np.array([[1e8, 5e8, 0.0]])
    d = dl.deliver(jnp.asarray(c), jnp.asarray(c > 0), compresses=True, timing=dl.Timing().uncompressed(),
                   codec=CODEC)
    np.testing.assert_array_equal(d.alpha, [[1.0, 1.0, 0.0]])
    np.testing.assert_allclose(d.bits_sent, [[V, V, 0.0]])
    np.testing.assert_allclose(d.transmit_time_s, [[V / 1e8, V / 5e8, 0.0]], rtol=1e-12)


def test_links_that_do_not_transmit_deliver_nothing(x64):
    c = np.array([[1e8, 1e8, 0.0]])
    d = run(c, transmits=np.array([[True, False, True]]), codec=CODEC)
    np.testing.assert_array_equal(d.fused, [[True, False, False]])
    for field in ("alpha", "bits_sent", "transmit_time_s", "age_s"):
        np.testing.assert_array_equal(np.asarray(getattr(d, field))[0, 1:], 0.0)


# --- codec and link table, against independent interpolators -----------------------------


def test_codec_matches_numpy_interp_and_stays_within_the_budget(x64):
    a = jnp.linspace(0.0, 1.0, 1001)
    got = np.asarray(CODEC.sent_fraction(a))
    np.testing.assert_allclose(got, standin_alpha_used(np.asarray(a)), rtol=1e-12)
    assert np.all(got <= np.asarray(a))


def _scipy_value():
    """The synthetic table read by SciPy, every axis clamped to its grid."""
    _, (dist, alpha, age, predict) = link_table()
    interp = RegularGridInterpolator((dist, alpha, age),
                                     predict(*np.meshgrid(dist, alpha, age, indexing="ij")))

    def value(d, a, t):
        d, a, t = np.broadcast_arrays(d, a, t)
        pts = np.stack([np.clip(d, dist[0], dist[-1]), np.clip(a, alpha[0], alpha[-1]),
                        np.clip(t, age[0], age[-1])], -1)
        return interp(pts.reshape(-1, 3)).reshape(d.shape)

    return value


def test_link_table_matches_scipy_with_clamping(x64):
    table, _ = link_table()
    rng = np.random.default_rng(3)
    q = [rng.uniform(0, 90, 500), rng.uniform(0, 1, 500), rng.uniform(0, 3000, 500)]
    got = table.value(*(jnp.asarray(x) for x in q))
    np.testing.assert_allclose(got, _scipy_value()(*q), rtol=1e-12)


def test_codec_and_link_table_reject_bad_grids():
    with pytest.raises(InputError, match="codec used"):
        dl.Codec.from_arrays([0.0, 0.5, 1.0], [0.0, 0.6, 1.0])
    with pytest.raises(InputError, match="codec alpha"):
        dl.Codec.from_arrays([0.0, 0.5], [0.0, 0.5])
    with pytest.raises(InputError, match="age_ms"):
        dl.LinkTable.from_callable(lambda d, a, t: d, distance_m=[1.0], alpha=[1.0],
                                   age_ms=[5.0, 1.0], ap_alone=0.4)


# --- the rd adjuster ----------------------------------------------------------------------


def _value(table, dist, d):
    return np.where(np.asarray(d.fused),
                    np.asarray(table.value(jnp.asarray(dist), d.alpha, d.age_s * 1e3)),
                    float(table.ap_alone))


@settings(max_examples=40, deadline=None)
@given(hnp.arrays(np.float64, (G, K), elements=st.floats(1e5, 5e9)),
       hnp.arrays(np.float64, (G, K), elements=st.floats(0.0, 90.0)),
       st.sampled_from(["frames", "continuous"]), st.sampled_from(["stale", "drop"]))
def test_rd_never_predicts_less_than_fill_and_is_the_best_candidate(c, dist, age, late):
    table, (_, alpha_grid, _, _) = link_table()
    with jax.enable_x64(True):
        kw = dict(age=age, late=late, codec=CODEC, distance_m=jnp.asarray(dist), table=table)
        fill, rd = run(c, adjuster="fill", **kw), run(c, adjuster="rd", **kw)
        v_fill, v_rd = _value(table, dist, fill), _value(table, dist, rd)
        assert np.all(v_rd >= v_fill - 1e-12)
        # brute force over the candidates, read with SciPy's interpolator (clamped axes)
        ref = _scipy_value()
        q = c * T / V
        cands = [np.minimum(q, 1.0)] + [np.full_like(q, a) for a in alpha_grid[alpha_grid > 0]]
        best = np.full_like(q, -np.inf)
        for a in cands:
            r = standin_alpha_used(a) / q
            n = np.maximum(np.ceil(r) - 1, 0) if age == "frames" else r
            val = ref(dist, a, 1e3 * T * n)
            if late == "drop":
                val = np.where(r > 1, float(table.ap_alone), val)
            best = np.maximum(best, val)
        np.testing.assert_allclose(v_rd, best, atol=1e-12)


@pytest.mark.parametrize("age,late,want_alpha,want_age_ms", [
    ("frames", "stale", 1.0, 100.0),  # the raw frame, one frame late, is worth the wait
    ("continuous", "stale", 1.0, 150.0),
    ("frames", "drop", 0.99, 0.0),  # late frames are dropped: the best on-time rung
])
def test_rd_picks_what_the_table_values(x64, age, late, want_alpha, want_age_ms):
    # a table where only the raw frame helps much: alpha = 1 is worth +0.30, 0.99 +0.05;
    # a frame interval of age costs 0.01. One raw frame per 1.5 intervals: fill keeps
    # alpha* = 2/3 (on time, +0.033).
    def predict(d, a, t):
        return 0.44 + 0.05 * a + 0.25 * (a >= 1.0) - 0.01 * t / 100.0

    table = dl.LinkTable.from_callable(predict, distance_m=[10.0, 50.0], alpha=STANDIN_ALPHA,
                                       age_ms=[0.0, 100.0, 1000.0], ap_alone=0.44)
    c = jnp.asarray([[V / (1.5 * T)]])
    kw = dict(age=age, late=late, codec=CODEC, distance_m=jnp.asarray([[20.0]]), table=table)
    fill, rd = run(c, adjuster="fill", **kw), run(c, adjuster="rd", **kw)
    assert float(fill.alpha[0, 0]) == pytest.approx(2 / 3)
    assert float(rd.alpha[0, 0]) == want_alpha
    assert float(rd.age_s[0, 0]) * 1e3 == pytest.approx(want_age_ms)
    assert bool(rd.late[0, 0]) == (want_alpha == 1.0)
    assert bool(rd.fused[0, 0])


def test_rd_needs_its_table():
    with pytest.raises(InputError, match="rd"):
        run(jnp.ones((1, 1)) * 1e8, adjuster="rd")


# --- names, jit, vmap ----------------------------------------------------------------------


@pytest.mark.parametrize("key,value", [("age", "whole"), ("late", "skip"), ("adjuster", "max"),
                                       ("age_charge", "all")])
def test_unknown_reading_names_the_key(key, value):
    with pytest.raises(InputError, match=f"{key} must be one of .* got '{value}'"):
        dl.Timing.from_names(**{key: value})


def test_readings_are_looked_up_once_by_name():
    assert dl.AGE_READINGS["frames"] is dl.FRAMES and dl.LATE_READINGS["drop"] is dl.DROP
    assert dl.ADJUSTERS["rd"].needs_link_table and not dl.FILL.needs_link_table
    assert set(dl.ADJUSTERS) == {"fill", "deadline", "rd"}  # uncompressed is a scheme's
    assert dl.AGE_CHARGES["budget"] is dl.BUDGET and set(dl.AGE_CHARGES) == {"sent", "budget"}


@pytest.mark.parametrize("adjuster", ["fill", "rd"])
def test_jit_equals_eager_and_vmap_equals_loop(x64, adjuster):
    table, _ = link_table()
    rng = np.random.default_rng(5)
    c = jnp.asarray(rng.uniform(1e7, 1e9, (G, K)))
    dist = jnp.asarray(rng.uniform(0, 80, (G, K)))
    timing = dl.Timing.from_names(age="continuous", late="drop", adjuster=adjuster,
                                  age_charge="sent")
    kw = dict(timing=timing, codec=CODEC, distance_m=dist, link_table=table)
    fast = dl.deliver(c, c > 0, compresses=True, **kw)
    with jax.disable_jit():
        slow = dl.deliver(c, c > 0, compresses=True, **kw)
    kw.pop("distance_m")
    row = lambda ci, di: dl.deliver(ci, ci > 0, compresses=True, distance_m=di, **kw)  # noqa: E731
    mapped = jax.vmap(row)(c, dist)
    loop = [row(c[g], dist[g]) for g in range(G)]
    for name in ("alpha", "bits_sent", "transmit_time_s", "age_s", "late", "fused"):
        a = np.asarray(getattr(fast, name))
        np.testing.assert_allclose(np.asarray(getattr(slow, name)), a, rtol=1e-12)
        np.testing.assert_allclose(np.asarray(getattr(mapped, name)), a, rtol=1e-12)
        np.testing.assert_allclose(np.stack([np.asarray(getattr(x, name)) for x in loop]), a,
                                   rtol=1e-12)


def test_output_dtype_follows_the_capacity():
    c = jnp.ones((2, 3), jnp.float32) * 1e8
    d = run(c, codec=CODEC)
    assert d.alpha.dtype == jnp.float32 and d.age_s.dtype == jnp.float32
