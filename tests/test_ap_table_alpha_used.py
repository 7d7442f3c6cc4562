"""``APTable.alpha_used``: the fraction of the raw frame bits the codec sends at a budget,
piecewise linear in the table's (alpha, alpha_used) cells, never above the budget."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from ap_synthetic import ALPHAS, PROV, mitigated_frame

from scjax import ap_table
from scjax.errors import TableError


@pytest.fixture(scope="module")
def table():
    return ap_table.from_frame(mitigated_frame(), PROV)  # alpha_used = 0.8 alpha below 1


def _by_hand(a):
    """The synthetic cells' curve through (0, 0), (0.1, 0.08), (0.4, 0.32), (1, 1)."""
    if a <= 0.4:
        return 0.8 * a
    return 0.32 + (a - 0.4) / 0.6 * 0.68


def test_curve_points_are_the_cells_means(table):
    grid, used = table.alpha_used_curve
    np.testing.assert_array_equal(grid, ALPHAS)
    np.testing.assert_allclose(used, [0.0, 0.08, 0.32, 1.0], atol=1e-15)


def test_matches_the_piecewise_curve_by_hand(table):
    a = np.array([0.0, 0.05, 0.1, 0.25, 0.4, 0.7, 0.99, 1.0])
    np.testing.assert_allclose(table.alpha_used(a), [_by_hand(x) for x in a], atol=1e-12)


def test_bounds_shape_and_monotone(table):
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 1, (50, 4))
    used = table.alpha_used(a)
    assert used.shape == a.shape and used.dtype == np.float64
    assert ((used >= 0) & (used <= a)).all()
    s = np.sort(a.ravel())
    assert (np.diff(table.alpha_used(s)) >= 0).all()
    assert table.alpha_used(0.25).shape == ()


def test_never_above_the_budget():
    """A codec that (per the cells) used more than its budget is charged the budget."""
    f = mitigated_frame()
    f.loc[f.alpha == 0.4, "alpha_used"] = 0.5
    t = ap_table.from_frame(f, PROV)
    assert t.alpha_used_curve[1][2] == 0.4
    a = np.linspace(0, 1, 101)
    assert (t.alpha_used(a) <= a).all()


def test_without_the_column_the_whole_budget(table):
    t = ap_table.from_frame(mitigated_frame().drop(columns=["alpha_used"]), PROV)
    a = np.linspace(0, 1, 11)
    np.testing.assert_array_equal(t.alpha_used(a), a)


@pytest.mark.parametrize("bad", [1.2, -0.1, np.nan])
def test_out_of_range_is_one_line(table, bad):
    with pytest.raises(TableError, match=r"alpha=(1.2|-0.1|nan) is outside the table's range"):
        table.alpha_used(np.array([0.5, bad]))


def test_jit_matches_numpy(table):
    """The curve used inside jit (float32) gives the NumPy values to float32 precision."""
    curve = tuple(jnp.asarray(c, jnp.float32) for c in table.alpha_used_curve)
    a = np.linspace(0, 1, 37)
    jitted = jax.jit(lambda x: jnp.minimum(jnp.interp(x, *curve), x))(jnp.asarray(a, jnp.float32))
    np.testing.assert_allclose(np.asarray(jitted), table.alpha_used(a), atol=1e-6)


def test_default_table():
    t = ap_table.load("default")
    f = t.frame[t.frame.role.isin(["probe", "uniform"])]
    assert t.alpha_used(0.0) == 0.0 and t.alpha_used(1.0) == 1.0
    at = f[f.alpha == 0.99].alpha_used.mean()
    assert t.alpha_used(0.99) == pytest.approx(at, rel=1e-12)
    a = np.linspace(0, 1, 1001)
    assert (t.alpha_used(a) <= a).all()
