"""Eq. 5 coverage-union score: closed form vs shapely and quadrature; Monte Carlo vs exact."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import shapely
from compile_log import compiles
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate

from scjax import coverage, geometry
from scjax.errors import InputError

EPS32 = float(np.finfo(np.float32).eps)

R_S, R_M = 35.0, 70.0
DISK = math.pi * R_S**2


def _shapely_score(d, r=R_S, big=R_M, res=512):
    ego = shapely.Point(0, 0)
    cav = shapely.Point(d, 0).buffer(r, quad_segs=res)
    return (
        cav.intersection(ego.buffer(big, quad_segs=res))
        .difference(ego.buffer(r, quad_segs=res))
        .area
    )


def _quad_lens(r1, r2, d):
    # Independent reference: integrate the chord length of disk 2 over disk 1's x-extent.
    def chord(x):
        h1 = math.sqrt(max(r1**2 - x**2, 0.0))
        h2 = math.sqrt(max(r2**2 - (x - d) ** 2, 0.0))
        return 2 * min(h1, h2)

    return integrate.quad(chord, -r1, r1, limit=200, points=[d - r2, d + r2])[0]


@pytest.mark.parametrize(
    "r1, r2, d", [(35, 70, 0), (35, 70, 50), (35, 70, 90), (35, 35, 20), (35, 35, 70), (10, 30, 25)]
)
def test_lens_area_vs_quadrature(r1, r2, d, x64):
    assert float(coverage.lens_area_m2(r1, r2, d)) == pytest.approx(
        _quad_lens(r1, r2, d), rel=1e-6, abs=1e-6
    )


@pytest.mark.parametrize(
    "d", [0.0, 5.0, 20.0, 35.0, 42.0, 60.0, 70.0, 80.0, 100.0, 104.9, 105.0, 120.0]
)
def test_exact_score_vs_shapely(d, x64):
    ref = _shapely_score(d)
    assert float(coverage.exact_scores_m2(d, d_single_m=R_S, d_max_m=R_M)) == pytest.approx(
        ref, abs=2e-4 * DISK
    )


def test_score_shape_of_fig2(x64):
    # (a) rising, (b) one interior maximum, (c) falling, (d) zero beyond d_max + d_single.
    for r, big in [(35, 70), (20, 70), (30, 45), (50, 70)]:
        d = np.linspace(0, r + big + 10, 2001)
        s = np.asarray(coverage.exact_scores_m2(d, d_single_m=r, d_max_m=big))
        assert s[0] == 0.0
        assert np.all(s[d >= r + big] == 0.0)
        assert np.all((s >= 0) & (s <= math.pi * r**2 + 1e-9))
        inside = s[d < r + big]
        diffs = np.sign(np.diff(inside))
        diffs = diffs[diffs != 0]
        assert np.count_nonzero(np.diff(diffs)) == 1  # exactly one change of direction
        peak, at = coverage.peak_score_m2(d_single_m=r, d_max_m=big)
        assert peak == pytest.approx(inside.max(), rel=1e-6)
        assert 0 < at < r + big


def test_peak_location_is_stationary(x64):
    # At the maximum the score's derivative vanishes (Fig. 2(b): s1 = s2).
    peak, at = coverage.peak_score_m2(d_single_m=R_S, d_max_m=R_M)
    h = 1e-4
    f = lambda x: float(coverage.exact_scores_m2(x, d_single_m=R_S, d_max_m=R_M))  # noqa: E731
    assert abs(f(at + h) - f(at - h)) / (2 * h) < 1e-3 * DISK / R_S


@settings(max_examples=40, deadline=None)
@given(st.floats(0.0, 150.0), st.floats(1.0, 60.0), st.floats(1.01, 3.0))
def test_exact_score_bounds(d, r, ratio):
    s = float(coverage.exact_scores_m2(d, d_single_m=r, d_max_m=r * ratio))
    assert -1e-6 <= s <= math.pi * r**2 * (1 + 1e-5)


def test_exact_vmap_equals_loop():
    d = jnp.linspace(0, 110, 24).reshape(4, 6)
    vm = jax.vmap(functools.partial(coverage.exact_scores_m2, d_single_m=R_S, d_max_m=R_M))(d)
    loop = jnp.stack([coverage.exact_scores_m2(row, d_single_m=R_S, d_max_m=R_M) for row in d])
    np.testing.assert_allclose(vm, loop, rtol=1e-6)


@pytest.fixture(scope="module")
def geo1000():
    return geometry.sample_highway(jax.random.key(11), 1000, n_cavs=5)


def _check_within_stderr(est, se, exact):
    est, se, exact = (np.asarray(a, float) for a in (est, se, exact))
    pos = se > 0
    z = (est[pos] - exact[pos]) / se[pos]
    # With 16 replicates z is Student-t(15): P(|t| > 3) = 0.9%; allow sampling slack.
    assert np.mean(np.abs(z) > 3) < 0.025
    assert 0.75 < np.std(z) < 1.35
    # Zero-variance cells: every replicate agrees; only slivers thinner than the lattice differ.
    np.testing.assert_allclose(est[~pos], exact[~pos], atol=5e-3 * DISK)


def test_monte_carlo_within_3_stderr_of_exact(geo1000):
    est, se = coverage.coverage_scores(
        jax.random.key(12), geo1000.ego_xy_m, geo1000.cav_xy_m, coverage_samples=1024
    )
    exact = coverage.exact_scores_m2(geo1000.cav_distance_m)
    assert est.shape == se.shape == (1000, 4)
    _check_within_stderr(est, se, exact)
    assert float(jnp.mean(se)) < 0.01 * DISK


@pytest.mark.parametrize("n_geometries, n_slots", [(1000, 3), (1000, 1), (333, 2)])
def test_scoring_some_slots_gives_their_numbers_of_scoring_all(geo1000, n_geometries, n_slots):
    # 4,000 pairs scored against 3,000, 1,000 or 666 (lax.map's last block of another size)
    ego, cav = geo1000.ego_xy_m[:n_geometries], geo1000.cav_xy_m[:n_geometries]
    key = jax.random.key(12)
    est, se = (np.asarray(a) for a in coverage.coverage_scores(key, ego, cav))
    order = np.argsort(np.random.default_rng(n_slots).random((n_geometries, 4)), axis=1)
    slots = np.sort(order[:, :n_slots], axis=1)
    got, got_se = (np.asarray(a) for a in coverage.coverage_scores(key, ego, cav, slots=slots))
    assert got.shape == got_se.shape == (n_geometries, n_slots)
    assert got.tobytes() == np.take_along_axis(est, slots, axis=1).tobytes()
    assert got_se.tobytes() == np.take_along_axis(se, slots, axis=1).tobytes()


@pytest.mark.parametrize("slots, needle", [
    (np.zeros((3, 1), float), "integers"),
    (np.zeros(3, int), "slots"),
    (np.zeros((2, 1), int), "2 geometries"),
    (np.full((3, 1), 2), r"\[0, 2\)"),
    (np.full((3, 1), -1), r"\[0, 2\)"),
])
def test_bad_slots_are_one_line(slots, needle):
    ego, cav = np.zeros((3, 2)), np.ones((3, 2, 2))
    with pytest.raises(InputError, match=needle):
        coverage.coverage_scores(jax.random.key(0), ego, cav, slots=slots)


def test_iid_monte_carlo_within_3_stderr(geo1000):
    est, se = coverage.coverage_scores_iid(
        jax.random.key(13), geo1000.ego_xy_m, geo1000.cav_xy_m, coverage_samples=2048
    )
    exact = np.asarray(coverage.exact_scores_m2(geo1000.cav_distance_m))
    z = (np.asarray(est) - exact) / np.where(np.asarray(se) > 0, se, 1.0)
    assert np.mean(np.abs(z) > 3) < 0.01
    assert 0.8 < np.std(z) < 1.2


def test_monte_carlo_bounds_and_special_points():
    ego = jnp.zeros((3, 2))
    cav = jnp.array([[[0.0, 0.0]], [[110.0, 0.0]], [[0.0, 20.0]]])
    est, se = coverage.coverage_scores(jax.random.key(0), ego, cav, coverage_samples=512)
    assert float(est[0, 0]) == 0.0 and float(se[0, 0]) == 0.0  # at the ego
    assert float(est[1, 0]) == 0.0 and float(se[1, 0]) == 0.0  # beyond d_max + d_single
    assert 0.0 < float(est[2, 0]) < DISK


def test_monte_carlo_translation_rotation_invariant():
    ego = jnp.array([[0.0, 0.0]])
    cav = jnp.array([[[30.0, 40.0], [-60.0, 10.0]]])
    shift = jnp.array([123.0, -45.0])
    a, _ = coverage.coverage_scores(jax.random.key(1), ego, cav, coverage_samples=2048)
    b, _ = coverage.coverage_scores(jax.random.key(1), ego + shift, cav + shift, coverage_samples=2048)
    np.testing.assert_allclose(a, b, atol=1e-3 * DISK)


def test_jit_equals_eager_and_vmap_equals_loop(geo1000):
    ego = geo1000.ego_xy_m[:2]
    cav = geo1000.cav_xy_m[:2]
    base = coverage._lattice(64, cav.dtype)
    shifts = jax.random.uniform(jax.random.key(2), (2, 4, 16, 2))
    one = jax.jit(functools.partial(coverage._score_one, base=base, d_single_m=R_S, d_max_m=R_M))
    looped = np.array([[one(ego[g], cav[g, k], shifts[g, k]) for k in range(4)] for g in range(2)])
    vm = jax.vmap(jax.vmap(one, in_axes=(None, 0, 0)))(ego, cav, shifts)
    np.testing.assert_allclose(np.stack(vm, axis=-1), looped, rtol=1e-5, atol=1e-3)
    eager_one = functools.partial(coverage._score_one, base=base, d_single_m=R_S, d_max_m=R_M)
    np.testing.assert_allclose(
        eager_one(ego[1], cav[1, 2], shifts[1, 2]), looped[1, 2], rtol=1e-5, atol=1e-3
    )
    batched = coverage._scores(jax.random.key(2), ego, cav, R_S, R_M, 64, 16)
    assert batched[0].shape == (2, 4)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(d_single_m=70.0, d_max_m=70.0), "d_single_m"),
        (dict(d_single_m=80.0, d_max_m=70.0), "d_single_m"),
        (dict(d_single_m=-1.0, d_max_m=70.0), "d_single_m"),
        (dict(d_single_m=35.0, d_max_m=float("nan")), "d_max_m"),
        (dict(coverage_samples=1), "coverage_samples"),
    ],
)
def test_bad_input(kwargs, name):
    ego = jnp.zeros((1, 2))
    cav = jnp.ones((1, 1, 2))
    with pytest.raises(InputError, match=name):
        coverage.coverage_scores(jax.random.key(0), ego, cav, **kwargs)


def test_bad_positions_and_distances():
    with pytest.raises(InputError, match="cav_xy"):
        coverage.coverage_scores(jax.random.key(0), jnp.zeros((1, 2)), jnp.full((1, 1, 2), jnp.nan))
    with pytest.raises(InputError, match="cav_xy"):
        coverage.coverage_scores(jax.random.key(0), jnp.zeros((1, 2)), jnp.zeros((1, 2)))
    with pytest.raises(InputError, match="distance_m"):
        coverage.exact_scores_m2(-3.0)


# --- Host (NumPy) path: same results as the JAX path, no XLA program -------------------


def test_host_path_compiles_nothing():
    # Shapes no other test uses, so a JAX evaluation would have to compile here.
    d = np.linspace(0.0, 120.0, 131)
    with compiles() as seen:
        score = coverage.exact_scores_m2(d)
        lens = coverage.lens_area_m2(30.0, 60.0, d)
        peak = coverage.peak_score_m2(d_single_m=33.0, d_max_m=71.0, n_grid=1031)
    assert seen == []
    assert isinstance(score, np.ndarray) and isinstance(lens, np.ndarray)
    assert score.dtype == lens.dtype == jnp.result_type(float)
    assert peak[0] > 0
    with compiles() as seen:  # the counter does see the JAX path compile
        coverage.exact_scores_m2(jnp.asarray(d[:-2]))
    assert len(seen) > 0


@pytest.mark.parametrize("r_s, r_m", [(R_S, R_M), (20.0, 90.0), (50.0, 55.0)])
def test_host_path_equals_jax_path(r_s, r_m):
    """NumPy and XLA evaluate the same float32 expression; only arccos differs (the host's is
    float64 rounded once, XLA's float32 within 1 ulp of it), and the lens difference can
    amplify that to a few ulp of the largest area: tolerance 8 eps pi r_m^2."""
    d = np.concatenate([np.linspace(0.0, 1.2 * (r_s + r_m), 997), [r_m - r_s, r_s + r_m]])
    host = coverage.exact_scores_m2(d, d_single_m=r_s, d_max_m=r_m)
    dev = np.asarray(coverage.exact_scores_m2(jnp.asarray(d), d_single_m=r_s, d_max_m=r_m))
    assert host.dtype == dev.dtype
    np.testing.assert_allclose(host, dev, rtol=0, atol=8 * EPS32 * math.pi * r_m**2)
    lens_host = coverage.lens_area_m2(r_s, r_m, d)
    lens_dev = np.asarray(coverage.lens_area_m2(r_s, r_m, jnp.asarray(d)))
    np.testing.assert_allclose(lens_host, lens_dev, rtol=0, atol=8 * EPS32 * math.pi * r_m**2)
    # Exact where no arccos is taken: disjoint (0) and nested (pi r^2) disks.
    flat = (d >= r_s + r_m) | (d <= r_m - r_s)
    np.testing.assert_array_equal(lens_host[flat], lens_dev[flat])


def test_host_path_equals_jax_path_float64(x64):
    d = np.linspace(0.0, 120.0, 501)
    host = coverage.exact_scores_m2(d)
    dev = np.asarray(coverage.exact_scores_m2(jnp.asarray(d)))
    assert host.dtype == dev.dtype == np.float64
    np.testing.assert_allclose(host, dev, rtol=0, atol=8 * np.finfo(float).eps * math.pi * R_M**2)


def test_peak_score_matches_jax_grid_search():
    """The host peak is the JAX path's grid maximum to float32 rounding."""
    value, where = coverage.peak_score_m2()
    grid = np.linspace(0.0, R_S + R_M, 4097)
    dev = np.asarray(coverage.exact_scores_m2(jnp.asarray(grid)))
    assert value == pytest.approx(float(dev.max()), abs=8 * EPS32 * math.pi * R_M**2)
    assert abs(where - grid[int(np.argmax(dev))]) <= 2 * (R_S + R_M) / 4096


def test_lattice_wrap_is_mod_one_bitwise():
    """The RQMC kernel wraps ``base + shift`` (both in [0, 1)) by one subtraction; it must
    give jnp.mod's bits, ties at exactly 1 and the largest floats below 1 included."""
    import jax.numpy as jnp

    rng = np.random.default_rng(3)
    below_one = np.nextafter(np.float32(1), np.float32(0))
    edge = np.array([0.0, 0.5, 0.25, 0.75, below_one, 1e-8, 0.3, 0.7], np.float32)
    a = np.concatenate([rng.random(200_000, dtype=np.float32), edge, edge[::-1]])
    b = np.concatenate([rng.random(200_000, dtype=np.float32), edge[::-1], edge])
    s = jnp.asarray(a) + jnp.asarray(b)
    got = jax.jit(coverage.wrap_unit)(s)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(jnp.mod(s, 1.0)))
    assert np.asarray(s >= 1.0).mean() > 0.4
