"""Tests of scjax.oracle: the subsets of a geometry's collaborators and the oracle's choice.

Independent references: ``itertools.combinations`` over each geometry's present slots
(the subsets, enumerated one geometry at a time), and a Python loop over the subsets and
geometries for the oracle's choice; the real allocation and delivery for the bound
``Oracle >= max(C-AOL, SmartCooper)`` per geometry.
"""

from __future__ import annotations

import itertools

import jax.numpy as jnp
import numpy as np
import pytest

from scjax import allocation, delivery, judger, oracle
from scjax.errors import InputError

rng = np.random.default_rng(0)
PRESENT = rng.random((50, 4)) < 0.7


def test_subsets_are_the_powerset_of_the_present_slots():
    masks = oracle.subset_masks(PRESENT, 4)
    assert masks.shape == (16, 50, 4)
    for g in range(PRESENT.shape[0]):
        slots = np.flatnonzero(PRESENT[g])
        want = {frozenset(c) for r in range(len(slots) + 1)
                for c in itertools.combinations(slots, r)}
        got = {frozenset(np.flatnonzero(masks[s, g])) for s in range(16)}
        assert got == want
        assert not masks[0, g].any() and np.array_equal(masks[2 ** len(slots) - 1, g],
                                                         PRESENT[g])


def test_subset_index_inverts_the_masks():
    masks = oracle.subset_masks(PRESENT, 4)
    for s in range(16):
        idx = oracle.subset_index(masks[s] | ~PRESENT, PRESENT)  # absent slots ignored
        np.testing.assert_array_equal(masks[idx, np.arange(50)], masks[s])


def test_oracle_picks_the_loop_best_and_reports_its_ap():
    def evaluate(masks):
        w = np.array([0.3, -0.1, 0.2, -0.4])
        ap70 = 0.5 + (masks * w).sum(-1) + 0.01 * np.sin(np.arange(masks.shape[1]))
        return ap70 - 0.2, ap70

    out = oracle.oracle(evaluate, PRESENT, 4)
    ap50, ap70 = evaluate(oracle.subset_masks(PRESENT, 4))
    for g in range(50):
        best = max(range(16), key=lambda s: (ap70[s, g], -s))  # first maximum
        assert out["subset"][g] == best
        assert out["ap70"][g] == ap70[best, g] and out["ap50"][g] == ap50[best, g]
        # keeps exactly the present slots of positive weight
        np.testing.assert_array_equal(out["keep"][g], PRESENT[g] & np.array([1, 0, 1, 0], bool))


def test_bad_input_is_named():
    with pytest.raises(InputError, match="members=2: a geometry has 3"):
        oracle.subset_masks(np.ones((2, 3), bool), 2)
    with pytest.raises(InputError, match="members must be an integer in \\[0, 4\\], got 5"):
        oracle.subset_masks(np.ones((2, 3), bool), 5)
    with pytest.raises(InputError, match="NaN"):
        oracle.choose(np.array([[0.1], [np.nan]]))


def test_oracle_bounds_c_aol_and_smartcooper_with_the_real_allocation():
    # gains of a 4-collaborator highway scene batch, a synthetic AP that harms far, stale
    # collaborators (the mechanism the judger targets), the stand-in codec's bits
    g, k = 64, 4
    r = np.random.default_rng(3)
    dist = np.sort(r.uniform(5, 70, (g, k)), axis=1)
    gain = (10 ** (-(6.78 + 2 * np.log10(dist)) - 0.6)).astype(np.float32)  # PL at 5.9 GHz
    present = r.random((g, k)) < 0.85
    gain = np.where(present, gain, 0.0).astype(np.float32)
    score = np.where(present, np.clip(1.2 - dist / 60, 0, 1), 0.0)
    timing = delivery.Timing.from_names(age_charge="budget", processing_latency_s=0.01)
    codec = delivery.Codec.from_arrays([0.0, 0.2, 1.0], [0.0, 0.14, 1.0])

    def ap_of(keep, spec):
        res = allocation.allocate(spec, gain_linear=gain, tx_power_mw=8.0, bandwidth_hz=20e6,
                                  keep=keep, n_subchannels=4)
        d = delivery.deliver(jnp.asarray(res.capacity_bps), jnp.asarray(res.fused) & present,
                             compresses=True, timing=timing, codec=codec)
        fused, age = np.asarray(d.fused), np.asarray(d.age_s)
        gain_ap = np.where(fused, 0.1 * np.exp(-dist / 30) - 0.08 * (age > 0) * dist / 70, 0.0)
        ap70 = 0.3 + gain_ap.sum(1)
        return ap70 - 0.1, ap70

    caol = ap_of(None, "C-AOL")[1]
    keep = judger.judge(score_norm=score, distance_m=dist, n_cavs=5, d_max_m=70.0)
    smart = ap_of(keep, "SmartCooper")[1]

    def evaluate(masks):
        out = [ap_of(m, "SmartCooper") for m in masks]
        return np.stack([o[0] for o in out]), np.stack([o[1] for o in out])

    best = oracle.oracle(evaluate, present, 4)
    assert np.all(best["ap70"] >= caol) and np.all(best["ap70"] >= smart)
    assert np.any(best["ap70"] > np.maximum(caol, smart))  # the bound is not vacuous here
