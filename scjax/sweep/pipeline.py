"""The sweep pipeline: compose the stages for every setting of a resolved plan.

Per setting (docs/design.md data flow)::

    sample geometries (3- and 4-CAV scenes)  -> link gains [G, K]
    -> coverage scores (Monte Carlo or exact) -> normalised scores -> judger keep mask
    -> allocation per scheme (weights = normalised scores for the weighted schemes;
       C-AOL's and SmartCooper's rule from the ``allocation`` key)  -> capacities [G, K]
    -> delivery (scjax.delivery: budget, bits sent, transmit time, age at fusion, fused;
       the ``age``, ``late`` and ``adjuster`` keys) -> AP table -> AP per geometry
    -> mean AP, 95% paired bootstrap intervals over geometries (of each scheme's mean and
       of the paired contrasts of scjax.sweep.regimes), link statistics

Timing is decided in one place, :func:`scjax.delivery.deliver`, for every scheme (a
scheme that does not compress sends its raw frame); the codec's ``alpha_used`` curve and,
for ``adjuster=rd``, the single-link table come from the setting's AP table.

Settings. Each point of the plan (canonical key values, as recorded in config.json) is
converted once into :class:`~scjax.sweep.keys.Settings` (SI units); a stage reads only
:meth:`~scjax.sweep.keys.Settings.view` of the stages declared on the keys, and passes each
value on under its field's name (``tx_power_mw`` from the command line to the kernel).
A scheme's behaviour comes from its description, :data:`scjax.allocation.SCHEMES`.

Geometries stream in chunks of a fixed size (the last one is drawn full size and cut), so
every chunk has the same shapes and nothing recompiles; only per-geometry AP (one float
per geometry and scheme) is kept for the bootstrap, which bounds the memory of a
million-geometry setting.

Random numbers: every draw of a scene (positions, channel, Monte Carlo points) comes from
``fold_in(fold_in(PRNGKey(seed), n_cavs), chunk_index)`` and nothing else, so all
settings and all schemes of a sweep see the *same* scenes (common random numbers): a
difference between two cells is the setting's, not the sample's. Scene chunks are cached
across settings, keyed by the settings of the scene stages
(:data:`~scjax.sweep.keys.SCENE_STAGES`): the only keys the chunk can read.

Collaborators. :class:`Runner` takes the allocation stage (an object with ``allocate`` and
``min_bandwidth_hz``, default :mod:`scjax.allocation`) and the AP-table loader (default
:func:`scjax.ap_table.load`) as arguments, so a test can hand it stand-ins.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import math
import pickle
import uuid
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from scjax import allocation, ap_table, channel, coverage, delivery, geometry, judger
from scjax._jit import cached_jit
from scjax.allocation import MIN_BANDWIDTH_READINGS, SCHEMES, allocation_reading
from scjax.errors import InputError
from scjax.sweep import judgers, regimes
from scjax.sweep.checkpoint import Checkpoints, run_tasks
from scjax.sweep.config import PRODUCT_STAGES, Plan, Study
from scjax.sweep.executor import Executor
from scjax.sweep.keys import KEYS, SCENE_STAGES, Settings, as_settings, format_value
from scjax.sweep.links import LinkBins
from scjax.sweep.stats import ResampleMeans, percentile_interval, quantile_over_geometries

_CACHE_BYTES = 256 << 20
_DROP_STREAM = 0xD209  # the host-side stream that picks the slots a scene size leaves empty
_SCATTER_PER_SCENE = 1000  # sampled collaborators per scene size in the score figure

Point = Settings | Mapping[str, Any]  # a point of the plan, or its settings
#: The rows of the scheme comparison: the paper's schemes, then the oracle judger (beyond
#: the paper; in results.csv, contrasts and the regime map, not in Table II).
SCHEME_ROWS = (*SCHEMES, judgers.ORACLE)


@dataclasses.dataclass(frozen=True)
class SceneChunk:
    """One chunk of scenes on the host, after the setting-independent stages.

    Every chunk has :data:`SLOTS` collaborator slots whatever its scene size, and a
    ``present`` mask says which slots hold one of the scene's ``n_cavs - 1`` collaborators
    (within the collaborator range): every scene size then shares one compiled shape in
    every stage, and an absent slot is a link with no gain, which no scheme lets transmit.

    Attributes (``[c, SLOTS]``, nearest first):
        n_cavs: CAVs per scene, ego included (picks the judger's threshold).
        distance_m: collaborator-to-ego distance, m.
        present: the slot holds a collaborator of the scene within the collaborator range.
        gain_linear: linear power gain of the ego <- collaborator link.
        score_m2: Eq. 5 coverage score, m^2 (0 where absent).
        score_norm: normalised score in [0, 1] (0 where absent).
        seed, chunk_index: where the chunk's draws come from (:func:`scene_key`; the
            latency jitter's key, :func:`latency_key`, is derived from them).
    """

    n_cavs: int
    distance_m: np.ndarray
    present: np.ndarray
    gain_linear: np.ndarray
    score_m2: np.ndarray
    score_norm: np.ndarray
    seed: int = 0
    chunk_index: int = 0

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.distance_m, self.present, self.gain_linear,
                                      self.score_m2, self.score_norm))

    def nearest(self, k: int) -> SceneChunk:
        """The same scenes with only their ``k`` nearest collaborators present (same shape)."""
        order = np.argsort(~self.present, axis=1, kind="stable")  # present first, by distance
        take = lambda a: np.take_along_axis(a, order, axis=1)  # noqa: E731
        present = take(self.present) & (np.arange(self.present.shape[1]) < k)
        return SceneChunk(k + 1, take(self.distance_m), present, take(self.gain_linear),
                          take(self.score_m2), take(self.score_norm), self.seed,
                          self.chunk_index)


#: Collaborator slots of every chunk: the most any scene has (scjax.geometry.MAX_CAVS - 1).
SLOTS = geometry.MAX_CAVS - 1
#: Slots the coverage stage scores in scenes of up to SLOTS - 1 collaborators: the kept
#: ones and the next in line, so that scenes of 2, 3 and 4 CAVs share one compiled program
#: (a 3-CAV scene scores 3 of its 4 slots, not 4; scoring only its 2 would compile a
#: program of its own, about 1 s of a cold start's CPU).
SCORED_SLOTS = SLOTS - 1


def balanced_chunk(n: int, max_chunk: int) -> int:
    """The chunk size that streams ``n`` geometries in the fewest chunks of at most
    ``max_chunk`` with the least padding: ``ceil(n / ceil(n / max_chunk))``."""
    return max(1, math.ceil(n / max(1, math.ceil(n / max_chunk))))


def scene_split(n_geometries: int, mix: tuple[int, ...]) -> list[tuple[int, int]]:
    """``[(n_cavs, geometries)]``: equal shares of the mix, the remainder to the first ones."""
    q, r = divmod(n_geometries, len(mix))
    return [(n, q + (i < r)) for i, n in enumerate(mix) if q + (i < r) > 0]


def highway_config(s) -> geometry.HighwayConfig:
    """The highway of the scene stage's settings ``s``."""
    return geometry.HighwayConfig(vehicles_per_lane=s.vehicles_per_lane,
                                  collaborator_range_m=s.collaborator_range_m)


def channel_config(s) -> channel.ChannelConfig:
    """The channel model of the channel stage's settings ``s``."""
    return channel.ChannelConfig(fading=s.fading, blockage=s.blockage,
                                 shadowing_sigma_db=s.shadowing_sigma_db,
                                 antenna_gain_dbi=s.antenna_gain_dbi,
                                 antenna_height_m=s.antenna_height_m,
                                 vehicle_height_m=s.vehicle_height_m,
                                 k_factor_sigma_db=s.k_factor_sigma_db)


def scene_key(seed: int, n_cavs: int, chunk_index: int):
    """The PRNG key of one chunk of ``n_cavs``-CAV scenes (independent of every other key)."""
    return jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(seed), n_cavs), chunk_index)


_LATENCY_STREAM = 0x1A7E  # the latency jitter's stream of a chunk's key


def latency_key(scene: SceneChunk):
    """The PRNG key of a chunk's latency jitter, ``fold_in(scene_key, _LATENCY_STREAM)``:
    one draw per link slot, the same for every scheme (common random numbers)."""
    return jax.random.fold_in(scene_key(scene.seed, scene.n_cavs, scene.chunk_index),
                              _LATENCY_STREAM)


def task_turn(n_cavs: int, chunk_index: int) -> int:
    """The order a task takes its independent steps in (the schemes; the scene stage's
    channel and coverage): forwards on an even turn, backwards on an odd one. Tasks that
    start together on two workers (the next chunk, or the other scene size) have turns of
    both parities, so they ask for different kernels first and a cold start compiles them
    side by side instead of one worker waiting for the other's compilation. A result
    never depends on the order of its independent steps, so no byte does."""
    return n_cavs + chunk_index


def _in_turn(steps: tuple, turn: int) -> tuple:
    """``steps`` in the order of a task's turn (:func:`task_turn`)."""
    return steps if turn % 2 == 0 else steps[::-1]


@cached_jit
def _stage_keys(seed, n_cavs, chunk_index):
    """The chunk's keys of its geometries, channel and coverage: ``split(scene_key, 3)``,
    in one compiled program (not one small program per operation, which two threads
    meeting it first would each compile)."""
    k_geo, k_chan, k_cov = jax.random.split(scene_key(seed, n_cavs, chunk_index), 3)
    return k_geo, k_chan, k_cov


def compute_scene_chunk(s, n_cavs: int, chunk_index: int, size: int) -> SceneChunk:
    """Geometries, link gains and coverage scores of one chunk (no setting-dependent stage).

    ``s``: ``Settings.view(*SCENE_STAGES)`` (or the full settings). Scenes are drawn with
    :data:`SLOTS` collaborators and ``SLOTS - (n_cavs - 1)`` of them are then removed at
    random (those beyond the collaborator range first). The sampler draws its
    collaborators uniformly among the vehicles in range, so the ones left are distributed
    exactly as a direct draw of ``n_cavs - 1``; the removed vehicles stay on the road
    (they may still block a line of sight, as any other vehicle).
    """
    k_geo, k_chan, k_cov = _stage_keys(s.seed, n_cavs, chunk_index)
    geo = geometry.sample_highway(k_geo, size, n_cavs=SLOTS + 1, config=highway_config(s))
    dist = np.asarray(geo.cav_distance_m)
    in_range = np.asarray(geo.cav_in_range)
    rng = np.random.default_rng([s.seed, n_cavs, chunk_index, _DROP_STREAM])
    priority = rng.random(in_range.shape) + in_range
    rank = np.argsort(np.argsort(priority, axis=1), axis=1)  # 0 = removed first
    kept = rank >= SLOTS - (n_cavs - 1)  # n_cavs - 1 slots per geometry
    present = in_range & kept
    radii = dict(d_single_m=s.d_single_m, d_max_m=s.d_max_m)

    def gains():
        return np.asarray(channel.link_gain_linear(k_chan, geo, config=channel_config(s)))

    def scores():
        if s.coverage == "exact":
            return coverage.exact_scores_m2(dist, **radii)
        # the kept slots are scored (each with the numbers it gets scoring all of them)
        out = np.zeros(kept.shape, dist.dtype)
        if n_cavs > 1:
            n_scored = max(n_cavs - 1, SCORED_SLOTS)
            slots = np.nonzero(rank >= SLOTS - n_scored)[1].reshape(size, n_scored)
            part, _ = coverage.coverage_scores(k_cov, geo.ego_xy_m, geo.cav_xy_m, slots=slots,
                                               coverage_samples=s.coverage_samples, **radii)
            np.put_along_axis(out, slots, np.asarray(part), axis=1)
        return out

    done = {step: step() for step in _in_turn((gains, scores), task_turn(n_cavs, chunk_index))}
    gain = done[gains]
    score = np.where(present, np.asarray(done[scores]), 0.0).astype(dist.dtype)
    norm = np.asarray(judger.normalised_score(score, normalisation=s.normalisation, **radii))
    return SceneChunk(n_cavs, dist, present, gain, score, np.where(present, norm, 0.0),
                      s.seed, chunk_index)


def keep_mask(s, scene: SceneChunk) -> np.ndarray:
    """The judger's keep mask, ``[c, K]`` bool, for the judger stage's settings ``s``
    (``Settings.view("judger")`` or the full settings)."""
    return np.asarray(judger.judge(
        score_norm=scene.score_norm, distance_m=scene.distance_m, n_cavs=scene.n_cavs,
        d_max_m=s.d_max_m, threshold_3cav=s.threshold_3cav,
        threshold_4cav=s.threshold_4cav, distance_factor=s.distance_factor,
    ))


def _links(scene: SceneChunk) -> np.ndarray:
    """Gains with the absent slots silenced (gain 0: no scheme lets them transmit)."""
    return np.where(scene.present, scene.gain_linear, 0.0).astype(scene.gain_linear.dtype)


def predict(table, scene: SceneChunk, fused, alpha, age_s, *, clamp_latency: bool
            ) -> tuple[np.ndarray, np.ndarray]:
    """Per-geometry ``(ap50, ap70)`` from the AP table (no collaborator fused: the ego alone).

    ``fused``, ``alpha`` (the budget) and ``age_s`` (data age at fusion) are a delivery's
    (:func:`scjax.delivery.deliver`)."""
    ap50, ap70 = table.predict(fused=fused, alpha=alpha, latency_ms=np.asarray(age_s) * 1e3,
                               distance_m=scene.distance_m, clamp_latency=clamp_latency)
    return np.asarray(ap50, np.float64), np.asarray(ap70, np.float64)


def codec_of(table) -> delivery.Codec:
    """The codec of an AP table: its ``alpha_used`` curve (the fraction of the raw bits the
    codec sent at each budget when the table was measured, ``APTable.alpha_used_curve``);
    a table that offers none is taken to send its whole budget."""
    curve = getattr(table, "alpha_used_curve", None)
    return delivery.Codec.identity() if curve is None else delivery.Codec.from_arrays(*curve)


#: IoU of the AP the ``rd`` adjuster maximises (Table II's AP@0.7).
RD_METRIC = "ap70"


def link_table_of(table) -> delivery.LinkTable:
    """The AP table's single-link prediction (one fused collaborator) on its own grid of
    distance-bin centres, budgets and ages: what the ``rd`` adjuster maximises."""
    cells = table.cells
    grid = dict(distance_m=cells.distance_m, alpha=cells.alpha, age_ms=cells.latency_ms)
    col = 1 if RD_METRIC == "ap70" else 0

    def one_link(d, a, t):
        flat = [np.reshape(x, (-1, 1)) for x in (d, a, t)]
        out = table.predict(fused=np.ones(flat[0].shape, bool), alpha=flat[1], latency_ms=flat[2],
                            distance_m=flat[0])
        return np.asarray(out[col]).reshape(np.shape(d))

    alone = table.predict(fused=np.zeros((1, 1), bool), alpha=np.zeros((1, 1)),
                          latency_ms=np.zeros((1, 1)), distance_m=grid["distance_m"][:1, None])
    return delivery.LinkTable.from_callable(one_link, ap_alone=float(alone[col][0]), **grid)


def _link_sums(res: dict, scene: SceneChunk, n: int) -> dict:
    """One chunk's sums of the link statistics (its first ``n`` geometries), and its links'
    part of the per-distance-bin summary (:class:`~scjax.sweep.links.LinkBins`)."""
    present = scene.present
    f, t = res["fused"][:n], res["transmits"][:n]
    bins = LinkBins()
    bins.add(scene.distance_m[:n], present[:n], {k: np.asarray(v)[:n] for k, v in res.items()})
    return dict(bins=bins.parts[0], alpha=float(np.sum(res["alpha"][:n], where=f)),
                age_s=float(np.sum(res["age_s"][:n], where=f)),
                transmit_s=float(np.sum(res["transmit_time_s"][:n], where=t)),
                bits=float(np.sum(res["bits_sent"][:n], where=t)),
                bandwidth_hz=float(np.sum(res["bandwidth_hz"][:n])),
                fused=int(f.sum()), sent=int(t.sum()), late=int(res["late"][:n].sum()),
                links=int(present[:n].sum()), geometries=n)


class _SchemeReduction:
    """One setting's scheme comparison, reduced chunk by chunk in the keys' order: the
    link statistics, the per-geometry AP (kept for the means) and the bootstrap, whose
    resampling of each tile of geometries runs as soon as the tile's chunks are in
    (:class:`~scjax.sweep.stats.ResampleMeans`), while later chunks are still computed.
    The bytes are those of reducing every chunk at the end."""

    def __init__(self, s: Settings, schemes: tuple[str, ...], keys: list[ChunkKey]):
        self.s, self.schemes, self.keys = s, schemes, keys
        self.n_fed = 0
        self.stats = {name: _LinkStats() for name in schemes}
        self.bins = {name: LinkBins() for name in schemes}
        self.ap: dict[str, list[np.ndarray]] = {"ap50": [], "ap70": []}
        one = np.zeros((1, len(schemes)))
        n_contrasts = len(regimes.contrast_columns({"ap50": one, "ap70": one}, schemes))
        boot = s.view("bootstrap")
        self.boot = ResampleMeans(sum(k.n_valid for k in keys), len(schemes) + n_contrasts,
                                  bootstrap_resamples=boot.bootstrap_resamples, seed=boot.seed)

    def add(self, chunk: dict) -> None:
        """The next chunk's task result (in key order)."""
        for name in self.schemes:
            self.stats[name].add(chunk[name])
            self.bins[name].parts.append(chunk[name]["bins"])
        ap = {m: np.stack([chunk[name][m] for name in self.schemes], axis=1)
              for m in ("ap50", "ap70")}
        diffs = regimes.contrast_columns(ap, self.schemes)
        self.boot.add(np.column_stack([ap["ap50"], *diffs.values()]))
        for m in ap:  # the contrasts are not kept: rows() takes them again from these
            self.ap[m].append(ap[m])  # (a few ms at 1M geometries, 48 MB less held)
        self.n_fed += 1

    def feed(self, done: dict) -> None:
        """Take from ``done`` (task results by key) the next chunks that are in, in order."""
        while self.n_fed < len(self.keys) and self.keys[self.n_fed] in done:
            self.add(done.pop(self.keys[self.n_fed]))

    def rows(self) -> tuple[list[dict], list[dict], list[dict]]:
        """The setting's rows of results.csv, contrasts.csv and links.csv (every chunk
        added)."""
        a50, a70 = (np.concatenate(self.ap[m]) for m in ("ap50", "ap70"))
        diffs = regimes.contrast_columns({"ap50": a50, "ap70": a70}, self.schemes)
        boot = self.s.view("bootstrap")
        low, high = percentile_interval(self.boot.means(), ci_level=boot.ci_level)
        rows = []
        for j, scheme in enumerate(self.schemes):
            rows.append(dict(scheme=scheme, ap50=float(a50[:, j].mean()),
                             ap70=float(a70[:, j].mean()), ap50_ci_low=float(low[j]),
                             ap50_ci_high=float(high[j]),
                             **self.stats[scheme].row(self.bins[scheme].medians())))
        contrasts = []
        for j, (name, d) in enumerate(diffs.items(), start=len(self.schemes)):
            contrast, metric = name.split(":")
            contrasts.append(dict(contrast=contrast, metric=metric, difference=float(d.mean()),
                                  ci_low=float(low[j]), ci_high=float(high[j])))
        links = [dict(scheme=scheme, **row) for scheme in self.schemes
                 for row in self.bins[scheme].rows()]
        return rows, contrasts, links


class _LinkStats:
    """Running sums of the link statistics of one scheme at one setting."""

    def __init__(self):
        self.alpha = self.age_s = self.transmit_s = self.bits = self.bandwidth_hz = 0.0
        self.fused = self.sent = self.late = self.links = self.geometries = 0

    FIELDS = ("alpha", "age_s", "transmit_s", "bits", "bandwidth_hz", "fused", "sent", "late",
              "links", "geometries")

    def add(self, sums: dict) -> None:
        """Add one chunk's :func:`_link_sums` (chunks in order: float sums are not associative)."""
        for name in self.FIELDS:
            setattr(self, name, getattr(self, name) + sums[name])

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


#: The link statistics of results.csv, in order (see scjax.sweep.outputs.STATISTICS).
LINK_COLUMNS = ("mean_alpha", "mean_bits_sent_mbit", "median_transmit_ms", "late_fraction",
                "median_age_ms", "fused_fraction", "bandwidth_used_mhz")


# --- Tasks: one (setting, scene size, chunk) each -------------------------------------


@dataclasses.dataclass(frozen=True)
class ChunkKey:
    """One task: a product's numbers over one chunk of scenes at one setting.

    Everything the result depends on is here (the AP table by :func:`table_sha256`), so the
    result is a pure function of the key, and the checkpoints are keyed by it.

    Attributes:
        kind: ``schemes`` | ``table1`` | ``min_bandwidth``.
        settings: the setting.
        n_cavs: CAVs per scene of the chunk, ego included.
        chunk_index: the chunk's index in its scene stream (its PRNG key, :func:`scene_key`).
        size: geometries drawn (every chunk of a setting has one shape).
        n_valid: geometries that count (the last chunk of a stream is cut).
        options: the schemes (``schemes``, ``min_bandwidth``) or CAV counts (``table1``).
        table_sha256: :func:`table_sha256` of the AP table ("" where the product reads none).
    """

    kind: str
    settings: Settings
    n_cavs: int
    chunk_index: int
    size: int
    n_valid: int
    options: tuple
    table_sha256: str = ""


#: The products computed as tasks, and their task options from a study.
_TASK_OPTIONS: dict[str, Callable[[Study], tuple]] = {
    "schemes": lambda study: SCHEME_ROWS,
    "table1": lambda study: tuple(study.options["cavs"]),
    "min_bandwidth": lambda study: tuple(study.options["schemes"]),
}
#: The Runner method that reduces one point of each task product.
_POINT_METHOD = {"schemes": "scheme_point", "table1": "table1_point",
                 "min_bandwidth": "min_bandwidth_point"}

#: This process's scene cache: the chunks of one run (the first _CACHE_BYTES of them).
_SCENES: dict[str, Any] = {"run": None, "chunks": {}, "bytes": 0}


def scene_chunk(run_id: str, s, n_cavs: int, chunk_index: int, size: int) -> SceneChunk:
    """:func:`compute_scene_chunk`, cached in this process across the settings of the run
    ``run_id``, keyed by the scene stages' settings ``s = Settings.view(*SCENE_STAGES)``."""
    if _SCENES["run"] != run_id:
        _SCENES.update(run=run_id, chunks={}, bytes=0)
    sig = (n_cavs, chunk_index, size, s)
    chunk = _SCENES["chunks"].get(sig)
    if chunk is None:
        chunk = compute_scene_chunk(s, n_cavs, chunk_index, size)
        if _SCENES["bytes"] + chunk.nbytes <= _CACHE_BYTES:
            _SCENES["chunks"][sig] = chunk
            _SCENES["bytes"] += chunk.nbytes
    return chunk


def table_sha256(table) -> str:
    """sha256 of the table's whole state as loaded (cells, fitted rule, provenance, path); a
    table that cannot be pickled gets a fresh random token, which no checkpoint matches."""
    try:
        return hashlib.sha256(pickle.dumps(table, protocol=5)).hexdigest()
    except (pickle.PicklingError, TypeError, AttributeError):
        return f"unpicklable-{uuid.uuid4().hex}"


@dataclasses.dataclass(frozen=True)
class ChunkWork:
    """The task function ``work(key)``. Picklable (with cloudpickle, as dask ships it): it
    carries the run's AP tables, by name, and its allocation stage, so a worker needs no
    table files of its own; each process runs the tasks on a :class:`Runner` of its own
    for the run (its codecs, single-link tables and scene chunks cached there)."""

    run_id: str
    tables: dict
    allocator: Any = allocation

    def __call__(self, key: ChunkKey) -> dict:
        if _STAGE.get("run") != self.run_id:
            runner = Runner(None, allocator=self.allocator, load_table=self.tables.__getitem__)
            runner._run_id = self.run_id
            _STAGE.update(run=self.run_id, runner=runner)
        return _STAGE["runner"].chunk_task(key)


#: This process's Runner for the tasks of one run.
_STAGE: dict[str, Any] = {}


@dataclasses.dataclass
class Results:
    """Everything a sweep computed (frames are ``None`` for products the sweep lacks)."""

    results: pd.DataFrame | None = None
    contrasts: pd.DataFrame | None = None
    links: pd.DataFrame | None = None
    judger_fit: pd.DataFrame | None = None
    judger_fit_grid: pd.DataFrame | None = None
    regimes: pd.DataFrame | None = None
    table1: pd.DataFrame | None = None
    min_bandwidth: pd.DataFrame | None = None
    score_distance: pd.DataFrame | None = None
    score_scatter: pd.DataFrame | None = None
    tables: dict[str, Any] = dataclasses.field(default_factory=dict)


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

    The point-level methods (:meth:`scheme_point`, :meth:`min_bandwidth_point`,
    :meth:`table1_point`, :meth:`allocations`, :meth:`scenes`) take a point of the plan
    (key values) or its :class:`~scjax.sweep.keys.Settings`.
    """

    def __init__(self, plan: Plan, tick: Callable[[int], None] | None = None, *,
                 allocator=None, load_table: Callable[[str], Any] | None = None,
                 executor: Executor | None = None, checkpoints: Checkpoints | None = None):
        self.plan = plan
        self.tick = tick or (lambda n: None)
        self.allocator = allocation if allocator is None else allocator
        self.load_table = ap_table.load if load_table is None else load_table
        self.executor = executor
        self.checkpoints = checkpoints
        self.tables: dict[str, Any] = {}
        self._conventions: dict[tuple[str, str], Any] = {}
        self._run_id = uuid.uuid4().hex  # names this run's scene cache in every process
        self._done: dict[ChunkKey, dict] = {}  # task results not yet reduced
        self._streams: dict[tuple, _SchemeReduction] = {}  # comparisons reduced as they run
        self._rows: dict[tuple, Any] = {}  # points reduced as their tasks finished
        self._table_sha: dict[str, str] = {}
        self._codecs: dict[str, delivery.Codec] = {}
        self._link_tables: dict[tuple, delivery.LinkTable] = {}

    # -- shared pieces ---------------------------------------------------------------
    def table(self, name: str, ap_convention: str | None = None):
        """The AP table ``name`` read in ``ap_convention`` (None: the table's declared one).

        A convention the table lacks raises :class:`~scjax.errors.TableError` naming it and
        the ones the table holds."""
        if name not in self.tables:
            self.tables[name] = self.load_table(name)
        base = self.tables[name]
        if ap_convention is None or ap_convention == getattr(base, "convention", ap_convention):
            return base
        key = (name, ap_convention)
        if key not in self._conventions:
            self._conventions[key] = base.with_convention(ap_convention)
        return self._conventions[key]

    def table_sha256(self, name: str) -> str:
        if name not in self._table_sha:
            self._table_sha[name] = table_sha256(self.table(name))
        return self._table_sha[name]

    def load_tables(self) -> None:
        """Load every AP table the plan names (fails before any computation)."""
        for study in self.plan.studies:
            if "ap_table" in PRODUCT_STAGES[study.kind]:
                for p in study.points:
                    s = as_settings(p)
                    table = self.table(s.ap_table, s.ap_convention)
                    hi = getattr(table, "distance_range_m", (0.0, math.inf))[1]
                    if s.collaborator_range_m > hi:
                        raise InputError(
                            f"collaborator_range={s.collaborator_range_m:g} (m): beyond the AP "
                            f"table {s.ap_table!r}, whose cells reach {hi:g} m")

    @staticmethod
    def chunk_size(point: Point) -> int:
        """Geometries per chunk at a setting: the longest scene stream (the setting's
        geometries split over the scene mix) when it fits in ``chunk``, else that stream
        split into equal chunks of at most ``chunk`` (the fewest that fit), so the padding
        of the last chunk is below one geometry per chunk instead of up to a whole chunk. A
        function of the setting alone, so a product gives the same numbers in any sweep;
        Table I's scenes use it too, so they share the scheme comparison's shapes (and
        compiled kernels)."""
        s = as_settings(point).view("sampling")
        return balanced_chunk(max(g for _, g in scene_split(s.n_geometries, s.n_cavs)),
                              s.chunk_size)

    def scenes(self, point: Point, n_cavs: int, n_geometries: int
               ) -> Iterator[tuple[SceneChunk, int]]:
        """``(chunk, n_valid)`` for ``n_geometries`` scenes of ``n_cavs`` CAVs."""
        s = as_settings(point)
        size = self.chunk_size(s)
        scene_settings = s.view(*SCENE_STAGES)
        for i in range(math.ceil(n_geometries / size)):
            chunk = scene_chunk(self._run_id, scene_settings, n_cavs, i, size)
            yield chunk, min(size, n_geometries - i * size)

    # -- tasks -----------------------------------------------------------------------
    def point_tasks(self, kind: str, point: Point, options: tuple) -> list[ChunkKey]:
        """The tasks of one setting of a product, in reduction order."""
        s = as_settings(point)
        size = self.chunk_size(s)
        if kind == "table1":
            split = [(max(options), s.n_geometries)]
        else:
            split = scene_split(s.n_geometries, s.n_cavs)
        sha = self.table_sha256(s.ap_table) if "ap_table" in PRODUCT_STAGES[kind] else ""
        return [ChunkKey(kind, s, n_cavs, i, size, min(size, n_geom - i * size), options, sha)
                for n_cavs, n_geom in split for i in range(math.ceil(n_geom / size))]

    def tasks(self) -> list[ChunkKey]:
        """Every task of the plan, in the order the products reduce them."""
        out = []
        for study in self.plan.studies:
            if study.kind in _TASK_OPTIONS:
                options = _TASK_OPTIONS[study.kind](study)
                for point in study.points:
                    out += self.point_tasks(study.kind, point, options)
        return out

    def work(self) -> ChunkWork:
        """The task function (it carries the loaded AP tables and the allocator)."""
        return ChunkWork(self._run_id, dict(self.tables), self.allocator)

    def chunk_task(self, key: ChunkKey) -> dict:
        """One task's result (reduced by the point methods in the keys' order):

        * ``schemes``: ``{scheme: {ap50, ap70: [n_valid] per-geometry AP, and the chunk's
          link-statistic sums (:func:`_link_sums`)}}``;
        * ``table1``: ``{"n": n_valid, "sums": {"M CONDITION": [sum AP@0.5, sum AP@0.7]}}``;
        * ``min_bandwidth``: ``{"READING SCHEME": [n_valid] least total bandwidth, Hz}``.
        """
        s = key.settings
        scene = scene_chunk(self._run_id, s.view(*SCENE_STAGES), key.n_cavs, key.chunk_index,
                            key.size)
        chunk = {"schemes": self._schemes_chunk, "table1": self._table1_chunk,
                 "min_bandwidth": self._min_bandwidth_chunk}[key.kind]
        return chunk(s, scene, key.n_valid, key.options,
                     turn=task_turn(key.n_cavs, key.chunk_index))

    def _schemes_chunk(self, s: Settings, scene: SceneChunk, n: int, schemes, *,
                       turn: int = 0) -> dict:
        table = self.table(s.ap_table, s.ap_convention)
        keep = keep_mask(s.view("judger"), scene) if scene.n_cavs > 1 else None
        out = dict.fromkeys(schemes)  # filled in the task's turn (task_turn)

        def ap_of(res):
            return predict(table, scene, res["fused"], res["alpha"], res["age_s"],
                           clamp_latency=s.clamp_latency)

        for name in _in_turn(tuple(schemes), turn):
            if scene.n_cavs == 1:
                res = _nothing_fused(scene)
                a50, a70 = ap_of(res)
            elif name == judgers.ORACLE:  # the one row that is not an allocation scheme
                best = judgers.oracle_delivery(
                    scene.present, scene.n_cavs - 1,
                    lambda mask: self.delivered(s, judgers.BASE, scene, mask), ap_of,
                    lambda: _nothing_fused(scene))
                res, a50, a70 = best["delivery"], best["ap50"], best["ap70"]
            else:
                res = self.delivered(s, name, scene, keep)
                a50, a70 = ap_of(res)
            out[name] = dict(ap50=a50[:n], ap70=a70[:n], **_link_sums(res, scene, n))
        return out

    def _table1_chunk(self, s: Settings, scene: SceneChunk, n: int, cavs, *,
                      turn: int = 0) -> dict:  # one allocation kernel (C-AOL's): no turn
        table = self.table(s.ap_table, s.ap_convention)
        sums = {}
        for m in cavs:
            sub = scene.nearest(m - 1)
            for cond in ("ideal", "non-ideal"):
                if m == 1:
                    res = _nothing_fused(sub)
                elif cond == "ideal":  # every one of the nearest m-1 fused, alpha 1, no delay
                    shape = sub.distance_m.shape
                    res = dict(fused=sub.present, alpha=np.ones(shape), age_s=np.zeros(shape))
                else:
                    res = self.delivered(s, "C-AOL", sub, None)
                a50, a70 = predict(table, sub, res["fused"], res["alpha"], res["age_s"],
                                   clamp_latency=s.clamp_latency)
                sums[f"{m} {cond}"] = np.array([a50[:n].sum(), a70[:n].sum()])
        return {"n": n, "sums": sums}

    def _min_bandwidth_chunk(self, s: Settings, scene: SceneChunk, n: int, schemes, *,
                             turn: int = 0) -> dict:
        mb = s.view("min_bandwidth")
        keep = keep_mask(s.view("judger"), scene) if scene.n_cavs > 1 else None
        out = {f"{reading} {name}": None for name in schemes
               for reading in MIN_BANDWIDTH_READINGS}  # filled in the task's turn
        for name in _in_turn(tuple(schemes), turn):
            spec = self.scheme(s, name)
            for reading in MIN_BANDWIDTH_READINGS:
                if scene.n_cavs == 1 or not spec.fuses:
                    out[f"{reading} {name}"] = np.zeros(n)
                    continue
                w = self.allocator.min_bandwidth_hz(
                    spec, **_link_arguments(spec, scene, keep, mb),
                    alpha_target=mb.alpha_target, on_infeasible="inf", reading=reading)
                out[f"{reading} {name}"] = np.asarray(w, np.float64)[:n]
        return out

    def prefetch(self, keys: list[ChunkKey]) -> None:
        """Run the tasks not yet done, all at once (an executor keeps its workers busy)."""
        todo = [k for k in dict.fromkeys(keys) if k not in self._done]
        if todo:
            self._done.update(run_tasks(self.work(), todo, executor=self.executor,
                                        checkpoints=self.checkpoints,
                                        progress=lambda _key: self.tick(1)))

    def compute(self, keys: list[ChunkKey]) -> list[dict]:
        """The tasks' results in the keys' order (each result is handed out once)."""
        self.prefetch(keys)
        return [self._done.pop(k) for k in keys]

    def run_tasks(self, first: str | None = None, then: Callable[[], None] | None = None
                  ) -> None:
        """Every task of the plan at once (an executor keeps all its workers busy), each
        point reduced as soon as its last task is in: the per-geometry results of the
        finished points are not kept (the serial executor holds one point's at a time).

        ``first``: a study kind whose tasks are handed out before the others'; ``then()``
        is called once, as soon as every point of that kind is reduced (at once if the
        plan has none)."""
        points, owners = [], {}
        for study in sorted(self.plan.studies, key=lambda st: st.kind != first):
            if study.kind in _TASK_OPTIONS:
                options = _TASK_OPTIONS[study.kind](study)
                for point in study.points:
                    s = as_settings(point)
                    keys = self.point_tasks(study.kind, s, options)
                    for k in keys:
                        owners.setdefault(k, []).append(len(points))
                    points.append([study.kind, s, options, len(set(keys))])
        # A scheme comparison whose tasks are its own is reduced as its chunks arrive, in
        # key order (its bootstrap overlaps the tasks still running).
        streams: dict[ChunkKey, _SchemeReduction] = {}
        for kind, s, options, _ in points:
            keys = self.point_tasks(kind, s, options) if kind == "schemes" else []
            if keys and all(len(owners[k]) == 1 for k in keys) \
                    and (s, options) not in self._streams:
                red = self._streams[(s, options)] = _SchemeReduction(s, options, keys)
                streams.update(dict.fromkeys(keys, red))
        waiting = sum(p[0] == first for p in points)  # points of kind ``first`` not reduced
        if then is not None and waiting == 0:
            then()
        todo = [k for k in owners if k not in self._done]
        finished = run_tasks(self.work(), todo, executor=self.executor,
                             checkpoints=self.checkpoints, progress=lambda _key: self.tick(1))
        done = ((k, self._done[k]) for k in owners if k in self._done)
        for key, result in itertools.chain(list(done), finished):
            self._done[key] = result
            if key in streams:
                streams[key].feed(self._done)
            for j in owners[key]:
                points[j][3] -= 1
                if points[j][3] == 0:
                    kind, s, options, _ = points[j]
                    rows = getattr(self, _POINT_METHOD[kind])(s, options)
                    self._rows[(kind, s, options)] = rows
                    if kind == first:
                        waiting -= 1
                        if then is not None and waiting == 0:
                            then()

    def _reduced(self, kind: str, s: Settings, options: tuple) -> list[dict] | None:
        return self._rows.pop((kind, s, options), None)

    def codec(self, name: str) -> delivery.Codec:
        if name not in self._codecs:
            self._codecs[name] = codec_of(self.table(name))
        return self._codecs[name]

    def link_table(self, name: str, ap_convention: str | None = None) -> delivery.LinkTable:
        if (name, ap_convention) not in self._link_tables:
            self._link_tables[name, ap_convention] = link_table_of(self.table(name, ap_convention))
        return self._link_tables[name, ap_convention]

    @staticmethod
    def scheme(point: Point, scheme: str) -> allocation.Scheme:
        """The description of ``scheme`` under the setting's allocation reading."""
        reading = allocation_reading(as_settings(point).view("allocation").allocation)
        return SCHEMES[scheme].under(reading)

    def allocate(self, point: Point, scheme: str, scene: SceneChunk, keep: np.ndarray | None
                 ) -> dict[str, np.ndarray]:
        """One scheme's allocation over a chunk (weights = normalised scores for a weighted
        scheme, the judger's mask for one that uses the judger): ``transmits``,
        ``capacity_bps`` and ``bandwidth_hz``, ``[c, K]``."""
        s = as_settings(point).view("allocation")
        spec = self.scheme(point, scheme)
        res = self.allocator.allocate(
            spec, **_link_arguments(spec, scene, keep, s), bandwidth_hz=s.bandwidth_hz,
            n_subchannels=s.n_subchannels, joint_power=s.joint_power)
        return dict(
            transmits=np.asarray(res.fused) & scene.present,
            capacity_bps=np.asarray(res.capacity_bps),
            bandwidth_hz=np.asarray(res.bandwidth_hz),
        )

    def deliver(self, point: Point, scheme: str, scene: SceneChunk, alloc: dict) -> dict:
        """The delivery of an allocation (:func:`scjax.delivery.deliver`), ``[c, K]`` each:
        ``fused``, ``alpha``, ``bits_sent``, ``transmit_time_s``, ``age_s``, ``late``,
        plus the allocation's ``transmits`` and ``bandwidth_hz``."""
        s = as_settings(point)
        d = s.view("delivery")
        timing = delivery.Timing.from_names(age=d.age, late=d.late, adjuster=d.adjuster,
                                            age_charge=d.age_charge, frame_bits=d.frame_bits,
                                            frame_interval_s=d.frame_interval_s,
                                            processing_latency_s=d.processing_latency_s,
                                            latency_jitter_s=d.latency_jitter_s)
        if not SCHEMES[scheme].compresses:
            timing = timing.uncompressed()
        table = self.link_table(s.ap_table, s.ap_convention) if timing.adjuster.needs_link_table else None
        out = delivery.deliver(jnp.asarray(alloc["capacity_bps"]), jnp.asarray(alloc["transmits"]),
                               timing=timing, codec=self.codec(s.ap_table),
                               distance_m=jnp.asarray(scene.distance_m), link_table=table,
                               key=latency_key(scene) if timing.latency_jitter_s > 0 else None)
        res = {f.name: np.asarray(getattr(out, f.name)) for f in dataclasses.fields(out)}
        return res | dict(transmits=alloc["transmits"], bandwidth_hz=alloc["bandwidth_hz"])

    def delivered(self, point: Point, scheme: str, scene: SceneChunk, keep: np.ndarray | None
                  ) -> dict:
        """Allocation, then delivery, of one scheme over a chunk."""
        return self.deliver(point, scheme, scene, self.allocate(point, scheme, scene, keep))

    def total_chunks(self) -> int:
        total = 0
        for study in self.plan.studies:
            for p in study.points:
                s = as_settings(p)
                size = self.chunk_size(s)
                if study.kind == "table1":
                    total += math.ceil(s.n_geometries / size)
                elif study.kind in ("schemes", "min_bandwidth"):
                    total += sum(math.ceil(g / size)
                                 for _, g in scene_split(s.n_geometries, s.n_cavs))
        return total

    def run(self, figure_data: Callable[[Results], None] | None = None) -> Results:
        """Every product of the plan.

        ``figure_data``: when the plan's figures need nothing from the scheme comparison
        (:func:`early_figures`), the minimum-bandwidth study's tasks run first and
        ``figure_data`` is called once, as soon as they are in, with a :class:`Results`
        holding the figures' products (``min_bandwidth``, ``score_distance``,
        ``score_scatter``), so that the figures are drawn while the other tasks run. The
        products are the same either way.
        """
        self.load_tables()
        out = Results()
        early = figure_data is not None and early_figures(self.plan)

        def figures_ready() -> None:
            self._figure_products(out)
            figure_data(dataclasses.replace(out))

        self.run_tasks(first="min_bandwidth" if early else None,
                       then=figures_ready if early else None)
        for study in self.plan.studies:
            if study.kind == "schemes":
                out.results, out.contrasts, out.links = self.run_schemes(study)
            elif study.kind == "table1":
                out.table1 = self.run_table1(study)
            elif study.kind == "judger_fit":
                out.judger_fit, out.judger_fit_grid = self.run_judger_fit(study)
        self._figure_products(out)
        if maps_regimes(self.plan):
            out.regimes = regimes.regime_frame(out.contrasts, out.min_bandwidth)
        out.tables = dict(self.tables)
        return out

    def _figure_products(self, out: Results) -> None:
        """The minimum-bandwidth and score-distance products into ``out`` (those not in yet)."""
        study = self.plan.study("min_bandwidth")
        if study is not None and out.min_bandwidth is None:
            out.min_bandwidth = self.run_min_bandwidth(study)
        study = self.plan.study("score_distance")
        if study is not None and out.score_distance is None:
            out.score_distance, out.score_scatter = self.run_score_distance(study)

    # -- products --------------------------------------------------------------------
    def allocations(self, point: Point, schemes=SCHEMES
                    ) -> Iterator[tuple[SceneChunk, int, dict[str, dict]]]:
        """``(chunk, n_valid, {scheme: delivery})`` over the setting's scene mix (the
        judger's mask for a scheme that uses it; nothing fused in 1-CAV scenes): each
        scheme's allocation followed by its delivery (:meth:`delivered`).
        ``schemes``: scheme names (default: all of :data:`scjax.allocation.SCHEMES`)."""
        s = as_settings(point)
        judge = s.view("judger")
        for n_cavs, n_geom in scene_split(s.n_geometries, s.n_cavs):
            for scene, n in self.scenes(s, n_cavs, n_geom):
                keep = keep_mask(judge, scene) if n_cavs > 1 else None
                yield scene, n, {name: (_nothing_fused(scene) if n_cavs == 1
                                        else self.delivered(s, name, scene, keep))
                                 for name in schemes}

    def scheme_point(self, point: Point, schemes=SCHEME_ROWS
                     ) -> tuple[list[dict], list[dict], list[dict]]:
        """The schemes at one setting: one row each (AP, interval, link statistics), and one
        row per paired contrast and metric (:data:`scjax.sweep.regimes.CONTRASTS`: mean
        difference and its bootstrap interval, the same resamples as the schemes')."""
        s = as_settings(point)
        schemes = tuple(schemes)
        if (done := self._reduced("schemes", s, schemes)) is not None:
            return done
        keys = self.point_tasks("schemes", s, schemes)
        reduction = self._streams.pop((s, schemes), None) or _SchemeReduction(s, schemes, keys)
        for chunk in self.compute(keys[reduction.n_fed:]):
            reduction.add(chunk)
        return reduction.rows()

    def run_schemes(self, study: Study) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
        """results.csv's frame, the paired contrasts of every setting, and links.csv's."""
        rows, contrasts, links = [], [], []
        for values in study.points:
            key_cols = _key_columns(study, values)
            point_rows, point_contrasts, point_links = self.scheme_point(values)
            rows += [key_cols | row for row in point_rows]
            contrasts += [key_cols | row for row in point_contrasts]
            links += [key_cols | row for row in point_links]
        frame = pd.DataFrame(rows)
        key_names = [KEYS[k].column for k in study.columns]
        cols = ["scheme", *key_names, "ap50", "ap70", "ap50_ci_low", "ap50_ci_high",
                *LINK_COLUMNS]
        cframe = pd.DataFrame(contrasts, columns=["contrast", "metric", *key_names,
                                                  "difference", "ci_low", "ci_high"])
        from scjax.sweep.links import COLUMNS as LINK_BIN_COLUMNS

        lframe = pd.DataFrame(links, columns=["scheme", *key_names, *LINK_BIN_COLUMNS])
        return frame[cols], cframe, lframe

    def run_judger_fit(self, study: Study) -> tuple[pd.DataFrame, pd.DataFrame]:
        """judger_fit.csv (per setting: the paper's and the fitted thresholds, their mean
        AP@0.7 on the fit seed, the contrasts on the report seed) and the fit's grid."""
        rows, grids = [], []
        for values in study.points:
            cols = _key_columns(study, values)
            report = study.options["report_seed"]
            report = values["seed"] + 1 if report is None else report
            point_rows, grid = judgers.judger_fit_rows(self, values, report_seed=report)
            rows += [cols | r for r in point_rows]
            grids += [cols | dict(zip(("distance_factor", "threshold_3cav", "threshold_4cav",
                                       "fit_ap70"), g, strict=True)) for g in grid]
        return pd.DataFrame(rows), pd.DataFrame(grids)

    def table1_point(self, point: Point, cavs: tuple[int, ...]) -> list[dict]:
        """Table I at one setting: the nearest n-1 collaborators of max(cavs)-CAV scenes."""
        s, cavs = as_settings(point), tuple(cavs)
        if (rows := self._reduced("table1", s, cavs)) is not None:
            return rows
        sums = {(n, c): np.zeros(2) for n in cavs for c in ("ideal", "non-ideal")}
        count = 0
        for chunk in self.compute(self.point_tasks("table1", s, cavs)):
            for (m, cond), total in sums.items():
                total += chunk["sums"][f"{m} {cond}"]
            count += chunk["n"]
        rows = []
        for (m, cond), (s50, s70) in sums.items():
            rows.append(dict(n_cavs=m, condition=cond, ap50=s50 / count, ap70=s70 / count))
        return rows

    def run_table1(self, study: Study) -> pd.DataFrame:
        rows = []
        for values in study.points:
            extra = {KEYS[k].column: _column_value(k, values[k]) for k in study.varying}
            for row in self.table1_point(values, study.options["cavs"]):
                rows.append(extra | row)
        frame = pd.DataFrame(rows)
        cols = [*(KEYS[k].column for k in study.varying), "n_cavs", "condition", "ap50", "ap70"]
        return frame[cols].reset_index(drop=True)

    def min_bandwidth_point(self, point: Point, schemes) -> list[dict]:
        """Each scheme's least total bandwidth giving every fused link alpha >= alpha_target,
        per geometry, under both readings (:data:`scjax.allocation.MIN_BANDWIDTH_READINGS`),
        summarised over the geometries where every fused link can reach the target: the
        ``min_bandwidth_quantile`` (default the median), the quartiles, the infeasible
        share; SmartCooper's rows carry its reduction against C-AOL on the geometries where
        both are feasible (the same quantile of each)."""
        s = as_settings(point)
        schemes = tuple(schemes)
        if (rows := self._reduced("min_bandwidth", s, schemes)) is not None:
            return rows
        mb = s.view("min_bandwidth")
        chunks = self.compute(self.point_tasks("min_bandwidth", s, schemes))
        need = {(r, name): [c[f"{r} {name}"] for c in chunks]
                for r in MIN_BANDWIDTH_READINGS for name in schemes}
        q = mb.min_bandwidth_quantile
        rows = []
        for reading in MIN_BANDWIDTH_READINGS:
            for name in schemes:
                w = np.concatenate(need[reading, name])
                rows.append(dict(scheme=name, reading=reading, **_need_summary(w, q),
                                 reduction_vs_caol_pct=float("nan")))
            if "SmartCooper" in schemes and "C-AOL" in schemes:
                rows[-len(schemes) + schemes.index("SmartCooper")]["reduction_vs_caol_pct"] = (
                    paired_reduction_pct(np.concatenate(need[reading, "SmartCooper"]),
                                         np.concatenate(need[reading, "C-AOL"]), q))
        return rows

    def run_min_bandwidth(self, study: Study) -> pd.DataFrame:
        rows = []
        for values in study.points:
            for row in self.min_bandwidth_point(values, study.options["schemes"]):
                rows.append(_key_columns(study, values) | row)
        frame = pd.DataFrame(rows)
        cols = ["scheme", *(KEYS[k].column for k in study.columns), "reading",
                "min_bandwidth_mhz", "q25_mhz", "q75_mhz", "infeasible_fraction",
                "reduction_vs_caol_pct"]
        return frame[cols]

    def run_score_distance(self, study: Study) -> tuple[pd.DataFrame, pd.DataFrame | None]:
        """Exact score curve per setting, and the sampled collaborators of the first setting
        (their scores are the pipeline's own, Monte Carlo unless ``coverage=exact``)."""
        curves = []
        for values in study.points:
            c = score_curve(values, study.options["max_distance"], study.options["n_distances"])
            for k in study.varying:
                c.insert(0, KEYS[k].column, _column_value(k, values[k]))
            curves.append(c)
        first = as_settings(study.points[0])
        judge = first.view("judger")
        scatter = []
        for n_cavs, n_geom in scene_split(first.n_geometries, first.n_cavs):
            if n_cavs == 1:
                continue
            scene, n = next(self.scenes(first, n_cavs, n_geom))
            n = min(n, _SCATTER_PER_SCENE)
            here = scene.present[:n]
            keep = keep_mask(judge, scene)[:n]
            scatter.append(pd.DataFrame(dict(
                distance_m=scene.distance_m[:n][here], score_norm=scene.score_norm[:n][here],
                n_cavs=n_cavs, kept=keep[here])))
        scat = pd.concat(scatter, ignore_index=True) if scatter else None
        return pd.concat(curves, ignore_index=True), scat


def score_curve(point: Point, max_distance: float | None, n_distances: int) -> pd.DataFrame:
    """Closed-form Eq. 5 score vs collaborator distance, in m^2 and normalised."""
    s = as_settings(point).view("score_curve")
    hi = max_distance if max_distance is not None else 1.1 * (s.d_single_m + s.d_max_m)
    dist = np.linspace(0.0, hi, n_distances)
    radii = dict(d_single_m=s.d_single_m, d_max_m=s.d_max_m)
    exact = np.asarray(coverage.exact_scores_m2(dist, **radii))
    # "peer" normalises by the best collaborator of a scene, which a curve does not have.
    norm_kind = "disk" if s.normalisation == "peer" else s.normalisation
    norm = np.asarray(judger.normalised_score(exact, normalisation=norm_kind, **radii))
    return pd.DataFrame(dict(distance_m=dist, score_m2=exact, score_norm=norm))


def _need_summary(w_hz: np.ndarray, q: float) -> dict:
    """The statistics of per-geometry minimum bandwidths (Hz; ``inf``: infeasible) over the
    feasible geometries, in MHz (NaN when none is feasible)."""
    finite = w_hz[np.isfinite(w_hz)]
    stat = (lambda p: quantile_over_geometries(finite, p) / 1e6) if finite.size else (
        lambda p: float("nan"))
    return dict(min_bandwidth_mhz=stat(q), q25_mhz=stat(0.25), q75_mhz=stat(0.75),
                infeasible_fraction=float(np.mean(~np.isfinite(w_hz))) if w_hz.size else 0.0)


def paired_reduction_pct(better_hz: np.ndarray, base_hz: np.ndarray, q: float) -> float:
    """``100 (1 - Q(better) / Q(base))`` with Q the ``q``-quantile over the geometries where
    both are finite (NaN when there are none or the base's is 0)."""
    both = np.isfinite(better_hz) & np.isfinite(base_hz)
    if not both.any():
        return float("nan")
    b = quantile_over_geometries(base_hz[both], q)
    return float(100.0 * (1.0 - quantile_over_geometries(better_hz[both], q) / b)) if b > 0 \
        else float("nan")


def _link_arguments(spec, scene: SceneChunk, keep, s) -> dict:
    """The link inputs :func:`~scjax.allocation.allocate` and
    :func:`~scjax.allocation.min_bandwidth_hz` share: the gains (absent slots silenced), the
    scheme's weights and judger mask, and the radio settings of ``s`` under their names."""
    return dict(
        gain_linear=_links(scene),
        weights=scene.score_norm if spec.weighted else None,
        keep=keep if spec.uses_judger else None,
        tx_power_mw=s.tx_power_mw,
        frame_bits=s.frame_bits,
        frame_interval_s=s.frame_interval_s,
        noise_psd_dbm_hz=s.noise_psd_dbm_hz,
        noise_figure_db=s.noise_figure_db,
        solver=s.solver,
    )


def _nothing_fused(scene: SceneChunk) -> dict:
    shape = scene.distance_m.shape
    zeros, no = np.zeros(shape), np.zeros(shape, bool)
    return dict(fused=no, transmits=no, late=no, alpha=zeros, age_s=zeros, bits_sent=zeros,
                transmit_time_s=zeros, bandwidth_hz=zeros)


def maps_regimes(plan) -> bool:
    """Whether ``plan``'s scheme comparison is a complete grid, which gets a regime map
    (``regimes.csv`` and its figure, :mod:`scjax.sweep.regimes`)."""
    schemes = plan.study("schemes")
    return schemes is not None and is_complete_grid(schemes)


def draws_figures(plan) -> bool:
    """Whether ``plan``'s results include a figure (the minimum-bandwidth figure, the
    score-distance figure, or the regime map)."""
    return (plan.study("min_bandwidth") is not None or plan.study("score_distance") is not None
            or maps_regimes(plan))


def early_figures(plan) -> bool:
    """Whether ``plan`` draws figures and all of them come from the minimum-bandwidth and
    score-distance studies (no regime map, which needs the scheme comparison): then
    :meth:`Runner.run` can hand their data over before the scheme tasks end."""
    return draws_figures(plan) and not maps_regimes(plan)


def is_complete_grid(study: Study) -> bool:
    """The study's points are, for every combination of its other varying keys (a panel of
    the regime map, scjax.sweep.regimes), the full product of that panel's powers and
    bandwidths, with two or more bandwidths in every panel and two or more powers in one:
    each heat map of the regime map has every cell. (The product of two or more powers,
    bandwidths and the other varying keys is one such study; a union of grids, such as
    the regime sweep's timing axes at one power beside its power axis, is another.)"""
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


def _column_value(key: str, value):
    return format_value(value) if isinstance(value, tuple) else value


def _key_columns(study: Study, values: dict) -> dict:
    out = {}
    for k in study.columns:
        out[KEYS[k].column] = _column_value(k, values[k])
    return out
