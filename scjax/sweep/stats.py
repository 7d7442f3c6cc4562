"""Statistics over geometries: paired bootstrap intervals and quantiles.

The bootstrap resamples *geometries* with replacement (Efron's nonparametric bootstrap,
percentile interval) and uses the same resamples for every column, so the schemes of one
setting, which see the same geometries, are compared on the same resampled sets.

Each resample's mean is computed from its counts: ``means = counts @ x / G`` with
``counts [B, G]`` how often each geometry was drawn, so nothing ``[B, G, S]`` is ever
formed; resamples are processed in blocks, many per matrix product, and memory stays at a
1 MiB of counts beside ``x`` however many geometries there are.

* Up to :data:`TILE_GEOMETRIES` geometries: each block draws its resamples' indices in one
  call, ``integers(0, G, size=(m, G))``, the same numbers in the same order as drawing one
  resample at a time, and counts them with one ``bincount`` (row offsets keep the rows
  apart).
* Above it, the geometries are split into tiles of :data:`TILE_GEOMETRIES` (the last one
  shorter) so that the counting stays in cache: a resample's number of draws in each tile
  is drawn first, ``multinomial(G, tile_sizes / G)``, then that many uniform draws inside
  each tile. Conditioned on the tile totals, the draws inside a tile are iid uniform over
  it, so the counts have exactly the distribution of ``G`` iid uniform draws over all
  geometries (the multinomial's aggregation property): the same bootstrap, other random
  numbers. Tiles of ``2**16`` take their draws as full-range ``uint16`` (exactly uniform,
  no rejection step).

Either way a rerun with the same seed draws the same numbers in the same order and gives
the same bytes.
"""

from __future__ import annotations

import numpy as np

__all__ = ["TILE_GEOMETRIES", "bootstrap_mean_ci", "quantile_over_geometries"]

_BOOTSTRAP_STREAM = 0xB007  # separates the bootstrap's random stream from the JAX draws

#: Geometries per counting tile (``2**16``: ``uint16`` draws; a tile's counts, 512 KiB,
#: stay in cache).
TILE_GEOMETRIES = 1 << 16
#: Cells of one block of counts (``[m, G]`` or ``[m, tile]``): 2**17 float64, 1 MiB, so
#: the counting stays in cache (measured at 2k-1M geometries: 2**15 to 2**17 best below
#: 100k, 2**17 and above at 1M).
_BLOCK_CELLS = 1 << 17


def _block_resamples(n: int, n_resamples: int, tile: int) -> int:
    """Resamples per block: as many as fit :data:`_BLOCK_CELLS` counts."""
    return max(1, min(n_resamples, _BLOCK_CELLS // min(n, tile)))


def _resample_draws(n: int, n_resamples: int, rng, tile: int = TILE_GEOMETRIES):
    """The bootstrap's random draws, in the order they are taken.

    Yields ``(b0, m, start, size, draws)``: resamples ``b0 .. b0 + m - 1`` drew, among the
    geometries ``start .. start + size - 1``, the offsets ``draws`` (an ``[m, size]``
    array when one tile covers all ``n`` geometries, else a list of ``m`` 1-D arrays, one
    per resample, of the multinomial length; offsets relative to ``start``).
    """
    k = _block_resamples(n, n_resamples, tile)
    if n <= tile:
        for b0 in range(0, n_resamples, k):
            m = min(k, n_resamples - b0)
            yield b0, m, 0, n, rng.integers(0, n, size=(m, n))
        return
    starts = np.arange(0, n, tile)
    sizes = np.minimum(tile, n - starts)
    p = sizes / n
    for b0 in range(0, n_resamples, k):
        m = min(k, n_resamples - b0)
        totals = rng.multinomial(n, p, size=m)  # [m, n_tiles] draws landing in each tile
        for t, (start, size) in enumerate(zip(starts.tolist(), sizes.tolist(), strict=True)):
            if size == 1 << 16:
                draws = [rng.integers(0, 1 << 16, size=c, dtype=np.uint16)
                         for c in totals[:, t].tolist()]
            else:
                draws = [rng.integers(0, size, size=c) for c in totals[:, t].tolist()]
            yield b0, m, start, size, draws


def _resample_means(x, n_resamples: int, seed: int, tile: int = TILE_GEOMETRIES):
    """``[B, S]`` means of ``x [G, S]`` (float64) over the bootstrap resamples."""
    n, s = x.shape
    rng = np.random.default_rng(np.random.SeedSequence([seed, _BOOTSTRAP_STREAM]))
    sums = np.zeros((n_resamples, s))
    counts = np.empty(_block_resamples(n, n_resamples, tile) * min(n, tile))
    for b0, m, start, size, draws in _resample_draws(n, n_resamples, rng, tile):
        c = counts[: m * size].reshape(m, size)
        if isinstance(draws, np.ndarray):  # one tile: [m, n] in one bincount
            if m > 1:
                draws += (np.arange(m, dtype=draws.dtype) * n)[:, None]
            c[...] = np.bincount(draws.ravel(), minlength=m * n).reshape(m, n)
        else:
            for r, d in enumerate(draws):
                c[r] = np.bincount(d, minlength=size)
        sums[b0 : b0 + m] += c @ x[start : start + size]
    return sums / n


def bootstrap_mean_ci(samples, *, bootstrap_resamples: int, ci_level: float, seed: int):
    """Percentile bootstrap interval of the mean of every column.

    Args:
        samples: ``[G, S]`` values (G geometries, S paired columns), finite.
        bootstrap_resamples: bootstrap resamples B.
        ci_level: confidence level in (0, 1), e.g. 0.95.
        seed: seeds the resampling (a rerun gives the same interval).

    Returns:
        ``(low, high)``, each ``[S]``.
    """
    x = np.asarray(samples, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    means = _resample_means(np.ascontiguousarray(x), bootstrap_resamples, seed)
    tail = (1.0 - ci_level) / 2.0
    return np.quantile(means, tail, axis=0), np.quantile(means, 1.0 - tail, axis=0)


def quantile_over_geometries(values, q: float) -> float:
    """The ``q``-quantile as an order statistic: the least value ``w`` such that at least a
    fraction ``q`` of the geometries need no more than ``w`` (NumPy's ``inverted_cdf``; no
    interpolation, so ``inf`` entries are handled exactly)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    return float(np.quantile(v, q, method="inverted_cdf"))
