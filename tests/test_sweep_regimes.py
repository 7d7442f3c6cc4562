"""Tests of the regime map's layout and its verdicts (scjax.sweep.regimes).

Reference: hand-made contrast frames whose verdicts and ranges are known by construction.
"""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd
import pytest

from scjax.sweep import regimes


def _contrasts():
    rows = []
    for age, alloc, p, w in itertools.product(("frames", "continuous"), ("equal", "weighted"),
                                              (2.0, 8.0), (10.0, 50.0, 200.0)):
        for c in regimes.CONTRASTS:
            for m in regimes.METRICS:
                # SmartCooper - C-AOL: positive from 50 MHz under frames, negative otherwise
                d = (0.02 if w >= 50 else -0.01) if age == "frames" else -0.02
                half = 0.03 if (age, w, p) == ("frames", 50, 2) else 0.005  # one undecided cell
                rows.append(dict(contrast=c.name, metric=m, difference=d, ci_low=d - half,
                                 ci_high=d + half, age=age, allocation=alloc, power_mw=p,
                                 bandwidth_mhz=w))
    return pd.DataFrame(rows)


def _minbw():
    rows = []
    for reading, alloc, p in itertools.product(("least", "own"), ("equal", "weighted"), (2, 8)):
        for s, w in (("C-AOL", 100.0), ("SmartCooper", 60.0 if reading == "least" else 120.0)):
            rows.append(dict(scheme=s, power_mw=p, reading=reading, allocation=alloc,
                             min_bandwidth_mhz=w))
    return pd.DataFrame(rows)


def test_verdicts_follow_the_interval():
    v = regimes.verdict([0.1, -0.3, -0.1], [0.2, -0.1, 0.1])
    assert v.tolist() == ["holds", "fails", "undecided"]


def test_regime_frame_is_tidy_with_verdicts():
    frame = regimes.regime_frame(_contrasts(), _minbw())
    ap = frame[frame.claim != regimes.MINBW_CLAIM]
    assert len(ap) == 2 * 2 * 2 * 3 * len(regimes.CONTRASTS) * len(regimes.METRICS)
    sc = ap[(ap.quantity == "SmartCooper - C-AOL") & (ap.metric == "ap70")]
    cell = sc[(sc.age == "frames") & (sc.allocation == "equal") & (sc.power_mw == 8) & (sc.bandwidth_mhz == 200)]
    assert cell.value.item() == pytest.approx(2.0) and cell.verdict.item() == "holds"
    assert (sc[sc.age == "continuous"].verdict == "fails").all()
    assert (sc[(sc.bandwidth_mhz == 50) & (sc.power_mw == 2)].verdict[sc.age == "frames"]
            == "undecided").all()
    mb = frame[frame.claim == regimes.MINBW_CLAIM]
    least = mb[mb.metric == "least"]
    np.testing.assert_allclose(least.value, 40.0)
    assert (least.verdict == "holds").all() and (mb[mb.metric == "own"].verdict == "fails").all()


def test_claim_sentences_state_counts_and_ranges():
    text = "\n".join(regimes.claim_sentences(regimes.regime_frame(_contrasts(), _minbw())))
    assert "age=frames, allocation=equal: holds in 3/6 cells, fails in 2, undecided in 1" in text
    assert "holds at 2 mW: 200 MHz; 8 mW: 50-200 MHz" in text
    assert "age=continuous, allocation=weighted: holds in 0/6 cells, fails in 6" in text
    assert "reading=least, allocation=equal: the reduction is positive at 2/2 powers" in text


def test_regime_figure_draws_every_panel():
    fig = regimes.regime_figure(regimes.regime_frame(_contrasts(), _minbw()))
    titled = [ax for ax in fig.axes if ax.get_title()]
    assert len(titled) == len(regimes.CONTRASTS) * len(regimes.FIGURE_METRICS) * 4 + 1


def test_the_cells_values_and_hatches_leave_the_layout_as_it_was():
    """The cells' values and hatches are out of the layout (in_layout=False): the layout
    engine puts every axes where it did with them in."""
    from scjax.sweep import writers

    frame = regimes.regime_frame(_contrasts(), _minbw())
    out, within = regimes.regime_figure(frame), regimes.regime_figure(frame)
    inside = [a for ax in within.axes for a in (*ax.texts, *ax.patches)]
    assert inside and not any(a.get_in_layout() for a in inside)
    for a in inside:
        a.set_in_layout(True)
    for fig in (out, within):
        writers._png_layout(fig)
    for a, b in zip(out.axes, within.axes, strict=True):
        np.testing.assert_array_equal(a.get_position().bounds, b.get_position().bounds)


@pytest.mark.parametrize("labels", [None, ["c", "a", "z"]])
def test_a_heat_maps_cells_are_what_pivot_table_gives(labels):
    """The regime map's cells against pandas' pivot_table (the reference it replaced):
    missing cells, a cell of two values (their mean, NaN skipped), a column and a row
    with no value (left out), -0.0 kept, an undecided cell, rows ordered by labels."""
    sub = pd.DataFrame(dict(
        r=["a", "a", "b", "b", "c", "c", "c", "d", None],
        bandwidth_mhz=[10.0, 50.0, 10.0, 400.0, 50.0, 50.0, 10.0, 10.0, 10.0],
        value=[-0.0, 1.5, 2.0, np.nan, 3.0, np.nan, 0.25, np.nan, 9.0],
        verdict=["holds", "undecided", "fails", "undecided", "holds", "undecided", "holds",
                 "holds", "holds"]))
    rows, cols, grid, und = regimes._cells(sub, "r", labels)
    ref = sub.pivot_table(index="r", columns="bandwidth_mhz", values="value")
    ref_u = sub.assign(u=(sub.verdict == "undecided").astype(float)).pivot_table(
        index="r", columns="bandwidth_mhz", values="u").reindex(index=ref.index,
                                                                columns=ref.columns)
    if labels is not None:
        ref, ref_u = ref.reindex(labels), ref_u.reindex(labels)
    assert list(rows) == list(ref.index) and list(cols) == list(ref.columns) == [10.0, 50.0]
    np.testing.assert_array_equal(grid, ref.to_numpy())
    assert np.signbit(grid[list(rows).index("a"), 0])  # -0.0 stays -0.0
    np.testing.assert_array_equal(und, ref_u.fillna(0).to_numpy() > 0)
    assert und.any()


def _timeline_contrasts():
    rows = []
    for lat, charge, adj, w in itertools.product((0.0, 30.0), ("sent", "budget"),
                                                 ("fill", "deadline"), (20.0, 200.0)):
        stale = lat > 0 and charge == "budget" and adj == "fill"
        for c in regimes.CONTRASTS:
            d = {"smartcooper_vs_caol": 0.01 if stale else -0.005,
                 "oracle_vs_caol": 0.02 if stale else 0.003}.get(c.name, 0.0)
            rows.append(dict(contrast=c.name, metric="ap70", difference=d, ci_low=d - 0.001,
                             ci_high=d + 0.001, age="frames", allocation="equal",
                             processing_latency_ms=lat, age_charge=charge, adjuster=adj,
                             power_mw=8.0, bandwidth_mhz=w))
    return pd.DataFrame(rows)


def test_judger_sentences_name_the_flipping_readings():
    frame = regimes.regime_frame(_timeline_contrasts(), None)
    text = "\n".join(regimes.judger_sentences(frame))
    assert "SmartCooper beats C-AOL (AP@0.7) in 2 of 16 cells, by +1.00 to +1.00 points" in text
    assert ("age=frames, allocation=equal, processing_latency_ms=30, age_charge=budget, "
            "adjuster=fill (2 cells)") in text
    assert "adjuster fill -> deadline at " in text and "processing_latency_ms 30 -> 0 at " in text
    assert "age_charge budget -> sent at " in text
    assert "Oracle +2.00 to +2.00 points (holds in 2/2 cells); SmartCooper +1.00 to +1.00" in text
    # the panels of the heat maps carry the timing keys
    assert len(regimes._panels(frame[frame.claim != regimes.MINBW_CLAIM])) == 8


def test_claim_sentences_do_not_run_a_gap_together():
    """A cell that holds between two that fail splits the failing bandwidths into two runs
    along the panel's axis (10 and 50 MHz, not 10-50 MHz)."""
    rows = [dict(contrast="smartcooper_vs_caol", metric="ap70", difference=d,
                 ci_low=d - 0.001, ci_high=d + 0.001, power_mw=8.0, bandwidth_mhz=w)
            for w, d in ((10.0, -0.01), (20.0, 0.01), (50.0, -0.01))]
    text = "\n".join(regimes.claim_sentences(regimes.regime_frame(pd.DataFrame(rows), None)))
    assert "holds at 8 mW: 20 MHz; fails at 8 mW: 10, 50 MHz" in text
