"""Bootstrap over geometries (scjax.sweep.stats): the blocked, counts-based resampling.

References: a naive bootstrap that gathers every resample's rows and averages them
(``x[idx].mean(0)``), fed the same random draws; for up to one tile of geometries the
draws of the resampling loop it replaced (one ``integers(0, G, size=G)`` call per
resample); the analytic standard error of a mean, ``sd / sqrt(G)`` (the bootstrap's
resample means have variance ``(G - 1) / G * s^2 / G`` exactly, s^2 the sample variance
with ddof=1), with tolerances from the sampling error of B resamples.
"""

import tracemalloc

import numpy as np
import pytest

from scjax.sweep import stats


def _rng(seed):
    return np.random.default_rng(np.random.SeedSequence([seed, stats._BOOTSTRAP_STREAM]))


def _naive_means(x, n_resamples, seed, tile):
    """Every resample's rows gathered and averaged, from the same draws."""
    n = x.shape[0]
    idx = [[] for _ in range(n_resamples)]
    for b0, m, start, _size, draws in stats._resample_draws(n, n_resamples, _rng(seed), tile):
        for r in range(m):
            idx[b0 + r].append(start + np.asarray(draws[r], np.int64))
    out = []
    for parts in idx:
        i = np.concatenate(parts)
        assert i.size == n and i.min() >= 0 and i.max() < n
        out.append(x[i].mean(0))
    return np.array(out)


@pytest.mark.parametrize(("n", "n_resamples", "tile"), [
    (3_000, 90, stats.TILE_GEOMETRIES),   # one tile, several blocks (43 resamples each)
    (1_000, 37, 256),                     # raw-word tiles of 256 + a short last one of 232
    (70_000, 21, stats.TILE_GEOMETRIES),  # 4 raw-word tiles + a short one of 4,464, 3 blocks
    (1_000, 9, 300),                      # tiles that are no power of two: integers()
])
def test_counts_times_x_equals_the_naive_bootstrap_on_the_same_draws(n, n_resamples, tile):
    x = np.random.default_rng(n).normal(size=(n, 3)) + np.array([0.0, 5.0, -2.0])
    fast = stats._resample_means(x, n_resamples, seed=11, tile=tile)
    np.testing.assert_allclose(fast, _naive_means(x, n_resamples, 11, tile), rtol=0, atol=1e-13)


def test_one_tile_draws_are_those_of_one_resample_at_a_time():
    # The loop this replaced: counts = bincount(integers(0, G, size=G)); counts @ x / G.
    n, n_resamples = 2_500, 120
    x = np.random.default_rng(3).uniform(size=(n, 5))
    rng = _rng(4)
    ref = np.array([np.bincount(rng.integers(0, n, size=n), minlength=n) @ x / n
                    for _ in range(n_resamples)])
    np.testing.assert_allclose(stats._resample_means(x, n_resamples, seed=4), ref,
                               rtol=0, atol=1e-14)


def test_tiled_counts_are_multinomial_uniform():
    # Counts of G iid uniform draws over G cells: every cell's count has mean 1 and
    # variance 1 - 1/G; pooled over B resamples each cell is drawn B times on average.
    n, n_resamples, tile = 1_000, 600, 256
    counts = np.zeros((n_resamples, n))
    for b0, m, start, size, draws in stats._resample_draws(n, n_resamples, _rng(9), tile):
        for r in range(m):
            counts[b0 + r, start : start + size] += np.bincount(draws[r], minlength=size)
    assert (counts.sum(1) == n).all()
    pooled = counts.sum(0)
    from scipy import stats as sps

    assert sps.chisquare(pooled).pvalue > 1e-3  # uniform over cells, across tile edges
    # per-cell variance 1 - 1/n; one cell's estimate has sd ~ sqrt(3 / B) (a count is
    # nearly Poisson(1), fourth central moment 4), the mean over n cells sqrt(3 / B / n)
    var = counts.var(0, ddof=1).mean()
    assert abs(var - (1 - 1 / n)) < 4 * np.sqrt(3 / n_resamples / n)
    # a tile's total is Binomial(n, p): variance n p (1 - p), not n p (independent tiles)
    p = 256 / n
    tile_var = counts[:, :256].sum(1).var(ddof=1)
    assert abs(tile_var / (n * p * (1 - p)) - 1) < 4 * np.sqrt(2 / n_resamples)


@pytest.mark.parametrize(("n", "n_resamples"), [(20_000, 2_000), (140_000, 600)])
def test_resample_spread_is_the_analytic_standard_error(n, n_resamples):
    x = np.random.default_rng(n).gamma(2.0, 1.0, size=(n, 2))
    means = stats._resample_means(x, n_resamples, seed=1)
    se = x.std(0, ddof=1) / np.sqrt(n) * np.sqrt((n - 1) / n)
    # the sd of B draws is off by ~ 1 / sqrt(2 B) relative (gamma(2): kurtosis small at G)
    np.testing.assert_allclose(means.std(0, ddof=1), se, rtol=4 / np.sqrt(2 * n_resamples))
    np.testing.assert_allclose(means.mean(0), x.mean(0), atol=4 * se.max() / np.sqrt(n_resamples))
    lo, hi = stats.bootstrap_mean_ci(x, bootstrap_resamples=n_resamples, ci_level=0.9, seed=1)
    np.testing.assert_allclose(hi - lo, 2 * 1.6448536 * se, rtol=0.15)


def test_reruns_are_byte_identical_and_seeds_differ():
    x = np.random.default_rng(5).uniform(size=(70_000, 2))
    a = stats.bootstrap_mean_ci(x, bootstrap_resamples=8, ci_level=0.95, seed=2)
    b = stats.bootstrap_mean_ci(x, bootstrap_resamples=8, ci_level=0.95, seed=2)
    assert np.asarray(a).tobytes() == np.asarray(b).tobytes()
    c = stats.bootstrap_mean_ci(x, bootstrap_resamples=8, ci_level=0.95, seed=3)
    assert not np.array_equal(a, c)


def test_memory_beside_the_samples_is_bounded():
    # The counts block, one tile's bincount and its draws: ~2 MiB, not [B, G] (here
    # 300k geometries x 6 resamples = 14 MiB of counts) nor a gathered [G, S] copy.
    x = np.random.default_rng(0).uniform(size=(300_000, 5))
    tracemalloc.start()
    try:
        stats._resample_means(x, 6, seed=0)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 3 * 2**20


def test_raw_uint16_draws_are_uniform_and_advance_the_stream():
    from scipy import stats as sps

    rng = _rng(21)
    a, b = stats._raw_uint16(rng, 400_001), stats._raw_uint16(rng, 7)
    assert a.dtype == np.uint16 and a.shape == (400_001,) and b.shape == (7,)
    # uniform over the 2**16 values: the high and the low byte each uniform over 256, and
    # the value itself over 1,024 bins of 64
    for part in (a >> 8, a & 0xFF, a >> 6):
        assert sps.chisquare(np.bincount(part, minlength=int(part.max()) + 1)).pvalue > 1e-4
    # the four quarters of one word are independent: neighbours uncorrelated
    f = a[:400_000].astype(float).reshape(-1, 4)
    assert abs(np.corrcoef(f[:, 0], f[:, 1])[0, 1]) < 4 / np.sqrt(len(f))
    # the next call starts on a fresh word: not the tail of the last one
    c = _rng(21)
    words = c.bit_generator.random_raw(100_001).view(np.uint16)
    assert np.array_equal(a, words[:400_001])
    assert np.array_equal(b, _rng_after(21, 100_001).bit_generator.random_raw(2).view(np.uint16)[:7])


def _rng_after(seed, words):
    rng = _rng(seed)
    rng.bit_generator.random_raw(words)
    return rng


def test_one_tile_counts_are_kept_for_the_next_setting(monkeypatch):
    # A sweep's settings share G, B and the seed: the second one multiplies the kept
    # counts (drawing nothing) and gets the bytes of drawing them afresh.
    monkeypatch.setattr(stats, "_KEPT", type(stats._KEPT)())
    n, n_resamples = 3_000, 90
    x1, x2 = (np.random.default_rng(k).normal(size=(n, 3)) for k in (1, 2))
    fresh = stats._resample_means(x2, n_resamples, seed=5)
    stats._KEPT.clear()
    first = stats._resample_means(x1, n_resamples, seed=5)
    assert list(stats._KEPT) == [(n, n_resamples, 5, stats.TILE_GEOMETRIES)]
    kept = stats._KEPT[(n, n_resamples, 5, stats.TILE_GEOMETRIES)]
    assert all(c.dtype == np.uint8 for *_, c in kept)

    def no_draws(*args, **kwargs):
        raise AssertionError("drew again")

    monkeypatch.setattr(stats, "_resample_draws", no_draws)
    assert stats._resample_means(x2, n_resamples, seed=5).tobytes() == fresh.tobytes()
    assert stats._resample_means(x1, n_resamples, seed=5).tobytes() == first.tobytes()
    with pytest.raises(AssertionError, match="drew again"):  # another seed: not kept
        stats._resample_means(x1, n_resamples, seed=6)


def test_kept_counts_stay_within_their_bytes(monkeypatch):
    monkeypatch.setattr(stats, "_KEPT", type(stats._KEPT)())
    monkeypatch.setattr(stats, "KEPT_COUNTS_BYTES", 2_000 * 30)  # one set of 2,000 x 30
    x = np.random.default_rng(0).uniform(size=(2_000, 2))
    stats._resample_means(x, 30, seed=1)
    stats._resample_means(x, 30, seed=2)  # the first set goes out
    assert list(stats._KEPT) == [(2_000, 30, 2, stats.TILE_GEOMETRIES)]
    stats._resample_means(x, 31, seed=3)  # larger than the limit: used, not kept
    assert list(stats._KEPT) == [(2_000, 30, 2, stats.TILE_GEOMETRIES)]
    stats._resample_means(x, 30, seed=2)
    assert sum(c.nbytes for entry in stats._KEPT.values() for *_, c in entry) <= 2_000 * 30


@pytest.mark.parametrize(("n", "tile", "pieces"), [
    (3_000, stats.TILE_GEOMETRIES, [1, 999, 2_000]),        # one tile: all at the end
    (1_000, 256, [100, 156, 1, 600, 143]),                  # tiles filled across pieces
    (70_000, stats.TILE_GEOMETRIES, [16_130] * 4 + [5_480]),  # a sweep's chunks
])
def test_streamed_rows_give_the_bytes_of_all_at_once(n, tile, pieces):
    x = np.random.default_rng(n).normal(size=(n, 4))
    whole = stats._resample_means(x, 21, seed=3, tile=tile)
    acc = stats.ResampleMeans(n, 4, bootstrap_resamples=21, seed=3, tile=tile)
    edges = np.cumsum([0, *pieces])
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        acc.add(x[a:b].copy())
    assert acc.means().tobytes() == whole.tobytes()
    short = stats.ResampleMeans(n, 4, bootstrap_resamples=21, seed=3, tile=tile)
    short.add(x[:-1])
    with pytest.raises(ValueError, match="expected"):
        short.means()
    with pytest.raises(ValueError, match="expected"):
        short.add(x[:2])


def test_the_products_run_at_one_blas_thread_and_give_the_same_bytes_at_any_thread_count():
    # OpenBLAS splits a product over its threads; a split of another size changes the
    # last bit, so without the limit the intervals would follow the machine's core count.
    threadpoolctl = pytest.importorskip("threadpoolctl")
    x = np.random.default_rng(8).uniform(size=(10_000, 11))
    seen = []
    for threads in (1, 2, 4):
        with threadpoolctl.threadpool_limits(limits=threads, user_api="blas"):
            seen.append(stats._resample_means(x, 300, seed=2).tobytes())
            before = threadpoolctl.threadpool_info()
            with stats.one_blas_thread():  # NumPy's BLAS (found when first used) at 1
                inside = stats._BLAS["controller"].select(user_api="blas").info()
            assert threadpoolctl.threadpool_info() == before  # the caller's limit restored
        assert inside and all(lib["num_threads"] == 1 for lib in inside)
    assert seen[0] == seen[1] == seen[2]
