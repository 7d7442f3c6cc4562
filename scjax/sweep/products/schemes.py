"""The scheme comparison (Table II, ``results.csv``): every scheme's mean AP over the same
geometries with its 95% paired bootstrap interval, the link statistics, and the paired
contrasts of :mod:`scjax.sweep.regimes` (``contrasts.csv``)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd

from scjax.allocation import SCHEMES
from scjax.sweep import regimes
from scjax.sweep.keys import KEYS, Settings
from scjax.sweep.products.base import ChunkResult, Context, Task, key_columns
from scjax.sweep.scenes import SceneChunk, chunk_size, in_turn, scene_split, task_turn
from scjax.sweep.stats import ResampleMeans, percentile_interval

__all__ = ["INTERVAL_METRICS", "LINK_COLUMNS", "METRICS", "LinkSums", "SchemeComparison", "SchemesChunk"]

#: The AP metrics of a scheme's rows (each with its interval columns).
METRICS = ("ap50", "ap70")
#: The metrics whose mean gets a bootstrap interval (``<metric>_ci_low``, ``_ci_high``).
INTERVAL_METRICS = ("ap50", "ap70")
#: The link statistics of results.csv, in order (see scjax.sweep.outputs.STATISTICS).
LINK_COLUMNS = ("mean_alpha", "mean_bits_sent_mbit", "mean_transmit_ms", "late_fraction",
                "mean_age_ms", "fused_fraction", "bandwidth_used_mhz")


@dataclasses.dataclass(frozen=True)
class LinkSums:
    """One chunk's sums of the link statistics of one scheme (its valid geometries)."""

    alpha: float = 0.0
    age_s: float = 0.0
    transmit_s: float = 0.0
    bits: float = 0.0
    bandwidth_hz: float = 0.0
    fused: int = 0
    sent: int = 0
    late: int = 0
    links: int = 0
    geometries: int = 0

    @classmethod
    def of(cls, res: dict, present: np.ndarray, n: int) -> LinkSums:
        """The sums of a delivery ``res`` (``[c, K]`` each) over its first ``n`` geometries."""
        f, t = res["fused"][:n], res["transmits"][:n]
        return cls(alpha=float(np.sum(res["alpha"][:n], where=f)),
                   age_s=float(np.sum(res["age_s"][:n], where=f)),
                   transmit_s=float(np.sum(res["transmit_time_s"][:n], where=t)),
                   bits=float(np.sum(res["bits_sent"][:n], where=t)),
                   bandwidth_hz=float(np.sum(res["bandwidth_hz"][:n])),
                   fused=int(f.sum()), sent=int(t.sum()), late=int(res["late"][:n].sum()),
                   links=int(present[:n].sum()), geometries=n)

    def __add__(self, other: LinkSums) -> LinkSums:
        """Running sums (chunks in order: float sums are not associative)."""
        return LinkSums(*(getattr(self, f.name) + getattr(other, f.name)
                          for f in dataclasses.fields(self)))

    def row(self) -> dict:
        nan = float("nan")
        return dict(
            mean_alpha=self.alpha / self.fused if self.fused else nan,
            mean_bits_sent_mbit=self.bits / self.sent / 1e6 if self.sent else nan,
            mean_transmit_ms=1e3 * self.transmit_s / self.sent if self.sent else nan,
            late_fraction=self.late / self.sent if self.sent else nan,
            mean_age_ms=1e3 * self.age_s / self.fused if self.fused else nan,
            fused_fraction=self.fused / self.links if self.links else nan,
            bandwidth_used_mhz=self.bandwidth_hz / self.geometries / 1e6,
        )


@dataclasses.dataclass(frozen=True)
class SchemesChunk(ChunkResult):
    """One chunk of the comparison: per scheme, ``[n_valid]`` per-geometry AP by metric
    (``ap[metric][scheme]``) and the link statistics' sums."""

    ap: dict[str, dict[str, np.ndarray]]
    links: dict[str, LinkSums]

    def to_tree(self) -> dict:
        return dict(ap=self.ap, links={k: dataclasses.asdict(v) for k, v in self.links.items()})

    @classmethod
    def from_tree(cls, tree: dict) -> SchemesChunk:
        return cls(tree["ap"], {k: LinkSums(**v) for k, v in tree["links"].items()})


class _Reduction:
    """One setting's comparison, reduced chunk by chunk in the tasks' order: the link
    statistics, the per-geometry AP (kept for the means) and the bootstrap, whose resampling
    of each tile of geometries runs as soon as the tile's chunks are in
    (:class:`~scjax.sweep.stats.ResampleMeans`), while later chunks are still computed.
    The bytes are those of reducing every chunk at the end.

    The resampled columns: the schemes' AP of the first metric of
    :data:`INTERVAL_METRICS`, the contrasts, then the schemes' AP of the other metrics."""

    def __init__(self, s: Settings, schemes: tuple[str, ...], tasks: list[Task]):
        self.s, self.schemes = s, schemes
        self.stats = {name: LinkSums() for name in schemes}
        self.ap: dict[str, list[np.ndarray]] = {m: [] for m in METRICS}
        one = np.zeros((1, len(schemes)))
        self.n_contrasts = len(regimes.contrast_columns(dict.fromkeys(METRICS, one), schemes))
        boot = s.view("bootstrap")
        self.boot = ResampleMeans(sum(t.n_valid for t in tasks),
                                  len(INTERVAL_METRICS) * len(schemes) + self.n_contrasts,
                                  bootstrap_resamples=boot.bootstrap_resamples, seed=boot.seed)

    def _columns(self, ap: dict, diffs: dict) -> list:
        first, *rest = INTERVAL_METRICS
        return [ap[first], *diffs.values(), *(ap[m] for m in rest)]

    def _index(self, metric: str, j: int) -> int:
        """The resampled column of scheme ``j``'s ``metric``."""
        i = INTERVAL_METRICS.index(metric)
        n = len(self.schemes)
        return j if i == 0 else n + self.n_contrasts + (i - 1) * n + j

    def add(self, chunk: SchemesChunk) -> None:
        for name in self.schemes:
            self.stats[name] = self.stats[name] + chunk.links[name]
        ap = {m: np.stack([chunk.ap[m][name] for name in self.schemes], axis=1)
              for m in METRICS}
        diffs = regimes.contrast_columns(ap, self.schemes)
        self.boot.add(np.column_stack(self._columns(ap, diffs)))
        for m in ap:  # the contrasts are not kept: rows() takes them again from these
            self.ap[m].append(ap[m])

    def rows(self) -> tuple[list[dict], list[dict]]:
        """The setting's rows of results.csv and contrasts.csv (every chunk added)."""
        ap = {m: np.concatenate(self.ap[m]) for m in METRICS}
        diffs = regimes.contrast_columns(ap, self.schemes)
        boot = self.s.view("bootstrap")
        low, high = percentile_interval(self.boot.means(), ci_level=boot.ci_level)
        rows = []
        for j, scheme in enumerate(self.schemes):
            row = dict(scheme=scheme)
            row.update({m: float(ap[m][:, j].mean()) for m in METRICS})
            for m in INTERVAL_METRICS:
                row[f"{m}_ci_low"] = float(low[self._index(m, j)])
                row[f"{m}_ci_high"] = float(high[self._index(m, j)])
            rows.append(row | self.stats[scheme].row())
        contrasts = []
        for j, ((contrast, metric), d) in enumerate(diffs.items(), start=len(self.schemes)):
            contrasts.append(dict(contrast=contrast, metric=metric, difference=float(d.mean()),
                                  ci_low=float(low[j]), ci_high=float(high[j])))
        return rows, contrasts


class SchemeComparison:
    """The scheme comparison: one row per scheme and setting (results.csv, Table II)."""

    name = "schemes"
    stages = ("sampling", "scene", "channel", "judger", "allocation", "delivery", "ap_table",
              "bootstrap")
    options: dict = {}
    fixed_columns = ("power", "bandwidth")
    outputs = ("results.csv", "results.parquet", "table2.md", "table2.tex", "contrasts.csv")
    frames = ("results", "contrasts")
    derived_from = ()
    draws_figure = False
    section = True

    def parse_option(self, where, name, value):
        raise AssertionError(name)

    def check(self, study) -> None:
        pass

    def present(self, plan) -> bool:
        return plan.study(self.name) is not None

    def task_options(self, study) -> tuple:
        return tuple(SCHEMES)

    def tasks(self, ctx: Context, s: Settings, options: tuple) -> list[Task]:
        size = chunk_size(s)
        sha = ctx.stages.table_sha256(s.ap_table)
        return [Task(self.name, s, n_cavs, i, size, min(size, n_geom - i * size), options, sha)
                for n_cavs, n_geom in scene_split(s.n_geometries, s.n_cavs)
                for i in range(-(-n_geom // size))]

    def chunk(self, ctx: Context, task: Task, scene: SceneChunk) -> SchemesChunk:
        s, n, stages = task.settings, task.n_valid, ctx.stages
        keep = stages.keep(s, scene)
        ap = {m: dict.fromkeys(task.options) for m in METRICS}  # filled in the task's turn
        sums = dict.fromkeys(task.options)
        for name in in_turn(tuple(task.options), task_turn(task.n_cavs, task.chunk_index)):
            res = stages.delivered(s, name, scene, keep)
            for m, values in zip(METRICS, stages.predict(s, scene, res), strict=True):
                ap[m][name] = values[:n]
            sums[name] = LinkSums.of(res, scene.present, n)
        return SchemesChunk(ap, sums)

    def decode(self, tree: dict) -> SchemesChunk:
        return SchemesChunk.from_tree(tree)

    def reduction(self, ctx: Context, s: Settings, options: tuple, tasks: list[Task]):
        return _Reduction(s, options, tasks)

    def frame(self, ctx: Context, study, rows: list) -> dict[str, pd.DataFrame]:
        """results.csv's frame, and the paired contrasts of every setting."""
        out, contrasts = [], []
        for values, (point_rows, point_contrasts) in zip(study.points, rows, strict=True):
            cols = key_columns(study.columns, values)
            out += [cols | row for row in point_rows]
            contrasts += [cols | row for row in point_contrasts]
        key_names = [KEYS[k].column for k in study.columns]
        cols = ["scheme", *key_names, *METRICS,
                *(f"{m}_ci_{end}" for m in INTERVAL_METRICS for end in ("low", "high")), *LINK_COLUMNS]
        cframe = pd.DataFrame(contrasts, columns=["contrast", "metric", *key_names,
                                                  "difference", "ci_low", "ci_high"])
        return {"results": pd.DataFrame(out)[cols], "contrasts": cframe}

    def write(self, plan, results, stage: Path) -> dict[str, str]:
        from scjax.sweep import tables
        from scjax.sweep.writers import table_meta, write_csv, write_parquet, write_text

        study = plan.study(self.name)
        write_csv(stage / "results.csv", results.results)
        write_parquet(stage / "results.parquet", results.results)
        meta = table_meta(results, study.points[0])
        md = tables.table2_markdown(results.results, study.varying, meta)
        write_text(stage / "table2.md", md)
        write_text(stage / "table2.tex", tables.table2_latex(results.results, study.varying, meta))
        write_csv(stage / "contrasts.csv", results.contrasts)
        return {"table2": md}

    def figures(self, plan, results) -> list:
        return []


PRODUCT = SchemeComparison()
