"""Tests of scjax.sweep.stages: what the stages share between calls.

Independent reference: the same stage computed afresh (a new :class:`Stages`, or one call
per delivery), compared bit for bit.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from scjax import allocation
from scjax.sweep import keys, scenes
from scjax.sweep.stages import Stages


@pytest.fixture(scope="module")
def chunk():
    s = keys.as_settings(dict(keys.defaults(), coverage_samples=64))
    return s, scenes.compute_scene_chunk(s, 4, 0, 64)


def test_settings_that_differ_after_the_allocation_share_its_result(chunk, monkeypatch):
    """A setting differing only in a later key (``age``) reads the allocation the first
    computed, without the kernel; another power, another judger mask or a chunk of no
    known source computes its own; every one equals a fresh computation bit for bit."""
    s, scene = chunk
    calls = []
    real = allocation.allocate
    monkeypatch.setattr(allocation, "allocate", lambda *a, **k: calls.append(1) or real(*a, **k))
    stages = Stages()
    keep = stages.keep(s, scene)
    first = stages.allocate(s, "SmartCooper", scene, keep)
    later = keys.as_settings(dict(keys.defaults(), coverage_samples=64, age="continuous"))
    assert later != s
    again = stages.allocate(later, "SmartCooper", scene, keep)
    assert len(calls) == 1 and all(again[k] is first[k] for k in first)
    stages.allocate(s, "SmartCooper", scene, ~keep & scene.present)
    stages.allocate(dataclasses.replace(s, tx_power_mw=2.0), "SmartCooper", scene, keep)
    stages.allocate(s, "SmartCooper", dataclasses.replace(scene, source=()), keep)
    assert len(calls) == 4
    fresh = Stages().allocate(s, "SmartCooper", scene, keep)
    for k in fresh:
        np.testing.assert_array_equal(again[k], fresh[k])
    with pytest.raises(ValueError, match="read-only"):
        again["capacity_bps"][0, 0] = 1.0


def test_stacked_predictions_are_each_deliverys_own(chunk):
    """predict_stacked over the schemes' deliveries (float32 and the float64 of a delivery
    with nothing sent) equals predict of each, bit for bit (the join is per geometry)."""
    from scjax.sweep.stages import nothing_fused

    s, scene = chunk
    stages = Stages()
    keep = stages.keep(s, scene)
    runs = [stages.delivered(s, name, scene, keep) for name in allocation.SCHEMES]
    runs.append(nothing_fused(scene))
    ap50, ap70 = stages.predict_stacked(s, scene, runs)
    assert ap50.shape == ap70.shape == (len(runs), scene.distance_m.shape[0])
    for i, res in enumerate(runs):
        one50, one70 = stages.predict(s, scene, res)
        np.testing.assert_array_equal(ap50[i], one50)
        np.testing.assert_array_equal(ap70[i], one70)


@pytest.mark.parametrize("stack_rows", [1, 3 * 10**9])  # a call per delivery; all in one
def test_stacked_metrics_are_each_deliverys_own(chunk, monkeypatch, stack_rows):
    """predict_metrics_stacked over every scheme's delivery and one with nothing sent
    equals predict_metrics of each, bit for bit, however many deliveries a call reads."""
    from scjax.sweep import stages as stages_module
    from scjax.sweep.stages import nothing_fused

    monkeypatch.setattr(stages_module, "STACK_ROWS", stack_rows)
    s, scene = chunk
    stages = Stages()
    keep = stages.keep(s, scene)
    runs = [stages.delivered(s, name, scene, keep) for name in allocation.SCHEMES]
    runs.insert(1, nothing_fused(scene))  # float64 ages among float32 ones
    got = stages.predict_metrics_stacked(s, scene, runs)
    assert list(got) == list(stages.metrics(s))
    for i, res in enumerate(runs):
        for metric, values in stages.predict_metrics(s, scene, res).items():
            assert got[metric].shape == (len(runs), scene.distance_m.shape[0])
            np.testing.assert_array_equal(got[metric][i], values)


def test_a_run_whose_tasks_share_no_allocation_holds_none(chunk, monkeypatch):
    """Stages.expect: tasks that read one chunk under allocation settings differing only
    in later keys (age) turn the holding on; one setting's tasks alone turn it off."""
    from types import SimpleNamespace

    s, scene = chunk
    later = keys.as_settings(dict(keys.defaults(), coverage_samples=64, age="continuous"))
    task = lambda settings: SimpleNamespace(settings=settings, n_cavs=4, chunk_index=0,  # noqa: E731
                                            size=64)
    stages = Stages()
    keep = stages.keep(s, scene)
    stages.expect([task(s), task(later)])
    first = stages.allocate(s, "SmartCooper", scene, keep)
    assert stages.allocate(later, "SmartCooper", scene, keep)["capacity_bps"] is \
        first["capacity_bps"]
    stages.expect([task(s), task(dataclasses.replace(s, tx_power_mw=2.0))])
    assert not stages._allocations
    again = stages.allocate(s, "SmartCooper", scene, keep)
    assert again["capacity_bps"] is not first["capacity_bps"] and not stages._allocations
    np.testing.assert_array_equal(again["capacity_bps"], first["capacity_bps"])
