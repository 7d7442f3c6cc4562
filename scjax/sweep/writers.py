"""The file writers of a sweep's outputs: CSV, Parquet, JSON, text and figures, each
turning an OS error into one :class:`~scjax.errors.OutputError` naming the file. Files carry
no timestamps, so a rerun of the same configuration writes identical bytes.

Imported by the products (their ``write``), by :mod:`scjax.sweep.outputs` and by the
figures' helper process (:mod:`scjax.sweep.figure_process`), which imports no JAX.
"""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

import pandas as pd

from scjax.errors import OutputError
from scjax.sweep import files

__all__ = ["FIGURE_FORMATS", "FLOAT_FORMAT", "PNG_DPI", "save_figure", "table_meta",
           "write_csv", "write_json", "write_parquet", "write_text", "writing"]

FLOAT_FORMAT = "%.6g"


@contextlib.contextmanager
def writing(path: Path):
    """Turn an OS error while writing ``path`` into one :class:`OutputError` naming it."""
    try:
        yield
    except OSError as exc:
        raise OutputError(f"cannot write {files.short(path, 160)}: {exc.strerror or exc}") from None


def write_json(path: Path, data) -> None:
    with writing(path), open(path, "w", encoding="utf-8") as fh:
        json.dump(data, fh, indent=2, sort_keys=False, allow_nan=True)
        fh.write("\n")


def write_text(path: Path, text: str) -> None:
    with writing(path), open(path, "w", encoding="utf-8") as fh:
        fh.write(text)


def write_csv(path: Path, frame: pd.DataFrame) -> None:
    with writing(path):
        frame.to_csv(path, index=False, float_format=FLOAT_FORMAT, lineterminator="\n")


def write_parquet(path: Path, frame: pd.DataFrame) -> None:
    with writing(path):
        frame.to_parquet(path, index=False, engine="pyarrow")


#: The formats every figure is written in, and the PNG's resolution.
FIGURE_FORMATS = ("png", "pdf")
PNG_DPI = 150


def save_figure(fig, stem: Path, formats: tuple[str, ...] = FIGURE_FORMATS) -> list[str]:
    """Write ``stem.png`` and ``stem.pdf`` (or those of ``formats``) without dates in their
    metadata; the names of the files written. The layout is computed once, for the PNG,
    and the PDF keeps it (figure-relative positions: the same page, and half the layout
    work, the larger part of drawing these figures). A PDF alone gets the layout the PNG
    would: computed by the PNG's renderer at its resolution, then kept (the same bytes
    as written after the PNG: tests/test_figure_process.py), so two processes can write
    the two formats of one figure at once. Either format is then drawn once
    (:func:`_frozen_layout`)."""
    unknown = set(formats) - set(FIGURE_FORMATS)
    if unknown or not formats:
        raise ValueError(f"formats={tuple(formats)!r}: each of {FIGURE_FORMATS}")
    png, pdf = stem.with_suffix(".png"), stem.with_suffix(".pdf")
    _png_layout(fig)
    with _frozen_layout(fig):
        if "png" in formats:
            with writing(png):
                fig.savefig(png, dpi=PNG_DPI, metadata={"Software": None})
        if "pdf" in formats:
            with writing(pdf):
                fig.savefig(pdf, metadata={"CreationDate": None, "ModDate": None,
                                           "Producer": None, "Creator": None})
    return [p.name for p, f in ((png, "png"), (pdf, "pdf")) if f in formats]


@contextlib.contextmanager
def _frozen_layout(fig):
    """Keep ``fig``'s positions as they are while it is saved: no layout engine at all.
    With one, even matplotlib's placeholder ``"none"``, every ``savefig`` draws the whole
    figure once more, its output switched off, before the real drawing (to run the
    engine): about a fifth of the regime map's drawing, for the same bytes."""
    import matplotlib

    # no engine is what None means while these rcParams are off (a user's rc may set them)
    with matplotlib.rc_context({"figure.autolayout": False,
                                "figure.constrained_layout.use": False}):
        fig.set_layout_engine(None)
        yield


def _png_layout(fig) -> None:
    """Lay ``fig`` out as its PNG's ``savefig`` does (the layout engine run with the PNG
    renderer's text metrics, at :data:`PNG_DPI`), without rendering it."""
    from matplotlib import cbook
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    engine = fig.get_layout_engine()
    if engine is None:
        return
    FigureCanvasAgg(fig)  # the canvas savefig would switch to for a PNG
    with cbook._setattr_cm(fig, dpi=PNG_DPI):
        engine.execute(fig)


def table_meta(results, values) -> dict:
    """A table's metadata line: the setting's values and its AP table's sha256."""
    table = results.tables.get(values["ap_table"])
    sha = str((getattr(table, "provenance", {}) or {}).get("sha256", "")) if table else ""
    return dict(values, ap_sha256=sha or "unknown")
