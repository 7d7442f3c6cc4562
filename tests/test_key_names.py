"""A sweep key meets no rename on its way to the kernel (issue 9).

Every key of :data:`scjax.sweep.keys.KEYS` declares its :class:`~scjax.sweep.keys.Settings`
field (``Key.field``, SI units). Three checks keep that name the one the library uses:

* each field is a parameter (or a config field) of every library function that consumes
  it, read with :mod:`inspect` / :mod:`dataclasses` (:data:`CONSUMERS`), and the few keys
  the sweep consumes itself, not through a named parameter, say why
  (:data:`CONSUMED_BY_THE_SWEEP`); a new key must appear in one of the two;
* in the sweep's own code, every keyword argument given a settings field
  (``f(name=s.field)``) is named after that field (the call sites are parsed, so a
  rename at a call is caught even where the callee takes ``**kwargs``);
* every field is read somewhere in the sweep (no key is declared and then ignored).
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
from pathlib import Path

import pytest

from scjax import allocation, ap_table, channel, coverage, delivery, geometry, judger
from scjax.sweep import keys, pipeline, stats

SWEEP_DIR = Path(keys.__file__).parent


def _params(obj) -> set[str]:
    if dataclasses.is_dataclass(obj):
        return {f.name for f in dataclasses.fields(obj)}
    return set(inspect.signature(obj).parameters)


#: field -> the library functions (or config dataclasses) that receive it under that name.
CONSUMERS = {
    "tx_power_mw": (allocation.allocate, allocation.min_bandwidth_hz),
    "bandwidth_hz": (allocation.allocate,),
    "n_subchannels": (allocation.allocate,),
    "threshold_3cav": (judger.judge,),
    "threshold_4cav": (judger.judge,),
    "distance_factor": (judger.judge,),
    "d_single_m": (coverage.coverage_scores, coverage.exact_scores_m2, judger.normalised_score),
    "d_max_m": (coverage.coverage_scores, coverage.exact_scores_m2, judger.normalised_score,
                judger.judge),
    "normalisation": (judger.normalised_score,),
    "coverage_samples": (coverage.coverage_scores, coverage.coverage_scores_iid),
    "clamp_latency": (pipeline.predict, ap_table.APTable.predict),
    "frame_bits": (allocation.allocate, allocation.min_bandwidth_hz),
    "frame_interval_s": (allocation.allocate, allocation.min_bandwidth_hz),
    "noise_psd_dbm_hz": (allocation.allocate, allocation.min_bandwidth_hz),
    "noise_figure_db": (allocation.allocate, allocation.min_bandwidth_hz),
    "fading": (channel.ChannelConfig,),
    "blockage": (channel.ChannelConfig,),
    "shadowing_sigma_db": (channel.ChannelConfig,),
    "antenna_gain_dbi": (channel.ChannelConfig,),
    "antenna_height_m": (channel.ChannelConfig,),
    "vehicle_height_m": (channel.ChannelConfig,),
    "k_factor_sigma_db": (channel.ChannelConfig,),
    "vehicles_per_lane": (geometry.HighwayConfig,),
    "collaborator_range_m": (geometry.HighwayConfig,),
    "joint_power": (allocation.allocate,),
    "age": (delivery.Timing.from_names,),
    "late": (delivery.Timing.from_names,),
    "adjuster": (delivery.Timing.from_names,),
    "age_charge": (delivery.Timing.from_names,),
    "processing_latency_s": (delivery.Timing,),
    "latency_jitter_s": (delivery.Timing,),
    "solver": (allocation.allocate, allocation.min_bandwidth_hz),
    "alpha_target": (allocation.min_bandwidth_hz,),
    "bootstrap_resamples": (stats.bootstrap_mean_ci, stats.ResampleMeans),
    "ci_level": (stats.bootstrap_mean_ci, stats.percentile_interval),
    "seed": (stats.bootstrap_mean_ci,),
    "bootstrap_blocks_above": (stats.bootstrap_mean_ci, stats.ResampleMeans),
}

#: field -> why no library function takes it as a parameter of that name.
CONSUMED_BY_THE_SWEEP = {
    "seed": "also the root of the scene PRNG keys (pipeline.scene_key folds it with the scene "
            "size and chunk index; the kernels take the derived key, first argument)",
    "n_geometries": "the sweep splits it over the scene mix (pipeline.scene_split) and streams "
                    "it in chunks; each kernel sees its chunk's array shape",
    "n_cavs": "the scene mix (a tuple); each sampler call gets one scene size as "
              "sample_highway(n_cavs=...), the same name",
    "chunk_size": "the streaming chunk of the sweep's own loop (array shapes downstream)",
    "coverage": "selects the estimator: coverage.coverage_scores (mc) or "
                "coverage.exact_scores_m2 (exact)",
    "ap_table": "the table's name or path, passed positionally to ap_table.load(name_or_path)",
    "ap_convention": "picks the table's columns: Runner.table(ap_table, ap_convention) reads "
                     "the loaded table through APTable.with_convention",
    "allocation": "names an allocation reading (allocation.ALLOCATION_READINGS), applied to a "
                  "scheme's description by Scheme.under(reading) before allocate sees it",
    "min_bandwidth_quantile": "the statistic's q of the generic "
                              "stats.quantile_over_geometries(values, q), applied after the kernel",
}


def _fields():
    return [k.field for k in keys.KEYS.values()]


def test_every_key_is_either_consumed_by_name_or_explained():
    missing = [f for f in _fields() if f not in CONSUMERS and f not in CONSUMED_BY_THE_SWEEP]
    assert not missing, f"declare how these keys reach their kernel: {missing}"
    stale = (set(CONSUMERS) | set(CONSUMED_BY_THE_SWEEP)) - set(_fields())
    assert not stale, f"not a Settings field any more: {sorted(stale)}"


@pytest.mark.parametrize("field", sorted(CONSUMERS))
def test_the_consumer_takes_the_field_under_its_own_name(field):
    for fn in CONSUMERS[field]:
        assert field in _params(fn), f"{fn.__qualname__} has no parameter {field!r}"


def _sweep_sources():
    return sorted(SWEEP_DIR.rglob("*.py"))


def _settings_keywords():
    """``(file, line, keyword, field)`` of every ``f(keyword=<name>.<field>)`` in the sweep."""
    fields = set(_fields())
    found = []
    for path in _sweep_sources():
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.Call):
                continue
            for kw in node.keywords:
                val = kw.value
                if (kw.arg is not None and isinstance(val, ast.Attribute)
                        and isinstance(val.value, ast.Name) and val.attr in fields):
                    found.append((path.name, kw.lineno, kw.arg, val.attr))
    return found


def test_the_sweep_passes_each_field_under_its_own_name():
    found = _settings_keywords()
    # The parser sees the call sites (a check that finds nothing checks nothing).
    assert {"tx_power_mw", "collaborator_range_m", "coverage_samples",
            "bootstrap_resamples", "ci_level"} <= {f for *_, f in found}
    renamed = [f"{p}:{line}: {kw}=...{f}" for p, line, kw, f in found if kw != f]
    assert not renamed, "renamed on the way to the kernel: " + "; ".join(renamed)


def test_every_field_is_read_by_the_sweep():
    read = set()
    for path in _sweep_sources():
        tree = ast.parse(path.read_text())
        if path.name == "keys.py":  # only where a setting's Readings are built
            tree = next(n for n in ast.walk(tree)
                        if isinstance(n, ast.FunctionDef) and n.name == "_readings")
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute):
                read.add(node.attr)
    unread = [f for f in _fields() if f not in read]
    assert not unread, f"declared but never read by the sweep: {unread}"
