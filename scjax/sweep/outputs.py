"""Atomic output directory and the file writers.

Every output is first written into a staging directory beside ``--out`` (same file
system), and only when all of them are complete are they moved into place with
``os.replace``: a new directory appears whole, and in an existing one each file is
replaced in one step. An interrupted or failing run removes its staging directory and
leaves the previous outputs as they were. Files carry no timestamps, so a rerun of the
same configuration writes identical bytes.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path

import pandas as pd

from scjax.sweep.keys import KEYS, format_value

#: Every file name this package writes into an output directory (stale ones are removed).
KNOWN_OUTPUTS = (
    "config.json",
    "results.csv",
    "results.parquet",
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
)

_FLOAT_FORMAT = "%.6g"


@contextlib.contextmanager
def staged_directory(out: Path):
    """Yield a fresh staging directory; on normal exit move its files into ``out``.

    On an exception (``KeyboardInterrupt`` included) the staging directory is deleted and
    ``out`` is untouched.
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        yield stage
        _commit(stage, out)
    finally:
        if stage.exists():
            shutil.rmtree(stage, ignore_errors=True)


def _commit(stage: Path, out: Path) -> None:
    if not out.exists():
        os.chmod(stage, 0o777 & ~_umask())
        os.replace(stage, out)
        return
    written = {p.name for p in stage.iterdir()}
    for name in sorted(written):
        os.replace(stage / name, out / name)
    for name in KNOWN_OUTPUTS:  # products of an earlier, different sweep would mislead
        if name not in written and (out / name).is_file():
            (out / name).unlink()
    stage.rmdir()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_json(path: Path, data) -> None:
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(data, fh, indent=2, sort_keys=False, allow_nan=True)
        fh.write("\n")


def write_text(path: Path, text: str) -> None:
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(text)


def write_csv(path: Path, frame: pd.DataFrame) -> None:
    frame.to_csv(path, index=False, float_format=_FLOAT_FORMAT, lineterminator="\n")


def write_parquet(path: Path, frame: pd.DataFrame) -> None:
    frame.to_parquet(path, index=False, engine="pyarrow")


def save_figure(fig, stem: Path) -> list[str]:
    """Write ``stem.png`` and ``stem.pdf`` without dates in their metadata."""
    png, pdf = stem.with_suffix(".png"), stem.with_suffix(".pdf")
    fig.savefig(png, dpi=150, metadata={"Software": None})
    fig.savefig(pdf, metadata={"CreationDate": None, "ModDate": None, "Producer": None,
                               "Creator": None})
    return [png.name, pdf.name]


# --- The whole output set -----------------------------------------------------------

STATISTICS = {
    "ap50, ap70": "mean over geometries of the per-geometry AP from the AP table",
    "ap50_ci_low, ap50_ci_high": "percentile bootstrap interval of the mean AP@0.5, resampling "
    "geometries (paired across schemes), level `ci`, `bootstrap` resamples",
    "mean_alpha, mean_latency_ms": "mean over the fused collaborator links (NaN when none is fused)",
    "fused_fraction": "fused collaborator links / all collaborator links",
    "bandwidth_used_mhz": "mean over geometries of the total bandwidth allocated, MHz",
    "min_bandwidth_mhz": "the `min_bandwidth_quantile` quantile over geometries (inverted-CDF "
    "order statistic) of each geometry's least total bandwidth at which every fused link "
    "reaches alpha >= `alpha_target` (TWD: arrives within one frame interval); inf for a "
    "geometry with a link that cannot reach it at any bandwidth",
    "infeasible_fraction": "share of geometries whose minimum bandwidth is infinite",
}


def config_record(plan, results) -> dict:
    """config.json: the resolved plan, the AP tables' provenance, statistics and versions."""
    import jax
    import numpy as np

    import scjax

    data = plan.to_json()
    data["ap_tables"] = {name: _jsonable_provenance(t) for name, t in sorted(results.tables.items())}
    data["statistics"] = STATISTICS
    data["versions"] = {"scjax": scjax.__version__, "jax": jax.__version__,
                        "numpy": np.__version__, "pandas": pd.__version__}
    return data


def _jsonable_provenance(table) -> dict:
    prov = dict(getattr(table, "provenance", {}) or {})
    prov["path"] = str(getattr(table, "path", ""))
    return json.loads(json.dumps(prov, default=str))


def _meta(plan, results, values) -> dict:
    table = results.tables.get(values["ap_table"])
    sha = str((getattr(table, "provenance", {}) or {}).get("sha256", "")) if table else ""
    return dict(values, ap_sha256=sha or "unknown")


def render(plan, results, stage: Path) -> dict[str, str]:
    """Write every product of ``results`` into ``stage``; returns printable texts by name."""
    from scjax.sweep import figures, tables

    printed = {}
    if results.results is not None:
        study = plan.study("schemes")
        write_csv(stage / "results.csv", results.results)
        write_parquet(stage / "results.parquet", results.results)
        meta = _meta(plan, results, study.points[0])
        md = tables.table2_markdown(results.results, study.varying, meta)
        write_text(stage / "table2.md", md)
        write_text(stage / "table2.tex", tables.table2_latex(results.results, study.varying, meta))
        printed["table2"] = md
    if results.table1 is not None:
        study = plan.study("table1")
        write_csv(stage / "table1.csv", results.table1)
        meta = _meta(plan, results, study.points[0]) | {"scene": max(study.options["cavs"])}
        write_text(stage / "table1.md", tables.table1_markdown(results.table1, study.varying, meta))
    if results.min_bandwidth is not None:
        study = plan.study("min_bandwidth")
        frame = results.min_bandwidth
        write_csv(stage / "min_bandwidth.csv", frame)
        q = study.points[0]["min_bandwidth_quantile"]
        stat = ("median over geometries" if q == 0.5 else f"{100 * q:g}th percentile over geometries"
                if q < 1 else "maximum over geometries")
        extra = ""
        if study.varying:  # the figure shows the first setting of the other varying keys
            first = {KEYS[k].column: frame[KEYS[k].column].iloc[0] for k in study.varying}
            for col, val in first.items():
                frame = frame[frame[col] == val]
            extra = ", ".join(f"{c}={format_value(v)}" for c, v in first.items())
        if frame.power_mw.nunique() > 1:
            fig = figures.min_bandwidth_figure(frame, statistic=stat, title_extra=extra)
            save_figure(fig, stage / "min_bandwidth")
    if results.score_distance is not None:
        study = plan.study("score_distance")
        write_csv(stage / "score_distance.csv", results.score_distance)
        v = study.points[0]
        from scjax.coverage import peak_score_m2

        fig = figures.score_distance_figure(
            results.score_distance.iloc[: study.options["n_distances"]], results.score_scatter, d_single_m=v["d_single"], d_max_m=v["d_max"],
            distance_factor=v["distance_factor"],
            thresholds={3: v["threshold_3cav"], 4: v["threshold_4cav"]},
            normalisation=v["normalisation"],
            peak_distance_m=peak_score_m2(d_single_m=v["d_single"], d_max_m=v["d_max"])[1],
        )
        save_figure(fig, stage / "score_distance")
    write_json(stage / "config.json", config_record(plan, results))
    return printed
