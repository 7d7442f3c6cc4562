"""``python -m scjax.sweep``: see :mod:`scjax.sweep.cli`.

Signals. SIGINT, SIGTERM and SIGHUP end the run at any moment with exit status 128 + the
signal's number (130, 143, 129) and one line on stderr; no staging folder is left. Python's
default SIGINT handling raises ``KeyboardInterrupt`` wherever the main thread happens to be:
inside a JAX/XLA compilation or in a garbage-collection callback the exception is swallowed
("Exception ignored in _xla_gc_callback") or it leaves XLA's state half built, and the
interpreter's teardown then crashes (exit 139). Here no exception is raised at all: the
signal's number goes through :func:`signal.set_wakeup_fd` to a watcher thread, which removes
this process's staging folders (waiting for a commit under way to finish), prints the line
and leaves with :func:`os._exit`, so no teardown runs. A signal the parent set to be ignored
(``nohup``, a background job's SIGINT) stays ignored.

The handlers are installed before the command line module (and with it JAX) is imported;
the import of the packages ``scjax`` and ``scjax.sweep`` themselves comes first. Then the
figures' helper process is launched (:func:`scjax.sweep.figure_process.start_early`), so
that its imports run while this process imports JAX.

Exit. The process leaves with :func:`leave` (its streams flushed, then :func:`os._exit`):
Python's teardown of JAX and the other libraries adds half a second to every run and
nothing to its outputs.
"""

import os
import signal
import sys
import threading

_PROG = "python -m scjax.sweep"
_SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP")


def _on_signal(signum: int) -> None:
    """Clean up and leave at once (runs in the watcher thread)."""
    committed = None
    try:
        files = sys.modules.get("scjax.sweep.files")  # never import here (import lock)
        abandon = getattr(files, "abandon_stages", None)
        if abandon is not None:
            committed = abandon()
        _remove_temporaries()
        if committed is not None:  # the signal came after the files moved into place
            msg = f"{_PROG}: interrupted after the outputs were written to {committed}/\n"
        else:
            msg = f"{_PROG}: interrupted; nothing written\n"
        os.write(2, msg.encode(errors="replace"))
    finally:
        os._exit(128 + signum)


def _remove_temporaries() -> None:
    """What this process made in the temporary directory: dask's log files and the
    matplotlib folder of a read-only HOME (an ``os._exit`` runs no ``atexit``)."""
    for module, name in (("scjax.sweep.executor", "abandon_logs"),
                         ("scjax.sweep.figure_process", "remove_temporary")):
        remove = getattr(sys.modules.get(module), name, None)  # never import here
        if remove is not None:
            try:
                remove()
            except Exception:  # noqa: BLE001 (leaving comes first)
                pass


def _watch(read_fd: int, ours: frozenset) -> None:
    while True:
        try:
            data = os.read(read_fd, 1)
        except InterruptedError:
            continue
        if data and data[0] in ours:  # another library's handled signal is not an end
            _on_signal(data[0])


def install_signal_handlers() -> None:
    """Route SIGINT/SIGTERM/SIGHUP to the watcher thread (main thread only)."""
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)
    signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    ours = set()
    for name in _SIGNALS:
        sig = getattr(signal, name, None)
        if sig is not None and signal.getsignal(sig) is not signal.SIG_IGN:
            ours.add(int(sig))
    threading.Thread(target=_watch, args=(read_fd, frozenset(ours)), name="scjax-signals",
                     daemon=True).start()
    for sig in ours:
        signal.signal(sig, lambda *_: None)  # the wakeup fd carries the signal


def leave(status: int) -> None:
    """End the process with ``status`` once its output is flushed, without Python's
    teardown: unloading JAX, XLA's thread pools, pandas and matplotlib takes a noticeable
    part of a short run (docs/performance.md) and does nothing for a run whose files are
    written, whose executor is closed and whose threads have finished."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (BrokenPipeError, ValueError):  # a reader that went away; a closed stream
            pass
    _remove_temporaries()
    os._exit(status)


def _may_draw(argv: list[str]) -> bool:
    """Whether a run with these arguments may draw figures: not a call for help."""
    return not any(a.startswith("-h") or (a.startswith("--h") and "--help".startswith(a))
                   for a in argv)


if __name__ == "__main__":
    install_signal_handlers()
    if _may_draw(sys.argv[1:]):  # the figures' helper imports beside JAX's import
        from scjax.sweep.figure_process import start_early

        start_early()
    from scjax.sweep.cli import main

    leave(main())
