"""The regime map (regimes.csv and its heat maps): where each of the paper's claims holds,
from the scheme comparison's paired contrasts and the minimum-bandwidth reduction
(:mod:`scjax.sweep.regimes`). Present when the comparison is a complete grid of two or more
powers and bandwidths; it runs no tasks of its own."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd

from scjax.sweep import regimes
from scjax.sweep.keys import format_value
from scjax.sweep.products.base import Context

__all__ = ["RegimeMap", "is_complete_grid"]


def is_complete_grid(study) -> bool:
    """The study's points are the full product of two or more powers, two or more
    bandwidths and its other varying keys: a regime map of it has every cell."""
    cols = ("power", "bandwidth", *study.varying)
    distinct = [len({format_value(p[k]) for p in study.points}) for k in cols]
    return distinct[0] > 1 and distinct[1] > 1 and len(study.points) == math.prod(distinct)


class RegimeMap:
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

    def parse_option(self, where, name, value):
        raise AssertionError(name)

    def check(self, study) -> None:
        pass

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
