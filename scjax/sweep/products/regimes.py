"""The regime map (regimes.csv and its heat maps): where each of the paper's claims holds,
from the scheme comparison's paired contrasts and the minimum-bandwidth reduction
(:mod:`scjax.sweep.regimes`). Present when the comparison is a complete grid of two or more
powers and bandwidths; it runs no tasks of its own."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from scjax.sweep import regimes
from scjax.sweep.keys import format_value
from scjax.sweep.products.base import Context, ProductDefaults

__all__ = ["RegimeMap", "is_complete_grid"]


def is_complete_grid(study) -> bool:
    """The study's points are, for every combination of its other varying keys (a panel of
    the regime map, scjax.sweep.regimes), the full product of that panel's powers and
    bandwidths, with two or more bandwidths in every panel and two or more powers in one:
    each heat map of the regime map has every cell. (The product of two or more powers,
    bandwidths and the other varying keys is one such study; a union of grids, such as the
    regime sweep's timing axes at one power beside its power axis, is another.)"""
    panels: dict[tuple, list[dict]] = {}
    for p in study.points:
        panels.setdefault(tuple(format_value(p[k]) for k in study.varying), []).append(p)
    most_powers = 0
    for points in panels.values():
        distinct = [len({format_value(p[k]) for p in points}) for k in ("power", "bandwidth")]
        if distinct[1] < 2 or len(points) != distinct[0] * distinct[1]:
            return False
        most_powers = max(most_powers, distinct[0])
    return most_powers > 1


class RegimeMap(ProductDefaults):
    """The regime map (regimes.csv, its figure)."""

    name = "regimes"
    stages = ()
    options: dict = {}
    fixed_columns = ()
    outputs = ("regimes.csv", "regimes.png", "regimes.pdf")
    frames = ("regimes",)
    derived_from = ("schemes", "min_bandwidth")
    draws_figure = True
    section = False  # no section of its own: it maps the scheme comparison

    def present(self, plan) -> bool:
        schemes = plan.study(self.derived_from[0])
        return schemes is not None and is_complete_grid(schemes)

    def task_options(self, study):
        return None

    def frame(self, ctx: Context, study, rows: list) -> dict[str, pd.DataFrame]:
        return {"regimes": regimes.regime_frame(ctx.frames["contrasts"],
                                                ctx.frames.get("min_bandwidth"))}

    def write(self, plan, results, stage: Path) -> dict[str, str]:
        from scjax.sweep.writers import write_csv

        write_csv(stage / "regimes.csv", results.regimes)
        return {}

    def figures(self, plan, results) -> list:
        return [("scjax.sweep.regimes:regime_figure", (results.regimes,), {}, "regimes")]


PRODUCT = RegimeMap()
