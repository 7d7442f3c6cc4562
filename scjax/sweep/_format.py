"""The canonical text of a setting's value (:func:`format_value`), in a module of its own
so that the figures (drawn by a helper process, :mod:`scjax.sweep.figure_process`) import
without JAX: :mod:`scjax.sweep.keys`, which re-exports it, imports the stages' modules."""

from __future__ import annotations

__all__ = ["format_value"]


def format_value(value) -> str:
    """Canonical text of a value, the inverse of :meth:`~scjax.sweep.keys.Key.parse`
    (``3+4`` for scene mixes)."""
    if isinstance(value, tuple):
        return "+".join(str(v) for v in value)
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    return str(value)
