"""``python -m scjax.sweep``: parse, validate, dispatch. All the work is elsewhere.

stdout carries the tables alone (``... > table.md`` captures just the table); the summary
line, the progress bar, warnings and errors go to stderr.

Exit codes: 0 done; 2 bad input or an output that cannot be written (one line on stderr
naming the key, value or file; nothing written); 1 a solver failed, or a dask cluster
could not finish the tasks (one line); 130
interrupted by SIGINT, 143 by SIGTERM (nothing written; the signal handling of
``python -m scjax.sweep`` is in :mod:`scjax.sweep.__main__`).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from scjax._cache import enable_cache, fast_compile
from scjax.errors import InputError, OutputError, ScjaxError, TableError
from scjax.sweep import config, executor, files, keys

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
bandwidth half. The arguments' order does not matter (the product runs in the keys'
order below); a list's values must differ."""

_EPILOG = "keys (default, unit, meaning):\n" + keys.help_table() + """

output directory: --out is written atomically and marked as the tool's own (a file
.scjax-output lists what it wrote); only those files are ever replaced or removed. A
non-empty directory without the marker is refused unless --force, which writes beside its
files and still replaces none of them. stdout carries the tables alone (`> table.md` captures
just the table); the summary line, progress and errors go to stderr.

exit status: 0 done; 2 bad input or an output that cannot be written (one line, nothing
written); 1 a solver failed, or the dask cluster could not finish the tasks; 130 SIGINT, 143 SIGTERM, 129 SIGHUP (nothing written).

examples:
  python -m scjax.sweep power=4,8,12
  python -m scjax.sweep bandwidth=100,150,200 geometries=2000
  python -m scjax.sweep --sweep thresholds --out runs/thresholds
  python -m scjax.sweep --sweep min_bandwidth min_bandwidth_quantile=0.5
  python -m scjax.sweep --sweep thresholds --workers 2           # 2 local worker processes
  python -m scjax.sweep --sweep thresholds --scheduler tcp://HOST:8786 --resume"""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage + message)
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _sweep_listing() -> str:
    """``built-in sweeps:`` with each one's description, for --help."""
    names = files.known_sweeps()
    if not names:
        return "built-in sweeps: none found (the package data is missing)"
    rows = []
    width = max(len(n) for n in names) + 2
    for name in names:
        try:
            about = str(files._load_toml(files.sweeps_dir() / f"{name}.toml").get("description", ""))
        except InputError:
            about = "(unreadable)"
        rows.append(f"  {name:<{width}}{' '.join(about.split())}")
    return "built-in sweeps (--sweep NAME):\n" + "\n".join(rows)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=_PROG, description=_DESCRIPTION,
                epilog=_sweep_listing() + "\n\n" + _EPILOG,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    known = ", ".join(files.known_sweeps()) or "none found"
    p.add_argument("--sweep", metavar="NAME|PATH", default=None,
                   help=f"a built-in sweep ({known}) or a path to a sweep file")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output directory (default: outputs/SWEEP, or outputs/SWEEP-<hash> "
                        "with overrides)")
    p.add_argument("--force", action="store_true",
                   help="write into a non-empty directory this tool did not write, beside "
                        "its files (none of them is replaced or deleted)")
    p.add_argument("--no-cache", action="store_true",
                   help="keep no compiled programs on disk (default: kept in $SCJAX_CACHE_DIR, "
                        "else $XDG_CACHE_HOME/scjax/jax or ~/.cache/scjax/jax, so a second run "
                        "starts without compiling)")
    p.add_argument("--quiet", action="store_true",
                   help="print no table on stdout (the summary line still goes to stderr)")
    p.add_argument("--executor", choices=executor.EXECUTORS, default=None,
                   help="where the tasks (one setting x scene size x chunk each) run: threads "
                        "(a pool of threads in this process, one per CPU: the default), serial "
                        "(one after the other in this process) or dask (dask.distributed, pip "
                        "install 'scjax[distributed]'); --scheduler or --workers imply dask. "
                        "Every executor writes the same bytes")
    p.add_argument("--threads", metavar="N", type=int, default=None,
                   help="threads of --executor threads (default: one per CPU, at most 8)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="address of a running dask scheduler, e.g. tcp://HOST:8786 (started "
                        "with `dask scheduler`, and `dask worker ADDRESS` on each machine)")
    p.add_argument("--workers", metavar="N", type=int, default=None,
                   help="start a local dask cluster of N worker processes on 127.0.0.1 "
                        "(--executor dask alone: one per CPU); at most one per CPU and one "
                        f"per {executor.WORKER_MEMORY_BYTES >> 30} GiB of available memory "
                        f"(here, now: {executor.max_local_workers()})")
    p.add_argument("--worker-timeout", metavar="S", type=float, default=None,
                   help="with dask: fail (exit 1) when no worker has been connected to the "
                        "scheduler for S seconds, instead of waiting forever (default "
                        f"{executor.WORKER_TIMEOUT_S:g}: a worker restarted by its nanny is "
                        "back in seconds, a cluster manager's replacement in well under a "
                        "minute)")
    p.add_argument("--resume", action="store_true",
                   help="reuse the chunks that a killed run into the same --out finished (kept "
                        "in .OUT.checkpoints/ beside it); without it a run starts afresh")
    p.add_argument("overrides", nargs="*", metavar="key=value",
                   help="settings: key=value or key=a,b,c (see the keys below)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_intermixed_args(argv)
    try:
        if args.out is not None and not args.out.strip():
            raise InputError("--out=: empty value (name a directory; --out . is the current one)")
        fast_compile()  # before JAX's backend starts (it reads XLA_FLAGS once)
        plan = config.resolve(args.sweep, args.overrides, args.out)
        if not args.no_cache:
            enable_cache()
        return _run(plan, args)
    except (InputError, TableError, OutputError) as exc:
        _fail(exc)
        return 2
    except ScjaxError as exc:
        _fail(exc)
        return 1
    except OSError as exc:  # a file the sweep reads (an AP table, say) and the OS refused
        where = files.short(exc.filename, 160) if exc.filename is not None else "a file"
        _fail(f"{where}: {exc.strerror or exc}")
        return 2
    except KeyboardInterrupt:
        print(f"{_PROG}: interrupted; nothing written", file=sys.stderr)
        return 130


def _fail(exc: Exception | str) -> None:
    # One line, whatever the message held, and no word of it longer than a screen line
    # (a 100,000-character value is cut, not echoed).
    line = " ".join(files.short(word, _WORD_CHARS) for word in str(exc).split())
    print(f"{_PROG}: error: {line}", file=sys.stderr)


_WORD_CHARS = 200


def _run(plan: config.Plan, args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from scjax.sweep import checkpoint, outputs, pipeline
    from scjax.sweep.figure_process import FigureProcess, discard_early

    t0 = time.perf_counter()
    # Whose directory --out is, before any work (checked again when the files move in).
    files.check_owner(plan.out, outputs.planned_outputs(s.kind for s in plan.studies),
                      force=args.force)
    outputs.remove_stale_stages(plan.out)  # what killed runs left (again before the commit)
    # Finished chunks are kept beside --out while the tasks run: a process that dies then
    # (SIGKILL, or a signal: see __main__) leaves them for --resume. However the computing
    # ends in this process (done, an error, KeyboardInterrupt), they are removed.
    ck = checkpoint.Checkpoints.for_out(plan.out, resume=args.resume)
    with outputs.staged_directory(plan.out, force=args.force) as stage:
        # The figures' process (launched by __main__ before JAX's import, so that its own
        # imports ran on the core that import left idle; else launched here) draws into
        # the staging folder while the scheme tasks still run when the figures
        # need nothing of theirs (pipeline.early_figures), else once everything is in;
        # then a second helper draws their PDFs beside the first's PNGs (on the core this
        # process leaves idle while it waits for them).
        painter = None
        if pipeline.draws_figures(plan):
            painter = FigureProcess.start(split=not pipeline.early_figures(plan))
        else:
            discard_early()
        try:
            try:
                with executor.make_executor(args.executor, scheduler=args.scheduler,
                                            workers=args.workers, threads=args.threads,
                                            compilation_cache=not args.no_cache,
                                            worker_timeout_s=args.worker_timeout) as ex:
                    runner = pipeline.Runner(plan, executor=ex, checkpoints=ck)
                    runner.load_tables()  # a bad table fails here, before any work
                    with tqdm(total=runner.total_chunks(), desc=f"sweep {plan.name}",
                              unit="task", disable=not sys.stderr.isatty(), file=sys.stderr,
                              leave=False) as bar:
                        runner.tick = bar.update
                        results = runner.run(figure_data=None if painter is None else (
                            lambda early: painter.submit(
                                outputs.figure_jobs(plan, early, stage))))
            finally:
                ck.clear()
            printed = outputs.render(plan, results, stage, figure_process=painter)
        finally:  # the helper ends before a failed run's staging folder is removed
            if painter is not None:
                painter.close()
        names = sorted(p.name for p in stage.iterdir() if not p.name.startswith("."))
    if not args.quiet and "table2" in printed:
        _print_table(printed["table2"])
    n_settings = sum(len(s.points) for s in plan.studies)
    print(f"scjax.sweep: sweep '{plan.name}', {n_settings} settings in "
          f"{time.perf_counter() - t0:.1f} s -> {plan.out}/ ({', '.join(names)})",
          file=sys.stderr)
    return 0


def _print_table(text: str) -> None:
    """The table on stdout; a reader that went away (``| head``) is no error: the files
    are written."""
    try:
        print(text)
        sys.stdout.flush()
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # Python's flush at exit must not fail again
        os.close(devnull)
