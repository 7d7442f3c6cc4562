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
import itertools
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
    Contrast("oracle_vs_caol", "Oracle", "C-AOL",
             "a judger can beat C-AOL (the oracle's headroom, beyond the paper)"),
)
CONTRAST_BY_NAME = {c.name: c for c in CONTRASTS}
#: The minimum-bandwidth claim's pair: the judger's scheme against the same without it.
MINBW_CONTRAST = CONTRAST_BY_NAME["smartcooper_vs_caol"]
MINBW_CLAIM = "the judger cuts the minimum bandwidth (SmartCooper vs C-AOL)"
#: The contrasts' metrics, in their order: AP at the two IoU thresholds, then the map-view
#: vehicle IoU where the sweep's AP table measured it.
METRICS = ("ap50", "ap70", "bev_iou")
#: Keys a regime panel is laid out by (one heat map each; a key the sweep does not vary is
#: NaN and left out of the panel's title).
PANEL_COLUMNS = ("age", "allocation", "processing_latency_ms", "age_charge", "adjuster",
                 "ap_table")
METRIC_TEXT = {"ap50": "AP@0.5", "ap70": "AP@0.7", "bev_iou": "BEV IoU"}
#: Keys a regime cell is laid out by (the panels', then the heat maps' rows and columns).
CELL_COLUMNS = (*PANEL_COLUMNS, "power_mw", "bandwidth_mhz")


def contrast_columns(ap: dict[str, np.ndarray], schemes: tuple[str, ...]
                     ) -> dict[tuple[str, str], np.ndarray]:
    """Per-geometry differences ``{(contrast, metric): [G]}`` for the contrasts whose two
    schemes were run, for each of :data:`METRICS` that ``ap`` has (``ap``: metric ->
    ``[G, S]`` per-geometry values, columns ``schemes``)."""
    return {key: ap[key[1]][:, i] - ap[key[1]][:, j]
            for key, (i, j) in contrast_pairs(schemes, tuple(m for m in METRICS if m in ap)
                                              ).items()}


def contrast_pairs(schemes: tuple[str, ...], metrics: tuple[str, ...]
                   ) -> dict[tuple[str, str], tuple[int, int]]:
    """``{(contrast, metric): (better, base)}`` for each of ``metrics``: the columns of
    ``schemes`` whose difference each of :func:`contrast_columns`' columns is, in its
    order."""
    out = {}
    for c in CONTRASTS:
        if c.better in schemes and c.base in schemes:
            i, j = schemes.index(c.better), schemes.index(c.base)
            for m in metrics:
                out[c.name, m] = (i, j)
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
    varies). Returns columns ``claim, quantity, metric``, :data:`CELL_COLUMNS`, ``value,
    ci_low, ci_high, verdict``; values in AP points (x100) for the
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
                         metric=r.metric, **{col: getattr(r, col) for col in CELL_COLUMNS},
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
                                 metric=reading, **dict.fromkeys(CELL_COLUMNS, np.nan),
                                 value=red, ci_low=np.nan, ci_high=np.nan)
                            | dict(allocation=alloc, power_mw=p))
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
    keys = frame[list(PANEL_COLUMNS)].drop_duplicates()
    return [tuple(r) for r in keys.itertuples(index=False)]


def _in_panel(frame: pd.DataFrame, panel: tuple) -> pd.Series:
    mask = pd.Series(True, index=frame.index)
    for col, value in zip(PANEL_COLUMNS, panel, strict=True):
        mask &= _eq(frame[col], value)
    return mask


def _panel_label(panel: tuple, sep: str = ", ") -> str:
    """``age=frames, allocation=equal, processing_latency_ms=10, ...`` (NaN keys left out)."""
    return sep.join(f"{col}={format_value(v) if isinstance(v, float) else v}"
                    for col, v in zip(PANEL_COLUMNS, panel, strict=True) if not pd.isna(v))


#: The metric of the stacked single-power panels in the figure (regimes.csv has both).
STACK_METRIC = "ap70"
#: The metrics the figure draws a row of heat maps for: Table II's AP@0.7 and the BEV IoU,
#: the two readings of the paper's "AP@IoU" (AP@0.5 is in regimes.csv; a third row per
#: contrast made the figure half as slow again to draw as the sweep it summarises).
FIGURE_METRICS = ("ap70", "bev_iou")


def regime_figure(frame: pd.DataFrame) -> Figure:
    """Heat maps: one row per contrast and metric of :data:`FIGURE_METRICS` the frame has
    (one symmetric colour scale per row), one
    column per panel of several powers (bandwidth (x) by power (y)) and one more for the
    panels of a single power (the timing readings), stacked as its rows (at
    :data:`STACK_METRIC` only, which keeps the figure quick to draw); the difference in
    AP points written in every cell, a hatched cell where the interval contains 0. A last
    row: the minimum-bandwidth reduction by power for each reading and allocation."""
    from matplotlib.figure import Figure  # imported when a figure is drawn

    ap = frame[frame.claim != MINBW_CLAIM]
    mb = frame[frame.claim == MINBW_CLAIM]
    panels = _panels(ap)
    # a panel of several powers gets a heat map of its own (bandwidth x power); the panels
    # of one power each (the timing readings at 8 mW) are stacked as the rows of one map
    multi = [p for p in panels if ap[_in_panel(ap, p)].power_mw.nunique() > 1]
    single = [p for p in panels if p not in multi]
    columns = [("grid", [p]) for p in multi] + ([("stack", single)] if single else [])
    quantities = [q for q in dict.fromkeys(zip(ap.quantity, ap.metric, strict=True))
                  if q[1] in FIGURE_METRICS]
    n_rows = len(quantities) + (1 if len(mb) else 0)
    n_cols = max(len(columns), 1)
    tall = max(1.0, len(single) / 12)  # the stacked map's rows need room for their labels
    fig = Figure(figsize=(3.1 * n_cols + 0.8 + 1.5 * bool(single), 2.5 * tall * n_rows + 0.6),
                 layout="constrained")
    axes = fig.subplots(n_rows, n_cols, squeeze=False)
    varying = [k for k, col in enumerate(PANEL_COLUMNS)
               if len({_show(p[k]) for p in single}) > 1]
    for i, (qty, metric) in enumerate(quantities):
        row = ap[(ap.quantity == qty) & (ap.metric == metric)]
        lim = float(np.nanmax(np.abs(row.value))) if len(row) else 1.0
        lim = lim if np.isfinite(lim) and lim > 0 else 1.0  # one symmetric scale per row
        image = None
        metric_text = METRIC_TEXT.get(metric, metric)
        for j, (kind, members) in enumerate(columns):
            ax = axes[i, j]
            if kind == "stack" and metric != STACK_METRIC:
                ax.set_visible(False)  # the timing readings at Table II's metric only
                continue
            sub = row[np.logical_or.reduce([_in_panel(row, p) for p in members])]
            if kind == "grid":
                index, labels = "power_mw", None
                title = _panel_label(members[0], chr(10))
            else:
                sub = sub.assign(reading=[
                    ", ".join(f"{PANEL_COLUMNS[k]}={_show(getattr(r, PANEL_COLUMNS[k]))}"
                              for k in varying) + f", {format_value(float(r.power_mw))} mW"
                    for r in sub.itertuples(index=False)])
                index = "reading"
                labels = list(dict.fromkeys(sub.reading))
                fixed = [k for k in range(len(PANEL_COLUMNS)) if k not in varying]
                title = _panel_label(tuple(members[0][k] if k in fixed else np.nan
                                           for k in range(len(PANEL_COLUMNS))), chr(10))
            ys, xs, grid, und = _cells(sub, index, labels)
            image = ax.imshow(grid, cmap="RdBu", vmin=-lim, vmax=lim, aspect="auto",
                              origin="lower")
            # the cells' values and hatches sit inside their cells: not part of the layout
            # (which reads every artist's extent: a quarter of its time went to them)
            for (yi, xi), val in np.ndenumerate(grid):
                if und[yi, xi]:
                    ax.add_patch(_hatch(xi, yi))
                ax.text(xi, yi, f"{val:+.1f}", ha="center", va="center", fontsize=5,
                        in_layout=False)
            ax.set_xticks(range(len(xs)), [format_value(float(x)) for x in xs], fontsize=6)
            ylabels = labels if labels is not None else [format_value(float(y)) for y in ys]
            ax.set_yticks(range(len(ys)), ylabels, fontsize=5 if labels else 6)
            ax.set_title(f"{qty}, {metric_text}\n{title}", fontsize=6)
            if i == len(quantities) - 1:
                ax.set_xlabel("bandwidth (MHz)", fontsize=7)
            if j == 0 and kind == "grid":
                ax.set_ylabel("power (mW)", fontsize=7)
        if image is not None:
            bar = fig.colorbar(image, ax=axes[i].tolist(), shrink=0.9, pad=0.01)
            bar.ax.tick_params(labelsize=6)
            bar.set_label("IoU points" if metric == "bev_iou" else "AP points", fontsize=6)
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


def _cells(sub: pd.DataFrame, index: str, labels: list | None = None):
    """``(rows, bandwidths, value, undecided)`` of one heat map: its rows (the sorted
    values of ``sub[index]``, or ``labels`` in their order), its columns (the sorted
    bandwidths) and ``[rows, bandwidths]`` grids of the cells' values (NaN where none) and
    of whether a verdict there is undecided. What ``pivot_table`` gave (a cell the mean of
    its values, NaN skipped; rows and columns with no value left out, then ``labels``
    reindexed), at a tenth of its cost: 80 of them were a third of building the map."""
    ok = (pd.notna(sub[index]) & pd.notna(sub.bandwidth_mhz)).to_numpy()
    keys, bws = sub[index].to_numpy()[ok], sub.bandwidth_mhz.to_numpy(float)[ok]
    value, undecided = sub.value.to_numpy(float)[ok], (sub.verdict == "undecided").to_numpy()[ok]
    finite = ~np.isnan(value)
    rows = np.unique(keys[finite]) if labels is None else np.asarray(labels, dtype=object)
    cols = np.unique(bws[finite])
    r_of = {r: i for i, r in enumerate(rows.tolist())}
    c_of = {c: j for j, c in enumerate(cols.tolist())}
    total, count = np.zeros((len(rows), len(cols))), np.zeros((len(rows), len(cols)))
    und = np.zeros(total.shape, bool)
    for r, c, v, u in zip(keys.tolist(), bws.tolist(), value.tolist(), undecided.tolist(),
                          strict=True):
        i, j = r_of.get(r), c_of.get(c)
        if i is None or j is None:  # a row or column with no value, or not in labels
            continue
        und[i, j] |= u
        if v == v:  # not NaN (the first value as it is: -0.0 stays -0.0)
            total[i, j] = total[i, j] + v if count[i, j] else v
            count[i, j] += 1
    with np.errstate(invalid="ignore"):
        return rows, cols, np.where(count > 0, total / count, np.nan), und


def _eq(series: pd.Series, value) -> pd.Series:
    return series.isna() if pd.isna(value) else series == value


def _hatch(x, y):
    from matplotlib.patches import Rectangle

    return Rectangle((x - 0.5, y - 0.5), 1, 1, fill=False, hatch="///", lw=0, color="0.4",
                     in_layout=False)


def _ranges(sub: pd.DataFrame, bandwidths_mhz=None) -> str:
    """``"2 mW: 100-400 MHz; 4 mW: 50, 200-400 MHz"``: where ``sub`` (cells) lies, by power,
    its bandwidths run together along ``bandwidths_mhz`` (the panel's axis; default the
    bandwidths of ``sub`` itself)."""
    parts = []
    all_bw = sorted(pd.Series(sub.bandwidth_mhz if bandwidths_mhz is None
                              else bandwidths_mhz).dropna().unique())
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
    metric_text = METRIC_TEXT.get(metric, metric)
    for c in CONTRASTS:
        sub = ap[ap.quantity == f"{c.better} - {c.base}"]
        if not len(sub):
            continue
        lines = [f"**{c.claim}** ({c.better} - {c.base}, {metric_text}, 95% paired interval):"]
        for panel in _panels(sub):
            cell = sub[_in_panel(sub, panel)]
            n = len(cell)
            counts = cell.verdict.value_counts()
            text = (f"{_panel_label(panel)}: holds in {counts.get('holds', 0)}/{n} "
                    f"cells, fails in {counts.get('fails', 0)}, undecided in "
                    f"{counts.get('undecided', 0)}; difference {cell.value.min():+.1f} to "
                    f"{cell.value.max():+.1f} points")
            for word in ("holds", "fails"):
                where = cell[cell.verdict == word]
                if 0 < len(where) < n:
                    text += f"; {word} at {_ranges(where, cell.bandwidth_mhz)}"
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


def judger_sentences(frame: pd.DataFrame, *, metric: str = "ap70") -> list[str]:
    """Where SmartCooper beats C-AOL, by how much, the one-reading changes that flip it, and
    the oracle's headroom (``Oracle - C-AOL``) beside it, computed from the regime frame."""
    ap = frame[(frame.claim != MINBW_CLAIM) & (frame.metric == metric)]
    sc = ap[ap.quantity == "SmartCooper - C-AOL"]
    orc = ap[ap.quantity == "Oracle - C-AOL"]
    metric_text = METRIC_TEXT.get(metric, metric)
    if not len(sc):
        return []
    out = []
    holds = sc[sc.verdict == "holds"]
    if not len(holds):
        out.append(f"SmartCooper beats C-AOL ({metric_text}) in none of the {len(sc)} cells "
                   f"(difference {sc.value.min():+.2f} to {sc.value.max():+.2f} points).")
    else:
        top = holds.loc[holds.value.idxmax()]
        panel = tuple(top[c] for c in PANEL_COLUMNS)
        out.append(f"SmartCooper beats C-AOL ({metric_text}) in {len(holds)} of {len(sc)} cells, "
                   f"by {holds.value.min():+.2f} to {holds.value.max():+.2f} points; the largest "
                   f"at {_panel_label(panel)}, {format_value(float(top.power_mw))} mW, "
                   f"{format_value(float(top.bandwidth_mhz))} MHz.")
    panels = _panels(sc)
    count = {p: int((sc[_in_panel(sc, p)].verdict == "holds").sum()) for p in panels}
    where = [f"{_panel_label(p)} ({n} cells)" for p, n in count.items() if n]
    if where:
        out.append("The readings under which it holds somewhere: " + "; ".join(where) + ".")
    flips = []
    # the values of each panel key in order: a flip is between neighbours on that axis
    order = {i: sorted({_show(p[i]) for p in panels if not pd.isna(p[i])},
                       key=lambda x: (len(x), x) if x.replace(".", "").isdigit() else (0, x))
             for i in range(len(PANEL_COLUMNS))}
    for a, b in itertools.combinations(panels, 2):
        diff = [i for i in range(len(PANEL_COLUMNS)) if not _same(a[i], b[i])]
        if len(diff) == 1 and not pd.isna(a[diff[0]]) and not pd.isna(b[diff[0]]) and abs(
                order[diff[0]].index(_show(a[diff[0]]))
                - order[diff[0]].index(_show(b[diff[0]]))) != 1:
            continue
        if len(diff) == 1 and (count[a] > 0) != (count[b] > 0):
            on, off = (a, b) if count[a] else (b, a)
            i = diff[0]
            rest = _panel_label(tuple(np.nan if k == i else v for k, v in enumerate(on)))
            flips.append(f"{PANEL_COLUMNS[i]} {_show(on[i])} -> {_show(off[i])} at {rest}: "
                         f"{count[on]} -> 0 cells")
    if flips:
        out.append("One reading flips it: " + "; ".join(flips) + ".")
    if len(orc):
        lines = [f"The oracle's headroom ({metric_text}, Oracle - C-AOL, beside SmartCooper - "
                 f"C-AOL), by reading:"]
        for p in _panels(orc):
            o, c = orc[_in_panel(orc, p)], sc[_in_panel(sc, p)]
            lines.append(f"  - {_panel_label(p)}: Oracle {o.value.min():+.2f} to "
                         f"{o.value.max():+.2f} points (holds in "
                         f"{int((o.verdict == 'holds').sum())}/{len(o)} cells); SmartCooper "
                         f"{c.value.min():+.2f} to {c.value.max():+.2f}")
        out.append("\n".join(lines))
    return out


def _same(a, b) -> bool:
    return (pd.isna(a) and pd.isna(b)) or a == b


def _show(v) -> str:
    return format_value(v) if isinstance(v, float) else str(v)


__all__ = ["CONTRASTS", "FIGURE_METRICS", "METRICS", "METRIC_TEXT", "MINBW_CLAIM", "Contrast",
           "claim_sentences", "contrast_columns", "contrast_pairs", "judger_sentences",
           "reduction_percent", "regime_figure", "regime_frame", "verdict"]
