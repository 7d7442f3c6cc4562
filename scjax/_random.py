"""``jax.random``'s Threefry draws for many keys at once, in fewer Threefry calls.

Each ``jax.random`` call in a kernel (a split, a uniform or normal draw, a ``randint``)
puts one Threefry-2x32 call in its program, and XLA's CPU backend compiles each as a loop
of its own: a few tenths of a second of compile time apiece. A kernel that draws several
arrays from keys split from one (the scene sampler: a split per scene, a split per array,
three uniform draws and an integer; the channel: four keys, four normal draws) pays for
every call even though the draws at one depth of the key tree could share one. The functions here compute the same words as those calls,
bit for bit, from the keys' two 32-bit words, so that the draws at one depth of a key tree
go through one Threefry call: each takes an array of keys and gives every key's words.

Under JAX's partitionable Threefry (its default, ``jax_threefry_partitionable``), every
operation on a key ``k`` encrypts 64-bit counters ``c`` with it, one block per counter,
which yields two words ``(w1, w2)``:

* ``split(k, n)[i]`` is the key ``(w1, w2)`` of counter ``i`` (so ``fold_in(k, i)`` is
  the same key);
* ``bits(k, (n,))[i]`` (32-bit) is ``w1 ^ w2`` of counter ``i``, the flat index of a draw;
* ``uniform`` and ``normal`` turn those words into floats, ``randint`` a pair of them into
  an integer.

That is what these functions reproduce, whatever ``jax_threefry_partitionable`` is set to;
the tests check them against ``jax.random`` itself. Counters here stay below ``2**32``
(their high word is 0).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend.random import threefry2x32_p

from scjax.errors import InputError

__all__ = ["bits", "key_words", "normal_from_bits", "randint_from_bits", "row_words",
           "split", "uniform_from_bits", "width_of", "words"]


def key_words(key, *, batched: bool = False):
    """The two ``uint32`` words ``(k1, k2)`` of a Threefry-2x32 key, a typed key
    (``jax.random.key``) or raw key data (``jax.random.PRNGKey``): scalars, or with
    ``batched`` arrays of the keys' batch shape ``[...]``. Any other generator's key, and
    a batch of keys where one is expected, is an :class:`InputError`."""
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        impl = str(jax.random.key_impl(key))
        if "threefry2x32" not in impl:
            raise InputError(f"key: a threefry2x32 key is needed (JAX's default "
                             f"generator), got a key of {impl}")
        key = jax.random.key_data(key)
    if key.ndim < 1 or key.shape[-1] != 2 or key.dtype != jnp.uint32:
        raise InputError(f"key: a threefry2x32 key is needed (JAX's default generator: "
                         f"uint32 [..., 2]), got shape {tuple(key.shape)} and dtype {key.dtype}")
    if not batched and key.ndim != 1:
        raise InputError(f"key: one key is needed, got a batch of shape {tuple(key.shape[:-1])}")
    return key[..., 0], key[..., 1]


def split(k1, k2, n: int):
    """``jax.random.split(key, n)`` for every key ``(k1, k2)`` ``[...]``: the new keys'
    words, two ``uint32`` arrays ``[..., n]``. They are also the Threefry blocks of
    counters ``0 .. n-1`` that every draw from the key is made of (:func:`words`).

    The keys go in as ``[..., 1]`` against counters ``[1.., n]`` (the primitive broadcasts
    dimensions of size 1), so the hash's key schedule stays the keys' size instead of being
    broadcast to every block."""
    if not 0 <= n < 1 << 32:
        raise ValueError(f"n must be in [0, 2**32), got {n}")
    k1 = jnp.asarray(k1, jnp.uint32)[..., None]
    k2 = jnp.asarray(k2, jnp.uint32)[..., None]
    shape = (1,) * (k1.ndim - 1) + (n,)
    counter = jax.lax.broadcasted_iota(jnp.uint32, shape, k1.ndim - 1)
    return threefry2x32_p.bind(k1, k2, jnp.zeros_like(counter), counter)


def words(w1, w2, width: int = 32):
    """The random words a draw takes from the blocks ``(w1, w2)`` of :func:`split`:
    ``w1 ^ w2`` for 32-bit words, ``w1 * 2**32 + w2`` for 64-bit ones (they need
    ``jax_enable_x64``)."""
    if width == 32:
        return w1 ^ w2
    if width != 64:
        raise ValueError(f"width must be 32 or 64, got {width}")
    return (w1.astype(jnp.uint64) << jnp.uint64(32)) | w2.astype(jnp.uint64)


def bits(k1, k2, n: int, width: int = 32):
    """``jax.random.bits(key, (n,), uint32 or uint64)`` for every key ``(k1, k2)``
    ``[...]``: ``[..., n]``. A draw of any shape takes these ``n = prod(shape)`` words in
    row-major order."""
    return words(*split(k1, k2, n), width)


def row_words(k1, k2, n_rows: int, n_words: int, width: int = 32):
    """``n_words`` random words for each of ``n_rows`` rows from one key ``(k1, k2)``, in
    one Threefry call: ``[n_rows, n_words]`` ``uint32`` (``width`` 32) or ``uint64`` (64).

    Row ``r`` is made of the blocks of counters ``r * B .. r * B + B - 1``, where ``B`` is
    the row's block count, and keeps both words of every block: as 64-bit words these are
    ``jax.random.bits(key, (n_rows, B), uint64)`` (``B = n_words``); as 32-bit words the
    high then the low half of each of those words (``B = ceil(n_words / 2)``, the last
    block's low half unused when ``n_words`` is odd). Row ``r`` depends on the key, ``r``
    and ``n_words`` alone, so fewer rows are a prefix of more. Counters stay below
    ``2**32``: ``n_rows * B`` larger than that is a :class:`InputError`."""
    if width not in (32, 64):
        raise ValueError(f"width must be 32 or 64, got {width}")
    if n_rows < 1 or n_words < 1:
        raise ValueError(f"n_rows and n_words must be >= 1, got {n_rows} and {n_words}")
    n_blocks = n_words if width == 64 else -(-n_words // 2)
    if n_rows * n_blocks > 1 << 32:
        raise InputError(f"n_geometries={n_rows} is more than one draw of {n_blocks} blocks "
                         f"each can count (2**32 blocks); draw them in chunks")
    counter = jax.lax.iota(jnp.uint32, n_rows * n_blocks)
    k1 = jnp.asarray(k1, jnp.uint32)[None]
    k2 = jnp.asarray(k2, jnp.uint32)[None]
    w1, w2 = threefry2x32_p.bind(k1, k2, jnp.zeros_like(counter), counter)
    if width == 64:
        return words(w1, w2, 64).reshape(n_rows, n_words)
    # both words of a block leave the fused loop as one array (two outputs would compute
    # the Threefry twice)
    return jnp.stack([w1, w2], axis=-1).reshape(n_rows, 2 * n_blocks)[:, :n_words]


def width_of(dtype) -> int:
    """The word width ``jax.random.uniform`` and ``normal`` draw for a float dtype: 32 for
    float32, 64 for float64."""
    width = jnp.finfo(dtype).bits
    if width not in (32, 64):
        raise ValueError(f"dtype must be float32 or float64, got {jnp.dtype(dtype)}")
    return width


def uniform_from_bits(words_):
    """``jax.random.uniform``'s floats in [0, 1) from its words, bit for bit: the top bits of
    each word as the mantissa of a float in [1, 2), minus 1. ``uint32`` words give float32
    (23 bits), ``uint64`` words float64 (52 bits)."""
    if words_.dtype == jnp.uint32:
        one, shift, dtype = jnp.uint32(0x3F800000), jnp.uint32(32 - 23), jnp.float32
    else:
        one, shift, dtype = jnp.uint64(0x3FF0000000000000), jnp.uint64(64 - 52), jnp.float64
    return jax.lax.bitcast_convert_type((words_ >> shift) | one, dtype) - dtype(1.0)


def normal_from_bits(words_):
    """``jax.random.normal``'s standard normals from its words, bit for bit: a uniform on
    (-1, 1) (from the float just above -1) through ``sqrt(2) erfinv``; float32 from
    ``uint32`` words, float64 from ``uint64`` ones."""
    floats = uniform_from_bits(words_)
    dtype = floats.dtype
    lo = np.nextafter(np.array(-1.0, dtype), np.array(0.0, dtype), dtype=dtype)
    hi = np.array(1.0, dtype)
    u = jax.lax.max(jnp.asarray(lo), floats * (hi - lo) + lo)
    return jax.lax.mul(np.array(np.sqrt(2), dtype), jax.lax.erf_inv(u))


def randint_from_bits(higher_bits, lower_bits, span: int):
    """``jax.random.randint(key, shape, 0, span)`` from the words it draws, bit for bit:
    ``higher_bits`` from the first key of ``split(key)``, ``lower_bits`` from the second
    (``uint32`` words give int32, ``uint64`` words int64, as ``randint``'s default dtype
    does). ``(hi * 2**nbits + lo) mod span`` in nbits-bit arithmetic, as JAX computes it
    (``1 <= span < 2**16``)."""
    if not 1 <= span < 1 << 16:
        raise ValueError(f"span must be in [1, 65536), got {span}")
    nbits = jnp.iinfo(higher_bits.dtype).bits
    udt, idt = (jnp.uint32, jnp.int32) if nbits == 32 else (jnp.uint64, jnp.int64)
    half = (1 << (nbits // 2)) % span
    multiplier = udt(half * half % span)                    # 2**nbits mod span
    span_u = udt(span)
    offset = (higher_bits % span_u) * multiplier + lower_bits % span_u
    return (offset % span_u).astype(idt)
