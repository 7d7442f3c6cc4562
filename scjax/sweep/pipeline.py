"""The sweep pipeline: compose the stages for every setting of a resolved plan.

Per setting (docs/design.md data flow)::

    sample geometries (3- and 4-CAV scenes)  -> link gains [G, K]
    -> coverage scores (Monte Carlo or exact) -> normalised scores -> judger keep mask
    -> allocation per scheme (weights = normalised scores for the weighted schemes)
    -> alpha, latency, fused -> AP table -> AP per geometry
    -> mean AP, 95% paired bootstrap interval over geometries, link statistics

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
import math
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import jax
import numpy as np
import pandas as pd

from scjax import allocation, ap_table, channel, coverage, geometry, judger
from scjax.allocation import SCHEMES
from scjax.sweep.config import PRODUCT_STAGES, Plan, Study
from scjax.sweep.keys import KEYS, SCENE_STAGES, Settings, as_settings, format_value
from scjax.sweep.stats import bootstrap_mean_ci, quantile_over_geometries

_CACHE_BYTES = 256 << 20
_DROP_STREAM = 0xD209  # the host-side stream that picks the slots a scene size leaves empty
_SCATTER_PER_SCENE = 1000  # sampled collaborators per scene size in the score figure

Point = Settings | Mapping[str, Any]  # a point of the plan, or its settings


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
    """

    n_cavs: int
    distance_m: np.ndarray
    present: np.ndarray
    gain_linear: np.ndarray
    score_m2: np.ndarray
    score_norm: np.ndarray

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
                          take(self.score_m2), take(self.score_norm))


#: Collaborator slots of every chunk: the most any scene has (scjax.geometry.MAX_CAVS - 1).
SLOTS = geometry.MAX_CAVS - 1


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


def compute_scene_chunk(s, n_cavs: int, chunk_index: int, size: int) -> SceneChunk:
    """Geometries, link gains and coverage scores of one chunk (no setting-dependent stage).

    ``s``: ``Settings.view(*SCENE_STAGES)`` (or the full settings). Scenes are drawn with
    :data:`SLOTS` collaborators and ``SLOTS - (n_cavs - 1)`` of them are then removed at
    random (those beyond the collaborator range first). The sampler draws its
    collaborators uniformly among the vehicles in range, so the ones left are distributed
    exactly as a direct draw of ``n_cavs - 1``; the removed vehicles stay on the road
    (they may still block a line of sight, as any other vehicle).
    """
    key = scene_key(s.seed, n_cavs, chunk_index)
    k_geo, k_chan, k_cov = jax.random.split(key, 3)
    geo = geometry.sample_highway(k_geo, size, n_cavs=SLOTS + 1, config=highway_config(s))
    dist = np.asarray(geo.cav_distance_m)
    in_range = np.asarray(geo.cav_in_range)
    rng = np.random.default_rng([s.seed, n_cavs, chunk_index, _DROP_STREAM])
    priority = rng.random(in_range.shape) + in_range
    rank = np.argsort(np.argsort(priority, axis=1), axis=1)  # 0 = removed first
    present = in_range & (rank >= SLOTS - (n_cavs - 1))
    gain = np.asarray(channel.link_gain_linear(k_chan, geo, config=channel_config(s)))
    radii = dict(d_single_m=s.d_single_m, d_max_m=s.d_max_m)
    if s.coverage == "exact":
        score = coverage.exact_scores_m2(dist, **radii)
    else:
        score, _ = coverage.coverage_scores(k_cov, geo.ego_xy_m, geo.cav_xy_m,
                                            coverage_samples=s.coverage_samples, **radii)
    score = np.where(present, np.asarray(score), 0.0).astype(dist.dtype)
    norm = np.asarray(judger.normalised_score(score, normalisation=s.normalisation, **radii))
    return SceneChunk(n_cavs, dist, present, gain, score, np.where(present, norm, 0.0))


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


def predict(table, scene: SceneChunk, fused, alpha, latency_s, *, clamp_latency: bool
            ) -> tuple[np.ndarray, np.ndarray]:
    """Per-geometry ``(ap50, ap70)`` from the AP table (no collaborator fused: the ego alone)."""
    ap50, ap70 = table.predict(fused=fused, alpha=alpha, latency_ms=np.asarray(latency_s) * 1e3,
                               distance_m=scene.distance_m, clamp_latency=clamp_latency)
    return np.asarray(ap50, np.float64), np.asarray(ap70, np.float64)


class _LinkStats:
    """Running sums of the link statistics of one scheme at one setting."""

    def __init__(self):
        self.alpha = self.latency_s = self.bandwidth_hz = 0.0
        self.fused = self.links = self.geometries = 0

    def add(self, res: dict, present: np.ndarray, n: int) -> None:
        f = res["fused"][:n]
        self.alpha += float(np.sum(res["alpha"][:n], where=f))
        self.latency_s += float(np.sum(res["latency_s"][:n], where=f))
        self.bandwidth_hz += float(np.sum(res["bandwidth_hz"][:n]))
        self.fused += int(f.sum())
        self.links += int(present[:n].sum())
        self.geometries += n

    def row(self) -> dict:
        nan = float("nan")
        return dict(
            mean_alpha=self.alpha / self.fused if self.fused else nan,
            mean_latency_ms=1e3 * self.latency_s / self.fused if self.fused else nan,
            fused_fraction=self.fused / self.links if self.links else nan,
            bandwidth_used_mhz=self.bandwidth_hz / self.geometries / 1e6,
        )


@dataclasses.dataclass
class Results:
    """Everything a sweep computed (frames are ``None`` for products the sweep lacks)."""

    results: pd.DataFrame | None = None
    table1: pd.DataFrame | None = None
    min_bandwidth: pd.DataFrame | None = None
    score_distance: pd.DataFrame | None = None
    score_scatter: pd.DataFrame | None = None
    tables: dict[str, Any] = dataclasses.field(default_factory=dict)


class Runner:
    """Runs a :class:`~scjax.sweep.config.Plan`; ``tick(n)`` reports finished chunks.

    Args:
        plan: the resolved sweep.
        tick: called with the number of chunks finished (progress).
        allocator: the allocation stage, an object with :func:`~scjax.allocation.allocate`
            and :func:`~scjax.allocation.min_bandwidth_hz` (default: :mod:`scjax.allocation`).
        load_table: AP table by name (default: :func:`scjax.ap_table.load`).

    The point-level methods (:meth:`scheme_point`, :meth:`min_bandwidth_point`,
    :meth:`table1_point`, :meth:`allocations`, :meth:`scenes`) take a point of the plan
    (key values) or its :class:`~scjax.sweep.keys.Settings`.
    """

    def __init__(self, plan: Plan, tick: Callable[[int], None] | None = None, *,
                 allocator=None, load_table: Callable[[str], Any] | None = None):
        self.plan = plan
        self.tick = tick or (lambda n: None)
        self.allocator = allocation if allocator is None else allocator
        self.load_table = ap_table.load if load_table is None else load_table
        self._cache: dict[tuple, SceneChunk] = {}
        self._cache_bytes = 0
        self.tables: dict[str, Any] = {}

    # -- shared pieces ---------------------------------------------------------------
    def table(self, name: str):
        if name not in self.tables:
            self.tables[name] = self.load_table(name)
        return self.tables[name]

    def load_tables(self) -> None:
        """Load every AP table the plan names (fails before any computation)."""
        for study in self.plan.studies:
            if "ap_table" in PRODUCT_STAGES[study.kind]:
                for p in study.points:
                    self.table(as_settings(p).ap_table)

    @staticmethod
    def chunk_size(point: Point) -> int:
        """Geometries per chunk at a setting: ``chunk``, or less when the setting's scene
        streams (its geometries split over the scene mix) are shorter. A function of the
        setting alone, so a product gives the same numbers in any sweep; Table I's scenes
        use it too, so they share the scheme comparison's shapes (and compiled kernels)."""
        s = as_settings(point).view("sampling")
        return min([s.chunk_size] + [g for _, g in scene_split(s.n_geometries, s.n_cavs)])

    def scenes(self, point: Point, n_cavs: int, n_geometries: int
               ) -> Iterator[tuple[SceneChunk, int]]:
        """``(chunk, n_valid)`` for ``n_geometries`` scenes of ``n_cavs`` CAVs."""
        s = as_settings(point)
        size = self.chunk_size(s)
        scene_settings = s.view(*SCENE_STAGES)
        for i in range(math.ceil(n_geometries / size)):
            sig = (n_cavs, i, size, scene_settings)
            chunk = self._cache.get(sig)
            if chunk is None:
                chunk = compute_scene_chunk(scene_settings, n_cavs, i, size)
                if self._cache_bytes + chunk.nbytes <= _CACHE_BYTES:
                    self._cache[sig] = chunk
                    self._cache_bytes += chunk.nbytes
            yield chunk, min(size, n_geometries - i * size)

    def allocate(self, point: Point, scheme: str, scene: SceneChunk, keep: np.ndarray | None
                 ) -> dict[str, np.ndarray]:
        """One scheme's allocation over a chunk (weights = normalised scores for a weighted
        scheme, the judger's mask for one that uses the judger)."""
        s = as_settings(point).view("allocation")
        spec = SCHEMES[scheme]
        res = self.allocator.allocate(
            scheme,
            gain_linear=_links(scene),
            weights=scene.score_norm if spec.weighted else None,
            keep=keep if spec.uses_judger else None,
            tx_power_mw=s.tx_power_mw,
            bandwidth_hz=s.bandwidth_hz,
            n_subchannels=s.n_subchannels,
            frame_bits=s.frame_bits,
            frame_interval_s=s.frame_interval_s,
            noise_psd_dbm_hz=s.noise_psd_dbm_hz,
            noise_figure_db=s.noise_figure_db,
            joint_power=s.joint_power,
            solver=s.solver,
        )
        fused = np.asarray(res.fused) & scene.present
        return dict(
            fused=fused,
            alpha=np.asarray(res.alpha),
            latency_s=np.asarray(res.latency_s),
            bandwidth_hz=np.asarray(res.bandwidth_hz),
        )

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

    def run(self) -> Results:
        self.load_tables()
        out = Results()
        for study in self.plan.studies:
            if study.kind == "schemes":
                out.results = self.run_schemes(study)
            elif study.kind == "table1":
                out.table1 = self.run_table1(study)
            elif study.kind == "min_bandwidth":
                out.min_bandwidth = self.run_min_bandwidth(study)
            elif study.kind == "score_distance":
                out.score_distance, out.score_scatter = self.run_score_distance(study)
        out.tables = dict(self.tables)
        return out

    # -- products --------------------------------------------------------------------
    def allocations(self, point: Point, schemes=SCHEMES
                    ) -> Iterator[tuple[SceneChunk, int, dict[str, dict]]]:
        """``(chunk, n_valid, {scheme: allocation})`` over the setting's scene mix (the
        judger's mask for a scheme that uses it; nothing fused in 1-CAV scenes).
        ``schemes``: scheme names (default: all of :data:`scjax.allocation.SCHEMES`)."""
        s = as_settings(point)
        judge = s.view("judger")
        for n_cavs, n_geom in scene_split(s.n_geometries, s.n_cavs):
            for scene, n in self.scenes(s, n_cavs, n_geom):
                keep = keep_mask(judge, scene) if n_cavs > 1 else None
                yield scene, n, {name: (_nothing_fused(scene) if n_cavs == 1
                                        else self.allocate(s, name, scene, keep))
                                 for name in schemes}

    def scheme_point(self, point: Point, schemes=SCHEMES) -> list[dict]:
        """The schemes at one setting: one row each (AP, interval, link statistics)."""
        s = as_settings(point)
        table = self.table(s.ap_table)
        ap50 = {name: [] for name in schemes}
        ap70 = {name: [] for name in schemes}
        stats = {name: _LinkStats() for name in schemes}
        for scene, n, allocs in self.allocations(s, schemes):
            for scheme, res in allocs.items():
                a50, a70 = predict(table, scene, res["fused"], res["alpha"], res["latency_s"],
                                   clamp_latency=s.clamp_latency)
                ap50[scheme].append(a50[:n])
                ap70[scheme].append(a70[:n])
                stats[scheme].add(res, scene.present, n)
            self.tick(1)
        a50 = np.stack([np.concatenate(ap50[name]) for name in schemes], axis=1)
        a70 = np.stack([np.concatenate(ap70[name]) for name in schemes], axis=1)
        boot = s.view("bootstrap")
        low, high = bootstrap_mean_ci(a50, bootstrap_resamples=boot.bootstrap_resamples,
                                      ci_level=boot.ci_level, seed=boot.seed)
        rows = []
        for j, scheme in enumerate(schemes):
            rows.append(dict(scheme=scheme, ap50=float(a50[:, j].mean()),
                             ap70=float(a70[:, j].mean()), ap50_ci_low=float(low[j]),
                             ap50_ci_high=float(high[j]), **stats[scheme].row()))
        return rows

    def run_schemes(self, study: Study) -> pd.DataFrame:
        rows = []
        for values in study.points:
            for row in self.scheme_point(values):
                rows.append(_key_columns(study, values) | row)
        frame = pd.DataFrame(rows)
        cols = ["scheme", *(KEYS[k].column for k in study.columns), "ap50", "ap70", "ap50_ci_low",
                "ap50_ci_high", "mean_alpha", "mean_latency_ms", "fused_fraction",
                "bandwidth_used_mhz"]
        return frame[cols]

    def table1_point(self, point: Point, cavs: tuple[int, ...]) -> list[dict]:
        """Table I at one setting: the nearest n-1 collaborators of max(cavs)-CAV scenes."""
        s = as_settings(point)
        table = self.table(s.ap_table)
        scene_n = max(cavs)
        sums = {(n, c): np.zeros(2) for n in cavs for c in ("ideal", "non-ideal")}
        count = 0
        for scene, n in self.scenes(s, scene_n, s.n_geometries):
            for m in cavs:
                sub = scene.nearest(m - 1)
                for cond in ("ideal", "non-ideal"):
                    if m == 1:
                        res = _nothing_fused(sub)
                    elif cond == "ideal":  # every one of the nearest m-1 fused, alpha 1, no delay
                        shape = sub.distance_m.shape
                        res = dict(fused=sub.present, alpha=np.ones(shape), latency_s=np.zeros(shape))
                    else:
                        res = self.allocate(s, "C-AOL", sub, None)
                    a50, a70 = predict(table, sub, res["fused"], res["alpha"], res["latency_s"],
                                       clamp_latency=s.clamp_latency)
                    sums[(m, cond)] += (a50[:n].sum(), a70[:n].sum())
            count += n
            self.tick(1)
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
        per geometry, summarised by the ``min_bandwidth_quantile`` over geometries."""
        s = as_settings(point)
        judge, mb = s.view("judger"), s.view("min_bandwidth")
        need = {name: [] for name in schemes}
        for n_cavs, n_geom in scene_split(s.n_geometries, s.n_cavs):
            for scene, n in self.scenes(s, n_cavs, n_geom):
                keep = keep_mask(judge, scene) if n_cavs > 1 else None
                for scheme in schemes:
                    spec = SCHEMES[scheme]
                    if n_cavs == 1 or not spec.fuses:
                        need[scheme].append(np.zeros(n))
                        continue
                    w = self.allocator.min_bandwidth_hz(
                        scheme,
                        gain_linear=_links(scene),
                        weights=scene.score_norm if spec.weighted else None,
                        keep=keep if spec.uses_judger else None,
                        alpha_target=mb.alpha_target,
                        on_infeasible="inf",
                        tx_power_mw=mb.tx_power_mw,
                        frame_bits=mb.frame_bits,
                        frame_interval_s=mb.frame_interval_s,
                        noise_psd_dbm_hz=mb.noise_psd_dbm_hz,
                        noise_figure_db=mb.noise_figure_db,
                        solver=mb.solver,
                    )
                    need[scheme].append(np.asarray(w, np.float64)[:n])
                self.tick(1)
        rows = []
        for name in schemes:
            w = np.concatenate(need[name])
            rows.append(dict(scheme=name,
                             min_bandwidth_mhz=quantile_over_geometries(
                                 w, mb.min_bandwidth_quantile) / 1e6,
                             infeasible_fraction=float(np.mean(~np.isfinite(w)))))
        return rows

    def run_min_bandwidth(self, study: Study) -> pd.DataFrame:
        rows = []
        for values in study.points:
            for row in self.min_bandwidth_point(values, study.options["schemes"]):
                rows.append(_key_columns(study, values) | row)
        frame = pd.DataFrame(rows)
        cols = ["scheme", *(KEYS[k].column for k in study.columns), "min_bandwidth_mhz",
                "infeasible_fraction"]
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


def _nothing_fused(scene: SceneChunk) -> dict:
    shape = scene.distance_m.shape
    return dict(fused=np.zeros(shape, bool), alpha=np.zeros(shape), latency_s=np.zeros(shape),
                bandwidth_hz=np.zeros(shape))


def _column_value(key: str, value):
    return format_value(value) if isinstance(value, tuple) else value


def _key_columns(study: Study, values: dict) -> dict:
    out = {}
    for k in study.columns:
        out[KEYS[k].column] = _column_value(k, values[k])
    return out
