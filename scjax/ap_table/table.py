"""A loaded AP table: its cells, join rule and AP conventions behind one ``predict``, and
the map-view vehicle IoU behind ``predict_bev_iou`` where the table measured it."""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np
import pandas as pd

from scjax.ap_table import conventions, files, rules
from scjax.ap_table.grid import MAX_COLLABORATORS, Cells, build_cells
from scjax.ap_table.rules.base import Query
from scjax.errors import TableError

__all__ = ["BEV_COLUMNS", "CLAMP_LATENCY", "APTable", "ClampCount", "from_frame", "load"]

#: Whether :meth:`APTable.predict` takes ages beyond the table's largest as that one, by
#: default (the sweep's key ``clamp_latency`` defaults to it).
CLAMP_LATENCY = True

_BLOCK = 16_384  # geometries per evaluation block: bounds the temporaries at ~10 MB
#: The map-view vehicle IoU of a cell and its standard error (optional columns).
BEV_COLUMNS = ("bev_iou", "bev_iou_se")


@dataclasses.dataclass(frozen=True)
class ClampCount:
    """Fused links of one or more queries and how many of them are read at the table's
    largest data age because theirs lies beyond it (``clamp_latency``;
    :meth:`APTable.clamp_count`).

    Counts add (``a + b``), so a sweep sums its chunks' and warns once.
    """

    links: int = 0
    latency: int = 0
    latency_max_ms: float = 0.0  # the table's largest age (where they were read)
    worst_ms: float = 0.0  # the largest age asked

    def __add__(self, other: ClampCount) -> ClampCount:
        return ClampCount(self.links + other.links, self.latency + other.latency,
                          max(self.latency_max_ms, other.latency_max_ms),
                          max(self.worst_ms, other.worst_ms))

    def warning(self, table: str) -> str | None:
        """One line for stderr, or None when nothing was clamped."""
        if not self.latency:
            return None
        share = 100.0 * self.latency / max(self.links, 1)
        if self.worst_ms == np.inf:
            worst = "some never delivered"
        elif self.worst_ms >= 1e4:
            worst = f"up to {self.worst_ms / 1e3:.0f} s"
        else:
            worst = f"up to {self.worst_ms:g} ms"
        return (f"warning: AP table {table}: {share:.3g}% of the fused links read from it "
                f"({self.latency} of {self.links}) had a data age beyond its "
                f"{self.latency_max_ms:g} ms ({worst}) and were read at "
                f"{self.latency_max_ms:g} ms (clamp_latency)")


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
        metrics: what ``predict`` and ``predict_bev_iou`` give: ``("ap50", "ap70")``, and
            ``"bev_iou"`` where the table has the columns ``bev_iou``, ``bev_iou_se``
            (tables built before it was measured, and OpenCOOD imports, have not).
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
        _check_alpha_used(frame, path)
        self._ap_columns = conventions.ap_columns(self.convention, declared)
        self.cells: Cells = build_cells(frame, self._ap_columns, path,
                                        binned_distance=self._rule_cls.binned_distance)
        self.rule = self._rule_cls.fit(self.cells)
        self._views: dict[str, APTable] = {self.convention: self}
        has_bev = all(c in frame.columns for c in BEV_COLUMNS)
        self.metrics = ("ap50", "ap70", "bev_iou") if has_bev else ("ap50", "ap70")
        lo = float(frame["distance_lo_m"].min()) if "distance_lo_m" in frame else 0.0
        hi = float(frame["distance_hi_m"].max()) if "distance_hi_m" in frame else np.inf
        self._distance_range_m = (lo, hi)  # read by every query: not from the frame each time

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
        return self._distance_range_m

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

    @functools.cached_property
    def bev_rule(self):
        """The join rule fitted to the ``bev_iou`` cells (the same rule as the AP's: both
        leading entries of its cells are the BEV IoU).

        Raises:
            TableError: the table has no BEV IoU (says so and how to get one).
        """
        if "bev_iou" not in self.metrics:
            raise TableError(f"AP table {self.path} has no map-view vehicle IoU (columns "
                             f"{', '.join(BEV_COLUMNS)}): it predates the metric or was "
                             "imported; rebuild it with python -m scjax.perception.build_table")
        cells = build_cells(self.frame, ("bev_iou", "bev_iou"), self.path,
                            binned_distance=self._rule_cls.binned_distance)
        return self._rule_cls.fit(cells)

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
            :meth:`clamp_count` says how many fused links a query clamps.

        Only the fused entries are checked and used. Returns two float64 arrays ``[G]``,
        clipped to [0, 1].

        Raises:
            TableError: a fused entry is outside the table's range (names the field).
        """
        query = self._query(fused, alpha, latency_ms, distance_m,
                            _clamp_of(clamp_latency, readings))
        out = self._run(self._joint_rule or self.rule, query)
        return out[0].astype(np.float64), out[1].astype(np.float64)

    def predict_bev_iou(self, *, fused, alpha, latency_ms, distance_m,
                        clamp_latency: bool | None = None, readings=None) -> np.ndarray:
        """Map-view vehicle IoU ``[G]`` (float64, clipped to [0, 1]) of each geometry's
        fused configuration, by the table's join rule over its ``bev_iou`` cells; the
        arguments as :meth:`predict`.

        Raises:
            TableError: as :meth:`predict`, or the table has no BEV IoU (:attr:`metrics`).
        """
        # the three-metric rule's third row, or the BEV rule's (which refuses a table
        # without a BEV IoU, saying how to get one)
        joint = self._joint_rule
        rule, row = (joint, 2) if joint is not None else (self.bev_rule, 0)
        query = self._query(fused, alpha, latency_ms, distance_m,
                            _clamp_of(clamp_latency, readings))
        return self._run(rule, query)[row].astype(np.float64)

    def predict_metrics(self, *, fused, alpha, latency_ms, distance_m,
                        clamp_latency: bool | None = None, readings=None) -> dict:
        """Every metric the table predicts, from one query: ``{metric: [G]}`` (float64,
        clipped to [0, 1]) for each of :attr:`metrics`; the arguments as :meth:`predict`.
        The values are :meth:`predict`'s and :meth:`predict_bev_iou`'s bit for bit (the rule
        reads each metric's cells on its own), in one pass of the rule over the three
        metrics' cells where the table has the BEV IoU.

        Raises:
            TableError: as :meth:`predict`.
        """
        query = self._query(fused, alpha, latency_ms, distance_m,
                            _clamp_of(clamp_latency, readings))
        rule = self._all_rule if "bev_iou" in self.metrics else self.rule
        out = self._run(rule, query).astype(np.float64)
        return dict(zip(self.metrics, out, strict=True))

    @functools.cached_property
    def _joint_rule(self):
        """The rule over all three metrics, which :meth:`predict` and
        :meth:`predict_bev_iou` read from where the table has a BEV IoU, its rule reads any
        number of metrics (``any_metrics``: mitigated_count; second_order's arrays are AP's
        two) and the BEV cells are readable (else None: each method its own rule). The rule
        reads each metric's cells on its own, so these are the AP rule's and the BEV rule's
        bits (tested), from one compiled program of the per-link kernel
        (:mod:`~scjax.ap_table.rules.probe_worth`) per table."""
        if "bev_iou" not in self.metrics or not getattr(self._rule_cls, "any_metrics", False):
            return None
        try:
            return self._all_rule
        except TableError:  # a BEV IoU predict_bev_iou refuses: AP still works
            return None

    @functools.cached_property
    def _all_rule(self):
        """The join rule over AP@0.5, AP@0.7 and the BEV IoU at once (a table with it)."""
        self.bev_rule  # noqa: B018 -- the BEV IoU's own checks and message
        cols = (*self._ap_columns, "bev_iou")
        return self._rule_cls.fit(build_cells(self.frame, cols, self.path,
                                              binned_distance=self._rule_cls.binned_distance))

    def clamp_count(self, *, fused, latency_ms) -> ClampCount:
        """How many of the fused links (``fused [G, K]``) have an age (``latency_ms``,
        broadcast) beyond the table's largest, so that :meth:`predict` with
        ``clamp_latency`` reads them at that one."""
        fused = np.asarray(fused, bool)
        lat = np.broadcast_to(np.asarray(latency_ms, float), fused.shape)
        top = float(self.cells.latency_ms[-1])
        over = fused & (lat > top)
        return ClampCount(int(fused.sum()), int(over.sum()), top,
                          float(lat[over].max()) if over.any() else 0.0)

    def _query(self, fused, alpha, latency_ms, distance_m, clamp_latency) -> Query:
        """The checked query (ages clamped when asked).

        Each value is read where fused (0 elsewhere) and checked on that masked array in
        a pass or two (a finiteness test, its minimum and maximum); only a query that
        fails one is checked again entry by entry, for the message naming its first bad
        value.
        """
        fused = np.asarray(fused, bool)
        if fused.ndim != 2 or fused.shape[1] > MAX_COLLABORATORS:
            raise TableError(f"fused must be [G, K] with K <= {MAX_COLLABORATORS}, "
                             f"got shape {fused.shape} (table {self.path})")
        arrs = {}
        for name, val in (("alpha", alpha), ("latency_ms", latency_ms),
                          ("distance_m", distance_m)):
            a = np.broadcast_to(np.asarray(val, float), fused.shape)
            arrs[name] = np.where(fused, a, 0.0)
            if not np.isfinite(arrs[name]).all():
                self._check_finite(name, a, fused, clamp_latency and name == "latency_ms")
        lat_lo, lat_hi = self.latency_range_ms
        self._check_range("alpha", arrs["alpha"], fused, *self.alpha_range)
        self._check_range("latency_ms", arrs["latency_ms"], fused, lat_lo,
                          np.inf if clamp_latency else lat_hi)
        self._check_range("distance_m", arrs["distance_m"], fused, *self.distance_range_m)
        if clamp_latency:
            np.minimum(arrs["latency_ms"], self.cells.latency_ms[-1], out=arrs["latency_ms"])
        return Query(fused, arrs["alpha"], arrs["latency_ms"], arrs["distance_m"])

    @staticmethod
    def _check_finite(name, a, fused, inf_ok):
        """Every fused entry of ``a`` finite (``inf`` too where ``inf_ok``: an age never
        delivered in time, as stale as it gets); else the first that is not, named."""
        ok = np.isfinite(a) | (a == np.inf) if inf_ok else np.isfinite(a)
        bad = fused & ~ok
        if bad.any():
            raise TableError(f"{name} must be finite where fused, got {float(a[bad][0])}")

    def _run(self, rule, query: Query) -> np.ndarray:
        """``[M, G]`` of a fitted rule (M metrics), block by block, clipped to [0, 1]."""
        g = query.fused.shape[0]
        m = rule.cells.probe.shape[0]
        out = np.concatenate([rule.predict(query[i:i + _BLOCK])
                              for i in range(0, g, _BLOCK)] or [np.zeros((m, 0))], axis=1)
        if np.isnan(out).any():
            raise TableError(f"table {self.path}: a queried cell is missing (NaN)")
        return np.clip(out, 0.0, 1.0)

    def _check_range(self, name, a, fused, lo, hi):
        """Every fused entry of ``a`` (0 where not fused) in ``[lo, hi]`` (to 1e-9)."""
        if lo - 1e-9 <= 0.0 <= hi + 1e-9 and (a.size == 0 or (
                a.min() >= lo - 1e-9 and a.max() <= hi + 1e-9)):
            return  # (the entries not fused, 0, are in range: a's extremes decide)
        bad = fused & ((a < lo - 1e-9) | (a > hi + 1e-9))
        if bad.any():
            raise TableError(f"{name}={float(a[bad][0])} is outside the table's range "
                             f"[{lo}, {hi}] (table {self.path})")


def _clamp_of(clamp_latency, readings) -> bool:
    """The clamp a call asks for: ``clamp_latency``, or ``readings.clamp_latency``, or
    :data:`CLAMP_LATENCY`."""
    if clamp_latency is not None and readings is not None:
        raise TableError("clamp_latency and readings: give one (readings.clamp_latency)")
    return (readings.clamp_latency if readings is not None else CLAMP_LATENCY
            if clamp_latency is None else clamp_latency)


def from_frame(frame: pd.DataFrame, provenance: dict, path: str | Path = "<memory>", *,
               join_rule: type | None = None) -> APTable:
    """A table from an in-memory frame (the builder validates the join rule with it).

    ``join_rule``: a rule class to use instead of the one provenance names (any class
    implementing :class:`~scjax.ap_table.rules.base.JoinRule`, e.g. a benchmark's).
    """
    return APTable(frame, dict(provenance), Path(path), join_rule=join_rule)


def _check_alpha_used(frame: pd.DataFrame, path) -> None:
    """The probe and uniform cells' ``alpha_used`` (when the table has the column) are
    fractions of the raw bits, in [0, 1]: a NaN among a role's measured values was skipped
    by the curve's mean and moved the transmit columns, a negative one failed downstream
    naming neither file nor column. A role whose cells all lack it (a table that measured
    it on its probes only) contributes nothing to the curve, as before."""
    if "alpha_used" not in frame or "role" not in frame:
        return
    for role in ("probe", "uniform"):
        used = frame.loc[frame["role"].eq(role), "alpha_used"]
        values = pd.to_numeric(used, errors="coerce").to_numpy(float)
        if np.isnan(values).all() and used.isna().all():
            continue  # not measured for this role
        bad = ~((values >= 0.0) & (values <= 1.0))  # NaN (empty, text) included
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            row = used.index[i]
            raw = str(used.iloc[i])[:40]
            line = f", line {row + 2}" if isinstance(row, int | np.integer) else ""
            raise TableError(f"{path}: column alpha_used{line}: {raw!r} is not a fraction of "
                             "the raw bits in [0, 1]")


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
