"""The minimum required bandwidth vs power (min_bandwidth.csv and its figure): each
scheme's least total bandwidth per geometry under both readings
(:data:`scjax.allocation.MIN_BANDWIDTH_READINGS`), summarised over the feasible geometries,
and the judger's reduction against the scheme without it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd

from scjax.allocation import MIN_BANDWIDTH_READINGS, SCHEMES
from scjax.errors import InputError
from scjax.sweep.keys import KEYS, Settings, format_value
from scjax.sweep.products.base import (
    ChunkResult,
    Context,
    ProductDefaults,
    Task,
    key_columns,
    scene_tasks,
)
from scjax.sweep.scenes import SceneChunk, in_turn, task_turn
from scjax.sweep.stats import quantile_over_geometries

__all__ = ["COLUMNS", "MinBandwidth", "MinBandwidthChunk", "need_summary",
           "paired_reduction_pct"]

#: The statistic columns of min_bandwidth.csv (after the scheme, keys and reading).
COLUMNS = ("min_bandwidth_mhz", "q25_mhz", "q75_mhz", "infeasible_fraction",
           "reduction_vs_caol_pct")


def _judged(name: str) -> str | None:
    """The scheme that is ``name`` without its judger (same rules, judger off), if any:
    SmartCooper's reduction is against it (C-AOL)."""
    spec = SCHEMES[name]
    if not spec.uses_judger:
        return None
    return next((other for other, o in SCHEMES.items() if not o.uses_judger
                 and dataclasses.replace(o, name=spec.name, uses_judger=True) == spec), None)


@dataclasses.dataclass(frozen=True)
class MinBandwidthChunk(ChunkResult):
    """One chunk: ``need_hz[reading][scheme]`` ``[n_valid]`` least total bandwidth, Hz
    (``inf``: infeasible)."""

    need_hz: dict[str, dict[str, np.ndarray]]


def need_summary(w_hz: np.ndarray, q: float) -> dict:
    """The statistics of per-geometry minimum bandwidths (Hz; ``inf``: infeasible) over the
    feasible geometries, in MHz (NaN when none is feasible)."""
    finite = w_hz[np.isfinite(w_hz)]
    stat = (lambda p: quantile_over_geometries(finite, p) / 1e6) if finite.size else (
        lambda p: float("nan"))
    return dict(min_bandwidth_mhz=stat(q), q25_mhz=stat(0.25), q75_mhz=stat(0.75),
                infeasible_fraction=float(np.mean(~np.isfinite(w_hz))) if w_hz.size else 0.0)


def paired_reduction_pct(better_hz: np.ndarray, base_hz: np.ndarray, q: float) -> float:
    """``100 (1 - Q(better) / Q(base))`` with Q the ``q``-quantile over the geometries where
    both are finite (NaN when there are none or the base's is 0)."""
    both = np.isfinite(better_hz) & np.isfinite(base_hz)
    if not both.any():
        return float("nan")
    b = quantile_over_geometries(base_hz[both], q)
    return float(100.0 * (1.0 - quantile_over_geometries(better_hz[both], q) / b)) if b > 0 \
        else float("nan")


class _Reduction:
    def __init__(self, s: Settings, schemes: tuple[str, ...]):
        self.s, self.schemes = s, schemes
        self.need = {r: {name: [] for name in schemes} for r in MIN_BANDWIDTH_READINGS}

    def add(self, chunk: MinBandwidthChunk) -> None:
        for r, by in self.need.items():
            for name, parts in by.items():
                parts.append(chunk.need_hz[r][name])

    def rows(self) -> list[dict]:
        q = self.s.view("min_bandwidth").min_bandwidth_quantile
        rows = []
        for reading, by in self.need.items():
            w = {name: np.concatenate(parts) for name, parts in by.items()}
            for name in self.schemes:
                base = _judged(name)
                red = (paired_reduction_pct(w[name], w[base], q) if base in w
                       else float("nan"))
                rows.append(dict(scheme=name, reading=reading, **need_summary(w[name], q),
                                 reduction_vs_caol_pct=red))
        return rows


class MinBandwidth(ProductDefaults):
    """The minimum-bandwidth study (min_bandwidth.csv, its figure)."""

    name = "min_bandwidth"
    stages = ("sampling", "scene", "channel", "judger", "min_bandwidth")
    options = {"schemes": tuple(name for name, s in SCHEMES.items() if s.fuses)}
    fixed_columns = ("power",)
    outputs = ("min_bandwidth.csv", "min_bandwidth.png", "min_bandwidth.pdf")
    frames = ("min_bandwidth",)
    derived_from = ()
    draws_figure = True
    section = True

    def parse_option(self, where, name, value):
        if name == "schemes":
            if not isinstance(value, list) or not value or any(v not in SCHEMES for v in value):
                raise InputError(f"{where}: schemes={value!r}: must be a list of "
                                 f"{', '.join(SCHEMES)}")
            return tuple(s for s in SCHEMES if s in value)
        raise AssertionError(name)

    def task_options(self, study) -> tuple:
        return tuple(study.options["schemes"])

    def tasks(self, ctx: Context, s: Settings, options: tuple) -> list[Task]:
        return scene_tasks(self.name, s, options)

    def chunk(self, ctx: Context, task: Task, scene: SceneChunk) -> MinBandwidthChunk:
        s, n, stages = task.settings, task.n_valid, ctx.stages
        keep = stages.keep(s, scene)
        need = {r: dict.fromkeys(task.options) for r in MIN_BANDWIDTH_READINGS}
        for name in in_turn(tuple(task.options), task_turn(task.n_cavs, task.chunk_index)):
            for reading in MIN_BANDWIDTH_READINGS:
                need[reading][name] = stages.min_bandwidth_hz(s, name, scene, keep, reading)[:n]
        return MinBandwidthChunk(need)

    def decode(self, tree: dict) -> MinBandwidthChunk:
        return MinBandwidthChunk.from_tree(tree)

    def reduction(self, ctx: Context, s: Settings, options: tuple, tasks: list[Task]):
        return _Reduction(s, options)

    def frame(self, ctx: Context, study, rows: list) -> dict[str, pd.DataFrame]:
        out = []
        for values, point_rows in zip(study.points, rows, strict=True):
            out += [key_columns(study.columns, values) | row for row in point_rows]
        cols = ["scheme", *(KEYS[k].column for k in study.columns), "reading", *COLUMNS]
        return {"min_bandwidth": pd.DataFrame(out)[cols]}

    def write(self, plan, results, stage: Path) -> dict[str, str]:
        from scjax.sweep.writers import write_csv

        write_csv(stage / "min_bandwidth.csv", results.min_bandwidth)
        return {}

    def figures(self, plan, results) -> list:
        study = plan.study(self.name)
        frame = results.min_bandwidth
        q = study.points[0]["min_bandwidth_quantile"]
        stat = ("median" if q == 0.5 else f"{100 * q:g}th percentile" if q < 1 else "maximum"
                ) + " over feasible geometries"
        extra = ""
        if study.varying:  # the figure shows the first setting of the other varying keys
            first = {KEYS[k].column: frame[KEYS[k].column].iloc[0] for k in study.varying}
            for col, val in first.items():
                frame = frame[frame[col] == val]
            extra = ", ".join(f"{c}={format_value(v)}" for c, v in first.items())
        if frame.power_mw.nunique() <= 1:
            return []
        return [("scjax.sweep.figures:min_bandwidth_figure", (frame,),
                 dict(statistic=stat, title_extra=extra), "min_bandwidth")]


PRODUCT = MinBandwidth()
