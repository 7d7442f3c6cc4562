"""Scenes -> sensor rasters -> codec / data age -> fusion net -> detections -> AP.

The pieces the table builder composes: drawing scene batches with collaborators at chosen
distances, rendering every CAV's raster at its data age, delivering the collaborators'
rasters through the rate-controlled codec, detecting, matching and measuring AP with its
bootstrap standard error, and the map-view vehicle IoU of the same detections.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from scjax.geometry import HighwayConfig
from scjax.perception import codec, evaluate, fusion, scenes, sensor
from scjax.perception.scenes import SceneConfig
from scjax.perception.sensor import SensorConfig


@dataclasses.dataclass(frozen=True)
class Setup:
    """Everything that fixes the perception experiment (written into the provenance)."""

    scene: SceneConfig = SceneConfig()
    sensor: SensorConfig = SensorConfig()
    highway: HighwayConfig = HighwayConfig()
    codec: codec.CodecConfig = codec.CodecConfig()
    fusion: fusion.FusionConfig = fusion.FusionConfig()

    def as_dict(self) -> dict:
        return {k: dataclasses.asdict(getattr(self, k)) for k in
                ("scene", "sensor", "highway", "codec", "fusion")}

    @classmethod
    def from_dict(cls, d: dict) -> Setup:
        """The setup a table's provenance recorded (``as_dict`` inverted)."""
        fields = {f.name: f.type for f in dataclasses.fields(cls)}
        kinds = dict(scene=SceneConfig, sensor=SensorConfig, highway=HighwayConfig,
                     codec=codec.CodecConfig, fusion=fusion.FusionConfig)
        out = {}
        for name in fields:
            renamed = _RENAMED.get(name, {})
            kw = {renamed.get(k, k): tuple(v) if isinstance(v, list) else v
                  for k, v in d[name].items()}
            out[name] = kinds[name](**kw)
        return cls(**out)


#: Fields renamed since a shipped table recorded its setup: old name -> new name.
_RENAMED = {"highway": {"com_range_m": "collaborator_range_m"}}


def quantise8(x):
    """The raw raster format: every value sent as 8 bits."""
    return jnp.round(jnp.clip(x, 0.0, 1.0) * 255.0) / 255.0


@dataclasses.dataclass
class SceneBatch:
    xy_m: jax.Array
    heading_rad: jax.Array
    velocity_mps: jax.Array
    collab_index: jax.Array  # [S, K]
    gt_boxes: jax.Array
    gt_mask: jax.Array

    @property
    def collab_distance_m(self):
        xy = jnp.take_along_axis(self.xy_m, self.collab_index[..., None], axis=1)
        return np.asarray(jnp.linalg.norm(xy, axis=-1))


def draw_scenes(key, n_scenes: int, target_distance_m, *, setup: Setup = Setup(),
                sort: bool = True) -> SceneBatch:
    """Scenes with K collaborators; ``target_distance_m`` [S, K] (NaN = uniformly random
    in range). With ``sort`` the collaborators are listed nearest first, otherwise in the
    order of the targets."""
    k_traffic, k_pick = jax.random.split(key)
    xy, hd, vel = scenes.sample_traffic(k_traffic, n_scenes, highway=setup.highway)
    tgt = np.asarray(target_distance_m, float).reshape(n_scenes, -1)
    use = np.isfinite(tgt)
    if tgt.shape[1]:
        idx = scenes.pick_collaborators(k_pick, xy, jnp.asarray(np.nan_to_num(tgt), jnp.float32),
                                        jnp.asarray(use), com_range_m=setup.scene.com_range_m,
                                        sort=sort)
    else:
        idx = jnp.zeros((n_scenes, 0), jnp.int32)
    gt, gm = scenes.ground_truth(xy, hd, setup.scene)
    return SceneBatch(xy, hd, vel, idx, gt, gm)


def render_ego(key, sb: SceneBatch, setup: Setup = Setup()):
    """The ego's own rasters [S, H, W, 2] (no data age, no localisation error)."""
    n = sb.xy_m.shape[0]
    r = sensor.render(key, sb.xy_m, sb.heading_rad, sb.velocity_mps, jnp.zeros(n, jnp.int32),
                      jnp.zeros(n), scene_cfg=setup.scene, cfg=setup.sensor)
    return quantise8(r)


def render_collaborator(key, sb: SceneBatch, slot: int, age_s, setup: Setup = Setup()):
    """Rasters [S, H, W, 2] of collaborator ``slot`` at data age ``age_s`` (scalar or [S])."""
    n = sb.xy_m.shape[0]
    age = jnp.broadcast_to(jnp.asarray(age_s, jnp.float32), (n,))
    r = sensor.render(key, sb.xy_m, sb.heading_rad, sb.velocity_mps, sb.collab_index[:, slot],
                      age, scene_cfg=setup.scene, cfg=setup.sensor)
    return quantise8(r)


class Detections(NamedTuple):
    """Matched detections of S scenes.

    tp: ``[T, S, D]`` bool for IoU 0.3 / 0.5 / 0.7 (rotated IoU); scores: ``[S, D]`` (0 =
    padding); n_gt: ``[S]``; bev: ``[S, 2]`` int, the map-view vehicle occupancy's
    (intersection, union) pixel counts (:func:`evaluate.bev_overlap_counts`).
    """

    tp: np.ndarray
    scores: np.ndarray
    n_gt: np.ndarray
    bev: np.ndarray


def bev_grid(setup: Setup = Setup()) -> evaluate.BevGrid:
    """The grid of the map-view vehicle IoU (``setup.fusion.bev_resolution_m``)."""
    return evaluate.BevGrid.of_scene(setup.scene, setup.fusion.bev_resolution_m)


def bev_truth(gt_boxes, gt_mask, setup: Setup = Setup()):
    """Ground-truth vehicle occupancy ``[S, ny, nx]`` on :func:`bev_grid` (one per scene
    batch: every cell measured on those scenes shares it)."""
    return evaluate.bev_occupancy(gt_boxes, gt_mask, grid=bev_grid(setup))


#: Detections rasterised per frame: the smallest of these that holds every frame's kept ones
#: (few program shapes; the map is the same whichever of them is used).
_BEV_SLOTS = (8, 16, 24, 32, fusion.MAX_DETECTIONS)


@functools.partial(jax.jit, static_argnames=("grid",))
def _bev_counts(boxes, keep, truth, *, grid):
    p = evaluate.bev_occupancy(boxes, keep, grid=grid)
    inter = jnp.sum(p & truth, axis=(1, 2), dtype=jnp.int32)
    union = jnp.sum(p | truth, axis=(1, 2), dtype=jnp.int32)
    return jnp.stack([inter, union], axis=-1)


def bev_counts(boxes, scores, truth, setup: Setup = Setup()) -> np.ndarray:
    """``[S, 2]`` (intersection, union) of the detections scoring at least
    ``setup.fusion.bev_score_threshold``, rasterised, against ``truth`` (:func:`bev_truth`).
    """
    keep = np.asarray(scores) >= setup.fusion.bev_score_threshold
    need = int(keep.sum(axis=1).max()) if keep.size else 0
    k = next(n for n in _BEV_SLOTS if n >= need)
    order = np.argsort(~keep, axis=1, kind="stable")[:, :k]  # the kept ones first
    b = jnp.take_along_axis(jnp.asarray(boxes), jnp.asarray(order)[..., None], axis=1)
    return np.asarray(_bev_counts(b, jnp.asarray(np.take_along_axis(keep, order, axis=1)),
                                  truth, grid=bev_grid(setup)))


def detect_and_match(p_fusion, ego, collab, mask, gt_boxes, gt_mask, *, setup: Setup = Setup(),
                     chunk: int = 256) -> Detections:
    """Fuse, detect and match. ego [S, H, W, 2], collab [S, K, H, W, 2], mask [S, K]."""
    return detect_pooled(p_fusion, fusion.pool_inputs(ego, collab, mask), gt_boxes, gt_mask,
                         setup=setup, chunk=chunk)


def detect_pooled(p_fusion, x, gt_boxes, gt_mask, *, setup: Setup = Setup(), chunk: int = 256,
                  truth=None) -> Detections:
    """As :func:`detect_and_match` on the pooled fusion input x ``[S, H, W, 5]``
    (:func:`fusion.pool_inputs`), ``chunk`` scenes at a time. ``truth``: the scenes'
    :func:`bev_truth`, when the caller holds it already."""
    if truth is None:
        truth = bev_truth(gt_boxes, gt_mask, setup)
    tps, scs, bev = [], [], []
    for i in range(0, x.shape[0], chunk):
        sl = slice(i, i + chunk) if x.shape[0] > chunk else slice(None)
        boxes, score = fusion.detect(p_fusion, x[sl], scene_cfg=setup.scene,
                                     score_floor=setup.fusion.score_floor)
        tp, exact = evaluate.match_frames(boxes, score, gt_boxes[sl], gt_mask[sl])
        if not bool(exact):  # a crowd: more boxes within reach than candidates, take them all
            tp, _ = evaluate.match_frames(boxes, score, gt_boxes[sl], gt_mask[sl],
                                          n_candidates=gt_boxes.shape[1])
        tps.append(tp)
        scs.append(score)
        bev.append(bev_counts(boxes, score, truth[sl], setup))
    return Detections(np.asarray(jnp.concatenate(tps, axis=1)), np.asarray(jnp.concatenate(scs)),
                      np.asarray(gt_mask).sum(axis=1), np.concatenate(bev))


#: AP columns of a table cell: the declared convention's, then each convention's own.
AP_COLUMNS = ("ap30", "ap30_se", "ap50", "ap50_se", "ap70", "ap70_se",
              *(f"ap{t}_{c}{se}" for c in evaluate.CONVENTIONS for t in (50, 70)
                for se in ("", "_se")))
#: The map-view vehicle IoU columns of a table cell.
BEV_COLUMNS = ("bev_iou", "bev_iou_se")


def bev_summary(bev, *, n_boot: int = 100, seed: int = 0) -> dict:
    """``{"bev_iou", "bev_iou_se"}`` of the frames' overlap counts ``bev [S, 2]``
    (:func:`evaluate.bev_iou_and_se`; the resamples :func:`ap_summary` draws with ``seed``)."""
    iou, se = evaluate.bev_iou_and_se(bev, n_boot=n_boot, seed=seed)
    return {"bev_iou": iou, "bev_iou_se": se}


def ap_summary(tp, scores, n_gt, *, n_boot: int = 100, seed: int = 0,
               convention: str = "opencood") -> dict:
    """AP at IoU 0.3 / 0.5 / 0.7 with bootstrap standard errors (same resamples), in both
    conventions: ``ap30 .. ap70_se`` in the declared ``convention``, and ``ap50_<c>``,
    ``ap70_<c>`` (with ``_se``) for every convention c of :data:`evaluate.CONVENTIONS`."""
    res = evaluate.ap_and_se(tp, scores, n_gt, n_boot=n_boot, seed=seed)
    out = {}
    ap, se = res[convention]
    for i, name in enumerate(("ap30", "ap50", "ap70")):
        out[name], out[name + "_se"] = float(ap[i]), float(se[i])
    for c in evaluate.CONVENTIONS:
        for i, t in ((1, 50), (2, 70)):
            out[f"ap{t}_{c}"], out[f"ap{t}_{c}_se"] = float(res[c][0][i]), float(res[c][1][i])
    return out
