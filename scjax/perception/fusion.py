"""Fusion net: a small CNN that turns the ego's and the collaborators' BEV rasters into
vehicle detections (rotated boxes with scores).

Input fusion is order-free and works for any number of collaborators: the collaborators'
rasters (each in the ego frame) are pooled per pixel into their maximum evidence, their
union of visibility and their mean evidence over those that see the pixel, stacked with
the ego's own two channels (5 channels). The head is CenterNet-like at stride 2 (one cell
per 2 m at the default 1.0 m raster, ``SceneConfig.resolution_m``): a vehicle-centre
heatmap trained with the focal loss of Law & Deng / Zhou et al. (alpha = 2, beta = 4) and a
sub-cell centre offset trained with L1. Every vehicle of the scene has the same size and is aligned with the straight road,
so a detection's box takes the vehicle's size and the road's heading (yaw 0 in the ego
frame); the evaluator still treats every box as rotated.

Detections below ``FusionConfig.score_floor`` (default 0.20, OpenCOOD's post-processing
``target_args.score_threshold`` in most of its model configs) are dropped, as OpenCOOD
drops them before its evaluation. The floor matters little to AP in the global convention
(a low-score detection comes last there) but much in OpenCOOD's per-frame convention,
where every frame's low-score false positives sit before the next frame's hits: on the
ego-alone baseline a floor of 0.05 gave AP@0.5 0.13 (per frame) / 0.50 (global), 0.20
gave 0.15 / 0.50 and 0.30 gave 0.26 / 0.46 (200-320 scenes, the previous table's model).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import optax

from scjax.perception import nn
from scjax.perception.scenes import SceneConfig

N_INPUT = 5
MAX_DETECTIONS = 48


@dataclasses.dataclass(frozen=True)
class FusionConfig:
    """The net's width and its post-processing.

    ``score_floor``: detections below it are dropped before AP (OpenCOOD's
    ``target_args.score_threshold``). ``bev_score_threshold``: the detections rasterised
    for the map-view vehicle IoU (:func:`scjax.perception.evaluate.bev_overlap_counts`), the
    0.5 at which a segmentation head's vehicle probability marks a pixel (CoBEVT's
    ``pred > 0.5``); ``bev_resolution_m``: that IoU's grid, CoBEVT's 256 pixels over 100 m.
    """

    width: int = 24
    score_floor: float = 0.20  # OpenCOOD post-processing target_args.score_threshold
    bev_score_threshold: float = 0.5
    bev_resolution_m: float = 100.0 / 256


def pool_inputs(ego, collab, collab_mask):
    """Order-free fused input [N, H, W, 5].

    ego ``[N, H, W, 2]``; collab ``[N, K, H, W, 2]``; collab_mask ``[N, K]`` (fused and
    delivered). Channels: ego evidence, ego visibility, collaborators' max evidence,
    their visibility union, and their mean evidence over the ones that see the pixel.
    """
    m = collab_mask[:, :, None, None].astype(ego.dtype)
    ev = collab[..., 0] * m
    vis = collab[..., 1] * m
    ev_max = jnp.max(ev, axis=1) if collab.shape[1] else jnp.zeros_like(ego[..., 0])
    vis_max = jnp.max(vis, axis=1) if collab.shape[1] else jnp.zeros_like(ego[..., 0])
    ev_mean = jnp.sum(ev * vis, axis=1) / jnp.maximum(jnp.sum(vis, axis=1), 1.0)
    return jnp.stack([ego[..., 0], ego[..., 1], ev_max, vis_max, ev_mean], axis=-1)


def init(key, cfg: FusionConfig = FusionConfig()) -> dict:
    ks = jax.random.split(key, 5)
    c = cfg.width
    p = {}
    p["c1_w"], p["c1_b"] = nn.conv_init(ks[0], N_INPUT, c)
    p["c2_w"], p["c2_b"] = nn.conv_init(ks[1], c, c)
    p["c3_w"], p["c3_b"] = nn.conv_init(ks[2], c, c)
    p["c4_w"], p["c4_b"] = nn.conv_init(ks[3], c, c)
    p["h_w"], p["h_b"] = nn.conv_init(ks[4], c, 3, k=1)
    p["h_b"][0] = -4.0  # start with a low vehicle prior (focal-loss init)
    return nn.to_device(p)  # built on the host: no program


def forward(p, x):
    """x [N, H, W, 5] -> (heatmap logits [N, H/2, W/2], offsets [N, H/2, W/2, 2] in cells)."""
    h = jax.nn.relu(nn.conv(x, p["c1_w"], p["c1_b"], stride=2))
    h = jax.nn.relu(nn.conv(h, p["c2_w"], p["c2_b"]))
    h = jax.nn.relu(nn.conv(h, p["c3_w"], p["c3_b"], dilation=2))
    h = jax.nn.relu(nn.conv(h, p["c4_w"], p["c4_b"], dilation=4)) + h
    out = nn.conv(h, p["h_w"], p["h_b"])
    return out[..., 0], out[..., 1:]


def _cell_grid(scene_cfg: SceneConfig):
    h, w = scene_cfg.raster_hw
    cell = 2 * scene_cfg.resolution_m
    xs = (jnp.arange(w // 2) + 0.5) * cell - 0.5 * w * scene_cfg.resolution_m
    ys = (jnp.arange(h // 2) + 0.5) * cell - 0.5 * h * scene_cfg.resolution_m
    return xs, ys, cell


def targets(gt_boxes, gt_mask, scene_cfg: SceneConfig):
    """Heatmap [N, h, w] (Gaussian peaks = 1 at centre cells), offsets [N, h, w, 2] and the
    centre-cell mask [N, h, w] from ground-truth boxes [N, G, 5] / mask [N, G]."""
    xs, ys, cell = _cell_grid(scene_cfg)
    cx, cy = gt_boxes[..., 0], gt_boxes[..., 1]
    ix = jnp.floor((cx - xs[0]) / cell + 0.5).astype(jnp.int32)
    iy = jnp.floor((cy - ys[0]) / cell + 0.5).astype(jnp.int32)
    ok = gt_mask & (ix >= 0) & (ix < xs.shape[0]) & (iy >= 0) & (iy < ys.shape[0])
    gx = xs[ix.clip(0, xs.shape[0] - 1)]
    gy = ys[iy.clip(0, ys.shape[0] - 1)]
    sig_x, sig_y = 0.6 * scene_cfg.vehicle_length_m / 2, 0.6 * scene_cfg.vehicle_width_m / 2
    dx = xs[None, None, None, :] - gx[..., None, None]
    dy = ys[None, None, :, None] - gy[..., None, None]
    g = jnp.exp(-0.5 * ((dx / sig_x) ** 2 + (dy / sig_y) ** 2)) * ok[..., None, None]
    heat = jnp.max(g, axis=1)
    onehot = (jnp.abs(dx) < 1e-4) & (jnp.abs(dy) < 1e-4) & ok[..., None, None]
    centre = jnp.any(onehot, axis=1)
    offx = jnp.sum(onehot * ((cx - gx) / cell)[..., None, None], axis=1)
    offy = jnp.sum(onehot * ((cy - gy) / cell)[..., None, None], axis=1)
    return heat, jnp.stack([offx, offy], axis=-1), centre


def loss(p, x, heat, off, centre):
    logit, pred_off = forward(p, x)
    prob = jax.nn.sigmoid(logit)
    log_p = jax.nn.log_sigmoid(logit)
    log_1mp = jax.nn.log_sigmoid(-logit)
    pos = centre.astype(jnp.float32)
    neg = (1 - pos) * (1 - heat) ** 4
    focal = -(pos * (1 - prob) ** 2 * log_p + neg * prob**2 * log_1mp)
    n_pos = jnp.maximum(pos.sum(), 1.0)
    l_off = jnp.sum(jnp.abs(pred_off - off) * pos[..., None]) / n_pos
    return focal.sum() / n_pos + l_off


@functools.partial(jax.jit, static_argnames=("scene_cfg", "score_floor"))
def detect(p, x, *, scene_cfg: SceneConfig = SceneConfig(),
           score_floor: float = FusionConfig().score_floor):
    """Detections of fused inputs x [N, H, W, 5]: boxes [N, D, 5] (x, y, l, w, yaw),
    scores [N, D] (0 where padded), D = MAX_DETECTIONS, after 3x3 max-pool peak picking."""
    logit, off = forward(p, x)
    prob = jax.nn.sigmoid(logit)
    peak = jax.lax.reduce_window(prob, -jnp.inf, jax.lax.max, (1, 3, 3), (1, 1, 1), "SAME")
    prob = jnp.where(prob >= peak, prob, 0.0)
    n, h, w = prob.shape
    score, idx = jax.lax.top_k(prob.reshape(n, -1), MAX_DETECTIONS)
    xs, ys, cell = _cell_grid(scene_cfg)
    iy, ix = idx // w, idx % w
    ox = jnp.take_along_axis(off[..., 0].reshape(n, -1), idx, axis=1)
    oy = jnp.take_along_axis(off[..., 1].reshape(n, -1), idx, axis=1)
    bx = xs[ix] + ox * cell
    by = ys[iy] + oy * cell
    lw = jnp.broadcast_to(jnp.array([scene_cfg.vehicle_length_m, scene_cfg.vehicle_width_m]),
                          bx.shape + (2,))
    boxes = jnp.concatenate([bx[..., None], by[..., None], lw, jnp.zeros_like(bx)[..., None]], -1)
    return boxes, jnp.where(score >= score_floor, score, 0.0)


def train(key, batch_fn, *, steps: int, lr: float = 2e-3, cfg: FusionConfig = FusionConfig(),
          log=print):
    """Train on clean fused inputs. ``batch_fn(key) -> (x, heat, off, centre)``."""
    k_init, key = jax.random.split(key)
    p = init(k_init, cfg)
    opt = optax.adam(optax.warmup_cosine_decay_schedule(lr / 10, lr, max(1, steps // 20), steps,
                                                        lr / 20))
    state = opt.init(p)

    @jax.jit
    def step(p, state, x, heat, off, centre):
        val, g = jax.value_and_grad(loss)(p, x, heat, off, centre)
        upd, state = opt.update(g, state, p)
        return optax.apply_updates(p, upd), state, val

    hist = []
    for i in range(steps):
        key, kb = jax.random.split(key)
        p, state, val = step(p, state, *batch_fn(kb))
        if i % max(1, steps // 10) == 0 or i == steps - 1:
            hist.append((i, float(val)))
            log(f"fusion step {i}: loss {float(val):.4f}")
    return p, hist
