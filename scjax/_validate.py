"""Host-side argument checks used at the public API boundary (never inside jit).

Each check takes the argument's name so the raised :class:`~scjax.errors.InputError`
names it together with the offending value, printed as a plain number (``nan``, ``8.0``,
``1e+300``), in one line.

What a numeric argument may be: a real number or an array of real numbers (integers are
read as floats). Strings, booleans, ``None``, complex numbers and objects are refused, and
so are magnitudes the float type JAX computes in cannot hold: float32 unless the caller
enabled x64, so ``1e300`` would silently become ``inf`` (and a positive ``1e-300`` become
0). Under ``jit``/``vmap`` the values are abstract and the checks return without looking:
checking is the boundary's job, done once.
"""

from __future__ import annotations

import numbers

import jax
import numpy as np

from scjax.errors import InputError

__all__ = [
    "as_float_array",
    "check_finite",
    "check_finite_output",
    "check_int_range",
    "check_key",
    "check_less",
    "check_nonnegative",
    "check_positive",
    "check_shape",
    "check_unit_interval",
    "float_array",
    "plain",
]

_TEXT_CHARS = 60


def plain(value) -> str:
    """A value as a user reads it: ``nan``, ``inf``, ``8.0``, ``3``, ``(1+2j)`` (never
    ``np.float64(nan)``); long texts are cut."""
    if isinstance(value, bool | np.bool_):
        return str(bool(value)).lower()
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return repr(float(value))
    if isinstance(value, numbers.Complex):
        return repr(complex(value))
    if hasattr(value, "dtype") and hasattr(value, "shape"):
        return f"an array of dtype {value.dtype} and shape {tuple(value.shape)}"
    text = " ".join(repr(value).split())  # one line
    if len(text) > _TEXT_CHARS:
        text = f"{text[: _TEXT_CHARS - 20]}...({len(text)} characters)"
    return text


def _is_tracer(value) -> bool:
    # Under jit/vmap the values are abstract; checks are the caller's job at the boundary.
    return isinstance(value, jax.core.Tracer)


def _refuse_kind(name: str, value, arr: np.ndarray | None) -> None:
    what = "a number or an array of numbers"
    if value is None:
        raise InputError(f"{name} must be {what}, got None")
    if isinstance(value, str | bytes):
        raise InputError(f"{name} must be {what}, got the string {plain(value)}")
    if isinstance(value, bool | np.bool_):
        raise InputError(f"{name} must be {what}, got the boolean {plain(value)}")
    if arr is None:
        raise InputError(f"{name} must be {what}, got {plain(value)}")
    kind = arr.dtype.kind
    if kind == "c":
        shape = "a complex number" if arr.ndim == 0 else f"a complex array of shape {arr.shape}"
        raise InputError(f"{name} must be real, got {shape}")
    if kind == "b":
        raise InputError(f"{name} must be {what}, got a boolean array of shape {arr.shape}")
    if kind in "USV":
        raise InputError(f"{name} must be {what}, got an array of strings of shape {arr.shape}")
    if kind in "mM":
        raise InputError(f"{name} must be {what}, got dates or durations ({arr.dtype})")


def _real_array(name: str, value) -> np.ndarray:
    """``value`` as a NumPy array of a real dtype (integer or float), or InputError."""
    if value is None or isinstance(value, str | bytes | bool | np.bool_):
        _refuse_kind(name, value, None)
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):  # ragged nests, PRNG keys, ...
        _refuse_kind(name, value, None)
    if arr.dtype.kind == "O":
        items = arr.ravel().tolist()
        for item in items:
            if item is None or isinstance(item, str | bytes | bool | np.bool_):
                _refuse_kind(name, item, None)
            if isinstance(item, numbers.Complex) and not isinstance(item, numbers.Real):
                raise InputError(f"{name} must be real, got the complex number {plain(item)}")
        try:
            arr = arr.astype(float)
        except (TypeError, ValueError):
            _refuse_kind(name, value, None)
    _refuse_kind(name, value, arr)
    return arr


def as_float_array(name: str, value) -> np.ndarray | None:
    """Concrete float64 host copy of ``value`` for checking, or None when it is a tracer.

    Raises:
        InputError: ``value`` is not real-valued numeric data (see the module docstring).
    """
    if _is_tracer(value):
        return None
    return _real_array(name, value).astype(float)


def float_array(name: str, value):
    """``value`` ready for a kernel: integers become JAX's float type, floats keep theirs;
    a tracer is returned unchanged. For the boundary of kernels that need float input
    (random draws, ``jnp.mod``)."""
    if _is_tracer(value):
        return value
    try:
        if np.dtype(value.dtype).kind == "f":
            return value  # a float array (host or device) goes on as it is: no copy
    except (AttributeError, TypeError):
        pass
    arr = _real_array(name, value)
    if arr.dtype.kind == "f":
        return arr
    return arr.astype(jax.dtypes.canonicalize_dtype(np.float64))


def _limits() -> tuple[float, float]:
    """Largest finite and smallest normal positive value of the float type JAX uses."""
    info = np.finfo(jax.dtypes.canonicalize_dtype(np.float64))
    return float(info.max), float(info.tiny)


def _where(arr: np.ndarray, bad: np.ndarray) -> str:
    """``got X`` for a scalar, ``got X at index I of an array of shape S`` for an array."""
    if arr.ndim == 0:
        return f"got {plain(arr.item())}"
    idx = tuple(int(i) for i in np.argwhere(bad)[0])
    idx_text = str(idx[0]) if len(idx) == 1 else str(idx)
    return f"got {plain(arr[idx])} at index {idx_text} of an array of shape {arr.shape}"


def check_finite(name: str, value) -> None:
    """Real, finite, and within the magnitude of JAX's float type everywhere."""
    arr = as_float_array(name, value)
    if arr is None:
        return
    bad = ~np.isfinite(arr)
    if bad.any():
        raise InputError(f"{name} must be finite, {_where(arr, bad)}")
    fmax, _ = _limits()
    bad = np.abs(arr) > fmax
    if bad.any():
        raise InputError(f"{name} must be at most {fmax:.4g} in magnitude (the largest "
                         f"{_dtype_name()}; larger values would be inf), {_where(arr, bad)}")


def _dtype_name() -> str:
    return np.dtype(jax.dtypes.canonicalize_dtype(np.float64)).name


def check_positive(name: str, value) -> None:
    """Finite and > 0 everywhere (and not so small that JAX's float type makes it 0)."""
    check_finite(name, value)
    arr = as_float_array(name, value)
    if arr is None:
        return
    bad = arr <= 0
    if bad.any():
        raise InputError(f"{name} must be > 0, {_where(arr, bad)}")
    _, tiny = _limits()
    bad = arr < tiny
    if bad.any():
        raise InputError(f"{name} must be >= {tiny:.4g} (the smallest normal "
                         f"{_dtype_name()}; smaller values compute as 0), {_where(arr, bad)}")


def check_nonnegative(name: str, value) -> None:
    """Finite and >= 0 everywhere."""
    check_finite(name, value)
    arr = as_float_array(name, value)
    if arr is None:
        return
    bad = arr < 0
    if bad.any():
        raise InputError(f"{name} must be >= 0, {_where(arr, bad)}")


def check_unit_interval(name: str, value) -> None:
    """Finite and in [0, 1] everywhere."""
    check_finite(name, value)
    arr = as_float_array(name, value)
    if arr is None:
        return
    bad = (arr < 0) | (arr > 1)
    if bad.any():
        raise InputError(f"{name} must be in [0, 1], {_where(arr, bad)}")


def check_int_range(name: str, value, low: int, high: int) -> int:
    """A Python/NumPy integer in [low, high]; returns it as ``int``."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Integral):
        raise InputError(f"{name} must be an integer in [{low}, {high}], got {plain(value)}")
    if not low <= int(value) <= high:
        raise InputError(f"{name} must be in [{low}, {high}], got {plain(value)}")
    return int(value)


def check_less(name_a: str, a: float, name_b: str, b: float) -> None:
    """Scalar ``a < b``."""
    if not float(a) < float(b):
        raise InputError(f"{name_a} must be < {name_b}, got {name_a}={plain(a)}, "
                         f"{name_b}={plain(b)}")


def check_shape(name: str, value, ndim: int, *, trailing: tuple[int, ...] = ()) -> None:
    shape = np.shape(value)
    if len(shape) != ndim or (trailing and tuple(shape[-len(trailing) :]) != trailing):
        want = f"{ndim}-d" + (f" ending in {trailing}" if trailing else "")
        raise InputError(f"{name} must be {want}, got shape {shape}")


def check_key(name: str, key) -> None:
    """A JAX PRNG key: a typed key (``jax.random.key``) or raw key data
    (``jax.random.PRNGKey``, uint32 ``[..., 2]`` for the default generator)."""
    if _is_tracer(key):
        return
    dtype = getattr(key, "dtype", None)
    if dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key):
        return
    if (isinstance(key, jax.Array | np.ndarray) and key.dtype == np.uint32 and key.ndim >= 1
            and key.shape[-1] in (2, 4)):  # threefry (the default) holds 2 words, rbg 4
        return
    raise InputError(f"{name} must be a PRNG key (jax.random.key(seed) or "
                     f"jax.random.PRNGKey(seed)), got {plain(key)}")


def check_finite_output(name: str, value, *, inputs: str) -> None:
    """A result computed from finite inputs is finite (no overflow): one line naming the
    quantity and the inputs it came from. Returns without looking under jit."""
    if _is_tracer(value):
        return
    arr = np.asarray(value)
    if arr.dtype.kind not in "fc":
        return
    bad = ~np.isfinite(arr)
    if bad.any():
        raise InputError(f"{name} overflows ({_where(arr, bad)}) for these {inputs}: they are "
                         f"too large for {arr.dtype.name}")
