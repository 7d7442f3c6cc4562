"""Benchmark: time of the AP table's ``predict`` per geometry, and its share of the default
sweep.

    python benchmarks/ap_table_predict.py [--geometries 5000 100000 1000000] [--repeats 5]
        [--fused 0.6] [--table default] [--sweep]

Times ``APTable.predict`` on random queries of ``G`` geometries x 4 collaborators
(``--fused``: the fraction fused; 10 % of those at alpha = 0; ages up to the table's
largest, distances over its range) and prints the best of ``--repeats`` runs and the time
per geometry. ``--sweep`` also runs the default sweep (``python -m scjax.sweep``) once into
a temporary directory with ``predict`` timed, and prints the number of calls and their
total. Only the public API is used, so the same script times another checkout
(``PYTHONPATH=/path/to/checkout``).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import tempfile
import time

import numpy as np

from scjax import ap_table


def queries(table, g: int, fused_fraction: float, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    fused = rng.uniform(size=(g, 4)) < fused_fraction
    alpha = np.where(rng.uniform(size=(g, 4)) < 0.1, 0.0, rng.uniform(*table.alpha_range, (g, 4)))
    d_lo, d_hi = table.distance_range_m
    return dict(fused=fused, alpha=alpha,
                latency_ms=rng.uniform(*table.latency_range_ms, (g, 4)),
                distance_m=rng.uniform(d_lo, min(d_hi, 1e3), (g, 4)))


def time_predict(table, q: dict, repeats: int) -> float:
    table.predict(**q)  # warm
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        table.predict(**q)
        best = min(best, time.perf_counter() - t0)
    return best


def time_sweep() -> tuple[int, float, float]:
    """(calls, predict seconds, sweep seconds) of one default sweep."""
    from scjax.sweep import cli

    orig = ap_table.APTable.predict
    spent = [0, 0.0]

    def timed(self, **kw):
        t0 = time.perf_counter()
        out = orig(self, **kw)
        spent[0] += 1
        spent[1] += time.perf_counter() - t0
        return out

    ap_table.APTable.predict = timed
    try:
        with tempfile.TemporaryDirectory() as out, contextlib.redirect_stdout(io.StringIO()):
            t0 = time.perf_counter()
            rc = cli.main(["--out", f"{out}/sweep"])
            total = time.perf_counter() - t0
    finally:
        ap_table.APTable.predict = orig
    if rc != 0:
        raise SystemExit(f"the default sweep exited {rc}")
    return spent[0], spent[1], total


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--geometries", type=int, nargs="+", default=[5000, 100_000, 1_000_000])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--fused", type=float, default=0.6)
    ap.add_argument("--table", default="default")
    ap.add_argument("--sweep", action="store_true", help="also time predict in the default sweep")
    args = ap.parse_args(argv)
    table = ap_table.load(args.table)
    print(f"{ap_table.__file__}: {table!r}")
    for g in args.geometries:
        q = queries(table, g, args.fused)
        best = time_predict(table, q, args.repeats if g <= 100_000 else 1)
        print(f"G={g:>9,} x 4, fused {q['fused'].mean():.2f}: {best * 1e3:9.1f} ms "
              f"({best / g * 1e6:.2f} us per geometry)")
    if args.sweep:
        calls, spent, total = time_sweep()
        print(f"default sweep: {calls} predict calls, {spent:.2f} s of {total:.1f} s")


if __name__ == "__main__":
    main()
