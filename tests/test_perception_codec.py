"""Codec: code length vs SciPy's logistic, rate-control invariants, one network for all rates."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from scjax.perception import codec, pipeline, training


@pytest.fixture(scope="module")
def params():
    return codec.init(jax.random.PRNGKey(0))


@pytest.fixture(scope="module")
def rasters():
    data = training.make_clean_set(jax.random.PRNGKey(1), 8, chunk=8)
    return training.to_float(data["collab"][:, 0])


def test_code_length_matches_scipy_logistic(params):
    rng = np.random.default_rng(0)
    y = np.round(rng.normal(0, 3, (2, 3, 4, codec.LATENT_CHANNELS))).astype(np.float32)
    l10 = np.array([0.5, 2.0], np.float32)
    got = np.asarray(codec.code_length_bits(params, jnp.asarray(y), jnp.asarray(l10)))
    _, scale = codec.modulation(params, jnp.asarray(l10))
    s = np.asarray(scale)[:, None, None, :]
    p = stats.logistic.cdf(y + 0.5, scale=s) - stats.logistic.cdf(y - 0.5, scale=s)
    want = -np.log2(np.maximum(p, 1e-9)).sum(axis=(1, 2, 3))
    np.testing.assert_allclose(got, want, rtol=1e-4)


def test_rate_control_invariants(params, rasters):
    budgets = np.array([0.0, 0.02, 0.1, 0.3, 0.99, 1.0])
    rec, delivered, used = codec.rate_controlled(params, rasters, budgets)
    rec, delivered, used = map(np.asarray, (rec, delivered, used))
    assert rec.shape == (len(budgets),) + rasters.shape
    assert np.all(used <= budgets[:, None] + 1e-9)
    assert not delivered[0].any() and np.all(rec[0] == 0)  # nothing fits in 0 bits
    assert delivered[-1].all()
    np.testing.assert_array_equal(rec[-1], np.asarray(rasters))  # raw at alpha = 1
    assert np.all(np.diff(used[:-1], axis=0) >= -1e-9)  # more budget, never fewer bits
    # the per-frame variant agrees with the batched one
    for a in (1, 3):
        r2, d2, u2 = codec.rate_controlled_per_frame(params, rasters, np.full(8, budgets[a]))
        np.testing.assert_allclose(np.asarray(r2), rec[a], atol=1e-6)
        np.testing.assert_array_equal(np.asarray(d2), delivered[a])


def test_modulation_changes_rate(params, rasters):
    """One network, rate set by lambda alone: the same frames at two lambdas differ in bits."""
    _, b_lo = codec.compress(params, rasters, jnp.full(8, codec.LOG10_LAMBDA_RANGE[0]))
    _, b_hi = codec.compress(params, rasters, jnp.full(8, codec.LOG10_LAMBDA_RANGE[1]))
    assert not np.allclose(np.asarray(b_lo), np.asarray(b_hi))


def test_raw_format_is_8_bit():
    x = jnp.linspace(0, 1, 1000)
    q = np.asarray(pipeline.quantise8(x)) * 255
    np.testing.assert_allclose(q, np.round(q), atol=1e-3)
    assert codec.raw_bits((24, 100)) == 8 * 2 * 24 * 100


@pytest.mark.parametrize("partitionable", [True, False])
def test_init_normals_are_jax_normals_bit_for_bit(partitionable):
    """The nets' init draws every weight shape as a prefix of one longer draw: the same
    bits as drawing the shape (both Threefry modes), float32, on the host."""
    from scjax.perception import nn

    key = jax.random.PRNGKey(5)
    with jax.threefry_partitionable(partitionable):
        for shape in [(3, 3, 5, 32), (1, 1, 32, 3), (1, 32), (130, 130)]:  # 16,900 > 2**14
            got = nn.normal(key, shape)
            want = np.asarray(jax.random.normal(key, shape, jnp.float32))
            assert isinstance(got, np.ndarray) and got.dtype == np.float32
            assert got.shape == shape and got.tobytes() == want.tobytes()
