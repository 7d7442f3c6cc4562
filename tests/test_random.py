"""scjax._random: jax.random's Threefry draws for arrays of keys, checked bit for bit against
jax.random's own calls, key by key."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scjax import _random
from scjax.errors import InputError


def _keys(seed, n):
    """``n`` raw Threefry keys ``[n, 2]`` and their words."""
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    return keys, keys[:, 0], keys[:, 1]


@given(st.integers(0, 2**32 - 1), st.integers(1, 6))
@settings(max_examples=10, deadline=None)
def test_split_equals_jax_split_for_every_key(seed, n):
    keys, k1, k2 = _keys(seed, 5)
    w1, w2 = jax.jit(_random.split, static_argnums=2)(k1, k2, n)
    for i, key in enumerate(keys):
        want = np.asarray(jax.random.split(key, n))
        np.testing.assert_array_equal(np.stack([w1[i], w2[i]], -1), want)
        # fold_in(key, j) is split(key, n)[j] under the partitionable Threefry
        np.testing.assert_array_equal(jax.random.fold_in(key, n - 1), want[n - 1])


@pytest.mark.parametrize("shape", [(1,), (7,), (3, 4)])
def test_bits_and_uniform_equal_jax_for_every_key(shape):
    keys, k1, k2 = _keys(1, 6)
    n = int(np.prod(shape))
    words = _random.bits(k1, k2, n)
    assert words.shape == (6, n) and words.dtype == jnp.uint32
    for i, key in enumerate(keys):
        np.testing.assert_array_equal(words[i].reshape(shape), jax.random.bits(key, shape))
        got = np.asarray(_random.uniform_from_bits(words[i]).reshape(shape))
        want = np.asarray(jax.random.uniform(key, shape))
        assert got.dtype == want.dtype == np.float32 and got.tobytes() == want.tobytes()


def test_64_bit_words_and_uniforms_equal_jax_under_x64(x64):
    keys, k1, k2 = _keys(2, 4)
    words = _random.bits(k1, k2, 10, 64)
    assert _random.width_of(jnp.result_type(float)) == 64
    for i, key in enumerate(keys):
        np.testing.assert_array_equal(words[i], jax.random.bits(key, (10,), jnp.uint64))
        got = np.asarray(_random.uniform_from_bits(words[i]))
        want = np.asarray(jax.random.uniform(key, (10,)))
        assert got.dtype == want.dtype == np.float64 and got.tobytes() == want.tobytes()


@pytest.mark.parametrize("shape", [(5,), (4, 2)])
def test_normals_equal_jax_normal_for_every_key(shape):
    keys, k1, k2 = _keys(3, 5)
    n = int(np.prod(shape))
    z = _random.normal_from_bits(_random.bits(k1, k2, n))
    for i, key in enumerate(keys):
        want = np.asarray(jax.random.normal(key, shape))
        got = np.asarray(z[i]).reshape(shape)
        assert got.dtype == want.dtype == np.float32 and got.tobytes() == want.tobytes()


def test_normals_equal_jax_normal_under_x64(x64):
    keys, k1, k2 = _keys(4, 3)
    z = _random.normal_from_bits(_random.bits(k1, k2, 6, _random.width_of(jnp.float64)))
    for i, key in enumerate(keys):
        want = np.asarray(jax.random.normal(key, (6,), jnp.float64))
        assert np.asarray(z[i]).tobytes() == want.tobytes()


def test_normals_are_finite_at_the_extreme_words():
    # the smallest word maps to the float just above -1, which erfinv keeps finite
    z = _random.normal_from_bits(jnp.array([0, 0xFFFFFFFF], jnp.uint32))
    assert np.isfinite(np.asarray(z)).all() and z[0] < -5 and z[1] > 5


def _randint_words(keys, width):
    """What ``randint`` draws for each key: the words of ``split(key)``'s two keys."""
    k1, k2 = keys[:, 0], keys[:, 1]
    e1, e2 = _random.split(k1, k2, 2)
    words = _random.bits(e1, e2, 3, width)          # [n, 2, 3]: a draw of shape (3,)
    return words[:, 0], words[:, 1]


@pytest.mark.parametrize("span", [1, 2, 6, 7, 1000, 65535])
def test_randint_equals_jax_randint(span):
    keys, _, _ = _keys(span, 40)
    hi, lo = _randint_words(keys, 32)
    got = _random.randint_from_bits(hi, lo, span)
    assert got.dtype == jnp.int32
    want = jax.vmap(lambda k: jax.random.randint(k, (3,), 0, span))(keys)
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("span", [6, 7, 65535])
def test_randint_equals_jax_randint_under_x64(x64, span):
    keys, _, _ = _keys(span + 1, 40)
    hi, lo = _randint_words(keys, 64)
    got = _random.randint_from_bits(hi, lo, span)
    assert got.dtype == jnp.int64
    want = jax.vmap(lambda k: jax.random.randint(k, (3,), 0, span))(keys)
    np.testing.assert_array_equal(got, want)


def test_keys_of_any_batch_shape_and_jit_equals_eager():
    keys = jax.random.split(jax.random.PRNGKey(4), (2, 3))
    k1, k2 = _random.key_words(keys, batched=True)
    assert k1.shape == (2, 3)
    eager = _random.bits(k1, k2, 5)
    jitted = jax.jit(_random.bits, static_argnums=2)(k1, k2, 5)
    np.testing.assert_array_equal(eager, jitted)
    np.testing.assert_array_equal(eager[1, 2], jax.random.bits(keys[1, 2], (5,)))
    # a typed key reads as its data
    t1, t2 = _random.key_words(jax.random.wrap_key_data(keys), batched=True)
    np.testing.assert_array_equal(t1, k1)
    np.testing.assert_array_equal(t2, k2)


def test_the_words_do_not_depend_on_the_partitionable_flag():
    keys, k1, k2 = _keys(9, 3)
    want = np.asarray(_random.bits(k1, k2, 8))
    with jax.threefry_partitionable(False):
        np.testing.assert_array_equal(_random.bits(k1, k2, 8), want)


def test_bad_keys_and_arguments():
    with pytest.raises(InputError, match="rbg"):
        _random.key_words(jax.random.key(0, impl="rbg"))
    with pytest.raises(InputError, match=r"shape \(3, 4\) and dtype uint32"):
        _random.key_words(jnp.zeros((3, 4), jnp.uint32))
    with pytest.raises(InputError, match=r"one key is needed, got a batch of shape \(3,\)"):
        _random.key_words(jax.random.split(jax.random.PRNGKey(0), 3))
    with pytest.raises(InputError, match="dtype int32"):
        _random.key_words(jnp.zeros(2, jnp.int32))
    k1, k2 = _random.key_words(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="width must be 32 or 64, got 16"):
        _random.bits(k1, k2, 3, 16)
    with pytest.raises(ValueError, match="dtype must be float32 or float64, got float16"):
        _random.width_of(jnp.float16)
    with pytest.raises(ValueError, match=r"n must be in \[0, 2\*\*32\)"):
        _random.split(k1, k2, 1 << 32)
    with pytest.raises(ValueError, match="span must be in"):
        _random.randint_from_bits(jnp.uint32(1), jnp.uint32(2), 0)


@pytest.mark.parametrize(("n_rows", "n_words"), [(1, 1), (5, 7), (33, 218)])
def test_row_words_are_jax_64_bit_bits_in_halves(n_rows, n_words):
    key = jax.random.key(17)
    got = np.asarray(jax.jit(lambda k: _random.row_words(*_random.key_words(k), n_rows,
                                                         n_words))(key))
    n_blocks = (n_words + 1) // 2
    with jax.enable_x64(True):
        ref = np.asarray(jax.random.bits(key, (n_rows, n_blocks), jnp.uint64))
    halves = np.stack([ref >> np.uint64(32), ref & np.uint64(0xFFFFFFFF)], axis=-1)
    assert got.dtype == np.uint32 and got.shape == (n_rows, n_words)
    np.testing.assert_array_equal(got, halves.reshape(n_rows, -1)[:, :n_words])


def test_row_words_64_bit_are_jax_bits_under_x64(x64):
    key = jax.random.key(18)
    got = _random.row_words(*_random.key_words(key), 9, 13, 64)
    np.testing.assert_array_equal(np.asarray(got),
                                  np.asarray(jax.random.bits(key, (9, 13), jnp.uint64)))
