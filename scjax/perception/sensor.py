"""Sensor model: what one CAV's cameras give, as a two-channel BEV raster in the ego frame.

Channel 0 (evidence) carries the vehicles the CAV detected, drawn as soft boxes scaled by
a confidence; channel 1 (visibility) marks the ground the CAV observed: within its sensing
radius ``d_single_m`` and not in the shadow of a nearer vehicle (ray casting from the CAV
to every pixel against the rotated boxes of its nearest vehicles). Camera-like errors grow
with range r: the detection probability falls and the radial (depth) error grows as
``(r / d_single)^2``, the tangential error linearly; a vehicle is only detected when
enough of it is visible (five sample points ray-cast against the other boxes); false
evidence appears at random places on the lanes, more of it far away. A collaborator may
also carry a localisation error (``pose_sigma_m``, ``pose_yaw_sigma_deg``, default none):
its pose estimate is off by a Gaussian offset per axis and a Gaussian heading error, so
everything it reports lands in the ego frame rotated about its true position and shifted,
as OpenCOOD's ``loc_err`` setting warps a collaborator's point cloud with a noisy pose
(``opencood/data_utils/datasets/basedataset.py``, ``add_loc_noise``: ``xyz_std`` per axis
in metres, ``ryp_std`` on the yaw in degrees; its standard robustness setting is 0.2 m and
0.2 degrees). OpenCOOD re-seeds before every draw, so all its collaborators share one
offset; here every collaborator and frame draws its own. Nothing beyond
``d_single_m`` is drawn. Parameters are readings chosen for a camera BEV, not measured
values; each is a field of :class:`SensorConfig`.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from scjax import _validate as v
from scjax import channel
from scjax.perception.scenes import SceneConfig, rewind

_N_OCCLUDERS = 16  # nearest vehicles that may shadow a ray (a ray is <= d_single long)
_N_TARGETS = 24  # nearest vehicles a CAV may detect
_N_FALSE = 4  # false-evidence slots per CAV and frame


@dataclasses.dataclass(frozen=True)
class SensorConfig:
    """Camera-BEV error model (all lengths in metres, angles in degrees)."""

    p_detect_near: float = 0.98
    p_detect_far: float = 0.70
    min_visible_fraction: float = 0.4
    depth_sigma_near_m: float = 0.05
    depth_sigma_far_m: float = 0.45
    lateral_sigma_near_m: float = 0.05
    lateral_sigma_far_m: float = 0.15
    yaw_sigma_far_deg: float = 2.0
    confidence_near: float = 0.95
    confidence_far: float = 0.55
    false_per_frame: float = 0.6
    pose_sigma_m: float = 0.0  # localisation error of a collaborator, sd per axis
    pose_yaw_sigma_deg: float = 0.0  # its heading error, sd
    edge_softness_m: float = 0.3

    def __post_init__(self):
        for name in ("p_detect_near", "p_detect_far", "min_visible_fraction", "confidence_near",
                     "confidence_far"):
            v.check_unit_interval(name, getattr(self, name))
        for f in dataclasses.fields(self):
            v.check_nonnegative(f.name, getattr(self, f.name))
        if self.false_per_frame > _N_FALSE:
            raise v.InputError(f"false_per_frame must be <= {_N_FALSE}, got {self.false_per_frame}")


def _local(p, c, yaw):
    """Points p [..., 2] in the frame of a box at c [2] with heading yaw."""
    return channel.to_box_frame(p, c, yaw)


def segment_hits_box(a, b, c, yaw, half_l, half_w):
    """Does the segment a -> b cross the rotated box (centre c, heading yaw, half sizes)?

    a [2], b [..., 2], c [2]; returns bool [...]. The slab test of
    :func:`scjax.channel.segment_hits_box`, which takes full sizes.
    """
    return channel.segment_hits_box(a, b, c, yaw, 2.0 * half_l, 2.0 * half_w)


def point_in_box(p, c, yaw, half_l, half_w):
    lp = _local(p, c, yaw)
    return (jnp.abs(lp[..., 0]) <= half_l) & (jnp.abs(lp[..., 1]) <= half_w)


def soft_box(p, c, yaw, half_l, half_w, softness):
    """Soft indicator in [0, 1] of the rotated box at the points p [..., 2]."""
    lp = _local(p, c, yaw)
    return jax.nn.sigmoid((half_l - jnp.abs(lp[..., 0])) / softness) * jax.nn.sigmoid(
        (half_w - jnp.abs(lp[..., 1])) / softness
    )


def localisation_error(k_pose, k_yaw, xy, heading, agent, is_collaborator, cfg: SensorConfig):
    """The scene as a CAV with a noisy pose estimate places it in the ego frame.

    The CAV believes it stands ``dxy`` (Gaussian, sd ``pose_sigma_m`` per axis) away from
    where it is and is turned by ``dth`` (Gaussian, sd ``pose_yaw_sigma_deg``), so
    everything it reports is rotated by ``dth`` about its true position and shifted by
    ``dxy``: a rigid motion. xy ``[V, 2]``, heading ``[V]``; ``is_collaborator`` 0 (the
    ego, no error) or 1. Returns (xy ``[V, 2]``, heading ``[V]``) as reported.
    """
    s_true = xy[agent]
    dth = is_collaborator * jnp.deg2rad(cfg.pose_yaw_sigma_deg) * jax.random.normal(k_yaw)
    dxy = is_collaborator * cfg.pose_sigma_m * jax.random.normal(k_pose, (2,))
    cs, sn = jnp.cos(dth), jnp.sin(dth)
    rel = xy - s_true
    xy_b = s_true + dxy + jnp.stack([cs * rel[:, 0] - sn * rel[:, 1],
                                     sn * rel[:, 0] + cs * rel[:, 1]], axis=-1)
    return xy_b, heading + dth


def _render_one(key, xy, heading, agent, is_collaborator, scene_cfg: SceneConfig,
                cfg: SensorConfig):
    """Raster [H, W, 2] of one CAV (vehicle index ``agent``) for one scene (xy [V, 2])."""
    k_pose, k_yaw, k_det, k_nr, k_nt, k_ny, k_conf, k_fp = jax.random.split(key, 8)
    hl, hw = 0.5 * scene_cfg.vehicle_length_m, 0.5 * scene_cfg.vehicle_width_m
    d_single = scene_cfg.d_single_m
    n_v = xy.shape[0]

    xy_b, head_b = localisation_error(k_pose, k_yaw, xy, heading, agent, is_collaborator, cfg)
    s = xy_b[agent]

    dist = jnp.linalg.norm(xy_b - s, axis=-1)
    dist_other = jnp.where(jnp.arange(n_v) == agent, jnp.inf, dist)
    order = jnp.argsort(dist_other)
    occ = order[:_N_OCCLUDERS]
    tgt = order[:_N_TARGETS]

    # Visibility channel: pixels in range whose ray is not shadowed by any occluder.
    pix = scene_cfg.pixel_centres()
    h, w = pix.shape[:2]
    pts = pix.reshape(-1, 2)

    def shadow(i):
        hit = segment_hits_box(s, pts, xy_b[i], head_b[i], hl, hw)
        inside = point_in_box(pts, xy_b[i], head_b[i], hl, hw)
        return hit & ~inside & (i != agent)  # the CAV's own box (scenes with few vehicles)

    blocked = jnp.any(jax.vmap(shadow)(occ), axis=0)
    in_range = jnp.linalg.norm(pts - s, axis=-1) <= d_single
    vis = (in_range & ~blocked).astype(jnp.float32)

    # Target visibility: five points per target ray-cast against the other occluders.
    def target_vis(j):
        c, yaw = xy_b[j], head_b[j]
        local = jnp.array([[0.0, 0.0], [0.8, 0.8], [0.8, -0.8], [-0.8, 0.8], [-0.8, -0.8]])
        local = local * jnp.array([hl, hw])
        q = c + jnp.stack([jnp.cos(yaw) * local[:, 0] - jnp.sin(yaw) * local[:, 1],
                           jnp.sin(yaw) * local[:, 0] + jnp.cos(yaw) * local[:, 1]], axis=-1)

        def by(i):
            return segment_hits_box(s, q, xy_b[i], head_b[i], hl, hw) & (i != j) & (i != agent)

        return jnp.mean(~jnp.any(jax.vmap(by)(occ), axis=0))

    vis_frac = jax.vmap(target_vis)(tgt)
    r = dist[tgt]
    u = jnp.clip(r / d_single, 0.0, 1.0)
    p_det = (cfg.p_detect_near - (cfg.p_detect_near - cfg.p_detect_far) * u**2) * jnp.clip(
        vis_frac / cfg.min_visible_fraction, 0.0, 1.0
    )
    det = (r <= d_single) & (jax.random.uniform(k_det, r.shape) < p_det) & (tgt != agent)

    dirn = (xy_b[tgt] - s) / jnp.maximum(r, 1e-6)[:, None]
    tang = jnp.stack([-dirn[:, 1], dirn[:, 0]], axis=-1)
    sig_r = cfg.depth_sigma_near_m + (cfg.depth_sigma_far_m - cfg.depth_sigma_near_m) * u**2
    sig_t = cfg.lateral_sigma_near_m + (cfg.lateral_sigma_far_m - cfg.lateral_sigma_near_m) * u
    c_det = (xy_b[tgt] + dirn * (sig_r * jax.random.normal(k_nr, r.shape))[:, None]
             + tang * (sig_t * jax.random.normal(k_nt, r.shape))[:, None])
    yaw_det = head_b[tgt] + jnp.deg2rad(cfg.yaw_sigma_far_deg) * u * jax.random.normal(k_ny, r.shape)
    conf = cfg.confidence_near - (cfg.confidence_near - cfg.confidence_far) * u
    conf = jnp.clip(conf + 0.05 * jax.random.normal(k_conf, r.shape), 0.2, 1.0) * det

    # False evidence on the lanes, denser far away (radius ~ d_single * sqrt(U)).
    k1, k2, k3, k4, k5 = jax.random.split(k_fp, 5)
    on = jax.random.uniform(k1, (_N_FALSE,)) < cfg.false_per_frame / _N_FALSE
    lane_w = 3.5
    lane_y = (jax.random.randint(k2, (_N_FALSE,), 0, 6) - 2.5) * lane_w
    dx = jnp.where(jax.random.uniform(k3, (_N_FALSE,)) < 0.5, -1.0, 1.0) * d_single * jnp.sqrt(
        jax.random.uniform(k4, (_N_FALSE,))
    )
    c_fp = jnp.stack([s[0] + dx, lane_y + 0.3 * jax.random.normal(k5, (_N_FALSE,))], axis=-1)
    on = on & (jnp.linalg.norm(c_fp - s, axis=-1) <= d_single)
    conf_fp = on * jax.random.uniform(k5, (_N_FALSE,), minval=0.25, maxval=0.7)

    centres = jnp.concatenate([c_det, c_fp, s[None]], axis=0)
    yaws = jnp.concatenate([yaw_det, jnp.zeros(_N_FALSE), head_b[agent][None]])
    confs = jnp.concatenate([conf, conf_fp, jnp.ones(1)])
    boxes = jax.vmap(lambda c, y: soft_box(pts, c, y, hl, hw, cfg.edge_softness_m))(centres, yaws)
    ev = jnp.max(boxes * confs[:, None], axis=0) * in_range
    return jnp.stack([ev.reshape(h, w), vis.reshape(h, w)], axis=-1).astype(jnp.float32)


@functools.partial(jax.jit, static_argnames=("scene_cfg", "cfg"))
def render(key, xy_m, heading_rad, velocity_mps, agent, age_s, *,
           scene_cfg: SceneConfig = SceneConfig(), cfg: SensorConfig = SensorConfig()):
    """Rasters of one CAV per scene, showing the world ``age_s`` seconds ago, in the ego frame.

    Args:
        key: PRNG key.
        xy_m: ``[S, V, 2]`` positions now (ego frame), metres; heading_rad ``[S, V]``;
            velocity_mps ``[S, V, 2]``.
        agent: ``[S]`` int vehicle index of the CAV (0 = the ego: no localisation error).
        age_s: ``[S]`` data age tau >= 0, seconds: every vehicle (the CAV included) is moved
            back by ``v * tau``; the CAV knows its own pose then, so the raster lands in the
            current ego frame where the world *was*.

    Returns:
        ``[S, H, W, 2]`` float32 rasters (evidence, visibility) with values in [0, 1].
    """
    keys = jax.random.split(key, xy_m.shape[0])
    xy_then = rewind(xy_m, velocity_mps, age_s)
    return jax.vmap(
        lambda k, xy, hd, a: _render_one(k, xy, hd, a, (a != 0).astype(jnp.float32), scene_cfg, cfg)
    )(keys, xy_then, heading_rad, agent)
