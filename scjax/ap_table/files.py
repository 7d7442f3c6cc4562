"""AP table files: where a named table lives, reading a table directory with its checksum
verified, and writing one.

A table is a directory holding ``table.csv`` (one row per measured cell) and
``provenance.json`` (what produced it; ``sha256`` is the checksum of ``table.csv``,
checked on every read). Named tables ship with the package as
``scjax/data/ap_table_<name>/`` (``"default"``; ``"pose_noise"``, built with OpenCOOD's
standard localisation noise).
"""

from __future__ import annotations

import hashlib
import json
import os
from importlib import resources
from pathlib import Path

import pandas as pd

from scjax.errors import InputError, TableError

__all__ = ["NAMED_TABLES", "PROVENANCE_FILE", "REQUIRED_PROVENANCE", "TABLE_FILE",
           "default_path", "named_path", "read", "read_csv", "sha256_of", "write"]

TABLE_FILE = "table.csv"
PROVENANCE_FILE = "provenance.json"
REQUIRED_PROVENANCE = ("sha256", "join_mae", "seed", "model_sha256", "n_scenes",
                       "code_version", "date", "join_rule")
NAMED_TABLES = ("default", "pose_noise", "pose_noise_strong")
_SHOWN = 80  # characters of a user-given name shown in a message


def named_path(name: str) -> Path:
    """Directory of the table shipped as ``name`` (one of :data:`NAMED_TABLES`); it may not
    be installed."""
    return Path(str(resources.files("scjax") / "data" / f"ap_table_{name}"))


def default_path() -> Path:
    """Directory of the table shipped with the package."""
    return named_path("default")


def sha256_of(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _short(x) -> str:
    s = str(x)
    return s if len(s) <= _SHOWN else s[:_SHOWN] + "..."


def table_dir(name_or_path: str | Path) -> Path:
    """The directory a table name or path names: a named table, a table directory, or a
    ``table.csv`` (its directory).

    Raises:
        TableError: neither (one line; a named table not installed says so).
    """
    if not isinstance(name_or_path, str | os.PathLike):
        raise InputError(f"AP table: name_or_path must be a table name ({', '.join(NAMED_TABLES)}) "
                         f"or a path, got {_short(repr(name_or_path))} "
                         f"({type(name_or_path).__name__})")
    s = os.fspath(name_or_path)
    if isinstance(s, bytes):
        raise InputError(f"AP table: name_or_path must be a str path, got bytes {_short(s)!r}")
    if s in NAMED_TABLES:
        root = named_path(s)
        if not root.is_dir():
            raise TableError(f"AP table {s!r} is not installed ({root} does not exist)")
        return root
    p = Path(name_or_path)
    try:
        if p.suffix == ".csv":
            return p.parent
        if p.is_dir():
            return p
    except OSError as exc:  # e.g. a name too long for the file system
        raise TableError(f"AP table {_short(s)!r}: {exc.strerror or exc}") from None
    raise TableError(f"unknown AP table {_short(s)!r}: not one of {', '.join(NAMED_TABLES)}, "
                     "a table directory or a table.csv")


def read(name_or_path: str | Path = "default") -> tuple[pd.DataFrame, dict, Path]:
    """``(frame, provenance, path of table.csv)`` of a table, its checksum verified.

    Raises:
        TableError: unknown name / missing file, unreadable or invalid provenance, missing
            provenance fields, checksum mismatch (the message names the file and field).
    """
    root = table_dir(name_or_path)
    table_path, prov_path = root / TABLE_FILE, root / PROVENANCE_FILE
    for f in (table_path, prov_path):
        if not f.is_file():
            raise TableError(f"AP table file {f} does not exist")
    try:
        prov = json.loads(prov_path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise TableError(f"{prov_path}: not valid JSON ({exc})") from None
    except RecursionError:  # Python's parser recurses once per nesting level
        raise TableError(f"{prov_path}: not a provenance file (JSON nested too deeply to "
                         "read)") from None
    if not isinstance(prov, dict):
        raise TableError(f"{prov_path}: not a JSON object")
    missing = [k for k in REQUIRED_PROVENANCE if k not in prov]
    if missing:
        raise TableError(f"{prov_path}: missing provenance fields {missing}")
    _check_names(prov, prov_path)
    digest = sha256_of(table_path)
    if digest != prov["sha256"]:
        raise TableError(f"{table_path}: checksum mismatch (sha256 {digest}, provenance "
                         f"says {_short(prov['sha256'])})")
    return read_csv(table_path, "table"), prov, table_path


def read_csv(path: Path, what: str) -> pd.DataFrame:
    """``path`` as a frame, or one-line :class:`TableError` naming it as a CSV ``what``
    (``table``, ``manifest``) when it is not readable text CSV."""
    try:
        return pd.read_csv(path)
    except (UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise TableError(f"{path}: not a readable CSV {what} "
                         f"({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})"
                         ) from None


def _check_names(prov: dict, prov_path: Path) -> None:
    """The provenance fields that name things the library looks up are names: a list or
    a number there raised a bare TypeError deep in the lookup."""
    for key in ("join_rule", "sha256", "ap_convention"):  # (a table of no convention
        if key in prov and not isinstance(prov[key], str):  # omits ap_convention)
            raise TableError(f"{prov_path}: provenance field {key} must be a string, got "
                             f"{_short(json.dumps(prov[key]))}")
    listed = prov.get("ap_conventions")
    if "ap_conventions" in prov and not (
            isinstance(listed, list) and all(isinstance(c, str) for c in listed)):
        raise TableError(f"{prov_path}: provenance field ap_conventions must be a list of "
                         f"names, got {_short(json.dumps(listed))}")


def write(frame: pd.DataFrame, provenance: dict, out_dir: str | Path) -> Path:
    """Write ``table.csv`` (6 significant digits) and ``provenance.json`` (with the table's
    sha256) to ``out_dir``; returns the path of ``table.csv``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table_path = out / TABLE_FILE
    frame.to_csv(table_path, index=False, float_format="%.6g")
    prov = dict(provenance, sha256=sha256_of(table_path))
    (out / PROVENANCE_FILE).write_text(json.dumps(prov, indent=2, sort_keys=True) + "\n")
    return table_path
