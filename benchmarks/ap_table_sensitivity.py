"""Benchmark: how far the sweep's scheme comparison moves with the AP table's uncertainty.

    python benchmarks/ap_table_sensitivity.py [--draws 50] [--seed 0] [override ...]

At one sweep setting (the defaults: 8 mW, 200 MHz, 10,000 geometries; overrides as for
``python -m scjax.sweep``) the allocations are computed once, then joined with

* the default table under each count join rule (``mitigated_count``, the table's;
  ``effective_count``, the earlier one, from ``benchmarks/_superseded_rules.py``), and
* ``--draws`` copies of the default table whose every cell is moved by an independent
  normal draw of its own bootstrap standard error (AP@0.5 and AP@0.7 alike), under the
  table's rule (cell groups share scenes, so independent draws are an approximation),

and prints every scheme's mean AP with the spread over the draws, and the same for the
SmartCooper - C-AOL difference. Nothing is fitted; the table itself is not changed.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np
import pandas as pd
from _superseded_rules import EffectiveCount

from scjax import ap_table
from scjax.ap_table.rules import MitigatedCount
from scjax.sweep import config, pipeline


def point_values(overrides) -> dict:
    plan = config.resolve("point", list(overrides), out=tempfile.gettempdir())  # writes nothing
    (study,) = [s for s in plan.studies if s.kind == "schemes"]
    if len(study.points) != 1:
        raise SystemExit("give one setting (no lists in the overrides)")
    return study.points[0]


def allocations(values: dict):
    """[(scene, n_valid, {scheme: allocation})] for every chunk of the setting."""
    runner = pipeline.Runner(config.Plan(name="point", source="", source_sha256="",
                                         description="", overrides=(), settings=values,
                                         studies=(), out=None))
    return list(runner.allocations(values))


def scheme_means(table, allocs, clamp_latency: bool) -> dict:
    """Mean AP@0.5, AP@0.7 (%) of every scheme over the setting's geometries."""
    sums = {s: [[], []] for s in pipeline.SCHEMES}
    for scene, n, res in allocs:
        for s, r in res.items():
            a50, a70 = pipeline.predict(table, scene, r["fused"], r["alpha"], r["age_s"],
                                        clamp_latency=clamp_latency)
            sums[s][0].append(a50[:n])
            sums[s][1].append(a70[:n])
    return {s: (100 * np.concatenate(v[0]).mean(), 100 * np.concatenate(v[1]).mean())
            for s, v in sums.items()}


def perturbed(base, rng) -> ap_table.APTable:
    """The table with every cell of its declared convention moved by a normal draw of its
    standard error (its copy under the convention's own name, if any, moved alike)."""
    f = base.frame.copy()
    declared = base.provenance.get("ap_convention")
    for col in ("ap50", "ap70"):
        f[col] = np.clip(f[col] + rng.normal(size=len(f)) * f[col + "_se"], 0.0, 1.0)
        if f"{col}_{declared}" in f:
            f[f"{col}_{declared}"] = f[col]
    return ap_table.from_frame(f, base.provenance, base.path)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--draws", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args(argv)
    values = point_values(args.overrides)
    if values["ap_table"] != "default":
        raise SystemExit("this benchmark perturbs the default table")
    t0 = time.perf_counter()
    allocs = allocations(values)
    print(f"allocations at power={values['power']} mW, bandwidth={values['bandwidth']} MHz, "
          f"{values['geometries']} geometries: {time.perf_counter() - t0:.1f} s")
    base = ap_table.load("default")
    clamp = values["clamp_latency"]
    rows = []
    for rule in (MitigatedCount, EffectiveCount):
        t = ap_table.from_frame(base.frame, base.provenance, base.path, join_rule=rule)
        m = scheme_means(t, allocs, clamp)
        rows += [dict(what=rule.name, scheme=s, ap50=v[0], ap70=v[1]) for s, v in m.items()]
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    for d in range(args.draws):
        m = scheme_means(perturbed(base, rng), allocs, clamp)
        rows += [dict(what=f"draw{d}", scheme=s, ap50=v[0], ap70=v[1]) for s, v in m.items()]
    print(f"{args.draws} perturbed tables in {time.perf_counter() - t0:.1f} s "
          f"(table rule: {base.join_rule})")
    df = pd.DataFrame(rows)
    wide = df.pivot(index="what", columns="scheme", values=["ap50", "ap70"])
    draws = wide[wide.index.str.startswith("draw")]
    for metric in ("ap50", "ap70"):
        print(f"\n{metric.upper()} (%)   " + "  ".join(f"{s:>18}" for s in pipeline.SCHEMES)
              + "  SmartCooper-C-AOL")
        for what in ("mitigated_count", "effective_count"):
            r = wide.loc[what, metric]
            print(f"{what:>15}  " + "  ".join(f"{r[s]:18.2f}" for s in pipeline.SCHEMES)
                  + f"  {r['SmartCooper'] - r['C-AOL']:+17.2f}")
        d = draws[metric]
        diff = d["SmartCooper"] - d["C-AOL"]
        print(f"{'cell noise sd':>15}  " + "  ".join(f"{d[s].std(ddof=1):18.2f}"
                                                  for s in pipeline.SCHEMES)
              + f"  {diff.std(ddof=1):17.2f}")
        print(f"{'draws 5-95%':>15}  " + "  ".join(
            f"{np.percentile(d[s], 5):8.2f}-{np.percentile(d[s], 95):<9.2f}"
            for s in pipeline.SCHEMES)
            + f"  {np.percentile(diff, 5):+.2f} to {np.percentile(diff, 95):+.2f}")


if __name__ == "__main__":
    main()
