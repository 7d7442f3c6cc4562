"""The interface every sweep product implements, and the task a product's chunk is.

A product is one module (one object, :class:`Product`) that declares, once: the stages it
runs (so which keys change its numbers), its own options and their parsing, the columns
each of its rows carries, the tasks of one setting (:class:`Task`: a chunk of scenes at one
setting), a chunk's typed result, its reduction over one setting's chunks (in the tasks'
order: the bytes never depend on which task finished first), its frame, and its files and
figures. The runner (:class:`scjax.sweep.pipeline.Runner`) schedules the tasks of every
product of a plan without knowing which products they are.

A product that runs no tasks (the score figure) or derives from others (the regime map)
computes its frame from the :class:`Context` in :meth:`Product.frame`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Protocol

from scjax.sweep.keys import KEYS, Settings, format_value
from scjax.sweep.scenes import chunk_size, scene_split

if TYPE_CHECKING:
    import pandas as pd

    from scjax.sweep.config import Plan, Study
    from scjax.sweep.scenes import SceneCache, SceneChunk
    from scjax.sweep.stages import Stages

__all__ = ["ChunkResult", "Context", "Product", "ProductDefaults", "Reduction", "Task",
           "column_value", "key_columns", "scene_tasks"]


@dataclasses.dataclass(frozen=True)
class Task:
    """One task: a product's numbers over one chunk of scenes at one setting.

    Everything the result depends on is here (the AP table by its sha256), so the result is
    a pure function of the task, and the checkpoints are keyed by it.

    Attributes:
        product: the product's name (:data:`scjax.sweep.products.PRODUCTS`).
        settings: the setting.
        n_cavs: CAVs per scene of the chunk, ego included.
        chunk_index: the chunk's index in its scene stream (its PRNG key,
            :func:`scjax.sweep.scenes.scene_key`).
        size: geometries drawn (every chunk of a setting has one shape).
        n_valid: geometries that count (the last chunk of a stream is cut).
        options: the product's task options (:meth:`Product.task_options`).
        table_sha256: sha256 of the AP table ("" where the product reads none).
    """

    product: str
    settings: Settings
    n_cavs: int
    chunk_index: int
    size: int
    n_valid: int
    options: tuple
    table_sha256: str = ""


class ChunkResult:
    """Base of a product's typed chunk result: a frozen dataclass whose fields are trees of
    dicts (string keys), lists, NumPy arrays and Python scalars, so a checkpoint holds it
    (:meth:`to_tree`, :meth:`from_tree`)."""

    def to_tree(self) -> dict:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def from_tree(cls, tree: dict):
        return cls(**tree)


class Reduction(Protocol):
    """One setting's reduction: ``add(chunk)`` takes the chunk results in the tasks' order,
    ``rows()`` the setting's rows once every chunk is in."""

    def add(self, chunk: ChunkResult) -> None: ...

    def rows(self) -> Any: ...


@dataclasses.dataclass
class Context:
    """What a product's chunk, reduction and frame may read: the plan, the run's stages
    (AP tables, allocation, delivery), its scene cache, and the frames of the products
    already done (by name). ``clamped``: per AP table name, the
    :class:`~scjax.ap_table.ClampCount` of the ages read at its largest one, summed by the
    reductions (:meth:`add_clamped`) and reported once by the runner."""

    plan: Plan | None
    stages: Stages
    scenes: SceneCache
    frames: dict[str, Any] = dataclasses.field(default_factory=dict)
    clamped: dict[str, Any] = dataclasses.field(default_factory=dict)

    def add_clamped(self, table: str, tree: Mapping | None) -> None:
        """Add a chunk's clamp count (``dataclasses.asdict`` of a ClampCount; None: none)."""
        if tree:
            from scjax.ap_table import ClampCount

            self.clamped[table] = self.clamped.get(table, ClampCount()) + ClampCount(**tree)


class Product(Protocol):
    """A sweep product (one module of :mod:`scjax.sweep.products`).

    Class attributes:
        name: its section in a sweep file and its name in :class:`~scjax.sweep.Results`.
        stages: the stages it runs (:data:`scjax.sweep.keys.STAGES`): a key changes its
            numbers exactly when the key declares one of them.
        options: its own options (not keys) with their defaults.
        fixed_columns: keys every row carries whatever varies (the other varying keys are
            added).
        outputs: the files it may write into ``--out``.
        frames: the names of the frames it adds to the results (its own name first).
        derived_from: the products whose frames it needs (computed after them).
    """

    name: ClassVar[str]
    stages: ClassVar[tuple[str, ...]]
    options: ClassVar[Mapping[str, Any]]
    fixed_columns: ClassVar[tuple[str, ...]]
    outputs: ClassVar[tuple[str, ...]]
    frames: ClassVar[tuple[str, ...]]
    derived_from: ClassVar[tuple[str, ...]]

    def parse_option(self, where: str, name: str, value) -> Any:
        """One option's value from a sweep file (``InputError`` naming it otherwise)."""

    def check(self, study: Study) -> None:
        """Checks of the resolved study that involve the product's options."""

    def present(self, plan: Plan) -> bool:
        """Whether ``plan`` has this product (its section, or what it derives from)."""

    def task_options(self, study: Study) -> tuple | None:
        """The options its tasks carry; None: it runs no tasks."""

    def tasks(self, ctx: Context, s: Settings, options: tuple) -> list[Task]:
        """The tasks of one setting, in reduction order."""

    def chunk(self, ctx: Context, task: Task, scene: SceneChunk) -> ChunkResult:
        """One task's result."""

    def decode(self, tree: dict) -> ChunkResult:
        """A chunk result from its checkpoint tree (:meth:`ChunkResult.to_tree`)."""

    def reduction(self, ctx: Context, s: Settings, options: tuple, tasks: list[Task]
                  ) -> Reduction:
        """A fresh reduction of one setting's chunks."""

    def frame(self, ctx: Context, study: Study | None, rows: list) -> dict[str, pd.DataFrame]:
        """Its frames (``{name: frame}``) from the rows of each point of the study, in the
        study's order (no rows for a product without tasks)."""

    def frame_scenes(self, study: Study) -> list[tuple]:
        """The scene chunks :meth:`frame` reads itself, by their signatures
        (:meth:`~scjax.sweep.scenes.SceneCache.signature`): announced to the run's cache
        beside the tasks', so that they are held for it."""

    def write(self, plan: Plan, results, stage: Path) -> dict[str, str]:
        """Write its files (not figures) into ``stage``; printable texts by name."""

    def figures(self, plan: Plan, results) -> list[tuple[str, tuple, dict, str]]:
        """Its figures: ``(builder "module:function", args, kwargs, file stem)``."""


class ProductDefaults:
    """What most products share: no options of their own, no checks beyond the keys',
    present where the plan has their section."""

    name: ClassVar[str]

    def parse_option(self, where: str, name: str, value) -> Any:
        raise AssertionError(name)  # config offers only the options a product declares

    def check(self, study: Study) -> None:
        pass

    def present(self, plan: Plan) -> bool:
        return plan.study(self.name) is not None

    def frame_scenes(self, study: Study) -> list[tuple]:
        return []


def scene_tasks(name: str, s: Settings, options: tuple, table_sha256: str = "", *,
                min_cavs: int = 1) -> list[Task]:
    """One setting's tasks, in reduction order: every chunk of every scene size of the mix
    (those of at least ``min_cavs`` CAVs), each carrying ``options`` and the AP table's
    checksum (empty for a product that reads no table)."""
    size = chunk_size(s)
    return [Task(name, s, n_cavs, i, size, min(size, n_geom - i * size), options,
                 table_sha256)
            for n_cavs, n_geom in scene_split(s.n_geometries, s.n_cavs) if n_cavs >= min_cavs
            for i in range(-(-n_geom // size))]


def column_value(key: str, value):
    """A key's value as a result-table cell (a scene mix as its text)."""
    return format_value(value) if isinstance(value, tuple) else value


def key_columns(columns, values: Mapping) -> dict:
    """``{column name: value}`` of the keys ``columns`` at one point."""
    return {KEYS[k].column: column_value(k, values[k]) for k in columns}
