"""Tests of scjax.sweep.links: the per-distance-bin link summary of links.csv.

Independent reference: a per-link Python loop that bins each link by hand and takes
``statistics.median`` of the timings.
"""

from __future__ import annotations

import statistics

import numpy as np
import pytest

from scjax.sweep import links


def _delivery(seed, g=30, k=4):
    r = np.random.default_rng(seed)
    present = r.random((g, k)) < 0.8
    transmits = present & (r.random((g, k)) < 0.9)
    late = transmits & (r.random((g, k)) < 0.3)
    fused = transmits & (~late | (r.random((g, k)) < 0.5))
    t = np.where(transmits, 10 ** r.uniform(-3, 4, (g, k)), 0.0)  # s, heavy tailed
    return np.where(present, r.uniform(0, 104, (g, k)), 0.0), present, dict(
        transmits=transmits, fused=fused, late=late,
        alpha=np.where(transmits, r.uniform(0, 1, (g, k)), 0.0),
        bits_sent=np.where(transmits, r.uniform(1e5, 4e7, (g, k)), 0.0),
        transmit_time_s=t, age_s=np.where(fused, np.where(late, 0.1, 0.0), 0.0))


def test_rows_match_a_per_link_loop():
    dist, present, d = _delivery(0)
    rows = links.link_rows(dist, present, d)
    assert [r["bin_low_m"] for r in rows] == [0.0, 21.0, 42.0, 63.0, 84.0]
    for row in rows:
        sel = [(g, k) for g in range(dist.shape[0]) for k in range(dist.shape[1])
               if present[g, k] and row["bin_low_m"] <= dist[g, k] < row["bin_high_m"]]
        sent = [x for x in sel if d["transmits"][x]]
        fused = [x for x in sel if d["fused"][x]]
        assert row["links"] == len(sel)
        assert row["fused_share"] == pytest.approx(len(fused) / len(sel))
        assert row["late_share"] == pytest.approx(sum(d["late"][x] for x in sent) / len(sent))
        assert row["stale_share"] == pytest.approx(
            sum(d["age_s"][x] > 0 for x in fused) / len(fused))
        assert row["mean_alpha"] == pytest.approx(np.mean([d["alpha"][x] for x in fused]))
        assert row["mean_bits_sent_mbit"] == pytest.approx(
            np.mean([d["bits_sent"][x] for x in sent]) / 1e6)
        assert row["median_transmit_ms"] == pytest.approx(
            statistics.median(1e3 * d["transmit_time_s"][x] for x in sent), rel=1e-6)
        assert row["median_age_ms"] == pytest.approx(
            statistics.median(1e3 * d["age_s"][x] for x in fused), rel=1e-6)


def test_a_stream_of_chunks_is_their_concatenation():
    dist, present, d = _delivery(1, g=60)
    acc = links.LinkBins()
    for lo in (0, 25, 40):
        hi = {0: 25, 25: 40, 40: 60}[lo]
        acc.add(dist[lo:hi], present[lo:hi], {k: v[lo:hi] for k, v in d.items()})
    assert acc.rows() == links.link_rows(dist, present, d)


def test_the_median_is_not_dominated_by_a_dead_link():
    dist = np.array([[10.0, 12.0, 15.0]])
    present = np.ones((1, 3), bool)
    d = dict(transmits=present, fused=present, late=np.zeros((1, 3), bool),
             alpha=np.full((1, 3), 0.5), bits_sent=np.full((1, 3), 1e6),
             transmit_time_s=np.array([[0.05, 0.06, 1e6]]), age_s=np.zeros((1, 3)))
    (row,) = links.link_rows(dist, present, d)
    assert row["median_transmit_ms"] == pytest.approx(60.0)
    assert np.isnan(links.link_rows(dist, present, d | dict(
        transmits=~present, fused=~present))[0]["median_transmit_ms"])


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_streamed_means_and_medians_are_those_of_all_links_at_once_bit_for_bit(dtype):
    """The parts keep each bin's values grouped, some in float32: the means and medians
    equal numpy's over every link of the bin at once (reference: boolean masks over the
    concatenated links), exactly, with empty chunks and float64 values float32 cannot hold."""
    chunks = [_delivery(s, g=g) for s, g in ((2, 40), (3, 0), (4, 17), (5, 55))]
    acc = links.LinkBins()
    for dist, present, d in chunks:
        acc.add(dist, present, {k: v.astype(dtype) if v.dtype.kind == "f" else v
                                for k, v in d.items()})
    cat = lambda f: np.concatenate([f(*c) for c in chunks])  # noqa: E731
    bins = cat(lambda dist, p, d: np.floor(dist[p] / links.BIN_M))
    pick = lambda key: cat(lambda dist, p, d: (  # noqa: E731
        d[key].astype(dtype) if d[key].dtype.kind == "f" else d[key])[p])
    sent, fused = pick("transmits"), pick("fused")
    ms = lambda key: (1e3 * pick(key).astype(np.float64)).astype(np.float32)  # noqa: E731
    rows = acc.rows()
    assert len(rows) == int(bins.max()) + 1
    for b, row in enumerate(rows):
        at = bins == b
        assert row["mean_alpha"] == float(pick("alpha").astype(np.float64)[at & fused].mean())
        assert row["mean_bits_sent_mbit"] == float(
            pick("bits_sent").astype(np.float64)[at & sent].mean()) / 1e6
        assert row["median_transmit_ms"] == float(np.median(ms("transmit_time_s")[at & sent]))
        assert row["median_age_ms"] == float(np.median(ms("age_s")[at & fused]))
    assert acc.medians() == dict(median_transmit_ms=float(np.median(ms("transmit_time_s")[sent])),
                                 median_age_ms=float(np.median(ms("age_s")[fused])))
