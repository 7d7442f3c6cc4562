"""Train the perception model and build the AP lookup table.

    python -m scjax.perception.build_table --out DIR [--quick] [--seed N]

Steps (all on synthetic highway scenes, every number measured here):
 1. render a clean training set (ego + 4 random in-range collaborators per scene);
 2. train the modulated-autoencoder codec, record its rate-distortion curve on held-out
    rasters;
 3. train the fusion net on clean random subsets of collaborators;
 4. measure the baseline cells (n clean random collaborators, n = 0..4) and the probe
    cells (n fused, one of them in a distance bin at budget alpha and data age tau);
 5. validate the join rule of :mod:`scjax.ap_table` on held-out configurations of mixed
    quality (each collaborator its own distance, alpha and age), record the MAE;
 6. write ``table.csv``, ``provenance.json`` (checksums, seed, grids, timings, R-D curve),
    ``weights.npz``, ``validation.csv``, ``rd_curve.csv`` and figures to DIR.

``--quick`` runs the same code on a tiny grid with few scenes and steps (for the tests);
its numbers are not meant to be used.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

import scjax
from scjax import ap_table
from scjax.perception import codec, nn, pipeline, training
from scjax.perception.pipeline import Setup


@dataclasses.dataclass(frozen=True)
class BuildPlan:
    """Sizes of one build (the full default, or the quick test run)."""

    n_train_scenes: int = 1024
    codec_steps: int = 1500
    fusion_steps: int = 1200
    batch: int = 32
    n_cell_scenes: int = 480
    n_baseline_scenes: int = 640
    n_values: tuple = (1, 2, 3, 4)
    distance_edges_m: tuple = (0.0, 21.0, 42.0, 63.0, 84.0, 105.0)  # the sampler pool: d_max + d_single
    n_alpha_rungs: int = 4  # lossy budgets between 0 (dropped) and 1 (raw)
    latency_ms: tuple = (0.0, 100.0, 200.0, 400.0, 1000.0)
    n_validation_configs: int = 200
    n_validation_scenes: int = 256
    n_boot: int = 100
    chunk: int = 320


QUICK = BuildPlan(n_train_scenes=64, codec_steps=25, fusion_steps=40, batch=16,
                  n_cell_scenes=32, n_baseline_scenes=32, n_values=(1, 2),
                  distance_edges_m=(0.0, 52.5, 105.0), n_alpha_rungs=2,
                  latency_ms=(0.0, 300.0), n_validation_configs=8, n_validation_scenes=32,
                  n_boot=30, chunk=32)


def choose_join_rule(frame: pd.DataFrame) -> str:
    """The join rule a new table records: ``mitigated_count`` (the best-validated rule, see
    :mod:`scjax.ap_table`) when the clean baselines rise with every added collaborator, as
    the count rules read a collaborator as a point on the baseline curve, and the probe
    cells cover n = 1..N; ``effective_count`` when they rise but rows are missing; else (a
    noisy small table) ``second_order``, which needs no monotone baseline."""
    base = frame[frame["role"] == "baseline"].sort_values("n_collaborators")
    rising = all((np.diff(base[col].to_numpy(float)) > 0).all() for col in ("ap50", "ap70"))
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


def measure_baselines(key, pf, plan: BuildPlan, setup: Setup):
    rows = []
    for n in range(0, max(plan.n_values) + 1):
        key, k = jax.random.split(key)
        tps, scs, ngts, dists = [], [], [], []
        for i in range(0, plan.n_baseline_scenes, plan.chunk):
            k, ks, ke, *kc = jax.random.split(k, 3 + max(n, 1))
            s = min(plan.chunk, plan.n_baseline_scenes - i)
            sb = pipeline.draw_scenes(ks, s, np.full((s, n), np.nan), setup=setup)
            ego = pipeline.render_ego(ke, sb, setup)
            col = (jnp.stack([pipeline.render_collaborator(kc[j], sb, j, 0.0, setup)
                              for j in range(n)], axis=1) if n else jnp.zeros((s, 0) + ego.shape[1:]))
            tp, sc, ng = pipeline.detect_and_match(pf, ego, col, jnp.ones((s, n), bool),
                                                   sb.gt_boxes, sb.gt_mask, setup=setup)
            tps.append(tp), scs.append(sc), ngts.append(ng), dists.append(sb.collab_distance_m)
        summ = pipeline.ap_summary(np.concatenate(tps, 1), np.concatenate(scs),
                                   np.concatenate(ngts), n_boot=plan.n_boot)
        d = np.concatenate(dists)
        rows.append(dict(role="baseline", n_collaborators=n, distance_lo_m=np.nan,
                         distance_hi_m=np.nan, distance_mean_m=float(d.mean()) if n else np.nan,
                         alpha=1.0, alpha_used=1.0, delivered=1.0, latency_ms=0.0,
                         n_scenes=plan.n_baseline_scenes,
                         n_gt=int(np.concatenate(ngts).sum()), **summ))
        _log(f"baseline n={n}: ap50 {summ['ap50']:.3f} ap70 {summ['ap70']:.3f} "
             f"(se {summ['ap50_se']:.3f})")
    return rows


def measure_probe_group(key, pf, pc, n, d_lo, d_hi, alphas, plan: BuildPlan, setup: Setup):
    """All (alpha, latency) probe cells of one (n, distance bin) on common scenes."""
    s = plan.n_cell_scenes
    k_d, k_s, k_e, k_p, *k_o = jax.random.split(key, 4 + n)
    tgt = np.full((s, n), np.nan)
    tgt[:, 0] = np.asarray(jax.random.uniform(k_d, (s,), minval=d_lo, maxval=d_hi))
    sb = pipeline.draw_scenes(k_s, s, tgt, setup=setup, sort=False)
    dist = sb.collab_distance_m[:, 0]
    ego = pipeline.render_ego(k_e, sb, setup)
    others = [pipeline.render_collaborator(k_o[j], sb, j, 0.0, setup) for j in range(1, n)]
    rows = []
    for lat in plan.latency_ms:
        probe = pipeline.render_collaborator(k_p, sb, 0, lat / 1000.0, setup)
        rec, delivered, used = codec.rate_controlled(pc, probe, alphas, cfg=setup.codec)
        for ai, a in enumerate(alphas):
            col = jnp.stack([rec[ai]] + others, axis=1)
            mask = jnp.concatenate([delivered[ai][:, None], jnp.ones((s, n - 1), bool)], axis=1)
            tp, sc, ng = pipeline.detect_and_match(pf, ego, col, mask, sb.gt_boxes, sb.gt_mask,
                                                   setup=setup)
            summ = pipeline.ap_summary(tp, sc, ng, n_boot=plan.n_boot)
            rows.append(dict(role="probe", n_collaborators=n, distance_lo_m=d_lo,
                             distance_hi_m=d_hi, distance_mean_m=float(dist.mean()),
                             alpha=float(a), alpha_used=float(np.mean(used[ai])),
                             delivered=float(np.mean(delivered[ai])), latency_ms=float(lat),
                             n_scenes=s, n_gt=int(ng.sum()), **summ))
    return rows


def measure_uniform_group(key, pf, pc, n, alphas, plan: BuildPlan, setup: Setup):
    """Cells with all n fused collaborators (random distances) at the same (alpha, latency).

    They measure how harms compound when several collaborators are degraded together, the
    second-order term of the join rule.
    """
    s = plan.n_cell_scenes
    k_s, k_e, *k_c = jax.random.split(key, 2 + n)
    sb = pipeline.draw_scenes(k_s, s, np.full((s, n), np.nan), setup=setup)
    ego = pipeline.render_ego(k_e, sb, setup)
    rows = []
    for lat in plan.latency_ms:
        recs, delivs, useds = [], [], []
        for j in range(n):
            r = pipeline.render_collaborator(k_c[j], sb, j, lat / 1000.0, setup)
            rec, deliv, used = codec.rate_controlled(pc, r, alphas, cfg=setup.codec)
            recs.append(rec), delivs.append(deliv), useds.append(used)
        for ai, a in enumerate(alphas):
            col = jnp.stack([r[ai] for r in recs], axis=1)
            mask = jnp.stack([d[ai] for d in delivs], axis=1)
            tp, sc, ng = pipeline.detect_and_match(pf, ego, col, mask, sb.gt_boxes, sb.gt_mask,
                                                   setup=setup)
            summ = pipeline.ap_summary(tp, sc, ng, n_boot=plan.n_boot)
            rows.append(dict(role="uniform", n_collaborators=n, distance_lo_m=np.nan,
                             distance_hi_m=np.nan,
                             distance_mean_m=float(sb.collab_distance_m.mean()),
                             alpha=float(a), alpha_used=float(np.mean([u[ai] for u in useds])),
                             delivered=float(np.mean([d[ai] for d in delivs])),
                             latency_ms=float(lat), n_scenes=s, n_gt=int(ng.sum()), **summ))
    clean = [r for r in rows if r["alpha"] == 1.0 and r["latency_ms"] == 0.0][0]
    worst = min(rows, key=lambda r: r["ap50"])
    _log(f"uniform n={n}: clean ap50 {clean['ap50']:.3f}, lowest {worst['ap50']:.3f} at alpha "
         f"{worst['alpha']}, {worst['latency_ms']:.0f} ms")
    return rows


def draw_validation_configs(rng, plan: BuildPlan, alphas, d_max):
    """Mixed-quality configurations: each collaborator its own distance, alpha and age."""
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


def validate(key, table, pf, pc, configs, plan: BuildPlan, setup: Setup):
    """Directly measured vs predicted AP for every configuration (per-scene configs, batched)."""
    s_v = plan.n_validation_scenes
    k_max = max(plan.n_values)
    n_tot = len(configs) * s_v
    tgt = np.full((n_tot, k_max), np.nan)
    alpha = np.ones((n_tot, k_max))
    lat = np.zeros((n_tot, k_max))
    fused = np.zeros((n_tot, k_max), bool)
    for c, cfg in enumerate(configs):
        sl = slice(c * s_v, (c + 1) * s_v)
        n = cfg["n"]
        tgt[sl, :n] = cfg["distance_m"]
        alpha[sl, :n], lat[sl, :n], fused[sl, :n] = cfg["alpha"], cfg["latency_ms"], True
    tps, scs, ngts, dists = [], [], [], []
    for i in range(0, n_tot, plan.chunk):
        sl = slice(i, min(i + plan.chunk, n_tot))
        s = sl.stop - sl.start
        key, ks, ke, *kc = jax.random.split(key, 3 + k_max)
        t = np.where(fused[sl], tgt[sl], np.nan)
        sb = pipeline.draw_scenes(ks, s, t, setup=setup, sort=False)
        ego = pipeline.render_ego(ke, sb, setup)
        cols, masks = [], []
        for j in range(k_max):
            r = pipeline.render_collaborator(kc[j], sb, j, lat[sl, j] / 1000.0, setup)
            rec, deliv, _ = codec.rate_controlled_per_frame(pc, r, alpha[sl, j], cfg=setup.codec)
            cols.append(rec)
            masks.append(deliv & fused[sl, j])
        tp, sc, ng = pipeline.detect_and_match(pf, ego, jnp.stack(cols, 1), jnp.stack(masks, 1),
                                               sb.gt_boxes, sb.gt_mask, setup=setup)
        tps.append(tp), scs.append(sc), ngts.append(ng), dists.append(sb.collab_distance_m)
    tp, sc, ng, dist = (np.concatenate(tps, 1), np.concatenate(scs), np.concatenate(ngts),
                        np.concatenate(dists))
    rows = []
    for c, cfg in enumerate(configs):
        sl = slice(c * s_v, (c + 1) * s_v)
        meas = pipeline.ap_summary(tp[:, sl], sc[sl], ng[sl], n_boot=plan.n_boot)
        n = cfg["n"]
        d_mean = np.where(fused[sl], dist[sl], 0.0).mean(axis=0)
        q_fused = fused[sl][:1]
        p50, p70 = table.predict(fused=q_fused, alpha=alpha[sl][:1], latency_ms=lat[sl][:1],
                                 distance_m=d_mean[None], clamp_latency=False)
        rows.append(dict(config=c, n_collaborators=n,
                         distance_m=" ".join(f"{x:.1f}" for x in d_mean[:n]),
                         alpha=" ".join(f"{x:.4f}" for x in cfg["alpha"]),
                         latency_ms=" ".join(f"{x:.0f}" for x in cfg["latency_ms"]),
                         ap50=meas["ap50"], ap50_se=meas["ap50_se"], ap70=meas["ap70"],
                         ap70_se=meas["ap70_se"], pred_ap50=float(p50[0]),
                         pred_ap70=float(p70[0])))
    return pd.DataFrame(rows)


def _git_commit():
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).resolve().parent, timeout=5).stdout.strip()
    except Exception:  # noqa: BLE001 - provenance only; the build does not need git
        return ""


def _figures(out: Path, frame, rd, val, hist):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot([r["alpha"] for r in rd], [r["psnr_db"] for r in rd], "o-")
    ax.set_xlabel("alpha (compressed / raw bits)")
    ax.set_ylabel("PSNR of the raster (dB)")
    ax.set_title("codec rate-distortion")
    fig.tight_layout()
    fig.savefig(fig_dir / "rd_curve.png", dpi=90)
    plt.close(fig)

    probe = frame[frame.role == "probe"]
    base = frame[frame.role == "baseline"]
    fig, axs = plt.subplots(1, 3, figsize=(12, 3.2))
    axs[0].errorbar(base.n_collaborators, base.ap50, base.ap50_se, fmt="o-", label="AP@0.5")
    axs[0].errorbar(base.n_collaborators, base.ap70, base.ap70_se, fmt="s-", label="AP@0.7")
    axs[0].set_xlabel("clean collaborators fused")
    axs[0].legend()
    for lat, g in probe[probe.n_collaborators == probe.n_collaborators.min()].groupby("latency_ms"):
        m = g.groupby("alpha").ap50.mean()
        axs[1].plot(m.index, m.values, "o-", label=f"{lat:.0f} ms")
    axs[1].set_xscale("symlog", linthresh=0.01)
    axs[1].set_xlabel("probe alpha")
    axs[1].set_ylabel("AP@0.5 (n = min, mean over distance)")
    axs[1].legend(fontsize=7)
    axs[2].errorbar(val.ap50, val.pred_ap50, xerr=val.ap50_se, fmt=".", alpha=0.6, label="AP@0.5")
    axs[2].errorbar(val.ap70, val.pred_ap70, xerr=val.ap70_se, fmt=".", alpha=0.6, label="AP@0.7")
    lim = [min(val.ap70.min(), val.pred_ap70.min()) - 0.02, max(val.ap50.max(), 1e-3) + 0.02]
    axs[2].plot(lim, lim, "k--", lw=0.8)
    axs[2].set_xlabel("measured AP")
    axs[2].set_ylabel("predicted AP (join rule)")
    axs[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(fig_dir / "table_build.png", dpi=90)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(4, 3))
    for name, h in hist.items():
        ax.plot([x[0] for x in h], [x[1] for x in h], "o-", label=name)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("training loss")
    ax.legend()
    fig.tight_layout()
    fig.savefig(fig_dir / "training.png", dpi=90)
    plt.close(fig)


def build(out_dir, *, quick: bool = False, seed: int = 0, plan: BuildPlan | None = None,
          setup: Setup = Setup(), figures: bool = True, weights: str | None = None,
          reuse_cells: str | None = None, validation_seed: int | None = None,
          reuse_fusion: str | None = None) -> dict:
    """Run the whole build; returns the provenance written beside the table.

    ``weights``: reuse a ``weights.npz`` of an earlier build (same setup) instead of
    training; ``reuse_cells``: with those weights, take the baseline and probe cells from
    that build's ``table.csv`` and measure only the rest (recorded in the provenance);
    ``reuse_fusion``: take only the fusion net from that ``weights.npz`` (it is trained on
    clean rasters, independent of the codec) and train the codec.
    """
    plan = plan or (QUICK if quick else BuildPlan())
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    commit = _git_commit()  # the code that runs: the commit checked out at the start
    timings = {}
    key = jax.random.PRNGKey(seed)
    k_data, k_hold, k_codec, k_fusion, k_base, k_probe, k_val = jax.random.split(key, 7)

    _log(f"rendering {plan.n_train_scenes if weights is None else 0} training scenes")
    data, timings["render_train_s"] = training.timed(
        training.make_clean_set, k_data, plan.n_train_scenes if weights is None else 1,
        setup=setup, chunk=plan.chunk)
    hold = training.make_clean_set(k_hold, min(plan.chunk, 128), setup=setup, chunk=plan.chunk)

    if reuse_fusion is not None:
        loaded = nn.load_params(reuse_fusion)
        pf = {k[7:]: v for k, v in loaded.items() if k.startswith("fusion/")}
        h_fusion = []
        timings["train_fusion_s"] = 0.0
        _log(f"reusing the fusion net of {reuse_fusion}")
    if weights is not None:
        loaded = nn.load_params(weights)
        pc = {k[6:]: v for k, v in loaded.items() if k.startswith("codec/")}
        pf = {k[7:]: v for k, v in loaded.items() if k.startswith("fusion/")}
        h_codec = h_fusion = []
        timings["train_codec_s"] = timings["train_fusion_s"] = 0.0
        _log(f"reusing trained weights {weights}")
    else:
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
    edges = plan.distance_edges_m
    n_groups = len(plan.n_values) * (len(edges) - 1)
    t0 = time.perf_counter()
    if reuse_cells is not None:
        old = pd.read_csv(Path(reuse_cells))
        rows = old[old.role.isin(["baseline", "probe"])].to_dict("records")
        if not np.allclose(np.sort(old[old.role == "probe"].alpha.unique()), alphas, atol=1e-4):
            raise ValueError(f"--reuse-cells {reuse_cells}: alpha grid differs from this codec's")
        _log(f"reusing {len(rows)} baseline/probe cells of {reuse_cells}")
    else:
        rows = measure_baselines(k_base, pf, plan, setup)
        keys = jax.random.split(k_probe, n_groups)
        g = 0
        for n in plan.n_values:
            for d_lo, d_hi in zip(edges[:-1], edges[1:], strict=True):
                rows += measure_probe_group(keys[g], pf, pc, n, d_lo, d_hi, alphas, plan, setup)
                g += 1
                clean = rows[-len(alphas) * len(plan.latency_ms):]
                best = [r for r in clean if r["alpha"] == 1.0 and r["latency_ms"] == 0.0][0]
                _log(f"probe n={n} d=[{d_lo:.0f},{d_hi:.0f}): clean ap50 {best['ap50']:.3f}")
    k_uni = jax.random.fold_in(k_probe, 7919)
    for n in plan.n_values:
        if n >= 2:
            rows += measure_uniform_group(jax.random.fold_in(k_uni, n), pf, pc, n, alphas, plan,
                                          setup)
    timings["measure_cells_s"] = time.perf_counter() - t0
    frame = pd.DataFrame(rows)
    n_uniform = sum(1 for n in plan.n_values if n >= 2)
    n_scenes = int(plan.n_baseline_scenes * (max(plan.n_values) + 1)
                   + plan.n_cell_scenes * (n_groups + n_uniform))

    prov = dict(
        join_rule=choose_join_rule(frame), seed=seed, model_sha256=model_sha, n_scenes=n_scenes,
        n_scenes_per_cell=plan.n_cell_scenes, n_scenes_per_baseline=plan.n_baseline_scenes,
        code_version=f"scjax {scjax.__version__} (git {commit or 'unknown'})",
        date=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        quick=bool(quick), plan=dataclasses.asdict(plan), setup=setup.as_dict(),
        alpha_grid=alphas.tolist(), latency_grid_ms=list(plan.latency_ms),
        distance_edges_m=list(edges), rd_curve=rd, weights_file="weights.npz",
        jax_version=jax.__version__, backend=jax.default_backend(),
        max_cell_se=dict(ap50=float(frame.ap50_se.max()), ap70=float(frame.ap70_se.max())),
        training_history=dict(codec=h_codec, fusion=h_fusion), join_mae=float("nan"),
        weights_reused=weights is not None,
        fusion_reused_from=(nn.sha256_file(reuse_fusion) if reuse_fusion else None),
        cells_reused_from=(ap_table.sha256_of(reuse_cells) if reuse_cells else None),
    )
    table = ap_table.from_frame(frame, prov, out / ap_table.TABLE_FILE)

    t0 = time.perf_counter()
    v_seed = seed + 1 if validation_seed is None else validation_seed
    configs = draw_validation_configs(np.random.default_rng(v_seed), plan, alphas, edges[-1])
    val = validate(jax.random.fold_in(k_val, v_seed), table, pf, pc, configs, plan, setup)
    timings["validate_s"] = time.perf_counter() - t0
    err50 = np.abs(val.pred_ap50 - val.ap50)
    err70 = np.abs(val.pred_ap70 - val.ap70)
    prov.update(
        join_mae=float(max(err50.mean(), err70.mean())),
        join_mae_ap50=float(err50.mean()), join_mae_ap70=float(err70.mean()),
        join_max_abs_error=float(max(err50.max(), err70.max())), validation_seed=v_seed,
        join_n_configs=len(val), join_n_scenes_per_config=plan.n_validation_scenes,
        # MAE that measurement noise alone would give, sqrt(2 / pi) * mean SE (normal errors)
        join_noise_floor=float(np.sqrt(2 / np.pi) * max(val.ap50_se.mean(), val.ap70_se.mean())),
    )
    _log(f"join rule MAE: ap50 {err50.mean():.4f}, ap70 {err70.mean():.4f} over {len(val)} "
         f"configs (noise floor ~{prov['join_noise_floor']:.4f})")
    val.to_csv(out / "validation.csv", index=False, float_format="%.5g")
    pd.DataFrame(rd).to_csv(out / "rd_curve.csv", index=False, float_format="%.6g")
    timings["total_s"] = time.perf_counter() - t_start
    prov["timings_s"] = timings
    ap_table.write(frame, prov, out)
    if figures:
        _figures(out, frame, rd, val, dict(codec=h_codec, fusion=h_fusion))
    _log(f"wrote {out / ap_table.TABLE_FILE} ({len(frame)} cells) in {timings['total_s']:.0f} s")
    return json.loads((out / ap_table.PROVENANCE_FILE).read_text())


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m scjax.perception.build_table",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--quick", action="store_true", help="tiny build for tests")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--weights", default=None, help="reuse trained weights.npz")
    ap.add_argument("--reuse-cells", default=None,
                    help="with --weights: take baseline/probe cells from this table.csv")
    ap.add_argument("--reuse-fusion", default=None,
                    help="take the fusion net from this weights.npz, train the codec")
    ap.add_argument("--validation-seed", type=int, default=None,
                    help="seed of the held-out configurations (default: seed + 1)")
    args = ap.parse_args(argv)
    build(args.out, quick=args.quick, seed=args.seed, figures=not args.no_figures,
          weights=args.weights, reuse_cells=args.reuse_cells,
          validation_seed=args.validation_seed, reuse_fusion=args.reuse_fusion)
    return 0


if __name__ == "__main__":
    sys.exit(main())
