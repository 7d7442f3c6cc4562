"""The sweep's files on disk: where built-in sweeps live, reading a sweep file, and which
output directories the tool may write into.

Built-in sweeps are the TOML files of the repository's top-level ``sweeps/``. A build
ships them as package data (``scjax/sweeps/``, see ``pyproject.toml``), so an installed
package finds them wherever it runs; a source checkout reads ``sweeps/`` itself.

An output directory is the tool's own when it holds the marker file :data:`MARKER`, which
lists the files the tool wrote there. Only those files are ever replaced or removed; a
non-empty directory without the marker belongs to the user and is refused unless
``--force``, and even then no file already in it is replaced or deleted.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import sys
import tempfile
import threading
import time
import tomllib
from pathlib import Path

from scjax.errors import InputError

__all__ = [
    "MARKER",
    "STAGE_SUFFIX_LEN",
    "abandon_stages",
    "check_out_dir",
    "check_owner",
    "default_out",
    "find_sweep",
    "known_sweeps",
    "marked_files",
    "marker_text",
    "new_stage",
    "remove_stale_stages",
    "short",
    "sweeps_dir",
]

#: Marker file of an output directory the tool wrote: JSON ``{"written_by", "files"}``.
MARKER = ".scjax-output"
#: Length the staging folder adds to ``--out``'s last name (``.`` + ``.partial-XXXXXXXX``).
STAGE_SUFFIX_LEN = len(".") + len(".partial-") + 8
#: A sweep file larger than this is not a sweep file (the shipped ones are < 1 kB).
MAX_SWEEP_BYTES = 1 << 20
_MESSAGE_CHARS = 120  # a deep temporary path fits, a 300-character name is cut


def short(text: str, limit: int = _MESSAGE_CHARS) -> str:
    """``text`` cut to ``limit`` characters for a message (``...`` and its length)."""
    text = str(text)
    if len(text) <= limit:
        return text
    return f"{text[: limit - 20]}...({len(text)} characters)"


def _os_reason(exc: OSError) -> str:
    return exc.strerror or exc.__class__.__name__


# --- Built-in sweeps ------------------------------------------------------------------


def sweeps_dir() -> Path:
    """The built-in sweeps: package data of an installed package, else the source tree's."""
    package = Path(__file__).resolve().parents[1]
    installed = package / "sweeps"
    if installed.is_dir():
        return installed
    return package.parent / "sweeps"  # a source checkout (editable install or PYTHONPATH)


def known_sweeps() -> list[str]:
    d = sweeps_dir()
    return sorted(p.stem for p in d.glob("*.toml")) if d.is_dir() else []


def _is_file(path: Path, what: str) -> bool:
    try:
        return path.is_file()
    except OSError as exc:  # e.g. a name longer than the file system allows
        raise InputError(f"{what}={short(path)}: {_os_reason(exc)}") from None


def find_sweep(name_or_path: str) -> Path:
    """A sweep by name (``sweeps/NAME.toml``) or by path."""
    text = name_or_path.strip()
    if not text:
        raise InputError("--sweep=: empty value")
    p = Path(text)
    if _is_file(p, "--sweep"):
        return p
    if os.sep not in text and "\0" not in text and len(text) < 200:
        cand = sweeps_dir() / f"{text}.toml"
        if cand.is_file():
            return cand
    known = ", ".join(known_sweeps()) or "none"
    raise InputError(f"--sweep={short(text)}: no such sweep (known: {known}) and no such file")


def _load_toml(path: Path) -> dict:
    where = f"--sweep={short(path)}"
    try:
        with open(path, "rb") as fh:
            data = fh.read(MAX_SWEEP_BYTES + 1)
    except OSError as exc:
        raise InputError(f"{where}: cannot read ({_os_reason(exc)})") from None
    if len(data) > MAX_SWEEP_BYTES:
        raise InputError(f"{where}: larger than {MAX_SWEEP_BYTES} bytes, not a sweep file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise InputError(f"{where}: not UTF-8 text (byte 0x{data[exc.start]:02x} on line "
                         f"{line}, offset {exc.start}); a sweep file is TOML") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{where}: not valid TOML ({exc})") from None


def _display_path(path: Path) -> str:
    """``sweeps/NAME.toml`` for a built-in sweep (machine-independent), else the path given."""
    try:
        return str(path.resolve().relative_to(sweeps_dir().resolve().parent))
    except ValueError:
        return str(path)


# --- Output directories ---------------------------------------------------------------


def default_out(name: str, overrides) -> Path:
    """``outputs/NAME`` or, with overrides, ``outputs/NAME-<hash of the overrides>``."""
    if not overrides:
        return Path("outputs") / name
    digest = hashlib.sha256(json.dumps(list(overrides)).encode()).hexdigest()[:8]
    return Path("outputs") / f"{name}-{digest}"


def _check_names(out: Path) -> None:
    where = f"--out={short(out)}"
    if "\0" in str(out):
        raise InputError(f"{where}: contains a NUL character")
    whole = os.path.abspath(out)
    try:  # the Parquet writer (pyarrow) takes UTF-8 paths only
        whole.encode("utf-8")
    except UnicodeEncodeError:  # bytes this locale could not decode (LC_ALL=C, say)
        shown = whole.encode("utf-8", "surrogateescape").decode("ascii", "backslashreplace")
        raise InputError(f"--out={short(shown)}: a name this locale's encoding "
                         f"({sys.getfilesystemencoding()}) cannot read; use a UTF-8 locale "
                         "(LC_ALL=C.UTF-8) or an ASCII name") from None
    try:
        name_max = os.pathconf(_existing_anchor(out), "PC_NAME_MAX")
    except (OSError, ValueError):
        name_max = 255
    for part in out.parts:
        if len(os.fsencode(part)) > name_max:
            raise InputError(f"{where}: a name of {len(part)} characters, longer than the file "
                             f"system allows ({name_max})")
    last = Path(os.path.abspath(out)).name
    if len(os.fsencode(last)) + STAGE_SUFFIX_LEN > name_max:
        raise InputError(f"{where}: the last name has {len(last)} characters; at most "
                         f"{name_max - STAGE_SUFFIX_LEN} (the file system's {name_max} less "
                         f"the staging folder's {STAGE_SUFFIX_LEN})")


def _existing_anchor(out: Path) -> Path:
    anchor = out
    while True:
        try:
            if anchor.exists():
                return anchor
        except OSError:
            pass
        if anchor.parent == anchor:
            return anchor
        anchor = anchor.parent


def _probe(directory: Path, out: Path) -> None:
    try:
        probe = tempfile.mkdtemp(prefix=".scjax-probe-", dir=directory)
        os.rmdir(probe)
    except OSError as exc:
        raise InputError(f"--out={short(out)}: cannot write in {short(directory)} "
                         f"({_os_reason(exc)})") from None


def check_out_dir(out: Path) -> None:
    """Fail now (before any work) when ``out`` could not be written; leaves nothing behind.

    The staging folder is made beside ``out`` and the files are then moved into it, so
    both ``out``'s parent and an existing ``out`` must be writable.
    """
    out = Path(out)
    _check_names(out)
    where = f"--out={short(out)}"
    try:
        exists, is_dir = out.exists(), out.is_dir()
    except OSError as exc:
        raise InputError(f"{where}: {_os_reason(exc)}") from None
    if exists and not is_dir:
        raise InputError(f"{where}: exists and is not a directory")
    anchor = _existing_anchor(out)
    if not anchor.is_dir():
        raise InputError(f"{where}: {short(anchor)} is not a directory")
    _probe(anchor, out)
    if exists:
        _probe(out.resolve().parent, out)


def marked_files(out: Path) -> set[str] | None:
    """The files the tool wrote in ``out`` (from its marker), or None when it has none."""
    try:
        raw = (Path(out) / MARKER).read_text(encoding="utf-8")
        data = json.loads(raw)
        files = data["files"]
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError):
        raise InputError(f"--out={short(out)}: its {MARKER} is unreadable or corrupt; "
                         "remove it to let the tool write there") from None
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        raise InputError(f"--out={short(out)}: its {MARKER} is corrupt; remove it to let "
                         "the tool write there")
    return {f for f in files if f and os.sep not in f and f not in (".", "..")}


def marker_text(files) -> str:
    """The marker's content (no timestamps: a rerun writes identical bytes)."""
    return json.dumps({"written_by": "scjax.sweep", "files": sorted(files)}, indent=2) + "\n"


def check_owner(out: Path, names, *, force: bool) -> None:
    """Refuse to write ``names`` into ``out`` where that could touch a file the tool did not
    write: ``out`` must be missing, empty, or marked; with ``force`` an unmarked directory is
    accepted as long as none of ``names`` is already in it.
    """
    out = Path(out)
    where = f"--out={short(out)}"
    try:
        entries = set(os.listdir(out))
    except FileNotFoundError:
        return
    except NotADirectoryError:
        raise InputError(f"{where}: exists and is not a directory") from None
    except OSError as exc:
        raise InputError(f"{where}: cannot list it ({_os_reason(exc)})") from None
    if not entries:
        return
    ours = marked_files(out)
    if ours is None and not force:
        raise InputError(f"{where}: not empty and not an output directory of this tool (no "
                         f"{MARKER}); choose another --out, or --force to write beside its "
                         "files (none of them is replaced)")
    theirs = sorted((set(names) - {MARKER}) & (entries - (ours or set())))
    if theirs:
        raise InputError(f"{where}: holds {theirs[0]}, a file this tool did not write; it is "
                         "never replaced (move it, or choose another --out)")


# --- Staging folders --------------------------------------------------------------------
# A run writes into ``.NAME.partial-XXXXXXXX/`` beside ``--out`` and moves the files into
# place at the end (:mod:`scjax.sweep.outputs`). The folder holds an flock()ed lock file
# while its run lives, so a later run can tell a folder that a killed run (SIGKILL, power
# loss) left from one a concurrent live run is still filling.

#: Lock file inside a staging folder (never moved into ``--out``).
LOCK_FILE = ".scjax-lock"
#: Held while a staging folder is made or committed, and by the signal path.
STAGE_LOCK = threading.Lock()
#: This process's staging folders, the parents it made for them, and the committed --out.
_live: dict[Path, int] = {}
_made_dirs: list[Path] = []
_committed: list[Path] = []
_STAGE_CHARS = "abcdefghijklmnopqrstuvwxyz0123456789_"  # tempfile's alphabet
#: A staging folder without a lock file (made by an older version) is stale after this long.
_UNLOCKED_STALE_S = 600.0

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: only the age rule applies
    fcntl = None


def stage_prefix(out: Path) -> str:
    return f".{out.name}.partial-"


def _stage_pattern(out: Path) -> re.Pattern:
    return re.compile(re.escape(stage_prefix(out)) + f"[{re.escape(_STAGE_CHARS)}]{{8}}")


def new_stage(out: Path) -> Path:
    """Make and lock a staging folder beside ``out`` (``out`` absolute); registered so that
    :func:`abandon_stages` removes it."""
    missing = []
    p = out.parent
    while not p.exists() and p.parent != p:
        missing.append(p)
        p = p.parent
    with STAGE_LOCK:
        out.parent.mkdir(parents=True, exist_ok=True)
        _made_dirs.extend(missing)  # deepest first: removed in this order when the run fails
        stage = Path(tempfile.mkdtemp(prefix=stage_prefix(out), dir=out.parent))
        fd = os.open(stage / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o600)
        _live[stage] = fd
        if fcntl is not None:
            fcntl.flock(fd, fcntl.LOCK_EX)
    return stage


def release_stage(stage: Path, *, committed: Path | None = None) -> None:
    """Forget ``stage`` (and remove what is left of it); ``committed`` is the --out it filled."""
    with STAGE_LOCK:
        _drop(stage)
        if committed is not None:
            _committed.append(committed)
            _made_dirs.clear()
        elif not _live:
            _remove_made_dirs()


def unlock_file(stage: Path) -> None:
    """Take the lock file out of ``stage`` before its files move (the lock stays held)."""
    try:
        os.unlink(stage / LOCK_FILE)
    except FileNotFoundError:
        pass


def _drop(stage: Path) -> None:
    fd = _live.pop(stage, None)
    if stage.exists():
        dead = stage.with_name(stage.name + ".removing")
        try:  # rename first: a writer still busy in it can add nothing under the old name
            os.replace(stage, dead)
        except OSError:
            dead = stage
        shutil.rmtree(dead, ignore_errors=True)
    if fd is not None:
        os.close(fd)


def _remove_made_dirs() -> None:
    for d in _made_dirs:
        try:
            os.rmdir(d)
        except OSError:
            break
    _made_dirs.clear()


def abandon_stages(timeout_s: float = 30.0) -> Path | None:
    """The signal path: remove every staging folder of this process (and the parents made
    for them); returns the --out already committed, if one was.

    Waits for a commit under way to finish, so ``--out`` is never left half replaced, and
    keeps :data:`STAGE_LOCK` held: the process is ending, and the main thread, which may
    still be running, must not commit or report anything more.
    """
    STAGE_LOCK.acquire(timeout=timeout_s)
    for stage in list(_live):
        _drop(stage)
    _remove_made_dirs()
    return _committed[-1] if _committed else None


def _is_stale(stage: Path) -> bool:
    lock = stage / LOCK_FILE
    try:
        fd = os.open(lock, os.O_RDWR)
    except FileNotFoundError:
        try:
            return time.time() - stage.stat().st_mtime > _UNLOCKED_STALE_S
        except OSError:
            return False
    except OSError:
        return False
    try:
        if fcntl is None:
            return False
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return False  # a live run holds it
        return True
    finally:
        os.close(fd)


def remove_stale_stages(out: Path, known_names) -> list[Path]:
    """Remove the staging folders that killed runs left beside ``out`` (absolute); a folder
    a live run still holds, or one holding a file the tool never writes, is kept."""
    pattern = _stage_pattern(out)
    allowed = set(known_names) | {LOCK_FILE, MARKER}
    removed = []
    try:
        entries = os.listdir(out.parent)
    except OSError:
        return removed
    for name in entries:
        if not pattern.fullmatch(name) and not (
            name.endswith(".removing") and pattern.fullmatch(name[: -len(".removing")])
        ):
            continue
        stage = out.parent / name
        if stage.is_symlink() or not stage.is_dir() or stage in _live:
            continue
        try:
            inside = set(os.listdir(stage))
        except OSError:
            continue
        if not inside <= allowed or not (name.endswith(".removing") or _is_stale(stage)):
            continue
        shutil.rmtree(stage, ignore_errors=True)
        removed.append(stage)
    return removed
