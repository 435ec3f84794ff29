"""Checks of user-facing arguments: each failure names the argument and the offending value.

These run at the top of public functions, before any work, so that a wrong type or value
gives an :class:`~gttjax.errors.ArgumentError` (a ``ValueError``) instead of a ``TypeError``
or ``IndexError`` from deep inside NumPy, JAX or native code.
"""

from __future__ import annotations

import numbers

import numpy as np

from .errors import ArgumentError


def _show(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def real(name: str, value, *, low: float | None = None, high: float | None = None, low_open: bool = False,
         high_open: bool = False, none: bool = False, error=ArgumentError) -> float | None:
    """``value`` as a finite float in the given range (``None`` passes if ``none``); ``error`` is
    the exception class raised (every checker takes one)."""
    if value is None and none:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.ndarray)) or (
            isinstance(value, np.ndarray) and (value.ndim != 0 or not np.issubdtype(value.dtype, np.number)
                                               or np.iscomplexobj(value))):
        raise error(f"{name} must be a real number, got {_show(value)} ({type(value).__name__})")
    v = float(value)
    if not np.isfinite(v):
        raise error(f"{name} must be finite, got {v}")
    if low is not None and (v < low or (low_open and v == low)):
        raise error(f"{name} must be {'>' if low_open else '>='} {low}, got {v}")
    if high is not None and (v > high or (high_open and v == high)):
        raise error(f"{name} must be {'<' if high_open else '<='} {high}, got {v}")
    return v


def integer(name: str, value, *, low: int | None = None, high: int | None = None, none: bool = False,
            error=ArgumentError) -> int | None:
    """``value`` as a Python int in ``[low, high]`` (integral floats are refused: say what you mean)."""
    if value is None and none:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Integral, np.integer)):
        raise error(f"{name} must be an integer, got {_show(value)} ({type(value).__name__})")
    v = int(value)
    if low is not None and v < low:
        raise error(f"{name} must be >= {low}, got {v}")
    if high is not None and v > high:
        raise error(f"{name} must be <= {high}, got {v}")
    return v


def choice(name: str, value, options, *, error=ArgumentError) -> str:
    if not isinstance(value, str) or value not in options:
        raise error(f"{name} must be one of {tuple(options)}, got {_show(value)}")
    return value


def index_array(name: str, values, n: int, *, what: str = "ids", error=ArgumentError) -> np.ndarray:
    """A 1D int64 array of ids in ``[0, n)``.

    Integer arrays pass; float arrays pass only when every value is a whole number (converted
    exactly); booleans, fractions, negative ids (no wrap-around) and ids ``>= n`` are refused.
    """
    try:
        a = np.asarray(values)
    except Exception as exc:  # ragged lists and the like
        raise error(f"{name} must be an array of {what}: {exc}") from exc
    if a.dtype == bool:
        raise error(f"{name} must hold integer {what}, got a boolean array (np.flatnonzero(mask) gives the ids)")
    if a.dtype == object or not np.issubdtype(a.dtype, np.number) or np.iscomplexobj(a):
        raise error(f"{name} must hold integer {what}, got dtype {a.dtype}")
    a = a.ravel()
    if not np.issubdtype(a.dtype, np.integer):
        if not np.isfinite(a).all() or (a != np.round(a)).any():
            bad = a[~np.isfinite(a) | (a != np.round(a))][0]
            raise error(f"{name} must hold integer {what}, got the non-integer value {bad}")
    a = a.astype(np.int64, copy=False)
    if a.size and (a.min() < 0 or a.max() >= n):
        bad = a[(a < 0) | (a >= n)][0]
        raise error(f"{name}: {what} must lie in [0, {n}), got {bad}")
    return a
