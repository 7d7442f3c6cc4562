"""``python -m scjax.sweep``: parse, validate, dispatch. All the work is elsewhere.

Exit codes: 0 done; 2 bad input (one line on stderr naming the key and the value, nothing
written); 1 a solver failed (one line); 130 interrupted (nothing written).
"""

from __future__ import annotations

import argparse
import sys
import time

from scjax.errors import InputError, ScjaxError, TableError
from scjax.sweep import config, keys

_PROG = "python -m scjax.sweep"

_DESCRIPTION = """\
Channel-aware collaborative perception sweeps (SmartCooper): Table II (the five schemes vs
power and bandwidth), Table I (collaborators added by distance, ideal vs non-ideal
channels), the minimum required bandwidth vs power, and the score vs distance figure.

Overrides use Hydra's basic grammar: key=value, or key=a,b,c for a list; several keys give
the cartesian product; a key given here replaces that key everywhere in the sweep; keys not
given keep the sweep's values or their defaults. Without --sweep the sweep is 'default'
(all products) when no key has a list and 'point' (the scheme comparison alone) when one
does, so `power=4,8,12` is the power half of Table II and `bandwidth=100,150,200` the
bandwidth half."""

_EPILOG = "keys (default, unit, meaning):\n" + keys.help_table() + """

examples:
  python -m scjax.sweep power=4,8,12
  python -m scjax.sweep bandwidth=100,150,200 geometries=2000
  python -m scjax.sweep --sweep thresholds --out runs/thresholds
  python -m scjax.sweep --sweep min_bandwidth min_bandwidth_quantile=0.5"""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage + message)
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=_PROG, description=_DESCRIPTION, epilog=_EPILOG,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    known = ", ".join(config.known_sweeps())
    p.add_argument("--sweep", metavar="NAME|PATH", default=None,
                   help=f"a sweep in sweeps/ ({known}) or a path to a sweep file")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output directory (default: outputs/SWEEP, or outputs/SWEEP-<hash> "
                        "with overrides)")
    p.add_argument("--quiet", action="store_true", help="print only the summary line")
    p.add_argument("overrides", nargs="*", metavar="key=value",
                   help="settings: key=value or key=a,b,c (see the keys below)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        plan = config.resolve(args.sweep, args.overrides, args.out)
        return _run(plan, quiet=args.quiet)
    except (InputError, TableError) as exc:
        _fail(exc)
        return 2
    except ScjaxError as exc:
        _fail(exc)
        return 1
    except KeyboardInterrupt:
        print(f"{_PROG}: interrupted; nothing written", file=sys.stderr)
        return 130


def _fail(exc: Exception) -> None:
    line = " ".join(str(exc).split())  # one line, whatever the message held
    print(f"{_PROG}: error: {line}", file=sys.stderr)


def _run(plan: config.Plan, *, quiet: bool) -> int:
    from tqdm import tqdm

    from scjax.sweep import outputs, pipeline

    t0 = time.perf_counter()
    runner = pipeline.Runner(plan)
    runner.load_tables()  # a bad table fails here, before any work
    with tqdm(total=runner.total_chunks(), desc=f"sweep {plan.name}", unit="chunk",
              disable=not sys.stderr.isatty(), file=sys.stderr, leave=False) as bar:
        runner.tick = bar.update
        results = runner.run()
    with outputs.staged_directory(plan.out) as stage:
        printed = outputs.render(plan, results, stage)
        names = sorted(p.name for p in stage.iterdir())
    if not quiet and "table2" in printed:
        print(printed["table2"])
    n_settings = sum(len(s.points) for s in plan.studies)
    print(f"scjax.sweep: sweep '{plan.name}', {n_settings} settings in "
          f"{time.perf_counter() - t0:.1f} s -> {plan.out}/ ({', '.join(names)})")
    return 0
