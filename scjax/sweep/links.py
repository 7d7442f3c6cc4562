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

Shares and means are NaN where their denominator is 0. The medians are exact: the
summary keeps each present link's bin, flags and two float32 timings (about 10 bytes a
link), so a million-geometry setting holds tens of MB per scheme while it runs.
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


class LinkBins:
    """:func:`link_rows` over a stream of chunks (added in order; the rows are those of
    the chunks' concatenation, bit for bit)."""

    def __init__(self, bin_m: float = BIN_M):
        if not (isinstance(bin_m, (int, float)) and bin_m > 0):
            raise ValueError(f"bin_m must be positive, got {bin_m!r}")
        self.bin_m = float(bin_m)
        self.parts: list[dict[str, np.ndarray]] = []

    def add(self, distance_m, present, delivered: dict) -> None:
        here = np.asarray(present, bool)
        take = lambda a, dtype=None: np.asarray(a)[here].astype(dtype) if dtype else np.asarray(a)[here]  # noqa: E731
        self.parts.append(dict(
            bin=np.floor(take(distance_m, np.float64) / self.bin_m).astype(np.int32),
            transmits=take(delivered["transmits"], bool), fused=take(delivered["fused"], bool),
            late=take(delivered["late"], bool), alpha=take(delivered["alpha"], np.float64),
            bits=take(delivered["bits_sent"], np.float64),
            transmit_ms=(1e3 * take(delivered["transmit_time_s"], np.float64)).astype(np.float32),
            age_ms=(1e3 * take(delivered["age_s"], np.float64)).astype(np.float32)))

    def _cat(self) -> dict[str, np.ndarray]:
        return {k: np.concatenate([p[k] for p in self.parts]) for k in self.parts[0]}

    def medians(self) -> dict[str, float]:
        """``median_transmit_ms`` (transmitting links) and ``median_age_ms`` (fused links)
        over every bin: results.csv's timing summaries (NaN where none)."""
        if not self.parts:
            return dict(median_transmit_ms=float("nan"), median_age_ms=float("nan"))
        cat = self._cat()
        med = lambda x, m: float(np.median(x[m])) if m.any() else float("nan")  # noqa: E731
        return dict(median_transmit_ms=med(cat["transmit_ms"], cat["transmits"]),
                    median_age_ms=med(cat["age_ms"], cat["fused"]))

    def rows(self) -> list[dict]:
        if not self.parts:
            return []
        cat = self._cat()
        n_bins = int(cat["bin"].max(initial=-1)) + 1
        out = []
        for b in range(n_bins):
            at = cat["bin"] == b
            sent, fused = at & cat["transmits"], at & cat["fused"]
            n_sent, n_fused = int(sent.sum()), int(fused.sum())
            med = lambda x, m: float(np.median(x[m])) if m.any() else float("nan")  # noqa: E731
            out.append(dict(
                bin_low_m=b * self.bin_m, bin_high_m=(b + 1) * self.bin_m, links=int(at.sum()),
                fused_share=_share(n_fused, at.sum()),
                late_share=_share((sent & cat["late"]).sum(), n_sent),
                stale_share=_share((fused & (cat["age_ms"] > 0)).sum(), n_fused),
                mean_alpha=float(cat["alpha"][fused].mean()) if n_fused else float("nan"),
                mean_bits_sent_mbit=(float(cat["bits"][sent].mean()) / 1e6 if n_sent
                                     else float("nan")),
                median_transmit_ms=med(cat["transmit_ms"], sent),
                median_age_ms=med(cat["age_ms"], fused)))
        return out
