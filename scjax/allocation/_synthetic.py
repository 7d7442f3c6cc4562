"""Random link batches for the allocation tests and benchmark (not used by the sweep).

Gains follow the highway LOS path loss of 3GPP TR 37.885,
``PL = 32.4 + 20 log10(d) + 20 log10(fc)`` dB with d uniform in [5, 70] m, plus log-normal
shadowing (sigma 3 dB) and Rayleigh fading (unit-mean exponential power); no antenna
gains. The sweep draws its gains from :mod:`scjax.channel` and real geometries instead.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from scjax import units


def sample_links(key, n_geometries: int, n_links: int, *, d_min_m: float = 5.0,
                 d_max_m: float = 70.0):
    """``(gain_linear, distance_m, weights)``, each a float64 NumPy ``[G, K]`` array.

    ``weights`` are uniform in [0.05, 1] (stand-ins for normalised coverage scores).
    """
    k_d, k_sh, k_f, k_w = jax.random.split(key, 4)
    shape = (n_geometries, n_links)
    f32 = jnp.float32  # the same draws whether or not x64 is enabled
    d = np.asarray(jax.random.uniform(k_d, shape, f32, minval=d_min_m, maxval=d_max_m), float)
    shadow = units.SHADOWING_SIGMA_DB * np.asarray(jax.random.normal(k_sh, shape, f32), float)
    fade = np.asarray(jax.random.exponential(k_f, shape, f32), float)
    fade = np.maximum(fade, 1e-6)  # a float32 draw can round to 0; 1e-6 is a 60 dB fade
    pl_db = 32.4 + 20.0 * np.log10(d) + 20.0 * np.log10(units.CARRIER_GHZ)
    gain = 10.0 ** (-(pl_db + shadow) / 10.0) * fade
    weights = np.asarray(jax.random.uniform(k_w, shape, f32, minval=0.05, maxval=1.0), float)
    return gain, d, weights


def distance_keep(distance_m, weights, *, d_max_m: float = units.COM_RANGE_M,
                  threshold: float = 0.4):
    """A judger-like keep mask for tests: drop when weight < threshold AND d > d_max / 2."""
    return ~((np.asarray(weights) < threshold) & (np.asarray(distance_m) > 0.5 * d_max_m))
