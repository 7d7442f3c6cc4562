"""Table I: the mean AP as collaborators are added by distance (the nearest ``n - 1`` of
the largest scenes), under an ideal channel (every one fused uncompressed, no delay) and
the real one (C-AOL's allocation and delivery)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd

from scjax.ap_table.table import ClampCount
from scjax.errors import InputError
from scjax.geometry import MAX_CAVS
from scjax.sweep.keys import KEYS, Settings
from scjax.sweep.products.base import (
    ChunkResult,
    Context,
    ProductDefaults,
    Task,
    column_value,
)
from scjax.sweep.scenes import SceneChunk, chunk_size
from scjax.sweep.stages import nothing_fused

__all__ = ["CONDITIONS", "CHANNEL_SCHEME", "Table1", "Table1Chunk"]

#: The channel conditions of Table I, in its order.
CONDITIONS = ("ideal", "non-ideal")
#: The scheme whose allocation and delivery give the non-ideal condition.
CHANNEL_SCHEME = "C-AOL"


@dataclasses.dataclass(frozen=True)
class Table1Chunk(ChunkResult):
    """One chunk: ``n`` valid geometries and, per CAV count (in the task's options' order)
    and condition, ``[sum AP@0.5, sum AP@0.7]`` over them; ``clamped``: the chunk's
    :class:`~scjax.ClampCount` as a dict (empty: none counted)."""

    n: int
    sums: list[dict[str, np.ndarray]]
    clamped: dict = dataclasses.field(default_factory=dict)

    @classmethod
    def from_tree(cls, tree: dict) -> Table1Chunk:
        return cls(tree["n"], list(tree["sums"]), dict(tree.get("clamped") or {}))


class _Reduction:
    def __init__(self, ctx: Context, s: Settings, cavs: tuple[int, ...]):
        self.ctx, self.s, self.cavs = ctx, s, cavs
        self.sums = {(m, c): np.zeros(2) for m in cavs for c in CONDITIONS}
        self.count = 0

    def add(self, chunk: Table1Chunk) -> None:
        by_cavs = dict(zip(self.cavs, chunk.sums, strict=True))
        for (m, cond), total in self.sums.items():
            total += by_cavs[m][cond]
        self.count += chunk.n
        self.ctx.add_clamped(self.s.ap_table, chunk.clamped)

    def rows(self) -> list[dict]:
        return [dict(n_cavs=m, condition=cond, ap50=s50 / self.count, ap70=s70 / self.count)
                for (m, cond), (s50, s70) in self.sums.items()]


class Table1(ProductDefaults):
    """Table I (table1.csv, table1.md)."""

    name = "table1"
    stages = ("sampling", "scene", "channel", "allocation", "delivery", "ap_table")
    options = {"cavs": (1, 2, 3, 4)}  # the paper's Table I
    fixed_columns = ()
    outputs = ("table1.csv", "table1.md")
    frames = ("table1",)
    derived_from = ()
    draws_figure = False
    section = True

    def parse_option(self, where, name, value):
        if name == "cavs":
            if not isinstance(value, list) or not value or not all(
                isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= MAX_CAVS
                for v in value
            ):
                raise InputError(f"{where}: cavs={value!r}: must be a list of CAV counts in "
                                 f"[1, {MAX_CAVS}]")
            return tuple(sorted(set(value)))
        raise AssertionError(name)

    def check(self, study) -> None:
        most = max(study.options["cavs"])
        for p in study.points:
            if most - 1 > p["subchannels"]:
                raise InputError(f"subchannels={p['subchannels']}: Table I's {most}-CAV scenes "
                                 f"need at least {most - 1}")

    def task_options(self, study) -> tuple:
        return tuple(study.options["cavs"])

    def tasks(self, ctx: Context, s: Settings, options: tuple) -> list[Task]:
        size = chunk_size(s)
        sha = ctx.stages.table_sha256(s.ap_table)
        n_geom = s.n_geometries
        return [Task(self.name, s, max(options), i, size, min(size, n_geom - i * size),
                     options, sha) for i in range(-(-n_geom // size))]

    def chunk(self, ctx: Context, task: Task, scene: SceneChunk) -> Table1Chunk:
        s, n, stages = task.settings, task.n_valid, ctx.stages
        sums: list[dict[str, np.ndarray]] = []
        clamped = ClampCount()
        for m in task.options:  # one allocation kernel (C-AOL's): no turn
            sub = scene.nearest(m - 1)
            sums.append({})
            for cond in CONDITIONS:
                if m == 1:
                    res = nothing_fused(sub)
                elif cond == "ideal":  # every one of the nearest m-1 fused, alpha 1, no delay
                    shape = sub.distance_m.shape
                    res = dict(fused=sub.present, alpha=np.ones(shape), age_s=np.zeros(shape))
                else:
                    res = stages.delivered(s, CHANNEL_SCHEME, sub, None)
                a50, a70 = stages.predict(s, sub, res)
                sums[-1][cond] = np.array([a50[:n].sum(), a70[:n].sum()])
                clamped = clamped + stages.clamped(s, res, n)
        return Table1Chunk(n, sums, dataclasses.asdict(clamped) if clamped.links else {})

    def decode(self, tree: dict) -> Table1Chunk:
        return Table1Chunk.from_tree(tree)

    def reduction(self, ctx: Context, s: Settings, options: tuple, tasks: list[Task]):
        return _Reduction(ctx, s, options)

    def frame(self, ctx: Context, study, rows: list) -> dict[str, pd.DataFrame]:
        out = []
        for values, point_rows in zip(study.points, rows, strict=True):
            extra = {KEYS[k].column: column_value(k, values[k]) for k in study.varying}
            out += [extra | row for row in point_rows]
        cols = [*(KEYS[k].column for k in study.varying), "n_cavs", "condition", "ap50", "ap70"]
        return {"table1": pd.DataFrame(out)[cols].reset_index(drop=True)}

    def write(self, plan, results, stage: Path) -> dict[str, str]:
        from scjax.sweep import tables
        from scjax.sweep.writers import table_meta, write_csv, write_text

        study = plan.study(self.name)
        write_csv(stage / "table1.csv", results.table1)
        meta = table_meta(results, study.points[0]) | {"scene": max(study.options["cavs"])}
        write_text(stage / "table1.md", tables.table1_markdown(results.table1, study.varying,
                                                               meta))
        return {}

    def figures(self, plan, results) -> list:
        return []


PRODUCT = Table1()
