"""Statistics over geometries: paired bootstrap intervals and quantiles.

The bootstrap resamples *geometries* with replacement (Efron's nonparametric bootstrap,
percentile interval) and uses the same resamples for every column, so the schemes of one
setting, which see the same geometries, are compared on the same resampled sets. Each
resample's mean is computed from its counts (``bincount``), which keeps memory at one
``[G]`` vector however many geometries there are.
"""

from __future__ import annotations

import numpy as np

_BOOTSTRAP_STREAM = 0xB007  # separates the bootstrap's random stream from the JAX draws


def bootstrap_mean_ci(samples, *, n_resamples: int, level: float, seed: int):
    """Percentile bootstrap interval of the mean of every column.

    Args:
        samples: ``[G, S]`` values (G geometries, S paired columns), finite.
        n_resamples: bootstrap resamples B.
        level: confidence level in (0, 1), e.g. 0.95.
        seed: seeds the resampling (a rerun gives the same interval).

    Returns:
        ``(low, high)``, each ``[S]``.
    """
    x = np.asarray(samples, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    n = x.shape[0]
    rng = np.random.default_rng(np.random.SeedSequence([seed, _BOOTSTRAP_STREAM]))
    means = np.empty((n_resamples, x.shape[1]))
    for b in range(n_resamples):
        counts = np.bincount(rng.integers(0, n, size=n), minlength=n)
        means[b] = counts @ x / n
    tail = (1.0 - level) / 2.0
    return np.quantile(means, tail, axis=0), np.quantile(means, 1.0 - tail, axis=0)


def quantile_over_geometries(values, q: float) -> float:
    """The ``q``-quantile as an order statistic: the least value ``w`` such that at least a
    fraction ``q`` of the geometries need no more than ``w`` (NumPy's ``inverted_cdf``; no
    interpolation, so ``inf`` entries are handled exactly)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    return float(np.quantile(v, q, method="inverted_cdf"))
