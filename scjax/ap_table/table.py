"""A loaded AP table: its cells, join rule and AP conventions behind one ``predict``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from scjax.ap_table import conventions, files, rules
from scjax.ap_table.grid import MAX_COLLABORATORS, Cells, build_cells
from scjax.ap_table.rules.base import Query
from scjax.errors import TableError

__all__ = ["CLAMP_LATENCY", "APTable", "from_frame", "load"]

#: Whether :meth:`APTable.predict` takes ages beyond the table's largest as that one, by
#: default (the sweep's key ``clamp_latency`` defaults to it).
CLAMP_LATENCY = True

_BLOCK = 16_384  # geometries per evaluation block: bounds the temporaries at ~10 MB


class APTable:
    """A loaded AP lookup table.

    Attributes:
        frame: the tidy cells (``table.csv``), every column.
        provenance: ``provenance.json`` as a dict.
        path: the table's ``table.csv`` (``"<memory>"`` for :func:`from_frame`).
        join_rule: the join rule's name (provenance ``join_rule``).
        convention: the AP convention ``predict`` reads (a loaded table: the one it
            declares, provenance ``ap_convention``; ``"global"`` when it names none).
        conventions: every AP convention the table holds.
        cells: :class:`~scjax.ap_table.grid.Cells` of ``convention``.
        rule: the fitted join rule (e.g. ``rule.harm_cap`` of ``mitigated_count``).
    """

    def __init__(self, frame: pd.DataFrame, provenance: dict, path: Path, *,
                 convention: str | None = None, join_rule: type | None = None):
        self.frame = frame
        self.provenance = provenance
        self.path = path
        declared, self.conventions = conventions.resolve(provenance, frame, path)
        self.convention = declared if convention is None else convention
        if self.convention not in self.conventions:
            raise TableError(f"ap_convention={str(self.convention)[:40]!r}: AP table {path} "
                             f"holds only {', '.join(self.conventions)}")
        if "join_rule" not in provenance and join_rule is None:
            raise TableError(f"{path}: provenance names no join_rule")
        self._rule_cls = join_rule or rules.get(provenance["join_rule"], path)
        self.join_rule = self._rule_cls.name
        conventions.check_declared_copy(frame, declared, path)
        self.cells: Cells = build_cells(frame, conventions.ap_columns(self.convention, declared),
                                        path, binned_distance=self._rule_cls.binned_distance)
        self.rule = self._rule_cls.fit(self.cells)
        self._views: dict[str, APTable] = {self.convention: self}

    def __repr__(self):
        return (f"APTable(path={str(self.path)!r}, cells={len(self.frame)}, "
                f"join_rule={self.join_rule!r}, convention={self.convention!r}, "
                f"join_mae={self.provenance.get('join_mae')})")

    def with_convention(self, name: str) -> APTable:
        """The same table predicting from AP convention ``name``'s columns (its own cells
        and fit).

        Raises:
            TableError: the table does not hold ``name`` (one line naming the convention
                asked and the ones it holds).
        """
        if name not in self._views:
            if name not in self.conventions:
                raise TableError(f"ap_convention={str(name)[:40]!r}: AP table {self.path} "
                                 f"holds only {', '.join(self.conventions)}")
            view = APTable(self.frame, self.provenance, self.path, convention=name,
                           join_rule=self._rule_cls)
            view._views = self._views
            self._views[name] = view
        return self._views[name]

    @property
    def alpha_range(self) -> tuple[float, float]:
        """Smallest and largest budget of the cells."""
        return float(self.cells.alpha[0]), float(self.cells.alpha[-1])

    @property
    def latency_range_ms(self) -> tuple[float, float]:
        """Smallest and largest data age of the cells, milliseconds."""
        return float(self.cells.latency_ms[0]), float(self.cells.latency_ms[-1])

    @property
    def distance_range_m(self) -> tuple[float, float]:
        """Distances the cells cover, metres (the distance bins' outer edges)."""
        f = self.frame
        lo = float(f["distance_lo_m"].min()) if "distance_lo_m" in f else 0.0
        hi = float(f["distance_hi_m"].max()) if "distance_hi_m" in f else np.inf
        return lo, hi

    @property
    def alpha_used_curve(self) -> tuple[np.ndarray, np.ndarray]:
        """``(alpha [A], alpha_used [A])``: each budget of the grid and the mean fraction of
        the raw frame bits the codec sent at it over the table's probe and uniform cells
        (``alpha_used`` column; a table without one, e.g. an OpenCOOD import without it,
        is taken to send its whole budget). Piecewise linear between the points is
        :meth:`alpha_used`; for use inside ``jit``: ``jnp.interp(alpha, *curve)``."""
        f = self.frame[self.frame["role"].isin(("probe", "uniform"))]
        if "alpha_used" not in f:
            return self.cells.alpha.copy(), self.cells.alpha.copy()
        used = pd.to_numeric(f["alpha_used"], errors="coerce").groupby(
            f["alpha"].astype(float)).mean()
        used = used.reindex(self.cells.alpha).to_numpy(float)
        if not np.isfinite(used).all():
            bad = self.cells.alpha[~np.isfinite(used)][0]
            raise TableError(f"{self.path}: column alpha_used is missing or NaN for every "
                             f"cell at alpha={bad:g}")
        return self.cells.alpha.copy(), np.minimum(used, self.cells.alpha)

    def alpha_used(self, alpha) -> np.ndarray:
        """Fraction of the raw frame bits the codec actually sends at budget ``alpha``:
        piecewise linear in :attr:`alpha_used_curve`, never above ``alpha``.

        Args:
            alpha: budgets (any shape) in the table's :attr:`alpha_range`.

        Returns:
            float64 array of alpha's shape.

        Raises:
            TableError: a budget is NaN or outside the table's range (names it).
        """
        a = np.asarray(alpha, float)
        lo, hi = self.alpha_range
        bad = ~((a >= lo - 1e-9) & (a <= hi + 1e-9))
        if bad.any():
            raise TableError(f"alpha={float(a[bad].flat[0]):g} is outside the table's range "
                             f"[{lo:g}, {hi:g}] (table {self.path})")
        grid, used = self.alpha_used_curve
        return np.minimum(np.interp(a, grid, used), a)

    def predict(self, *, fused, alpha, latency_ms, distance_m,
                clamp_latency: bool | None = None, readings=None):
        """AP (IoU 0.5, IoU 0.7) of each geometry's fused configuration.

        Args:
            fused: ``[G, K]`` bool, collaborators the ego fuses (K <= 4, nearest first).
            alpha: ``[G, K]`` compression ratio in [0, 1] (1 = uncompressed).
            latency_ms: ``[G, K]`` data age >= 0, milliseconds.
            distance_m: ``[G, K]`` collaborator-to-ego distance, metres.
            clamp_latency: take ages beyond the table's largest one (``inf`` included) as
                that one (the collaborator's data is then at least as stale as the stalest
                measured); False: such a query raises. Default :data:`CLAMP_LATENCY`, the
                sweep's (the key ``clamp_latency``).
            readings: a :class:`scjax.readings.Readings` instead (its ``clamp_latency``).

        Only the fused entries are checked and used. Returns two float64 arrays ``[G]``,
        clipped to [0, 1].

        Raises:
            TableError: a fused entry is outside the table's range (names the field).
        """
        if clamp_latency is not None and readings is not None:
            raise TableError("clamp_latency and readings: give one (readings.clamp_latency)")
        clamp_latency = (readings.clamp_latency if readings is not None else CLAMP_LATENCY
                         if clamp_latency is None else clamp_latency)
        fused = np.asarray(fused, bool)
        if fused.ndim != 2 or fused.shape[1] > MAX_COLLABORATORS:
            raise TableError(f"fused must be [G, K] with K <= {MAX_COLLABORATORS}, "
                             f"got shape {fused.shape} (table {self.path})")
        arrs = {}
        for name, val in (("alpha", alpha), ("latency_ms", latency_ms),
                          ("distance_m", distance_m)):
            a = np.broadcast_to(np.asarray(val, float), fused.shape)
            ok = np.isfinite(a)
            if clamp_latency and name == "latency_ms":
                ok = ok | (a == np.inf)  # never delivered in time: as stale as it gets
            bad = fused & ~ok
            if bad.any():
                raise TableError(f"{name} must be finite where fused, got {float(a[bad][0])}")
            arrs[name] = np.where(fused, a, 0.0)
        self._check_range("alpha", arrs["alpha"], fused, *self.alpha_range)
        lat = arrs["latency_ms"]
        lat_lo, lat_hi = self.latency_range_ms
        if clamp_latency:
            self._check_range("latency_ms", lat, fused, lat_lo, np.inf)
            lat = np.minimum(lat, self.cells.latency_ms[-1])
        else:
            self._check_range("latency_ms", lat, fused, lat_lo, lat_hi)
        self._check_range("distance_m", arrs["distance_m"], fused, *self.distance_range_m)
        query = Query(fused, arrs["alpha"], lat, arrs["distance_m"])
        g = fused.shape[0]
        out = np.concatenate([self.rule.predict(query[i:i + _BLOCK])
                              for i in range(0, g, _BLOCK)] or [np.zeros((2, 0))], axis=1)
        if np.isnan(out).any():
            raise TableError(f"table {self.path}: a queried cell is missing (NaN)")
        out = np.clip(out, 0.0, 1.0)
        return out[0].astype(np.float64), out[1].astype(np.float64)

    def _check_range(self, name, a, fused, lo, hi):
        bad = fused & ((a < lo - 1e-9) | (a > hi + 1e-9))
        if bad.any():
            raise TableError(f"{name}={float(a[bad][0])} is outside the table's range "
                             f"[{lo}, {hi}] (table {self.path})")


def from_frame(frame: pd.DataFrame, provenance: dict, path: str | Path = "<memory>", *,
               join_rule: type | None = None) -> APTable:
    """A table from an in-memory frame (the builder validates the join rule with it).

    ``join_rule``: a rule class to use instead of the one provenance names (any class
    implementing :class:`~scjax.ap_table.rules.base.JoinRule`, e.g. a benchmark's).
    """
    return APTable(frame, dict(provenance), Path(path), join_rule=join_rule)


def load(name_or_path: str | Path = "default") -> APTable:
    """Load a table: a named one (``"default"``, ``"pose_noise"``: shipped in
    ``scjax/data/ap_table_<name>``), or a table directory / its ``table.csv``.

    The checksum of ``table.csv`` must match ``provenance["sha256"]``.

    Raises:
        TableError: unknown name / missing file, checksum mismatch, missing columns or
            provenance fields, a defective cell (one line naming the file and the field
            or cell).
    """
    return APTable(*files.read(name_or_path))
