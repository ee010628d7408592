"""Input validation shared by the public API: convert once at the boundary."""

from __future__ import annotations

import math

import numpy as np


def as_vector(x, name: str, n: int) -> np.ndarray:
    """Return ``x`` as a finite float64 array of shape ``(n,)`` or raise ValueError.

    A valid float64 array is returned as it is, not copied: callers must not write to it.
    """
    # Fast path: control loops call this thousands of times per simulated second.
    # x @ x is finite only if every entry is (a huge finite x overflows to inf and
    # takes the slow path, which then accepts it): half the cost of isfinite().all().
    if (isinstance(x, np.ndarray) and x.shape == (n,) and x.dtype == np.float64
            and math.isfinite(x @ x)):
        return x
    arr = np.asarray(x, dtype=float)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise ValueError(f"{name}[{bad}] = {arr[bad]} is not finite")
    return arr


def check_within(x: np.ndarray, lower: np.ndarray, upper: np.ndarray, name: str,
                 unit: str, tol: float = 0.0) -> np.ndarray:
    """Raise ValueError naming the first element of ``x`` outside ``[lower, upper]``."""
    if (x >= lower - tol).all() and (x <= upper + tol).all():
        return x
    outside = (x < lower - tol) | (x > upper + tol)
    if np.any(outside):
        i = int(np.flatnonzero(outside)[0])
        raise ValueError(f"{name}[{i}] = {x[i]:.4f} {unit} is outside "
                         f"[{lower[i]:.4f}, {upper[i]:.4f}]")
    return x


def as_positive(x, name: str, upper: float = np.inf, allow_zero: bool = False) -> float:
    """Return ``x`` as a float in (0, upper] (or [0, upper]) or raise ValueError."""
    value = float(x)
    low_ok = value >= 0 if allow_zero else value > 0
    if not np.isfinite(value) or not low_ok or value > upper:
        left = "[0" if allow_zero else "(0"
        raise ValueError(f"{name} = {value} is outside {left}, {upper}]")
    return value


def as_joint_vector(x, name: str, lower: np.ndarray, upper: np.ndarray, unit: str,
                    tol: float = 0.0) -> np.ndarray:
    """:func:`as_vector` then :func:`check_within`: a finite (n,) vector inside the bounds."""
    return check_within(as_vector(x, name, len(lower)), lower, upper, name, unit, tol)


def as_count(n, name: str, minimum: int) -> int:
    """Return ``n`` as an int >= ``minimum`` or raise ValueError (bools are refused)."""
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {n!r}")
    return int(n)
