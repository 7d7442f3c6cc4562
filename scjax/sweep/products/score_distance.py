"""The score figure (Fig. 2 style, score_distance.csv): the closed-form Eq. 5 score vs
collaborator distance per setting, and the sampled collaborators of the first setting
with the pipeline's own scores and the judger's verdict."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from scjax import coverage, judger
from scjax.errors import InputError
from scjax.sweep.keys import KEYS, as_settings
from scjax.sweep.products.base import Context, ProductDefaults, column_value
from scjax.sweep.scenes import SceneCache, chunk_size, keep_mask, scene_split

__all__ = ["SCATTER_PER_SCENE", "ScoreDistance", "score_curve"]

#: Sampled collaborators per scene size in the figure.
SCATTER_PER_SCENE = 1000


def score_curve(point, max_distance: float | None, n_distances: int) -> pd.DataFrame:
    """Closed-form Eq. 5 score vs collaborator distance, in m^2 and normalised."""
    s = as_settings(point).view("score_curve")
    hi = max_distance if max_distance is not None else 1.1 * (s.d_single_m + s.d_max_m)
    dist = np.linspace(0.0, hi, n_distances)
    radii = dict(d_single_m=s.d_single_m, d_max_m=s.d_max_m)
    exact = np.asarray(coverage.exact_scores_m2(dist, **radii))
    # a lone collaborator's curve: a normalisation by the scene's best peer reads as "disk"
    norm = np.asarray(judger.normalised_score(
        exact, normalisation=judger.CURVE_NORMALISATION[s.normalisation], **radii))
    return pd.DataFrame(dict(distance_m=dist, score_m2=exact, score_norm=norm))


class ScoreDistance(ProductDefaults):
    """The score figure (score_distance.csv, its figure; no tasks)."""

    name = "score_distance"
    # The curve, and the sampled collaborators of the first setting (positions, scores and
    # the judger's verdict; their link gains are not drawn).
    stages = ("score_curve", "sampling", "scene", "judger")
    options = {"max_distance": None, "n_distances": 121}
    fixed_columns = ()
    outputs = ("score_distance.csv", "score_distance.png", "score_distance.pdf")
    frames = ("score_distance", "score_scatter")
    derived_from = ()
    draws_figure = True
    section = True

    def parse_option(self, where, name, value):
        if name == "max_distance":
            try:
                return KEYS["d_max"].parse(value)
            except InputError:
                raise InputError(f"{where}: max_distance={value!r}: must be > 0 (m)") from None
        if name == "n_distances":
            if not isinstance(value, int) or isinstance(value, bool) or not 3 <= value <= 10_001:
                raise InputError(f"{where}: n_distances={value!r}: must be an integer in "
                                 "[3, 10001]")
            return value
        raise AssertionError(name)

    def task_options(self, study):
        return None

    def frame_scenes(self, study) -> list[tuple]:
        """The first chunk of each scene size of the first setting (the scatter's)."""
        first = as_settings(study.points[0])
        return [SceneCache.signature(first, n_cavs, 0, chunk_size(first))
                for n_cavs, _ in scene_split(first.n_geometries, first.n_cavs) if n_cavs != 1]

    def frame(self, ctx: Context, study, rows: list) -> dict[str, pd.DataFrame]:
        """Exact score curve per setting, and the sampled collaborators of the first setting
        (their scores are the pipeline's own, Monte Carlo unless ``coverage=exact``)."""
        curves = []
        for values in study.points:
            c = score_curve(values, study.options["max_distance"], study.options["n_distances"])
            for k in study.varying:
                c.insert(0, KEYS[k].column, column_value(k, values[k]))
            curves.append(c)
        first = as_settings(study.points[0])
        judge = first.view("judger")
        scatter = []
        for n_cavs, n_geom in scene_split(first.n_geometries, first.n_cavs):
            if n_cavs == 1:
                continue
            scene, n = next(ctx.scenes.stream(first, n_cavs, n_geom))
            n = min(n, SCATTER_PER_SCENE)
            here = scene.present[:n]
            keep = keep_mask(judge, scene)[:n]
            scatter.append(pd.DataFrame(dict(
                distance_m=scene.distance_m[:n][here], score_norm=scene.score_norm[:n][here],
                n_cavs=n_cavs, kept=keep[here])))
        scat = pd.concat(scatter, ignore_index=True) if scatter else None
        return {"score_distance": pd.concat(curves, ignore_index=True), "score_scatter": scat}

    def write(self, plan, results, stage: Path) -> dict[str, str]:
        from scjax.sweep.writers import write_csv

        write_csv(stage / "score_distance.csv", results.score_distance)
        return {}

    def figures(self, plan, results) -> list:
        from scjax.coverage import peak_score_m2

        study = plan.study(self.name)
        v = study.points[0]
        return [("scjax.sweep.figures:score_distance_figure",
                 (results.score_distance.iloc[: study.options["n_distances"]],
                  results.score_scatter),
                 dict(d_single_m=v["d_single"], d_max_m=v["d_max"],
                      distance_factor=v["distance_factor"],
                      thresholds={3: v["threshold_3cav"], 4: v["threshold_4cav"]},
                      normalisation=v["normalisation"],
                      peak_distance_m=peak_score_m2(d_single_m=v["d_single"],
                                                    d_max_m=v["d_max"])[1]),
                 "score_distance")]


PRODUCT = ScoreDistance()
