"""Highway scene sampler: ego plus collaborating CAVs on a 3+3-lane bilateral highway.

World frame: x along the road (m), y across it. Lane centres at
``y = +-(i + 0.5) * lane_width_m``, ``i = 0 .. n_lanes_per_direction - 1``; vehicles on
``y < 0`` drive towards +x (heading 0), on ``y > 0`` towards -x (heading pi). Vehicle 0 is
the ego, at ``x = 0`` (the centre of the sampled road section).

Vehicles are "uniformly distributed on the road" (SmartCooper Sec. V-C): in every lane the
positions are i.i.d. uniform on the section conditioned on a minimum bumper-to-bumper gap
(a hard-core process, sampled exactly by the spacing transform: sort m uniforms on the
shortened section, then add ``i * spacing``). The default density, 12 vehicles per lane on
400 m (one per 33 m), is close to TR 37.885's highway drop (2.5 s headway at 50 km/h,
~35 m). Speeds are uniform on [0, 50] km/h.

Collaborators are drawn uniformly at random from the vehicles within
``collaborator_range_m`` of the ego and listed nearest first, so "adding collaborators by
distance" (Table I) takes a prefix of the collaborator axis. The default range is
d_max + d_single = 105 m: every vehicle whose sensing disk reaches into the 70-m MCSC, so
the judger sees all four cases of Fig. 2 (``units.COLLABORATOR_RANGE_M``).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from scjax import _random, units
from scjax import _validate as v
from scjax._jit import cached_jit
from scjax.errors import InputError

__all__ = ["MAX_CAVS", "Geometry", "HighwayConfig", "lane_centres_m", "sample_highway"]

MAX_CAVS = 5  # counting the ego; OpenCOOD's shipped configurations fuse at most 5 CAVs


@dataclasses.dataclass(frozen=True)
class HighwayConfig:
    """Highway section and traffic settings (hashable: a static argument of the sampler)."""

    n_lanes_per_direction: int = units.N_LANES_PER_DIRECTION
    lane_width_m: float = units.LANE_WIDTH_M
    road_length_m: float = units.ROAD_LENGTH_M
    vehicles_per_lane: int = units.VEHICLES_PER_LANE
    min_gap_m: float = units.MIN_GAP_M
    speed_max_kmh: float = units.SPEED_MAX_KMH
    collaborator_range_m: float = units.COLLABORATOR_RANGE_M
    vehicle_length_m: float = units.VEHICLE_LENGTH_M
    vehicle_width_m: float = units.VEHICLE_WIDTH_M

    def __post_init__(self):
        v.check_int_range("n_lanes_per_direction", self.n_lanes_per_direction, 1, 16)
        v.check_int_range("vehicles_per_lane", self.vehicles_per_lane, 1, 1000)
        for name in (
            "lane_width_m",
            "road_length_m",
            "collaborator_range_m",
            "vehicle_length_m",
            "vehicle_width_m",
        ):
            v.check_positive(name, getattr(self, name))
        v.check_nonnegative("min_gap_m", self.min_gap_m)
        v.check_nonnegative("speed_max_kmh", self.speed_max_kmh)
        spacing = self.vehicle_length_m + self.min_gap_m
        if self.vehicles_per_lane * spacing >= self.road_length_m:
            raise InputError(
                f"vehicles_per_lane={self.vehicles_per_lane} do not fit on road_length_m="
                f"{self.road_length_m} with spacing {spacing} m"
            )

    @property
    def n_vehicles(self) -> int:
        return 2 * self.n_lanes_per_direction * self.vehicles_per_lane


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Geometry:
    """A batch of G highway scenes with V vehicles and K = n_cavs - 1 collaborators each.

    Attributes:
        vehicle_xy_m: ``[G, V, 2]`` vehicle centres, metres (vehicle 0 = ego at x = 0).
        vehicle_heading_rad: ``[G, V]`` headings, radians (0 or pi).
        vehicle_speed_mps: ``[G, V]`` speeds, m/s (>= 0, along the heading).
        cav_index: ``[G, K]`` int32 indices of the collaborators into the vehicle axis,
            nearest to the ego first.
        cav_in_range: ``[G, K]`` bool, collaborator within the communication range.
        vehicle_length_m, vehicle_width_m: box size (static).

    The derived quantities (``ego_xy_m``, ``cav_xy_m``, ``cav_distance_m``, ...) and
    :meth:`prefix` are host post-processing: on a concrete geometry (the sampler's output)
    they are computed in NumPy and return NumPy arrays, compiling no XLA program; on a
    traced one (inside ``jit``/``vmap``) in ``jax.numpy``. Both give the same bits.
    """

    vehicle_xy_m: jax.Array
    vehicle_heading_rad: jax.Array
    vehicle_speed_mps: jax.Array
    cav_index: jax.Array
    cav_in_range: jax.Array
    vehicle_length_m: float = dataclasses.field(
        default=units.VEHICLE_LENGTH_M, metadata=dict(static=True)
    )
    vehicle_width_m: float = dataclasses.field(
        default=units.VEHICLE_WIDTH_M, metadata=dict(static=True)
    )

    @property
    def n_geometries(self) -> int:
        return self.vehicle_xy_m.shape[0]

    @property
    def n_collaborators(self) -> int:
        return self.cav_index.shape[1]

    @property
    def _xp(self):
        """``jax.numpy`` when traced, else ``numpy`` (host post-processing)."""
        fields = (self.vehicle_xy_m, self.vehicle_heading_rad, self.vehicle_speed_mps,
                  self.cav_index, self.cav_in_range)
        return jnp if any(isinstance(x, jax.core.Tracer) for x in fields) else np

    @property
    def ego_xy_m(self):
        """``[G, 2]`` metres."""
        return self._xp.asarray(self.vehicle_xy_m)[:, 0, :]

    def _take(self, arr):
        xp = self._xp
        arr, idx = xp.asarray(arr), xp.asarray(self.cav_index)
        return xp.take_along_axis(arr, idx.reshape(idx.shape + (1,) * (arr.ndim - 2)), axis=1)

    @property
    def cav_xy_m(self):
        """``[G, K, 2]`` metres."""
        return self._take(self.vehicle_xy_m)

    @property
    def cav_distance_m(self):
        """``[G, K]`` Euclidean distance to the ego, metres."""
        return self._xp.linalg.norm(self.cav_xy_m - self.ego_xy_m[:, None, :], axis=-1)

    @property
    def cav_speed_mps(self):
        """``[G, K]`` m/s."""
        return self._take(self.vehicle_speed_mps)

    @property
    def cav_heading_rad(self):
        """``[G, K]`` radians."""
        return self._take(self.vehicle_heading_rad)

    def prefix(self, n_collaborators: int) -> Geometry:
        """The same scenes keeping only the ``n_collaborators`` nearest collaborators."""
        xp = self._xp
        return dataclasses.replace(
            self,
            cav_index=xp.asarray(self.cav_index)[:, :n_collaborators],
            cav_in_range=xp.asarray(self.cav_in_range)[:, :n_collaborators],
        )


def lane_centres_m(config: HighwayConfig = HighwayConfig()):
    """``[2 n_lanes]`` lane-centre y coordinates, metres: the +x lanes (y < 0) first."""
    i = jnp.arange(config.n_lanes_per_direction) + 0.5
    return jnp.concatenate([-i[::-1], i]) * config.lane_width_m


def sample_highway(
    key, n_geometries: int, *, n_cavs: int = 3, config: HighwayConfig = HighwayConfig()
):
    """Draw ``n_geometries`` independent highway scenes with ``n_cavs`` CAVs (ego included).

    Args:
        key: PRNG key; the same key gives the same scenes.
        n_geometries: G >= 1.
        n_cavs: CAVs counting the ego, 1..5 (1 = ego alone, no collaborator).
        config: :class:`HighwayConfig`.

    Returns:
        :class:`Geometry` with K = n_cavs - 1 collaborators.
    """
    n_geometries = v.check_int_range("n_geometries", n_geometries, 1, 1 << 31)
    n_cavs = v.check_int_range("n_cavs", n_cavs, 1, MAX_CAVS)
    if n_cavs - 1 > config.n_vehicles - 1:
        raise InputError(f"n_cavs={n_cavs} exceeds the {config.n_vehicles} vehicles of the scene")
    return _sample(key, n_geometries, n_cavs - 1, config)


@cached_jit(static_argnums=(1, 2, 3))
def _sample(key, n_geometries, n_collab, config):
    words, ego_lane = _scene_words(key, n_geometries, config)
    xy, heading, speed, idx, in_range = jax.vmap(
        lambda w, lane: _one_scene(w, lane, n_collab, config))(words, ego_lane)
    return Geometry(
        vehicle_xy_m=xy,
        vehicle_heading_rad=heading,
        vehicle_speed_mps=speed,
        cav_index=idx,
        cav_in_range=in_range,
        vehicle_length_m=config.vehicle_length_m,
        vehicle_width_m=config.vehicle_width_m,
    )


def _scene_words(key, n_geometries, config: HighwayConfig):
    """Every scene's random numbers: ``([G, 3, V] uint32, [G] int32)`` (uint64 and int64
    under ``jax_enable_x64``, as ``jax.random``'s default dtypes are), the words of its
    vehicles' positions in their lanes, speeds and priorities in the collaborators' draw
    (V each, vehicle by vehicle, lane by lane), and the ego's lane.

    One Threefry call for the whole batch (:func:`scjax._random.row_words`): scene g takes
    the ``3 V + 2`` words of row g of ``jax.random.bits(key, (G, B), uint64)`` (with
    ``B = (3 V + 2) / 2`` blocks, both 32-bit halves of each, high first; under x64
    ``B = 3 V + 2`` 64-bit words): the positions', the speeds' and the priorities' V words,
    then the two words of the lane's ``randint``. Each ``jax.random`` call is a Threefry
    loop XLA compiles on its own, so one call instead of the key tree's five compiles the
    sampler in about a third of the time. Scene g depends on the key and g alone, so a
    smaller draw is a prefix of a larger one."""
    n_lanes, n = 2 * config.n_lanes_per_direction, config.n_vehicles
    width = _random.width_of(jnp.result_type(float))           # 64 under jax_enable_x64
    w = _random.row_words(*_random.key_words(key), n_geometries, 3 * n + 2, width)
    lane = _random.randint_from_bits(w[:, 3 * n], w[:, 3 * n + 1], n_lanes)
    return w[:, :3 * n].reshape(n_geometries, 3, n), lane


def _one_scene(words, ego_lane, n_collab, config: HighwayConfig):
    """One scene from its words ``[3, V]`` and the ego's lane (:func:`_scene_words`)."""
    n_lanes = 2 * config.n_lanes_per_direction
    m = config.vehicles_per_lane
    n = n_lanes * m
    spacing = config.vehicle_length_m + config.min_gap_m
    pos, speed_u, pick_u = (_random.uniform_from_bits(w) for w in words)

    # Hard-core uniform positions per lane (exact spacing transform).
    free = config.road_length_m - m * spacing
    u = sort_last_axis(pos.reshape(n_lanes, m) * free)
    x = u + jnp.arange(m) * spacing + 0.5 * spacing - 0.5 * config.road_length_m
    y = jnp.broadcast_to(lane_centres_m(config)[:, None], (n_lanes, m))
    heading = jnp.where(y < 0, 0.0, jnp.pi)

    # Ego: the vehicle nearest to the section's centre in a random lane; recentre on it.
    ego_slot = jnp.argmin(jnp.abs(x[ego_lane]))
    ego_flat = ego_lane * m + ego_slot
    x, y, heading = x.reshape(-1), y.reshape(-1), heading.reshape(-1)
    x = x - x[ego_flat]
    # Put the ego at index 0 (swap with whoever was there): two scalar reads and a select,
    # the values of a gather through the swap permutation without gathering every vehicle.
    slot = jnp.arange(n)

    def swap(a):
        return jnp.where(slot == 0, a[ego_flat], jnp.where(slot == ego_flat, a[0], a))

    x, y, heading = swap(x), swap(y), swap(heading)
    speed = speed_u * config.speed_max_kmh * units.KMH_TO_MPS
    xy = jnp.stack([x, y], axis=-1)

    # Collaborators: uniform among vehicles in range, then sorted nearest first.
    dist = jnp.linalg.norm(xy - xy[0], axis=-1)
    in_range = (dist <= config.collaborator_range_m) & (jnp.arange(n) > 0)
    priority = pick_u + jnp.where(in_range, 0.0, 2.0)
    priority = priority.at[0].set(jnp.inf)
    # the n_collab smallest priorities in ascending order, ties to the lower index: what
    # argsort(priority)[:n_collab] gives, without sorting all the vehicles (~12x faster)
    chosen = jax.lax.top_k(-priority, n_collab)[1]
    chosen = chosen[stable_argsort_small(dist[chosen])]
    return xy, heading, speed, chosen.astype(jnp.int32), in_range[chosen]


#: Longest axis :func:`sort_last_axis` sorts with a comparator network (Batcher's has
#: 191 comparators at 32); longer ones go to ``jnp.sort``.
NETWORK_MAX = 32


@functools.cache
def batcher_network(n: int) -> tuple[tuple[int, int], ...]:
    """Batcher's odd-even merge sort for ``n`` keys: compare-exchange pairs ``(i, j)``, i < j,
    in order. Built for the next power of two and pruned of every pair with ``j >= n``:
    padded with +inf those keys never move, so the pruned pairs would do nothing."""
    size = 1 << max(n - 1, 0).bit_length()
    pairs = []
    p = 1
    while p < size:
        k = p
        while k >= 1:
            for j in range(k % p, size - k, 2 * k):
                for i in range(min(k, size - j - k)):
                    if (i + j) // (2 * p) == (i + j + k) // (2 * p):
                        pairs.append((i + j, i + j + k))
            k //= 2
        p *= 2
    return tuple((a, b) for a, b in pairs if b < n)


def sort_last_axis(u):
    """``jnp.sort(u, axis=-1)``, the same values, by a comparator network of ``minimum`` /
    ``maximum`` (elementwise: XLA's CPU sort takes ~4x longer on the sampler's 12-key
    lanes). For input without NaN and without zeros of both signs (the sampler's uniforms
    are >= +0) the values are the sort's, bit for bit; the sort orders NaN last and -0
    before +0, which ``minimum``/``maximum`` do not. Axes longer than :data:`NETWORK_MAX`
    use ``jnp.sort``."""
    n = u.shape[-1]
    if n > NETWORK_MAX:
        return jnp.sort(u, axis=-1)
    keys = [u[..., i] for i in range(n)]
    for a, b in batcher_network(n):
        keys[a], keys[b] = jnp.minimum(keys[a], keys[b]), jnp.maximum(keys[a], keys[b])
    return jnp.stack(keys, axis=-1)


def stable_argsort_small(d):
    """``jnp.argsort(d)`` (stable: ties keep their order) of a short last axis, by ranks:
    key i goes to position ``#{j : d_j < d_i or (d_j == d_i and j < i)}``. Elementwise
    comparisons instead of XLA's sort, for the few collaborators of a scene."""
    n = d.shape[-1]
    i = jnp.arange(n)
    before = (d[..., None, :] < d[..., :, None]) | (
        (d[..., None, :] == d[..., :, None]) & (i[None, :] < i[:, None]))
    rank = jnp.sum(before, axis=-1)                             # [..., n]: where key i goes
    return jnp.sum(jnp.where(rank[..., None, :] == i[:, None], i, 0), axis=-1).astype(
        jnp.int32)
