"""The public API's boundary: dtype (integer, complex, strings, booleans, None, PRNG keys),
magnitudes JAX's float type cannot hold, overflow, and how values print in messages.

Every refusal is one :class:`InputError` line naming the argument; nothing reaches a
kernel that would raise a raw JAX error or return ``inf`` silently.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from scjax import _validate as v
from scjax import allocation, channel, coverage
from scjax.errors import InputError

KEY = jax.random.PRNGKey(0)
EGO = np.zeros((2, 2))
CAV = np.array([[[10.0, 0.0], [40.0, 5.0]], [[30.0, 0.0], [60.0, -5.0]]])
ALLOC = dict(bandwidth_hz=2e8, frame_bits=46.08e6, frame_interval_s=0.1)
GAINS = np.array([[1e-9, 3e-10, 5e-11], [2e-9, 1e-10, 7e-11]])


def _capacity(**kw):
    args = dict(gain_linear=1e-9, tx_power_mw=8.0, bandwidth_hz=2e8, n_subchannels=3) | kw
    return channel.subchannel_capacity_bps(**args)


def _one_line(exc_info, *needles):
    msg = str(exc_info.value)
    assert "\n" not in msg and "np.float64" not in msg and "np.int64" not in msg, msg
    assert " in nan" not in msg, msg
    for needle in needles:
        assert needle in msg, (needle, msg)
    return msg


# --- the helpers ----------------------------------------------------------------------


@pytest.mark.parametrize(("value", "needle"), [
    (None, "got None"),
    ("8", "got the string '8'"),
    (b"8", "got the string b'8'"),
    (True, "got the boolean true"),
    (np.bool_(False), "got the boolean false"),
    (np.array([True, False]), "boolean array of shape (2,)"),
    (np.array(["a", "b"]), "array of strings of shape (2,)"),
    (1 + 2j, "must be real, got a complex number"),
    (np.array([1.0 + 0j, 2.0]), "must be real, got a complex array of shape (2,)"),
    (jnp.array([1.0, 2.0]) * 1j, "must be real, got a complex array"),
    (np.array([1.0, "x"], dtype=object), "got the string 'x'"),
    (np.array([1.0, 2j], dtype=object), "complex number 2j"),
    ([[1.0], [2.0, 3.0]], "must be a number or an array of numbers"),
    (KEY if not hasattr(jax.random, "key") else jax.random.key(0), "must be a number"),
    (np.array(["2026-01-01"], dtype="datetime64[D]"), "dates or durations"),
])
def test_non_numeric_input_is_refused_naming_the_argument(value, needle):
    with pytest.raises(InputError) as exc:
        v.check_finite("gain_linear", value)
    _one_line(exc, "gain_linear", needle)


def test_integers_are_read_as_floats():
    arr = v.as_float_array("x", np.arange(3))
    assert arr.dtype == np.float64 and arr.tolist() == [0.0, 1.0, 2.0]
    assert v.float_array("x", np.arange(3)).dtype == np.float32  # JAX's float without x64
    assert v.float_array("x", np.ones(2, np.float64)).dtype == np.float64  # kept
    v.check_positive("x", 3)
    v.check_positive("x", np.int64(3))


def test_integers_become_float64_under_x64(x64):
    assert v.float_array("x", np.arange(3)).dtype == np.float64


@pytest.mark.parametrize(("value", "needle"), [
    (np.float64("nan"), "must be finite, got nan"),
    (float("inf"), "must be finite, got inf"),
    (np.array([1.0, np.nan]), "must be finite, got nan at index 1 of an array of shape (2,)"),
    (np.array([[1.0, 2.0], [3.0, -np.inf]]), "got -inf at index (1, 1) of an array of shape (2, 2)"),
])
def test_messages_print_plain_numbers(value, needle):
    with pytest.raises(InputError) as exc:
        v.check_finite("gain_linear", value)
    _one_line(exc, "gain_linear", needle)


def test_plain_numbers():
    assert [v.plain(x) for x in (np.float64("nan"), 8, np.float32(8.0), np.int64(3), 1e300,
                                 True, np.bool_(False), 2j)] == [
        "nan", "8", "8.0", "3", "1e+300", "true", "false", "2j"]
    assert v.plain(8.0) == "8.0" and len(v.plain("x" * 1000)) < 80


def test_integer_checks_print_plain_numbers():
    with pytest.raises(InputError) as exc:
        v.check_int_range("n_subchannels", np.int64(99), 1, 64)
    assert str(exc.value) == "n_subchannels must be in [1, 64], got 99"
    with pytest.raises(InputError) as exc:
        v.check_int_range("n_subchannels", np.float64(3.0), 1, 64)
    assert str(exc.value) == "n_subchannels must be an integer in [1, 64], got 3.0"
    with pytest.raises(InputError) as exc:
        v.check_less("d_single_m", np.float64(80.0), "d_max_m", np.float64(70.0))
    assert str(exc.value) == "d_single_m must be < d_max_m, got d_single_m=80.0, d_max_m=70.0"


def test_magnitudes_outside_float32_are_refused():
    with pytest.raises(InputError) as exc:
        v.check_nonnegative("gain_linear", 1e300)
    _one_line(exc, "gain_linear", "at most 3.403e+38", "float32", "got 1e+300")
    with pytest.raises(InputError) as exc:
        v.check_positive("frame_bits", 1e-300)
    _one_line(exc, "frame_bits", ">= 1.175e-38", "got 1e-300")
    v.check_nonnegative("gain_linear", 1e-300)  # a gain that rounds to 0 is no gain: fine


def test_float64_magnitudes_pass_under_x64(x64):
    v.check_nonnegative("gain_linear", 1e300)
    v.check_positive("frame_bits", 1e-300)


def test_prng_keys():
    v.check_key("key", jax.random.PRNGKey(1))
    v.check_key("key", jax.random.split(jax.random.PRNGKey(1), 3))
    v.check_key("key", jax.random.key(1))
    for bad, needle in (("abc", "'abc'"), (3, "got 3"), (np.zeros(2), "array"),
                        (None, "None")):
        with pytest.raises(InputError) as exc:
            v.check_key("key", bad)
        _one_line(exc, "key must be a PRNG key", needle)


def test_finite_output_check():
    v.check_finite_output("capacity", jnp.ones(3), inputs="gains and powers")
    with pytest.raises(InputError) as exc:
        v.check_finite_output("spectral SNR", jnp.array([1.0, jnp.inf]),
                              inputs="gain_linear, tx_power_mw")
    _one_line(exc, "spectral SNR overflows", "got inf at index 1", "gain_linear, tx_power_mw",
              "float32")


def test_checks_stay_out_of_jit():
    f = jax.jit(lambda g: _capacity(gain_linear=g))
    assert np.isclose(float(f(1e-9)), float(_capacity()))
    assert np.isfinite(np.asarray(jax.vmap(lambda g: _capacity(gain_linear=g))(jnp.ones(3) * 1e-9))).all()


# --- through the public functions -----------------------------------------------------


def test_capacity_refuses_complex_strings_and_huge_gains():
    for kw, needle in (
        ({"gain_linear": np.array([1e-9 + 1e-9j])}, "gain_linear must be real"),
        ({"tx_power_mw": "8"}, "tx_power_mw must be a number"),
        ({"tx_power_mw": np.array(["8"])}, "tx_power_mw must be a number"),
        ({"gain_linear": 1e300}, "gain_linear must be at most"),
        ({"tx_power_mw": 1e300}, "tx_power_mw must be at most"),
        ({"bandwidth_hz": True}, "bandwidth_hz must be a number"),
        ({"noise_psd_dbm_hz": None}, "noise_psd_dbm_hz must be a number"),
    ):
        with pytest.raises(InputError) as exc:
            _capacity(**kw)
        _one_line(exc, needle)


def test_capacity_reads_integer_arguments_as_floats():
    assert float(_capacity(gain_linear=np.array([1]), tx_power_mw=8, bandwidth_hz=200_000_000)[0]) \
        == pytest.approx(float(_capacity(gain_linear=1.0)), rel=1e-6)


def test_coverage_refuses_complex_positions():
    with pytest.raises(InputError) as exc:
        coverage.coverage_scores(KEY, EGO, CAV.astype(complex))
    _one_line(exc, "cav_xy must be real")
    with pytest.raises(InputError) as exc:
        coverage.coverage_scores(KEY, EGO.astype(str), CAV)
    _one_line(exc, "ego_xy must be a number")


def test_allocate_refuses_complex_gains_and_string_powers():
    with pytest.raises(InputError) as exc:
        allocation.allocate("TWF", gain_linear=GAINS + 1e-12j, tx_power_mw=8.0, **ALLOC)
    _one_line(exc, "gain_linear must be real")
    with pytest.raises(InputError) as exc:
        allocation.allocate("TWF", gain_linear=GAINS, tx_power_mw="8", **ALLOC)
    _one_line(exc, "tx_power_mw must be a number", "'8'")
    with pytest.raises(InputError) as exc:
        allocation.allocate("TWF", gain_linear=GAINS * 1e300, tx_power_mw=8.0, **ALLOC)
    _one_line(exc, "gain_linear must be at most")
    with pytest.raises(InputError) as exc:
        allocation.allocate("TWF", gain_linear=GAINS.astype(bool), tx_power_mw=8.0, **ALLOC)
    _one_line(exc, "gain_linear must be a number", "boolean")


def test_allocate_reads_integer_arguments_as_floats():
    a = allocation.allocate("TWF", gain_linear=GAINS, tx_power_mw=8, **ALLOC)
    b = allocation.allocate("TWF", gain_linear=GAINS, tx_power_mw=8.0, **ALLOC)
    np.testing.assert_array_equal(np.asarray(a.bandwidth_hz), np.asarray(b.bandwidth_hz))


# --- checks made at the kernel modules' call sites -------------------------------------


def test_coverage_reads_integer_positions_as_floats():
    got, _ = coverage.coverage_scores(KEY, EGO.astype(int), CAV.astype(int))
    want, _ = coverage.coverage_scores(KEY, EGO, CAV)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-6)


@pytest.mark.parametrize("bad", ["abc", 3, np.zeros(3)])
def test_coverage_refuses_a_non_key(bad):
    with pytest.raises(InputError) as exc:
        coverage.coverage_scores(bad, EGO, CAV)
    _one_line(exc, "key must be a PRNG key")


@pytest.mark.parametrize("kw", [
    {"gain_linear": 1e20, "tx_power_mw": 1e20},  # each within float32, the product not
    {"noise_psd_dbm_hz": -1e30},  # the noise PSD underflows to 0
])
def test_capacity_refuses_an_overflowing_snr(kw):
    with pytest.raises(InputError) as exc:
        _capacity(**kw)
    _one_line(exc, "overflows")
