"""Every figure a shipped AP table's README quotes, read from the table's own files.

    python benchmarks/table_facts.py default            # or pose_noise, pose_noise_strong, a path

Prints: the grids; the codec's R-D curve; AP and BEV IoU vs alpha (one collaborator, fresh,
averaged over the distance bins) and vs data age (one raw collaborator); the clean
baselines (0..4 collaborators) in both conventions; one fresh raw collaborator vs its
distance; the cells' bootstrap SEs by role and metric; the join errors of the builder's and
the fresh validation sets per metric; the build's timings. Reads only the table's
directory: the README's numbers are copied from this output.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd

from scjax import ap_table


def _row(values, fmt="{:.3f}") -> str:
    return ", ".join(fmt.format(v) for v in values)


def facts(name: str) -> None:
    table = ap_table.load(name)
    f, prov = table.frame, table.provenance
    where = ap_table.named_path(name) if name in ap_table.NAMED_TABLES else Path(name)
    metrics = [m for m in ("ap50", "ap70", "bev_iou") if m in f]
    extra = [c for c in ("ap50_global", "ap70_global") if c in f]
    print(f"table {name}: {len(f)} cells, sha256 {prov['sha256'][:12]}, model "
          f"{prov['model_sha256'][:8]}, code {prov['code_version']}, pose noise "
          f"{prov.get('pose_noise')}, weights reused from {prov.get('weights_reused_from')}")
    print(f"alpha grid {prov['alpha_grid']}, latency grid {prov['latency_grid_ms']}")
    rd = pd.read_csv(where / "rd_curve.csv") if (where / "rd_curve.csv").exists() else None
    if rd is not None:
        print("R-D: " + ", ".join(f"alpha {a:.3f} -> {p:.1f} dB"
                                  for a, p in zip(rd.alpha, rd.psnr_db, strict=True)))

    one = f[(f.role == "probe") & (f.n_collaborators == 1)]
    fresh = one[one.latency_ms == 0]
    for m in metrics + extra:
        by_alpha = fresh.groupby("alpha")[m].mean()
        print(f"{m} vs alpha (n=1, fresh, bin-averaged): "
              + ", ".join(f"{a:g}: {v:.3f}" for a, v in by_alpha.items()))
    raw = one[one.alpha == 1.0]
    for m in metrics + extra:
        by_age = raw.groupby("latency_ms")[m].mean()
        print(f"{m} vs age ms (n=1, raw, bin-averaged): "
              + ", ".join(f"{a:g}: {v:.3f}" for a, v in by_age.items()))
    base = f[f.role == "baseline"].sort_values("n_collaborators")
    for m in metrics + extra:
        print(f"baselines {m} (0..4 clean collaborators): {_row(base[m])}")
    uni = f[(f.role == "uniform") & (f.alpha == 1.0)]
    for m in metrics + extra:
        u4 = uni[uni.n_collaborators == uni.n_collaborators.max()]
        print(f"uniform n={int(u4.n_collaborators.max())} raw {m}: fresh "
              f"{u4[u4.latency_ms == 0][m].iloc[0]:.3f}, oldest "
              f"{u4[u4.latency_ms == u4.latency_ms.max()][m].iloc[0]:.3f}")
    for lat in (0.0, float(raw.latency_ms.max())):
        at = raw[raw.latency_ms == lat].sort_values("distance_mean_m")
        for m in metrics + extra:
            print(f"n=1 raw at {lat:g} ms, {m} vs distance: "
                  + ", ".join(f"{d:.0f} m: {v:.3f}"
                              for d, v in zip(at.distance_mean_m, at[m], strict=True)))

    print(f"max cell SE {prov.get('max_cell_se')}")
    se_cols = [c for c in f.columns if c.endswith("_se") and not c.startswith("ap30")]
    rows = []
    for role, g in f.groupby("role"):
        for c in se_cols:
            rows.append(f"{role} {c}: mean {g[c].mean():.4f}, max {g[c].max():.4f}")
    print("SEs: " + "; ".join(rows))
    print(f"scenes per cell group {prov.get('n_scenes_per_cell')} .. "
          f"{prov.get('n_scenes_per_cell_max')}; by group: "
          f"{f.groupby(['role', 'n_collaborators', 'distance_lo_m'], dropna=False).n_scenes.first().value_counts().to_dict()}")
    for key in ("join_mae_builder_set", "join_mae", "join_mae_ap50", "join_mae_ap70",
                "join_mae_bev_iou", "join_max_abs_error", "join_noise_floor",
                "join_validation_seed", "join_validation_note", "join_mae_other_rules"):
        if key in prov:
            print(f"{key}: {json.dumps(prov[key])}")
    fresh_file = where / "validation_fresh.csv"
    if fresh_file.exists():
        v = pd.read_csv(fresh_file)
        for m in metrics:
            meas, pred = m, f"pred_{m}"
            if meas in v and pred in v:
                err = v[pred] - v[meas]
                print(f"fresh {m}: MAE {np.abs(err).mean():.4f}, bias {err.mean():+.4f}, "
                      f"max {np.abs(err).max():.3f}, n {len(v)}")
    print(f"timings_s {json.dumps(prov.get('timings_s'))}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tables", nargs="+", help="table names or paths")
    for name in ap.parse_args(argv).tables:
        facts(name)
        print()


if __name__ == "__main__":
    main()
