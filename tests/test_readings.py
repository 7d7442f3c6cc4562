"""One set of readings (issue 24, item 4): ``Readings()`` is the sweep's defaults, and
``allocate``, ``deliver`` and ``APTable.predict`` under their own defaults give the numbers
the sweep computes for the same links; every scheme returns the same array type."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from scjax import allocation, ap_table, delivery
from scjax.errors import InputError
from scjax.readings import Judger, Readings
from scjax.sweep import keys, outputs, products, scenes
from scjax.sweep.stages import Stages, codec_of

DEFAULTS = keys.as_settings(keys.defaults() | {"coverage_samples": 64})


def test_the_default_readings_are_the_sweeps():
    assert Readings() == DEFAULTS.readings()
    r = Readings()
    assert r.allocation.name == keys.KEYS["allocation"].default == allocation.ALLOCATION_DEFAULT
    assert r.clamp_latency is keys.KEYS["clamp_latency"].default is ap_table.CLAMP_LATENCY
    assert (r.timing.age.name, r.timing.late.name, r.timing.adjuster.name) == tuple(
        keys.KEYS[k].default for k in ("age", "late", "adjuster"))
    assert r.judger == Judger(**{f: keys.KEYS[k].default for f, k in (
        ("threshold_3cav", "threshold_3cav"), ("threshold_4cav", "threshold_4cav"),
        ("distance_factor", "distance_factor"), ("d_max_m", "d_max"))})


def test_a_changed_key_changes_its_reading():
    s = keys.as_settings(keys.defaults() | {"allocation": "weighted", "age": "continuous",
                                             "clamp_latency": False, "threshold_4cav": 0.2})
    r = s.readings()
    assert r.allocation.name == "weighted" and r.timing.age.name == "continuous"
    assert r.clamp_latency is False and r.judger.threshold_4cav == 0.2
    with pytest.raises(InputError, match="allocation must be one of"):
        Readings(allocation="fair")


@pytest.fixture(scope="module")
def chunk():
    return scenes.compute_scene_chunk(DEFAULTS.view(*keys.SCENE_STAGES), 4, 0, 64)


@pytest.mark.parametrize("scheme", list(allocation.SCHEMES))
def test_the_low_level_defaults_give_the_sweeps_numbers(chunk, scheme):
    """By hand, with nothing but the functions' own defaults (and the judger's keep mask
    where the scheme needs it), one chunk of the default sweep gives the sweep's AP."""
    stages = Stages()
    table = stages.table("default")
    spec = allocation.SCHEMES[scheme]
    keep = Judger().keep(score_norm=chunk.score_norm, distance_m=chunk.distance_m, n_cavs=4)
    alloc = allocation.allocate(
        scheme, gain_linear=scenes.links(chunk), tx_power_mw=DEFAULTS.tx_power_mw,
        bandwidth_hz=DEFAULTS.bandwidth_hz, weights=chunk.score_norm,
        keep=keep if spec.uses_judger else None)
    assert isinstance(alloc.capacity_bps, jax.Array)  # No Fusion's too
    transmits = np.asarray(alloc.fused) & chunk.present
    d = delivery.deliver(jnp.asarray(alloc.capacity_bps), jnp.asarray(transmits),
                         compresses=spec.compresses, codec=codec_of(table))
    by_hand = table.predict(fused=np.asarray(d.fused), alpha=np.asarray(d.alpha),
                            latency_ms=np.asarray(d.age_s) * 1e3, distance_m=chunk.distance_m)
    sweep = stages.predict(DEFAULTS, chunk, stages.delivered(DEFAULTS, scheme, chunk, keep))
    for a, b in zip(by_hand, sweep, strict=True):
        assert np.asarray(a, np.float64).tobytes() == b.tobytes()
    # and the same through one Readings object
    r = DEFAULTS.readings()
    again = allocation.allocate(
        scheme, gain_linear=scenes.links(chunk), tx_power_mw=DEFAULTS.tx_power_mw,
        bandwidth_hz=DEFAULTS.bandwidth_hz, weights=chunk.score_norm,
        keep=keep if spec.uses_judger else None, readings=r)
    assert np.asarray(again.capacity_bps).tobytes() == np.asarray(alloc.capacity_bps).tobytes()


def test_deliver_names_the_scheme_it_delivers():
    """A scheme that does not compress (TWD) sends its raw frame whatever the timing."""
    c = jnp.asarray([[5e8, 2e8]])
    raw = delivery.deliver(c, c > 0, compresses=False)
    assert np.all(np.asarray(raw.alpha) == 1.0)
    assert np.all(np.asarray(raw.alpha) == np.asarray(
        delivery.deliver(c, c > 0, compresses=False, readings=Readings()).alpha))
    with pytest.raises(TypeError, match="compresses"):
        delivery.deliver(c, c > 0)  # the scheme's compression must be named
    with pytest.raises(InputError, match="compresses must be a bool"):
        delivery.deliver(c, c > 0, compresses="yes")


def test_the_table_clamps_as_the_sweep_does():
    table = ap_table.load("default")
    q = dict(fused=np.ones((1, 1), bool), alpha=np.ones((1, 1)), distance_m=np.full((1, 1), 30.0),
             latency_ms=np.full((1, 1), 1e6))
    assert table.predict(**q)[0] == table.predict(**q, readings=Readings())[0]
    with pytest.raises(Exception, match="latency_ms"):
        table.predict(**q, readings=dataclasses.replace(Readings(), clamp_latency=False))


def test_the_known_outputs_are_the_products_outputs():
    every = {"config.json", outputs.files.MARKER}
    for p in products.PRODUCTS.values():
        every |= set(p.outputs)
    assert set(outputs.KNOWN_OUTPUTS) == every
