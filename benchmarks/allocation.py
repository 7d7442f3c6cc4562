"""Batched JAX allocation vs the cvxpy/Clarabel DPP loop on the same geometries.

    python benchmarks/allocation.py                      # 1000 and 10,000 geometries
    python benchmarks/allocation.py --sizes 1000 --cvxpy-geometries 1000

For each of TWF, TWD, C-AOL and SmartCooper and each size G it prints one line

    <scheme> geometries=<G> jax_ms=<ms> cvxpy_ms=<ms> speedup=<ratio> max_rel_gap=<gap>

``jax_ms`` is one ``allocate(..., solver="jax")`` call over all G geometries after
compilation: ``timeit``'s autorange picks the calls per measurement (>= 0.2 s), and the
best of ``--repeats`` (default 30) measurements is kept, which is stable to a few percent
on a quiet machine (the spread is printed as ``jax_median_ms``). ``cvxpy_ms`` is the DPP
loop (every program already built, each geometry a re-solve), timed on the first
``--cvxpy-geometries`` geometries (default 1000; best of ``--cvxpy-repeats``) and scaled
to G: the loop solves one geometry at a time, so its cost is linear in G (say
``--cvxpy-geometries 10000`` to time it at full size). ``max_rel_gap`` is the largest
relative difference of the two objectives over the geometries both solved. The summary
line gives the slowest scheme whose rule optimises (a closed form, Eq. 1's equal split,
has no program for cvxpy to solve either).

Links: highway LOS path loss (3GPP TR 37.885) over 5-70 m, 3 dB shadowing, Rayleigh
fading, 8 mW, 200 MHz, ``--collaborators`` per geometry (default 3); importance weights
uniform in [0.05, 1]; the SmartCooper keep mask drops a collaborator whose weight is below
0.4 beyond 35 m. Everything runs in float64. The last line gives the load average: the
ratios move with it (cvxpy's loop is slowed by load more than one compiled call).
"""

from __future__ import annotations

import argparse
import os
import time
import timeit

import jax
import numpy as np

from scjax import units
from scjax.allocation import allocate
from scjax.allocation._synthetic import distance_keep, sample_links
from scjax.allocation.schemes import scheme_of

SCHEMES = ("TWF", "TWD", "C-AOL", "SmartCooper")
#: Rules with nothing to optimise (cvxpy solves no program for them either): left out of
#: the summary line's slowest scheme (under the default allocation reading, C-AOL's and
#: SmartCooper's Eq. 1 split, a few-x "speed-up" over a loop that only assembles).
CLOSED_FORM = ("equal_split", "none")


def _links(n_geometries, n_links, seed):
    gain, dist, w = sample_links(jax.random.PRNGKey(seed), n_geometries, n_links)
    return dict(gain_linear=np.asarray(gain), weights=np.asarray(w),
                keep=np.asarray(distance_keep(dist, w)),
                tx_power_mw=units.TX_POWER_MW, bandwidth_hz=units.BANDWIDTH_HZ,
                n_subchannels=max(n_links, units.N_SUBCHANNELS))


def _head(links, n):
    return {k: (v[:n] if isinstance(v, np.ndarray) else v) for k, v in links.items()}


def best_of(fn, repeats):
    """(best, median) seconds of one call: autorange calls per measurement, ``repeats``
    measurements."""
    timer = timeit.Timer(lambda: jax.block_until_ready(fn()))
    number, _ = timer.autorange()
    runs = np.array(timer.repeat(repeat=repeats, number=number)) / number
    return float(runs.min()), float(np.median(runs))


def _cvxpy_seconds(scheme, links, repeats):
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = allocate(scheme, solver="cvxpy", **links)
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 10_000])
    parser.add_argument("--collaborators", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--cvxpy-geometries", type=int, default=1000)
    parser.add_argument("--cvxpy-repeats", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    worst = {}
    with jax.enable_x64(True):
        links = _links(max(args.sizes), args.collaborators, args.seed)
        n_cvx = min(args.cvxpy_geometries, max(args.sizes))
        ref = _head(links, n_cvx)
        for scheme in SCHEMES:
            allocate(scheme, solver="cvxpy", **_head(links, 8))  # build the DPP programs
            cvx_s, b = _cvxpy_seconds(scheme, ref, args.cvxpy_repeats)
            per_geometry = cvx_s / n_cvx
            ob = np.asarray(b.objective)
            for g in args.sizes:
                part = _head(links, g)
                a = allocate(scheme, solver="jax", **part)  # compile for this shape
                jax_s, jax_med = best_of(lambda s=scheme, p=part: allocate(s, solver="jax", **p),
                                         args.repeats)
                m = min(g, n_cvx)
                oa = np.asarray(a.objective)[:m]
                gap = float(np.max(np.abs(oa - ob[:m]) / np.maximum(np.abs(ob[:m]), 1e-300)))
                ratio = per_geometry * g / jax_s
                if scheme_of(scheme, None, None).allocation_rule not in CLOSED_FORM:
                    worst[g] = min(worst.get(g, np.inf), ratio)
                print(f"{scheme} geometries={g} jax_ms={jax_s * 1e3:.3f} "
                      f"jax_median_ms={jax_med * 1e3:.3f} cvxpy_ms={per_geometry * g * 1e3:.0f} "
                      f"speedup={ratio:.0f} max_rel_gap={gap:.2e}", flush=True)
    for g, r in worst.items():
        print(f"slowest optimising scheme at {g} geometries: {r:.0f}x (rules "
              f"{', '.join(CLOSED_FORM)} left out: closed forms)")
    print(f"# cvxpy timed on {n_cvx} geometries; cpu_count={os.cpu_count()} "
          f"jax={jax.__version__} backend={jax.default_backend()} "
          f"loadavg={' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
