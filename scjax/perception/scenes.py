"""Perception scenes: highway traffic from :func:`scjax.geometry.sample_highway` in the ego's
BEV frame, collaborators picked at controlled distances, ground-truth boxes, data age.

The ego frame has the ego at the origin looking along +x (scenes whose ego drives towards
-x are rotated by pi). Every scene keeps all V vehicles of the sampled road section, so
occluders and targets outside the window are still there for the sensor model.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from scjax import _validate as v
from scjax import units
from scjax.geometry import HighwayConfig, sample_highway

#: Collaborators (not counting the ego) a perception scene can carry (OpenCOOD: 5 CAVs).
MAX_COLLABORATORS = 4


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """BEV window and raster of the perception scenes (hashable; a static argument).

    The window is ``window_x_m`` along the road by ``window_y_m`` across it, centred on
    the ego (default 100 m x 100 m, CoBEVT's camera track). The raster only spans the part of
    the window the road occupies (``raster_y_m``, default 24 m for 3 + 3 lanes of 3.5 m):
    nothing lies outside the road, so the empty rows would cost compute and carry nothing.
    """

    window_x_m: float = 100.0
    window_y_m: float = 100.0
    raster_y_m: float = 24.0
    resolution_m: float = 1.0
    d_single_m: float = units.D_SINGLE_M
    com_range_m: float = units.COLLABORATOR_RANGE_M
    vehicle_length_m: float = units.VEHICLE_LENGTH_M
    vehicle_width_m: float = units.VEHICLE_WIDTH_M
    max_gt: int = 40

    def __post_init__(self):
        for name in ("window_x_m", "window_y_m", "raster_y_m", "resolution_m", "d_single_m",
                     "com_range_m"):
            v.check_positive(name, getattr(self, name))
        v.check_int_range("max_gt", self.max_gt, 1, 1000)

    @property
    def raster_hw(self) -> tuple[int, int]:
        """(H, W) of the raster: H across the road (y), W along it (x); both even."""
        h = int(round(min(self.raster_y_m, self.window_y_m) / self.resolution_m))
        w = int(round(self.window_x_m / self.resolution_m))
        return h + (h % 4 and 4 - h % 4), w + (w % 4 and 4 - w % 4)

    def pixel_centres(self):
        """``[H, W, 2]`` pixel centres in the ego frame, metres (x along, y across)."""
        h, w = self.raster_hw
        r = self.resolution_m
        xs = (jnp.arange(w) + 0.5) * r - 0.5 * w * r
        ys = (jnp.arange(h) + 0.5) * r - 0.5 * h * r
        return jnp.stack(jnp.meshgrid(xs, ys, indexing="xy"), axis=-1)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Scenes:
    """A batch of S scenes in the ego frame.

    Attributes:
        xy_m: ``[S, V, 2]`` vehicle centres at the current time, metres (vehicle 0: ego).
        heading_rad: ``[S, V]`` headings in the ego frame (0 or pi on the straight road).
        velocity_mps: ``[S, V, 2]`` velocity vectors, m/s.
        collab_index: ``[S, K]`` int32 vehicle indices of the collaborators (K <= 4).
        collab_mask: ``[S, K]`` bool, slot holds a collaborator.
    """

    xy_m: jax.Array
    heading_rad: jax.Array
    velocity_mps: jax.Array
    collab_index: jax.Array
    collab_mask: jax.Array

    @property
    def collab_distance_m(self):
        """``[S, K]`` distance of each collaborator to the ego, metres."""
        xy = jnp.take_along_axis(self.xy_m, self.collab_index[..., None], axis=1)
        return jnp.linalg.norm(xy, axis=-1)


def _to_ego_frame(xy, heading, speed):
    """World scene -> ego frame (ego at origin, heading 0). xy [V, 2], heading/speed [V]."""
    h0 = heading[0]
    c, s = jnp.cos(h0), jnp.sin(h0)
    d = xy - xy[0]
    local = jnp.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=-1)
    hl = jnp.mod(heading - h0 + jnp.pi, 2 * jnp.pi) - jnp.pi
    vel = speed[:, None] * jnp.stack([jnp.cos(hl), jnp.sin(hl)], axis=-1)
    return local, hl, vel


def sample_traffic(key, n_scenes: int, *, highway: HighwayConfig = HighwayConfig()):
    """Highway traffic of ``n_scenes`` scenes in the ego frame, no collaborators chosen yet.

    Returns (xy_m [S, V, 2], heading_rad [S, V], velocity_mps [S, V, 2]).
    """
    geo = sample_highway(key, n_scenes, n_cavs=1, config=highway)
    return jax.vmap(_to_ego_frame)(geo.vehicle_xy_m, geo.vehicle_heading_rad, geo.vehicle_speed_mps)


@functools.partial(jax.jit, static_argnames=("com_range_m", "sort"))
def pick_collaborators(key, xy_m, target_distance_m, use_target, *, com_range_m=units.COLLABORATOR_RANGE_M,
                       sort: bool = True):
    """Choose K collaborators per scene, each at a target distance or uniformly at random.

    Args:
        key: PRNG key.
        xy_m: ``[S, V, 2]`` ego-frame positions.
        target_distance_m: ``[S, K]`` wanted distance of each slot, metres (used where
            ``use_target``): the in-range vehicle nearest to that distance is taken.
        use_target: ``[S, K]`` bool; slots without a target take a uniformly random vehicle
            within ``com_range_m`` (the sweeps' sampler rule).

        sort: list the collaborators nearest first (else in slot order).

    Returns:
        ``[S, K]`` int32 vehicle indices, distinct within a scene.
    """

    def one(k, xy, tgt, use):
        dist = jnp.linalg.norm(xy, axis=-1)
        ok = (dist <= com_range_m) & (jnp.arange(xy.shape[0]) > 0)
        n_slots = tgt.shape[0]
        keys = jax.random.split(k, n_slots)

        def body(taken, inp):
            kk, t, u = inp
            cost_t = jnp.abs(dist - t)
            cost_r = jax.random.uniform(kk, dist.shape)
            cost = jnp.where(u, cost_t, cost_r) + jnp.where(ok & ~taken, 0.0, 1e6)
            i = jnp.argmin(cost)
            return taken.at[i].set(True), i

        _, idx = jax.lax.scan(body, jnp.zeros(dist.shape, bool), (keys, tgt, use))
        if sort:
            idx = idx[jnp.argsort(dist[idx])]
        return idx.astype(jnp.int32)

    keys = jax.random.split(key, xy_m.shape[0])
    return jax.vmap(one)(keys, xy_m, target_distance_m, use_target)


def make_scenes(xy_m, heading_rad, velocity_mps, collab_index, collab_mask) -> Scenes:
    return Scenes(xy_m, heading_rad, velocity_mps, jnp.asarray(collab_index, jnp.int32),
                  jnp.asarray(collab_mask, bool))


def rewind(xy_m, velocity_mps, age_s):
    """Positions ``age_s`` seconds earlier (constant velocity): ``xy - v * tau``.

    xy_m ``[..., V, 2]``, velocity_mps ``[..., V, 2]``, age_s broadcastable to ``[...]``.
    """
    return xy_m - velocity_mps * jnp.asarray(age_s)[..., None, None]


def ground_truth(xy_m, heading_rad, config: SceneConfig = SceneConfig()):
    """Ground-truth boxes in the window (every vehicle but the ego), fixed-size padded.

    Args:
        xy_m: ``[S, V, 2]``; heading_rad: ``[S, V]``.

    Returns:
        boxes ``[S, max_gt, 5]`` (x, y, length, width, yaw) and mask ``[S, max_gt]``.
    """
    s, n_v = heading_rad.shape
    inside = (jnp.abs(xy_m[..., 0]) <= 0.5 * config.window_x_m) & (
        jnp.abs(xy_m[..., 1]) <= 0.5 * config.window_y_m
    )
    inside = inside & (jnp.arange(n_v) > 0)
    order = jnp.argsort(~inside, axis=1, stable=True)[:, : config.max_gt]
    mask = jnp.take_along_axis(inside, order, axis=1)
    xy = jnp.take_along_axis(xy_m, order[..., None], axis=1)
    yaw = jnp.take_along_axis(heading_rad, order, axis=1)
    lw = jnp.broadcast_to(jnp.array([config.vehicle_length_m, config.vehicle_width_m]),
                          xy.shape[:-1] + (2,))
    return jnp.concatenate([xy, lw, yaw[..., None]], axis=-1), mask
