"""Highway sampler: layout invariants, reproducibility, collaborator choice, uniformity."""


import jax
import numpy as np
import pytest
from compile_log import compiles
from scipy import stats

from scjax import geometry, units
from scjax.errors import InputError

CFG = geometry.HighwayConfig()


@pytest.fixture(scope="module")
def geo():
    return geometry.sample_highway(jax.random.key(0), 2000, n_cavs=5)


def test_shapes_and_ego(geo):
    assert geo.vehicle_xy_m.shape == (2000, CFG.n_vehicles, 2)
    assert geo.cav_index.shape == (2000, 4)
    assert geo.cav_index.dtype == np.int32
    np.testing.assert_array_equal(np.asarray(geo.ego_xy_m[:, 0]), 0.0)
    assert np.all(np.asarray(geo.cav_index) > 0)


def test_lanes_headings_speeds(geo):
    y = np.asarray(geo.vehicle_xy_m[..., 1])
    lanes = np.asarray(geometry.lane_centres_m(CFG))
    assert np.allclose(np.min(np.abs(y[..., None] - lanes), axis=-1), 0.0, atol=1e-5)
    np.testing.assert_allclose(lanes, [-8.75, -5.25, -1.75, 1.75, 5.25, 8.75])
    head = np.asarray(geo.vehicle_heading_rad)
    np.testing.assert_array_equal(head, np.where(y < 0, 0.0, np.pi).astype(head.dtype))
    v = np.asarray(geo.vehicle_speed_mps)
    assert v.min() >= 0 and v.max() <= 50 * units.KMH_TO_MPS + 1e-6
    assert v.max() > 0.95 * 50 * units.KMH_TO_MPS


def test_no_overlap_within_lane(geo):
    xy = np.asarray(geo.vehicle_xy_m)
    for g in range(0, 2000, 97):
        for lane_y in np.unique(xy[g, :, 1]):
            xs = np.sort(xy[g, xy[g, :, 1] == lane_y, 0])
            assert np.all(np.diff(xs) >= CFG.vehicle_length_m + CFG.min_gap_m - 1e-3)


def test_collaborators_distinct_sorted_in_range(geo):
    idx = np.asarray(geo.cav_index)
    assert all(len(set(row)) == len(row) for row in idx)
    d = np.asarray(geo.cav_distance_m)
    assert np.all(np.diff(d, axis=1) >= 0)
    assert np.all(d <= CFG.collaborator_range_m + 1e-4)
    assert np.all(np.asarray(geo.cav_in_range))


def test_collaborator_choice_is_uniform_over_range(geo):
    # Uniform choice: every in-range vehicle of a scene is a collaborator with probability
    # K / n_in_range. Chi-square of chosen counts by distance-rank tercile vs that expectation.
    xy = np.asarray(geo.vehicle_xy_m)
    d_all = np.linalg.norm(xy[:, 1:], axis=-1)
    k = geo.cav_index.shape[1]
    observed = np.zeros(3)
    expected = np.zeros(3)
    chosen = np.asarray(geo.cav_index) - 1
    for g in range(xy.shape[0]):
        in_range = np.flatnonzero(d_all[g] <= CFG.collaborator_range_m)
        order = in_range[np.argsort(d_all[g, in_range])]
        tercile = np.zeros(d_all.shape[1], int)
        tercile[order] = (3 * np.arange(order.size)) // order.size
        observed += np.bincount(tercile[chosen[g]], minlength=3)
        expected += np.bincount(tercile[order], minlength=3) * k / order.size
    assert stats.chisquare(observed, expected).pvalue > 1e-3


def test_positions_uniform_along_road():
    # Far from the section's ends the hard-core process is uniform. The ego's own lane is
    # excluded: its neighbours keep the minimum spacing from the ego (a real exclusion).
    geo = geometry.sample_highway(jax.random.key(1), 3000, n_cavs=1)
    xy = np.asarray(geo.vehicle_xy_m)
    other_lane = xy[:, 1:, 1] != xy[:, :1, 1]
    x = np.abs(xy[:, 1:, 0])[other_lane]
    x = x[x < 120.0]
    assert stats.kstest(x, stats.uniform(0, 120).cdf).pvalue > 1e-3


def test_reproducible_and_key_dependent():
    a = geometry.sample_highway(jax.random.key(3), 50, n_cavs=3)
    b = geometry.sample_highway(jax.random.key(3), 50, n_cavs=3)
    c = geometry.sample_highway(jax.random.key(4), 50, n_cavs=3)
    np.testing.assert_array_equal(a.vehicle_xy_m, b.vehicle_xy_m)
    np.testing.assert_array_equal(a.cav_index, b.cav_index)
    assert not np.array_equal(np.asarray(a.vehicle_xy_m), np.asarray(c.vehicle_xy_m))


def test_many_geometries_one_call():
    geo = geometry.sample_highway(jax.random.key(5), 10_000, n_cavs=4)
    assert geo.cav_distance_m.shape == (10_000, 3)


def test_ego_alone_and_prefix(geo):
    alone = geometry.sample_highway(jax.random.key(6), 10, n_cavs=1)
    assert alone.cav_index.shape == (10, 0)
    two = geo.prefix(2)
    np.testing.assert_array_equal(two.cav_distance_m, geo.cav_distance_m[:, :2])


def test_geometry_is_a_pytree(geo):
    leaves = jax.tree_util.tree_leaves(geo)
    assert len(leaves) == 5
    doubled = jax.tree_util.tree_map(lambda x: x, geo)
    assert doubled.vehicle_length_m == geo.vehicle_length_m


@pytest.mark.parametrize("n_cavs", [0, 6, 2.5])
def test_bad_n_cavs(n_cavs):
    with pytest.raises(InputError, match="n_cavs"):
        geometry.sample_highway(jax.random.key(0), 10, n_cavs=n_cavs)


def test_bad_n_geometries_and_config():
    with pytest.raises(InputError, match="n_geometries"):
        geometry.sample_highway(jax.random.key(0), 0)
    with pytest.raises(InputError, match="vehicles_per_lane"):
        geometry.HighwayConfig(vehicles_per_lane=100, road_length_m=100.0)
    with pytest.raises(InputError, match="lane_width_m"):
        geometry.HighwayConfig(lane_width_m=-3.5)


# --- Post-processing on the host: the traced path's bits, no XLA program ---------------

_DERIVED = ("ego_xy_m", "cav_xy_m", "cav_distance_m", "cav_speed_mps", "cav_heading_rad")


def test_post_processing_host_equals_traced_bitwise(geo):
    traced = jax.jit(lambda g: {name: getattr(g, name) for name in _DERIVED})(geo)
    for name in _DERIVED:
        host = getattr(geo, name)
        assert isinstance(host, np.ndarray), name
        np.testing.assert_array_equal(host, np.asarray(traced[name]), err_msg=name)
    in_jit = jax.jit(lambda g: g.prefix(2).cav_distance_m)(geo)
    np.testing.assert_array_equal(geo.prefix(2).cav_distance_m, np.asarray(in_jit))


def test_post_processing_compiles_nothing():
    geo = geometry.sample_highway(jax.random.key(8), 37, n_cavs=4)  # a shape of its own
    with compiles() as seen:
        values = [getattr(geo, name) for name in _DERIVED]
        two = geo.prefix(2)
        d2 = two.cav_distance_m
    assert seen == []
    assert values[2].shape == (37, 3) and d2.shape == (37, 2)
    with compiles() as seen:  # the counter does see a JAX evaluation compile
        jax.numpy.linalg.norm(geo.vehicle_xy_m[:, :3], axis=-1)
    assert len(seen) > 0


# --- the sampler's sort and argsort, elementwise ---------------------------------------

@pytest.mark.parametrize("n", range(1, 17))
def test_batcher_network_sorts_every_binary_input(n):
    """The 0-1 principle: a comparator network sorts every input iff it sorts every one of
    the 2**n inputs of zeros and ones."""
    bits = (np.arange(2**n)[:, None] >> np.arange(n)) & 1
    keys = [bits[:, i].copy() for i in range(n)]
    for a, b in geometry.batcher_network(n):
        assert 0 <= a < b < n
        keys[a], keys[b] = np.minimum(keys[a], keys[b]), np.maximum(keys[a], keys[b])
    np.testing.assert_array_equal(np.stack(keys, axis=1), np.sort(bits, axis=1))


@pytest.mark.parametrize("n", [1, 2, 5, 12, 13, 31, 32, 33, 40])
def test_sort_last_axis_equals_sort_bitwise(n):
    rng = np.random.default_rng(n)
    u = rng.random((64, 3, n)).astype(np.float32)
    u[:, 0, : n // 2] = 0.25                                  # ties
    u[:, 1] = -np.abs(u[:, 1])                                # negatives, -0.0 free
    ref = np.sort(u, axis=-1)
    for impl in (geometry.sort_last_axis, jax.jit(geometry.sort_last_axis)):
        got = np.asarray(impl(jax.numpy.asarray(u)))
        assert got.dtype == ref.dtype
        np.testing.assert_array_equal(got, ref)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 6])
def test_stable_argsort_small_equals_a_stable_argsort(n):
    rng = np.random.default_rng(10 + n)
    d = rng.integers(0, 3, size=(500, n)).astype(np.float32)  # many ties
    ref = np.argsort(d, axis=-1, kind="stable")
    got = np.asarray(jax.jit(geometry.stable_argsort_small)(d))
    np.testing.assert_array_equal(got, ref)
    d = rng.random((500, n)).astype(np.float32)
    np.testing.assert_array_equal(np.asarray(geometry.stable_argsort_small(d)),
                                  np.argsort(d, axis=-1, kind="stable"))


def _reference_words(key, n, config, width):
    """Every scene's uniforms ``(pos [n, lanes, m], speed [n, V], pick [n, V])`` and lane
    ``[n]`` from ``jax.random.bits(key, (n, B), uint64)`` itself, in NumPy: row g is
    scene g's words (both 32-bit halves, high first, for float32; the 64-bit words under
    x64), the first 3 V of them uniforms (the float's mantissa from the top bits, as
    ``jax.random.uniform`` makes it), the last two ``randint``'s words."""
    n_lanes, m, v = 2 * config.n_lanes_per_direction, config.vehicles_per_lane, config.n_vehicles
    n_words = 3 * v + 2
    n_blocks = n_words if width == 64 else (n_words + 1) // 2
    with jax.enable_x64(True):
        raw = np.asarray(jax.random.bits(key, (n, n_blocks), jax.numpy.uint64))
    if width == 32:
        w = np.stack([raw >> np.uint64(32), raw & np.uint64(0xFFFFFFFF)], axis=-1)
        w = w.reshape(n, 2 * n_blocks)[:, :n_words].astype(np.uint32)
        u = ((w[:, :3 * v] >> np.uint32(9)) | np.uint32(0x3F800000)).view(np.float32) - 1
    else:
        w = raw
        u = ((w[:, :3 * v] >> np.uint64(12)) | np.uint64(0x3FF0000000000000)).view(
            np.float64) - 1
    lane = np.array([((int(hi) << width) + int(lo)) % n_lanes
                     for hi, lo in w[:, 3 * v:]], dtype=np.int32 if width == 32 else np.int64)
    return u[:, :v].reshape(n, n_lanes, m), u[:, v:2 * v], u[:, 2 * v:], lane


def _reference_scene(pos_u, speed_u, pick_u, ego_lane, n_collab, config):
    """The sampler written with XLA's sort, argsort and a gather through the swap
    permutation from the scene's uniforms: the straightforward formulation the sampler
    must reproduce bit for bit."""
    jnp = jax.numpy
    n_lanes, m = 2 * config.n_lanes_per_direction, config.vehicles_per_lane
    spacing = config.vehicle_length_m + config.min_gap_m
    free = config.road_length_m - m * spacing
    u = jnp.sort(pos_u * free, axis=1)
    x = u + jnp.arange(m) * spacing + 0.5 * spacing - 0.5 * config.road_length_m
    y = jnp.broadcast_to(geometry.lane_centres_m(config)[:, None], (n_lanes, m))
    heading = jnp.where(y < 0, 0.0, jnp.pi)
    ego_flat = ego_lane * m + jnp.argmin(jnp.abs(x[ego_lane]))
    x, y, heading = x.reshape(-1), y.reshape(-1), heading.reshape(-1)
    x = x - x[ego_flat]
    perm = jnp.arange(n_lanes * m).at[0].set(ego_flat).at[ego_flat].set(0)
    x, y, heading = x[perm], y[perm], heading[perm]
    speed = speed_u * config.speed_max_kmh * units.KMH_TO_MPS
    xy = jnp.stack([x, y], axis=-1)
    dist = jnp.linalg.norm(xy - xy[0], axis=-1)
    in_range = (dist <= config.collaborator_range_m) & (jnp.arange(x.shape[0]) > 0)
    priority = pick_u + jnp.where(in_range, 0.0, 2.0)
    chosen = jnp.argsort(priority.at[0].set(jnp.inf))[:n_collab]
    chosen = chosen[jnp.argsort(dist[chosen])]
    return xy, heading, speed, chosen.astype(jnp.int32), in_range[chosen]


def _bytes(a):
    a = np.asarray(a)
    return a.dtype, a.shape, a.tobytes()


def _assert_scenes_equal_reference(key, n, config, n_collab=4):
    geo = geometry.sample_highway(key, n, n_cavs=n_collab + 1, config=config)
    width = 64 if jax.config.jax_enable_x64 else 32
    draws = _reference_words(key, n, config, width)
    ref = jax.jit(jax.vmap(lambda *d: _reference_scene(*d, n_collab, config)))(*draws)
    got = (geo.vehicle_xy_m, geo.vehicle_heading_rad, geo.vehicle_speed_mps, geo.cav_index,
           geo.cav_in_range)
    for name, a, b in zip(("xy", "heading", "speed", "index", "in_range"), got, ref,
                          strict=True):
        assert _bytes(a) == _bytes(b), name


def test_a_smaller_draw_is_a_prefix_of_a_larger_one():
    small = geometry.sample_highway(jax.random.key(9), 7, n_cavs=4)
    large = geometry.sample_highway(jax.random.key(9), 300, n_cavs=4)
    for a, b in zip(jax.tree.leaves(small), jax.tree.leaves(large), strict=True):
        assert _bytes(a) == _bytes(np.asarray(b)[:7])


def test_row_words_refuses_more_blocks_than_its_counter_holds():
    from scjax import _random
    with pytest.raises(InputError, match=r"n_geometries=40000000 .* draw them in chunks"):
        _random.row_words(np.uint32(0), np.uint32(1), 40_000_000, 218)


@pytest.mark.parametrize(("config", "typed_key", "n"), [
    (geometry.HighwayConfig(), False, 256),
    (geometry.HighwayConfig(vehicles_per_lane=5, n_lanes_per_direction=2), True, 37)])
def test_sampler_equals_the_straightforward_formulation_bitwise(config, typed_key, n):
    key = jax.random.key(7) if typed_key else jax.random.PRNGKey(7)
    _assert_scenes_equal_reference(key, n, config)


def test_sampler_equals_the_formulation_under_x64(x64):
    # float64 positions and an int64 lane draw: jax.random's defaults under x64
    _assert_scenes_equal_reference(jax.random.PRNGKey(5), 64, CFG)
    assert geometry.sample_highway(jax.random.PRNGKey(5), 2).vehicle_xy_m.dtype == np.float64


def test_a_key_of_another_generator_is_refused_in_one_line():
    with pytest.raises(InputError, match="threefry2x32 key is needed.*rbg"):
        geometry.sample_highway(jax.random.key(0, impl="rbg"), 4)
    with pytest.raises(InputError, match=r"threefry2x32 key is needed.*\(4,\)"):
        geometry.sample_highway(jax.numpy.zeros(4, jax.numpy.uint32), 4)
    with pytest.raises(InputError, match=r"key: one key is needed, got a batch of shape \(2,\)"):
        geometry.sample_highway(jax.random.split(jax.random.PRNGKey(0)), 4)
