"""The regime map: where each of the paper's claims holds in this toolkit's models.

A claim is a paired contrast between two schemes (the difference of their mean AP over the
same geometries, with the percentile bootstrap interval of that difference) or the
minimum-bandwidth reduction of SmartCooper against C-AOL. :data:`CONTRASTS` holds one frozen
description per contrast; :func:`regime_frame` lays the sweep's contrasts and minimum
bandwidths out as one tidy frame, :func:`regime_figure` draws it as heat maps, and
:func:`claim_sentences` states, from the data alone, where each claim holds.

A cell's verdict: ``holds`` when the interval lies above 0, ``fails`` when below,
``undecided`` when it contains 0. The minimum-bandwidth claim holds at a power when the
reduction is positive.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from scjax.sweep._format import format_value  # not keys: the figures import without JAX

if TYPE_CHECKING:
    from matplotlib.figure import Figure


@dataclasses.dataclass(frozen=True)
class Contrast:
    """``better - base`` in mean AP over paired geometries: the paper's claim ``claim``."""

    name: str
    better: str
    base: str
    claim: str


CONTRASTS = (
    Contrast("smartcooper_vs_caol", "SmartCooper", "C-AOL", "SmartCooper beats C-AOL"),
    Contrast("caol_vs_twd", "C-AOL", "TWD",
             "channel-aware compression beats uncompressed sending (TWD)"),
    Contrast("caol_vs_twf", "C-AOL", "TWF", "importance-aware allocation beats fair (TWF)"),
    Contrast("twd_vs_nofusion", "TWD", "No Fusion",
             "uncompressed sending (TWD) still beats the ego alone"),
)
CONTRAST_BY_NAME = {c.name: c for c in CONTRASTS}
#: The minimum-bandwidth claim's pair: the judger's scheme against the same without it.
MINBW_CONTRAST = CONTRAST_BY_NAME["smartcooper_vs_caol"]
MINBW_CLAIM = "the judger cuts the minimum bandwidth (SmartCooper vs C-AOL)"
METRICS = ("ap50", "ap70")
#: Keys a regime cell is laid out by (rows and columns of the heat maps, panels).
CELL_COLUMNS = ("age", "allocation", "power_mw", "bandwidth_mhz")


def contrast_columns(ap: dict[str, np.ndarray], schemes: tuple[str, ...]
                     ) -> dict[tuple[str, str], np.ndarray]:
    """Per-geometry differences ``{(contrast, metric): [G]}`` for the contrasts whose two
    schemes were run (``ap``: metric -> ``[G, S]`` per-geometry AP, columns ``schemes``)."""
    out = {}
    for c in CONTRASTS:
        if c.better in schemes and c.base in schemes:
            i, j = schemes.index(c.better), schemes.index(c.base)
            for m in METRICS:
                out[c.name, m] = ap[m][:, i] - ap[m][:, j]
    return out


def verdict(low, high) -> np.ndarray:
    """``holds`` / ``fails`` / ``undecided`` from an interval's ends (elementwise)."""
    low, high = np.asarray(low, float), np.asarray(high, float)
    return np.where(low > 0, "holds", np.where(high < 0, "fails", "undecided"))


def regime_frame(contrasts: pd.DataFrame, min_bandwidth: pd.DataFrame | None) -> pd.DataFrame:
    """The tidy regime table.

    ``contrasts``: one row per setting and contrast with columns ``contrast``, ``metric``,
    ``difference``, ``ci_low``, ``ci_high`` and the setting's key columns. ``min_bandwidth``:
    the min_bandwidth.csv frame (``scheme, power_mw, reading, ...``; ``allocation`` when it
    varies). Returns columns ``claim, quantity, metric, age, allocation, power_mw,
    bandwidth_mhz, value, ci_low, ci_high, verdict``; values in AP points (x100) for the
    contrasts and in % for the reduction (``metric`` is then the reading, the interval and
    the bandwidth empty).
    """
    rows = []
    c = contrasts.copy()
    for col in CELL_COLUMNS:
        if col not in c:
            c[col] = np.nan
    for r in c.itertuples(index=False):
        spec = CONTRAST_BY_NAME[r.contrast]
        rows.append(dict(claim=spec.claim, quantity=f"{spec.better} - {spec.base}",
                         metric=r.metric, age=r.age, allocation=r.allocation,
                         power_mw=r.power_mw, bandwidth_mhz=r.bandwidth_mhz,
                         value=100 * r.difference, ci_low=100 * r.ci_low,
                         ci_high=100 * r.ci_high))
    if min_bandwidth is not None:
        mb = min_bandwidth.copy()
        if "allocation" not in mb:
            mb["allocation"] = np.nan
        for (reading, alloc), sub in mb.groupby(["reading", "allocation"], sort=False,
                                                dropna=False):
            for p, red in reduction_percent(sub).items():
                rows.append(dict(claim=MINBW_CLAIM, quantity="SmartCooper vs C-AOL reduction %",
                                 metric=reading, age=np.nan, allocation=alloc, power_mw=p,
                                 bandwidth_mhz=np.nan, value=red, ci_low=np.nan, ci_high=np.nan))
    frame = pd.DataFrame(rows, columns=["claim", "quantity", "metric", *CELL_COLUMNS, "value",
                                        "ci_low", "ci_high"])
    is_minbw = frame.claim == MINBW_CLAIM
    v = verdict(frame.ci_low, frame.ci_high)
    frame["verdict"] = np.where(is_minbw, np.where(frame.value > 0, "holds", "fails"), v)
    return frame


def reduction_percent(frame: pd.DataFrame, *, better: str | None = None,
                      base: str | None = None) -> pd.Series:
    """``100 (1 - W_better / W_base)`` per power from a min-bandwidth frame of one reading
    (default: :data:`MINBW_CONTRAST`'s schemes): the column ``reduction_vs_caol_pct`` when
    present and the pair is that contrast's (computed on the geometries where both
    schemes are feasible), else from the two statistics."""
    pair = (MINBW_CONTRAST.better, MINBW_CONTRAST.base)
    better, base = better or pair[0], base or pair[1]
    b = frame[frame.scheme == better].set_index("power_mw")
    a = frame[frame.scheme == base].set_index("power_mw")
    if "reduction_vs_caol_pct" in b and (better, base) == pair:
        return b.reduction_vs_caol_pct.sort_index()
    common = a.index.intersection(b.index)
    with np.errstate(divide="ignore", invalid="ignore"):
        return (100.0 * (1.0 - b.min_bandwidth_mhz[common] / a.min_bandwidth_mhz[common])
                ).sort_index()


def _panels(frame: pd.DataFrame) -> list[tuple]:
    keys = frame[["age", "allocation"]].drop_duplicates()
    return [tuple(r) for r in keys.itertuples(index=False)]


def regime_figure(frame: pd.DataFrame) -> Figure:
    """Heat maps: one row per contrast and metric (one symmetric colour scale per row), one
    column per (age, allocation); in each, bandwidth (x) by power (y), the difference in AP
    points written in every cell, a hatched cell where the interval contains 0. A last row:
    the minimum-bandwidth reduction by power for each reading and allocation."""
    from matplotlib.figure import Figure  # imported when a figure is drawn

    ap = frame[frame.claim != MINBW_CLAIM]
    mb = frame[frame.claim == MINBW_CLAIM]
    panels = _panels(ap)
    quantities = list(dict.fromkeys(zip(ap.quantity, ap.metric, strict=True)))
    n_rows = len(quantities) + (1 if len(mb) else 0)
    n_cols = max(len(panels), 1)
    fig = Figure(figsize=(3.1 * n_cols + 0.8, 2.5 * n_rows + 0.6), layout="constrained")
    axes = fig.subplots(n_rows, n_cols, squeeze=False)
    for i, (qty, metric) in enumerate(quantities):
        row = ap[(ap.quantity == qty) & (ap.metric == metric)]
        lim = float(np.nanmax(np.abs(row.value))) if len(row) else 1.0
        lim = lim if np.isfinite(lim) and lim > 0 else 1.0  # one symmetric scale per row
        image = None
        for j, (age, alloc) in enumerate(panels):
            ax = axes[i, j]
            sub = ap[(ap.quantity == qty) & (ap.metric == metric) & _eq(ap.age, age)
                     & _eq(ap.allocation, alloc)]
            grid = sub.pivot_table(index="power_mw", columns="bandwidth_mhz", values="value")
            und = sub.assign(u=(sub.verdict == "undecided").astype(float)).pivot_table(
                index="power_mw", columns="bandwidth_mhz", values="u")
            image = ax.imshow(grid.to_numpy(), cmap="RdBu", vmin=-lim, vmax=lim, aspect="auto",
                              origin="lower")
            for (yi, xi), val in np.ndenumerate(grid.to_numpy()):
                if und.to_numpy()[yi, xi] > 0:
                    ax.add_patch(_hatch(xi, yi))
                ax.text(xi, yi, f"{val:+.1f}", ha="center", va="center", fontsize=6)
            ax.set_xticks(range(grid.shape[1]), [format_value(float(x)) for x in grid.columns],
                          fontsize=6)
            ax.set_yticks(range(grid.shape[0]), [format_value(float(y)) for y in grid.index],
                          fontsize=6)
            metric_text = {"ap50": "AP@0.5", "ap70": "AP@0.7"}.get(metric, metric)
            ax.set_title(f"{qty}, {metric_text}\nage={age}, allocation={alloc}", fontsize=7)
            if i == len(quantities) - 1:
                ax.set_xlabel("bandwidth (MHz)", fontsize=7)
            if j == 0:
                ax.set_ylabel("power (mW)", fontsize=7)
        if image is not None:
            bar = fig.colorbar(image, ax=axes[i].tolist(), shrink=0.9, pad=0.01)
            bar.ax.tick_params(labelsize=6)
            bar.set_label("AP points", fontsize=6)
    if len(mb):
        row = axes[-1]
        for j, ax in enumerate(row):
            ax.set_visible(j == 0)
        ax = row[0]
        for (reading, alloc), sub in mb.groupby(["metric", "allocation"], sort=False,
                                                dropna=False):
            sub = sub.sort_values("power_mw")
            label = f"{reading}" + ("" if pd.isna(alloc) else f", allocation={alloc}")
            ax.plot(sub.power_mw, sub.value, marker="o", label=label)
        ax.axhline(0, color="0.5", lw=0.8)
        ax.set_xlabel("power (mW)", fontsize=7)
        ax.set_ylabel("reduction (%)", fontsize=7)
        ax.set_title("minimum bandwidth, SmartCooper vs C-AOL", fontsize=7)
        ax.legend(fontsize=6)
        ax.grid(True, alpha=0.3)
    fig.suptitle("Regime map: better - base in AP points (colour scale per row); hatched: the "
                 "95% paired interval contains 0", fontsize=8)
    return fig


def _eq(series: pd.Series, value) -> pd.Series:
    return series.isna() if pd.isna(value) else series == value


def _hatch(x, y):
    from matplotlib.patches import Rectangle

    return Rectangle((x - 0.5, y - 0.5), 1, 1, fill=False, hatch="///", lw=0, color="0.4")


def _ranges(sub: pd.DataFrame) -> str:
    """``"2 mW: 100-400 MHz; 4 mW: 50, 200-400 MHz"``: where ``sub`` (cells) lies, by power."""
    parts = []
    all_bw = sorted(sub.bandwidth_mhz.dropna().unique())
    for p, s in sub.groupby("power_mw"):
        bws = sorted(s.bandwidth_mhz.unique())
        parts.append(f"{format_value(float(p))} mW: {_runs(bws, all_bw)} MHz")
    return "; ".join(parts)


def _runs(values, axis) -> str:
    """Consecutive runs of ``values`` along the sorted ``axis`` as ``a-b`` items."""
    if not axis:
        return ", ".join(format_value(float(v)) for v in values)
    idx = sorted(axis.index(v) for v in values if v in axis)
    out, start = [], None
    for k, i in enumerate(idx):
        if start is None:
            start = i
        if k + 1 == len(idx) or idx[k + 1] != i + 1:
            a, b = format_value(float(axis[start])), format_value(float(axis[i]))
            out.append(a if start == i else f"{a}-{b}")
            start = None
    return ", ".join(out)


def claim_sentences(frame: pd.DataFrame, *, metric: str = "ap70") -> list[str]:
    """One paragraph per claim, computed from the regime frame: in how many cells of each
    (age, allocation) panel it holds, fails or is undecided, and where."""
    out = []
    ap = frame[(frame.claim != MINBW_CLAIM) & (frame.metric == metric)]
    metric_text = {"ap50": "AP@0.5", "ap70": "AP@0.7"}.get(metric, metric)
    for c in CONTRASTS:
        sub = ap[ap.quantity == f"{c.better} - {c.base}"]
        if not len(sub):
            continue
        lines = [f"**{c.claim}** ({c.better} - {c.base}, {metric_text}, 95% paired interval):"]
        for age, alloc in _panels(sub):
            cell = sub[_eq(sub.age, age) & _eq(sub.allocation, alloc)]
            n = len(cell)
            counts = cell.verdict.value_counts()
            text = (f"age={age}, allocation={alloc}: holds in {counts.get('holds', 0)}/{n} "
                    f"cells, fails in {counts.get('fails', 0)}, undecided in "
                    f"{counts.get('undecided', 0)}; difference {cell.value.min():+.1f} to "
                    f"{cell.value.max():+.1f} points")
            for word in ("holds", "fails"):
                where = cell[cell.verdict == word]
                if 0 < len(where) < n:
                    text += f"; {word} at {_ranges(where)}"
            lines.append("  - " + text)
        out.append("\n".join(lines))
    mb = frame[frame.claim == MINBW_CLAIM]
    if len(mb):
        lines = [f"**{MINBW_CLAIM}**:"]
        for (reading, alloc), sub in mb.groupby(["metric", "allocation"], sort=False,
                                                dropna=False):
            sub = sub.sort_values("power_mw")
            vals = ", ".join(f"{format_value(float(p))} mW {v:+.1f}%"
                             for p, v in zip(sub.power_mw, sub.value, strict=True))
            held = int((sub.verdict == "holds").sum())
            label = f"reading={reading}" + ("" if pd.isna(alloc) else f", allocation={alloc}")
            lines.append(f"  - {label}: the reduction is positive at {held}/{len(sub)} powers "
                         f"({vals})")
        out.append("\n".join(lines))
    return out


__all__ = ["CONTRASTS", "METRICS", "MINBW_CLAIM", "Contrast", "claim_sentences",
           "contrast_columns", "reduction_percent", "regime_figure", "regime_frame", "verdict"]
