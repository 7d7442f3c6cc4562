"""Batched JAX allocation vs the cvxpy/Clarabel DPP loop on the same geometries.

    python benchmarks/allocation.py --geometries 1000

For each of TWF, TWD, C-AOL and SmartCooper it prints one line

    <scheme> jax_s=<seconds> cvxpy_s=<seconds> speedup=<ratio> max_rel_gap=<gap>

with ``jax_s`` the wall time of one ``allocate(..., solver="jax")`` call over all the
geometries after compilation (best of ``--repeats``), ``cvxpy_s`` that of
``allocate(..., solver="cvxpy")`` (every program already built, so each geometry is a DPP
re-solve), and ``max_rel_gap`` the largest relative difference of the two objectives. It
then times ``--large`` geometries (default 100,000) in one JAX call after compilation:

    large <scheme> geometries=<n> jax_s=<seconds> us_per_geometry=<microseconds>

Links: highway LOS path loss (3GPP TR 37.885) over 5-70 m, 3 dB shadowing, Rayleigh
fading, 8 mW, 200 MHz, ``--collaborators`` per geometry (default 3); importance weights
uniform in [0.05, 1]; the SmartCooper keep mask drops a collaborator whose weight is below
0.4 beyond 35 m. Everything runs in float64.
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import numpy as np

from scjax import units
from scjax.allocation import allocate
from scjax.allocation._synthetic import distance_keep, sample_links

SCHEMES = ("TWF", "TWD", "C-AOL", "SmartCooper")


def _links(n_geometries, n_links, seed):
    gain, dist, w = sample_links(jax.random.PRNGKey(seed), n_geometries, n_links)
    return dict(gain_linear=gain, weights=w, keep=distance_keep(dist, w),
                tx_power_mw=units.TX_POWER_MW, bandwidth_hz=units.BANDWIDTH_HZ,
                n_subchannels=max(n_links, units.N_SUBCHANNELS))


def _timed(fn, repeats):
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        jax.block_until_ready(out)
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--geometries", type=int, default=1000)
    parser.add_argument("--collaborators", type=int, default=3)
    parser.add_argument("--large", type=int, default=100_000, help="0 skips the large batch")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    with jax.enable_x64(True):
        links = _links(args.geometries, args.collaborators, args.seed)
        warm = {k: (v[:8] if isinstance(v, np.ndarray) else v) for k, v in links.items()}
        for scheme in SCHEMES:
            allocate(scheme, solver="jax", **links)  # compile for this shape
            allocate(scheme, solver="cvxpy", **warm)  # build the DPP programs
            jax_s, a = _timed(lambda s=scheme: allocate(s, solver="jax", **links), args.repeats)
            cvx_s, b = _timed(lambda s=scheme: allocate(s, solver="cvxpy", **links), 1)
            oa, ob = np.asarray(a.objective), np.asarray(b.objective)
            gap = float(np.max(np.abs(oa - ob) / np.maximum(np.abs(ob), 1e-300)))
            print(f"{scheme} jax_s={jax_s:.6f} cvxpy_s={cvx_s:.3f} speedup={cvx_s / jax_s:.0f} "
                  f"max_rel_gap={gap:.2e}", flush=True)
        if args.large:
            big = _links(args.large, args.collaborators, args.seed + 1)
            for scheme in SCHEMES:
                allocate(scheme, solver="jax", **big)
                jax_s, _ = _timed(lambda s=scheme: allocate(s, solver="jax", **big), 3)
                print(f"large {scheme} geometries={args.large} jax_s={jax_s:.3f} "
                      f"us_per_geometry={jax_s / args.large * 1e6:.2f}", flush=True)
    print(f"# cpu_count={os.cpu_count()} jax={jax.__version__} backend={jax.default_backend()}")


if __name__ == "__main__":
    main()
