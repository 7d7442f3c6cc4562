"""The sweep runner: the tasks of every product of a resolved plan, scheduled together.

Per setting (docs/design.md data flow)::

    sample geometries (3- and 4-CAV scenes)  -> link gains [G, K]
    -> coverage scores (Monte Carlo or exact) -> normalised scores -> judger keep mask
    -> allocation per scheme -> capacities [G, K] -> delivery -> AP table -> AP per geometry
    -> mean AP, 95% paired bootstrap intervals, link statistics, ...

Each product (:mod:`scjax.sweep.products`) declares its tasks (one setting x scene size x
chunk each, :class:`~scjax.sweep.products.Task`), a chunk's typed result and its reduction;
:class:`Runner` schedules the tasks of every product at once on an executor (serial,
threads, dask), feeds each setting's reduction its chunks in the tasks' order as they
arrive (a reduction never depends on which task finished first, so no byte does), and
lays out the products' frames. It never asks which product a task is.

Settings. Each point of the plan (canonical key values, as recorded in config.json) is
converted once into :class:`~scjax.sweep.keys.Settings` (SI units); a stage reads only
:meth:`~scjax.sweep.keys.Settings.view` of the stages declared on the keys, or the
setting's :meth:`~scjax.sweep.keys.Settings.readings`.

Geometries stream in chunks of a fixed size (the last one is drawn full size and cut), so
every chunk has the same shapes and nothing recompiles; only per-geometry AP (one float
per geometry and scheme) is kept for the bootstrap, which bounds the memory of a
million-geometry setting. Scene chunks come from the run's
:class:`~scjax.sweep.scenes.SceneCache` (:mod:`scjax.sweep.scenes`: common random numbers
across settings and schemes).

Collaborators. :class:`Runner` takes the allocation stage and the AP-table loader (defaults
:mod:`scjax.allocation` and :func:`scjax.ap_table.load`) and the scene cache as arguments,
so a test can hand it stand-ins.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import math
import sys
import uuid
from collections.abc import Callable, Iterator
from typing import Any

import pandas as pd

from scjax import allocation
from scjax.allocation import SCHEMES
from scjax.errors import InputError
from scjax.sweep.checkpoint import Checkpoints, run_tasks
from scjax.sweep.config import Plan, Study
from scjax.sweep.executor import Executor
from scjax.sweep.keys import (
    SCENE_STAGES,  # noqa: F401 (re-exported)
    Settings,
    as_settings,
)
from scjax.sweep.products import PRODUCTS, Context, Task
from scjax.sweep.products.schemes import SCHEME_ROWS
from scjax.sweep.products.score_distance import score_curve  # noqa: F401 (re-exported)
from scjax.sweep.scenes import (  # noqa: F401 (re-exported: the pipeline's pieces)
    SLOTS,
    SceneCache,
    SceneChunk,
    _stage_keys,
    balanced_chunk,
    chunk_size,
    compute_scene_chunk,
    highway_config,
    keep_mask,
    scene_key,
    scene_split,
    task_turn,
)
from scjax.sweep.stages import Stages, codec_of, link_table_of, predict  # noqa: F401

Point = Settings | dict  # a point of the plan, or its settings
#: The task of a product's chunk (the name earlier checkpoints knew it by).
ChunkKey = Task


class Results:
    """Everything a sweep computed: each product's frames by name
    (``Product.frames``: ``results``, ``contrasts``, ``table1``, ...; ``None`` for the
    products the sweep lacks), read as attributes, and the AP tables it read."""

    def __init__(self, frames: dict[str, pd.DataFrame | None] | None = None,
                 tables: dict[str, Any] | None = None):
        self.frames: dict[str, pd.DataFrame | None] = dict(frames or {})
        self.tables: dict[str, Any] = dict(tables or {})
        self.computed: set[str] = set()  # the products whose frames are in

    def __getattr__(self, name: str):
        if name in frame_names():
            return self.__dict__["frames"].get(name)
        raise AttributeError(f"Results has no attribute {name!r}")

    def copy(self) -> Results:
        out = Results(self.frames, self.tables)
        out.computed = set(self.computed)
        return out


@functools.cache
def frame_names() -> tuple[str, ...]:
    """Every product's frame names, in the products' order."""
    return tuple(f for p in PRODUCTS.values() for f in p.frames)


@functools.lru_cache(maxsize=1)
def _process_context(run_id: str, allocator) -> dict:
    """The context a process that was handed a run's task function by pickle (a dask
    worker) shares across that run's tasks: its stages and scene cache, filled on first
    use (one run at a time; the next run's replaces it)."""
    return {}


@dataclasses.dataclass(frozen=True)
class ChunkWork:
    """The task function ``work(task)``: a product's chunk over one scene chunk.

    Picklable (with cloudpickle, as dask ships it): it carries the run's AP tables, by
    name, and its allocation stage, so a worker needs no table files of its own. In the
    process that made it, it runs on the runner's own context (stages, scene cache); a
    process that unpickles it shares one context across the run's tasks
    (:func:`_process_context`)."""

    run_id: str
    tables: dict
    allocator: Any = allocation
    context: Context | None = dataclasses.field(default=None, compare=False, repr=False)

    def __reduce__(self):
        return (ChunkWork, (self.run_id, self.tables, self.allocator))

    def _context(self) -> Context:
        if self.context is not None:
            return self.context
        held = _process_context(self.run_id, self.allocator)
        if "context" not in held:
            held["context"] = Context(None, Stages(self.allocator, self.tables.__getitem__),
                                      SceneCache())
        return held["context"]

    def __call__(self, task: Task):
        ctx = self._context()
        scene = ctx.scenes.get(task.settings, task.n_cavs, task.chunk_index, task.size)
        return PRODUCTS[task.product].chunk(ctx, task, scene)


@dataclasses.dataclass
class _Point:
    """One setting of one product in a run: its tasks, and its reduction as they arrive."""

    product: str
    study: Study
    settings: Settings
    options: tuple
    tasks: list[Task]
    reduction: Any
    fed: int = 0
    pending: dict = dataclasses.field(default_factory=dict)
    rows: Any = None

    def feed(self, task: Task, result) -> None:
        """One task's result; the reduction takes them in the tasks' order."""
        self.pending[task] = result
        while self.fed < len(self.tasks) and self.tasks[self.fed] in self.pending:
            self.reduction.add(self.pending.pop(self.tasks[self.fed]))
            self.fed += 1
        if self.fed == len(self.tasks) and self.rows is None:
            self.rows = self.reduction.rows()
            self.reduction = None  # its per-geometry results are not kept

    @property
    def done(self) -> bool:
        return self.rows is not None


class Runner:
    """Runs a :class:`~scjax.sweep.config.Plan`; ``tick(n)`` reports finished tasks.

    Args:
        plan: the resolved sweep.
        tick: called with the number of chunks finished (progress).
        allocator: the allocation stage, an object with :func:`~scjax.allocation.allocate`
            and :func:`~scjax.allocation.min_bandwidth_hz` (default: :mod:`scjax.allocation`).
        load_table: AP table by name (default: :func:`scjax.ap_table.load`).
        executor: where the tasks run (:mod:`scjax.sweep.executor`; default: serial).
        checkpoints: where finished tasks are saved, and reused when it resumes
            (:class:`~scjax.sweep.checkpoint.Checkpoints`; default: none).
        scenes: the scene cache (default: a fresh one for this run).
    """

    def __init__(self, plan: Plan, tick: Callable[[int], None] | None = None, *,
                 allocator=None, load_table: Callable[[str], Any] | None = None,
                 executor: Executor | None = None, checkpoints: Checkpoints | None = None,
                 scenes: SceneCache | None = None):
        self.plan = plan
        self.tick = tick or (lambda n: None)
        self.stages = Stages(allocator, load_table)
        self.executor = executor
        self.checkpoints = checkpoints
        self._own_scenes = scenes is None  # a cache handed in may serve other runs too
        self.context = Context(plan, self.stages, SceneCache() if scenes is None else scenes)
        self._run_id = uuid.uuid4().hex
        self.live: list[_Point] = []
    @property
    def allocator(self):
        return self.stages.allocator

    @property
    def tables(self) -> dict[str, Any]:
        return self.stages.tables

    def table(self, name: str, ap_convention: str | None = None):
        """The AP table ``name`` read in ``ap_convention`` (:meth:`Stages.table`)."""
        return self.stages.table(name, ap_convention)

    def load_tables(self) -> None:
        """Load every AP table the plan names (fails before any computation)."""
        for study in self.plan.studies:
            if "ap_table" in PRODUCTS[study.kind].stages:
                for p in study.points:
                    s = as_settings(p)
                    table = self.table(s.ap_table, s.ap_convention)
                    hi = getattr(table, "distance_range_m", (0.0, math.inf))[1]
                    if s.collaborator_range_m > hi:
                        r = s.collaborator_range_m
                        prov = getattr(table, "provenance", None) or {}
                        extend = (f"import runs that cover {r:g} m with com_range_m={r:g}"
                                  if "com_range_m" in prov else
                                  "use a table whose cells reach it")
                        raise InputError(
                            f"collaborator_range={r:g} (m): beyond the AP table "
                            f"{s.ap_table!r}, whose cells reach {hi:g} m: set "
                            f"collaborator_range={hi:g}, or {extend}")

    @staticmethod
    def chunk_size(point: Point) -> int:
        return chunk_size(point)

    def scenes(self, point: Point, n_cavs: int, n_geometries: int
               ) -> Iterator[tuple[SceneChunk, int]]:
        """``(chunk, n_valid)`` for ``n_geometries`` scenes of ``n_cavs`` CAVs."""
        return self.context.scenes.stream(point, n_cavs, n_geometries)

    # -- tasks -----------------------------------------------------------------------
    def _points(self, first: str | None = None) -> list[_Point]:
        """Every setting of every product with tasks, products named ``first`` first."""
        out = []
        studies = sorted(self.plan.studies, key=lambda st: st.kind != first)
        for study in studies:
            product = PRODUCTS[study.kind]
            options = product.task_options(study)
            if options is None:
                continue
            for point in study.points:
                s = as_settings(point)
                tasks = product.tasks(self.context, s, options)
                out.append(_Point(study.kind, study, s, options, tasks,
                                  product.reduction(self.context, s, options, tasks)))
        return out

    def tasks(self) -> list[Task]:
        """Every task of the plan, in the order the products reduce them."""
        return [t for p in self._points() for t in p.tasks]

    def total_chunks(self) -> int:
        return len(self.tasks())

    def work(self) -> ChunkWork:
        """The task function (it carries the loaded AP tables and the allocator)."""
        return ChunkWork(self._run_id, dict(self.tables), self.allocator, self.context)

    def chunk_task(self, task: Task):
        """One task's result, computed here."""
        return self.work()(task)

    def _encode(self, task: Task, result):
        return result.to_tree()

    def _decode(self, task: Task, tree):
        return PRODUCTS[task.product].decode(tree)

    def prefetch(self, tasks: list[Task]) -> dict[Task, Any]:
        """Run ``tasks`` (checkpointed when the runner has checkpoints); their results."""
        return dict(self._run(list(dict.fromkeys(tasks))))

    def _run(self, tasks: list[Task]):
        return run_tasks(self.work(), tasks, executor=self.executor,
                         checkpoints=self.checkpoints, progress=lambda _task: self.tick(1),
                         encode=self._encode, decode=self._decode)

    def point_rows(self, product: str, point: Point, options: tuple | None = None):
        """One setting's rows of a product (its tasks run here)."""
        s = as_settings(point)
        p = PRODUCTS[product]
        study = self.plan.study(product)
        options = p.task_options(study) if options is None else tuple(options)
        tasks = p.tasks(self.context, s, options)
        point_ = _Point(product, study, s, options, tasks,
                        p.reduction(self.context, s, options, tasks))
        for task, result in self._run(list(dict.fromkeys(tasks))):
            point_.feed(task, result)
        return point_.rows

    def scheme_point(self, point: Point, schemes=SCHEME_ROWS):
        """The scheme comparison at one setting: ``(rows, contrasts, links)``."""
        return self.point_rows("schemes", point, tuple(schemes))

    def min_bandwidth_point(self, point: Point, schemes):
        return self.point_rows("min_bandwidth", point, tuple(schemes))

    def table1_point(self, point: Point, cavs):
        return self.point_rows("table1", point, tuple(cavs))

    def allocations(self, point: Point, schemes=SCHEMES
                    ) -> Iterator[tuple[SceneChunk, int, dict[str, dict]]]:
        """``(chunk, n_valid, {scheme: delivery})`` over the setting's scene mix: each
        scheme's allocation followed by its delivery (:meth:`Stages.delivered`)."""
        s = as_settings(point)
        for n_cavs, n_geom in scene_split(s.n_geometries, s.n_cavs):
            for scene, n in self.scenes(s, n_cavs, n_geom):
                keep = self.stages.keep(s, scene)
                yield scene, n, {name: self.stages.delivered(s, name, scene, keep)
                                 for name in schemes}

    def run(self, figure_data: Callable[[Results], None] | None = None) -> Results:
        """Every product of the plan.

        ``figure_data``: when the plan's figures need nothing but their own products
        (:func:`early_figures`), those products' tasks run first and ``figure_data`` is
        called once, as soon as they are in, with a :class:`Results` holding the
        figures' frames, so that the figures are drawn while the other tasks run. The
        products are the same either way.
        """
        self.load_tables()
        self.context.clamped = {}
        out = Results()
        early = figure_data is not None and early_figures(self.plan)
        figure_products = [p.name for p in PRODUCTS.values()
                           if p.draws_figure and p.present(self.plan)]
        first = set(figure_products) if early else set()
        points = sorted(self._points(), key=lambda p: p.product not in first)
        self.live = points  # this run's settings, as they are reduced
        by_product: dict[str, list[_Point]] = {}
        for p in points:
            by_product.setdefault(p.product, []).append(p)

        def figures_ready() -> None:
            for name in figure_products:
                self._frame(name, out, by_product)
            figure_data(out.copy())

        waiting = [p for p in points if p.product in first]
        owners: dict[Task, list[_Point]] = {}
        for p in points:
            for t in dict.fromkeys(p.tasks):
                owners.setdefault(t, []).append(p)
        if early and not waiting:
            figures_ready()
        if self._own_scenes:  # each scene chunk held only while a task will still read it
            uses = collections.Counter(
                SceneCache.signature(t.settings, t.n_cavs, t.chunk_index, t.size)
                for t in owners)
            for study in self.plan.studies:
                uses.update(PRODUCTS[study.kind].frame_scenes(study))
            self.context.scenes.expect(uses)
        self.stages.expect(owners)  # allocations held only where two tasks share one
        for task, result in self._run(list(owners)):
            for p in owners[task]:
                p.feed(task, result)
            if waiting and all(p.done for p in waiting):
                waiting = []
                figures_ready()
        for name, product in PRODUCTS.items():
            if product.present(self.plan):
                self._frame(name, out, by_product)
        out.tables = dict(self.tables)
        for name, count in sorted(self.context.clamped.items()):  # once per sweep and table
            if (line := count.warning(name)) is not None:
                print(line, file=sys.stderr)
        return out

    def _frame(self, name: str, out: Results, points: dict[str, list[_Point]]) -> None:
        """Product ``name``'s frames into ``out`` (after those it derives from), once."""
        product = PRODUCTS[name]
        if name in out.computed:
            return
        for dep in product.derived_from:
            if PRODUCTS[dep].present(self.plan):
                self._frame(dep, out, points)
        self.context.frames = dict(out.frames)
        frames = product.frame(self.context, self.plan.study(name),
                               [p.rows for p in points.get(name, [])])
        out.frames.update(frames)
        out.computed.add(name)


def draws_figures(plan) -> bool:
    """Whether ``plan``'s results include a figure."""
    return any(p.draws_figure and p.present(plan) for p in PRODUCTS.values())


def early_figures(plan) -> bool:
    """Whether ``plan`` draws figures and all of them come from products that derive from
    no other (a derived figure, the regime map, needs the scheme comparison): then
    :meth:`Runner.run` can hand their data over before the other tasks end."""
    figures = [p for p in PRODUCTS.values() if p.draws_figure and p.present(plan)]
    return bool(figures) and not any(p.derived_from for p in figures)


def maps_regimes(plan) -> bool:
    """Whether ``plan`` gets a regime map (its scheme comparison is a complete grid)."""
    return PRODUCTS["regimes"].present(plan)
