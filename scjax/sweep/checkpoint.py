"""Checkpoints: every finished task's result on disk, so a killed long sweep loses nothing.

Each result is saved as it arrives (on the client: workers need no shared file system) in
one file of a checkpoint directory, named by a hash of the resolved configuration (every
input the result depends on, the code's own fingerprint included) and of the task's key.
The file is written whole under a temporary name and moved into place with
``os.replace``, so a checkpoint is either complete or absent, whenever the process dies.
It is not flushed to the disk (``fsync``): a checkpoint is a result that can be computed
again, and what a machine's crash can leave (a file short of its data, or zeros in it) is
rejected on load by the file's sha256, and that task is recomputed. The fsyncs would
cost the command's process a measurable share of a short sweep, more on a slow disk
(docs/performance.md).

A run with ``resume`` loads the checkpoints of its own configuration (and says
``resumed K of N chunks`` on stderr); a file of another configuration can never
match, since its name differs, and a file that does not hold what its name says (a hash
collision, a disk error) is recomputed. A run without ``resume`` starts afresh and removes
what an earlier run left; a finished run removes its checkpoints (only files named as this
module names them are ever removed).

Format (``scjax-checkpoint/3``): a header line, the sha256 of the rest (checked before
the rest is parsed), then the body: the length of a JSON head (8 bytes, little-endian),
the head (the format, the configuration's digest, the key, a description of the result
and of each array: its dtype as NumPy's ``.npy`` header writes it, shape and offset), and
the arrays' bytes, each at a multiple of 64 bytes. Loading parses JSON and copies bytes:
it never runs code (no pickle). A result is a tree of ``dict`` (string keys), ``list``,
``tuple``, NumPy arrays and scalars, Python ``bool``/``int``/``float``/``str`` and
``None``; every value reads back bit for bit (floats are written with ``repr``, which
round-trips exactly). Version 2 was an ``.npz``: its zip members' CRC-32, computed on
every save, took about 0.9 s of the 96-setting grid's 2 s of saving (192 files, 141 MB),
the zip's headers of 61 arrays a file most of the rest (docs/performance.md).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import re
import sys
from collections.abc import Callable, Hashable, Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from scjax._files import code_fingerprint, write_atomic
from scjax.errors import InputError, OutputError
from scjax.sweep.executor import Executor, Progress, SerialExecutor

__all__ = [
    "Checkpoints",
    "checkpoint_dir",
    "config_digest",
    "run_tasks",
]

_FORMAT = "scjax-checkpoint/3"
#: A file's first line; then the sha256 (hex) of the body that follows, and a newline.
_HEADER = b"scjax-checkpoint/3\n"
_SUFFIX = ".ckpt"
_NAME_CHARS = 40  # hex digits of a checkpoint's name
_ALIGN = 64  # each array's bytes start at a multiple of this within the body
#: The files this module writes: checkpoints (and the ``.npz`` of version 2, which a
#: fresh run removes too) and the temporary files of unfinished saves.
_OURS = re.compile(rf"[0-9a-f]{{{_NAME_CHARS}}}\.(?:ckpt|npz)"
                   rf"|\.[0-9a-f]{{{_NAME_CHARS}}}\.[^/]*\.tmp")


def checkpoint_dir(out: Path) -> Path:
    """``.NAME.checkpoints/`` beside the output directory ``out`` (same file system)."""
    out = Path(out)
    return out.parent / f".{out.name}.checkpoints"


def config_digest(config: Any, *, code: bool = True) -> str:
    """sha256 of a configuration's canonical JSON (sorted keys), plus the code's fingerprint
    (``code=True``). Dataclasses count by their class name and fields, NumPy scalars as
    their Python values, other objects by ``str``."""
    text = _canonical(config)
    h = hashlib.sha256(text.encode())
    if code:
        h.update(b"\0" + code_fingerprint().encode())
    return h.hexdigest()


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True,
                      default=_json_default)


def _json_default(obj):
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        fields = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
        return {"__dataclass__": type(obj).__qualname__, **fields}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return {"__ndarray__": obj.tolist(), "dtype": str(obj.dtype)}
    if isinstance(obj, set | frozenset):
        return sorted(obj, key=_canonical)
    return str(obj)


class Checkpoints:
    """The checkpoint directory of one run.

    Args:
        directory: where the files live (:func:`checkpoint_dir` of ``--out``).
        config: everything a task's result depends on besides its key (JSON-like data;
            ``None`` where the keys say it all).
        resume: reuse the checkpoints of this configuration; without it the directory is
            emptied first (a fresh run must not mix with what a killed run left).
        report: where the ``resumed K of N chunks`` line goes (default: stderr).
    """

    def __init__(self, directory: Path, config: Any = None, *, resume: bool = False,
                 report: Callable[[str], None] | None = None):
        self.directory = Path(directory)
        self.out: Path | None = None  # the output directory they serve (for messages)
        self.digest = config_digest(config)
        self.resume = resume
        self.report = report or _stderr
        if not resume:
            self.clear()

    @classmethod
    def for_out(cls, out: Path, config: Any = None, *, resume: bool = False,
                report: Callable[[str], None] | None = None) -> Checkpoints:
        """The checkpoints of the output directory ``out`` (in :func:`checkpoint_dir`)."""
        directory = checkpoint_dir(out)
        if os.path.lexists(directory) and not directory.is_dir():
            raise InputError(f"--out={out}: {directory} exists and is not a directory (the "
                             "run keeps its checkpoints there); move it or choose another --out")
        ck = cls(directory, config, resume=resume, report=report)
        ck.out = Path(out)
        return ck

    def path(self, key: Hashable) -> Path:
        """The file of the task ``key`` under this configuration."""
        name = hashlib.sha256(f"{self.digest}\0{_canonical(key)}".encode()).hexdigest()[:_NAME_CHARS]
        return self.directory / f"{name}{_SUFFIX}"

    def load(self, key: Hashable) -> tuple[bool, Any]:
        """``(True, result)`` for a valid checkpoint of ``key``, else ``(False, None)``."""
        path = self.path(key)
        try:
            raw = path.read_bytes()
        except OSError:  # missing (the usual case) or unreadable: the task runs again
            return False, None
        try:
            head, data = _parsed(_verified(raw))
            if (head.get("format") != _FORMAT or head.get("config") != self.digest
                    or head.get("key") != _canonical(key)):
                return False, None
            result = _unflatten(head["tree"], data)
        except Exception:  # noqa: BLE001 (damaged or not ours, whatever json or numpy
            return False, None  # made of it: the task runs again)
        return True, result

    def save(self, key: Hashable, result: Any) -> None:
        """Write ``result`` atomically (temporary file, ``os.replace``; see the module
        docstring for why no ``fsync``).

        Raises:
            OutputError: the file could not be written (names it and the reason).
        """
        arrays: dict[str, np.ndarray] = {}
        tree = _flatten(result, arrays)
        head = {"format": _FORMAT, "config": self.digest, "key": _canonical(key), "tree": tree}
        body = _body(head, arrays)  # its parts, written as they are (no copy of the arrays)
        digest = hashlib.sha256()
        for part in body:
            digest.update(part)
        final = self.path(key)
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            write_atomic(final, [_HEADER + digest.hexdigest().encode() + b"\n", *body])
        except OSError as exc:  # disk full, permission: one line naming the file
            what = f"{self.out}'s checkpoint {final}" if self.out is not None else final
            raise OutputError(f"cannot write {what}: {exc.strerror or exc}") from None

    def clear(self) -> None:
        """Remove the checkpoint files (and the directory, once empty). Only files named as
        this module names them are removed: whatever else is there stays, with its folder."""
        try:
            names = os.listdir(self.directory)
        except OSError:
            return
        for name in names:
            if _OURS.fullmatch(name):
                with contextlib.suppress(OSError):
                    os.unlink(self.directory / name)
        with contextlib.suppress(OSError):
            os.rmdir(self.directory)


def run_tasks(fn: Callable[[Any], Any], keys: Iterable[Hashable], *,
              executor: Executor | None = None, checkpoints: Checkpoints | None = None,
              ordered: bool = False, progress: Progress | None = None,
              unit: str = "chunks", encode: Callable[[Any, Any], Any] | None = None,
              decode: Callable[[Any, Any], Any] | None = None
              ) -> Iterator[tuple[Hashable, Any]]:
    """``(key, fn(key))`` for every key: checkpointed results reused, the rest run on
    ``executor`` (serial by default) and checkpointed as they arrive.

    ``encode(key, result)``: the tree a checkpoint holds of a result (default: the result
    itself); ``decode(key, tree)`` the result again.

    With ``checkpoints.resume`` the line ``resumed K of N <unit>`` goes to its report.
    ``progress(key)`` is called once per task, reused ones included. Order: the keys' order
    when ``ordered``, else reused results first, then as the tasks finish.
    """
    keys = list(keys)
    executor = executor or SerialExecutor()
    found: dict[int, Any] = {}
    if checkpoints is not None and checkpoints.resume:
        for i, key in enumerate(keys):
            ok, result = checkpoints.load(key)
            if ok:
                found[i] = result if decode is None else decode(key, result)
        checkpoints.report(f"resumed {len(found)} of {len(keys)} {unit}")
    todo = [key for i, key in enumerate(keys) if i not in found]

    def computed() -> Iterator[tuple[Hashable, Any]]:
        for key, result in executor.map(fn, todo, ordered=ordered):
            if checkpoints is not None:
                checkpoints.save(key, result if encode is None else encode(key, result))
            if progress is not None:
                progress(key)
            yield key, result

    if not ordered:
        for i, result in found.items():
            if progress is not None:
                progress(keys[i])
            yield keys[i], result
        yield from computed()
        return
    fresh = computed()
    for i, key in enumerate(keys):
        if i in found:
            if progress is not None:
                progress(key)
            yield key, found[i]
        else:
            yield next(fresh)
    fresh.close()


# --- The file format ------------------------------------------------------------------


def _flatten(obj: Any, arrays: dict[str, np.ndarray]) -> Any:
    """JSON description of ``obj``; arrays (and NumPy scalars, as 0-d arrays) go to ``arrays``."""
    if isinstance(obj, np.ndarray | np.generic):  # first: np.float64 is a float too
        arr = np.asarray(obj)
        if arr.dtype.hasobject:
            raise TypeError(f"checkpoint: object arrays cannot be saved ({arr.dtype})")
        name = f"a{len(arrays)}"
        arrays[name] = arr
        return {"array" if isinstance(obj, np.ndarray) else "scalar": name}
    if obj is None or isinstance(obj, bool | str):
        return obj
    if isinstance(obj, int):
        return {"int": str(obj)}
    if isinstance(obj, float):
        return {"float": repr(obj)} if math.isfinite(obj) else {"float": str(obj)}
    if isinstance(obj, dict):
        if not all(isinstance(k, str) for k in obj):
            raise TypeError("checkpoint: dict keys must be strings")
        return {"dict": [[k, _flatten(v, arrays)] for k, v in obj.items()]}
    if isinstance(obj, list | tuple):
        return {"list" if isinstance(obj, list) else "tuple": [_flatten(v, arrays) for v in obj]}
    raise TypeError(f"checkpoint: cannot save a {type(obj).__name__}")


def _unflatten(tree: Any, data) -> Any:
    if tree is None or isinstance(tree, bool | str):
        return tree
    (kind, value), = tree.items()
    if kind == "int":
        return int(value)
    if kind == "float":
        return float(value)
    if kind == "array":
        return data[value]
    if kind == "scalar":
        return data[value][()]
    if kind == "dict":
        return {k: _unflatten(v, data) for k, v in value}
    if kind == "list":
        return [_unflatten(v, data) for v in value]
    if kind == "tuple":
        return tuple(_unflatten(v, data) for v in value)
    raise ValueError(f"checkpoint: unknown entry {kind!r}")


def _body(head: dict, arrays: dict[str, np.ndarray]) -> list:
    """A checkpoint's body, as the list of its consecutive parts (bytes, and each array's
    own bytes as a view): ``head`` (with each array's dtype, shape and offset added under
    ``"arrays"``) as JSON after its length, then the arrays' bytes (C order), each at a
    multiple of :data:`_ALIGN` past the end of the head."""
    specs, chunks, at = {}, [], 0
    for name, arr in arrays.items():
        data = arr if arr.flags.c_contiguous else arr.copy(order="C")  # (0-d stays 0-d)
        pad = -at % _ALIGN
        chunks += [bytes(pad), data.reshape(-1).view(np.uint8)]
        specs[name] = [np.lib.format.dtype_to_descr(data.dtype), list(data.shape), at + pad]
        at += pad + data.nbytes
    text = json.dumps({**head, "arrays": specs}).encode()
    return [len(text).to_bytes(8, "little"), text, *chunks]


def _parsed(body: bytes) -> tuple[dict, dict[str, np.ndarray]]:
    """``(head, arrays)`` of a body :func:`_body` wrote (each array a copy of its bytes:
    aligned and writable); ValueError (or another of json's and numpy's) when it is not."""
    n = int.from_bytes(body[:8], "little")
    head = json.loads(body[8:8 + n].decode())
    start, arrays = 8 + n, {}
    for name, (descr, shape, offset) in head["arrays"].items():
        dtype = np.lib.format.descr_to_dtype(descr)
        if dtype.hasobject:
            raise ValueError("object arrays are never saved")
        count = math.prod(shape)
        if offset < 0 or start + offset + count * dtype.itemsize > len(body):
            raise ValueError("an array beyond the end of the file")
        arrays[name] = np.frombuffer(body, dtype, count, start + offset).reshape(shape).copy()
    return head, arrays


def _verified(raw: bytes) -> bytes:
    """The body of a checkpoint file's bytes ``raw``, after its header line and its
    sha256; ValueError when they do not match (a disk's error, a crash's zeros)."""
    if not raw.startswith(_HEADER):
        raise ValueError("not a checkpoint of this format")
    digest, sep, body = raw[len(_HEADER):].partition(b"\n")
    if not sep or digest != hashlib.sha256(body).hexdigest().encode():
        raise ValueError("digest mismatch")
    return body


def _stderr(line: str) -> None:
    print(f"scjax.sweep: {line}", file=sys.stderr)
