"""Figures: minimum required bandwidth vs power, and the score vs collaborator distance
(the regime map's heat maps are :func:`scjax.sweep.regimes.regime_figure`).

Built on :class:`matplotlib.figure.Figure` directly (no pyplot state, no GUI backend), so
they render the same headless, in a notebook, or in a test.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from scjax.sweep._format import format_value  # not keys: the figures import without JAX
from scjax.sweep.regimes import MINBW_CONTRAST, reduction_percent

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["min_bandwidth_figure", "reduction_percent", "score_distance_figure"]

_STYLE = {
    "SmartCooper": dict(color="tab:red", marker="o"),
    "C-AOL": dict(color="tab:blue", marker="s"),
    "TWF": dict(color="tab:green", marker="^"),
    "TWD": dict(color="tab:purple", marker="v"),
    "No Fusion": dict(color="tab:gray", marker="x"),
}


def min_bandwidth_figure(frame: pd.DataFrame, *, statistic: str, title_extra: str = "") -> Figure:
    """Minimum required bandwidth (MHz) vs transmit power (mW): the ``least`` reading (the
    sum of per-link minima over the links each scheme fuses) on the left, each scheme's
    ``own`` allocation rule on the right; one line per scheme.

    The statistic is taken over the geometries where every fused link can reach the target;
    the infeasible share at the highest power is in each legend label. The
    SmartCooper-vs-C-AOL reduction (on the geometries feasible for both) is written at
    every power; the least reading's smallest one in the title.
    """
    from matplotlib.figure import Figure  # imported when a figure is drawn

    fig = Figure(figsize=(11.0, 4.4), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    head = "Minimum required bandwidth"
    for ax, reading in zip(axes, ("least", "own"), strict=True):
        part = frame[frame.reading == reading]
        lines: list[tuple[list[str], pd.DataFrame]] = []  # schemes with identical curves share one
        for scheme, sub in part.groupby("scheme", sort=False):
            if (sub.min_bandwidth_mhz == 0).all():  # needs no bandwidth (No Fusion): no line
                continue
            sub = sub.sort_values("power_mw")
            same = next((names for names, other in lines if np.array_equal(
                other.min_bandwidth_mhz.to_numpy(), sub.min_bandwidth_mhz.to_numpy(),
                equal_nan=True)), None)
            if same is not None:
                same.append(scheme)
            else:
                lines.append(([scheme], sub))
        for names, sub in lines:
            inf_share = float(sub.infeasible_fraction.iloc[-1])
            label = f"{' = '.join(names)} ({100 * inf_share:.0f}% infeasible at " \
                    f"{format_value(float(sub.power_mw.iloc[-1]))} mW)"
            ax.plot(sub.power_mw, sub.min_bandwidth_mhz, label=label, **_STYLE.get(names[0], {}))
        red = reduction_percent(part)
        judged = MINBW_CONTRAST.better
        sc = part[part.scheme == judged].set_index("power_mw").min_bandwidth_mhz
        for p, r in red.items():
            if np.isfinite(r) and np.isfinite(sc.get(p, np.nan)):
                text = f"-{r:.0f}%" if r >= 0 else f"+{-r:.0f}%"
                ax.annotate(text, (p, sc[p]), textcoords="offset points", xytext=(0, 8),
                            ha="center", fontsize=8, color=_STYLE.get(judged, {}).get("color"))
        finite_red = red[np.isfinite(red)]
        if reading == "least" and len(finite_red):
            head += (f": SmartCooper needs {finite_red.min():.0f}-{finite_red.max():.0f}% less "
                     "than C-AOL (least)")
        ax.set_title(f"reading = {reading}: " + ("sum of per-link minima over the fused links"
                                                if reading == "least" else
                                                "each scheme's own allocation rule"), fontsize=9)
        ax.margins(x=0.08)
        ax.set_xlabel("transmit power per CAV (mW)")
        vals = part.min_bandwidth_mhz
        if np.isfinite(vals).any() and (vals > 0).any():
            ax.set_yscale("log")
            _plain_log_labels(ax.yaxis)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_ylabel(f"minimum bandwidth (MHz), {statistic}")
    fig.suptitle(head + (f"\n{title_extra}" if title_extra else ""), fontsize=9)
    return fig


def _plain_log_labels(axis) -> None:
    """Label a log axis in plain numbers ("200", "2000": MHz read as they are, instead of
    matplotlib's "2 x 10^2"), with matplotlib's own choice of which ticks get a label."""
    from matplotlib.ticker import LogFormatter

    axis.set_major_formatter(LogFormatter())
    axis.set_minor_formatter(LogFormatter(labelOnlyBase=False, minor_thresholds=(2, 0.5)))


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
