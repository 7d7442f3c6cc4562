"""Benchmark: accuracy of the AP table's join rules on held-out mixed-quality configurations.

    python benchmarks/perception_join.py [--table DIR] [--seed 2027] [--configs 200]
        [--scenes 256] [--cache FILE.csv] [--record]

Measures a fresh set of mixed-quality configurations (each collaborator its own distance,
alpha and data age) directly with a table's perception model (``weights.npz`` of the table,
default: the shipped one), through the table builder's own validation code path
(:func:`scjax.perception.build_table.validate`) with a new seed, then prints the mean
absolute error of every join rule against those measurements and against the builder's
own ``validation.csv``, overall and by the number of degraded collaborators. ``--cache``
keeps the fresh measurement (re-running with it only re-scores the rules).

``--record`` writes the fresh set into the table directory as ``validation_fresh.csv`` and
makes it the table's reported join error (``join_mae`` and friends in ``provenance.json``,
and ``join_mae_bev_iou`` where the table has the map-view vehicle IoU;
the builder's own figures move to ``join_mae_builder_set``). ``table.csv`` and its
checksum are untouched. The cells are not rebuilt and the model is not retrained.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import numpy as np
import pandas as pd
from _superseded_rules import RULES as SUPERSEDED

from scjax import ap_table
from scjax.ap_table.rules import MitigatedCount

# (label, join rule class): the superseded rules beside the library's
RULES = (("second_order", SUPERSEDED["second_order"]),
         ("second_order_delivered", SUPERSEDED["second_order_delivered"]),
         ("effective_count_first", SUPERSEDED["effective_count_first"]),
         ("effective_count", SUPERSEDED["effective_count"]),
         ("mitigated_count", MitigatedCount))


def measure_fresh(root: Path, seed: int, n_configs: int, n_scenes: int) -> pd.DataFrame:
    """Directly measured AP of fresh configurations (builder's validation path, new seed)."""
    from scjax.perception import build_table, nn, pipeline

    table = ap_table.load(root)
    prov = table.provenance
    setup = pipeline.Setup.from_dict(prov["setup"])  # the table's own (pose noise included)
    if nn.sha256_file(root / prov["weights_file"]) != prov["model_sha256"]:
        raise SystemExit("weights.npz does not match provenance model_sha256")
    params = nn.load_params(root / prov["weights_file"])
    pc = {k[6:]: v for k, v in params.items() if k.startswith("codec/")}
    pf = {k[7:]: v for k, v in params.items() if k.startswith("fusion/")}
    plan = build_table.BuildPlan(**{**{k: tuple(v) if isinstance(v, list) else v
                                       for k, v in prov["plan"].items()},
                                    "n_validation_configs": n_configs,
                                    "n_validation_scenes": n_scenes})
    alphas = np.asarray(prov["alpha_grid"])
    if seed == prov.get("validation_seed"):
        raise SystemExit(f"--seed {seed} is the builder's validation seed; pick a fresh one")
    configs = build_table.draw_validation_configs(np.random.default_rng(seed), plan, alphas,
                                                  plan.distance_edges_m[-1])
    k_val = jax.random.split(jax.random.PRNGKey(prov["seed"]), 7)[6]
    return build_table.validate(jax.random.fold_in(k_val, seed), table, pf, pc, configs, plan,
                                setup)


def _parse(col):
    return [np.array([float(x) for x in str(s).split()]) for s in col]


def predict_frame(table, val: pd.DataFrame):
    """Re-predict a validation frame's configurations with ``table`` (-> ap50, ap70 [C])."""
    k = ap_table.MAX_COLLABORATORS
    c = len(val)
    fused = np.zeros((c, k), bool)
    arr = {name: np.zeros((c, k)) for name in ("distance_m", "alpha", "latency_ms")}
    arr["alpha"][:] = 1.0
    for name in arr:
        for i, v in enumerate(_parse(val[name])):
            arr[name][i, :len(v)] = v
            fused[i, :len(v)] = True
    return table.predict(fused=fused, **arr)


def n_degraded(val: pd.DataFrame):
    a, t = _parse(val["alpha"]), _parse(val["latency_ms"])
    return np.array([int(((ai < 1) | (ti > 0)).sum()) for ai, ti in zip(a, t, strict=True)])


def score(val: pd.DataFrame, name: str, root: Path) -> dict:
    base = ap_table.load(root)
    out = {}
    nd = n_degraded(val)
    for label, rule in RULES:
        try:
            t = ap_table.from_frame(base.frame, base.provenance, base.path, join_rule=rule)
        except ap_table.TableError as exc:  # e.g. an imported table without probe rows
            print(f"{name:>5} {label:>22}: not applicable ({exc})")
            continue
        p50, p70 = predict_frame(t, val)
        e50, e70 = np.abs(p50 - val.ap50.to_numpy()), np.abs(p70 - val.ap70.to_numpy())
        b50, b70 = (p50 - val.ap50.to_numpy()).mean(), (p70 - val.ap70.to_numpy()).mean()
        by = " ".join(f"{d}:{e50[nd == d].mean():.3f}/{e70[nd == d].mean():.3f}"
                      for d in np.unique(nd))
        print(f"{name:>5} {label:>22}: MAE ap50 {e50.mean():.4f} ap70 {e70.mean():.4f} "
              f"(bias {b50:+.4f} / {b70:+.4f}, max {max(e50.max(), e70.max()):.3f}) "
              f"n={len(val)}; by #degraded {by}")
        out[label] = dict(mae_ap50=float(e50.mean()), mae_ap70=float(e70.mean()),
                         max_abs_error=float(max(e50.max(), e70.max())), n_configs=len(val))
    floor = np.sqrt(2 / np.pi) * max(val.ap50_se.mean(), val.ap70_se.mean())
    print(f"{name:>6} noise floor ~{floor:.4f}")
    out["noise_floor"] = float(floor)
    return out


def _predict_bev(table, val: pd.DataFrame) -> np.ndarray:
    """The table's BEV IoU of a validation frame's configurations ``[C]``."""
    out = []
    for _, r in val.iterrows():
        q = {k: np.array([[float(x) for x in str(r[k]).split()]])
             for k in ("distance_m", "alpha", "latency_ms")}
        out.append(table.predict_bev_iou(fused=np.ones(q["alpha"].shape, bool), **q)[0])
    return np.array(out)


def record(root: Path, fresh: pd.DataFrame, seed: int, n_scenes: int, scores: dict) -> None:
    """Make ``fresh`` the table's reported join error (see the module docstring)."""
    table = ap_table.load(root)
    prov = dict(table.provenance)
    p50, p70 = predict_frame(table, fresh)
    fresh = fresh.assign(pred_ap50=p50, pred_ap70=p70)
    e50, e70 = np.abs(p50 - fresh.ap50.to_numpy()), np.abs(p70 - fresh.ap70.to_numpy())
    if "join_mae_builder_set" not in prov:
        prov["join_mae_builder_set"] = dict(
            file="validation.csv", ap50=prov.get("join_mae_ap50"), ap70=prov.get("join_mae_ap70"),
            max_abs_error=prov.get("join_max_abs_error"), noise_floor=prov.get("join_noise_floor"),
            n_configs=prov.get("join_n_configs"), seed=prov.get("validation_seed"))
    prov.update(
        join_mae=float(max(e50.mean(), e70.mean())), join_mae_ap50=float(e50.mean()),
        join_mae_ap70=float(e70.mean()), join_max_abs_error=float(max(e50.max(), e70.max())),
        join_noise_floor=float(np.sqrt(2 / np.pi) * max(fresh.ap50_se.mean(),
                                                        fresh.ap70_se.mean())),
        join_n_configs=len(fresh),
        join_n_scenes_per_config=n_scenes,
        join_validation_file="validation_fresh.csv", join_validation_seed=seed,
        join_validation_note=(f"join_mae* are the {table.join_rule} rule on validation_fresh.csv "
                              "(benchmarks/perception_join.py --record), configurations never "
                              "seen while the rule was designed"),
        join_mae_other_rules={k: v for k, v in scores.items() if k != "noise_floor"})
    if "bev_iou" in table.metrics and "bev_iou" in fresh:  # the map-view IoU, where measured
        pb = _predict_bev(table, fresh)
        fresh = fresh.assign(pred_bev_iou=pb)
        eb = np.abs(pb - fresh.bev_iou.to_numpy())
        prov["join_mae_builder_set"].setdefault("bev_iou", prov.get("join_mae_bev_iou"))
        prov.update(join_mae_bev_iou=float(eb.mean()), join_max_abs_error_bev_iou=float(eb.max()),
                    join_noise_floor_bev_iou=float(np.sqrt(2 / np.pi)
                                                   * fresh.bev_iou_se.mean()))
        print(f"fresh join MAE bev_iou {eb.mean():.4f}")
    fresh.to_csv(root / "validation_fresh.csv", index=False, float_format="%.5g")
    (root / ap_table.PROVENANCE_FILE).write_text(json.dumps(prov, indent=2, sort_keys=True) + "\n")
    ap_table.load(root)  # the checksum still holds
    print(f"recorded {len(fresh)} fresh configurations in {root}: join_mae "
          f"{prov['join_mae']:.4f} (ap50 {e50.mean():.4f}, ap70 {e70.mean():.4f})")


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--table", default=str(ap_table.default_path()), help="table directory")
    ap.add_argument("--seed", type=int, default=2027, help="fresh validation seed")
    ap.add_argument("--configs", type=int, default=200)
    ap.add_argument("--scenes", type=int, default=256, help="scenes per configuration")
    ap.add_argument("--cache", default=None, help="CSV of the fresh measurement (reused)")
    ap.add_argument("--json", default=None, help="write the scores here")
    ap.add_argument("--record", action="store_true",
                    help="make the fresh set the table's reported join error")
    args = ap.parse_args(argv)
    root = Path(args.table)
    if args.cache and Path(args.cache).is_file():
        fresh = pd.read_csv(args.cache)
    else:
        t0 = time.perf_counter()
        fresh = measure_fresh(root, args.seed, args.configs, args.scenes)
        print(f"measured {len(fresh)} fresh configurations x {args.scenes} scenes "
              f"in {time.perf_counter() - t0:.0f} s (seed {args.seed})")
        if args.cache:
            fresh.to_csv(args.cache, index=False, float_format="%.5g")
    old = pd.read_csv(root / "validation.csv")
    res = dict(builder=score(old, "old", root), fresh=score(fresh, "fresh", root),
               fresh_seed=args.seed)
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    if args.record:
        record(root, fresh, args.seed, args.scenes, res["fresh"])


if __name__ == "__main__":
    main()
