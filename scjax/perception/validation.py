"""Validating a table's join rule: directly measured vs predicted AP (and BEV IoU) of held-out
configurations of mixed quality (each collaborator its own distance, alpha and data age).

The builder calls :func:`validate` right after the table is fixed (its own seed), and
``benchmarks/perception_join.py`` calls it again with a fresh seed.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from scjax import ap_table
from scjax.perception import codec, evaluate, pipeline
from scjax.perception.pipeline import Setup

__all__ = ["draw_validation_configs", "validate"]


def draw_validation_configs(rng, plan, alphas, d_max):
    """Mixed-quality configurations: each collaborator its own distance, alpha and age.

    ``plan``: a build plan (``n_validation_configs``, ``n_values``, ``latency_ms``);
    alphas: the table's budget grid; d_max: largest distance, metres.
    """
    configs = []
    lossy = alphas[(alphas > 0) & (alphas < 1)]
    lo = float(lossy.min()) if lossy.size else 0.05
    for _ in range(plan.n_validation_configs):
        n = int(rng.choice(plan.n_values))
        d = np.sort(rng.uniform(1.0, d_max - 1.0, n))
        kind = rng.choice(3, size=n, p=[0.3, 0.4, 0.3])  # clean / compressed / stale
        alpha = np.where(kind == 1, np.exp(rng.uniform(np.log(lo / 2), np.log(1.0), n)), 1.0)
        alpha = np.where((kind == 1) & (rng.uniform(size=n) < 0.15), 0.0, alpha)
        lat = np.where(kind == 2, rng.uniform(0, plan.latency_ms[-1], n), 0.0)
        both = rng.uniform(size=n) < 0.2  # some collaborators both compressed and stale
        lat = np.where(both & (kind == 1), rng.uniform(0, plan.latency_ms[-1], n), lat)
        configs.append(dict(n=n, distance_m=d, alpha=alpha, latency_ms=lat))
    return configs


def _measure_configs(key, pf, pc, configs, n, s_v, chunk, setup):
    """Flags of the scenes of configurations that all fuse ``n`` collaborators."""
    n_tot = len(configs) * s_v
    tgt = np.concatenate([np.broadcast_to(c["distance_m"], (s_v, n)) for c in configs])
    alpha = np.concatenate([np.broadcast_to(c["alpha"], (s_v, n)) for c in configs])
    lat = np.concatenate([np.broadcast_to(c["latency_ms"], (s_v, n)) for c in configs])
    tps, scs, ngts, bevs, dists = [], [], [], [], []
    for ci, i in enumerate(range(0, n_tot, chunk)):
        sl = slice(i, min(i + chunk, n_tot))
        s = sl.stop - sl.start
        ks, ke, kc = jax.random.split(jax.random.fold_in(key, ci), 3)
        kc = jax.random.split(kc, n)
        sb = pipeline.draw_scenes(ks, s, tgt[sl], setup=setup, sort=False)
        ego = pipeline.render_ego(ke, sb, setup)
        cols, masks = [], []
        for j in range(n):
            r = pipeline.render_collaborator(kc[j], sb, j, lat[sl, j] / 1000.0, setup)
            if (alpha[sl, j] >= 1.0).all():  # raw rasters: nothing to code
                rec, deliv = r, jnp.ones(s, bool)
            else:
                rec, deliv, _ = codec.rate_controlled_per_frame(pc, r, alpha[sl, j],
                                                                cfg=setup.codec)
            cols.append(rec)
            masks.append(deliv)
        det = pipeline.detect_and_match(pf, ego, jnp.stack(cols, 1), jnp.stack(masks, 1),
                                        sb.gt_boxes, sb.gt_mask, setup=setup)
        tps.append(det.tp), scs.append(det.scores), ngts.append(det.n_gt)
        bevs.append(det.bev), dists.append(sb.collab_distance_m)
    return (np.concatenate(tps, 1), np.concatenate(scs), np.concatenate(ngts),
            np.concatenate(bevs), np.concatenate(dists))


def _query(n, distance_m, alpha, latency_ms):
    """One configuration as a ``table.predict`` query with every collaborator slot."""
    k = ap_table.MAX_COLLABORATORS
    q = dict(fused=np.zeros((1, k), bool), alpha=np.ones((1, k)), latency_ms=np.zeros((1, k)),
             distance_m=np.zeros((1, k)))
    q["fused"][0, :n] = True
    q["alpha"][0, :n], q["latency_ms"][0, :n], q["distance_m"][0, :n] = (alpha, latency_ms,
                                                                         distance_m)
    return q


def validate(key, table, pf, pc, configs, plan, setup: Setup = Setup(),
             convention: str = "opencood") -> pd.DataFrame:
    """Directly measured vs predicted AP for every configuration.

    Each configuration is measured on ``plan.n_validation_scenes`` scenes; configurations
    with the same number of collaborators are batched together, and only the collaborators
    a configuration fuses are rendered. ``ap50`` / ``ap70`` are in ``convention`` (the
    table's declared one, which ``table.predict`` reads); both conventions' values are
    kept as ``ap50_<c>`` / ``ap70_<c>``. Where the table has the map-view vehicle IoU
    (``table.metrics``), ``bev_iou`` / ``bev_iou_se`` are measured on the same detections
    and ``pred_bev_iou`` predicted.
    """
    s_v = plan.n_validation_scenes
    rows = []
    for n in sorted({c["n"] for c in configs}):
        ids = [c for c in range(len(configs)) if configs[c]["n"] == n]
        sub = [configs[c] for c in ids]
        tp, sc, ng, bev, dist = _measure_configs(jax.random.fold_in(key, n), pf, pc, sub, n, s_v,
                                            plan.chunk, setup)
        for k, c in enumerate(ids):
            cfg = configs[c]
            sl = slice(k * s_v, (k + 1) * s_v)
            meas = pipeline.ap_summary(tp[:, sl], sc[sl], ng[sl], n_boot=plan.n_boot,
                                       convention=convention)
            d_mean = dist[sl].mean(axis=0)
            q = _query(n, d_mean, cfg["alpha"], cfg["latency_ms"])
            p50, p70 = table.predict(**q, clamp_latency=False)
            if "bev_iou" in table.metrics:
                iou = pipeline.bev_summary(bev[sl], n_boot=plan.n_boot)
                iou["pred_bev_iou"] = float(table.predict_bev_iou(**q)[0])
            else:
                iou = {}
            extra = {k2: meas[k2] for k2 in pipeline.AP_COLUMNS if k2.count("_") >= 1
                     and k2.split("_")[1] in evaluate.CONVENTIONS}
            rows.append(dict(config=c, n_collaborators=n,
                             distance_m=" ".join(f"{x:.1f}" for x in d_mean),
                             alpha=" ".join(f"{x:.4f}" for x in cfg["alpha"]),
                             latency_ms=" ".join(f"{x:.0f}" for x in cfg["latency_ms"]),
                             ap50=meas["ap50"], ap50_se=meas["ap50_se"], ap70=meas["ap70"],
                             ap70_se=meas["ap70_se"], pred_ap50=float(p50[0]),
                             pred_ap70=float(p70[0]), **iou, **extra))
    return pd.DataFrame(rows).sort_values("config").reset_index(drop=True)
