"""Table II (markdown and LaTeX) and Table I (markdown) from the result frames.

Table II's layout (SmartCooper, Table II): one row per scheme of
:data:`scjax.allocation.SCHEMES`, in its order (No Fusion, TWD, TWF, C-AOL, SmartCooper);
a "Power (mW)" half at a fixed bandwidth and a "Bandwidth (MHz)" half at a fixed power.
The layout is read off the settings that were run: a power axis at one bandwidth gives
the power half, a bandwidth axis at one power the bandwidth half, the union of both (a
cross) gives both; any other set of settings gets one column per setting.
"""

from __future__ import annotations

import itertools

import pandas as pd

from scjax.allocation import SCHEMES
from scjax.sweep.keys import KEYS, format_value

__all__ = ["caption", "layout", "table1_markdown", "table2_latex", "table2_markdown"]

_AP_NAMES = {"ap50": "AP@0.5", "ap70": "AP@0.7", "bev_iou": "BEV vehicle IoU"}


def _metrics(frame: pd.DataFrame) -> tuple[str, ...]:
    """Table II's metrics: AP@0.5, AP@0.7, and the map-view vehicle IoU where the results
    carry it (an AP table that measured it)."""
    return ("ap50", "ap70") + (("bev_iou",) if "bev_iou" in frame.columns else ())


def _num(x: float) -> str:
    return format_value(float(x))


def _percent(ap: float) -> str:
    """AP in percent, two decimals (the tables' unit; results.csv keeps fractions)."""
    return f"{100.0 * float(ap):.2f}"


def layout(settings: list[tuple[float, float]]) -> list[tuple[str, str, tuple[float, float]]]:
    """Columns ``(group, label, (power_mw, bandwidth_mhz))`` for the settings that were run."""
    pts = sorted(set(settings))
    powers = sorted({p for p, _ in pts})
    bands = sorted({b for _, b in pts})
    power_half = lambda b0: [("Power (mW)", _num(p), (p, b0)) for p in powers if (p, b0) in pts]  # noqa: E731
    band_half = lambda p0: [("Bandwidth (MHz)", _num(b), (p0, b)) for b in bands if (p0, b) in pts]  # noqa: E731
    if len(bands) == 1:
        return power_half(bands[0])
    if len(powers) == 1:
        return band_half(powers[0])
    p_multi = [p for p in powers if sum(q == p for q, _ in pts) > 1]
    b_multi = [b for b in bands if sum(c == b for _, c in pts) > 1]
    if len(p_multi) == 1 and len(b_multi) == 1:
        p0, b0 = p_multi[0], b_multi[0]
        cross = {(p, b0) for p in powers} | {(p0, b) for b in bands}
        if set(pts) == cross:
            return power_half(b0) + band_half(p0)
    return [("Setting", f"{_num(p)} mW, {_num(b)} MHz", (p, b)) for p, b in pts]


def _blocks(frame: pd.DataFrame, varying: tuple[str, ...], meta: dict):
    """Split the frame by the values of the varying keys (beyond power and bandwidth).

    Yields ``(title, sub_frame, meta)`` with the block's own values of those keys in meta.
    """
    cols = [KEYS[k].column for k in varying]
    if not cols:
        yield "", frame, meta
        return
    for values, sub in frame.groupby(cols, sort=False):
        values = values if isinstance(values, tuple) else (values,)
        own = dict(zip(varying, values, strict=True))
        title = ", ".join(f"{k}={format_value(v)}" for k, v in own.items())
        yield title, sub, meta | own


def _cells(sub: pd.DataFrame, metric: str, cols) -> dict[str, list[str]]:
    """Each scheme's cells, the first row of ``sub`` at each column's setting ("--": none).

    One pass over the rows into a lookup: a filter of the whole frame per cell costs the
    number of settings squared."""
    first: dict[tuple, float] = {}
    for key in zip(sub.scheme, sub.power_mw, sub.bandwidth_mhz, sub[metric], strict=True):
        first.setdefault(key[:3], key[3])
    return {scheme: [_percent(first[scheme, p, b]) if (scheme, p, b) in first else "--"
                     for _, _, (p, b) in cols] for scheme in SCHEMES}


def caption(meta: dict, cols, metric: str) -> str:
    """Which AP, over what, at which fixed values."""
    groups = {g for g, _, _ in cols}
    fixed = []
    if "Power (mW)" in groups:
        b0 = next(pt[1] for g, _, pt in cols if g == "Power (mW)")
        fixed.append(f"power columns at W = {_num(b0)} MHz")
    if "Bandwidth (MHz)" in groups:
        p0 = next(pt[0] for g, _, pt in cols if g == "Bandwidth (MHz)")
        fixed.append(f"bandwidth columns at P_T = {_num(p0)} mW")
    mix = str(format_value(meta["n_cavs"])).split("+")
    scenes = (f"{mix[0]}-CAV scenes" if len(mix) == 1
              else " and ".join(str(n) for n in mix) + "-CAV scenes in equal shares")
    what = ("map-view IoU of the vehicles' occupancy over the +-50 m window, CoBEVT's"
            if metric == "bev_iou" else f"BEV boxes, IoU threshold 0.{metric[2]}")
    return (
        f"{_AP_NAMES[metric]} in % ({what}), mean over "
        f"{meta['geometries']} geometries per setting, {scenes} (CAV counts include the ego)"
        + "".join(f"; {f}" for f in fixed)
        + f". AP table: {meta['ap_table']} (sha256 {meta['ap_sha256'][:12]}), "
        f"{meta['ap_convention']} AP convention."
    )


def table2_markdown(frame: pd.DataFrame, varying: tuple[str, ...], meta: dict,
                    metrics: tuple[str, ...] | None = None) -> str:
    """Table II as markdown: one table per metric of ``metrics`` (default: AP@0.5, AP@0.7,
    and the BEV vehicle IoU where the results carry it), and per combination of other
    varying keys."""
    out = []
    for title, sub, block_meta in _blocks(frame, varying, meta):
        cols = layout(list(zip(sub.power_mw, sub.bandwidth_mhz, strict=True)))
        for metric in (metrics or _metrics(sub)):
            head = f"**Table II, {_AP_NAMES[metric]}**" + (f" ({title})" if title else "")
            out.append(head + ": " + caption(block_meta, cols, metric))
            out.append("")
            labels = [f"{lab} mW" if g == "Power (mW)" else f"{lab} MHz" if g == "Bandwidth (MHz)"
                      else lab for g, lab, _ in cols]
            out.append("| Scheme | " + " | ".join(labels) + " |")
            out.append("|---|" + "---:|" * len(cols))
            for scheme, cells in _cells(sub, metric, cols).items():
                out.append(f"| {scheme} | " + " | ".join(cells) + " |")
            out.append("")
    return "\n".join(out)


def _tex_escape(s: str) -> str:
    return s.replace("\\", r"\textbackslash{}").replace("_", r"\_").replace("%", r"\%").replace(
        "&", r"\&").replace("#", r"\#")


def table2_latex(frame: pd.DataFrame, varying: tuple[str, ...], meta: dict) -> str:
    """Table II as LaTeX ``table`` environments in the paper's layout (no extra packages)."""
    out = []
    for title, sub, block_meta in _blocks(frame, varying, meta):
        cols = layout(list(zip(sub.power_mw, sub.bandwidth_mhz, strict=True)))
        groups = [(g, len(list(items))) for g, items in itertools.groupby(cols, key=lambda c: c[0])]
        spec = "|l|" + "|".join("c" * n for _, n in groups) + "|"
        for metric in _metrics(sub):
            cap = caption(block_meta, cols, metric) + (f" Setting: {title}." if title else "")
            out.append(r"\begin{table}")
            out.append(r"\centering")
            out.append(r"\caption{" + _tex_escape(cap) + "}")
            out.append(r"\begin{tabular}{" + spec + "}")
            out.append(r"\hline")
            out.append(_tex_escape(_AP_NAMES[metric]) + " & " + " & ".join(
                rf"\multicolumn{{{n}}}{{c|}}{{\textbf{{{g}}}}}" for g, n in groups) + r" \\ \hline")
            out.append(" & " + " & ".join(rf"\textbf{{{_tex_escape(lab)}}}" for _, lab, _ in cols)
                       + r" \\ \hline")
            for scheme, cells in _cells(sub, metric, cols).items():
                out.append(rf"\textbf{{{scheme}}} & " + " & ".join(cells) + r" \\ \hline")
            out.append(r"\end{tabular}")
            out.append(r"\end{table}")
            out.append("")
    return "\n".join(out)


def table1_markdown(frame: pd.DataFrame, varying: tuple[str, ...], meta: dict) -> str:
    """Table I as markdown: rows ideal / non-ideal, columns the number of CAVs."""
    out = []
    cavs = sorted(frame.n_cavs.unique())
    for title, sub, block_meta in _blocks(frame, varying, meta):
        m = block_meta
        for metric in ("ap50", "ap70"):
            out.append(f"**Table I, {_AP_NAMES[metric]}**" + (f" ({title})" if title else "")
                       + f" in %: collaborators added by distance to the ego in {m['scene']}-CAV "
                       f"scenes; ideal = no compression, no delay; non-ideal = C-AOL allocation "
                       f"over the nearest n-1 at {_num(m['power'])} mW, "
                       f"{_num(m['bandwidth'])} MHz; {m['geometries']} geometries.")
            out.append("")
            out.append("| Condition | " + " | ".join(f"{n} CAV" + ("s" if n > 1 else "")
                                                    for n in cavs) + " |")
            out.append("|---|" + "---:|" * len(cavs))
            for cond in ("ideal", "non-ideal"):
                cells = []
                for n in cavs:
                    hit = sub[(sub.condition == cond) & (sub.n_cavs == n)]
                    cells.append(_percent(hit[metric].iloc[0]) if len(hit) else "--")
                out.append(f"| {cond} | " + " | ".join(cells) + " |")
            out.append("")
    return "\n".join(out)
