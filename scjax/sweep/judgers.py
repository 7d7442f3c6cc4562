"""The sweep's judgers beyond the paper's rule: the oracle (a scheme row, ``Oracle``) and
the honest fit of the rule's thresholds (``--sweep judger_fit``).

Both read the AP of every collaborator subset of a geometry (:mod:`scjax.oracle`): the
subset's collaborators are allocated with SmartCooper's rule (C-AOL's rule over the kept
ones), delivered under the setting's timing and read from the setting's AP table, exactly
as SmartCooper is with its judger's mask. The subsets are run one at a time in the chunk's
own shape, so every one is the same compiled program as the other schemes' and a subset
equal to SmartCooper's (or C-AOL's: all of them) gives its AP bit for bit: the oracle's
AP@0.7 is at least theirs in every geometry.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from scjax import oracle

__all__ = ["BASE", "ORACLE", "oracle_delivery"]

#: The scheme row of the oracle judger, and the scheme whose rule runs over its subset.
ORACLE = "Oracle"
BASE = "SmartCooper"


def oracle_delivery(present: np.ndarray, members: int,
                    delivered: Callable[[np.ndarray], dict],
                    predict: Callable[[dict], tuple[np.ndarray, np.ndarray]],
                    nothing: Callable[[], dict]) -> dict:
    """The oracle over one chunk of scenes.

    Args:
        present: ``[c, K]`` bool, the collaborators of each scene.
        members: the most collaborators a scene of the chunk has (``n_cavs - 1``).
        delivered: ``keep [c, K] -> delivery`` (``[c, K]`` arrays: ``fused``, ``alpha``,
            ``age_s``, ... as :meth:`Runner.delivered` returns them) under :data:`BASE`'s
            rule with that judger mask.
        predict: ``delivery -> (ap50, ap70)``, ``[c]`` each, from the setting's AP table.
        nothing: the delivery of a chunk in which nobody transmits (the empty subset).

    Returns:
        ``delivery`` (the chosen subset's, per scene), ``ap50``, ``ap70`` (``[c]``),
        ``subset`` (``[c]``), ``ap70_subsets`` (``[2^members, c]``).
    """
    masks = oracle.subset_masks(present, members)
    runs = []
    for mask in masks:
        res = delivered(mask) if mask.any() else nothing()
        runs.append((res, *predict(res)))

    def evaluate(_masks):
        return (np.stack([np.asarray(r[1], np.float64) for r in runs]),
                np.stack([np.asarray(r[2], np.float64) for r in runs]))

    best = oracle.oracle(evaluate, present, members)
    g = np.arange(present.shape[0])
    chosen = {k: np.stack([np.asarray(r[0][k]) for r in runs])[best["subset"], g]
              for k in runs[0][0]}
    return dict(delivery=chosen, ap50=best["ap50"], ap70=best["ap70"], subset=best["subset"],
                ap70_subsets=best["ap70_subsets"])


def fit_scenes(runner, point) -> list:
    """The fit sample of ``point``'s setting: per scene size of its mix, the judger's inputs
    and every subset's predicted AP@0.7 (:class:`scjax.judger_fit.FitScenes`), from
    ``runner`` (a :class:`~scjax.sweep.pipeline.Runner`'s scenes, delivery and table)."""
    from scjax.judger_fit import FitScenes
    from scjax.sweep import pipeline
    from scjax.sweep.keys import as_settings

    s = as_settings(point)
    table = runner.table(s.ap_table, s.ap_convention)
    out = []
    for n_cavs, n_geom in pipeline.scene_split(s.n_geometries, s.n_cavs):
        if n_cavs == 1:
            continue  # nothing to judge
        parts = []
        for scene, n in runner.scenes(s, n_cavs, n_geom):
            def ap_of(res, scene=scene):
                return pipeline.predict(table, scene, res["fused"], res["alpha"], res["age_s"],
                                        clamp_latency=s.clamp_latency)

            best = oracle_delivery(
                scene.present, n_cavs - 1,
                lambda mask, scene=scene: runner.delivered(s, BASE, scene, mask), ap_of,
                lambda scene=scene: pipeline._nothing_fused(scene))
            parts.append((scene.score_norm[:n], scene.distance_m[:n], scene.present[:n],
                          best["ap70_subsets"][:, :n]))
        out.append(FitScenes(n_cavs, *(np.concatenate([p[i] for p in parts], axis=-1 if i == 3
                                                      else 0) for i in range(4))))
    return out


#: The judger's keys a fit chooses.
FIT_KEYS = ("threshold_3cav", "threshold_4cav", "distance_factor")


def judger_fit_rows(runner, point, *, report_seed: int, thresholds=None, factors=None
                    ) -> tuple[list[dict], list[tuple]]:
    """Fit the judger on ``point``'s seed, report on ``report_seed`` (``!= seed``).

    Returns the rows of ``judger_fit.csv`` (one for the paper's thresholds, one for the
    fitted ones: the thresholds, their mean SmartCooper AP@0.7 on the fit seed, and on the
    report seed SmartCooper's AP and the paired contrasts SmartCooper - C-AOL and
    Oracle - C-AOL with their intervals) and the fit's grid ``(factor, t3, t4, AP@0.7)``.
    """
    from scjax import judger_fit
    from scjax.errors import InputError
    from scjax.sweep.keys import as_settings

    s = as_settings(point)
    if report_seed == s.seed:
        raise InputError(f"report_seed={report_seed}: must differ from the fit seed {s.seed}")
    grid = {k: v for k, v in (("thresholds", thresholds), ("factors", factors)) if v}
    scenes = fit_scenes(runner, point)
    fit = judger_fit.fit(scenes, d_max_m=s.d_max_m, **grid)
    fitted = {k: fit[k] for k in FIT_KEYS}
    paper = {k: getattr(s, k) for k in FIT_KEYS}
    rows = []
    for which, params in (("paper", paper), ("fitted", fitted)):
        fit_ap = sum(float(judger_fit.judger_ap(sc, d_max_m=s.d_max_m, **params).sum())
                     for sc in scenes) / sum(sc.present.shape[0] for sc in scenes)
        report = dict(point, seed=report_seed, **params)
        res, contrasts, _ = runner.scheme_point(report)
        smart = next(r for r in res if r["scheme"] == BASE)
        row = dict(judger=which, **params, fit_seed=s.seed, report_seed=report_seed,
                   fit_ap70=fit_ap, report_ap50=smart["ap50"], report_ap70=smart["ap70"])
        for c in contrasts:
            if c["contrast"] in ("smartcooper_vs_caol", "oracle_vs_caol"):
                tag = f"{c['contrast']}_{c['metric']}"
                row |= {tag: c["difference"], f"{tag}_ci_low": c["ci_low"],
                        f"{tag}_ci_high": c["ci_high"]}
        rows.append(row)
    return rows, fit["grid"]
