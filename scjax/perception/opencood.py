"""Import an AP table from OpenCOOD evaluation runs (one run per degradation setting).

OpenCOOD's ``inference.py`` writes its AP (keys ``ap30``, ``ap_50``, ``ap_70``, plus
precision/recall lists, ignored here) into the model directory: ``eval.yaml`` under its
default convention (each frame's detections in score order, frames concatenated: the
``opencood`` convention of :mod:`scjax.ap_table.conventions`), ``eval_global_sort.yaml``
with ``--global_sort_detections`` (the ``global`` convention). A manifest CSV lists the
runs and the degradation each was evaluated under:

    run,n_collaborators,alpha,latency_ms[,n_scenes][,alpha_used]
    runs/ego_only,0,1.0,0
    runs/n2_a0.25_t200,2,0.25,200

``run`` is a directory holding ``eval.yaml`` and/or ``eval_global_sort.yaml``, or one of
those files itself, relative to the manifest. The table holds every convention all runs
have; it declares ``opencood`` when it holds it (else ``global``, or the ``convention``
asked), in provenance ``ap_convention``, with the declared values in ``ap30``/``ap50``/
``ap70`` and every held convention also in ``ap50_<name>``/``ap70_<name>``. Each run applies
one uniform degradation (every fused collaborator at that alpha and latency), so the
table carries the ``"uniform"`` join rule of :mod:`scjax.ap_table.rules`. Runs at
``alpha == 1`` and ``latency_ms == 0`` double as the clean baselines. OpenCOOD reports no
standard errors; those columns are NaN. ``alpha_used`` (the fraction of the raw bits the
codec sent) defaults to ``alpha``: the whole budget.
"""

from __future__ import annotations

import datetime
import re
from pathlib import Path

import numpy as np
import pandas as pd

from scjax import ap_table
from scjax._version import __version__ as SCJAX_VERSION
from scjax.ap_table.conventions import CONVENTIONS
from scjax.errors import TableError

__all__ = ["EVAL_FILES", "EVAL_KEYS", "MANIFEST_COLUMNS", "import_runs", "read_eval_yaml",
           "run_evals"]

EVAL_KEYS = {"ap30": "ap30", "ap_50": "ap50", "ap_70": "ap70"}
EVAL_FILES = {"eval.yaml": "opencood", "eval_global_sort.yaml": "global"}
MANIFEST_COLUMNS = ("run", "n_collaborators", "alpha", "latency_ms")
_SCALAR = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)\s*:\s*([^\s#\[{][^#]*?)\s*(#.*)?$")


def read_eval_yaml(path: str | Path) -> dict:
    """``{"ap30", "ap50", "ap70"}`` from an OpenCOOD ``eval.yaml``.

    Uses PyYAML when installed; otherwise reads the file's top-level ``key: number`` lines
    (the lists OpenCOOD also writes are skipped).
    """
    path = Path(path)
    if not path.is_file():
        raise TableError(f"OpenCOOD eval file {path} does not exist")
    text = path.read_text()
    try:
        import yaml  # type: ignore[import-not-found]

        doc = yaml.safe_load(text) or {}
    except ImportError:
        doc = {}
        for line in text.splitlines():
            m = _SCALAR.match(line)
            if m:
                doc[m.group(1)] = m.group(2)
    out = {}
    for key, name in EVAL_KEYS.items():
        if key not in doc:
            raise TableError(f"{path}: missing field {key!r}")
        try:
            val = float(doc[key])
        except (TypeError, ValueError) as exc:
            raise TableError(f"{path}: field {key!r} is not a number: {doc[key]!r}") from exc
        if not 0.0 <= val <= 1.0:
            raise TableError(f"{path}: field {key!r}={val} is outside [0, 1]")
        out[name] = val
    return out


def run_evals(run: Path, label: str) -> dict[str, Path]:
    """``{convention: eval file}`` of one run (a directory or an eval file itself)."""
    if not run.exists():
        raise TableError(f"run {label}: {run} does not exist")
    if run.is_dir():
        found = {conv: run / name for name, conv in EVAL_FILES.items() if (run / name).is_file()}
        if not found:
            raise TableError(f"run {label}: no {' or '.join(EVAL_FILES)} in {run}")
        return found
    if run.name not in EVAL_FILES:
        raise TableError(f"run {label}: cannot tell the AP convention of {run.name!r} "
                         f"(OpenCOOD writes eval.yaml by default, eval_global_sort.yaml with "
                         "--global_sort_detections); name the file so or give its directory")
    return {EVAL_FILES[run.name]: run}


def import_runs(manifest: str | Path, *, out_dir: str | Path | None = None,
                model_sha256: str = "", seed=None, com_range_m: float = 70.0,
                convention: str | None = None):
    """Build a table from the runs listed in ``manifest``; write it to ``out_dir`` if given.

    ``convention``: the AP convention the table declares (default: ``opencood`` when every
    run has ``eval.yaml``, else ``global``).

    Returns the :class:`scjax.ap_table.APTable` (loaded back from disk when written).
    """
    manifest = Path(manifest)
    if not manifest.is_file():
        raise TableError(f"OpenCOOD manifest {manifest} does not exist")
    runs = pd.read_csv(manifest)
    missing = [c for c in MANIFEST_COLUMNS if c not in runs.columns]
    if missing:
        raise TableError(f"{manifest}: missing columns {missing}")
    evals = [run_evals(manifest.parent / str(r["run"]), str(r["run"])) for _, r in runs.iterrows()]
    held = [c for c in CONVENTIONS if all(c in e for e in evals)]
    if not held:
        raise TableError(f"{manifest}: the runs share no AP convention (some have only "
                         f"eval.yaml, others only eval_global_sort.yaml)")
    declared = held[0] if convention is None else convention
    if declared not in held:
        raise TableError(f"convention={str(declared)[:40]!r}: the runs of {manifest} hold "
                         f"only {', '.join(held)}")
    rows = []
    for (_, r), ev in zip(runs.iterrows(), evals, strict=True):
        aps = {c: read_eval_yaml(ev[c]) for c in held}
        n = int(r["n_collaborators"])
        alpha, lat = float(r["alpha"]), float(r["latency_ms"])
        if not 0.0 <= alpha <= 1.0:
            raise TableError(f"{manifest}: run {r['run']}: alpha={alpha} outside [0, 1]")
        if lat < 0:
            raise TableError(f"{manifest}: run {r['run']}: latency_ms={lat} < 0")
        used = float(r["alpha_used"]) if "alpha_used" in runs and pd.notna(r["alpha_used"]) \
            else alpha
        if not 0.0 <= used <= alpha:
            raise TableError(f"{manifest}: run {r['run']}: alpha_used={used} outside "
                             f"[0, alpha={alpha}]")
        named = {f"{k}_{c}": aps[c][k] for c in held for k in ("ap50", "ap70")}
        named.update({f"{k}_{c}_se": np.nan for c in held for k in ("ap50", "ap70")})
        base = dict(n_collaborators=n, distance_lo_m=0.0, distance_hi_m=com_range_m,
                    alpha=alpha, alpha_used=used, latency_ms=lat, ap30_se=np.nan,
                    ap50_se=np.nan, ap70_se=np.nan, n_scenes=r.get("n_scenes", np.nan),
                    run=str(r["run"]), **aps[declared], **named)
        clean = alpha == 1.0 and lat == 0.0
        if n == 0 or clean:
            rows.append(dict(base, role="baseline"))
        if n > 0:
            rows.append(dict(base, role="probe"))
    frame = pd.DataFrame(rows)
    n_sc = pd.to_numeric(runs.get("n_scenes", pd.Series(dtype=float)), errors="coerce")
    prov = dict(
        join_rule="uniform", ap_convention=declared, ap_conventions=held,
        source="opencood " + " + ".join(n for n, c in EVAL_FILES.items() if c in held),
        manifest=str(manifest.name),
        join_mae=float("nan"), seed=seed, model_sha256=model_sha256,
        n_scenes=int(n_sc.sum()) if n_sc.notna().any() else None,
        code_version=f"scjax {SCJAX_VERSION}",
        date=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        sha256="",
    )
    if out_dir is None:
        return ap_table.from_frame(frame, prov, manifest)
    ap_table.write(frame, prov, out_dir)
    return ap_table.load(out_dir)
