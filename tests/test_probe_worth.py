"""The join rule's compiled kernels: the per-link worth (``scjax.ap_table.rules.probe_worth``)
and the mitigated_count rule's per-geometry part (``mitigated_combine``) give the NumPy
references' bits on the shipped table and a synthetic one, whatever the block, the place
in it, the collaborator count, or the branch of the baseline curve a value reads."""

from __future__ import annotations

import numpy as np
import pytest
from ap_synthetic import PROV, mitigated_frame
from hypothesis import given, settings
from hypothesis import strategies as st

from scjax import ap_table
from scjax.ap_table.rules import mitigated_combine as mc
from scjax.ap_table.rules import mitigated_count
from scjax.ap_table.rules import probe_worth as pw


@pytest.fixture(scope="module")
def rules(tmp_path_factory):
    """The shipped table's three-metric rule and a synthetic table's rule."""
    out = tmp_path_factory.mktemp("pw") / "t"
    ap_table.write(mitigated_frame(), PROV, out)
    return {"default": ap_table.load("default")._all_rule, "synthetic": ap_table.load(out).rule}


def _links(rule, n, seed, stale=0.3):
    """n links over (and a little beyond) the rule's grids; a share ``stale`` of them old
    and barely compressed, so that their cells read below the baseline (the log branch)."""
    rng = np.random.default_rng(seed)
    d, a, lat = rule.cells.probe_interpolator.grids
    dist = rng.uniform(0.0, d[-1] + 10.0, n)
    alpha = rng.uniform(a[0], 1.0, n)
    age = rng.uniform(0.0, lat[-1], n)
    old = rng.uniform(size=n) < stale
    alpha[old] = rng.uniform(a[0], 2 * a[0] + 1e-3, old.sum())
    age[old] = lat[-1]
    return dist, alpha, age


def _both(rule, links):
    args = (rule.cells.probe_interpolator, rule.baseline, rule.harm_cap, *links)
    return pw.probe_worth(*args), pw.probe_worth_reference(*args)


@pytest.mark.parametrize("name", ["default", "synthetic"])
def test_the_kernel_gives_the_references_bits_over_several_blocks(rules, name):
    rule = rules[name]
    links = _links(rule, 2 * pw.BLOCK_LINKS + 123, seed=1)
    got, want = _both(rule, links)
    assert got.shape == want.shape == (len(links[0]), *rule.cells.probe_interpolator.lead)
    np.testing.assert_array_equal(got, want)
    # both branches of the curve were read (else the test would not cover the flags)
    probe = rule.cells.probe_interpolator(*links)
    below = probe < rule.baseline[:, :1][None, :, :]
    assert below.any() and (~below).any()


@settings(max_examples=15, deadline=None)
@given(n=st.integers(1, 300), seed=st.integers(0, 10_000), stale=st.floats(0.0, 1.0))
def test_a_short_query_gives_the_references_bits(rules, n, seed, stale):
    got, want = _both(rules["default"], _links(rules["default"], n, seed, stale))
    np.testing.assert_array_equal(got, want)


def test_a_links_value_does_not_depend_on_its_block_or_place(rules):
    rule = rules["default"]
    links = _links(rule, pw.BLOCK_LINKS + 50, seed=2)
    whole, _ = _both(rule, links)
    order = np.random.default_rng(3).permutation(len(links[0]))
    shuffled, _ = _both(rule, [x[order] for x in links])
    np.testing.assert_array_equal(shuffled, whole[order])
    one, _ = _both(rule, [x[7:8] for x in links])
    np.testing.assert_array_equal(one[0], whole[7])


def test_no_links_is_an_empty_answer(rules):
    got, want = _both(rules["default"], [np.zeros(0)] * 3)
    assert got.shape == want.shape == (0, 3, 4)


def test_the_rule_predicts_the_references_values(rules, monkeypatch):
    """MitigatedCount.predict through the kernels == through the NumPy references."""
    table = ap_table.load("default")
    rng = np.random.default_rng(4)
    g = 3000
    fused = rng.uniform(size=(g, 3)) < 0.7
    q = dict(alpha=rng.uniform(0.0, 1.0, (g, 3)), latency_ms=rng.uniform(0, 2000, (g, 3)),
             distance_m=rng.uniform(0, 80, (g, 3)))
    got = table.predict_metrics(fused=fused, **q)
    monkeypatch.setattr(mitigated_count, "probe_worth", pw.probe_worth_reference)
    monkeypatch.setattr(mitigated_count, "combine", mc.combine_reference)
    want = table.predict_metrics(fused=fused, **q)
    for metric in table.metrics:
        np.testing.assert_array_equal(got[metric], want[metric])


def _geometries(rule, g, k, seed, p_fused=0.7, stale=0.3):
    """Worth of the fused links of g geometries of k slots, and what combine reads."""
    rng = np.random.default_rng(seed)
    fused = rng.uniform(size=(g, k)) < p_fused
    links = _links(rule, int(fused.sum()), seed + 1, stale)
    worth = pw.probe_worth_reference(rule.cells.probe_interpolator, rule.baseline,
                                     rule.harm_cap, *links)
    row_n = rule.cells.row_index(fused.sum(axis=1)) + 1.0
    return worth, fused, row_n, rule.baseline, rule.harm_cap


@pytest.mark.parametrize("g", [0, 5])
def test_a_query_without_collaborator_slots_is_the_ego_alone(rules, g):
    """``fused [G, 0]`` (no slots) and no geometries at all: the reference's answers."""
    rule = rules["default"]
    args = _geometries(rule, g, 0, seed=1)
    got, want = mc.combine(*args), mc.combine_reference(*args)
    assert got.shape == want.shape == (3, g)
    np.testing.assert_array_equal(got, want)
    table = ap_table.load("default")
    q = {name: np.zeros((g, 0)) for name in ("alpha", "latency_ms", "distance_m")}
    ap50, _ = table.predict(fused=np.zeros((g, 0), bool), **q)
    np.testing.assert_array_equal(ap50, np.full(g, table.rule.baseline[0, 0]))


@pytest.mark.parametrize("k", [1, 2, 3, 4])
@pytest.mark.parametrize("name", ["default", "synthetic"])
def test_combine_gives_the_references_bits(rules, name, k):
    rule = rules[name]
    args = _geometries(rule, mc.BLOCK_GEOMETRIES + 321, k, seed=k)
    got, want = mc.combine(*args), mc.combine_reference(*args)
    assert got.shape == want.shape == (rule.baseline.shape[0], mc.BLOCK_GEOMETRIES + 321)
    np.testing.assert_array_equal(got, want)


def test_combine_reads_harmful_sums_from_the_reference(rules):
    """Mostly stale collaborators: many sums are negative (the curve's exp branch, which
    the kernel leaves to the reference), and the values still match bit for bit."""
    rule = rules["default"]
    worth, fused, row_n, base, caps = args = _geometries(rule, 2000, 4, seed=9, stale=0.9)
    got = mc.combine(*args)
    np.testing.assert_array_equal(got, mc.combine_reference(*args))
    assert (got < base[:, :1]).any()  # below the ego alone: a harmful sum was read


@settings(max_examples=15, deadline=None)
@given(g=st.integers(0, 60), k=st.integers(1, 4), seed=st.integers(0, 10_000),
       stale=st.floats(0.0, 1.0), p_fused=st.floats(0.0, 1.0))
def test_combine_of_a_few_geometries_gives_the_references_bits(rules, g, k, seed, stale,
                                                               p_fused):
    args = _geometries(rules["default"], g, k, seed, p_fused, stale)
    np.testing.assert_array_equal(mc.combine(*args), mc.combine_reference(*args))
