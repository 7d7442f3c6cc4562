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
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from scjax import ap_table, units
from scjax._version import __version__ as SCJAX_VERSION
from scjax.ap_table import files as ap_table_files
from scjax.ap_table.conventions import CONVENTIONS
from scjax.errors import TableError

__all__ = ["EVAL_FILES", "EVAL_KEYS", "MANIFEST_COLUMNS", "check_manifest", "import_runs",
           "main", "read_eval_yaml", "run_evals"]

EVAL_KEYS = {"ap30": "ap30", "ap_50": "ap50", "ap_70": "ap70"}
EVAL_FILES = {"eval.yaml": "opencood", "eval_global_sort.yaml": "global"}
MANIFEST_COLUMNS = ("run", "n_collaborators", "alpha", "latency_ms")
_BIN_COLUMNS = ("distance_lo_m", "distance_hi_m")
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


def _grid_text(vals) -> str:
    return "[" + ", ".join(f"{v:g}" for v in vals) + "]"


def _row_text(n, alpha, lat, bin_=None) -> str:
    """A manifest row to add (``RUN`` for the user's run directory)."""
    where = "" if bin_ is None else f",{bin_[0]:g},{bin_[1]:g}"
    return f"RUN,{n:g},{alpha:g},{lat:g}{where}"


def check_manifest(runs: pd.DataFrame, source, *, com_range_m: float) -> list[str]:
    """Check a manifest's whole grid before any run is read.

    A table the sweep can use needs: the ego alone (``n_collaborators=0``); for the fused
    rows, runs at ``alpha=0`` (nothing delivered: the collaborators dropped, which is the
    ego-alone run again, so its row may name that run) and ``alpha=1`` (raw data), at data
    age 0; and one run for every combination of the fused rows' n, distance bin, alpha and
    latency_ms. Distance bins (``distance_lo_m``, ``distance_hi_m``) are optional.

    Returns:
        notes: one line each for what the table will lack but can do without (no distance
        axis; a reach shorter than the sweep's default collaborator range).

    Raises:
        TableError: one line naming the first gap and the row that fills it.
    """
    def bad(msg):
        raise TableError(f"{source}: {msg}")

    nums = {}
    for col in (*MANIFEST_COLUMNS[1:], *[c for c in _BIN_COLUMNS if c in runs]):
        v = pd.to_numeric(runs[col], errors="coerce")
        wrong = v.isna() & (runs[col].notna() if col in _BIN_COLUMNS else True)
        if wrong.any():  # a bin may be blank on the ego-alone row
            i = int(np.flatnonzero(wrong.to_numpy())[0])
            bad(f"run {runs['run'].iloc[i]}: {col}={str(runs[col].iloc[i])[:40]!r} is not a "
                "number")
        nums[col] = v.to_numpy(float)
    n, alpha, lat = nums["n_collaborators"], nums["alpha"], nums["latency_ms"]
    label = runs["run"].astype(str).to_numpy()
    for col, ok, what in (
            ("n_collaborators", (n == np.round(n)) & (n >= 0) & (n <= ap_table.MAX_COLLABORATORS),
             f"is not an integer in [0, {ap_table.MAX_COLLABORATORS}]"),
            ("alpha", (alpha >= 0) & (alpha <= 1), "is outside [0, 1]"),
            ("latency_ms", np.isfinite(lat) & (lat >= 0), "is not a finite age >= 0")):
        if not ok.all():
            i = int(np.flatnonzero(~ok)[0])
            bad(f"run {label[i]}: {col}={nums[col][i]:g} {what}")
    binned = any(c in runs for c in _BIN_COLUMNS)
    if binned and not all(c in runs for c in _BIN_COLUMNS):
        bad(f"distance bins need both columns {list(_BIN_COLUMNS)}")
    fused = n > 0
    if binned:
        lo, hi = nums["distance_lo_m"], nums["distance_hi_m"]
        ok = ~fused | (np.isfinite(lo) & np.isfinite(hi) & (lo >= 0) & (lo < hi))
        if not ok.all():
            i = int(np.flatnonzero(~ok)[0])
            bad(f"run {label[i]}: distance bin [{lo[i]:g}, {hi[i]:g}) is not 0 <= lo < hi")
        far = fused & (hi > com_range_m + 1e-9)
        if far.any():
            i = int(np.flatnonzero(far)[0])
            bad(f"run {label[i]}: distance_hi_m={hi[i]:g} is beyond com_range_m="
                f"{com_range_m:g}; import with com_range_m={hi[fused].max():g}")
    if not (n == 0).any():
        bad("no run of the ego alone: add a row 'RUN,0,1,0' (n_collaborators=0, the No "
            "Fusion baseline)")
    if (n == 0).sum() > 1:
        i, j = np.flatnonzero(n == 0)[:2]
        bad(f"runs {label[i]} and {label[j]} are both of the ego alone (n_collaborators=0): "
            "keep one")
    if not fused.any():
        bad("no run with collaborators (n_collaborators >= 1)")
    a_vals = np.unique(alpha[fused])
    ego = label[np.flatnonzero(n == 0)[0]]
    every = "one per n, latency_ms" + (" and distance bin" if binned else "")
    bin0 = (lo[fused][0], hi[fused][0]) if binned else None
    if 0.0 not in a_vals:
        bad(f"no run at alpha=0 (the sweep's codec needs budgets from 0 to 1; alpha held: "
            f"{_grid_text(a_vals)}): at alpha=0 nothing is delivered and the collaborators "
            f"are dropped, so the ego-alone run's AP holds: add rows such as "
            f"'{_row_text(n[fused].min(), 0, 0, bin0).replace('RUN', ego, 1)}', {every}")
    if 1.0 not in a_vals:
        bad(f"no run at alpha=1 (raw data; the sweep's codec needs budgets from 0 to 1, alpha "
            f"held: {_grid_text(a_vals)}): add rows such as "
            f"'{_row_text(n[fused].min(), 1, 0, bin0)}', {every}")
    l_vals = np.unique(lat[fused])
    if 0.0 not in l_vals:
        bad(f"no run at latency_ms=0 (fresh data; latency_ms held: {_grid_text(l_vals)}): add "
            f"a row '{_row_text(n[fused].min(), 1, 0)}' for every n and alpha")
    keys = [n[fused], alpha[fused], lat[fused]]
    bins = [None]
    if binned:
        bins = sorted({(a, b) for a, b in zip(lo[fused], hi[fused], strict=True)})
        keys.append(np.array([bins.index((a, b)) for a, b in zip(lo[fused], hi[fused],
                                                                  strict=True)]))
    seen = {}
    for i, key in zip(np.flatnonzero(fused), zip(*keys, strict=True), strict=True):
        if key in seen:
            bad(f"runs {label[seen[key]]} and {label[i]} are both for n_collaborators="
                f"{key[0]:g} alpha={key[1]:g} latency_ms={key[2]:g}"
                + (f" distance_m=[{bins[key[3]][0]:g}, {bins[key[3]][1]:g})" if binned else ""))
        seen[key] = i
    for nn in np.unique(n[fused]):
        for bi, b in enumerate(bins):
            for a in a_vals:
                for t in l_vals:
                    key = (nn, a, t) + ((bi,) if binned else ())
                    if key not in seen:
                        where = f" distance_m=[{b[0]:g}, {b[1]:g})" if binned else ""
                        bad(f"no run for n_collaborators={nn:g} alpha={a:g} latency_ms={t:g}"
                            f"{where} (the runs must cover every combination of the n, "
                            + ("distance bins, " if binned else "")
                            + f"alpha and latency_ms they hold): add a row "
                            f"'{_row_text(nn, a, t, b)}'")
    notes = []
    if not binned:
        notes.append(f"note: {source}: no distance axis (columns distance_lo_m, "
                     "distance_hi_m): every collaborator reads the same AP wherever it is, so "
                     "the judger's distance trade-off is not modelled; bin the runs by "
                     "collaborator distance to add it")
    reach = float(hi[fused].max()) if binned else com_range_m
    if reach < units.COLLABORATOR_RANGE_M:
        notes.append(f"note: {source}: the table reaches {reach:g} m; the sweep draws "
                     f"collaborators up to {units.COLLABORATOR_RANGE_M:g} m by default: run it "
                     f"with collaborator_range={reach:g}, or import runs that cover "
                     f"{units.COLLABORATOR_RANGE_M:g} m with com_range_m="
                     f"{units.COLLABORATOR_RANGE_M:g}")
    return notes


def import_runs(manifest: str | Path, *, out_dir: str | Path | None = None,
                model_sha256: str = "", seed=None, com_range_m: float = 70.0,
                convention: str | None = None, log=None):
    """Build a table from the runs listed in ``manifest``; write it to ``out_dir`` if given.

    The whole manifest is checked first (:func:`check_manifest`), then every run's eval
    files are found, then read. ``com_range_m``: the distance the runs' collaborators were
    drawn within (OpenCOOD's ``COM_RANGE``, 70 m), the table's reach when the runs are not
    binned by distance. ``convention``: the AP convention the table declares (default:
    ``opencood`` when every run has ``eval.yaml``, else ``global``). ``log``: where the
    notes go (default: stderr).

    Returns the :class:`scjax.ap_table.APTable` (loaded back from disk when written).

    Raises:
        TableError: one line naming the first gap or defect (and how to fill it).
    """
    manifest = Path(manifest)
    if not manifest.is_file():
        raise TableError(f"OpenCOOD manifest {manifest} does not exist")
    if not (np.isfinite(com_range_m) and com_range_m > 0):
        raise TableError(f"com_range_m={com_range_m!r} must be a distance > 0 (metres)")
    runs = ap_table_files.read_csv(manifest, "manifest")
    missing = [c for c in MANIFEST_COLUMNS if c not in runs.columns]
    if missing:
        raise TableError(f"{manifest}: missing columns {missing}")
    notes = check_manifest(runs, manifest, com_range_m=com_range_m)
    binned = all(c in runs for c in _BIN_COLUMNS)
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
        used = float(r["alpha_used"]) if "alpha_used" in runs and pd.notna(r["alpha_used"]) \
            else alpha
        if not 0.0 <= used <= alpha:
            raise TableError(f"{manifest}: run {r['run']}: alpha_used={used} outside "
                             f"[0, alpha={alpha}]")
        named = {f"{k}_{c}": aps[c][k] for c in held for k in ("ap50", "ap70")}
        named.update({f"{k}_{c}_se": np.nan for c in held for k in ("ap50", "ap70")})
        lo, hi = ((float(r["distance_lo_m"]), float(r["distance_hi_m"])) if binned and n > 0
                  else (0.0, com_range_m))
        base = dict(n_collaborators=n, distance_lo_m=lo, distance_hi_m=hi,
                    alpha=alpha, alpha_used=used, latency_ms=lat, ap30_se=np.nan,
                    ap50_se=np.nan, ap70_se=np.nan, n_scenes=r.get("n_scenes", np.nan),
                    run=str(r["run"]), **aps[declared], **named)
        clean = alpha == 1.0 and lat == 0.0
        if n == 0 or (clean and not binned):  # binned: one clean run per bin, no one baseline
            rows.append(dict(base, role="baseline"))
        if n > 0:
            rows.append(dict(base, role="probe"))
    frame = pd.DataFrame(rows)
    n_sc = pd.to_numeric(runs.get("n_scenes", pd.Series(dtype=float)), errors="coerce")
    prov = dict(
        join_rule="uniform", ap_convention=declared, ap_conventions=held,
        source="opencood " + " + ".join(n for n, c in EVAL_FILES.items() if c in held),
        manifest=str(manifest.name), com_range_m=float(com_range_m),
        distance_binned=bool(binned), metrics=["ap50", "ap70"],
        # no held-out configurations to validate against: the join error is unknown
        join_mae=None,
        seed=seed, model_sha256=model_sha256,
        n_scenes=int(n_sc.sum()) if n_sc.notna().any() else None,
        code_version=f"scjax {SCJAX_VERSION}",
        date=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        sha256="",
    )
    for line in notes:
        (log or (lambda m: print(m, file=sys.stderr)))(line)
    if out_dir is None:
        return ap_table.from_frame(frame, prov, manifest)
    ap_table.write(frame, prov, out_dir)
    return ap_table.load(out_dir)


def main(argv=None) -> int:
    """``python -m scjax.perception.opencood MANIFEST --out DIR [--com-range-m M]
    [--convention opencood|global]``: import, write, print the table's summary. Exit 2 with
    one line on a gap or defect."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m scjax.perception.opencood",
                                 description="Import an AP table from OpenCOOD eval runs.")
    ap.add_argument("manifest", help="CSV: run,n_collaborators,alpha,latency_ms"
                                     "[,distance_lo_m,distance_hi_m][,n_scenes][,alpha_used]")
    ap.add_argument("--out", required=True, help="table directory to write")
    ap.add_argument("--com-range-m", type=float, default=70.0,
                    help="distance the runs' collaborators were drawn within (OpenCOOD's "
                         "COM_RANGE, default 70); the table's reach without distance bins")
    ap.add_argument("--convention", default=None, choices=CONVENTIONS)
    ap.add_argument("--model-sha256", default="")
    args = ap.parse_args(argv)
    try:
        t = import_runs(args.manifest, out_dir=args.out, com_range_m=args.com_range_m,
                        convention=args.convention, model_sha256=args.model_sha256)
    except TableError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    lo, hi = t.distance_range_m
    print(f"wrote {t.path}: {len(t.frame)} cells, join_rule {t.join_rule}, convention "
          f"{t.convention}, alpha {_grid_text(t.cells.alpha)}, latency_ms "
          f"{_grid_text(t.cells.latency_ms)}, distance bins {len(t.cells.distance_m)} "
          f"over [{lo:g}, {hi:g}] m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
