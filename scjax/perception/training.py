"""Training the codec and the fusion net on clean synthetic scenes (no compression, no age)."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from scjax.perception import codec, fusion, pipeline, scenes
from scjax.perception.pipeline import Setup


def make_clean_set(key, n_scenes: int, *, setup: Setup = Setup(), chunk: int = 256):
    """Clean rasters of ``n_scenes`` scenes with 4 random in-range collaborators each.

    Returns dict of arrays: ego [S, H, W, 2], collab [S, 4, H, W, 2] (uint8, the raw
    format), gt_boxes [S, G, 5], gt_mask [S, G].
    """
    out = {"ego": [], "collab": [], "gt_boxes": [], "gt_mask": []}
    k_max = scenes.MAX_COLLABORATORS
    for i in range(0, n_scenes, chunk):
        n = min(chunk, n_scenes - i)
        key, ks, ke, *kc = jax.random.split(key, 3 + k_max)
        sb = pipeline.draw_scenes(ks, n, np.full((n, k_max), np.nan), setup=setup)
        ego = pipeline.render_ego(ke, sb, setup)
        col = jnp.stack([pipeline.render_collaborator(kc[k], sb, k, 0.0, setup)
                         for k in range(k_max)], axis=1)
        out["ego"].append(np.asarray(jnp.round(ego * 255), np.uint8))
        out["collab"].append(np.asarray(jnp.round(col * 255), np.uint8))
        out["gt_boxes"].append(np.asarray(sb.gt_boxes))
        out["gt_mask"].append(np.asarray(sb.gt_mask))
    return {k: np.concatenate(v) for k, v in out.items()}


def to_float(u8):
    return jnp.asarray(u8, jnp.float32) / 255.0


def train_codec(key, data, *, steps: int, batch: int = 32, setup: Setup = Setup(), log=print):
    flat = data["collab"].reshape((-1,) + data["collab"].shape[2:])

    def rasters(k, b):
        idx = jax.random.randint(k, (b,), 0, flat.shape[0])
        return to_float(flat[np.asarray(idx)])

    return codec.train(key, rasters, steps=steps, batch=batch, cfg=setup.codec, log=log)


def train_fusion(key, data, *, steps: int, batch: int = 32, setup: Setup = Setup(), log=print):
    """Random subsets (0..4 collaborators, any of the 4 slots) of clean scenes."""
    n_s, k_max = data["collab"].shape[:2]

    def batch_fn(k):
        k1, k2, k3 = jax.random.split(k, 3)
        idx = np.asarray(jax.random.randint(k1, (batch,), 0, n_s))
        n_fused = np.asarray(jax.random.randint(k2, (batch,), 0, k_max + 1))
        rank = np.argsort(np.asarray(jax.random.uniform(k3, (batch, k_max))), axis=1)
        mask = rank < n_fused[:, None]
        x = fusion.pool_inputs(to_float(data["ego"][idx]), to_float(data["collab"][idx]),
                               jnp.asarray(mask))
        heat, off, centre = fusion.targets(jnp.asarray(data["gt_boxes"][idx]),
                                           jnp.asarray(data["gt_mask"][idx]), setup.scene)
        return x, heat, off, centre

    return fusion.train(key, batch_fn, steps=steps, cfg=setup.fusion, log=log)


def timed(fn, *args, **kw):
    t0 = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t0
