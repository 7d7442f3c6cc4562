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
counts and, in the links' order, the four values the means and medians read, of the links
they read (budget and age of the fused links, bits and airtime of the transmitting ones),
in float32 where that loses nothing, with each link's bin: about 9 bytes a fused or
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
    """``a`` in float32 when every value is one (float32 kept as is), else as it is."""
    if a.dtype != np.float64:
        return a
    f = a.astype(np.float32)
    return f if bool((f == a).all()) else a


def _ms(a: np.ndarray) -> np.ndarray:
    """Seconds -> float32 milliseconds, via float64 (the summary's timings)."""
    return (1e3 * a.astype(np.float64)).astype(np.float32)


class LinkBins:
    """:func:`link_rows` over a stream of chunks (added in order; the rows are those of
    the chunks' concatenation, bit for bit).

    ``parts``: one dict of arrays per chunk (:meth:`part`): ``counts`` ``[5, n_bins]``
    int64 (links, fused, sent, late of the sent, stale of the fused); ``alpha`` and
    ``age_ms`` of the fused links with their bins ``fused_bin``, ``bits`` and
    ``transmit_ms`` of the transmitting ones with ``sent_bin``, each in link order."""

    def __init__(self, bin_m: float = BIN_M):
        if not (isinstance(bin_m, (int, float)) and bin_m > 0):
            raise ValueError(f"bin_m must be positive, got {bin_m!r}")
        self.bin_m = float(bin_m)
        self.parts: list[dict[str, np.ndarray]] = []

    def part(self, distance_m, present, delivered: dict) -> dict[str, np.ndarray]:
        """One chunk's part (``[G, K]`` arguments as :func:`link_rows`'), not added."""
        here = np.asarray(present, bool)
        dist = np.floor(np.where(here, np.asarray(distance_m, np.float64), 0.0) / self.bin_m)
        n_bins = int(dist.max(where=here, initial=-1.0)) + 1
        small = next(t for t in (np.int8, np.int16, np.int64) if n_bins <= np.iinfo(t).max)
        bins = dist.astype(small)  # [G, K]
        fused = here & np.asarray(delivered["fused"], bool)
        sent = here & np.asarray(delivered["transmits"], bool)
        late = sent & np.asarray(delivered["late"], bool)
        f_bin, s_bin = bins[fused], bins[sent]
        age_ms = _ms(np.asarray(delivered["age_s"])[fused])
        count = lambda b: np.bincount(b, minlength=n_bins)[:n_bins]  # noqa: E731
        counts = np.stack([count(bins[here]), count(f_bin), count(s_bin), count(bins[late]),
                           count(f_bin[age_ms > 0])]).astype(np.int64)
        return dict(counts=counts.reshape(len(_COUNTS), n_bins),
                    alpha=_compact(np.asarray(delivered["alpha"])[fused]), age_ms=age_ms,
                    fused_bin=f_bin, bits=_compact(np.asarray(delivered["bits_sent"])[sent]),
                    transmit_ms=_ms(np.asarray(delivered["transmit_time_s"])[sent]),
                    sent_bin=s_bin)

    def add(self, distance_m, present, delivered: dict) -> None:
        self.parts.append(self.part(distance_m, present, delivered))

    def _every(self, name: str) -> np.ndarray:
        """Value (or bin) ``name`` of every part, concatenated in order."""
        return np.concatenate([np.asarray(p[name]) for p in self.parts]
                              or [np.zeros(0, np.float32)])

    def medians(self) -> dict[str, float]:
        """``median_transmit_ms`` (transmitting links) and ``median_age_ms`` (fused links)
        over every bin: results.csv's timing summaries (NaN where none)."""
        med = lambda x: float(np.median(x)) if x.size else float("nan")  # noqa: E731
        return dict(median_transmit_ms=med(self._every("transmit_ms")),
                    median_age_ms=med(self._every("age_ms")))

    def rows(self) -> list[dict]:
        if not self.parts:
            return []
        n_bins = max(p["counts"].shape[1] for p in self.parts)
        counts = np.zeros((len(_COUNTS), n_bins), np.int64)
        for p in self.parts:
            counts[:, :p["counts"].shape[1]] += p["counts"]
        stat = {}  # (name, bin) -> mean or median, one value array at a time
        grouping = {}  # who -> (order, group ends): the fused links' and the sent ones'
        for name, who, f in (("alpha", "fused", np.mean), ("bits", "sent", np.mean),
                             ("transmit_ms", "sent", np.median), ("age_ms", "fused", np.median)):
            x = self._every(name)
            if f is np.mean:
                x = x.astype(np.float64)
            # the values grouped by bin, each group in link order (a stable sort): the
            # elements and order of x[at == b], in one pass instead of one per bin
            if who not in grouping:
                at = self._every(f"{who}_bin")
                grouping[who] = (np.argsort(at, kind="stable"),
                                 np.cumsum(np.bincount(at, minlength=n_bins))[:-1])
            order, ends = grouping[who]
            groups = np.split(x[order], ends)
            for b, sel in enumerate(groups[:n_bins]):
                stat[name, b] = float(f(sel)) if sel.size else float("nan")
        out = []
        for b in range(n_bins):
            links, n_fused, n_sent, late, stale = (int(c) for c in counts[:, b])
            out.append(dict(
                bin_low_m=b * self.bin_m, bin_high_m=(b + 1) * self.bin_m, links=links,
                fused_share=_share(n_fused, links), late_share=_share(late, n_sent),
                stale_share=_share(stale, n_fused), mean_alpha=stat["alpha", b],
                mean_bits_sent_mbit=(stat["bits", b] / 1e6 if n_sent else float("nan")),
                median_transmit_ms=stat["transmit_ms", b], median_age_ms=stat["age_ms", b]))
        return out
