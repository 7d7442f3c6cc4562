"""Atomic output directory and the file writers.

Every output is first written into a staging directory beside ``--out`` (same file
system), and only when all of them are complete are they moved into place with
``os.replace``: a new directory appears whole, and in an existing one each file is
replaced in one step. An interrupted or failing run removes its staging directory and
leaves the previous outputs as they were; staging directories that killed runs left are
removed by the next run into the same ``--out``. Files carry no timestamps, so a rerun of
the same configuration writes identical bytes.

The tool replaces or removes only files it wrote itself: the marker file
:data:`~scjax.sweep.files.MARKER` lists them (see :mod:`scjax.sweep.files`).
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
from pathlib import Path

import pandas as pd

from scjax.errors import OutputError
from scjax.sweep import files
from scjax.sweep.writers import (  # noqa: F401 (re-exported: the file writers)
    FLOAT_FORMAT,
    save_figure,
    table_meta,
    write_csv,
    write_json,
    write_parquet,
    write_text,
)

#: Every file name this package writes into an output directory (its marker included):
#: config.json, the marker and every product's ``outputs`` (tests/test_sweep_outputs.py
#: checks the two agree; the figures' helper imports this module without the products).
KNOWN_OUTPUTS = (
    "config.json",
    "results.csv",
    "results.parquet",
    "contrasts.csv",
    "links.csv",
    "regimes.csv",
    "regimes.png",
    "regimes.pdf",
    "table2.md",
    "table2.tex",
    "table1.csv",
    "table1.md",
    "min_bandwidth.csv",
    "min_bandwidth.png",
    "min_bandwidth.pdf",
    "score_distance.csv",
    "score_distance.png",
    "score_distance.pdf",
    "judger_fit.csv",
    "judger_fit_grid.csv",
    files.MARKER,
)


_NEXT_MARKER = files.MARKER + ".next"


def planned_outputs(kinds) -> tuple[str, ...]:
    """Every file a run of these products may write into ``--out``."""
    from scjax.sweep.products import PRODUCTS

    kinds = set(kinds)
    names = {"config.json", files.MARKER}
    for product in PRODUCTS.values():
        if product.name in kinds:
            names.update(product.outputs)
    return tuple(sorted(names))


@contextlib.contextmanager
def staged_directory(out: Path, *, force: bool = False):
    """Yield a fresh staging directory; on normal exit move its files into ``out``.

    On an exception (``KeyboardInterrupt`` included) the staging directory is deleted and
    ``out`` is untouched. ``out`` must be missing, empty or the tool's own (marked); with
    ``force`` an unmarked directory is accepted when none of its files would be replaced.
    OS errors (disk full, permission, name too long) raise :class:`OutputError` naming the
    file in ``out``. The body may compute as well as write: an OS error that names a file
    outside the staging directory (one the computing read, say) passes through as raised.
    """
    out = Path(os.path.realpath(out))
    remove_stale_stages(out)
    try:
        stage = files.new_stage(out)
    except OSError as exc:
        raise OutputError(_os_message(exc, out)) from None
    committed = None
    try:
        try:
            yield stage
        except OutputError as exc:
            raise OutputError(str(exc).replace(str(stage), str(out))) from None
        except OSError as exc:
            if _outside(exc.filename, stage):
                raise  # not a write of ours: as the OS said
            raise OutputError(_os_message(exc, out, stage)) from None
        with files.STAGE_LOCK:
            _commit(stage, out, force)
        committed = out
    finally:
        files.release_stage(stage, committed=committed)


def _outside(name, folder: Path) -> bool:
    """``name`` (an OS error's file name, None when it names none) is a path outside
    ``folder``."""
    if not isinstance(name, str | bytes | os.PathLike):
        return False
    return not Path(os.path.abspath(os.fsdecode(name))).is_relative_to(folder)


def remove_stale_stages(out: Path) -> list[Path]:
    """Remove the staging folders that killed runs left beside ``out`` (see
    :func:`scjax.sweep.files.remove_stale_stages`)."""
    return files.remove_stale_stages(Path(os.path.realpath(out)), KNOWN_OUTPUTS + (_NEXT_MARKER,))


def _os_message(exc: OSError, out: Path, stage: Path | None = None) -> str:
    name = exc.filename
    if name is not None and stage is not None:
        name = str(name).replace(str(stage), str(out)).removesuffix(_NEXT_MARKER[len(files.MARKER):])
    where = files.short(name if name is not None else out, 160)
    return f"cannot write {where}: {exc.strerror or exc}"


def _commit(stage: Path, out: Path, force: bool) -> None:
    files.unlock_file(stage)
    written = sorted(n for n in os.listdir(stage) if n != files.MARKER)
    _write_marker(stage / files.MARKER, written)
    if not out.exists():
        os.chmod(stage, 0o777 & ~_umask())
        try:
            os.replace(stage, out)
            return
        except OSError as exc:
            if exc.errno not in (errno.ENOTEMPTY, errno.EEXIST):  # not a concurrent run's
                raise OutputError(_os_message(exc, out)) from None
    files.check_owner(out, written, force=force)
    ours = files.marked_files(out) or set()
    try:
        # The marker covers every file of ours in ``out`` at every moment: first the union
        # of the old and the new set, then (after the moves) the new set alone.
        _write_marker(stage / _NEXT_MARKER, ours | set(written))
        os.replace(stage / _NEXT_MARKER, out / files.MARKER)
        for name in written:
            os.replace(stage / name, out / name)
        for name in sorted(ours - set(written)):  # ours from an earlier, different sweep
            if (out / name).is_file() and not (out / name).is_symlink():
                (out / name).unlink()
        os.replace(stage / files.MARKER, out / files.MARKER)
    except OSError as exc:
        raise OutputError(_os_message(exc, out, stage)) from None


def _write_marker(path: Path, names) -> None:
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(files.marker_text(names))


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# --- The whole output set -----------------------------------------------------------

STATISTICS = {
    "ap50, ap70": "mean over geometries of the per-geometry AP from the AP table",
    "ap50_ci_low, ap50_ci_high, ap70_ci_low, ap70_ci_high": "percentile bootstrap interval "
    "of the mean AP@0.5 and AP@0.7, resampling geometries (paired across schemes and "
    "metrics), level `ci`, `bootstrap` resamples",
    "mean_alpha, median_age_ms": "mean over the fused collaborator links of the budget, median "
    "of their data age at fusion (scjax.delivery; NaN when none is fused)",
    "mean_bits_sent_mbit, median_transmit_ms": "mean over the transmitting links of the bits "
    "on the air (age_charge=budget: alpha V; sent: the codec's alpha_used V), median of "
    "their airtime (a median: one link of near-zero capacity would dominate a mean)",
    "late_fraction": "transmitting links whose frame was not ready within the frame interval "
    "(airtime + processing latency > T) / transmitting links",
    "fused_fraction": "collaborator links fused (after the judger and after lateness) / all "
    "collaborator links",
    "bandwidth_used_mhz": "mean over geometries of the total bandwidth allocated, MHz",
    "links.csv": "per setting, scheme and 21 m distance bin: links present, fused share, late "
    "share (of the transmitting links), stale share (of the fused: age > 0), mean budget and "
    "bits on the air, median airtime and age (scjax.sweep.links)",
    "Oracle": "beyond the paper: per geometry the subset of collaborators (of at most 2^4) "
    "whose fusion the AP table predicts best at AP@0.7, allocated with SmartCooper's rule "
    "(scjax.oracle); its AP@0.7 bounds any judger's; not in Table II",
    "judger_fit.csv": "beyond the paper: the judger's threshold_3cav, threshold_4cav and "
    "distance_factor chosen by grid search on the setting's seed (highest mean SmartCooper "
    "AP@0.7, scjax.judger_fit) beside the paper's, each reported on a disjoint seed "
    "(report_seed): SmartCooper's AP, SmartCooper - C-AOL and Oracle - C-AOL with 95% paired "
    "intervals; judger_fit_grid.csv: the fit seed's mean AP@0.7 at every grid point",
    "contrasts.csv": "per setting, the mean over geometries of a paired AP difference "
    "(scjax.sweep.regimes.CONTRASTS) and its percentile bootstrap interval (the schemes' "
    "resamples)",
    "regimes.csv": "the contrasts in AP points and the SmartCooper-vs-C-AOL minimum-bandwidth "
    "reduction in %, with a verdict per cell (holds: interval above 0; fails: below; "
    "undecided: contains 0)",
    "min_bandwidth_mhz, q25_mhz, q75_mhz": "the `min_bandwidth_quantile` quantile and the "
    "quartiles (inverted-CDF order statistics) over the geometries where every fused link "
    "can reach alpha >= `alpha_target` (TWD: arrives within one frame interval) of each "
    "geometry's least total bandwidth; reading least: the sum of the per-link minima over "
    "the links the scheme fuses; own: under the scheme's own allocation rule",
    "infeasible_fraction": "share of geometries with a fused link that cannot reach the "
    "target at any bandwidth (left out of the statistics above)",
    "reduction_vs_caol_pct": "SmartCooper's rows: 100 (1 - its quantile / C-AOL's), both "
    "over the geometries where both are feasible",
}
#: The statistics of the BEV IoU columns (config.json has them only where results.csv does).
BEV_STATISTICS = {
    "bev_iou, bev_iou_ci_low, bev_iou_ci_high": "mean over geometries of the per-geometry "
    "map-view vehicle IoU from the AP table (APTable.predict_bev_iou; only under a table that "
    "measured it) and its percentile bootstrap interval (the schemes' resamples)",
}


def config_record(plan, results) -> dict:
    """config.json: the resolved plan, the AP tables' provenance, statistics and versions."""
    import jax
    import numpy as np

    from scjax._version import __version__

    data = plan.to_json()
    data["ap_tables"] = {name: _jsonable_provenance(t) for name, t in sorted(results.tables.items())}
    data["statistics"] = dict(STATISTICS)
    res = results.results
    if res is not None and "bev_iou" in res.columns:
        data["statistics"].update(BEV_STATISTICS)
    data["versions"] = {"scjax": __version__, "jax": jax.__version__,
                        "numpy": np.__version__, "pandas": pd.__version__}
    nulls: dict[str, str] = {}
    data = strict_json(data, "", nulls)
    if nulls:
        data["statistics"]["null values"] = nulls
    return data


def strict_json(obj, where: str, nulls: dict[str, str]):
    """``obj`` (dicts, lists, scalars) with every NaN or infinite float replaced by None, so
    that strict JSON parsers read the file; each replacement's dotted path and why go into
    ``nulls``."""
    if isinstance(obj, dict):
        return {k: strict_json(v, f"{where}.{k}" if where else str(k), nulls)
                for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [strict_json(v, f"{where}[{i}]", nulls) for i, v in enumerate(obj)]
    if isinstance(obj, float) and not math.isfinite(obj):
        what = "NaN" if math.isnan(obj) else "Infinity" if obj > 0 else "-Infinity"
        nulls[where] = (f"{what} in the source (JSON has none): an undefined value, e.g. an "
                        "AP table's join error that no held-out configuration measured")
        return None
    return obj


def _jsonable_provenance(table) -> dict:
    prov = dict(getattr(table, "provenance", {}) or {})
    prov["path"] = str(getattr(table, "path", ""))
    return json.loads(json.dumps(prov, default=str))


def render(plan, results, stage: Path, figure_process=None) -> dict[str, str]:
    """Write every product of ``results`` into ``stage``; returns printable texts by name.

    ``figure_process``: a started :class:`scjax.sweep.figure_process.FigureProcess` that
    draws the figures while the tables are written, or has them already (handed over
    while the tasks ran, :meth:`scjax.sweep.pipeline.Runner.run`); None: drawn here, one
    after the other. The files are the same bytes either way."""
    from scjax.sweep.figure_process import draw
    from scjax.sweep.products import PRODUCTS  # the products import JAX: not at import

    if figure_process is None:
        jobs = figure_jobs(plan, results, stage)
    elif not figure_process.submitted:  # else they went over while the tasks ran
        figure_process.submit(figure_jobs(plan, results, stage))
    printed = {}
    for product in PRODUCTS.values():
        if getattr(results, product.frames[0]) is not None:
            printed.update(product.write(plan, results, stage))
    if figure_process is not None:
        figure_process.finish()
    else:
        for job in jobs:
            draw(job)
    write_json(stage / "config.json", config_record(plan, results))
    return printed


def figure_jobs(plan, results, stage: Path) -> list:
    """The figures of ``results``, as :class:`~scjax.sweep.figure_process.FigureJob` (the
    function that builds each, its arguments and its files' stem in ``stage``)."""
    from scjax.sweep.figure_process import FigureJob
    from scjax.sweep.products import PRODUCTS

    jobs = []
    for product in PRODUCTS.values():
        if product.draws_figure and getattr(results, product.frames[0]) is not None:
            for target, args, kwargs, stem in product.figures(plan, results):
                jobs.append(FigureJob(target, args, kwargs, stage / stem))
    return jobs
