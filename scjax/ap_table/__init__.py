"""AP lookup tables: load a cached table and predict the AP of fused configurations,
vectorised over geometries.

A table (:mod:`.files`) is a directory holding ``table.csv``, one row per measured cell,
and ``provenance.json`` (what produced it, with the checksum of ``table.csv``, checked on
every load). Rows by ``role``:

``baseline``
    AP with ``n_collaborators`` clean collaborators drawn uniformly among the vehicles in
    range (``n_collaborators == 0``: the ego alone, No Fusion).
``probe``
    AP with ``n_collaborators`` fused collaborators of which one, the probe, sits in the
    distance bin ``[distance_lo_m, distance_hi_m)`` at the budget ``alpha`` (compressed /
    raw bits, 1 = raw; ``alpha_used``: the fraction the codec actually sent) and the data
    age ``latency_ms``; the other ``n_collaborators - 1`` are clean, drawn as for the
    baseline.
``uniform``
    AP with ``n_collaborators >= 2`` collaborators at random distances, all at one
    ``alpha`` and ``latency_ms``.

``ap50``, ``ap70`` (with ``*_se``, their standard errors) are in the table's declared AP
convention; :mod:`.conventions` says how other conventions are carried, and that a table
naming none is read as ``global``. The cells become arrays in :mod:`.grid`, where a
defective cell is named in one line. The join rule (:mod:`.rules`, by provenance
``join_rule``) turns the cells into the AP of a configuration whose collaborators each
have their own distance, budget and age: ``mitigated_count`` for built tables (the
shipped default), ``second_order`` for small noisy built ones whose baselines do not rise
(``--quick``), ``uniform`` for OpenCOOD imports. Between cells, values are interpolated
multilinearly (distance at the bin centres, clamped to the outer centres; alpha and
latency at the grid points) and the AP is clipped to [0, 1]; ages beyond the table clamp
only with ``clamp_latency``. The rule's error on held-out mixed configurations is
``provenance["join_mae"]`` (``benchmarks/perception_join.py``). ``APTable.alpha_used``
gives the fraction of the raw frame bits the codec sends at a budget.
"""

from __future__ import annotations

from scjax.ap_table.conventions import CONVENTIONS
from scjax.ap_table.files import (
    NAMED_TABLES,
    PROVENANCE_FILE,
    REQUIRED_PROVENANCE,
    TABLE_FILE,
    default_path,
    named_path,
    sha256_of,
    write,
)
from scjax.ap_table.grid import MAX_COLLABORATORS, REQUIRED_COLUMNS
from scjax.ap_table.rules import RULES as JOIN_RULES
from scjax.ap_table.table import CLAMP_LATENCY, APTable, from_frame, load
from scjax.errors import TableError

__all__ = ["CLAMP_LATENCY", "CONVENTIONS", "JOIN_RULES", "MAX_COLLABORATORS", "NAMED_TABLES",
           "PROVENANCE_FILE", "REQUIRED_COLUMNS", "REQUIRED_PROVENANCE", "TABLE_FILE",
           "APTable", "TableError", "default_path", "from_frame", "load", "named_path",
           "sha256_of", "write"]
