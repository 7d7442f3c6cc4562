"""Every figure of the README's "Results" and "regime map" sections, from the sweeps that
make them, printed with the command that gives each one.

    python benchmarks/readme_results.py                # all of them (about 10 min warm)
    python benchmarks/readme_results.py --only default,timeline

Each block runs one sweep through :func:`scjax.run` (the command line's sweep, the same
numbers) and prints what the README quotes: Table II under each metric, the paired
contrasts SmartCooper - C-AOL and Oracle - C-AOL at 8 mW / 200 MHz, the schemes at 8 mW /
200 MHz under another reading, Table I, the minimum bandwidth and the regime map's
statements (:func:`scjax.sweep.regimes.claim_sentences`). Nothing here is fitted or typed
in: the README's numbers are copied from this output.
"""

from __future__ import annotations

import argparse

import pandas as pd

import scjax
from scjax.sweep import regimes

POINT = dict(power_mw=8.0, bandwidth_mhz=200.0)
CONTRASTS = (("SmartCooper", "C-AOL"), ("Oracle", "C-AOL"))


def _md(frame: pd.DataFrame, index: bool = False) -> str:
    """A frame as a markdown table (no optional dependency)."""
    f = frame.reset_index() if index else frame
    lines = ["| " + " | ".join(map(str, f.columns)) + " |", "|" + "---|" * f.shape[1]]
    lines += ["| " + " | ".join(map(str, row)) + " |" for row in f.itertuples(index=False)]
    return "\n".join(lines)


def _at(frame: pd.DataFrame, **where) -> pd.DataFrame:
    mask = pd.Series(True, index=frame.index)
    for k, v in where.items():
        mask &= frame[k] == v
    return frame[mask]


def _metrics(res) -> list[str]:
    return [m for m in ("ap50", "ap70", "bev_iou") if m in res.results.columns]


def schemes_at(res, label: str, by: tuple[str, ...] = ()) -> None:
    """The schemes' values at 8 mW / 200 MHz (x100), one row per scheme and reading."""
    r = _at(res.results, **POINT)
    cols = ["scheme", *by, *_metrics(res)]
    print(f"\n{label}: schemes at 8 mW / 200 MHz (x100)")
    out = r[cols].copy()
    for m in _metrics(res):
        out[m] = (100 * out[m]).round(2)
    print(_md(out))


def contrasts_at(res, label: str, by: tuple[str, ...] = (), where: dict | None = None) -> None:
    print(f"\n{label}: paired contrasts (points, 95% interval)")
    rows = []
    for a, b in CONTRASTS:
        for m in _metrics(res):
            c = _at(res.contrast(a, b, m), **(where or POINT))
            for r in c.itertuples(index=False):
                rows.append(dict(contrast=f"{a} - {b}", metric=m,
                                 **{k: getattr(r, k) for k in by},
                                 value=f"{100 * r.difference:+.2f} [{100 * r.ci_low:+.2f}, "
                                       f"{100 * r.ci_high:+.2f}]"))
    print(_md(pd.DataFrame(rows)))


def default() -> None:
    cmd = "python -m scjax.sweep"
    res = scjax.run()
    for m in _metrics(res):
        print(f"\n{cmd}: {res.table2(m)}")
    schemes_at(res, cmd)
    contrasts_at(res, cmd)
    print(f"\n{cmd}: Table I\n{_md(res.table1.round(4))}")
    print(f"\n{cmd}: minimum bandwidth\n{_md(res.min_bandwidth)}")


def timeline() -> None:
    for extra in (dict(), dict(age_charge="sent")):
        keys = dict(processing_latency=10, adjuster=["fill", "deadline"], **extra)
        cmd = "--sweep table2 " + " ".join(
            f"{k}={','.join(v) if isinstance(v, list) else v}" for k, v in keys.items())
        res = scjax.run("table2", **keys)
        schemes_at(res, cmd, by=("adjuster",))
        contrasts_at(res, cmd, by=("adjuster",))
        # every column of Table II under fill: SmartCooper - C-AOL
        r = res.contrast("SmartCooper", "C-AOL", "ap70")
        print(f"\n{cmd}: SmartCooper - C-AOL at AP@0.7, every column")
        print(_md(r[["adjuster", "power_mw", "bandwidth_mhz", "difference"]].assign(
            difference=lambda f: (100 * f.difference).round(2))))


def readings() -> None:
    for keys in (dict(ap_convention="global"), dict(ap_table="pose_noise"),
                 dict(ap_table="pose_noise_strong"), dict(age="continuous")):
        cmd = "--sweep table2 " + " ".join(f"{k}={v}" for k, v in keys.items())
        res = scjax.run("table2", **keys)
        schemes_at(res, cmd)
        contrasts_at(res, cmd)
        if keys.get("age") == "continuous":
            r = _at(res.results, power_mw=8.0, bandwidth_mhz=100.0)
            print(f"\n{cmd}: at 8 mW / 100 MHz (x100)")
            print(_md(r[["scheme", *_metrics(res)]]))


def regime_map() -> None:
    res = scjax.run("regimes")
    frame = res.regimes
    for m in _metrics(res):
        print(f"\n--sweep regimes: claims at {m}")
        for line in regimes.claim_sentences(frame, metric=m):
            print("-", line)
    print("\n--sweep regimes: the judger")
    for line in regimes.judger_sentences(frame):
        print("-", line)
    ap = frame[frame.claim != regimes.MINBW_CLAIM]
    summary = ap.groupby(["quantity", "metric", *[c for c in regimes.PANEL_COLUMNS
                                                  if ap[c].notna().any()]],
                         dropna=False).agg(
        holds=("verdict", lambda v: int((v == "holds").sum())),
        fails=("verdict", lambda v: int((v == "fails").sum())),
        cells=("verdict", "size"), low=("value", "min"), high=("value", "max"))
    print("\n--sweep regimes: verdicts per panel")
    print(_md(summary.round(2), index=True))


BLOCKS = {"default": default, "timeline": timeline, "readings": readings,
          "regimes": regime_map}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=",".join(BLOCKS),
                    help=f"comma-separated blocks: {', '.join(BLOCKS)}")
    args = ap.parse_args(argv)
    for name in args.only.split(","):
        if name not in BLOCKS:
            ap.error(f"--only: unknown block {name!r} (one of {', '.join(BLOCKS)})")
        BLOCKS[name]()


if __name__ == "__main__":
    main()
