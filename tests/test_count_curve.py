"""The count rules' baseline curve B(count), its inverse and fractional rows
(scjax.ap_table.rules.count_curve): against np.interp, closed forms and the general
formulations they specialise, bit for bit."""

import numpy as np
import pytest

from scjax.ap_table.rules.count_curve import BaselineCurve, at_row, piecewise_linear

BASE = np.array([0.141, 0.200, 0.259, 0.321, 0.386])  # rising clean baselines, n = 0..4


def _queries(rng, lo, hi, knots):
    """Values inside, beyond both ends, exactly on every knot, and a NaN."""
    return np.concatenate([rng.uniform(lo, hi, 4000), knots, [np.nan]])


def test_piecewise_linear_is_np_interp_inside_and_linear_beyond():
    rng = np.random.default_rng(0)
    xs, ys = np.array([0.0, 0.3, 0.5, 1.7]), np.array([2.0, -1.0, 0.5, 0.4])
    x = rng.uniform(0.0, 1.7, 2000)
    np.testing.assert_allclose(piecewise_linear(x, xs, ys), np.interp(x, xs, ys),
                               rtol=0, atol=1e-14)
    out = np.array([-1.0, 3.0])
    want = [ys[0] + (out[0] - xs[0]) * (ys[1] - ys[0]) / (xs[1] - xs[0]),
            ys[-1] + (out[1] - xs[-1]) * (ys[-1] - ys[-2]) / (xs[-1] - xs[-2])]
    np.testing.assert_allclose(piecewise_linear(out, xs, ys), want, rtol=1e-15)


@pytest.mark.parametrize("cap", [0.05, 0.5])
def test_the_curve_and_its_inverse_equal_the_general_formulation_bitwise(cap):
    rng = np.random.default_rng(1)
    curve = BaselineCurve(BASE, cap)
    counts = np.arange(len(BASE), dtype=float)
    c = _queries(rng, -3.0, 6.0, counts)
    neg = BASE[0] - cap * (1.0 - np.exp((BASE[1] - BASE[0]) * np.minimum(c, 0.0) / cap))
    want = np.where(c >= 0, piecewise_linear(c, counts, BASE), neg)
    assert curve.ap_of_count(c).tobytes() == want.tobytes()
    ap = _queries(rng, 0.0, 0.5, BASE)
    want = piecewise_linear(ap, BASE, counts)
    harm = ~(ap >= BASE[0])
    frac = np.clip((BASE[0] - ap[harm]) / cap, 0.0, 1.0 - 1e-6)
    want[harm] = cap / (BASE[1] - BASE[0]) * np.log1p(-frac)
    assert curve.count_of_ap(ap).tobytes() == want.tobytes()
    # an array of caps gives each cap's curve
    caps = np.array([cap, 2 * cap])[:, None]
    both = BaselineCurve(BASE, caps).count_of_ap(ap[None, :-1])
    assert both[0].tobytes() == curve.count_of_ap(ap[:-1]).tobytes()


def test_the_inverse_inverts_the_curve():
    curve = BaselineCurve(BASE, 0.1)
    c = np.linspace(-2.0, 5.5, 301)
    np.testing.assert_allclose(curve.count_of_ap(curve.ap_of_count(c)), c, atol=1e-9)
    np.testing.assert_array_equal(curve.ap_of_count(np.arange(5.0)), BASE)


@pytest.mark.parametrize("axis", [-1, -3, 0])
def test_at_row_equals_take_along_axis_bitwise(axis):
    rng = np.random.default_rng(2)
    w = rng.normal(size=(4, 5, 3)) if axis != -1 else rng.normal(size=(7, 4))
    n_top = w.shape[axis]
    rest = np.delete(w.shape, axis)
    row = rng.uniform(0.0, n_top + 1.0, rest)
    row.flat[:3] = [1.0, float(n_top), 2.0]  # exact rows, the ends
    r = np.clip(row, 1.0, n_top)
    lo = np.minimum(np.floor(r).astype(int), max(n_top - 1, 1))
    hi = np.minimum(lo, n_top - 1)

    def take(i):
        return np.squeeze(np.take_along_axis(w, np.expand_dims(i, axis), axis), axis)

    want = (1.0 - (r - lo)) * take(lo - 1) + (r - lo) * take(hi)
    assert at_row(w, row, axis=axis).tobytes() == want.tobytes()
    # a whole row is that row's values
    np.testing.assert_array_equal(at_row(w, np.full(rest, 2.0), axis=axis),
                                  np.take(w, 1, axis=axis))
