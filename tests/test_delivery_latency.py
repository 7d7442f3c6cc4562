"""Tests of scjax.delivery's frame timeline: the processing latency L (and its jitter), the
airtime charge (``sent`` / ``budget``) and the ``deadline`` adjuster.

Independent references:
* A frame timeline computed by hand: with binary-exact V, T and C (powers of two) every
  airtime and delay below is exact, so the expected ages are written down, not computed.
* OpenCOOD's whole-frame delay (``time_delay_calculation``: ``delay // 100 ms``) for the
  ``frames`` age of a delay ``t + L`` away from the exact multiples of T.
* Closed forms: ``t = charged V / C``; ``alpha* = min(1, C T / V)`` (Eq. 2);
  ``alpha_deadline = min(1, C (T - L) / V)``.
* A brute-force NumPy search over ``rd``'s candidates with the latency added.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_delivery import CODEC, STANDIN_ALPHA, _scipy_value, link_table, standin_alpha_used

from scjax import delivery as dl
from scjax.errors import InputError

V = 46.08e6
T = 0.1
VB, TB = 2.0**20, 0.125  # binary-exact frame (bit) and interval (s)


def run(c, *, latency_s=0.0, jitter_s=0.0, key=None, charge="sent", adjuster="fill",
        age="frames", late="stale", codec=None, frame_bits=V, frame_interval_s=T,
        uncompressed=False, **kw):
    timing = dl.Timing.from_names(age=age, late=late, adjuster=adjuster, age_charge=charge,
                                  frame_bits=frame_bits, frame_interval_s=frame_interval_s,
                                  processing_latency_s=latency_s, latency_jitter_s=jitter_s)
    c = jnp.asarray(c)
    return dl.deliver(c, c > 0, compresses=not uncompressed, timing=timing, codec=codec,
                      key=key, **kw)


# A codec sending half its budget (binary-exact): the two charges then differ by 2x.
HALF = dl.Codec.from_arrays([0.0, 1.0], [0.0, 0.5])


# --- a frame timeline computed by hand -----------------------------------------------------

# q = C T / V raw frames per interval: 1/2 and 1/4 (alpha* = q), 2 (alpha* = 1).
# L = T/4. Airtime t = charged / q intervals.
#   q     alpha  sent   t_sent  t_budget  (t + L) sent  (t + L) budget
#   1/2   1/2    1/4    1/2 T   1 T       3/4 T          5/4 T
#   1/4   1/4    1/8    1/2 T   1 T       3/4 T          5/4 T
#   2     1      1/2    1/4 T   1/2 T     1/2 T          3/4 T
Q = np.array([[0.5, 0.25, 2.0]])
C_HAND = Q * VB / TB


@pytest.mark.parametrize("charge,ready,age_frames", [
    ("sent", [0.75, 0.75, 0.5], [0, 0, 0]),
    ("budget", [1.25, 1.25, 0.75], [1, 1, 0]),
])
def test_hand_timeline(x64, charge, ready, age_frames):
    kw = dict(latency_s=TB / 4, charge=charge, codec=HALF, frame_bits=VB, frame_interval_s=TB)
    frames, cont = run(C_HAND, **kw), run(C_HAND, age="continuous", **kw)
    airtime = np.array(ready) - 0.25
    np.testing.assert_array_equal(frames.alpha, [[0.5, 0.25, 1.0]])
    np.testing.assert_array_equal(frames.transmit_time_s, [airtime * TB])
    np.testing.assert_array_equal(frames.age_s, [np.array(age_frames) * TB])
    np.testing.assert_array_equal(frames.late, [np.array(ready) > 1])
    np.testing.assert_array_equal(cont.age_s, [np.array(ready) * TB])
    sent = np.array([0.25, 0.125, 0.5]) if charge == "sent" else np.array([0.5, 0.25, 1.0])
    np.testing.assert_array_equal(frames.bits_sent, [sent * VB])


@pytest.mark.parametrize("latency_frac,age", [(0.0, 0), (0.5, 0), (1.0, 1), (1.5, 1), (2.0, 2),
                                              (2.5, 2), (3.0, 3)])
def test_hand_timeline_whole_frames_of_latency(x64, latency_frac, age):
    # the raw frame at q = 2 (t = T/2) plus L: ready at (1/2 + L/T) T
    ready = 0.5 + latency_frac
    d = run(np.array([[2.0 * VB / TB]]), latency_s=latency_frac * TB, codec=None,
            frame_bits=VB, frame_interval_s=TB, uncompressed=True)
    assert float(d.age_s[0, 0]) == age * TB
    assert bool(d.late[0, 0]) == (ready > 1)
    # OpenCOOD's delay // 100 ms (T scaled to 100 ms) agrees away from the multiples of T,
    # where a frame ready exactly at the end of its interval still counts as on time
    if ready != int(ready):
        assert int(ready * 100) // 100 == age
    else:
        assert age == ready - 1


def test_fill_budget_and_deadline_at_30ms(x64):
    # L = 30 ms, budget charge: fill's compressed frames take T of airtime, are ready at
    # 130 ms and one frame old; deadline's are ready at exactly 100 ms and fresh
    c = np.array([[V / T * 0.5, V / T * 0.1, V / T * 3.0]])
    fill = run(c, latency_s=0.03, charge="budget", adjuster="fill", codec=CODEC)
    dead = run(c, latency_s=0.03, charge="budget", adjuster="deadline", codec=CODEC)
    np.testing.assert_array_equal(fill.late, [[True, True, False]])
    np.testing.assert_allclose(fill.age_s, [[T, T, 0.0]], rtol=1e-12)
    assert not np.asarray(dead.late).any()
    np.testing.assert_array_equal(dead.age_s, 0.0)
    np.testing.assert_allclose(dead.alpha, [[0.5 * 0.7, 0.1 * 0.7, 1.0]], rtol=1e-12)
    np.testing.assert_allclose(dead.transmit_time_s, [[0.07, 0.07, T / 3]], rtol=1e-12)


# --- the knife edges --------------------------------------------------------------------------


def _capacities(dtype, n=4096, seed=0):
    rng = np.random.default_rng(seed)
    return jnp.asarray(rng.uniform(1e5, V / T * 0.999, (n // 64, 64)).astype(dtype))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_budget_fills_the_interval_exactly_at_zero_latency(dtype):
    with jax.enable_x64(dtype == np.float64):
        c = _capacities(dtype)
        for codec in (None, CODEC):
            sent, budget = run(c, codec=codec), run(c, charge="budget", codec=codec)
            # alpha* V / C is T without a rounding ulp: on time, fresh
            assert np.all(np.asarray(budget.transmit_time_s) == np.asarray(dtype(T)))
            assert not np.asarray(budget.late).any()
            for name in ("alpha", "age_s", "fused", "late"):  # what the AP table reads
                np.testing.assert_array_equal(getattr(budget, name), getattr(sent, name))
            cont = run(c, charge="budget", age="continuous", codec=codec)
            assert not np.asarray(cont.late).any()


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("latency_ms", [1.0, 5.0, 10.0, 30.0, 70.0, 99.0])
def test_deadline_frames_are_never_an_ulp_late(dtype, latency_ms):
    with jax.enable_x64(dtype == np.float64):
        c = _capacities(dtype, seed=int(latency_ms))
        for charge in ("sent", "budget"):
            for jitter in (0.0, 1e-3 * min(latency_ms / 3, (100.0 - latency_ms) / 2)):
                key = jax.random.PRNGKey(1) if jitter else None
                d = run(c, latency_s=latency_ms * 1e-3, jitter_s=jitter, key=key,
                        charge=charge, adjuster="deadline", codec=CODEC)
                assert not np.asarray(d.late).any(), (charge, jitter)
                np.testing.assert_array_equal(d.age_s, 0.0)
                np.testing.assert_array_equal(d.fused, np.asarray(c) > 0)
                # the budget is Eq. 2 of the interval the worst latency leaves
                room = (T - latency_ms * 1e-3 - jitter) / T
                np.testing.assert_allclose(d.alpha, np.minimum(1.0, np.asarray(c, float)
                                                               * T / V * room), rtol=1e-5)


def test_zero_latency_is_the_old_timeline_bit_for_bit():
    # the defaults at L = 0, and deadline = fill there
    c = _capacities(np.float32)
    table, _ = link_table()
    dist = jnp.asarray(np.random.default_rng(2).uniform(0, 80, c.shape).astype(np.float32))
    for age in ("frames", "continuous"):
        base = dl.deliver(c, c > 0, compresses=True, timing=dl.Timing.from_names(age=age, age_charge="sent"),
                         codec=CODEC)
        zero = run(c, age=age, latency_s=0.0, adjuster="deadline", codec=CODEC)
        for f in ("alpha", "bits_sent", "transmit_time_s", "age_s", "late", "fused"):
            np.testing.assert_array_equal(getattr(zero, f), getattr(base, f))
        rd = run(c, age=age, adjuster="rd", codec=CODEC, distance_m=dist, link_table=table)
        rd0 = dl.deliver(c, c > 0, compresses=True, timing=dl.Timing.from_names(age=age, adjuster="rd",
                                                                    age_charge="sent"),
                         codec=CODEC, distance_m=dist, link_table=table)
        np.testing.assert_array_equal(rd.alpha, rd0.alpha)


def test_deadline_leaves_no_budget_when_latency_fills_the_interval(x64):
    c = np.array([[V / T * 0.5, V / T * 5.0]])
    for latency in (T, 0.25):
        d = run(c, latency_s=latency, adjuster="deadline", codec=CODEC)
        np.testing.assert_array_equal(d.alpha, 0.0)
        assert not np.asarray(d.fused).any()


# --- properties -----------------------------------------------------------------------------


@pytest.mark.parametrize("age", ["frames", "continuous"])
@pytest.mark.parametrize("charge", ["sent", "budget"])
def test_age_is_monotone_in_latency(x64, age, charge):
    c = _capacities(np.float64, n=1024, seed=4)
    prev_age = prev_late = None
    for latency_ms in (0.0, 5.0, 10.0, 30.0, 100.0, 250.0):
        d = run(c, latency_s=latency_ms * 1e-3, age=age, charge=charge, codec=CODEC)
        a, late = np.asarray(d.age_s), np.asarray(d.late)
        if prev_age is not None:
            assert np.all(a >= prev_age) and np.all(late >= prev_late)
        # the airtime does not depend on L
        np.testing.assert_array_equal(d.transmit_time_s, run(c, charge=charge,
                                                             codec=CODEC).transmit_time_s)
        prev_age, prev_late = a, late
    drop = [int(np.asarray(run(c, latency_s=x, late="drop", codec=CODEC).fused).sum())
            for x in (0.0, 0.01, 0.05, 0.2)]
    assert drop == sorted(drop, reverse=True)


def test_continuous_age_is_airtime_plus_latency(x64):
    c = _capacities(np.float64, n=512, seed=7)
    for charge in ("sent", "budget"):
        d = run(c, latency_s=0.03, age="continuous", charge=charge, codec=CODEC)
        np.testing.assert_allclose(d.age_s, np.asarray(d.transmit_time_s) + 0.03, rtol=1e-12)
        charged = (standin_alpha_used(np.asarray(d.alpha)) if charge == "sent"
                   else np.asarray(d.alpha))
        np.testing.assert_allclose(d.transmit_time_s, charged * V / np.asarray(c), rtol=1e-12)
        # OpenCOOD's frame count of the same delay, away from the multiples of T
        f = run(c, latency_s=0.03, charge=charge, codec=CODEC)
        delay_ms = 1e3 * np.asarray(d.age_s)
        away = np.abs(delay_ms / 100.0 - np.round(delay_ms / 100.0)) > 1e-9
        np.testing.assert_allclose((np.asarray(f.age_s) / T)[away],
                                   (np.floor(delay_ms).astype(int) // 100)[away], atol=1e-9)


def test_jitter_draws_between_l_and_l_plus_j_from_the_key(x64):
    c = jnp.asarray(np.full((64, 4), V / T * 0.4))
    kw = dict(latency_s=0.02, jitter_s=0.05, age="continuous", codec=CODEC)
    a = run(c, key=jax.random.PRNGKey(3), **kw)
    b = run(c, key=jax.random.PRNGKey(3), **kw)
    other = run(c, key=jax.random.PRNGKey(4), **kw)
    lat = np.asarray(a.age_s) - np.asarray(a.transmit_time_s)
    assert np.all(lat >= 0.02 - 1e-12) and np.all(lat <= 0.07 + 1e-12)
    assert lat.std() > 0.01  # U(0, 50 ms): sd 14 ms
    assert abs(lat.mean() - 0.045) < 4 * 0.05 / np.sqrt(12 * lat.size)
    np.testing.assert_array_equal(a.age_s, b.age_s)
    assert not np.array_equal(np.asarray(a.age_s), np.asarray(other.age_s))
    with pytest.raises(InputError, match="latency_jitter=50 .* needs a PRNG key"):
        run(c, **kw)


def test_rd_with_latency_is_the_brute_force_best(x64):
    table, (_, alpha_grid, _, _) = link_table()
    ref = _scipy_value()
    rng = np.random.default_rng(9)
    c = rng.uniform(1e6, 3e9, (8, 4))
    dist = rng.uniform(0, 90, (8, 4))
    for charge in ("sent", "budget"):
        for late in ("stale", "drop"):
            d = run(c, latency_s=0.03, charge=charge, late=late, adjuster="rd", codec=CODEC,
                    distance_m=jnp.asarray(dist), link_table=table)
            got = np.where(np.asarray(d.fused),
                           ref(dist, np.asarray(d.alpha), 1e3 * np.asarray(d.age_s)),
                           float(table.ap_alone))
            q = c * T / V
            best = np.full_like(q, -np.inf)
            for a in [np.minimum(q, 1.0)] + [np.full_like(q, x) for x in alpha_grid[alpha_grid > 0]]:
                charged = standin_alpha_used(a) if charge == "sent" else a
                ready = charged / q + 0.3
                val = ref(dist, a, 1e3 * T * np.where(ready > 1, np.ceil(ready) - 1, 0.0))
                if late == "drop":
                    val = np.where(ready > 1, float(table.ap_alone), val)
                best = np.maximum(best, val)
            np.testing.assert_allclose(got, best, atol=1e-12)


def test_jit_equals_eager_with_latency(x64):
    c = _capacities(np.float64, n=256, seed=11)
    timing = dl.Timing.from_names(adjuster="deadline", age_charge="budget",
                                  processing_latency_s=0.01, latency_jitter_s=0.02)
    key = jax.random.PRNGKey(0)
    fast = dl.deliver(c, c > 0, compresses=True, timing=timing, codec=CODEC, key=key)
    with jax.disable_jit():
        slow = dl.deliver(c, c > 0, compresses=True, timing=timing, codec=CODEC, key=key)
    for f in ("alpha", "bits_sent", "transmit_time_s", "age_s", "late", "fused"):
        np.testing.assert_allclose(np.asarray(getattr(slow, f)), np.asarray(getattr(fast, f)),
                                   rtol=1e-12)


@pytest.mark.parametrize("name,value", [("processing_latency_s", 1.5),
                                        ("processing_latency_s", -0.01),
                                        ("latency_jitter_s", float("nan")),
                                        ("latency_jitter_s", "5")])
def test_bad_latency_is_a_one_line_error_naming_it(name, value):
    with pytest.raises(InputError, match=f"^{name} must be a number in \\[0, 1\\] s, got") as e:
        dl.Timing(**{name: value})
    assert "\n" not in str(e.value)


def test_standin_alpha_is_what_the_codec_reads():
    assert STANDIN_ALPHA[0] == 0.0  # the hand timeline's codec grid starts at 0 too
