"""Benchmark: loading the default AP table and the vectorised join (predict) at sweep sizes.

    python benchmarks/perception_table.py [--table default]

Prints the load time (checksum included) and the predict time per call for 10^4, 10^5 and
10^6 geometries with 4 collaborator slots, fused at random with random quality.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from scjax import ap_table


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--table", default="default")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    table = ap_table.load(args.table)
    print(f"load {args.table}: {1e3 * (time.perf_counter() - t0):.1f} ms, {len(table.frame)} cells")
    rng = np.random.default_rng(0)
    lat_max = table.latency_range_ms[1]
    d_lo, d_hi = table.distance_range_m
    for g in (10_000, 100_000, 1_000_000):
        q = dict(fused=rng.uniform(size=(g, 4)) < 0.6, alpha=rng.uniform(0, 1, (g, 4)),
                 latency_ms=rng.uniform(0, lat_max, (g, 4)),
                 distance_m=rng.uniform(d_lo, min(d_hi, 1e3), (g, 4)))
        table.predict(**q)
        reps = 5 if g <= 100_000 else 2
        t0 = time.perf_counter()
        for _ in range(reps):
            table.predict(**q)
        dt = (time.perf_counter() - t0) / reps
        print(f"predict {g:>9,d} geometries: {1e3 * dt:8.1f} ms ({1e9 * dt / g:.0f} ns/geometry)")


if __name__ == "__main__":
    main()
