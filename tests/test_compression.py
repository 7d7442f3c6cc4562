"""Eq. 2 compression ratio and frame volume (timing: tests/test_delivery.py)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scjax import compression, units
from scjax.errors import InputError


def test_frame_volume_opv2v_rig():
    assert compression.frame_bits() == 46.08e6 == units.FRAME_BITS
    assert compression.frame_bits(n_cameras=1, width_px=10, height_px=10, bits_per_pixel=8) == 800.0


def test_alpha_worked_values():
    # 252 Mbit/s over 100 ms carries 25.2 Mbit of a 46.08 Mbit frame.
    assert float(compression.compression_ratio(252e6)) == pytest.approx(25.2 / 46.08, rel=1e-6)
    assert float(compression.compression_ratio(620e6)) == 1.0
    assert float(compression.compression_ratio(0.0)) == 0.0


@settings(max_examples=60, deadline=None)
@given(c1=st.floats(0, 1e10), c2=st.floats(0, 1e10), t=st.floats(1e-3, 1.0), v=st.floats(1e3, 1e9))
def test_alpha_bounded_and_monotone(c1, c2, t, v):
    lo, hi = sorted((c1, c2))
    a_lo = float(compression.compression_ratio(lo, frame_bits=v, frame_interval_s=t))
    a_hi = float(compression.compression_ratio(hi, frame_bits=v, frame_interval_s=t))
    assert 0.0 <= a_lo <= a_hi <= 1.0


def test_jit_and_vmap():
    c = jnp.linspace(0, 1e9, 12).reshape(3, 4)
    eager = compression.alpha_star(c, units.FRAME_BITS, units.FRAME_INTERVAL_S)
    jitted = jax.jit(compression.alpha_star, static_argnums=(1, 2))(
        c, units.FRAME_BITS, units.FRAME_INTERVAL_S
    )
    np.testing.assert_array_equal(eager, jitted)
    np.testing.assert_array_equal(jax.vmap(compression.compression_ratio)(c), eager)


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda: compression.compression_ratio(-1.0), "capacity_bps"),
        (lambda: compression.compression_ratio(float("nan")), "capacity_bps"),
        (lambda: compression.compression_ratio(1e6, frame_bits=0.0), "frame_bits"),
        (lambda: compression.compression_ratio(1e6, frame_interval_s=-0.1), "frame_interval_s"),
        (lambda: compression.frame_bits(n_cameras=0), "n_cameras"),
    ],
)
def test_bad_input(call, name):
    with pytest.raises(InputError, match=name):
        call()
