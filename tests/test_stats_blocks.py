"""The block bootstrap of large settings (scjax.sweep.stats.BlockResampleMeans).

References: the full bootstrap of the same values (stats.bootstrap_mean_ci below the
threshold), its percentile endpoints' Monte Carlo error ``sqrt(p (1 - p) / B) / phi(z)``
standard errors (the sampling error of a quantile of B near-normal resample means;
Efron & Tibshirani 1993, Sec. 19.3), and the coverage of intervals around a known mean
(Binomial sampling error over the trials). Distributions: a normal, a skewed (lognormal,
sigma 1), a heavy-tailed (Student t, 3 degrees of freedom: finite variance, infinite
kurtosis), and a paired contrast of two correlated AP-like columns in [0, 1].
"""

import numpy as np
import pytest
from scipy import stats as sps

from scjax.sweep import stats

B = 1_000
CI = 0.95


def _columns(rng, n):
    """``[n, 4]``: normal, lognormal, t(3), and the paired difference of two beta columns."""
    a = rng.beta(2.0, 3.0, size=n)
    b = np.clip(a + rng.normal(0.02, 0.1, size=n), 0.0, 1.0)
    return np.column_stack([rng.normal(size=n), rng.lognormal(0.0, 1.0, size=n),
                            rng.standard_t(3, size=n), b - a])


def _endpoint_sd(se):
    """Monte Carlo sd of a percentile endpoint of B resample means with spread ``se``."""
    p = (1 - CI) / 2
    return np.sqrt(p * (1 - p) / B) / sps.norm.pdf(sps.norm.ppf(p)) * se


def test_one_geometry_per_block_is_the_full_bootstrap_byte_for_byte():
    x = np.random.default_rng(1).normal(size=(3_000, 3))
    full = stats._resample_means(x, 90, seed=11)
    blocks = stats._resample_means(x, 90, seed=11, bootstrap_blocks_above=0)  # K = G
    assert blocks.tobytes() == full.tobytes()
    acc = stats.ResampleMeans(3_000, 3, bootstrap_resamples=90, seed=11,
                              bootstrap_blocks_above=0)
    assert acc._by_block is not None and len(acc._by_block.sizes) == 3_000


def test_the_threshold_picks_the_method():
    x = np.random.default_rng(2).uniform(size=(5_000, 2))
    at = stats.ResampleMeans(5_000, 2, bootstrap_resamples=20, seed=0,
                             bootstrap_blocks_above=5_000)
    above = stats.ResampleMeans(5_000, 2, bootstrap_resamples=20, seed=0,
                                bootstrap_blocks_above=4_999)
    assert at._by_block is None and above._by_block is not None
    assert stats.BLOCKS_ABOVE > 10_000  # the default sweep's settings keep their bytes
    assert stats.ResampleMeans(10_000, 1, bootstrap_resamples=10, seed=0)._by_block is None
    lo, hi = stats.bootstrap_mean_ci(x, bootstrap_resamples=200, ci_level=CI, seed=0,
                                     bootstrap_blocks_above=0)
    assert (lo < x.mean(0)).all() and (x.mean(0) < hi).all()


def test_blocks_are_consecutive_and_even():
    acc = stats.BlockResampleMeans(10_001, 1, bootstrap_resamples=10, seed=0, blocks=7)
    assert acc.bounds[0] == 0 and acc.bounds[-1] == 10_001
    assert set(acc.sizes) <= {10_001 // 7, 10_001 // 7 + 1} and acc.sizes.sum() == 10_001
    with pytest.raises(ValueError, match="blocks"):
        stats.BlockResampleMeans(5, 1, bootstrap_resamples=10, seed=0, blocks=6)


@pytest.mark.parametrize("pieces", [[30_000], [1, 6, 997, 13_000, 15_996], [7_321] * 4 + [716]])
def test_streamed_rows_give_the_bytes_of_all_at_once(pieces):
    n = 30_000
    x = np.random.default_rng(3).normal(size=(n, 3))
    whole = stats._resample_means(x, 50, seed=4, bootstrap_blocks_above=0)
    acc = stats.ResampleMeans(n, 3, bootstrap_resamples=50, seed=4, bootstrap_blocks_above=0)
    edges = np.cumsum([0, *pieces])
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        rows = x[a:b].copy()
        acc.add(rows)
        rows[...] = np.nan  # the caller reuses its array: the held rows are a copy
    assert acc.means().tobytes() == whole.tobytes()
    short = stats.ResampleMeans(n, 3, bootstrap_resamples=50, seed=4, bootstrap_blocks_above=0)
    short.add(x[:-1])
    with pytest.raises(ValueError, match="expected"):
        short.means()
    with pytest.raises(ValueError, match="expected"):
        short.add(x[:2])


def test_block_interval_matches_the_full_bootstrap_within_its_monte_carlo_error():
    # 40,000 geometries (about 10 a block): the full bootstrap's interval once; the block
    # bootstrap's over R replicates, each with its own seed and its own assignment of the
    # geometries to blocks (a permutation: the geometries are iid), so its spread over the
    # replicates is its whole Monte Carlo error, resampling and block means together.
    n, reps = 40_000, 12
    rng = np.random.default_rng(5)
    x = _columns(rng, n)
    se = x.std(0, ddof=1) / np.sqrt(n)
    full = np.array(stats.bootstrap_mean_ci(x, bootstrap_resamples=B, ci_level=CI, seed=7))
    blocks = np.array([stats.bootstrap_mean_ci(x[rng.permutation(n)], bootstrap_resamples=B,
                                               ci_level=CI, seed=100 + r,
                                               bootstrap_blocks_above=0)
                       for r in range(reps)])  # [R, 2, S]
    sd_full = _endpoint_sd(se)
    sd_blocks = blocks.std(0, ddof=1)  # [2, S]
    # the block method's own error is that of the full bootstrap's resampling and a little
    # more (K = 4,096 block means estimate the spread): not several times it
    assert (sd_blocks < 2.0 * sd_full).all(), sd_blocks / sd_full
    # one replicate against the full interval: within 4 sd of their difference
    diff = np.abs(blocks[0] - full)
    assert (diff < 4 * np.sqrt(sd_full**2 + sd_blocks**2)).all(), diff / se
    # the replicates' mean: no bias beyond the full bootstrap's own error
    bias = np.abs(blocks.mean(0) - full)
    assert (bias < 4 * np.sqrt(sd_full**2 + sd_blocks**2 / reps)).all(), bias / se
    # the widths too (a width's Monte Carlo sd is about sqrt(2) endpoints'; 2 taken)
    widths = blocks[:, 1] - blocks[:, 0]
    gap = np.abs(widths.mean(0) - (full[1] - full[0]))
    assert (gap < 4 * np.sqrt((2 * sd_full) ** 2 + widths.var(0, ddof=1) / reps)).all(), gap / se

@pytest.mark.parametrize("dist", ["normal", "lognormal", "t3"])
def test_block_interval_covers_the_known_mean(dist):
    # 300 data sets of 20,000 geometries with a known mean; the same resample counts for
    # all of them (as a sweep's settings share them): the interval should hold the mean in
    # 95% of them, up to the Binomial sampling error of 300 trials (sd 1.3%).
    n, trials = 20_000, 300
    rng = np.random.default_rng({"normal": 1, "lognormal": 2, "t3": 3}[dist])
    draw, mean = {"normal": (lambda: rng.normal(1.0, 2.0, size=n), 1.0),
                  "lognormal": (lambda: rng.lognormal(0.0, 1.0, size=n), np.exp(0.5)),
                  "t3": (lambda: rng.standard_t(3, size=n), 0.0)}[dist]
    hits = 0
    for _ in range(trials):
        lo, hi = stats.bootstrap_mean_ci(draw(), bootstrap_resamples=B, ci_level=CI, seed=9,
                                         bootstrap_blocks_above=0)
        hits += int(lo[0] <= mean <= hi[0])
    sd = np.sqrt(CI * (1 - CI) / trials)
    assert abs(hits / trials - CI) < 4 * sd, hits / trials


def test_the_bootstrap_settings_carry_the_threshold_to_the_resampler():
    from scjax.sweep.keys import KEYS, Settings, defaults

    assert KEYS["bootstrap_blocks_above"].default == stats.BLOCKS_ABOVE
    assert KEYS["bootstrap_blocks_above"].parse("0") == 0
    for above, by_block in ((0, True), (5_000, False)):
        s = Settings.from_values(defaults() | {"bootstrap_blocks_above": above, "bootstrap": 20})
        acc = stats.resample_means_for(s.view("bootstrap"), 5_000, 2)
        assert (acc._by_block is not None) is by_block
        x = np.random.default_rng(6).uniform(size=(5_000, 2))
        acc.add(x)
        ref = stats._resample_means(x, 20, seed=s.seed, bootstrap_blocks_above=above)
        assert acc.means().tobytes() == ref.tobytes()
