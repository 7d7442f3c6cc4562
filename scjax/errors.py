"""The package's own exception types.

``InputError`` subclasses ``ValueError`` so callers that catch ``ValueError`` keep
working; ``SolverError`` and ``TableError`` say which geometry / file / field failed;
``OutputError`` (an ``OSError``) which output file could not be written and why.
"""

from __future__ import annotations

__all__ = ["InfeasibleError", "InputError", "ScjaxError", "SolverError", "TableError"]


class ScjaxError(Exception):
    """Base class of every error scjax raises on purpose."""


class InputError(ScjaxError, ValueError):
    """An argument is out of its domain. The message names the argument and its value."""


class SolverError(ScjaxError, RuntimeError):
    """A convex program or batched solver failed (message names geometry index and status)."""

    def __init__(
        self, message: str, *, geometry_index: int | None = None, status: str | None = None
    ):
        super().__init__(message)
        self.geometry_index = geometry_index
        self.status = status


class InfeasibleError(SolverError):
    """The requested target (for example an alpha target) cannot be met."""


class TableError(ScjaxError, ValueError):
    """An AP lookup table is missing, corrupt, or queried outside its range."""


class OutputError(ScjaxError, OSError):
    """An output file could not be written (disk full, permission denied, name too long).

    The message names the file and the operating system's reason; nothing was half written.
    """
