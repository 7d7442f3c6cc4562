"""The judger's thresholds fitted honestly (beyond the paper, ``--sweep judger_fit``):
``threshold_3cav``, ``threshold_4cav`` and ``distance_factor`` chosen by grid search on the
setting's seed (:func:`scjax.judger_fit.fit`: the highest mean SmartCooper AP@0.7), then
reported on a disjoint seed (the option ``report_seed``, default the seed + 1) beside the
paper's thresholds: SmartCooper's AP and the paired contrasts SmartCooper - C-AOL and
Oracle - C-AOL with their intervals (``judger_fit.csv``); the fit seed's mean AP@0.7 at
every grid point (``judger_fit_grid.csv``).

A fit task is one chunk of the fit seed's scenes: every collaborator subset's predicted
AP@0.7 (:func:`scjax.sweep.judgers.oracle_delivery`) and the judger's inputs. The report
runs the scheme comparison's own tasks (:mod:`.schemes`) at the report seed, serially,
once the fit is known.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd

from scjax import judger_fit
from scjax.errors import InputError
from scjax.sweep import judgers
from scjax.sweep.keys import KEYS, Settings
from scjax.sweep.products import schemes
from scjax.sweep.products.base import (
    ChunkResult,
    Context,
    ProductDefaults,
    Task,
    key_columns,
    scene_tasks,
)
from scjax.sweep.scenes import SceneChunk
from scjax.sweep.stages import nothing_fused

__all__ = ["FIT_KEYS", "JudgerFit", "JudgerFitChunk"]

#: The judger's keys a fit chooses.
FIT_KEYS = ("threshold_3cav", "threshold_4cav", "distance_factor")
#: The contrasts judger_fit.csv reports on the report seed.
REPORTED = ("smartcooper_vs_caol", "oracle_vs_caol")


@dataclasses.dataclass(frozen=True)
class JudgerFitChunk(ChunkResult):
    """One chunk of the fit seed: its valid scenes' judger inputs (``[n, K]``) and every
    subset's predicted AP@0.7 (``[2^(n_cavs - 1), n]``)."""

    n_cavs: int
    score_norm: np.ndarray
    distance_m: np.ndarray
    present: np.ndarray
    ap70_subsets: np.ndarray


class _Reduction:
    def __init__(self, ctx: Context, s: Settings, report_seed: int):
        self.ctx, self.s, self.report_seed = ctx, s, report_seed
        self.parts: dict[int, list[JudgerFitChunk]] = {}

    def add(self, chunk: JudgerFitChunk) -> None:
        self.parts.setdefault(chunk.n_cavs, []).append(chunk)

    def _report(self, params: dict) -> tuple[dict, list[dict]]:
        """The scheme comparison at the report seed under ``params`` (serially)."""
        s = dataclasses.replace(self.s, seed=self.report_seed, **params)
        product = schemes.PRODUCT
        tasks = product.tasks(self.ctx, s, schemes.SCHEME_ROWS)
        red = product.reduction(self.ctx, s, schemes.SCHEME_ROWS, tasks)
        for t in tasks:
            red.add(product.chunk(self.ctx, t, self.ctx.scenes.get(t.settings, t.n_cavs,
                                                                   t.chunk_index, t.size)))
        rows, contrasts, _ = red.rows()
        return next(r for r in rows if r["scheme"] == judgers.BASE), contrasts

    def rows(self) -> tuple[list[dict], list[tuple]]:
        scenes = [judger_fit.FitScenes(
            n, *(np.concatenate([getattr(c, f) for c in cs], axis=-1 if f == "ap70_subsets"
                                else 0) for f in ("score_norm", "distance_m", "present",
                                                  "ap70_subsets")))
            for n, cs in sorted(self.parts.items())]
        d_max_m = self.s.d_max_m
        fit = judger_fit.fit(scenes, d_max_m=d_max_m)
        total = sum(sc.present.shape[0] for sc in scenes)
        out = []
        for which, params in (("paper", {k: getattr(self.s, k) for k in FIT_KEYS}),
                              ("fitted", {k: fit[k] for k in FIT_KEYS})):
            fit_ap = sum(float(judger_fit.judger_ap(sc, d_max_m=d_max_m, **params).sum())
                         for sc in scenes) / total
            smart, contrasts = self._report(params)
            row = dict(judger=which, **params, fit_seed=self.s.seed,
                       report_seed=self.report_seed, fit_ap70=fit_ap,
                       report_ap50=smart["ap50"], report_ap70=smart["ap70"])
            for c in contrasts:
                if c["contrast"] in REPORTED:
                    tag = f"{c['contrast']}_{c['metric']}"
                    row |= {tag: c["difference"], f"{tag}_ci_low": c["ci_low"],
                            f"{tag}_ci_high": c["ci_high"]}
            out.append(row)
        return out, fit["grid"]


class JudgerFit(ProductDefaults):
    """judger_fit.csv and judger_fit_grid.csv."""

    name = "judger_fit"
    stages = ("sampling", "scene", "channel", "judger", "allocation", "delivery", "ap_table",
              "bootstrap")
    options = {"report_seed": None}  # None: the fit seed + 1
    fixed_columns = ("power", "bandwidth")
    outputs = ("judger_fit.csv", "judger_fit_grid.csv")
    frames = ("judger_fit", "judger_fit_grid")
    derived_from = ()
    draws_figure = False
    section = True

    def parse_option(self, where, name, value):
        if name == "report_seed":
            try:
                return KEYS["seed"].parse(value)
            except InputError:
                raise InputError(f"{where}: report_seed={value!r}: must be a seed (an integer "
                                 "in [0, 2^31 - 1])") from None
        raise AssertionError(name)

    def check(self, study) -> None:
        for p in study.points:
            if study.options["report_seed"] == p["seed"]:
                raise InputError(f"judger_fit: report_seed={p['seed']}: must differ from the "
                                 "seed the thresholds are fitted on")

    def task_options(self, study) -> tuple:
        return (study.options["report_seed"],)

    def tasks(self, ctx: Context, s: Settings, options: tuple) -> list[Task]:
        return scene_tasks(self.name, s, options, ctx.stages.table_sha256(s.ap_table),
                           min_cavs=2)

    def chunk(self, ctx: Context, task: Task, scene: SceneChunk) -> JudgerFitChunk:
        s, n, stages = task.settings, task.n_valid, ctx.stages
        best = judgers.oracle_delivery(
            scene.present, scene.n_cavs - 1,
            lambda mask: stages.delivered(s, judgers.BASE, scene, mask),
            lambda runs: stages.predict_stacked(s, scene, runs), lambda: nothing_fused(scene))
        return JudgerFitChunk(scene.n_cavs, scene.score_norm[:n], scene.distance_m[:n],
                              scene.present[:n], best["ap70_subsets"][:, :n])

    def decode(self, tree: dict) -> JudgerFitChunk:
        return JudgerFitChunk.from_tree(tree)

    def reduction(self, ctx: Context, s: Settings, options: tuple, tasks: list[Task]):
        report = options[0]
        return _Reduction(ctx, s, s.seed + 1 if report is None else report)

    def frame(self, ctx: Context, study, rows: list) -> dict[str, pd.DataFrame]:
        out, grids = [], []
        for values, (point_rows, grid) in zip(study.points, rows, strict=True):
            cols = key_columns(study.columns, values)
            out += [cols | r for r in point_rows]
            grids += [cols | dict(zip(("distance_factor", "threshold_3cav", "threshold_4cav",
                                       "fit_ap70"), g, strict=True)) for g in grid]
        return {"judger_fit": pd.DataFrame(out), "judger_fit_grid": pd.DataFrame(grids)}

    def write(self, plan, results, stage: Path) -> dict[str, str]:
        from scjax.sweep.writers import write_csv

        write_csv(stage / "judger_fit.csv", results.judger_fit)
        write_csv(stage / "judger_fit_grid.csv", results.judger_fit_grid)
        return {}

    def figures(self, plan, results) -> list:
        return []


PRODUCT = JudgerFit()
