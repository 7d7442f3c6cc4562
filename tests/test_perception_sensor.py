"""Scenes and sensor model: ray casting vs shapely, occlusion, range cut, data age, targets."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import shapely.geometry as sg

from scjax.perception import evaluate, fusion, scenes, sensor
from scjax.perception.scenes import SceneConfig
from scjax.perception.sensor import SensorConfig

EXACT = SensorConfig(p_detect_near=1.0, p_detect_far=1.0, depth_sigma_near_m=0.0,
                     depth_sigma_far_m=0.0, lateral_sigma_near_m=0.0, lateral_sigma_far_m=0.0,
                     yaw_sigma_far_deg=0.0, false_per_frame=0.0, pose_sigma_m=0.0,
                     pose_yaw_sigma_deg=0.0)


def test_segment_hits_box_matches_shapely():
    rng = np.random.default_rng(0)
    n = 400
    a = rng.uniform(-10, 10, (n, 2))
    b = rng.uniform(-10, 10, (n, 2))
    c = rng.uniform(-3, 3, (n, 2))
    yaw = rng.uniform(-np.pi, np.pi, n)
    got = np.asarray(jax.vmap(lambda a, b, c, y: sensor.segment_hits_box(a, b, c, y, 2.25, 0.95))(
        a, b, c, yaw))
    box = np.concatenate([c, np.full((n, 1), 4.5), np.full((n, 1), 1.9), yaw[:, None]], 1)
    want = np.array([sg.LineString([a[i], b[i]]).intersects(sg.Polygon(evaluate.box_corners(box[i])))
                     for i in range(n)])
    assert (got == want).mean() > 0.995  # tangent grazes may differ by rounding
    assert want.mean() > 0.1


def _scene(xy, speed=None):
    xy = jnp.asarray(xy, jnp.float32)[None]
    hd = jnp.zeros(xy.shape[:2])
    vel = jnp.zeros(xy.shape)
    if speed is not None:
        vel = vel.at[..., 0].set(jnp.asarray(speed, jnp.float32)[None])
    return xy, hd, vel


def _value_at(r, cfg, x, y, ch):
    h, w = cfg.raster_hw
    i = int((y + 0.5 * h * cfg.resolution_m) / cfg.resolution_m)
    j = int((x + 0.5 * w * cfg.resolution_m) / cfg.resolution_m)
    return float(r[0, i, j, ch])


def test_occlusion_and_range_cut():
    cfg = SceneConfig()
    # ego, blocker straight ahead, hidden car behind it, visible car in the next lane,
    # a car beyond d_single.
    xy = [[0, -1.75], [10, -1.75], [20, -1.75], [20, 1.75], [45, -1.75]]
    r = sensor.render(jax.random.PRNGKey(0), *_scene(xy), jnp.zeros(1, jnp.int32), jnp.zeros(1),
                      scene_cfg=cfg, cfg=EXACT)
    assert _value_at(r, cfg, 10, -1.75, 0) > 0.5  # blocker seen
    assert _value_at(r, cfg, 20, -1.75, 0) < 0.05  # hidden car not seen
    assert _value_at(r, cfg, 20, -1.75, 1) == 0.0  # its ground is in the shadow
    assert _value_at(r, cfg, 20, 1.75, 0) > 0.5
    assert _value_at(r, cfg, 45, -1.75, 0) == 0.0  # beyond d_single = 35 m


def test_nothing_beyond_d_single():
    cfg = SceneConfig()
    xy, hd, vel = scenes.sample_traffic(jax.random.PRNGKey(1), 8)
    r = np.asarray(sensor.render(jax.random.PRNGKey(2), xy, hd, vel, jnp.zeros(8, jnp.int32),
                                 jnp.zeros(8), scene_cfg=cfg))
    d = np.linalg.norm(np.asarray(cfg.pixel_centres()), axis=-1)
    assert np.all(r[:, d > cfg.d_single_m] == 0.0)
    assert r[:, d < 20.0, 1].mean() > 0.3


def test_data_age_moves_the_world_back():
    cfg = SceneConfig()
    xy = [[0, -1.75], [12, 1.75]]
    fresh = sensor.render(jax.random.PRNGKey(0), *_scene(xy, [0.0, 10.0]),
                          jnp.zeros(1, jnp.int32), jnp.zeros(1), scene_cfg=cfg, cfg=EXACT)
    stale = sensor.render(jax.random.PRNGKey(0), *_scene(xy, [0.0, 10.0]),
                          jnp.zeros(1, jnp.int32), jnp.full(1, 0.5), scene_cfg=cfg, cfg=EXACT)
    pix = np.asarray(cfg.pixel_centres())
    lane = np.abs(pix[..., 1] - 1.75) < 1.0

    def centroid(r):
        ev = np.asarray(r[0, ..., 0]) * lane
        return (ev * pix[..., 0]).sum() / ev.sum()

    assert centroid(fresh) == pytest.approx(12.0, abs=0.3)
    assert centroid(stale) == pytest.approx(7.0, abs=0.3)  # 10 m/s * 0.5 s earlier


def test_detection_falls_with_range():
    """More evidence near than far (p_detect and confidence fall with r), same scenes."""
    cfg = SceneConfig()
    xy, hd, vel = scenes.sample_traffic(jax.random.PRNGKey(3), 8)
    r = np.asarray(sensor.render(jax.random.PRNGKey(4), xy, hd, vel, jnp.zeros(8, jnp.int32),
                                 jnp.zeros(8), scene_cfg=cfg))
    gt, mask = scenes.ground_truth(xy, hd, cfg)
    occ = np.asarray(evaluate.rasterize_boxes(gt, mask, cfg.pixel_centres()))
    d = np.linalg.norm(np.asarray(cfg.pixel_centres()), axis=-1)
    near = occ & (d < 15)
    far = occ & (d > 25) & (d < 35)
    assert r[..., 0][near].mean() > r[..., 0][far].mean() + 0.1


def test_pick_collaborators_hits_targets():
    xy, _, _ = scenes.sample_traffic(jax.random.PRNGKey(5), 8)
    tgt = jnp.tile(jnp.array([[10.0, 30.0, 60.0, 0.0]]), (8, 1))
    use = jnp.array([[True, True, True, False]] * 8)
    idx = np.asarray(scenes.pick_collaborators(jax.random.PRNGKey(6), xy, tgt, use, sort=False))
    d = np.linalg.norm(np.take_along_axis(np.asarray(xy), idx[..., None], 1), axis=-1)
    assert np.median(np.abs(d[:, :3] - np.array([10, 30, 60]))) < 3.0
    assert np.all(d[:, 3] <= scenes.SceneConfig().com_range_m)
    assert all(len(set(row)) == 4 for row in idx) and np.all(idx > 0)
    idx_s = np.asarray(scenes.pick_collaborators(jax.random.PRNGKey(6), xy, tgt, use))
    ds = np.linalg.norm(np.take_along_axis(np.asarray(xy), idx_s[..., None], 1), axis=-1)
    assert np.all(np.diff(ds, axis=1) >= 0)


def test_ground_truth_excludes_ego_and_window():
    cfg = dataclasses.replace(SceneConfig(), window_x_m=60.0)
    xy, hd, _ = scenes.sample_traffic(jax.random.PRNGKey(7), 8)
    gt, mask = scenes.ground_truth(xy, hd, cfg)
    x = np.asarray(xy)
    inside = (np.abs(x[..., 0]) <= 30) & (np.abs(x[..., 1]) <= 50)
    inside[:, 0] = False
    np.testing.assert_array_equal(np.asarray(mask).sum(1), inside.sum(1))
    assert np.all(np.abs(np.asarray(gt)[..., 0][np.asarray(mask)]) <= 30)


def test_fusion_targets_encode_centres():
    cfg = SceneConfig()
    gt = jnp.array([[[3.3, -1.75, 4.5, 1.9, 0.0], [-20.6, 5.25, 4.5, 1.9, np.pi]]])
    heat, off, centre = fusion.targets(gt, jnp.array([[True, True]]), cfg)
    xs, ys, cell = fusion._cell_grid(cfg)
    iy, ix = np.nonzero(np.asarray(centre[0]))
    rec = np.stack([np.asarray(xs)[ix] + np.asarray(off[0, iy, ix, 0]) * cell,
                    np.asarray(ys)[iy] + np.asarray(off[0, iy, ix, 1]) * cell], 1)
    np.testing.assert_allclose(np.sort(rec, 0), np.sort(np.asarray(gt[0, :, :2]), 0), atol=1e-5)
    assert float(heat.max()) == pytest.approx(1.0)


def test_localisation_error_is_rigid_with_the_set_spread():
    """OpenCOOD's loc_err setting (basedataset.add_loc_noise: xyz_std per axis, yaw sd in
    degrees): the reported scene is the true one turned about the CAV and shifted, with the
    configured standard deviations (Monte Carlo, tolerance from the SE of an sd estimate)."""
    cfg = SensorConfig(pose_sigma_m=0.2, pose_yaw_sigma_deg=0.2)
    rng = np.random.default_rng(0)
    xy = jnp.asarray(rng.uniform(-50, 50, (6, 2)), jnp.float32)
    heading = jnp.asarray(rng.choice([0.0, np.pi], 6), jnp.float32)
    n = 4000
    keys = jax.random.split(jax.random.PRNGKey(0), 2 * n).reshape(n, 2, -1)
    xy_b, hd_b = jax.vmap(lambda k: sensor.localisation_error(k[0], k[1], xy, heading, 2, 1.0,
                                                              cfg))(keys)
    xy_b, hd_b = np.asarray(xy_b, float), np.asarray(hd_b, float)
    d_true = np.linalg.norm(np.asarray(xy)[:, None] - np.asarray(xy)[None], axis=-1)
    d_b = np.linalg.norm(xy_b[:, :, None] - xy_b[:, None], axis=-1)
    np.testing.assert_allclose(d_b, np.broadcast_to(d_true, d_b.shape), atol=1e-4)  # rigid
    dth = hd_b - np.asarray(heading)[None]
    assert np.allclose(dth, dth[:, :1], atol=1e-6)  # one turn for the whole scene
    shift = xy_b[:, 2] - np.asarray(xy)[2]  # the CAV itself moves by dxy only
    tol = 4 / np.sqrt(2 * n)  # relative SE of a sample sd, 4 sigma
    assert np.std(shift, axis=0) == pytest.approx([0.2, 0.2], rel=tol)
    assert np.rad2deg(np.std(dth[:, 0])) == pytest.approx(0.2, rel=tol)
    # the ego (is_collaborator = 0) and a noise-free config report the truth (to rounding)
    for c, flag in ((cfg, 0.0), (SensorConfig(), 1.0)):
        e_xy, e_hd = sensor.localisation_error(keys[0, 0], keys[0, 1], xy, heading, 2, flag, c)
        np.testing.assert_allclose(np.asarray(e_xy), np.asarray(xy), atol=1e-5)
        np.testing.assert_array_equal(np.asarray(e_hd), np.asarray(heading))
