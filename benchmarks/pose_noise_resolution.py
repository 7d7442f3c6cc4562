"""Benchmark: does the perception model at its 1 m raster resolve a collaborator's pose error?

    python benchmarks/pose_noise_resolution.py [--scenes 96] [--chunks 5] [--n 2,4]

With the shipped table's trained weights, the same scenes, the same sensor noise and the
same pose draws (scaled), measures AP@0.5, AP@0.7 (opencood convention) and the map-view
vehicle IoU with n clean, fresh, raw collaborators at each pose-noise level (0, OpenCOOD's
0.2 m / 0.2 deg, CoAlign's largest 0.6 m / 0.6 deg), and how much of the collaborators'
evidence raster moves. Each chunk of scenes is an independent replicate: the change from
no noise is its mean over the chunks with the standard error of that mean (chunks paired).
A quick-sized evaluation (a few minutes of one core), not a table build.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from scjax import ap_table
from scjax.perception import nn, pipeline
from scjax.perception.pipeline import Setup
from scjax.perception.sensor import SensorConfig

LEVELS = ((0.0, 0.0), (0.2, 0.2), (0.6, 0.6))
METRICS = ("ap50", "ap70", "bev_iou")


def measure(pf, n, n_scenes, chunk_index):
    """Metrics and raster change per pose level for one chunk of scenes."""
    key = jax.random.fold_in(jax.random.PRNGKey(20261222), 1000 * n + chunk_index)
    ks, ke, kc = jax.random.split(key, 3)
    kc = jax.random.split(kc, n)
    out, rasters = {}, {}
    for pos, yaw in LEVELS:
        setup = Setup(sensor=SensorConfig(pose_sigma_m=pos, pose_yaw_sigma_deg=yaw))
        sb = pipeline.draw_scenes(ks, n_scenes, np.full((n_scenes, n), np.nan), setup=setup)
        ego = pipeline.render_ego(ke, sb, setup)
        col = jnp.stack([pipeline.render_collaborator(kc[j], sb, j, 0.0, setup)
                         for j in range(n)], axis=1)
        det = pipeline.detect_and_match(pf, ego, col, jnp.ones((n_scenes, n), bool),
                                        sb.gt_boxes, sb.gt_mask, setup=setup)
        summ = pipeline.ap_summary(det.tp, det.scores, det.n_gt, n_boot=0)
        summ.update(pipeline.bev_summary(det.bev, n_boot=0))
        out[pos, yaw] = {m: summ[m] for m in METRICS}
        rasters[pos, yaw] = np.asarray(col[..., 0])
    clean = rasters[LEVELS[0]]
    for lv in LEVELS[1:]:
        moved = np.abs(rasters[lv] - clean)
        seen = clean > 0.05
        out[lv]["evidence_moved"] = float(moved[seen].mean())  # mean |change| where seen
        out[lv]["pixels_changed"] = float((moved > 0.1)[seen].mean())
    return out


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=96, help="scenes per chunk")
    ap.add_argument("--chunks", type=int, default=5, help="independent chunks (replicates)")
    ap.add_argument("--n", default="2,4", help="collaborators fused")
    args = ap.parse_args(argv)
    params = nn.load_params(ap_table.default_path() / "weights.npz")
    pf = {k[7:]: v for k, v in params.items() if k.startswith("fusion/")}
    t0 = time.perf_counter()
    for n in (int(x) for x in args.n.split(",")):
        runs = [measure(pf, n, args.scenes, c) for c in range(args.chunks)]
        print(f"n = {n} collaborators, {args.chunks} x {args.scenes} scenes, fresh and raw:")
        for lv in LEVELS:
            vals = {m: np.array([r[lv][m] for r in runs]) for m in METRICS}
            line = "  ".join(f"{m} {vals[m].mean():.4f}" for m in METRICS)
            if lv != LEVELS[0]:
                d = {m: vals[m] - np.array([r[LEVELS[0]][m] for r in runs]) for m in METRICS}
                line += "  change " + "  ".join(
                    f"{m} {d[m].mean():+.4f} (se {d[m].std(ddof=1) / np.sqrt(len(runs)):.4f})"
                    for m in METRICS)
                line += (f"  evidence moved {np.mean([r[lv]['evidence_moved'] for r in runs]):.3f}"
                         f", pixels changed {np.mean([r[lv]['pixels_changed'] for r in runs]):.3f}")
            print(f"  pose {lv[0]:g} m / {lv[1]:g} deg: {line}")
    print(f"[{time.perf_counter() - t0:.0f} s]")


if __name__ == "__main__":
    main()
