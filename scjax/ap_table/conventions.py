"""AP conventions: how a table's AP columns were computed, and which columns hold which.

OpenCOOD computes AP in one of two ways (``opencood/utils/eval_utils.py``):

``opencood``
    its default (written to ``eval.yaml``, what the OPV2V literature reports): each frame's
    detections in score order, the frames' TP/FP flags concatenated in frame order.
``global``
    ``--global_sort_detections`` (written to ``eval_global_sort.yaml``): all frames'
    detections sorted by score together.

A table's ``ap50``/``ap70`` (and ``ap30``, ``*_se``) columns are its declared convention,
named in provenance as ``ap_convention``; ``ap_conventions`` lists every convention it
holds, each other one in columns ``ap50_<name>``, ``ap70_<name>`` (and ``*_se``). A table
whose provenance names no ``ap_convention`` (the tables built before conventions were
recorded, and older imports) is read as ``global`` only: its builder sorted detections
across frames.
"""

from __future__ import annotations

import pandas as pd

from scjax.errors import TableError

__all__ = ["CONVENTIONS", "LEGACY_CONVENTION", "ap_columns", "check_declared_copy", "resolve"]

CONVENTIONS = ("opencood", "global")
LEGACY_CONVENTION = "global"


def ap_columns(convention: str, declared: str) -> tuple[str, str]:
    """``(AP@0.5 column, AP@0.7 column)`` of ``convention`` in a table declaring ``declared``."""
    if convention == declared:
        return "ap50", "ap70"
    return f"ap50_{convention}", f"ap70_{convention}"


def resolve(provenance: dict, frame: pd.DataFrame, source) -> tuple[str, tuple[str, ...]]:
    """``(declared convention, conventions available)`` of a table.

    Raises:
        TableError: an unknown convention, a declared one missing from ``ap_conventions``,
            or a listed convention without its columns (one line).
    """
    declared = provenance.get("ap_convention")
    if declared is None:
        return LEGACY_CONVENTION, (LEGACY_CONVENTION,)
    listed = provenance.get("ap_conventions", [declared])
    if isinstance(listed, str) or not all(isinstance(c, str) for c in listed):
        raise TableError(f"{source}: provenance ap_conventions must be a list of names, "
                         f"got {str(listed)[:80]!r}")
    for c in (declared, *listed):
        if c not in CONVENTIONS:
            raise TableError(f"{source}: unknown AP convention {str(c)[:40]!r} in provenance "
                             f"(known: {', '.join(CONVENTIONS)})")
    if declared not in listed:
        raise TableError(f"{source}: provenance ap_convention {declared!r} is not among "
                         f"ap_conventions {list(listed)}")
    for c in listed:
        cols = ap_columns(c, declared)
        missing = [x for x in (*cols, *(f"{x}_se" for x in cols)) if x not in frame.columns]
        if missing:
            raise TableError(f"{source}: provenance lists the AP convention {c!r} but the "
                             f"table lacks its columns {missing}")
    return declared, tuple(dict.fromkeys(listed))


def check_declared_copy(frame: pd.DataFrame, declared: str, source) -> None:
    """Where a table also carries its declared convention under its own name
    (``ap50_<declared>``), the two must agree (to 1e-9)."""
    for col in ("ap50", "ap70"):
        named = f"{col}_{declared}"
        if named not in frame.columns:
            continue
        a = pd.to_numeric(frame[col], errors="coerce")
        b = pd.to_numeric(frame[named], errors="coerce")
        differ = ((a - b).abs() > 1e-9) | (a.isna() != b.isna())
        if differ.any():
            i = int(differ.to_numpy().nonzero()[0][0])
            raise TableError(f"{source}: {col} (the declared {declared!r} convention) differs "
                             f"from {named} in data row {i + 1} ({a.iloc[i]:g} vs {b.iloc[i]:g})")
