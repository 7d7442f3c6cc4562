"""Minimal convolution layers (pure functions over parameter dicts) and weight files.

Layouts: activations NHWC, kernels HWIO (the faster layout of XLA on CPU). Parameters are flat ``dict[str, array]`` so they
save to one ``.npz`` whose SHA-256 is the model's identity.
"""

from __future__ import annotations

import hashlib
import io
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np


def normal(key, shape: tuple[int, ...], dtype=jnp.float32) -> np.ndarray:
    """``jax.random.normal(key, shape, dtype)``, bit for bit, as a NumPy array, from one
    compiled program per power-of-two length (at least ``2**14``) instead of one per shape.

    JAX's partitionable Threefry (its default) draws element ``i`` from the key and ``i``
    alone, so the first ``prod(shape)`` normals of a longer draw are the normals of the
    shape, in C order. A model's init compiled a program per weight shape (0.3-1 s each on
    a 2-core CPU, ~13 s for the two nets' 12 weight draws); now one. With the partitionable mode
    off the shape is drawn directly.
    """
    n = math.prod(shape)
    if not jax.config.jax_threefry_partitionable:
        return np.asarray(jax.random.normal(key, shape, dtype))
    length = 1 << max(14, (n - 1).bit_length())
    return np.asarray(jax.random.normal(key, (length,), dtype))[:n].reshape(shape)


def conv_init(key, c_in: int, c_out: int, k: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """He-normal kernel [k, k, c_in, c_out] and zero bias [c_out] (float32, on the host)."""
    std = np.float32(np.sqrt(2.0 / (c_in * k * k)))
    return std * normal(key, (k, k, c_in, c_out)), np.zeros(c_out, np.float32)


def conv(x, w, b, *, stride: int = 1, dilation: int = 1):
    """'SAME' 2-D convolution of x [N, H, W, C]."""
    k = w.shape[0]
    pad = dilation * (k - 1) // 2
    y = jax.lax.conv_general_dilated(
        x, w, (stride, stride), [(pad, pad), (pad, pad)], rhs_dilation=(dilation, dilation),
        dimension_numbers=("NHWC", "HWIO", "NHWC"),
    )
    return y + b


def upsample2(x):
    """Nearest-neighbour x2 upsampling of [N, H, W, C]."""
    return jnp.repeat(jnp.repeat(x, 2, axis=1), 2, axis=2)


def dense_init(key, n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray]:
    """LeCun-normal weights [n_in, n_out] and zero bias [n_out] (float32, on the host)."""
    return normal(key, (n_in, n_out)) * np.float32(np.sqrt(1.0 / n_in)), np.zeros(n_out, np.float32)


def save_params(path: str | Path, params: dict) -> str:
    """Write params to ``path`` (.npz); return the SHA-256 of the written bytes."""
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(params[k]) for k in sorted(params)})
    data = buf.getvalue()
    Path(path).write_bytes(data)
    return hashlib.sha256(data).hexdigest()


def to_device(params: dict) -> dict:
    """A parameter dict of host arrays as JAX arrays (a copy to the device: no program)."""
    return {name: jnp.asarray(v) for name, v in params.items()}


def load_params(path: str | Path) -> dict:
    with np.load(path) as f:
        return to_device({k: f[k] for k in f.files})


def sha256_file(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
