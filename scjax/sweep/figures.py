"""Figures: minimum required bandwidth vs power, and the score vs collaborator distance.

Built on :class:`matplotlib.figure.Figure` directly (no pyplot state, no GUI backend), so
they render the same headless, in a notebook, or in a test.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from scjax.allocation import SCHEMES
from scjax.sweep.keys import format_value

if TYPE_CHECKING:
    from matplotlib.figure import Figure

_STYLE = {
    "SmartCooper": dict(color="tab:red", marker="o"),
    "C-AOL": dict(color="tab:blue", marker="s"),
    "TWF": dict(color="tab:green", marker="^"),
    "TWD": dict(color="tab:purple", marker="v"),
    "No Fusion": dict(color="tab:gray", marker="x"),
}


def reduction_percent(frame: pd.DataFrame, *, better="SmartCooper", base="C-AOL") -> pd.Series:
    """``100 (1 - W_better / W_base)`` per power, from a min-bandwidth frame (100 where only
    the base is infinite, NaN where both are)."""
    a = frame[frame.scheme == better].set_index("power_mw").min_bandwidth_mhz
    b = frame[frame.scheme == base].set_index("power_mw").min_bandwidth_mhz
    common = a.index.intersection(b.index)
    with np.errstate(divide="ignore", invalid="ignore"):
        return (100.0 * (1.0 - a[common] / b[common])).sort_index()


def min_bandwidth_figure(frame: pd.DataFrame, *, statistic: str, title_extra: str = "") -> Figure:
    """Minimum required bandwidth (MHz) vs transmit power (mW), one line per scheme.

    The SmartCooper-vs-C-AOL reduction is written at every power and its smallest value in
    the title. Infinite requirements (a link that cannot reach the target at any
    bandwidth) are left out of the lines and listed in the legend label.
    """
    from matplotlib.figure import Figure  # imported when a figure is drawn

    fig = Figure(figsize=(6.4, 4.4), layout="constrained")
    ax = fig.add_subplot()
    for scheme, sub in frame.groupby("scheme", sort=False):
        if not SCHEMES[scheme].fuses:  # needs no bandwidth: nothing to draw
            continue
        sub = sub.sort_values("power_mw")
        finite = np.isfinite(sub.min_bandwidth_mhz)
        inf_at = ", ".join(format_value(float(p)) for p in sub.power_mw[~finite])
        label = scheme + ("" if finite.all() else f" (infinite at {inf_at} mW)")
        ax.plot(sub.power_mw[finite], sub.min_bandwidth_mhz[finite], label=label,
                **_STYLE.get(scheme, {}))
    red = reduction_percent(frame)
    sc = frame[frame.scheme == "SmartCooper"].set_index("power_mw").min_bandwidth_mhz
    caol = frame[frame.scheme == "C-AOL"].set_index("power_mw").min_bandwidth_mhz
    for p, r in red.items():
        if not np.isfinite(sc.get(p, np.nan)):
            continue
        if np.isfinite(caol[p]):
            text = f"-{r:.0f}%" if r >= 0 else f"+{-r:.0f}%"
        else:
            text = "C-AOL: inf"
        ax.annotate(text, (p, sc[p]), textcoords="offset points", xytext=(0, 8), ha="center",
                    fontsize=8, color=_STYLE["SmartCooper"]["color"])
    finite_red = red[np.isfinite(red) & np.isfinite(caol.reindex(red.index))]
    head = "Minimum required bandwidth"
    if len(finite_red):
        head += f": SmartCooper needs at least {finite_red.min():.0f}% less than C-AOL"
    ax.set_title(head + (f"\n{title_extra}" if title_extra else ""), fontsize=9)
    ax.margins(x=0.08)
    ax.set_xlabel("transmit power per CAV (mW)")
    ax.set_ylabel(f"minimum bandwidth (MHz), {statistic}")
    if np.isfinite(frame.min_bandwidth_mhz).any() and (frame.min_bandwidth_mhz > 0).any():
        ax.set_yscale("log")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def score_distance_figure(curve: pd.DataFrame, scatter: pd.DataFrame | None, *, d_single_m: float,
                          d_max_m: float, distance_factor: float, thresholds: dict[int, float],
                          normalisation: str, peak_distance_m: float) -> Figure:
    """Fig. 2-style normalised score vs collaborator distance.

    ``curve``: the closed form, columns ``distance_m``, ``score_norm``. ``scatter``: sampled
    collaborators with the pipeline's own (Monte Carlo) scores, columns ``distance_m``,
    ``score_norm``, ``n_cavs``, ``kept``. The judger drops a
    collaborator in the shaded region (score below the scene's threshold and farther than
    ``distance_factor * d_max``).
    """
    from matplotlib.figure import Figure  # imported when a figure is drawn

    fig = Figure(figsize=(6.4, 4.4), layout="constrained")
    ax = fig.add_subplot()
    x_far = distance_factor * d_max_m
    x_hi = float(curve.distance_m.max())
    for n, thr in sorted(thresholds.items()):
        ax.fill_between([x_far, x_hi], 0, thr, alpha=0.08 if n == 3 else 0.12, color="tab:red",
                        lw=0)
        ax.hlines(thr, x_far, x_hi, colors="tab:red", linestyles=":" if n == 3 else "--", lw=1,
                  label=f"threshold, {n}-CAV scenes ({format_value(thr)})")
    if scatter is not None and len(scatter):
        kept = scatter.kept.to_numpy(bool)
        ax.scatter(scatter.distance_m[kept], scatter.score_norm[kept], s=4, alpha=0.3,
                   color="tab:green", label=f"sampled collaborators, kept ({kept.sum()})", lw=0)
        ax.scatter(scatter.distance_m[~kept], scatter.score_norm[~kept], s=6, alpha=0.6,
                   color="tab:red", label=f"sampled collaborators, dropped ({(~kept).sum()})",
                   lw=0)
    ax.plot(curve.distance_m, curve.score_norm, color="k", lw=1.5, label="exact (closed form)")
    ymax = max(1.0, float(np.nanmax(curve.score_norm)) * 1.05)
    for x, text in ((peak_distance_m, "(b) peak"), (x_far, f"{format_value(distance_factor)} d_max"),
                    (d_max_m, "d_max"), (d_max_m + d_single_m, "(d) d_max + d_single")):
        ax.axvline(x, color="0.5", lw=0.8, ls="-.")
        ax.text(x, ymax * 0.98, " " + text, rotation=90, va="top", fontsize=7, color="0.3")
    ax.text(0.5 * peak_distance_m, ymax * 0.05, "(a)", ha="center", fontsize=8)
    ax.text(0.5 * (peak_distance_m + d_max_m + d_single_m), ymax * 0.05, "(c)", ha="center",
            fontsize=8)
    ax.set_xlim(0, x_hi)
    ax.set_ylim(0, ymax)
    ax.set_xlabel("collaborator distance to the ego (m)")
    ax.set_ylabel(f"normalised score ({normalisation})")
    ax.set_title(f"Coverage-union score (Eq. 5), d_single = {format_value(d_single_m)} m, "
                 f"d_max = {format_value(d_max_m)} m", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper right", bbox_to_anchor=(0.99, 0.76))
    return fig
