"""Train the perception model and build the AP lookup table (command line and orchestration).

    python -m scjax.perception.build_table --out DIR [--quick] [--seed N]
        [--pose-noise POS_M,YAW_DEG] [--weights FILE] [--ap-convention opencood|global]
    python -m scjax.perception.build_table --table NAME [--out DIR]

``--table NAME`` builds one of the shipped tables (:data:`TABLES`) as it was built: its pose
noise and, for the noisy ones, the trained weights of the shipped ``default`` (OpenCOOD's
robustness protocol), into ``scjax/data/ap_table_<NAME>`` unless ``--out`` says otherwise; a
table already there is replaced only once the new one is whole (built beside it, then
swapped in, its ``README.md`` kept).

Steps (all on synthetic highway scenes, every number measured here):
 1. render a clean training set (ego + 4 random in-range collaborators per scene);
 2. train the modulated-autoencoder codec, record its rate-distortion curve on held-out
    rasters;
 3. train the fusion net on clean random subsets of collaborators;
 4. measure the cells (:mod:`.cells`): baseline (n clean random collaborators, n = 0..4),
    probe (n fused, one of them in a distance bin at budget alpha and data age tau) and
    uniform (all n at the same alpha and tau), every cell in both AP conventions and its
    map-view vehicle IoU (:func:`scjax.perception.evaluate.bev_iou_and_se`);
 5. validate the join rule of :mod:`scjax.ap_table` on held-out configurations of mixed
    quality (:mod:`.validation`), record the MAE (AP@0.5, AP@0.7, BEV IoU);
 6. write ``table.csv``, ``provenance.json`` (:mod:`.provenance`: checksums, seed, grids,
    conventions, pose noise, timings, R-D curve), ``weights.npz``, ``validation.csv``,
    ``rd_curve.csv`` and figures (:mod:`.table_figures`) to DIR.

The latency grid holds every multiple of the 100 ms frame interval up to 1 s, so a whole
number of frames of data age needs no interpolation. ``--pose-noise POS_M,YAW_DEG`` gives
every collaborator a Gaussian localisation error (sd POS_M per axis, YAW_DEG on the
heading) when its raster is placed in the ego frame, as OpenCOOD's ``loc_err`` setting
(0.2, 0.2 is its standard one); with ``--weights`` of a noise-free build that is
OpenCOOD's robustness protocol (a model trained without noise, evaluated with it).

``--quick`` runs the same code on a tiny grid with few scenes and steps (for the tests);
its numbers are not meant to be used.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pandas as pd

from scjax import ap_table, units
from scjax.errors import InputError
from scjax.perception import codec, evaluate, nn, provenance, training
from scjax.perception.cells import CellGroup, measure_group
from scjax.perception.pipeline import Setup
from scjax.perception.sensor import SensorConfig
from scjax.perception.validation import draw_validation_configs, validate

__all__ = ["BuildPlan", "QUICK", "TABLES", "LATENCY_GRID_MS", "alpha_grid", "choose_join_rule",
           "cell_groups", "build", "main", "draw_validation_configs", "validate"]

#: Every multiple of the frame interval up to 1 s, milliseconds.
LATENCY_GRID_MS = tuple(float(round(k * units.FRAME_INTERVAL_S * 1000.0))
                        for k in range(int(round(1.0 / units.FRAME_INTERVAL_S)) + 1))


@dataclasses.dataclass(frozen=True)
class BuildPlan:
    """Sizes of one build (the full default, or the quick test run)."""

    n_train_scenes: int = 1024
    codec_steps: int = 1500
    fusion_steps: int = 1200
    batch: int = 32
    # Scenes per probe / uniform cell group to start with; a group whose cells' standard
    # error (any AP column, either convention, or the BEV IoU) exceeds se_target after them is topped up by
    # top_up scenes at a time, up to max_cell_scenes (the same key stream continued, so the
    # first n_cell_scenes are unchanged). 320 scenes put 183 of 1776 cells at SE 0.010 to
    # 0.012 (the n = 4 probes and the uniform groups); measuring every group at 480 made
    # the build longer than its 45-minute budget on a 2-core CPU.
    n_cell_scenes: int = 320
    se_target: float | None = 0.01
    top_up: int = 160
    max_cell_scenes: int = 640
    n_baseline_scenes: int = 640
    n_values: tuple = (1, 2, 3, 4)
    distance_edges_m: tuple = (0.0, 21.0, 42.0, 63.0, 84.0, 105.0)  # the sampler pool: d_max + d_single
    n_alpha_rungs: int = 4  # lossy budgets between 0 (dropped) and 1 (raw)
    latency_ms: tuple = LATENCY_GRID_MS
    n_validation_configs: int = 100  # the builder's own set; the reported join error comes
    # from a fresh set of 200 drawn after the table is fixed (benchmarks/perception_join.py)
    n_validation_scenes: int = 256
    n_boot: int = 100
    chunk: int = 320


QUICK = BuildPlan(n_train_scenes=64, codec_steps=25, fusion_steps=40, batch=16,
                  n_cell_scenes=32, se_target=None, n_baseline_scenes=32, n_values=(1, 2),
                  distance_edges_m=(0.0, 52.5, 105.0), n_alpha_rungs=2,
                  latency_ms=(0.0, 100.0, 300.0), n_validation_configs=8, n_validation_scenes=32,
                  n_boot=30, chunk=32)


#: The shipped tables and how each is built (``--table NAME``): the collaborators' pose
#: noise (sd per axis in metres, on the heading in degrees) and the shipped table whose
#: trained weights it evaluates (None: it trains its own). ``pose_noise`` is OpenCOOD's
#: standard setting; ``pose_noise_strong`` the largest error CoAlign evaluates.
TABLES = {
    "default": dict(pose_noise=(0.0, 0.0), weights_of=None),
    "pose_noise": dict(pose_noise=(0.2, 0.2), weights_of="default"),
    "pose_noise_strong": dict(pose_noise=(0.6, 0.6), weights_of="default"),
}


def choose_join_rule(frame: pd.DataFrame) -> str:
    """The join rule a new table records: ``mitigated_count`` (the best-validated rule, see
    :mod:`scjax.ap_table`) when the clean baselines rise with every added collaborator, as
    the count rules read a collaborator as a point on the baseline curve, and the probe
    cells cover n = 1..N; ``effective_count`` when they rise but rows are missing; else (a
    noisy small table) ``second_order``, which needs no monotone baseline. The BEV IoU,
    where measured, is joined by the same rule, so its baselines must rise too."""
    base = frame[frame["role"] == "baseline"].sort_values("n_collaborators")
    cols = ("ap50", "ap70", "bev_iou") if "bev_iou" in frame else ("ap50", "ap70")
    rising = all((np.diff(base[col].to_numpy(float)) > 0).all() for col in cols)
    if not rising or len(base) < 2:
        return "second_order"
    probe_n = np.unique(frame.loc[frame["role"] == "probe", "n_collaborators"].astype(int))
    if not len(probe_n):
        probe_n = base["n_collaborators"].astype(int).to_numpy()[1:]
    return ("mitigated_count" if np.array_equal(probe_n, np.arange(1, len(probe_n) + 1))
            else "effective_count")


def _log(msg):
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def alpha_grid(rd: list[dict], n_rungs: int) -> np.ndarray:
    """Budgets: 0 (nothing fits), up to n_rungs lossy budgets, 0.99 and 1 (raw).

    A lossy budget is a rung's mean alpha plus two standard deviations, so nearly every
    frame fits that rung; rungs that carry almost nothing (mean alpha < 1e-3) are skipped.
    0.99 is measured too: every budget above the top rung sends the top rung, so the AP is
    flat from there to 0.99 and only the raw raster (alpha = 1) is lossless.
    """
    usable = [r for r in rd if r["alpha"] >= 1e-3]
    if not usable:
        return np.array([0.0, 1.0])
    pick = np.unique(np.round(np.linspace(0, len(usable) - 1, n_rungs)).astype(int))
    budgets = [min(usable[i]["alpha"] + 2 * usable[i]["alpha_sd"], 0.99) for i in pick]
    return np.unique(np.concatenate([[0.0], np.round(budgets, 4), [0.99, 1.0]]))


def cell_groups(plan: BuildPlan) -> list[CellGroup]:
    """Every group of cells a build measures, in build order (baseline, probe, uniform)."""
    groups = [CellGroup.baseline(n, plan.n_baseline_scenes)
              for n in range(max(plan.n_values) + 1)]
    edges = plan.distance_edges_m
    groups += [CellGroup.probe(n, plan.n_cell_scenes, lo, hi) for n in plan.n_values
               for lo, hi in zip(edges[:-1], edges[1:], strict=True)]
    groups += [CellGroup.uniform(n, plan.n_cell_scenes) for n in plan.n_values if n >= 2]
    return groups


def _summary(rows, group):
    clean = [r for r in rows if r["alpha"] == 1.0 and r["latency_ms"] == 0.0][0]
    worst = min(rows, key=lambda r: r["ap50"])
    where = (f" d=[{group.distance_m[0]:.0f},{group.distance_m[1]:.0f})"
             if group.distance_m else "")
    return (f"{group.role} n={group.n}{where}: clean ap50 {clean['ap50']:.3f} ap70 "
            f"{clean['ap70']:.3f} (se {clean['ap50_se']:.3f}), lowest ap50 {worst['ap50']:.3f}")


def _split(params):
    pc = {k[6:]: v for k, v in params.items() if k.startswith("codec/")}
    pf = {k[7:]: v for k, v in params.items() if k.startswith("fusion/")}
    return pc, pf


def build(out_dir, *, quick: bool = False, seed: int = 0, plan: BuildPlan | None = None,
          setup: Setup = Setup(), figures: bool = True, weights: str | None = None,
          reuse_cells: str | None = None, validation_seed: int | None = None,
          reuse_fusion: str | None = None, convention: str = "opencood") -> dict:
    """Run the whole build; returns the provenance written beside the table.

    ``weights``: reuse a ``weights.npz`` of an earlier build instead of training (with a
    ``setup`` that differs only in the pose noise, the robustness protocol);
    ``reuse_cells``: with those weights, take the baseline and probe cells from that
    build's ``table.csv`` and measure only the rest (recorded in the provenance);
    ``reuse_fusion``: take only the fusion net from that ``weights.npz`` (it is trained on
    clean rasters, independent of the codec) and train the codec. ``convention``: the AP
    convention of the table's ``ap30`` .. ``ap70`` columns (both are always measured).
    """
    if convention not in evaluate.CONVENTIONS:
        raise InputError(f"convention must be one of {list(evaluate.CONVENTIONS)}, "
                         f"got {convention!r}")
    plan = plan or (QUICK if quick else BuildPlan())
    if reuse_cells is not None:  # before any work
        cols = pd.read_csv(Path(reuse_cells), nrows=0).columns
        if not set(ap_table.BEV_COLUMNS) <= set(cols):
            raise InputError(f"--reuse-cells {reuse_cells}: its cells have no "
                             f"{'/'.join(ap_table.BEV_COLUMNS)} (measured before the BEV "
                             "IoU); measure them again (leave out --reuse-cells)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    commit = provenance.git_commit()  # the code that runs: the commit checked out at the start
    timings = {}
    key = jax.random.PRNGKey(seed)
    k_data, k_hold, k_codec, k_fusion, k_base, k_probe, k_val = jax.random.split(key, 7)

    _log(f"rendering {plan.n_train_scenes if weights is None else 0} training scenes")
    data, timings["render_train_s"] = training.timed(
        training.make_clean_set, k_data, plan.n_train_scenes if weights is None else 1,
        setup=setup, chunk=plan.chunk)
    hold = training.make_clean_set(k_hold, min(plan.chunk, 128), setup=setup, chunk=plan.chunk)

    h_codec = h_fusion = []
    timings["train_codec_s"] = timings["train_fusion_s"] = 0.0
    if weights is not None:
        pc, pf = _split(nn.load_params(weights))
        _log(f"reusing trained weights {weights}")
    else:
        if reuse_fusion is not None:
            pf = _split(nn.load_params(reuse_fusion))[1]
            _log(f"reusing the fusion net of {reuse_fusion}")
        (pc, h_codec), timings["train_codec_s"] = training.timed(
            training.train_codec, k_codec, data, steps=plan.codec_steps, batch=plan.batch,
            setup=setup, log=_log)
    x_hold = training.to_float(hold["collab"].reshape((-1,) + hold["collab"].shape[2:]))
    rd = codec.rate_distortion(pc, x_hold, cfg=setup.codec)
    for r in rd:
        _log(f"codec rung log10(lambda)={r['log10_lambda']:.2f}: alpha {r['alpha']:.4f} "
             f"PSNR {r['psnr_db']:.2f} dB")
    if weights is None and reuse_fusion is None:
        (pf, h_fusion), timings["train_fusion_s"] = training.timed(
            training.train_fusion, k_fusion, data, steps=plan.fusion_steps, batch=plan.batch,
            setup=setup, log=_log)
    params = {**{"codec/" + k: v for k, v in pc.items()},
              **{"fusion/" + k: v for k, v in pf.items()}}
    model_sha = nn.save_params(out / "weights.npz", params)
    _log(f"weights {out / 'weights.npz'} sha256 {model_sha}")
    del data

    alphas = alpha_grid(rd, plan.n_alpha_rungs)
    _log(f"alpha grid {alphas.tolist()}, latency grid {list(plan.latency_ms)} ms")
    groups = cell_groups(plan)
    t0 = time.perf_counter()
    rows = []
    if reuse_cells is not None:
        old = pd.read_csv(Path(reuse_cells))
        rows = old[old.role.isin(["baseline", "probe"])].to_dict("records")
        if not np.allclose(np.sort(old[old.role == "probe"].alpha.unique()), alphas, atol=1e-4):
            raise InputError(f"--reuse-cells {reuse_cells}: alpha grid differs from this codec's")
        _log(f"reusing {len(rows)} baseline/probe cells of {reuse_cells}")
        groups = [g for g in groups if g.role == "uniform"]
    group_keys = {"baseline": k_base, "probe": k_probe,
                  "uniform": jax.random.fold_in(k_probe, 7919)}
    for gi, g in enumerate(groups):
        t_g = time.perf_counter()
        new = measure_group(jax.random.fold_in(group_keys[g.role], gi), g, pf, pc, alphas,
                            plan.latency_ms, setup=setup, chunk=plan.chunk, n_boot=plan.n_boot,
                            convention=convention, se_target=plan.se_target,
                            top_up=plan.top_up,
                            max_scenes=max(plan.max_cell_scenes, g.n_scenes))
        rows += new
        _log(f"{_summary(new, g)} [{len(new)} cells, {new[0]['n_scenes']} scenes, "
             f"{time.perf_counter() - t_g:.0f} s]")
    timings["measure_cells_s"] = time.perf_counter() - t0
    frame = pd.DataFrame(rows)
    # scenes measured: every group's first row carries its count (top-ups included)
    n_scenes = int(frame.groupby(["role", "n_collaborators", "distance_lo_m"], dropna=False)
                   ["n_scenes"].first().sum())

    prov = provenance.build_provenance(
        frame=frame, plan=plan, setup=setup, seed=seed, quick=quick, commit=commit,
        model_sha=model_sha, alphas=alphas, rd=rd, join_rule=choose_join_rule(frame),
        n_scenes=n_scenes, convention=convention,
        history=dict(codec=h_codec, fusion=h_fusion),
        reused=dict(
            weights_reused=weights is not None,
            weights_reused_from=(dict(file=str(weights), sha256=nn.sha256_file(weights))
                                 if weights else None),
            fusion_reused_from=(nn.sha256_file(reuse_fusion) if reuse_fusion else None),
            cells_reused_from=(ap_table.sha256_of(reuse_cells) if reuse_cells else None)))
    table = ap_table.from_frame(frame, prov, out / ap_table.TABLE_FILE)

    t0 = time.perf_counter()
    v_seed = seed + 1 if validation_seed is None else validation_seed
    configs = draw_validation_configs(np.random.default_rng(v_seed), plan, alphas,
                                      plan.distance_edges_m[-1])
    val = validate(jax.random.fold_in(k_val, v_seed), table, pf, pc, configs, plan, setup,
                   convention=convention)
    timings["validate_s"] = time.perf_counter() - t0
    err50 = np.abs(val.pred_ap50 - val.ap50)
    err70 = np.abs(val.pred_ap70 - val.ap70)
    err_bev = np.abs(val.pred_bev_iou - val.bev_iou)
    prov.update(
        join_mae_bev_iou=float(err_bev.mean()), join_max_abs_error_bev_iou=float(err_bev.max()),
        join_noise_floor_bev_iou=float(np.sqrt(2 / np.pi) * val.bev_iou_se.mean()))
    prov.update(
        join_mae=float(max(err50.mean(), err70.mean())),
        join_mae_ap50=float(err50.mean()), join_mae_ap70=float(err70.mean()),
        join_max_abs_error=float(max(err50.max(), err70.max())), validation_seed=v_seed,
        join_n_configs=len(val), join_n_scenes_per_config=plan.n_validation_scenes,
        # MAE that measurement noise alone would give, sqrt(2 / pi) * mean SE (normal errors)
        join_noise_floor=float(np.sqrt(2 / np.pi) * max(val.ap50_se.mean(), val.ap70_se.mean())),
    )
    _log(f"join rule MAE ({convention}): ap50 {err50.mean():.4f}, ap70 {err70.mean():.4f}, "
         f"bev_iou {err_bev.mean():.4f} over {len(val)} configs (noise floor "
         f"~{prov['join_noise_floor']:.4f}, bev_iou ~{prov['join_noise_floor_bev_iou']:.4f})")
    val.to_csv(out / "validation.csv", index=False, float_format="%.5g")
    pd.DataFrame(rd).to_csv(out / "rd_curve.csv", index=False, float_format="%.6g")
    timings["total_s"] = time.perf_counter() - t_start
    prov["timings_s"] = timings
    ap_table.write(frame, prov, out)
    if figures:
        from scjax.perception import table_figures

        table_figures.draw(out, frame, rd, val, dict(codec=h_codec, fusion=h_fusion))
    _log(f"wrote {out / ap_table.TABLE_FILE} ({len(frame)} cells) in {timings['total_s']:.0f} s")
    return json.loads((out / ap_table.PROVENANCE_FILE).read_text())


def _pose_noise(text: str) -> tuple[float, float]:
    try:
        pos, yaw = (float(x) for x in text.split(","))
    except ValueError:
        raise InputError(f"--pose-noise must be POS_M,YAW_DEG (two numbers), got {text!r}") \
            from None
    if not (np.isfinite(pos) and np.isfinite(yaw) and pos >= 0 and yaw >= 0):
        raise InputError(f"--pose-noise must be two finite numbers >= 0, got {text!r}")
    return pos, yaw


def _apply_recipe(args) -> None:
    """Fill ``args`` from ``--table`` (:data:`TABLES`); without it, ``--out`` is required.

    Raises:
        InputError: ``--out`` missing, or ``--table`` with a ``--pose-noise`` other than
            the table's (one line).
    """
    if args.table is None:
        if args.out is None:
            raise InputError("--out DIR is required (or --table NAME, one of "
                             f"{', '.join(TABLES)})")
        args.pose_noise = "0,0" if args.pose_noise is None else args.pose_noise
        return
    recipe = TABLES[args.table]
    want = ",".join(f"{x:g}" for x in recipe["pose_noise"])
    if args.pose_noise is not None and _pose_noise(args.pose_noise) != recipe["pose_noise"]:
        raise InputError(f"--pose-noise {args.pose_noise}: --table {args.table} is built with "
                         f"{want}; leave out one of them")
    args.pose_noise = want
    if args.out is None:
        args.out = str(ap_table.named_path(args.table))
    if recipe["weights_of"] is not None and args.weights is None:
        args.weights = str(ap_table.named_path(recipe["weights_of"]) / "weights.npz")


def _swap_in(new: Path, old: Path) -> None:
    """Replace the table directory ``old`` by the freshly built ``new``, keeping ``old``'s
    hand-written ``README.md`` (its numbers are then to be regenerated); everything else of
    the old table (its fresh validation, the benchmarks' figures) goes with it."""
    readme = old / "README.md"
    if readme.is_file() and not (new / "README.md").exists():
        shutil.copy2(readme, new / "README.md")
    aside = old.with_name(f".{old.name}.old")
    shutil.rmtree(aside, ignore_errors=True)
    os.replace(old, aside)
    os.replace(new, old)
    shutil.rmtree(aside, ignore_errors=True)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m scjax.perception.build_table",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=None,
                    help="output directory (with --table: default scjax/data/ap_table_NAME)")
    ap.add_argument("--table", default=None, choices=tuple(TABLES),
                    help="build a shipped table as it was built: its pose noise and, for "
                         "the noisy ones, the shipped default's weights")
    ap.add_argument("--quick", action="store_true", help="tiny build for tests")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--weights", default=None,
                    help="reuse trained weights.npz (no training; e.g. a noise-free model "
                         "evaluated with --pose-noise)")
    ap.add_argument("--reuse-cells", default=None,
                    help="with --weights: take baseline/probe cells from this table.csv")
    ap.add_argument("--reuse-fusion", default=None,
                    help="take the fusion net from this weights.npz, train the codec")
    ap.add_argument("--validation-seed", type=int, default=None,
                    help="seed of the held-out configurations (default: seed + 1)")
    ap.add_argument("--pose-noise", default=None, metavar="POS_M,YAW_DEG",
                    help="collaborators' localisation error: Gaussian sd per axis in metres "
                         "and on the heading in degrees, applied when a collaborator's "
                         "raster is placed in the ego frame (OpenCOOD's standard robustness "
                         "setting: 0.2,0.2; default 0,0: exact poses)")
    ap.add_argument("--ap-convention", default="opencood", choices=evaluate.CONVENTIONS,
                    help="AP convention of the table's ap30/ap50/ap70 columns (both are "
                         "measured): opencood = per-frame score order, frames concatenated "
                         "(OpenCOOD's default); global = sorted across frames")
    args = ap.parse_args(argv)
    try:
        _apply_recipe(args)
        pos, yaw = _pose_noise(args.pose_noise)
        setup = Setup(sensor=SensorConfig(pose_sigma_m=pos, pose_yaw_sigma_deg=yaw))
        for name in ("weights", "reuse_cells", "reuse_fusion"):
            path = getattr(args, name)
            if path is not None and not Path(path).is_file():
                raise InputError(f"--{name.replace('_', '-')}: no file {path}")
        final = Path(args.out)
        # a table rebuilt in place is built beside it and swapped in whole at the end
        staged = args.table is not None and (final / ap_table.TABLE_FILE).is_file()
        work = final.with_name(f".{final.name}.partial") if staged else final
        if staged:
            shutil.rmtree(work, ignore_errors=True)
        build(work, quick=args.quick, seed=args.seed, figures=not args.no_figures,
              weights=args.weights, reuse_cells=args.reuse_cells,
              validation_seed=args.validation_seed, reuse_fusion=args.reuse_fusion,
              setup=setup, convention=args.ap_convention)
        if staged:
            _swap_in(work, final)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
