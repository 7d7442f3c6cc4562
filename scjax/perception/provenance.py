"""What a table build records about itself: the code that ran, the model, the plan, the
experiment's settings, the table's declared AP convention and how its BEV IoU was measured
(``provenance.json``)."""

from __future__ import annotations

import dataclasses
import datetime
import subprocess
from pathlib import Path

import jax

from scjax._version import __version__ as SCJAX_VERSION
from scjax.perception import evaluate

__all__ = ["git_commit", "pose_noise", "bev_iou", "build_provenance"]


def git_commit() -> str:
    """HEAD of the repository holding this file ("" without git: provenance only)."""
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).resolve().parent, timeout=5).stdout.strip()
    except Exception:  # noqa: BLE001 - provenance only; the build does not need git
        return ""


def pose_noise(setup) -> dict:
    """The collaborators' localisation error the cells were measured with."""
    return {"position_m": float(setup.sensor.pose_sigma_m),
            "yaw_deg": float(setup.sensor.pose_yaw_sigma_deg)}


def bev_iou(setup) -> dict:
    """How the cells' map-view vehicle IoU (``bev_iou``) was measured."""
    return {"definition": "CoBEVT's map-view vehicle IoU: per frame, the detections scoring "
                          "at least score_threshold rasterised as boxes against the ground-"
                          "truth boxes over the window, averaged over the frames",
            "score_threshold": float(setup.fusion.bev_score_threshold),
            "resolution_m": float(setup.fusion.bev_resolution_m),
            "window_m": [float(setup.scene.window_x_m), float(setup.scene.window_y_m)]}


def build_provenance(*, frame, plan, setup, seed, quick, commit, model_sha, alphas, rd,
                     join_rule, n_scenes, convention, history, reused) -> dict:
    """Provenance of a freshly measured table (before its validation is added).

    ``reused``: dict of ``weights_reused`` (bool), ``weights_reused_from`` (path or None),
    ``fusion_reused_from`` and ``cells_reused_from`` (checksums or None).
    """
    ses = {c: float(frame[c].max()) for c in frame.columns if c.endswith("_se")}
    return dict(
        join_rule=join_rule, seed=seed, model_sha256=model_sha, n_scenes=n_scenes,
        n_scenes_per_cell=plan.n_cell_scenes, n_scenes_per_baseline=plan.n_baseline_scenes,
        se_target=plan.se_target,
        n_scenes_per_cell_max=int(frame.loc[frame["role"] != "baseline", "n_scenes"].max()
                                  if (frame["role"] != "baseline").any() else 0),
        code_version=f"scjax {SCJAX_VERSION} (git {commit or 'unknown'})",
        date=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        quick=bool(quick), plan=dataclasses.asdict(plan), setup=setup.as_dict(),
        alpha_grid=[float(a) for a in alphas], latency_grid_ms=list(plan.latency_ms),
        distance_edges_m=list(plan.distance_edges_m), rd_curve=rd, weights_file="weights.npz",
        jax_version=jax.__version__, backend=jax.default_backend(),
        ap_convention=convention, ap_conventions=list(evaluate.CONVENTIONS),
        pose_noise=pose_noise(setup), bev_iou=bev_iou(setup),
        metrics=["ap50", "ap70", "bev_iou"],
        max_cell_se=dict(ap50=ses.get("ap50_se"), ap70=ses.get("ap70_se"),
                         bev_iou=ses.get("bev_iou_se"),
                         all=max(ses.values()) if ses else None),
        training_history=history, join_mae=float("nan"), **reused,
    )
