"""Judger: normalisations and the Sec. V-C drop rule."""

import math

import jax.numpy as jnp
import numpy as np
import pytest
from compile_log import compiles
from hypothesis import given, settings
from hypothesis import strategies as st

from scjax import coverage, judger
from scjax.errors import InputError


def test_disk_normalisation_closed_form():
    s = coverage.exact_scores_m2(jnp.array([0.0, 35.0, 120.0]))
    n = judger.normalised_score(s)
    # D = d_single: lens(r, r, r) = r^2 (2 pi / 3 - sqrt(3) / 2), fully inside the MCSC.
    ref = (math.pi - (2 * math.pi / 3 - math.sqrt(3) / 2)) / math.pi
    np.testing.assert_allclose(n, [0.0, ref, 0.0], atol=1e-6)


def test_peak_and_peer_normalisations():
    d = jnp.linspace(0, 105, 211)
    s = coverage.exact_scores_m2(d)
    peak = judger.normalised_score(s, normalisation="peak")
    assert 0.999 < float(peak.max()) <= 1.0  # the grid straddles the maximum
    _, at = coverage.peak_score_m2()
    at_peak = judger.normalised_score(coverage.exact_scores_m2(at), normalisation="peak")
    assert float(at_peak) == pytest.approx(1.0, abs=1e-6)
    rows = s.reshape(1, -1)
    peer = judger.normalised_score(rows, normalisation="peer")
    assert float(peer.max()) == pytest.approx(1.0)
    assert np.all(np.asarray(judger.normalised_score(jnp.zeros((2, 3)), normalisation="peer")) == 0)


def test_rule_needs_both_conditions():
    score = jnp.array([[0.1, 0.1, 0.9, 0.35]])
    dist = jnp.array([[20.0, 50.0, 60.0, 60.0]])
    keep3 = judger.judge(score_norm=score, distance_m=dist, n_cavs=3, d_max_m=70.0)
    keep4 = judger.judge(score_norm=score, distance_m=dist, n_cavs=4, d_max_m=70.0)
    # near & low: kept (distance condition fails); far & low: dropped; far & high: kept;
    # 0.35 sits between the two thresholds.
    np.testing.assert_array_equal(keep3, [[True, False, True, False]])
    np.testing.assert_array_equal(keep4, [[True, False, True, True]])


def test_thresholds_by_scene_size():
    assert judger.scene_threshold(2) == judger.scene_threshold(3) == 0.4
    assert judger.scene_threshold(4) == judger.scene_threshold(5) == 0.3


def test_drops_happen_only_past_the_mcsc_edge_with_defaults():
    d = jnp.linspace(0, 105, 1051)
    n = judger.normalised_score(coverage.exact_scores_m2(d))
    for n_cavs, thr in ((3, 0.4), (4, 0.3)):
        keep = np.asarray(judger.judge(score_norm=n, distance_m=d, n_cavs=n_cavs))
        first_drop = float(d[np.argmax(~keep)])
        assert np.all(~keep[np.asarray(d) >= first_drop])  # one contiguous far band
        assert float(n[np.argmax(~keep)]) < thr <= float(n[np.argmax(~keep) - 1])
        assert first_drop > 70.0  # default radii: only collaborators beyond the MCSC edge


@settings(max_examples=50, deadline=None)
@given(
    t1=st.floats(0, 1),
    t2=st.floats(0, 1),
    f1=st.floats(0, 1),
    f2=st.floats(0, 1),
    seed=st.integers(0, 1000),
)
def test_rule_monotone_in_threshold_and_distance_factor(t1, t2, f1, f2, seed):
    rng = np.random.default_rng(seed)
    score = rng.uniform(0, 1, (4, 3))
    dist = rng.uniform(0, 105, (4, 3))
    lo_t, hi_t = sorted((t1, t2))
    lo_f, hi_f = sorted((f1, f2))
    def keep(t, f):
        return np.asarray(
            judger.judge(
                score_norm=score, distance_m=dist, n_cavs=3, threshold_3cav=t, distance_factor=f
            )
        )  # noqa: E731
    assert np.all(keep(hi_t, lo_f) <= keep(lo_t, lo_f))  # stricter threshold keeps no more
    assert np.all(keep(lo_t, hi_f) >= keep(lo_t, lo_f))  # larger distance factor drops no more


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(threshold_3cav=1.5), "threshold_3cav"),
        (dict(threshold_4cav=-0.1), "threshold_4cav"),
        (dict(threshold_3cav=float("nan")), "threshold_3cav"),
        (dict(distance_factor=2.0), "distance_factor"),
        (dict(n_cavs=0), "n_cavs"),
        (dict(n_cavs=6), "n_cavs"),
        (dict(d_max_m=-70.0), "d_max_m"),
    ],
)
def test_bad_input(kwargs, name):
    args = dict(score_norm=jnp.array([[0.5]]), distance_m=jnp.array([[40.0]]), n_cavs=3)
    args.update(kwargs)
    with pytest.raises(InputError, match=name):
        judger.judge(**args)


def test_bad_scores_and_radii():
    with pytest.raises(InputError, match="score_norm"):
        judger.judge(score_norm=jnp.array([[1.2]]), distance_m=jnp.array([[40.0]]), n_cavs=3)
    with pytest.raises(InputError, match="distance_m"):
        judger.judge(score_norm=jnp.array([[0.2]]), distance_m=jnp.array([[-4.0]]), n_cavs=3)
    with pytest.raises(InputError, match="d_single_m"):
        judger.normalised_score(jnp.array([1.0]), d_single_m=70.0, d_max_m=70.0)
    with pytest.raises(InputError, match="normalisation"):
        judger.normalised_score(jnp.array([1.0]), normalisation="best")


# --- Host (NumPy) path: the JAX path's bits, no XLA program ---------------------------


def _scene(shape, seed):
    rng = np.random.default_rng(seed)
    dist = rng.uniform(0.0, 110.0, shape).astype(np.float32)
    score = np.asarray(coverage.exact_scores_m2(dist))
    return score * (rng.random(shape) < 0.9), dist  # some empty slots (score 0)


@pytest.mark.parametrize("normalisation", ["disk", "peak", "peer"])
def test_host_path_equals_jax_path_bitwise(normalisation):
    score, dist = _scene((997, 4), 1)
    host = judger.normalised_score(score, normalisation=normalisation)
    dev = np.asarray(judger.normalised_score(jnp.asarray(score), normalisation=normalisation))
    assert isinstance(host, np.ndarray) and host.dtype == dev.dtype
    np.testing.assert_array_equal(host, dev)
    for n_cavs in (3, 4):
        keep_host = judger.judge(score_norm=host, distance_m=dist, n_cavs=n_cavs)
        keep_dev = judger.judge(score_norm=jnp.asarray(host), distance_m=jnp.asarray(dist),
                                n_cavs=n_cavs)
        np.testing.assert_array_equal(keep_host, np.asarray(keep_dev))
        assert 0 < keep_host.sum() < keep_host.size  # the rule does act on these scenes


def test_host_path_float64_input_rounds_like_jax():
    # float64 NumPy input without x64: both paths compute in float32.
    score, dist = _scene((61, 3), 2)
    score64 = score.astype(np.float64) * (1 + 1e-9)
    host = judger.normalised_score(score64)
    dev = np.asarray(judger.normalised_score(jnp.asarray(score64)))
    assert host.dtype == dev.dtype == np.float32
    np.testing.assert_array_equal(host, dev)


def test_host_path_compiles_nothing():
    score, dist = _scene((43, 3), 3)  # shapes no other test uses
    with compiles() as seen:
        for normalisation in ("disk", "peak", "peer"):
            norm = judger.normalised_score(score, normalisation=normalisation)
        keep = judger.judge(score_norm=norm, distance_m=dist, n_cavs=4)
    assert seen == []
    assert keep.dtype == bool and keep.shape == (43, 3)
    with compiles() as seen:  # the counter does see the JAX path compile
        judger.judge(score_norm=jnp.asarray(norm), distance_m=jnp.asarray(dist), n_cavs=4)
    assert len(seen) > 0
