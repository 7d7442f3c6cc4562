"""The setting-dependent stages over one scene chunk: allocation, delivery and the AP table
join, with the run's AP tables (and what is derived from them) loaded once.

A product's chunk task calls these (:class:`Stages`); a scheme's behaviour comes from its
description, :data:`scjax.allocation.SCHEMES`, read under the setting's
:class:`~scjax.readings.Readings` (:meth:`scjax.sweep.keys.Settings.readings`), so a stage
never tests a scheme's name. Timing is decided in one place, :func:`scjax.delivery.deliver`,
for every scheme (a scheme that does not compress sends its raw frame); the codec's
``alpha_used`` curve and, for ``adjuster=rd``, the single-link table come from the
setting's AP table.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import pickle
import threading
import uuid
from collections.abc import Callable
from typing import Any

import numpy as np

from scjax import allocation, ap_table, delivery
from scjax.allocation import SCHEMES
from scjax.ap_table.table import ClampCount
from scjax.sweep.keys import SCENE_STAGES, Settings, as_settings
from scjax.sweep.scenes import SceneChunk, latency_key, links

__all__ = ["RD_METRIC", "Stages", "clamp_count", "codec_of", "link_table_of", "metrics_of",
           "nothing_fused", "predict", "predict_metrics", "table_sha256"]

#: IoU of the AP the ``rd`` adjuster maximises (Table II's AP@0.7).
RD_METRIC = "ap70"
#: Geometries (rows) one stacked AP-table call reads at most
#: (:meth:`Stages.predict_metrics_stacked`): a chunk's deliveries of every scheme and
#: oracle subset in one call where they fit, so the join's temporaries stay bounded.
STACK_ROWS = 1 << 16
#: Bytes of allocations :class:`Stages` holds for the settings that share them (those that
#: differ only in keys after the allocation, e.g. ``age``).
ALLOCATION_MEMO_BYTES = 16 << 20


def predict(table, scene: SceneChunk, fused, alpha, age_s, *, clamp_latency: bool
            ) -> tuple[np.ndarray, np.ndarray]:
    """Per-geometry ``(ap50, ap70)`` from the AP table (no collaborator fused: the ego alone).

    ``fused``, ``alpha`` (the budget) and ``age_s`` (data age at fusion) are a delivery's
    (:func:`scjax.delivery.deliver`)."""
    ap50, ap70 = table.predict(fused=fused, alpha=alpha, latency_ms=np.asarray(age_s) * 1e3,
                               distance_m=scene.distance_m, clamp_latency=clamp_latency)
    return np.asarray(ap50, np.float64), np.asarray(ap70, np.float64)


def predict_metrics(table, scene: SceneChunk, fused, alpha, age_s, *, clamp_latency: bool
                    ) -> dict[str, np.ndarray]:
    """Per-geometry ``{metric: [G]}`` float64 for every metric the table predicts (AP@0.5,
    AP@0.7 and, where measured, ``bev_iou``) from one query (``APTable.predict_metrics``;
    a table without that method gives its ``predict``'s two AP arrays); the arguments as
    :func:`predict`."""
    return _table_metrics(table, fused=fused, alpha=alpha, latency_ms=np.asarray(age_s) * 1e3,
                          distance_m=scene.distance_m, clamp_latency=clamp_latency)


def _table_metrics(table, **q) -> dict[str, np.ndarray]:
    """``{metric: [G]}`` float64 of one query ``q`` (``APTable.predict``'s arguments)."""
    if not hasattr(table, "predict_metrics"):
        return _table_ap(table, **q)
    return {m: np.asarray(v, np.float64) for m, v in table.predict_metrics(**q).items()}


def _table_ap(table, **q) -> dict[str, np.ndarray]:
    """``{"ap50": [G], "ap70": [G]}`` float64 of one query ``q``: the AP rule alone."""
    return {m: np.asarray(v, np.float64)
            for m, v in zip(("ap50", "ap70"), table.predict(**q), strict=True)}


def metrics_of(table) -> tuple[str, ...]:
    """What an AP table predicts (``APTable.metrics``: AP@0.5, AP@0.7 and, where measured,
    ``bev_iou``); a table that says nothing predicts AP."""
    return tuple(getattr(table, "metrics", ("ap50", "ap70")))


def clamp_count(table, res: dict, n: int) -> ClampCount:
    """The fused links of a delivery's first ``n`` geometries and how many of them the
    table reads at its largest age (:meth:`scjax.ap_table.APTable.clamp_count`); none for a
    table that cannot say."""
    if not hasattr(table, "clamp_count"):
        return ClampCount()
    return table.clamp_count(fused=res["fused"][:n], latency_ms=np.asarray(res["age_s"][:n]) * 1e3)


def codec_of(table) -> delivery.Codec:
    """The codec of an AP table: its ``alpha_used`` curve (the fraction of the raw bits the
    codec sent at each budget when the table was measured, ``APTable.alpha_used_curve``);
    a table that offers none is taken to send its whole budget."""
    curve = getattr(table, "alpha_used_curve", None)
    return delivery.Codec.identity() if curve is None else delivery.Codec.from_arrays(*curve)


def link_table_of(table) -> delivery.LinkTable:
    """The AP table's single-link prediction (one fused collaborator) on its own grid of
    distance-bin centres, budgets and ages: what the ``rd`` adjuster maximises."""
    cells = table.cells
    grid = dict(distance_m=cells.distance_m, alpha=cells.alpha, age_ms=cells.latency_ms)
    col = 1 if RD_METRIC == "ap70" else 0

    def one_link(d, a, t):
        flat = [np.reshape(x, (-1, 1)) for x in (d, a, t)]
        out = table.predict(fused=np.ones(flat[0].shape, bool), alpha=flat[1], latency_ms=flat[2],
                            distance_m=flat[0])
        return np.asarray(out[col]).reshape(np.shape(d))

    alone = table.predict(fused=np.zeros((1, 1), bool), alpha=np.zeros((1, 1)),
                          latency_ms=np.zeros((1, 1)), distance_m=grid["distance_m"][:1, None])
    return delivery.LinkTable.from_callable(one_link, ap_alone=float(alone[col][0]), **grid)


def table_sha256(table) -> str:
    """sha256 of the table's whole state as loaded (cells, fitted rule, provenance, path); a
    table that cannot be pickled gets a fresh random token, which no checkpoint matches."""
    try:
        return hashlib.sha256(pickle.dumps(table, protocol=5)).hexdigest()
    except (pickle.PicklingError, TypeError, AttributeError):
        return f"unpicklable-{uuid.uuid4().hex}"


def nothing_fused(scene: SceneChunk) -> dict:
    """The delivery of a scene in which nothing is sent (1-CAV scenes), ``[c, K]`` each."""
    shape = scene.distance_m.shape
    zeros, no = np.zeros(shape), np.zeros(shape, bool)
    return dict(fused=no, transmits=no, late=no, alpha=zeros, age_s=zeros, bits_sent=zeros,
                transmit_time_s=zeros, bandwidth_hz=zeros, capacity_bps=zeros)


def _link_arguments(spec, scene: SceneChunk, keep, s) -> dict:
    """The link inputs :func:`~scjax.allocation.allocate` and
    :func:`~scjax.allocation.min_bandwidth_hz` share: the gains (absent slots silenced), the
    scheme's weights and judger mask, and the radio settings of ``s`` under their names."""
    return dict(
        gain_linear=links(scene),
        weights=scene.score_norm if spec.weighted else None,
        keep=keep if spec.uses_judger else None,
        tx_power_mw=s.tx_power_mw,
        frame_bits=s.frame_bits,
        frame_interval_s=s.frame_interval_s,
        noise_psd_dbm_hz=s.noise_psd_dbm_hz,
        noise_figure_db=s.noise_figure_db,
        solver=s.solver,
    )


class Stages:
    """The run's AP tables and the stages that read them, shared by its chunk tasks.

    Args:
        allocator: the allocation stage, an object with :func:`~scjax.allocation.allocate`
            and :func:`~scjax.allocation.min_bandwidth_hz` (default :mod:`scjax.allocation`;
            a test may hand a stand-in).
        load_table: AP table by name (default :func:`scjax.ap_table.load`).

    The methods take a point of a plan (key values) or its :class:`Settings`.
    """

    def __init__(self, allocator=None, load_table: Callable[[str], Any] | None = None):
        self.allocator = allocation if allocator is None else allocator
        self.load_table = ap_table.load if load_table is None else load_table
        self.tables: dict[str, Any] = {}
        self._conventions: dict[tuple[str, str], Any] = {}
        self._table_sha: dict[str, str] = {}
        self._codecs: dict[str, delivery.Codec] = {}
        self._link_tables: dict[tuple, delivery.LinkTable] = {}
        self._allocations: collections.OrderedDict[tuple, dict] = collections.OrderedDict()
        self._allocation_bytes = 0
        self._hold_allocations = True  # until a run says that none of its tasks share one
        self._lock = threading.RLock()  # the derived objects are built once

    def table(self, name: str, ap_convention: str | None = None):
        """The AP table ``name`` read in ``ap_convention`` (None: the table's declared one).

        A convention the table lacks raises :class:`~scjax.errors.TableError` naming it and
        the ones the table holds."""
        with self._lock:
            if name not in self.tables:
                self.tables[name] = self.load_table(name)
            base = self.tables[name]
            if ap_convention is None or ap_convention == getattr(base, "convention",
                                                                 ap_convention):
                return base
            key = (name, ap_convention)
            if key not in self._conventions:
                self._conventions[key] = base.with_convention(ap_convention)
            return self._conventions[key]

    def table_sha256(self, name: str) -> str:
        with self._lock:
            if name not in self._table_sha:
                self._table_sha[name] = table_sha256(self.table(name))
            return self._table_sha[name]

    def codec(self, name: str) -> delivery.Codec:
        with self._lock:
            if name not in self._codecs:
                self._codecs[name] = codec_of(self.table(name))
            return self._codecs[name]

    def link_table(self, name: str, ap_convention: str | None = None) -> delivery.LinkTable:
        with self._lock:
            if (name, ap_convention) not in self._link_tables:
                self._link_tables[name, ap_convention] = link_table_of(
                    self.table(name, ap_convention))
            return self._link_tables[name, ap_convention]

    @staticmethod
    def scheme(point, scheme: str) -> allocation.Scheme:
        """The description of ``scheme`` under the setting's allocation reading."""
        return SCHEMES[scheme].under(as_settings(point).readings().allocation)

    def keep(self, point, scene: SceneChunk) -> np.ndarray | None:
        """The judger's keep mask of the chunk (None in 1-CAV scenes, which send nothing)."""
        if scene.n_cavs == 1:
            return None
        return as_settings(point).readings().judger.keep(
            score_norm=scene.score_norm, distance_m=scene.distance_m, n_cavs=scene.n_cavs)

    def allocate(self, point, scheme: str, scene: SceneChunk, keep: np.ndarray | None
                 ) -> dict[str, np.ndarray]:
        """One scheme's allocation over a chunk (weights = normalised scores for a weighted
        scheme, the judger's mask for one that uses the judger): ``transmits``,
        ``capacity_bps`` and ``bandwidth_hz``, ``[c, K]``."""
        s = as_settings(point).view("allocation")
        spec = self.scheme(point, scheme)
        args = _link_arguments(spec, scene, keep, s) | dict(
            bandwidth_hz=s.bandwidth_hz, n_subchannels=s.n_subchannels,
            joint_power=s.joint_power)
        key = self._allocation_key(spec, scene, args)
        if key is not None:
            with self._lock:
                if (held := self._allocations.get(key)) is not None:
                    self._allocations.move_to_end(key)
                    return dict(held)
        res = self.allocator.allocate(spec, **args)
        out = dict(
            transmits=np.asarray(res.fused) & scene.present,
            capacity_bps=np.asarray(res.capacity_bps),
            bandwidth_hz=np.asarray(res.bandwidth_hz),
        )
        if key is not None:
            self._hold_allocation(key, out)
        return out

    def expect(self, tasks) -> None:
        """A run's tasks (``settings``, ``n_cavs``, ``chunk_index``, ``size`` each):
        allocations are held only if two of them read one scene chunk under the same
        allocation settings, the allocation reading aside (else holding them would only
        cost memory)."""
        def shared(t) -> tuple:
            view = as_settings(t.settings).view("allocation")
            return (t.n_cavs, t.chunk_index, t.size, t.settings.view(*SCENE_STAGES),
                    dataclasses.replace(view, allocation=None))

        counts = collections.Counter(shared(t) for t in tasks)
        with self._lock:
            self._hold_allocations = any(n > 1 for n in counts.values())
            if not self._hold_allocations:
                self._allocations.clear()
                self._allocation_bytes = 0

    def _allocation_key(self, spec, scene: SceneChunk, args: dict) -> tuple | None:
        """What an allocation is a function of (the scene's source, the scheme's rule, the
        judger mask, the scalar arguments), or None where it is not memoised: a chunk of
        no known source, or an allocation stage handed in (a stand-in may count calls)."""
        if not scene.source or self.allocator is not allocation or not self._hold_allocations:
            return None
        keep = args["keep"]
        scalars = tuple(sorted((k, v) for k, v in args.items()
                               if k not in ("gain_linear", "weights", "keep")))
        return (scene.source, spec, None if keep is None else np.asarray(keep, bool).tobytes(),
                scalars)

    def _hold_allocation(self, key: tuple, out: dict) -> None:
        """Hold ``out`` (read-only) for the next setting that asks, least recent first out."""
        for a in out.values():
            a.setflags(write=False)
        size = sum(a.nbytes for a in out.values()) + len(key[2] or b"")
        with self._lock:
            if key in self._allocations or size > ALLOCATION_MEMO_BYTES:
                return
            self._allocations[key] = out
            self._allocation_bytes += size
            while self._allocation_bytes > ALLOCATION_MEMO_BYTES:
                old_key, old = self._allocations.popitem(last=False)
                self._allocation_bytes -= (sum(a.nbytes for a in old.values())
                                           + len(old_key[2] or b""))

    def deliver(self, point, scheme: str, scene: SceneChunk, alloc: dict) -> dict:
        """The delivery of an allocation (:func:`scjax.delivery.deliver`), ``[c, K]`` each:
        ``fused``, ``alpha``, ``bits_sent``, ``transmit_time_s``, ``age_s``, ``late``,
        plus the allocation's ``transmits``, ``bandwidth_hz`` and ``capacity_bps``."""
        s = as_settings(point)
        timing = s.readings().timing
        table = (self.link_table(s.ap_table, s.ap_convention)
                 if timing.adjuster.needs_link_table else None)
        # NumPy arrays straight into the kernel (its call converts them as jnp.asarray
        # would, without three eager dispatches: a tenth of the grid's delivery time)
        out = delivery.deliver(alloc["capacity_bps"], alloc["transmits"],
                               compresses=SCHEMES[scheme].compresses, timing=timing,
                               codec=self.codec(s.ap_table),
                               distance_m=scene.distance_m, link_table=table,
                               key=latency_key(scene) if timing.latency_jitter_s > 0 else None)
        res = {f.name: np.asarray(getattr(out, f.name)) for f in dataclasses.fields(out)}
        return res | dict(transmits=alloc["transmits"], bandwidth_hz=alloc["bandwidth_hz"],
                          capacity_bps=alloc["capacity_bps"])

    def delivered(self, point, scheme: str, scene: SceneChunk, keep: np.ndarray | None
                  ) -> dict:
        """Allocation, then delivery, of one scheme over a chunk (nothing in 1-CAV scenes)."""
        if scene.n_cavs == 1:
            return nothing_fused(scene)
        return self.deliver(point, scheme, scene, self.allocate(point, scheme, scene, keep))

    def predict(self, point, scene: SceneChunk, res: dict) -> tuple[np.ndarray, np.ndarray]:
        """Per-geometry ``(ap50, ap70)`` of a delivery under the setting's AP table."""
        s: Settings = as_settings(point)
        return predict(self.table(s.ap_table, s.ap_convention), scene, res["fused"],
                       res["alpha"], res["age_s"], clamp_latency=s.readings().clamp_latency)

    def predict_metrics(self, point, scene: SceneChunk, res: dict) -> dict[str, np.ndarray]:
        """Per-geometry ``{metric: [G]}`` of a delivery under the setting's AP table, every
        metric it has from one query (:func:`predict_metrics`)."""
        s: Settings = as_settings(point)
        return predict_metrics(self.table(s.ap_table, s.ap_convention), scene, res["fused"],
                               res["alpha"], res["age_s"],
                               clamp_latency=s.readings().clamp_latency)

    def predict_stacked(self, point, scene: SceneChunk, runs: list[dict]
                        ) -> tuple[np.ndarray, np.ndarray]:
        """``(ap50, ap70)``, ``[S, c]`` each: :meth:`predict` of ``S`` deliveries over the
        same chunk, read stacked (:meth:`predict_metrics_stacked`, the AP rule alone)."""
        out = self._stacked(point, scene, runs, _table_ap)
        return out["ap50"], out["ap70"]

    def predict_metrics_stacked(self, point, scene: SceneChunk, runs: list[dict]
                                ) -> dict[str, np.ndarray]:
        """``{metric: [S, c]}``: :meth:`predict_metrics` of ``S`` deliveries over the same
        chunk, read with the deliveries stacked along the geometries, as many per call as
        :data:`STACK_ROWS` holds (at least one). The join is per geometry, so the values
        are :meth:`predict_metrics`'s of each, bit for bit; only the number of calls, each
        with its checks and the rule's two dozen array operations, goes down."""
        return self._stacked(point, scene, runs, _table_metrics)

    def _stacked(self, point, scene: SceneChunk, runs: list[dict], read
                 ) -> dict[str, np.ndarray]:
        """``read(table, **query) -> {metric: [G]}`` of the deliveries ``runs`` stacked
        along the geometries, :data:`STACK_ROWS` rows a call: ``{metric: [S, c]}``."""
        s: Settings = as_settings(point)
        table = self.table(s.ap_table, s.ap_convention)
        clamp = s.readings().clamp_latency
        c = scene.distance_m.shape[0]
        per_call = max(1, STACK_ROWS // max(c, 1))
        parts: dict[str, list[np.ndarray]] = {}
        for start in range(0, len(runs), per_call):
            group = runs[start:start + per_call]
            cat = lambda f, g=group: np.concatenate([f(r) for r in g])  # noqa: E731
            out = read(table, fused=cat(lambda r: np.asarray(r["fused"])),
                       alpha=cat(lambda r: np.asarray(r["alpha"])),
                       latency_ms=cat(lambda r: np.asarray(r["age_s"]) * 1e3),  # own dtype
                       distance_m=np.tile(scene.distance_m, (len(group), 1)),
                       clamp_latency=clamp)
            for m, v in out.items():
                parts.setdefault(m, []).append(v.reshape(len(group), c))
        return {m: np.concatenate(v) for m, v in parts.items()}

    def metrics(self, point) -> tuple[str, ...]:
        """What the setting's AP table predicts (:func:`metrics_of`)."""
        s: Settings = as_settings(point)
        return metrics_of(self.table(s.ap_table, s.ap_convention))

    def clamped(self, point, res: dict, n: int) -> ClampCount:
        """:func:`clamp_count` of a delivery under the setting's AP table (none counted
        when the setting does not clamp: such an age raises instead)."""
        s: Settings = as_settings(point)
        if not s.readings().clamp_latency:
            return ClampCount()
        return clamp_count(self.table(s.ap_table, s.ap_convention), res, n)

    def min_bandwidth_hz(self, point, scheme: str, scene: SceneChunk, keep, reading: str
                         ) -> np.ndarray:
        """``[c]`` each geometry's least total bandwidth of one scheme, Hz (``inf``:
        infeasible; 0 where it fuses nothing), under a minimum-bandwidth reading."""
        mb = as_settings(point).view("min_bandwidth")
        spec = self.scheme(point, scheme)
        if scene.n_cavs == 1 or not spec.fuses:
            return np.zeros(scene.distance_m.shape[0])
        w = self.allocator.min_bandwidth_hz(
            spec, **_link_arguments(spec, scene, keep, mb), alpha_target=mb.alpha_target,
            on_infeasible="inf", reading=reading)
        return np.asarray(w, np.float64)
