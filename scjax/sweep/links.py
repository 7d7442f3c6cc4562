"""Where the time goes, by distance: the per-distance-bin link summary (``links.csv``).

For one scheme at one setting, the links are binned by collaborator distance (bins of
:data:`BIN_M` = 21 m, ``[0, 21)``, ``[21, 42)``, ...) and each bin reports:

* ``links``: collaborators present; ``fused_share``: the share of them the ego fuses;
* ``late_share``: of the links that transmit, the share whose frame missed its interval
  (``t + L > T``); ``stale_share``: of the fused links, the share fused with an age > 0;
* ``mean_alpha``: the mean budget of the fused links; ``mean_bits_sent_mbit``: the mean
  bits on the air per transmitting link;
* ``median_transmit_ms``, ``median_age_ms``: the medians (not means: a link with a
  near-zero capacity takes hours, and one such link would dominate a mean) of the airtime
  of the transmitting links and of the age at fusion of the fused ones.

Shares and means are NaN where their denominator is 0. The medians and means are exact
(those of all the setting's links at once, bit for bit): a chunk's part keeps each bin's
counts and, grouped by bin in the links' order, the four values the means and medians
read, of the links they read (budget and age of the fused links, bits and airtime of the
transmitting ones), in float32 where that loses nothing: about 12 bytes a fused or
transmitting link.
"""

from __future__ import annotations

import numpy as np

__all__ = ["BIN_M", "COLUMNS", "LinkBins", "link_rows"]

#: Width of a distance bin, m (a fifth of 105 m: the collaborator ranges scjax uses end on
#: a bin edge at 21, 42, 63, 84, 105 m).
BIN_M = 21.0

#: links.csv's statistic columns, in order (after the setting's keys, scheme and bin).
COLUMNS = ("bin_low_m", "bin_high_m", "links", "fused_share", "late_share", "stale_share",
           "mean_alpha", "mean_bits_sent_mbit", "median_transmit_ms", "median_age_ms")


def _share(num, den) -> float:
    return float(num) / float(den) if den else float("nan")


#: The counts of a part, by bin (rows of ``part["counts"]``).
_COUNTS = ("links", "fused", "sent", "late", "stale")
#: A part's values: ``(name, the links it keeps)``; each is grouped by bin, in link order.
_VALUES = (("alpha", "fused"), ("age_ms", "fused"), ("bits", "sent"), ("transmit_ms", "sent"))


def link_rows(distance_m, present, delivered: dict, *, bin_m: float = BIN_M) -> list[dict]:
    """The summary rows of one scheme, one per distance bin up to the last bin holding a
    present link.

    Args:
        distance_m: ``[G, K]`` collaborator distance, m. present: ``[G, K]`` bool.
        delivered: ``[G, K]`` arrays of a delivery (:func:`scjax.delivery.deliver`):
            ``transmits``, ``fused``, ``late`` (bool), ``alpha``, ``bits_sent`` (bit),
            ``transmit_time_s``, ``age_s`` (s).
        bin_m: bin width, m.
    """
    acc = LinkBins(bin_m)
    acc.add(distance_m, present, delivered)
    return acc.rows()


def _compact(a: np.ndarray) -> np.ndarray:
    """``a`` (float64) in float32 when every value survives the round trip, else as is."""
    f = a.astype(np.float32)
    return f if np.array_equal(f.astype(np.float64), a, equal_nan=True) else a


class LinkBins:
    """:func:`link_rows` over a stream of chunks (added in order; the rows are those of
    the chunks' concatenation, bit for bit).

    ``parts``: one dict of arrays per chunk (:meth:`part`): ``counts`` ``[5, n_bins]``
    int64 (links, fused, sent, late of the sent, stale of the fused) and the values of
    :data:`_VALUES`, each ``[n]`` grouped by bin (``n``: its links' count)."""

    def __init__(self, bin_m: float = BIN_M):
        if not (isinstance(bin_m, (int, float)) and bin_m > 0):
            raise ValueError(f"bin_m must be positive, got {bin_m!r}")
        self.bin_m = float(bin_m)
        self.parts: list[dict[str, np.ndarray]] = []

    def part(self, distance_m, present, delivered: dict) -> dict[str, np.ndarray]:
        """One chunk's part (``[G, K]`` arguments as :func:`link_rows`'), not added."""
        here = np.asarray(present, bool)
        take = lambda a, dtype: np.asarray(a)[here].astype(dtype)  # noqa: E731
        bins = np.floor(take(distance_m, np.float64) / self.bin_m).astype(np.int64)
        n_bins = int(bins.max(initial=-1)) + 1
        sent, fused = take(delivered["transmits"], bool), take(delivered["fused"], bool)
        age_ms = (1e3 * take(delivered["age_s"], np.float64)).astype(np.float32)
        flags = dict(links=np.ones(bins.shape, bool), fused=fused, sent=sent,
                     late=sent & take(delivered["late"], bool), stale=fused & (age_ms > 0))
        count = lambda m: np.bincount(bins[m], minlength=n_bins)  # noqa: E731
        out = dict(counts=np.stack([count(flags[k]) for k in _COUNTS]).astype(np.int64)
                   .reshape(len(_COUNTS), n_bins))
        values = dict(
            alpha=take(delivered["alpha"], np.float64), age_ms=age_ms,
            bits=take(delivered["bits_sent"], np.float64),
            transmit_ms=(1e3 * take(delivered["transmit_time_s"], np.float64)).astype(np.float32))
        for name, who in _VALUES:
            m = flags[who]
            order = np.argsort(bins[m], kind="stable")  # by bin, in link order within one
            v = values[name][m][order]
            out[name] = _compact(v) if v.dtype == np.float64 else v
        return out

    def add(self, distance_m, present, delivered: dict) -> None:
        self.parts.append(self.part(distance_m, present, delivered))

    def _values(self, name: str) -> list[list[np.ndarray]]:
        """Value ``name`` of every part, split by bin: ``[part][bin]``."""
        who = _COUNTS.index(dict(_VALUES)[name])
        return [np.split(np.asarray(p[name], np.float64 if name in ("alpha", "bits") else None),
                         np.cumsum(p["counts"][who])[:-1]) for p in self.parts]

    def medians(self) -> dict[str, float]:
        """``median_transmit_ms`` (transmitting links) and ``median_age_ms`` (fused links)
        over every bin: results.csv's timing summaries (NaN where none)."""
        med = lambda x: float(np.median(x)) if x.size else float("nan")  # noqa: E731
        every = lambda name: np.concatenate([np.asarray(p[name]) for p in self.parts]  # noqa: E731
                                            or [np.zeros(0, np.float32)])
        return dict(median_transmit_ms=med(every("transmit_ms")),
                    median_age_ms=med(every("age_ms")))

    def rows(self) -> list[dict]:
        if not self.parts:
            return []
        n_bins = max(p["counts"].shape[1] for p in self.parts)
        counts = np.zeros((len(_COUNTS), n_bins), np.int64)
        for p in self.parts:
            counts[:, :p["counts"].shape[1]] += p["counts"]
        split = {name: self._values(name) for name, _ in _VALUES}
        in_bin = lambda name, b: np.concatenate(  # noqa: E731
            [bins[b] for bins in split[name] if b < len(bins)] or [np.zeros(0)])
        med = lambda x: float(np.median(x)) if x.size else float("nan")  # noqa: E731
        mean = lambda x: float(x.mean()) if x.size else float("nan")  # noqa: E731
        out = []
        for b in range(n_bins):
            links, n_fused, n_sent, late, stale = (int(c) for c in counts[:, b])
            out.append(dict(
                bin_low_m=b * self.bin_m, bin_high_m=(b + 1) * self.bin_m, links=links,
                fused_share=_share(n_fused, links), late_share=_share(late, n_sent),
                stale_share=_share(stale, n_fused), mean_alpha=mean(in_bin("alpha", b)),
                mean_bits_sent_mbit=(mean(in_bin("bits", b)) / 1e6 if n_sent
                                     else float("nan")),
                median_transmit_ms=med(in_bin("transmit_ms", b)),
                median_age_ms=med(in_bin("age_ms", b))))
        return out
