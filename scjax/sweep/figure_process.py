"""The sweep's figures, drawn by a second Python process while this one computes.

matplotlib holds Python's lock while it draws, and its first figure of a process also
pays for the import and for building its font and text caches: a large part of a warm
default sweep, on one core, after the computing is done (docs/performance.md). :meth:`FigureProcess.start`
launches a helper interpreter when the run starts; it imports matplotlib, its PNG and PDF
backends and the figures' modules (without JAX, so it starts fast) and loads the
default font, then waits. ``python -m scjax.sweep`` launches it before it imports JAX
(:func:`start_early`), so that the helper's imports run on the core that JAX's import
leaves idle. :func:`scjax.sweep.outputs.render` hands it
the figures (:class:`FigureJob`: the function that builds one, its arguments and the stem
of its files in the staging folder) and writes the tables meanwhile.

Figures handed over only once every task is done (a regime map needs the whole scheme
comparison) are drawn by two helpers at once, one writing their PNGs, the other their PDFs
(:meth:`FigureProcess.start` with ``split``; each builds and lays out the figure, the PDF
with the PNG renderer's layout, so the bytes are those of one process writing both): this
process only waits then, and the regime map's figure, a third of a grid's time, is drawn
on both cores.

The helper draws with the very functions the command would call (``scjax.sweep.figures``,
``scjax.sweep.regimes`` and :func:`scjax.sweep.writers.save_figure`), so the files are the
same bytes. When it cannot be started, dies, times out or reports an error, the figures it
did not finish are drawn in this process, as without it (an error then surfaces from
there, with its usual message). It ends with its parent: it exits after one batch of
figures, on end of input, and on Linux the kernel kills it when the parent dies (SIGKILL
included).
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import pickle
import subprocess
import sys
import threading
from pathlib import Path

__all__ = ["FigureJob", "FigureProcess", "discard_early", "draw", "matplotlib_dir",
           "remove_temporary", "serve", "split_formats", "start_early"]

#: Seconds the command waits for the helper's figures before drawing them itself.
TIMEOUT_S = 60.0
#: The helper's scheduling priority, relative to the command's: its imports and warm-up
#: take what the compiling and computing leave idle, yet it draws while the scheme tasks
#: run (the values compared: docs/performance.md).
NICENESS = 5

_BOOT = ("import sys; sys.path.insert(0, sys.argv[1]); "
         "from scjax.sweep.figure_process import serve; serve(int(sys.argv[2]))")


@dataclasses.dataclass(frozen=True)
class FigureJob:
    """One figure: ``target`` ("module:function") builds it from ``args``/``kwargs`` and
    :func:`scjax.sweep.writers.save_figure` writes ``stem.png`` and ``stem.pdf`` (those of
    ``formats``)."""

    target: str
    args: tuple
    kwargs: dict
    stem: Path
    formats: tuple[str, ...] = ("png", "pdf")


def draw(job: FigureJob) -> list[str]:
    """Build and save one figure in this process; the names of the files written."""
    from scjax.sweep.writers import save_figure

    module, name = job.target.split(":")
    fig = getattr(importlib.import_module(module), name)(*job.args, **job.kwargs)
    return save_figure(fig, Path(job.stem), job.formats)


def split_formats(jobs: list[FigureJob]) -> tuple[list[FigureJob], list[FigureJob]]:
    """The jobs' PNGs and their PDFs as two lists of jobs, for two processes to draw at
    once (each builds the figure and lays it out; the bytes are those of one process
    writing both)."""
    first, second = [], []
    for job in jobs:
        formats = [f for f in job.formats if f != "pdf"]
        if formats:
            first.append(dataclasses.replace(job, formats=tuple(formats)))
        if "pdf" in job.formats:
            (second if formats else first).append(dataclasses.replace(job, formats=("pdf",)))
    return first, second


class FigureProcess:
    """The helper process (see the module docstring); use :meth:`start`."""

    def __init__(self, proc: subprocess.Popen, partner: FigureProcess | None = None):
        self._proc = proc
        self._partner = partner  # a second helper that draws the PDFs (start(split=True))
        self._jobs: list[FigureJob] = []
        self._sent = False  # the jobs were handed to the writer thread whole
        self._writer: threading.Thread | None = None

    @classmethod
    def start(cls, split: bool = False) -> FigureProcess | None:
        """The helper :func:`start_early` launched, if it still runs, else a new one; None
        where no interpreter can be started (then the figures are drawn in this
        process).

        ``split``: launch a second helper too, which draws the figures' PDFs while the
        first draws their PNGs (:func:`split_formats`). For figures handed over once every
        task is done, when this process only waits for them and a core would stay idle;
        figures handed over while the tasks run are drawn by one helper, which lays each
        out once for both files (the CPU the second layout takes would come from the
        tasks)."""
        helper = None
        if _EARLY:
            early = _EARLY.pop()
            if early._proc.poll() is None:
                helper = early
            else:
                early.close()
        helper = helper or cls.launch()
        if helper is not None and split:
            helper._partner = cls.launch()
        return helper

    @classmethod
    def launch(cls) -> FigureProcess | None:
        """Launch a helper now (None where no interpreter can be started)."""
        matplotlib_dir()
        root = str(Path(__file__).resolve().parents[2])  # the folder that holds scjax/
        if not sys.executable:
            return None
        try:
            proc = subprocess.Popen([sys.executable, "-c", _BOOT, root, str(os.getpid())],
                                    stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                    stderr=subprocess.DEVNULL, close_fds=True)
        except OSError:
            return None
        return cls(proc)

    @property
    def submitted(self) -> bool:
        """The figures were handed over (:meth:`submit`, once per helper)."""
        return self._proc.stdin is None

    def submit(self, jobs: list[FigureJob]) -> None:
        """Hand the helper its figures, once; :meth:`finish` collects them. A thread writes
        them and closes the helper's input, which starts the drawing (the helper may still
        be warming up, and the command goes on meanwhile)."""
        if self.submitted:
            raise RuntimeError("the figures' helper takes one batch")
        if self._partner is not None:
            jobs, pdfs = split_formats(list(jobs))
            self._partner.submit(pdfs)
        self._jobs = list(jobs)
        stdin, self._proc.stdin = self._proc.stdin, None  # communicate() only reads the reply
        try:
            data = pickle.dumps(self._jobs, protocol=pickle.HIGHEST_PROTOCOL) if jobs else b""
        except Exception:  # unpicklable: finish draws them here
            data = b""
        self._sent = bool(data)
        self._writer = threading.Thread(target=_send, args=(stdin, data), daemon=True)
        self._writer.start()

    def finish(self) -> list[str]:
        """Wait for the helper; draw here whatever it did not. The files' names."""
        reply = None
        if self._sent:
            try:
                out, _ = self._proc.communicate(timeout=TIMEOUT_S)
                reply = pickle.loads(out) if out else None
            except (subprocess.TimeoutExpired, OSError, ValueError, EOFError,
                    pickle.UnpicklingError):
                reply = None
        self._close_own()
        done = reply.get("files") if isinstance(reply, dict) and reply.get("ok") else None
        if done is None:
            done = [name for job in self._jobs for name in draw(job)]
        if self._partner is not None:
            done = [*done, *self._partner.finish()]
        return list(done)

    def close(self) -> None:
        """End the helper (and its partner) if it still runs (idempotent)."""
        self._close_own()
        if self._partner is not None:
            self._partner.close()

    def _close_own(self) -> None:
        if self._proc.poll() is None:
            self._proc.kill()
        self._proc.wait()
        if self._writer is not None:  # its write fails at once once the helper is gone
            self._writer.join()
        for stream in (self._proc.stdin, self._proc.stdout):
            if stream is not None and not stream.closed:
                stream.close()


_EARLY: list[FigureProcess] = []  # the helper start_early launched, not yet taken
_TEMPORARY: list[str] = []  # the matplotlib folder matplotlib_dir made in the temporary dir


def _usable(path: Path) -> bool:
    """matplotlib's own test of a config or cache folder: it can be made and written."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(path, os.W_OK) and path.is_dir()


def matplotlib_dir() -> None:
    """Give matplotlib (this process's and the helper's) a folder for its config and font
    cache where its default ones cannot be written (a read-only HOME): it would make one
    in the temporary directory each run and remove it at exit, but these processes leave
    with ``os._exit``, so one ``matplotlib-*`` folder was left per run. The folder is
    ``matplotlib`` in scjax's cache directory when that can be written (the font cache
    is then kept), else one made here in the temporary directory and removed by
    :func:`remove_temporary` (``python -m scjax.sweep`` calls it as it leaves, a signal
    included). ``MPLCONFIGDIR`` set by the user wins."""
    if os.environ.get("MPLCONFIGDIR") or _TEMPORARY:
        return
    home = Path(os.path.expanduser("~"))

    def xdg(var: str, default: str) -> Path:
        value = os.environ.get(var, "")
        return Path(value) if value and os.path.isabs(value) else home / default

    if _usable(xdg("XDG_CONFIG_HOME", ".config") / "matplotlib") and \
            _usable(xdg("XDG_CACHE_HOME", ".cache") / "matplotlib"):
        return  # matplotlib's defaults work
    from scjax._cache import cache_dir

    kept = cache_dir() / "matplotlib"
    if _usable(kept):
        os.environ["MPLCONFIGDIR"] = str(kept)
        return
    import tempfile

    try:
        made = tempfile.mkdtemp(prefix="scjax-matplotlib-")
    except OSError:
        return
    _TEMPORARY.append(made)
    os.environ["MPLCONFIGDIR"] = made


def remove_temporary() -> None:
    """Remove the folder :func:`matplotlib_dir` made in the temporary directory."""
    import shutil

    while _TEMPORARY:
        shutil.rmtree(_TEMPORARY.pop(), ignore_errors=True)


def start_early() -> None:
    """Launch the helper now, for the :meth:`FigureProcess.start` to come.

    ``python -m scjax.sweep`` calls it first thing: the helper's imports then run beside
    the command's own import of JAX, which keeps one core alone busy,
    instead of beside the sweep's tasks. A run that draws no figure ends it
    (:func:`discard_early`); so does the command's end, which ends the helper with it."""
    if not _EARLY:
        helper = FigureProcess.launch()
        if helper is not None:
            _EARLY.append(helper)


def discard_early() -> None:
    """End the helper :func:`start_early` launched, if it was not taken."""
    while _EARLY:
        _EARLY.pop().close()


def _send(stream, data: bytes) -> None:
    """Write ``data`` to the helper's input and close it (end of input)."""
    try:
        if data:
            stream.write(data)
    except OSError:  # the helper is gone: finish draws the figures here
        pass
    finally:
        try:
            stream.close()
        except OSError:
            pass


def _die_with_parent(parent_pid: int) -> None:
    """Linux: ask the kernel to kill this process when its parent ends; elsewhere the
    closed input ends it."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            import signal

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # the parent ended before the request took hold
        os._exit(0)


def _warm_up() -> None:
    """Import matplotlib and both backends the figures are written with (PNG, PDF), and
    load the default font, before the figures arrive. (A whole throwaway figure would warm
    the text caches too, but costs more CPU than it saves: docs/performance.md.)"""
    from matplotlib import font_manager
    from matplotlib.backends import backend_agg, backend_pdf  # noqa: F401

    font_manager.get_font(font_manager.findfont(font_manager.FontProperties()))


def serve(parent_pid: int) -> None:
    """The helper's main: warm up, read one batch of :class:`FigureJob`, draw them, reply
    ``{"ok": True, "files": [...]}`` (or ``{"ok": False, "error": ...}``) and exit."""
    _die_with_parent(parent_pid)
    try:  # idle cycles only: the parent's compiling and computing come first
        os.nice(NICENESS)
    except (AttributeError, OSError):
        pass
    try:
        _warm_up()
        import scjax.sweep.figures  # noqa: F401  (the modules the jobs name, imported early;
        import scjax.sweep.regimes  # noqa: F401   none imports JAX)
        import scjax.sweep.writers  # noqa: F401
    except Exception:  # drawing fails here as it would there: the parent draws them itself
        pass
    try:
        jobs = pickle.load(sys.stdin.buffer)
    except (EOFError, OSError, pickle.UnpicklingError):
        os._exit(0)  # the parent went away or sent nothing
    try:
        reply = {"ok": True, "files": [name for job in jobs for name in draw(job)]}
    except BaseException as exc:  # noqa: BLE001 (reported, and the parent draws again)
        reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
    try:
        sys.stdout.buffer.write(pickle.dumps(reply))
        sys.stdout.flush()
    finally:
        os._exit(0)
