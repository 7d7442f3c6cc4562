"""Host-side argument checks used at the public API boundary (never inside jit).

Each check takes the argument's name so the raised :class:`~scjax.errors.InputError`
names it together with the offending value.
"""

from __future__ import annotations

import numbers

import numpy as np

from scjax.errors import InputError


def _describe(value) -> str:
    arr = np.asarray(value)
    if arr.ndim == 0:
        return repr(arr.item())
    return f"array of shape {arr.shape}"


def _is_tracer(value) -> bool:
    # Under jit/vmap the values are abstract; checks are the caller's job at the boundary.
    return type(value).__module__.startswith("jax") and "Tracer" in type(value).__name__


def as_float_array(name: str, value) -> np.ndarray | None:
    """Concrete float view of ``value`` for checking, or None when it is a tracer."""
    if _is_tracer(value):
        return None
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be numeric, got {value!r}") from exc


def _first_bad(arr: np.ndarray, bad: np.ndarray):
    return arr[bad].flat[0] if arr.ndim else arr.item()


def check_finite(name: str, value) -> None:
    arr = as_float_array(name, value)
    if arr is None:
        return
    bad = ~np.isfinite(arr)
    if bad.any():
        raise InputError(
            f"{name} must be finite, got {_first_bad(arr, bad)!r} in {_describe(value)}"
        )


def check_positive(name: str, value) -> None:
    """Finite and > 0 everywhere."""
    check_finite(name, value)
    arr = as_float_array(name, value)
    if arr is None:
        return
    bad = arr <= 0
    if bad.any():
        raise InputError(f"{name} must be > 0, got {_first_bad(arr, bad)!r} in {_describe(value)}")


def check_nonnegative(name: str, value) -> None:
    """Finite and >= 0 everywhere."""
    check_finite(name, value)
    arr = as_float_array(name, value)
    if arr is None:
        return
    bad = arr < 0
    if bad.any():
        raise InputError(f"{name} must be >= 0, got {_first_bad(arr, bad)!r} in {_describe(value)}")


def check_unit_interval(name: str, value) -> None:
    """Finite and in [0, 1] everywhere."""
    check_finite(name, value)
    arr = as_float_array(name, value)
    if arr is None:
        return
    bad = (arr < 0) | (arr > 1)
    if bad.any():
        raise InputError(
            f"{name} must be in [0, 1], got {_first_bad(arr, bad)!r} in {_describe(value)}"
        )


def check_int_range(name: str, value, low: int, high: int) -> int:
    """A Python/NumPy integer in [low, high]; returns it as ``int``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise InputError(f"{name} must be an integer in [{low}, {high}], got {value!r}")
    if not low <= int(value) <= high:
        raise InputError(f"{name} must be in [{low}, {high}], got {value!r}")
    return int(value)


def check_less(name_a: str, a: float, name_b: str, b: float) -> None:
    """Scalar ``a < b``."""
    if not float(a) < float(b):
        raise InputError(f"{name_a} must be < {name_b}, got {name_a}={a!r}, {name_b}={b!r}")


def check_shape(name: str, value, ndim: int, *, trailing: tuple[int, ...] = ()) -> None:
    shape = np.shape(value)
    if len(shape) != ndim or (trailing and tuple(shape[-len(trailing) :]) != trailing):
        want = f"{ndim}-d" + (f" ending in {trailing}" if trailing else "")
        raise InputError(f"{name} must be {want}, got shape {shape}")
