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
  shorter) so that the counting stays in cache: every resample's number of draws in each
  tile is drawn first, ``multinomial(G, tile_sizes / G)`` for all resamples at once, then,
  tile by tile, each resample's uniform draws inside the tile (the tile's rows of ``x``
  stay in cache while all the resamples use them). Conditioned on the tile totals, the
  draws inside a tile are iid uniform over it, so the counts have exactly the
  distribution of ``G`` iid uniform draws over all geometries (the multinomial's
  aggregation property): the same bootstrap, other random numbers. A tile of ``2**j``
  geometries reads its draws straight from the bit generator's raw 64-bit output, four
  ``uint16`` per word shifted right by ``16 - j`` (exactly uniform, no rejection step, a
  tenth of the cost of ``integers``); the shorter last tile draws with ``integers``.

Up to one tile the counts depend on ``G``, ``B``, the seed and nothing else, and every
setting of a sweep has the same three: the counts of the last resample sets are kept
(compact integers, at most :data:`KEPT_COUNTS_BYTES`) and the next setting multiplies them
without drawing or counting again (most of a setting's bootstrap time; docs/performance.md).

Above :data:`BLOCKS_ABOVE` geometries (the ``bootstrap_blocks_above`` key) the bootstrap
resamples fixed *blocks* of geometries instead (:class:`BlockResampleMeans`): the G
geometries, in the order they are fed, are cut into :data:`BOOTSTRAP_BLOCKS` consecutive
blocks whose sizes differ by at most one, each block's column sums are taken once, and a
resample draws ``K`` blocks with replacement, its mean the resampled sums over the
resampled sizes (the ratio of a cluster bootstrap). The geometries of a setting are iid
draws, so its block sums are iid too (up to the one-geometry difference in size), and
the bootstrap over them estimates the same sampling distribution of the mean: its
variance is ``(K - 1) / K`` of the blocks' spread over ``K``, that is ``s^2 / G`` up to the
error of estimating it from K block means (about ``sqrt(1 / (2 K))`` relative to the
interval's width where the block means are near normal, 1.1% at 4,096 blocks; the
skewness of the mean carries over because a block mean's skewness is the geometries'
over ``sqrt(G / K)``). Its cost is ``B x K`` counts, whatever G is, and the counts
depend on K, B and the seed only, so every setting above the threshold shares one set
(kept as below). With ``K >= G`` a block is one geometry and the draws are those of the
full bootstrap: the same bytes.

Either way a rerun with the same seed draws the same numbers in the same order and gives
the same bytes. The products run at one BLAS thread (:func:`one_blas_thread`), so the bytes
do not depend on how many cores the machine has either.
"""

from __future__ import annotations

import collections
import contextlib
import threading

import numpy as np
import threadpoolctl

__all__ = ["BLOCKS_ABOVE", "BOOTSTRAP_BLOCKS", "KEPT_COUNTS_BYTES", "TILE_GEOMETRIES",
           "BlockResampleMeans", "ResampleMeans", "bootstrap_mean_ci", "resample_means_for",
           "one_blas_thread", "percentile_interval", "quantile_over_geometries"]

_BOOTSTRAP_STREAM = 0xB007  # separates the bootstrap's random stream from the JAX draws

#: Geometries per counting tile (``2**14``: its counts, 128 KiB, and its rows of a
#: ten-column ``x``, 1.3 MiB, stay in cache; the tile sizes compared: docs/performance.md).
TILE_GEOMETRIES = 1 << 14
#: Cells of one block of counts (``[m, G]`` or ``[m, tile]``): 2**17 float64, 1 MiB, so
#: the counting stays in cache (measured at 2k-1M geometries: 2**15 to 2**17 best below
#: 100k, 2**17 and above at 1M).
_BLOCK_CELLS = 1 << 17
#: Bytes of one-tile resample counts kept for the next setting (:func:`_one_tile_counts`):
#: 10 MB at the default 10,000 geometries x 1,000 resamples; a set larger than this is
#: counted block by block as it is used and not kept.
KEPT_COUNTS_BYTES = 64 << 20
#: Blocks of geometries the bootstrap resamples above :data:`BLOCKS_ABOVE` geometries
#: (:class:`BlockResampleMeans`): 4,096, so the spread of the mean is estimated from enough
#: block means that the interval's width is off by about ``sqrt(1 / (2 K))``, 1.1%
#: (an endpoint by 0.02 standard errors, a quarter of the Monte Carlo error of a
#: 1,000-resample percentile endpoint, about ``2.7 / sqrt(B)`` standard errors), while
#: the ``[B, K]`` counts (4 MB at 1,000 resamples) stay within one tile.
BOOTSTRAP_BLOCKS = 1 << 12
#: Geometries per setting above which the bootstrap resamples blocks (the default of the
#: ``bootstrap_blocks_above`` key): above every shipped sweep (the default sweep's 10,000,
#: the grids' 4,000), so their intervals keep their bytes, and where a block holds 24
#: geometries or more, so the block means are already close to normal and the interval
#: is the full bootstrap's within its Monte Carlo error (tests/test_stats.py); above it
#: the full bootstrap's ``G x B`` draws grow with G, the blocks' ``K x B`` do not.
BLOCKS_ABOVE = 100_000
_KEPT: collections.OrderedDict = collections.OrderedDict()  # (G, B, seed, tile) -> blocks
_KEPT_LOCK = threading.Lock()


_BLAS = {"lock": threading.Lock(), "users": 0, "limit": None, "controller": None}


@contextlib.contextmanager
def one_blas_thread():
    """NumPy's matrix products (BLAS) at one thread while inside, in every thread.

    The bootstrap's products ``[m, G] @ [G, S]`` run in the sweep's main thread beside its
    worker threads, and OpenBLAS would start threads of its own for them on the same
    cores, and the bootstrap then waits on them (docs/performance.md). One thread also fixes the
    products' rounding: OpenBLAS splits a product over its threads, and a split of another
    size changed the last bit of an interval (so the bytes followed the core count).
    Re-entrant across threads: the first to enter sets the limit, the last to leave
    restores what was there.
    """
    with _BLAS["lock"]:
        if _BLAS["users"] == 0:
            if _BLAS["controller"] is None:  # finds the loaded BLAS once
                _BLAS["controller"] = threadpoolctl.ThreadpoolController()
            _BLAS["limit"] = _BLAS["controller"].limit(limits=1, user_api="blas")
        _BLAS["users"] += 1
    try:
        yield
    finally:
        with _BLAS["lock"]:
            _BLAS["users"] -= 1
            if _BLAS["users"] == 0:
                _BLAS["limit"].restore_original_limits()
                _BLAS["limit"] = None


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
    # first every resample's number of draws landing in each tile, [B, n_tiles]; then tile
    # by tile, every resample's draws inside it (so the tile's rows of x stay in cache)
    totals = rng.multinomial(n, sizes / n, size=n_resamples)
    for t, (start, size) in enumerate(zip(starts.tolist(), sizes.tolist(), strict=True)):
        shift = 17 - size.bit_length()  # a power of two 2**j <= 2**16: raw words >> (16 - j)
        raw = size & (size - 1) == 0 and shift >= 0
        for b0 in range(0, n_resamples, k):
            counts = totals[b0 : b0 + k, t].tolist()
            if raw:
                draws = [_raw_uint16(rng, c) >> np.uint16(shift) for c in counts]
            else:
                draws = [rng.integers(0, size, size=c) for c in counts]
            yield b0, len(counts), start, size, draws


def _bootstrap_rng(seed: int):
    return np.random.default_rng(np.random.SeedSequence([seed, _BOOTSTRAP_STREAM]))


def _one_tile_counts(n: int, n_resamples: int, seed: int, tile: int):
    """Up to one tile (``n <= tile``): yields ``(b0, m, 0, n, counts)``, ``counts`` the
    ``[m, n]`` integer counts of resamples ``b0 .. b0 + m - 1`` (from the draws of
    :func:`_resample_draws`, in their order). A set of at most :data:`KEPT_COUNTS_BYTES`
    is kept, least recently used first out, and the next call with the same ``n``,
    ``n_resamples``, seed and tile yields it again without drawing."""
    key = (n, n_resamples, seed, tile)
    with _KEPT_LOCK:
        kept = _KEPT.get(key)
        if kept is not None:
            _KEPT.move_to_end(key)
    if kept is not None:
        yield from kept
        return
    keep = n * n_resamples <= KEPT_COUNTS_BYTES  # one byte per count at least
    blocks, nbytes = [], 0
    for b0, m, start, size, draws in _resample_draws(n, n_resamples, _bootstrap_rng(seed),
                                                     tile):
        if m > 1:  # one bincount for the block: row offsets keep the rows apart
            draws += (np.arange(m, dtype=draws.dtype) * size)[:, None]
        counts = np.bincount(draws.ravel(), minlength=m * size).reshape(m, size)
        if keep:
            counts = counts.astype(np.min_scalar_type(int(counts.max())))
            blocks.append((b0, m, start, size, counts))
            nbytes += counts.nbytes
        yield b0, m, start, size, counts
    if keep and nbytes <= KEPT_COUNTS_BYTES:
        with _KEPT_LOCK:
            _KEPT[key] = blocks
            total = sum(c.nbytes for entry in _KEPT.values() for *_, c in entry)
            while total > KEPT_COUNTS_BYTES:
                _, dropped = _KEPT.popitem(last=False)
                total -= sum(c.nbytes for *_, c in dropped)


def _raw_uint16(rng, n: int) -> np.ndarray:
    """``n`` iid uniform draws over 0 .. 2**16 - 1: the generator's raw 64-bit words, each
    read as four ``uint16`` (the words' bits are uniform, so each quarter is)."""
    return rng.bit_generator.random_raw(-(-n // 4)).view(np.uint16)[:n]


class ResampleMeans:
    """The bootstrap's resample means of ``x [G, S]``, fed its rows in order, a chunk at a
    time (:meth:`add`), so that it runs while the rest of ``x`` is still being computed.

    Above one tile (:data:`TILE_GEOMETRIES`) each tile is counted and multiplied as soon
    as its rows are in (the draws are taken tile by tile, :func:`_resample_draws`), and
    only the rows of the tile being filled are held; up to one tile nothing can start
    before the last row (every draw ranges over all G). Above ``bootstrap_blocks_above``
    rows it is :class:`BlockResampleMeans` (the module docstring). Either way :meth:`means`
    returns the same bytes as feeding all of ``x`` at once.

    Args:
        n: rows G in all. n_columns: S. bootstrap_resamples: B. seed: the bootstrap's seed.
        bootstrap_blocks_above: resample :data:`BOOTSTRAP_BLOCKS` blocks of rows where
            ``n`` exceeds it (default :data:`BLOCKS_ABOVE`; 0: always).
    """

    def __init__(self, n: int, n_columns: int, *, bootstrap_resamples: int, seed: int,
                 tile: int = TILE_GEOMETRIES, bootstrap_blocks_above: int = BLOCKS_ABOVE):
        self.n, self.tile = n, tile
        b = bootstrap_resamples
        self._by_block = (BlockResampleMeans(n, n_columns, bootstrap_resamples=b, seed=seed,
                                             tile=tile)
                          if n > bootstrap_blocks_above else None)
        if self._by_block is not None:
            return
        # up to one tile the counts (kept for the next setting); above it the draws
        self._draws = (_one_tile_counts(n, b, seed, tile) if n <= tile else
                       _resample_draws(n, b, _bootstrap_rng(seed), tile))
        self._next = None if n <= tile else next(self._draws, None)
        self._sums = np.zeros((b, n_columns))
        self._counts = np.empty(_block_resamples(n, b, tile) * min(n, tile))
        self._rows = np.empty((0, n_columns))  # fed, not yet used: from row self._start
        self._start = 0
        self._fed = 0

    def add(self, rows) -> None:
        """The next rows of ``x``, ``[m, S]`` (float64; used as given, not copied: leave
        them unchanged)."""
        if self._by_block is not None:
            return self._by_block.add(rows)
        rows = np.asarray(rows, np.float64)
        if self._fed + len(rows) > self.n:
            raise ValueError(f"{self._fed + len(rows)} rows fed, {self.n} expected")
        self._rows = np.concatenate([self._rows, rows]) if len(self._rows) else rows
        self._fed += len(rows)
        if self.n > self.tile:
            self._use(whole_tiles=True)

    def means(self) -> np.ndarray:
        """``[B, S]`` means over the resamples (every row fed)."""
        if self._by_block is not None:
            return self._by_block.means()
        if self._fed != self.n:
            raise ValueError(f"{self._fed} rows fed, {self.n} expected")
        if self.n <= self.tile and self._next is None:  # the counts, now that x is whole
            self._next = next(self._draws, None)
        self._use(whole_tiles=False)
        return self._sums / self.n

    def _use(self, whole_tiles: bool) -> None:
        """Count and multiply the draws whose rows are all in."""
        with one_blas_thread():
            self._use_rows(whole_tiles)

    def _use_rows(self, whole_tiles: bool) -> None:
        while self._next is not None:
            b0, m, start, size, draws = self._next
            if start != self._start:  # the next tile: the last one's rows are done with
                self._rows = self._rows[start - self._start:]
                self._start = start
            if whole_tiles and len(self._rows) < size:
                return
            c = self._counts[: m * size].reshape(m, size)
            if isinstance(draws, np.ndarray):  # one tile: the [m, n] counts themselves
                c[...] = draws
            else:
                for r, d in enumerate(draws):
                    c[r] = np.bincount(d, minlength=size)
            self._sums[b0 : b0 + m] += c @ self._rows[:size]
            self._next = next(self._draws, None)


class BlockResampleMeans:
    """The block bootstrap's resample means of ``x [G, S]`` (the module docstring), fed its
    rows in order like :class:`ResampleMeans`: each block's column sums are taken as soon
    as its rows are in, and only the rows of the block being filled are held. The bytes do
    not depend on how the rows are split into calls of :meth:`add`.

    Args:
        n: rows G in all. n_columns: S. bootstrap_resamples: B. seed: the bootstrap's seed.
        blocks: K, at most ``n`` (default :data:`BOOTSTRAP_BLOCKS`, or ``n`` where fewer).
    """

    def __init__(self, n: int, n_columns: int, *, bootstrap_resamples: int, seed: int,
                 tile: int = TILE_GEOMETRIES, blocks: int | None = None):
        k = min(n, BOOTSTRAP_BLOCKS) if blocks is None else blocks
        if not 1 <= k <= n:
            raise ValueError(f"blocks={k}: must be 1 to the {n} rows")
        self.n, self.n_resamples, self.seed = n, bootstrap_resamples, seed
        self.tile = max(tile, k)  # the counts of K blocks: one tile (kept for the next setting)
        #: ``[K + 1]`` first row of each block (and n): sizes differ by at most one
        self.bounds = np.arange(k + 1, dtype=np.int64) * n // k
        self.sizes = np.diff(self.bounds).astype(np.float64)
        self._sums = np.zeros((k, n_columns))
        self._rows = np.empty((0, n_columns))  # fed, not yet summed: from row self._start
        self._start = 0
        self._done = 0  # blocks summed

    def add(self, rows) -> None:
        """The next rows of ``x``, ``[m, S]`` (float64)."""
        rows = np.asarray(rows, np.float64)
        fed = self._start + len(self._rows) + len(rows)
        if fed > self.n:
            raise ValueError(f"{fed} rows fed, {self.n} expected")
        buf = np.concatenate([self._rows, rows]) if len(self._rows) else rows
        whole = int(np.searchsorted(self.bounds, fed, side="right")) - 1  # blocks all in
        if whole > self._done:
            end = int(self.bounds[whole]) - self._start
            # one row sum per block, each from its own rows in order: the same bytes
            # however the rows arrived
            self._sums[self._done:whole] = np.add.reduceat(
                buf[:end], self.bounds[self._done:whole] - self._start, axis=0)
            buf = buf[end:]
            self._start, self._done = int(self.bounds[whole]), whole
        self._rows = buf.copy()  # less than a block; the caller may reuse its array

    def means(self) -> np.ndarray:
        """``[B, S]`` means over the resamples: resampled block sums over resampled sizes."""
        k = len(self.sizes)
        if self._done != k:
            raise ValueError(f"{self._start + len(self._rows)} rows fed, {self.n} expected")
        sums = np.empty((self.n_resamples, self._sums.shape[1]))
        sizes = np.empty(self.n_resamples)
        counts = np.empty(_block_resamples(k, self.n_resamples, self.tile) * k)
        with one_blas_thread():
            for b0, m, _, _, c in _one_tile_counts(k, self.n_resamples, self.seed, self.tile):
                f = counts[: m * k].reshape(m, k)
                f[...] = c
                sums[b0 : b0 + m] = f @ self._sums
                sizes[b0 : b0 + m] = f @ self.sizes
        return sums / sizes[:, None]


def _resample_means(x, n_resamples: int, seed: int, tile: int = TILE_GEOMETRIES,
                    bootstrap_blocks_above: int = BLOCKS_ABOVE):
    """``[B, S]`` means of ``x [G, S]`` (float64) over the bootstrap resamples."""
    acc = ResampleMeans(x.shape[0], x.shape[1], bootstrap_resamples=n_resamples, seed=seed,
                        tile=tile, bootstrap_blocks_above=bootstrap_blocks_above)
    acc.add(x)
    return acc.means()


def percentile_interval(means, *, ci_level: float) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` ``[S]``: the percentile interval of resample means ``[B, S]``."""
    tail = (1.0 - ci_level) / 2.0
    return np.quantile(means, tail, axis=0), np.quantile(means, 1.0 - tail, axis=0)


def bootstrap_mean_ci(samples, *, bootstrap_resamples: int, ci_level: float, seed: int,
                      bootstrap_blocks_above: int = BLOCKS_ABOVE):
    """Percentile bootstrap interval of the mean of every column.

    Args:
        samples: ``[G, S]`` values (G geometries, S paired columns), finite.
        bootstrap_resamples: bootstrap resamples B.
        ci_level: confidence level in (0, 1), e.g. 0.95.
        seed: seeds the resampling (a rerun gives the same interval).
        bootstrap_blocks_above: above this many rows, resample :data:`BOOTSTRAP_BLOCKS`
            blocks of rows (:class:`BlockResampleMeans`).

    Returns:
        ``(low, high)``, each ``[S]``.
    """
    x = np.asarray(samples, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    means = _resample_means(np.ascontiguousarray(x), bootstrap_resamples, seed,
                            bootstrap_blocks_above=bootstrap_blocks_above)
    return percentile_interval(means, ci_level=ci_level)


def resample_means_for(boot, n: int, n_columns: int) -> ResampleMeans:
    """The :class:`ResampleMeans` of ``n`` rows and ``n_columns`` columns that the
    bootstrap settings ``boot`` (``Settings.view("bootstrap")``) ask for: their
    resamples, seed and block threshold."""
    return ResampleMeans(n, n_columns, bootstrap_resamples=boot.bootstrap_resamples,
                         seed=boot.seed, bootstrap_blocks_above=boot.bootstrap_blocks_above)


def quantile_over_geometries(values, q: float) -> float:
    """The ``q``-quantile as an order statistic: the least value ``w`` such that at least a
    fraction ``q`` of the geometries need no more than ``w`` (NumPy's ``inverted_cdf``; no
    interpolation, so ``inf`` entries are handled exactly)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    return float(np.quantile(v, q, method="inverted_cdf"))
