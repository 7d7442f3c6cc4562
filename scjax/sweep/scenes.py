"""Scene chunks: the setting-independent stages of the sweep (geometries, link gains,
coverage scores, normalised scores) over one fixed-shape chunk of scenes, and their cache.

Random numbers: every draw of a scene (positions, channel, Monte Carlo points) comes from
``fold_in(fold_in(PRNGKey(seed), n_cavs), chunk_index)`` and nothing else, so all settings
and all schemes of a sweep see the *same* scenes (common random numbers): a difference
between two cells is the setting's, not the sample's. A :class:`SceneCache` holds chunks
across the settings of one run, keyed by the settings of the scene stages
(:data:`~scjax.sweep.keys.SCENE_STAGES`): the only keys a chunk can read.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Iterator

import jax
import numpy as np

from scjax import channel, coverage, geometry, judger
from scjax._jit import cached_jit
from scjax.sweep.keys import SCENE_STAGES, as_settings

__all__ = ["SCORED_SLOTS", "SLOTS", "SceneCache", "SceneChunk", "balanced_chunk",
           "channel_config", "chunk_size", "compute_scene_chunk", "highway_config", "in_turn",
           "keep_mask", "latency_key", "links", "scene_key", "scene_split", "task_turn"]

#: Bytes of scene chunks a :class:`SceneCache` holds by default.
CACHE_BYTES = 256 << 20
_DROP_STREAM = 0xD209  # the host-side stream that picks the slots a scene size leaves empty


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
        source: what :func:`compute_scene_chunk` computed it from (its
            :meth:`SceneCache.signature`): two chunks of one source hold the same arrays;
            empty for a chunk made otherwise.
    """

    n_cavs: int
    distance_m: np.ndarray
    present: np.ndarray
    gain_linear: np.ndarray
    score_m2: np.ndarray
    score_norm: np.ndarray
    seed: int = 0
    chunk_index: int = 0
    source: tuple = dataclasses.field(default=(), compare=False, repr=False)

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
#: program of its own, which a cold start would compile too).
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


def in_turn(steps: tuple, turn: int) -> tuple:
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

    def exact():
        return coverage.exact_scores_m2(dist, **radii)

    def monte_carlo():
        # the kept slots are scored (each with the numbers it gets scoring all of them)
        out = np.zeros(kept.shape, dist.dtype)
        if n_cavs > 1:
            n_scored = max(n_cavs - 1, SCORED_SLOTS)
            slots = np.nonzero(rank >= SLOTS - n_scored)[1].reshape(size, n_scored)
            part, _ = coverage.coverage_scores(k_cov, geo.ego_xy_m, geo.cav_xy_m, slots=slots,
                                               coverage_samples=s.coverage_samples, **radii)
            np.put_along_axis(out, slots, np.asarray(part), axis=1)
        return out

    scores = dict(zip(coverage.METHODS, (monte_carlo, exact), strict=True))[s.coverage]
    done = {step: step() for step in in_turn((gains, scores), task_turn(n_cavs, chunk_index))}
    gain = done[gains]
    score = np.where(present, np.asarray(done[scores]), 0.0).astype(dist.dtype)
    norm = np.asarray(judger.normalised_score(score, normalisation=s.normalisation, **radii))
    return SceneChunk(n_cavs, dist, present, gain, score, np.where(present, norm, 0.0),
                      s.seed, chunk_index, SceneCache.signature(s, n_cavs, chunk_index, size))


def keep_mask(s, scene: SceneChunk) -> np.ndarray:
    """The judger's keep mask, ``[c, K]`` bool, for the judger stage's settings ``s``
    (``Settings.view("judger")`` or the full settings)."""
    return np.asarray(judger.judge(
        score_norm=scene.score_norm, distance_m=scene.distance_m, n_cavs=scene.n_cavs,
        d_max_m=s.d_max_m, threshold_3cav=s.threshold_3cav,
        threshold_4cav=s.threshold_4cav, distance_factor=s.distance_factor,
    ))


def links(scene: SceneChunk) -> np.ndarray:
    """Gains with the absent slots silenced (gain 0: no scheme lets them transmit)."""
    return np.where(scene.present, scene.gain_linear, 0.0).astype(scene.gain_linear.dtype)


def chunk_size(point) -> int:
    """Geometries per chunk at a setting: the longest scene stream (the setting's
    geometries split over the scene mix) when it fits in ``chunk``, else that stream split
    into equal chunks of at most ``chunk`` (the fewest that fit), so the padding of the last
    chunk is below one geometry per chunk. A function of the setting alone, so a product
    gives the same numbers in any sweep; every product's scenes use it, so they share
    shapes (and compiled kernels)."""
    s = as_settings(point).view("sampling")
    return balanced_chunk(max(g for _, g in scene_split(s.n_geometries, s.n_cavs)),
                          s.chunk_size)


class SceneCache:
    """Scene chunks of one run, computed once and shared by the settings that agree on
    the scene stages (at most ``max_bytes`` of them held; the rest recomputed on demand).

    A run that knows how often it will ask for each chunk says so (:meth:`expect`): a
    chunk is then held only while it will be asked for again (a chunk of one setting
    alone, as in a single large setting, is never held). Chunks it did not announce are
    held as before.

    Safe to share between threads: two threads asking for one missing chunk may both
    compute it (the same arrays), and one of them is kept."""

    def __init__(self, max_bytes: int = CACHE_BYTES):
        self.max_bytes = max_bytes
        self._chunks: dict[tuple, SceneChunk] = {}
        self._uses: dict[tuple, int] = {}  # announced requests not yet made
        self._bytes = 0
        self._lock = threading.Lock()

    @staticmethod
    def signature(s, n_cavs: int, chunk_index: int, size: int) -> tuple:
        """What identifies a chunk (``s``: settings, or their scene stages' view)."""
        return (n_cavs, chunk_index, size, s.view(*SCENE_STAGES) if hasattr(s, "view") else s)

    def expect(self, uses: dict[tuple, int]) -> None:
        """Announce requests: ``{signature: times it will be asked for}`` (added up)."""
        with self._lock:
            for sig, n in uses.items():
                self._uses[sig] = self._uses.get(sig, 0) + int(n)

    def get(self, s, n_cavs: int, chunk_index: int, size: int) -> SceneChunk:
        """:func:`compute_scene_chunk` of ``s = Settings.view(*SCENE_STAGES)`` (or the full
        settings, viewed here), cached."""
        sig = self.signature(s, n_cavs, chunk_index, size)
        with self._lock:
            chunk = self._chunks.get(sig)
            left = self._uses.get(sig)
            if left is not None:
                left = self._uses[sig] = left - 1
                if left <= 0:
                    del self._uses[sig]
                    if chunk is not None:  # its last announced use: let it go
                        del self._chunks[sig]
                        self._bytes -= chunk.nbytes
        if chunk is None:
            chunk = compute_scene_chunk(sig[3], n_cavs, chunk_index, size)
            with self._lock:
                if (sig not in self._chunks and (left is None or left > 0)
                        and self._bytes + chunk.nbytes <= self.max_bytes):
                    self._chunks[sig] = chunk
                    self._bytes += chunk.nbytes
        return chunk

    def stream(self, point, n_cavs: int, n_geometries: int) -> Iterator[tuple[SceneChunk, int]]:
        """``(chunk, n_valid)`` for ``n_geometries`` scenes of ``n_cavs`` CAVs at a setting."""
        s = as_settings(point)
        size = chunk_size(s)
        for i in range(math.ceil(n_geometries / size)):
            yield self.get(s, n_cavs, i, size), min(size, n_geometries - i * size)
