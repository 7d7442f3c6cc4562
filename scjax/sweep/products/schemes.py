"""The scheme comparison (Table II, ``results.csv``): every scheme's mean AP over the same
geometries with its 95% paired bootstrap interval, the link statistics, the paired
contrasts of :mod:`scjax.sweep.regimes` (``contrasts.csv``) and where the time goes by
distance (``links.csv``, :mod:`scjax.sweep.links`). Under an AP table that has the
map-view vehicle IoU (``APTable.metrics``), each row also carries ``bev_iou`` with its
interval (:data:`BEV_COLUMNS`); under one without, the rows are what they always were.

The rows are :data:`SCHEME_ROWS`: the paper's schemes (:data:`scjax.allocation.SCHEMES`),
then the oracle judger (beyond the paper, :mod:`scjax.sweep.judgers`), which is a row of
results.csv, contrasts.csv and the regime map but not of Table II. It is not an entry of
``SCHEMES``: its choice of collaborators reads the AP table, which no allocation stage
does (it runs SmartCooper's rule over the subset it picks)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd

from scjax import oracle
from scjax.allocation import SCHEMES
from scjax.ap_table.table import ClampCount
from scjax.sweep import judgers, regimes
from scjax.sweep.keys import KEYS, Settings
from scjax.sweep.links import COLUMNS as LINK_BIN_COLUMNS
from scjax.sweep.links import LinkBins
from scjax.sweep.products.base import (
    ChunkResult,
    Context,
    ProductDefaults,
    Task,
    key_columns,
    scene_tasks,
)
from scjax.sweep.scenes import SceneChunk, in_turn, task_turn
from scjax.sweep.stages import nothing_fused
from scjax.sweep.stats import percentile_interval, resample_means_for

__all__ = ["BEV_COLUMNS", "EVERYONE", "INTERVAL_METRICS", "LINK_COLUMNS", "METRICS",
           "SCHEME_ROWS", "LinkSums", "SchemeComparison", "SchemesChunk"]

#: The rows of the comparison: the paper's schemes, then the oracle judger.
SCHEME_ROWS = (*SCHEMES, judgers.ORACLE)


def _everyone() -> str | None:
    """The scheme that is the oracle's base rule without its judger (C-AOL): its delivery
    is the oracle's subset that keeps every collaborator, the same kernel on the same inputs
    (an absent slot has no gain, so the mask of the present ones changes nothing), hence
    the same bits."""
    base = SCHEMES[judgers.BASE]
    return next((name for name, spec in SCHEMES.items() if not spec.uses_judger
                 and dataclasses.replace(spec, name=base.name, uses_judger=True) == base), None)


#: The scheme whose delivery and AP are the oracle's subset of every collaborator.
EVERYONE = _everyone()

#: The AP metrics of a scheme's rows (each with its interval columns).
METRICS = ("ap50", "ap70")
#: The metrics whose mean gets a bootstrap interval (``<metric>_ci_low``, ``_ci_high``).
INTERVAL_METRICS = ("ap50", "ap70")
#: The map-view vehicle IoU's columns, after the AP's, where the table has it.
BEV_COLUMNS = ("bev_iou", "bev_iou_ci_low", "bev_iou_ci_high")
#: The link statistics of results.csv, in order (see scjax.sweep.outputs.STATISTICS).
LINK_COLUMNS = ("mean_alpha", "mean_bits_sent_mbit", "median_transmit_ms", "late_fraction",
                "median_age_ms", "fused_fraction", "bandwidth_used_mhz")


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

    def row(self, medians: dict) -> dict:
        """The link statistics; ``medians``: :meth:`LinkBins.medians` of the same links (a
        median, not a mean: one link of near-zero capacity takes hours)."""
        nan = float("nan")
        return dict(
            mean_alpha=self.alpha / self.fused if self.fused else nan,
            mean_bits_sent_mbit=self.bits / self.sent / 1e6 if self.sent else nan,
            median_transmit_ms=medians["median_transmit_ms"],
            late_fraction=self.late / self.sent if self.sent else nan,
            median_age_ms=medians["median_age_ms"],
            fused_fraction=self.fused / self.links if self.links else nan,
            bandwidth_used_mhz=self.bandwidth_hz / self.geometries / 1e6,
        )


@dataclasses.dataclass(frozen=True)
class SchemesChunk(ChunkResult):
    """One chunk of the comparison: per scheme, ``[n_valid]`` per-geometry AP by metric
    (``ap[metric][scheme]``; ``bev_iou`` too where the table has it), the link statistics'
    sums, the links' part of the per-distance-bin summary (``bins[scheme]``:
    :class:`~scjax.sweep.links.LinkBins`' compact arrays) and the chunk's
    :class:`~scjax.ClampCount` over every scheme (as a dict; empty: none counted)."""

    ap: dict[str, dict[str, np.ndarray]]
    links: dict[str, LinkSums]
    bins: dict[str, dict[str, np.ndarray]]
    clamped: dict = dataclasses.field(default_factory=dict)

    def to_tree(self) -> dict:
        return dict(ap=self.ap, links={k: dataclasses.asdict(v) for k, v in self.links.items()},
                    bins=self.bins, clamped=self.clamped)

    @classmethod
    def from_tree(cls, tree: dict) -> SchemesChunk:
        return cls(tree["ap"], {k: LinkSums(**v) for k, v in tree["links"].items()},
                   tree["bins"], dict(tree.get("clamped") or {}))


class _Reduction:
    """One setting's comparison, reduced chunk by chunk in the tasks' order: the link
    statistics, the per-geometry AP (kept for the means) and the bootstrap, whose resampling
    of each tile of geometries runs as soon as the tile's chunks are in
    (:class:`~scjax.sweep.stats.ResampleMeans`), while later chunks are still computed.
    The bytes are those of reducing every chunk at the end.

    The resampled columns: the schemes' AP of the first metric of
    :data:`INTERVAL_METRICS`, the AP contrasts, the schemes' AP of the other metrics, and
    where the table has it their BEV IoU and the BEV IoU contrasts last (so that a table
    with the column leaves every AP column where it was). The contrasts are taken under
    every metric the setting has (:data:`scjax.sweep.regimes.METRICS`)."""

    def __init__(self, ctx: Context, s: Settings, schemes: tuple[str, ...], tasks: list[Task]):
        self.ctx, self.s, self.schemes = ctx, s, schemes
        bev = "bev_iou" in ctx.stages.metrics(s)
        self.metrics = METRICS + (("bev_iou",) if bev else ())
        self.interval = INTERVAL_METRICS + (("bev_iou",) if bev else ())
        self.stats = {name: LinkSums() for name in schemes}
        self.bins = {name: LinkBins() for name in schemes}
        self.ap: dict[str, list[np.ndarray]] = {m: [] for m in self.metrics}
        self.contrasts = tuple(regimes.contrast_pairs(schemes, self.metrics))
        self.columns = self._layout()
        boot = s.view("bootstrap")
        self.boot = resample_means_for(boot, sum(t.n_valid for t in tasks), len(self.columns))

    def _layout(self) -> dict[tuple, int]:
        """Each resampled column's place: ``("scheme", metric, j)`` and ``("contrast",
        name, metric)`` -> its index in the matrix."""
        first, *rest = self.interval
        n = range(len(self.schemes))
        order = [("scheme", first, j) for j in n]
        order += [("contrast", *c) for c in self.contrasts if c[1] != "bev_iou"]
        order += [("scheme", m, j) for m in rest for j in n]
        order += [("contrast", *c) for c in self.contrasts if c[1] == "bev_iou"]
        return {key: i for i, key in enumerate(order)}

    def _matrix(self, ap: dict, diffs: dict) -> np.ndarray:
        cols = [ap[key[1]][:, key[2]] if key[0] == "scheme" else diffs[key[1:]]
                for key in self.columns]
        return np.column_stack(cols)

    def add(self, chunk: SchemesChunk) -> None:
        for name in self.schemes:
            self.stats[name] = self.stats[name] + chunk.links[name]
            self.bins[name].parts.append(chunk.bins[name])
        ap = {m: np.stack([chunk.ap[m][name] for name in self.schemes], axis=1)
              for m in self.metrics}
        diffs = regimes.contrast_columns(ap, self.schemes)
        self.boot.add(self._matrix(ap, diffs))
        for m in ap:  # the contrasts are not kept: rows() takes them again from these
            self.ap[m].append(ap[m])
        self.ctx.add_clamped(self.s.ap_table, chunk.clamped)

    def rows(self) -> tuple[list[dict], list[dict]]:
        """The setting's rows of results.csv and contrasts.csv (every chunk added)."""
        # the link summaries first, each scheme's link values let go once read, so that they
        # and the whole per-geometry AP arrays are never held at once (the 1M peak)
        medians, links = {}, []
        for scheme in self.schemes:
            medians[scheme] = self.bins[scheme].medians()
            links += [dict(scheme=scheme, **row) for row in self.bins[scheme].rows()]
            self.bins[scheme].parts = []
        ap = {}
        for m in self.metrics:  # the chunks' arrays let go as each metric is whole
            ap[m], self.ap[m] = np.concatenate(self.ap[m]), None
        boot = self.s.view("bootstrap")
        low, high = percentile_interval(self.boot.means(), ci_level=boot.ci_level)
        rows = []
        for j, scheme in enumerate(self.schemes):
            row = dict(scheme=scheme)
            row.update({m: float(ap[m][:, j].mean()) for m in self.metrics})
            for m in self.interval:
                row[f"{m}_ci_low"] = float(low[self.columns["scheme", m, j]])
                row[f"{m}_ci_high"] = float(high[self.columns["scheme", m, j]])
            rows.append(row | self.stats[scheme].row(medians[scheme]))
        contrasts = []
        # one difference column at a time
        for (contrast, metric), (better, base) in regimes.contrast_pairs(
                self.schemes, self.metrics).items():
            j = self.columns["contrast", contrast, metric]
            d = ap[metric][:, better] - ap[metric][:, base]
            contrasts.append(dict(contrast=contrast, metric=metric, difference=float(d.mean()),
                                  ci_low=float(low[j]), ci_high=float(high[j])))
        return rows, contrasts, links


def _judged_rows(keep: np.ndarray, present: np.ndarray, subsets: list[dict],
                 values: dict[str, np.ndarray]) -> tuple[dict, dict[str, np.ndarray]]:
    """SmartCooper's delivery and metrics of a chunk read off the oracle's subsets: each
    scene's row of the subset its judger keeps (``keep [c, K]``; ``subsets`` in
    :func:`scjax.oracle.subset_masks`' order, ``values`` ``{metric: [2^members, c]}`` their
    metrics). The same bits as delivering SmartCooper itself: its allocation, delivery and
    join are per scene and it runs the subsets' kernels on the same inputs but the mask,
    which is the same in the row read (the empty subset's zeros are what nobody sending
    delivers). Each array keeps the dtype of a delivery computed (the last subset's)."""
    idx = oracle.subset_index(keep, present)
    g = np.arange(len(idx))
    delivery = judgers.rows_of(subsets, idx, {k: np.asarray(v).dtype
                                              for k, v in subsets[-1].items()})
    return delivery, {m: v[idx, g] for m, v in values.items()}


class SchemeComparison(ProductDefaults):
    """The scheme comparison: one row per scheme and setting (results.csv, Table II)."""

    name = "schemes"
    stages = ("sampling", "scene", "channel", "judger", "allocation", "delivery", "ap_table",
              "bootstrap")
    options: dict = {}
    fixed_columns = ("power", "bandwidth")
    outputs = ("results.csv", "results.parquet", "table2.md", "table2.tex", "contrasts.csv",
               "links.csv")
    frames = ("results", "contrasts", "links")
    derived_from = ()
    draws_figure = False
    section = True

    def task_options(self, study) -> tuple:
        return SCHEME_ROWS

    def tasks(self, ctx: Context, s: Settings, options: tuple) -> list[Task]:
        return scene_tasks(self.name, s, options, ctx.stages.table_sha256(s.ap_table))

    def chunk(self, ctx: Context, task: Task, scene: SceneChunk) -> SchemesChunk:
        """Every scheme's delivery over the chunk (the oracle's: each subset's), in the
        task's turn, then every metric of all of them from the AP table in one stacked
        read (:meth:`~scjax.sweep.stages.Stages.predict_metrics_stacked`: the values of
        reading each on its own, bit for bit). Where the oracle runs, SmartCooper's
        delivery and metrics are not computed again: each scene's are those of the oracle's
        subset its judger keeps (:func:`_judged_rows`)."""
        s, n, stages = task.settings, task.n_valid, ctx.stages
        keep = stages.keep(s, scene)
        res: dict[str, dict] = {}
        subsets: list[dict] | None = None
        members = scene.n_cavs - 1
        # SmartCooper is the oracle's base rule under its judger's mask: with the oracle's
        # subsets at hand, it is read off them
        judged = (judgers.ORACLE in task.options and judgers.BASE in task.options
                  and keep is not None)
        for name in in_turn(tuple(task.options), task_turn(task.n_cavs, task.chunk_index)):
            if name in SCHEMES:
                if not (judged and name == judgers.BASE):
                    res.setdefault(name, stages.delivered(s, name, scene, keep))
                continue
            # the oracle judger, the one row that is not an allocation scheme; its subset of
            # every collaborator is C-AOL's delivery (EVERYONE)
            if EVERYONE is not None and EVERYONE not in res:
                res[EVERYONE] = stages.delivered(s, EVERYONE, scene, keep)
            subsets = judgers.subset_runs(
                scene.present, members, lambda mask: stages.delivered(s, judgers.BASE, scene, mask),
                lambda: nothing_fused(scene), res.get(EVERYONE))
        names = list(res)
        # the subsets that are not a scheme's delivery already (the last one is C-AOL's)
        extra = ([] if subsets is None else
                 subsets[:-1] if EVERYONE is not None else subsets)
        values = stages.predict_metrics_stacked(s, scene, [res[m] for m in names] + extra)
        metrics = tuple(values)
        rows = list(range(len(names), len(names) + len(extra)))  # the subsets' rows in values
        if EVERYONE is not None and subsets is not None:
            rows.append(names.index(EVERYONE))
        if judged:
            res[judgers.BASE], base_values = _judged_rows(keep, scene.present, subsets,
                                                          {m: values[m][rows] for m in metrics})
        ap = {m: dict.fromkeys(task.options) for m in metrics}
        sums = dict.fromkeys(task.options)
        bins = dict.fromkeys(task.options)
        clamped = ClampCount()
        for name in task.options:
            if judged and name == judgers.BASE:
                delivery, got = res[name], base_values
            elif name in SCHEMES:
                row = names.index(name)
                delivery = res[name]
                got = {m: values[m][row] for m in metrics}
            else:
                best = judgers.choose_delivery(scene.present, members, subsets,
                                               values["ap50"][rows], values["ap70"][rows])
                delivery = best["delivery"]
                g = np.arange(scene.present.shape[0])
                got = {m: values[m][rows][best["subset"], g] for m in metrics}
            for m in metrics:
                ap[m][name] = got[m][:n]
            sums[name] = LinkSums.of(delivery, scene.present, n)
            clamped = clamped + stages.clamped(s, delivery, n)
            bins[name] = LinkBins().part(scene.distance_m[:n], scene.present[:n],
                                         {k: np.asarray(v)[:n] for k, v in delivery.items()})
        return SchemesChunk(ap, sums, bins, dataclasses.asdict(clamped) if clamped.links else {})

    def decode(self, tree: dict) -> SchemesChunk:
        return SchemesChunk.from_tree(tree)

    def reduction(self, ctx: Context, s: Settings, options: tuple, tasks: list[Task]):
        return _Reduction(ctx, s, options, tasks)

    def frame(self, ctx: Context, study, rows: list) -> dict[str, pd.DataFrame]:
        """results.csv's frame, the paired contrasts and links.csv's frame of every setting."""
        out, contrasts, links = [], [], []
        for values, (point_rows, point_contrasts, point_links) in zip(study.points, rows,
                                                                      strict=True):
            cols = key_columns(study.columns, values)
            out += [cols | row for row in point_rows]
            contrasts += [cols | row for row in point_contrasts]
            links += [cols | row for row in point_links]
        key_names = [KEYS[k].column for k in study.columns]
        bev = list(BEV_COLUMNS) if any("bev_iou" in r for r in out) else []
        cols = ["scheme", *key_names, *METRICS,
                *(f"{m}_ci_{end}" for m in INTERVAL_METRICS for end in ("low", "high")),
                *bev, *LINK_COLUMNS]
        cframe = pd.DataFrame(contrasts, columns=["contrast", "metric", *key_names,
                                                  "difference", "ci_low", "ci_high"])
        lframe = pd.DataFrame(links, columns=["scheme", *key_names, *LINK_BIN_COLUMNS])
        return {"results": pd.DataFrame(out)[cols], "contrasts": cframe, "links": lframe}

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
        write_csv(stage / "links.csv", results.links)
        return {"table2": md}

    def figures(self, plan, results) -> list:
        return []


PRODUCT = SchemeComparison()
