"""The Python API: :func:`run` a sweep from Python values, read its :class:`Results`, and
:func:`evaluate_scene` hand-made geometries under exactly the sweep's readings.

The same thin layer over the same objects as the command line (:mod:`scjax.sweep.cli`):
keys are validated by the same parsers with the same one-line messages, the same executor
(threads by default) runs the same tasks, and :meth:`Results.save` writes the bytes
``python -m scjax.sweep`` writes for the same keys. Nothing is written unless ``out=`` or
:meth:`Results.save` asks for it.

Example::

    import scjax
    res = scjax.run(power=[4, 8], geometries=2000)       # a list is a grid axis
    res.results                                          # tidy frame, 95% intervals
    res.contrast("SmartCooper", "C-AOL", "ap70")
    print(res.table2("ap70"))
    res.save("runs/power")                               # the CLI's bytes
    scjax.evaluate_scene(distances_m=[[12.0, 40.0]], bandwidth=50)
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from scjax.errors import InputError
from scjax.sweep import config, files, outputs
from scjax.sweep import executor as executors
from scjax.sweep.keys import KEYS, as_settings, format_value

__all__ = ["Results", "evaluate_scene", "run"]


# --- keys as Python values --------------------------------------------------------------


def _text(name: str, value) -> str:
    """One Python value as the command line's text for key ``name`` (the key's parser
    checks it then, with the command line's message)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float | np.integer | np.floating):
        if isinstance(value, float | np.floating) and math.isfinite(value) \
                and float(value).is_integer() and abs(value) < 1e16:
            return str(int(value))
        return repr(value.item() if isinstance(value, np.generic) else value)
    if isinstance(value, str):
        if "," in value:
            raise InputError(f"{name}={value}: a value may not hold a comma (give a list for "
                             "a grid)")
        return value
    raise InputError(f"{name}={value!r}: expected a number, a string, a bool, or a list of "
                     "them (a grid)")


def overrides_of(keys: Mapping[str, Any]) -> list[str]:
    """``{"power": [4, 8], "seed": 1}`` -> ``["power=4,8", "seed=1"]``: the command line's
    overrides for Python key values (a list or tuple is a grid axis; a scene mix is text,
    ``n_cavs="3+4"``)."""
    out = []
    for name, value in keys.items():
        if name not in KEYS:
            raise InputError(f"{name}: unknown key {name!r}{config.did_you_mean(name)} "
                             "(scjax.sweep.KEYS lists the keys)")
        items = list(value) if isinstance(value, list | tuple | np.ndarray) else [value]
        if not items:
            raise InputError(f"{name}=[]: empty list")
        out.append(f"{name}=" + ",".join(_text(name, v) for v in items))
    return out


# --- the results ------------------------------------------------------------------------


class Results:
    """What :func:`run` computed: tidy frames, their intervals, tables and figures.

    Frames (``None`` for a product the sweep lacks): :attr:`results` (one row per scheme
    and setting: ``ap50``, ``ap70``, each with its 95% paired bootstrap interval
    ``<metric>_ci_low``/``_ci_high`` at the ``ci`` level, and the link statistics),
    :attr:`contrasts`, :attr:`regimes`, :attr:`table1`, :attr:`min_bandwidth`,
    :attr:`score_distance`, and any other product's frames by their names
    (:data:`scjax.sweep.products.PRODUCTS`).
    """

    def __init__(self, plan, raw):
        self.plan = plan
        self._raw = raw

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)
        from scjax.sweep.pipeline import frame_names

        if name in frame_names():
            return getattr(self._raw, name)
        raise AttributeError(f"Results has no attribute {name!r} (frames: "
                             f"{', '.join(frame_names())})")

    def __repr__(self) -> str:
        from scjax.sweep.pipeline import frame_names

        held = [f"{n}[{len(f)}]" for n in frame_names() if (f := getattr(self._raw, n)) is not None]
        return f"Results(sweep={self.plan.name!r}, {', '.join(held)})"

    @property
    def config(self) -> dict:
        """The resolved configuration as config.json records it (keys, their units, the AP
        tables' provenance, the statistics' definitions, versions)."""
        return outputs.config_record(self.plan, self._raw)

    def contrast(self, a: str, b: str, metric: str = "ap70") -> pd.DataFrame:
        """The paired difference ``a - b`` of mean ``metric`` (``ap50``/``ap70``, or
        ``bev_iou`` under a table that measured it) per setting,
        with its bootstrap interval (the contrasts of :mod:`scjax.sweep.regimes`; ``b - a``
        is read negated)."""
        from scjax.sweep import regimes

        frame = self.contrasts
        if frame is None:
            raise InputError("contrast: this sweep has no scheme comparison")
        if metric not in regimes.METRICS:
            raise InputError(f"metric={metric!r}: must be one of {', '.join(regimes.METRICS)}")
        if not (frame.metric == metric).any():
            raise InputError(f"metric={metric!r}: this sweep's AP table has no {metric} "
                             f"(APTable.metrics)")
        for c in regimes.CONTRASTS:
            for sign, (x, y) in ((1.0, (c.better, c.base)), (-1.0, (c.base, c.better))):
                if (x, y) == (a, b):
                    rows = frame[(frame.contrast == c.name) & (frame.metric == metric)]
                    rows = rows.drop(columns=["contrast"]).reset_index(drop=True)
                    if sign < 0:
                        rows["difference"] = -rows["difference"]
                        rows["ci_low"], rows["ci_high"] = -rows["ci_high"], -rows["ci_low"]
                    return rows.assign(a=a, b=b)
        pairs = ", ".join(f"({c.better}, {c.base})" for c in regimes.CONTRASTS)
        raise InputError(f"contrast({a!r}, {b!r}): not a paired contrast of the sweep "
                         f"(pairs, either order: {pairs})")

    def table2(self, metric: str = "ap70") -> str:
        """Table II of ``metric`` (``ap50``/``ap70``, or ``bev_iou`` under a table that
        measured it) as markdown, as table2.md writes it."""
        from scjax.sweep import tables

        if self.results is None:
            raise InputError("table2: this sweep has no scheme comparison")
        if metric not in ("ap50", "ap70", "bev_iou"):
            raise InputError(f"metric={metric!r}: must be ap50, ap70 or bev_iou")
        if metric not in self.results.columns:
            raise InputError(f"metric={metric!r}: this sweep's AP table has no {metric} "
                             f"(APTable.metrics)")
        study = self.plan.study("schemes")
        meta = outputs.table_meta(self._raw, study.points[0])
        return tables.table2_markdown(self.results, study.varying, meta, metrics=(metric,))

    def figures(self) -> dict:
        """The sweep's figures, ``{file stem: matplotlib Figure}`` (drawn now; the files
        :meth:`save` writes are these)."""
        import importlib

        from scjax.sweep.products import PRODUCTS

        out = {}
        for product in PRODUCTS.values():
            if product.draws_figure and getattr(self._raw, product.frames[0]) is not None:
                for target, args, kwargs, stem in product.figures(self.plan, self._raw):
                    module, name = target.split(":")
                    out[stem] = getattr(importlib.import_module(module), name)(*args, **kwargs)
        return out

    def to_xarray(self):
        """The scheme comparison as an :class:`xarray.Dataset`: one data variable per
        column of :attr:`results` (AP, intervals, link statistics), dimensions ``scheme``
        and the sweep's axes (``power_mw``, ``bandwidth_mhz`` and the other varying keys).
        Needs xarray (``pip install 'scjax[xarray]'``)."""
        try:
            import xarray  # noqa: F401
        except ImportError:
            raise InputError("to_xarray: xarray is not installed (pip install "
                             "'scjax[xarray]')") from None
        if self.results is None:
            raise InputError("to_xarray: this sweep has no scheme comparison")
        study = self.plan.study("schemes")
        dims = ["scheme", *(KEYS[k].column for k in study.columns)]
        frame = self.results.copy()
        frame["scheme"] = pd.Categorical(frame.scheme, categories=list(dict.fromkeys(
            frame.scheme)), ordered=True)
        ds = frame.set_index(dims).to_xarray()
        ds = ds.assign_coords(scheme=ds.scheme.astype(str))
        ds.attrs.update(sweep=self.plan.name, overrides=list(self.plan.overrides))
        return ds

    def save(self, out, *, force: bool = False) -> Path:
        """Write every file ``python -m scjax.sweep`` writes for these keys into ``out``
        (atomically, with the same ownership rules as ``--out``/``--force``); the
        directory."""
        out = Path(out)
        files.check_out_dir(out)
        plan = _with_out(self.plan, out)
        files.check_owner(plan.out, outputs.planned_outputs(s.kind for s in plan.studies),
                          force=force)
        with outputs.staged_directory(plan.out, force=force) as stage:
            outputs.render(plan, self._raw, stage)
        return out


def _with_out(plan, out: Path):
    import dataclasses

    return dataclasses.replace(plan, out=out)


# --- run ------------------------------------------------------------------------------


def _interactive() -> bool:
    """A terminal on stderr, or a Jupyter kernel."""
    try:
        if sys.stderr.isatty():
            return True
    except (AttributeError, ValueError):
        pass
    shell = sys.modules.get("IPython")
    ip = getattr(shell, "get_ipython", lambda: None)() if shell is not None else None
    return ip is not None and "IPKernelApp" in getattr(ip, "config", {})


def run(sweep: str | None = None, *, progress: bool | None = None, executor=None,
        out: str | Path | None = None, force: bool = False, **keys) -> Results:
    """Run a sweep from Python values; the same sweep as ``python -m scjax.sweep``.

    Args:
        sweep: a built-in sweep's name or a sweep file's path (default as the command
            line: ``default`` without a grid, ``point`` with one).
        progress: a progress bar (tqdm's auto: a notebook widget or a terminal bar);
            default: on when stderr is a terminal or this is a notebook.
        executor: where the tasks run: ``"threads"`` (default, as the command line),
            ``"serial"``, ``"dask"``, or an :class:`scjax.sweep.executor.Executor`.
        out: also write the files into this directory (as :meth:`Results.save`).
        force: as ``--force`` when ``out`` is given.
        **keys: key values (``power=8``, ``age="continuous"``, ``clamp_latency=False``);
            a list or tuple is a grid axis (``threshold_4cav=[0.2, 0.3]``); a scene mix is
            text (``n_cavs="3+4"``). Unknown keys and bad values raise
            :class:`~scjax.errors.InputError` with the command line's one-line message.

    Returns:
        :class:`Results`.
    """
    from scjax._cache import enable_cache
    from scjax.sweep import pipeline

    plan = config.resolve(sweep, overrides_of(keys), None if out is None else str(out),
                          check_out=out is not None)
    enable_cache()
    show = _interactive() if progress is None else bool(progress)
    from tqdm.auto import tqdm

    owned = not isinstance(executor, executors.Executor)
    ex = executors.make_executor(executor) if owned else executor
    try:
        runner = pipeline.Runner(plan, executor=ex)
        runner.load_tables()  # a bad table fails here, before any work
        with tqdm(total=runner.total_chunks(), desc=f"sweep {plan.name}", unit="task",
                  disable=not show, leave=False) as bar:
            runner.tick = bar.update
            raw = runner.run()
    finally:
        if owned:
            ex.close()
    res = Results(plan, raw)
    if out is not None:
        res.save(out, force=force)
    return res


# --- one hand-made scene ----------------------------------------------------------------


def evaluate_scene(*, distances_m, gains_linear=None, scores_norm=None,
                   schemes: Iterable[str] | None = None, **keys) -> pd.DataFrame:
    """Hand-made geometries under exactly the sweep's readings: one row per scheme,
    geometry and collaborator.

    Args:
        distances_m: ``[G, K]`` (or ``[K]``) collaborator-to-ego distances, m, nearest
            first, K <= 4 collaborators (every one present).
        gains_linear: ``[G, K]`` linear link gains (default: each link's median LOS gain,
            TR 37.885 path loss with the antennas' gains and no shadowing or fading).
        scores_norm: ``[G, K]`` normalised coverage scores (default: the closed-form Eq. 5
            score at each distance, normalised as the key ``normalisation`` says).
        schemes: scheme names (default: all of :data:`scjax.allocation.SCHEMES`).
        **keys: the sweep's keys as Python values (single values only), e.g. ``power=8``,
            ``bandwidth=50``, ``allocation="weighted"``.

    Returns:
        columns ``scheme, geometry, collaborator, distance_m, gain_linear, score_norm,
        keep, share, bandwidth_hz, capacity_bps, budget, bits_sent, transmit_time_ms,
        age_ms, late, fused, ap50, ap70`` (the AP is the geometry's, from the AP table;
        ``share`` the fraction of the band W).
    """
    import jax

    from scjax import allocation, channel, coverage, judger
    from scjax.allocation.schemes import scheme_of
    from scjax.sweep.scenes import SLOTS, SceneChunk
    from scjax.sweep.stages import Stages

    for name, value in keys.items():
        if isinstance(value, list | tuple | np.ndarray):
            raise InputError(f"{name}={value!r}: evaluate_scene takes one value per key")
    plan = config.resolve("point", overrides_of(keys), None, check_out=False)
    s = as_settings(plan.study("schemes").points[0])
    dist = _links_array("distances_m", distances_m)
    g, k = dist.shape
    if not 1 <= k <= SLOTS:
        raise InputError(f"distances_m: {k} collaborators per geometry, must be 1 to {SLOTS}")
    if not np.all(np.isfinite(dist) & (dist > 0)):
        raise InputError("distances_m: must be finite and > 0 (m)")
    radii = dict(d_single_m=s.d_single_m, d_max_m=s.d_max_m)
    if gains_linear is None:
        cfg = channel.ChannelConfig(antenna_gain_dbi=s.antenna_gain_dbi)
        loss_db = np.asarray(channel.path_loss_db(dist, fc_ghz=cfg.fc_ghz), float)
        gain = 10.0 ** ((2.0 * cfg.antenna_gain_dbi - loss_db) / 10.0)
    else:
        gain = _links_array("gains_linear", gains_linear, dist.shape)
        if not np.all(np.isfinite(gain) & (gain >= 0)):
            raise InputError("gains_linear: must be finite and >= 0")
    if scores_norm is None:
        score_m2 = np.asarray(coverage.exact_scores_m2(dist, **radii))
        norm = np.asarray(judger.normalised_score(score_m2, normalisation=s.normalisation,
                                                  **radii))
    else:
        norm = _links_array("scores_norm", scores_norm, dist.shape)
        if not np.all((norm >= 0) & (norm <= 1)):
            raise InputError("scores_norm: must lie in [0, 1]")
        score_m2 = np.full(dist.shape, np.nan)
    dtype = jax.dtypes.canonicalize_dtype(np.float64)  # the sweep's (float32 unless x64)
    pad = lambda a, fill: np.concatenate(  # noqa: E731  (absent slots: gain 0, not present)
        [a, np.full((g, SLOTS - k), fill, a.dtype)], axis=1)
    scene = SceneChunk(k + 1, pad(dist.astype(dtype), 0.0), pad(np.ones((g, k), bool), False),
                       pad(gain.astype(dtype), 0.0), pad(score_m2.astype(dtype), 0.0),
                       pad(norm.astype(dtype), 0.0))
    stages = Stages()
    table = stages.table(s.ap_table, s.ap_convention)
    hi = getattr(table, "distance_range_m", (0.0, math.inf))[1]
    if np.any(dist > hi):
        raise InputError(f"distances_m: beyond the AP table {s.ap_table!r}, whose cells reach "
                         f"{hi:g} m")
    keep = stages.keep(s, scene)
    names = list(allocation.SCHEMES) if schemes is None else list(schemes)
    for name in names:
        scheme_of(name)  # one-line InputError for an unknown name
    rows = []
    for name in names:
        res = stages.delivered(s, name, scene, keep)
        ap50, ap70 = stages.predict(s, scene, res)
        for gi in range(g):
            for ki in range(k):
                rows.append(dict(
                    scheme=name, geometry=gi, collaborator=ki, distance_m=float(dist[gi, ki]),
                    gain_linear=float(scene.gain_linear[gi, ki]),
                    score_norm=float(scene.score_norm[gi, ki]),
                    keep=bool(keep[gi, ki]) if keep is not None else False,
                    share=float(res["bandwidth_hz"][gi, ki] / s.bandwidth_hz),
                    bandwidth_hz=float(res["bandwidth_hz"][gi, ki]),
                    capacity_bps=float(res["capacity_bps"][gi, ki]),
                    budget=float(res["alpha"][gi, ki]), bits_sent=float(res["bits_sent"][gi, ki]),
                    transmit_time_ms=1e3 * float(res["transmit_time_s"][gi, ki]),
                    age_ms=1e3 * float(res["age_s"][gi, ki]), late=bool(res["late"][gi, ki]),
                    fused=bool(res["fused"][gi, ki]), ap50=float(ap50[gi]), ap70=float(ap70[gi])))
    return pd.DataFrame(rows)


def _links_array(name: str, value, shape=None) -> np.ndarray:
    try:
        a = np.asarray(value, float)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected numbers, got {format_value(value)!r}") from None
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.size == 0:
        raise InputError(f"{name}: expected [G, K] (or [K]) values, got shape {np.shape(value)}")
    if shape is not None and a.shape != shape:
        raise InputError(f"{name}: shape {a.shape} != distances_m's {shape}")
    return a
