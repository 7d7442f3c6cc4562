"""Coverage-score benchmark: JAX RQMC estimator vs the same estimator in plain NumPy.

    python benchmarks/coverage.py [--geometries 10000] [--samples 4096] [--replicates 16]

Draws highway geometries with 4 collaborators each (5-CAV scenes), estimates every Eq. 5
score by randomised QMC, and reports the error against the closed form as a fraction of
pi d_single^2, the JAX throughput after compilation, and the speed ratio against a NumPy
implementation of the identical estimator (same lattice, same shifts) timed in this run.
"""

from __future__ import annotations

import argparse
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from scjax import coverage, geometry


def numpy_scores(ego_xy, cav_xy, shifts, base, d_single_m, d_max_m, chunk=250):
    """The RQMC estimator of :func:`scjax.coverage.coverage_scores`, in NumPy."""
    n_geom, n_cav = cav_xy.shape[:2]
    n_rep = shifts.shape[2]
    est = np.empty((n_geom, n_cav))
    se = np.empty((n_geom, n_cav))
    disk = math.pi * d_single_m**2
    for lo in range(0, n_geom, chunk):
        hi = min(lo + chunk, n_geom)
        u = np.mod(base[None, None, None] + shifts[lo:hi, :, :, None, :], 1.0)  # [g, K, R, n, 2]
        rad = d_single_m * np.sqrt(u[..., 0])
        ang = 2 * np.pi * u[..., 1]
        rel = (cav_xy[lo:hi] - ego_xy[lo:hi, None, :])[:, :, None, None, :]
        px = rel[..., 0] + rad * np.cos(ang)
        py = rel[..., 1] + rad * np.sin(ang)
        r2 = px**2 + py**2
        frac = ((r2 <= d_max_m**2) & (r2 > d_single_m**2)).mean(axis=-1)  # [g, K, R]
        est[lo:hi] = disk * frac.mean(axis=-1)
        se[lo:hi] = disk * frac.std(axis=-1, ddof=1) / math.sqrt(n_rep)
    return est, se


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--geometries", type=int, default=10_000)
    ap.add_argument("--samples", type=int, default=4096, help="points per collaborator")
    ap.add_argument("--replicates", type=int, default=16)
    args = ap.parse_args(argv)

    d_single, d_max = coverage.D_SINGLE_M, coverage.D_MAX_M
    disk = math.pi * d_single**2
    geo = geometry.sample_highway(jax.random.key(0), args.geometries, n_cavs=5)
    ego, cav = geo.ego_xy_m, geo.cav_xy_m
    exact = np.asarray(
        coverage.exact_scores_m2(geo.cav_distance_m, d_single_m=d_single, d_max_m=d_max)
    )
    n_pairs = cav.shape[0] * cav.shape[1]
    key = jax.random.key(1)

    t0 = time.perf_counter()
    est, se = coverage.coverage_scores(
        key, ego, cav, coverage_samples=args.samples, n_replicates=args.replicates
    )
    jax.block_until_ready(est)
    first = time.perf_counter() - t0
    runs = []
    for _ in range(3):
        t0 = time.perf_counter()
        est, se = coverage.coverage_scores(
            key, ego, cav, coverage_samples=args.samples, n_replicates=args.replicates
        )
        jax.block_until_ready(est)
        runs.append(time.perf_counter() - t0)
    jax_s = min(runs)

    # The NumPy estimator gets the identical lattice and shifts, so both compute the same numbers.
    n_per = -(-args.samples // args.replicates)
    base = np.asarray(coverage._lattice(n_per, jnp.float32), dtype=np.float64)
    shifts = np.asarray(
        jax.random.uniform(key, (*cav.shape[:2], args.replicates, 2)), dtype=np.float64
    )
    t0 = time.perf_counter()
    np_est, np_se = numpy_scores(
        np.asarray(ego, float), np.asarray(cav, float), shifts, base, d_single, d_max
    )
    numpy_s = time.perf_counter() - t0

    err = np.abs(np.asarray(est) - exact) / disk
    n_points = n_pairs * n_per * args.replicates
    print(
        f"geometries={args.geometries} collaborators={cav.shape[1]} samples_per_pair={n_per * args.replicates} "
        f"replicates={args.replicates} backend={jax.default_backend()}"
    )
    print(
        f"error vs closed form (fraction of pi d_single^2): max={err.max():.4f} p99={np.quantile(err, 0.99):.4f} "
        f"mean={err.mean():.5f} mean_stderr={np.asarray(se).mean() / disk:.5f}"
    )
    print(
        f"jax: first_call_s={first:.3f} (compile+run) run_s={jax_s:.3f} "
        f"pairs_per_s={n_pairs / jax_s:.3e} points_per_s={n_points / jax_s:.3e}"
    )
    print(
        f"numpy: run_s={numpy_s:.3f} max_abs_diff_vs_jax={np.abs(np_est - np.asarray(est)).max() / disk:.2e} (fraction of disk)"
    )
    print(f"speedup_vs_numpy={numpy_s / jax_s:.1f}")


if __name__ == "__main__":
    main()
