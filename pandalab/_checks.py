"""Input validation shared by the public API: convert once at the boundary."""

from __future__ import annotations

import math
import operator

import numpy as np

_FLOAT64 = np.dtype(np.float64)   # `dtype is _FLOAT64`: a third of the cost of ==


def as_vector(x, name: str, n: int) -> np.ndarray:
    """Return ``x`` as a finite float64 array of shape ``(n,)`` or raise ValueError.

    A valid float64 array is returned as it is, not copied: callers must not write to it.
    """
    # Fast path: control loops call this thousands of times per simulated second.
    # The sum is finite only if every entry is (a huge finite x may overflow it and
    # take the slow path, which then accepts it); summed as a Python list, a fifth
    # of the cost of a numpy reduction over a few numbers.
    if (type(x) is np.ndarray and x.shape == (n,) and x.dtype is _FLOAT64
            and math.isfinite(sum(x.tolist()))):
        return x
    arr = np.asarray(x, dtype=float)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise ValueError(f"{name}[{bad}] = {arr[bad]} is not finite")
    return arr


RATE_BOUND = 1e6
"""Largest magnitude accepted for a joint velocity [rad/s], acceleration [rad/s^2] or
torque [N m] by the model queries: far beyond any motion of the arm (its limits are
2.6 rad/s, 20 rad/s^2 and 87 N m), small enough that no product of them overflows."""


_RATE_BOUND_SQUARED = RATE_BOUND * RATE_BOUND


def as_bounded_vector(x, name: str, n: int, bound: float = RATE_BOUND,
                      unit: str = "") -> np.ndarray:
    """:func:`as_vector` with every ``|x[i]| <= bound``, or ValueError naming the entry."""
    # Fast path for control loops, on a Python list (a numpy reduction of 7 numbers
    # costs more in dispatch than in arithmetic): the sum is finite only if every
    # entry is (or it overflows, and the slow path decides); then min and max are exact.
    if type(x) is np.ndarray and x.shape == (n,) and x.dtype is _FLOAT64:
        values = x.tolist()
        if math.isfinite(sum(values)) and -bound <= min(values) and max(values) <= bound:
            return x
    arr = as_vector(x, name, n)
    limit = np.full(n, float(bound))
    return check_within(arr, -limit, limit, name, unit)


def check_within(x: np.ndarray, lower: np.ndarray, upper: np.ndarray, name: str,
                 unit: str, tol: float = 0.0) -> np.ndarray:
    """Raise ValueError naming the first element of ``x`` outside ``[lower, upper]``."""
    if (x >= lower - tol).all() and (x <= upper + tol).all():
        return x
    outside = (x < lower - tol) | (x > upper + tol)
    if np.any(outside):
        i = int(np.flatnonzero(outside)[0])
        raise ValueError(f"{name}[{i}] = {_number(x[i])} {unit} is outside "
                         f"[{_number(lower[i])}, {_number(upper[i])}]")
    return x


def _number(value: float) -> str:
    """``value`` to four decimals, or to four significant digits when that would be
    long (a fuzzed 9e307 in full has 308 digits)."""
    return f"{value:.4f}" if abs(value) < 1e6 else f"{value:.4g}"


def as_positive(x, name: str, upper: float = np.inf, allow_zero: bool = False) -> float:
    """Return ``x`` as a float in (0, upper] (or [0, upper]) or raise ValueError."""
    value = float(x)
    low_ok = value >= 0 if allow_zero else value > 0
    if not math.isfinite(value) or not low_ok or value > upper:
        left = "[0" if allow_zero else "(0"
        raise ValueError(f"{name} = {value} is outside {left}, {upper}]")
    return value


def as_joint_vector(x, name: str, lower: np.ndarray, upper: np.ndarray, unit: str,
                    tol: float = 0.0) -> np.ndarray:
    """:func:`as_vector` then :func:`check_within`: a finite (n,) vector inside the bounds."""
    return check_within(as_vector(x, name, len(lower)), lower, upper, name, unit, tol)


class Bounds:
    """Elementwise bounds checked at every call of a loop: :func:`as_joint_vector` with a
    fast path.

    A float64 array of the right shape is compared with the bounds as Python lists,
    seven comparisons each way for the arm; NaN and inf fail them (every comparison
    with NaN is false), so they and anything else take :func:`as_joint_vector`'s
    path, which names the entry.

    Parameters
    ----------
    lower, upper : ndarray, shape (n,)
        The bounds, in ``unit``.
    unit : str
        Unit shown in the error message.
    tol : float
        How far outside the bounds a value may be.
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray, unit: str, tol: float = 0.0):
        self.lower, self.upper, self.unit, self.tol = lower, upper, unit, tol
        self._n = len(lower)
        self._low = (lower - tol).tolist()
        self._high = (upper + tol).tolist()

    def __call__(self, x, name: str) -> np.ndarray:
        """``x`` as a finite float64 array within the bounds (not copied), or ValueError."""
        if type(x) is np.ndarray and x.shape == (self._n,) and x.dtype is _FLOAT64:
            values = x.tolist()
            if (all(map(operator.le, self._low, values))
                    and all(map(operator.le, values, self._high))):
                return x
        return as_joint_vector(x, name, self.lower, self.upper, self.unit, self.tol)


class StateBounds:
    """The fast path of a query that takes a joint vector and rate vectors.

    ``StateBounds(joints)(q, *rates)`` is True when ``q`` and every rate are float64
    arrays of shape (n,), ``q`` within ``joints`` (compared as Python floats: numpy's
    per-call overhead is most of the cost at n = 7) and the squares of all the rates'
    entries sum to at most :data:`RATE_BOUND` squared, which puts every entry within
    +-:data:`RATE_BOUND`. False means "take the slow path": validate each argument on
    its own, exactly, for the error that names it (and accept rates that are within
    the bound entry by entry but not in their sum of squares).
    """

    def __init__(self, joints: Bounds):
        self._low, self._high = joints._low, joints._high
        self._shape = (joints._n,)

    def __call__(self, q, *rates) -> bool:
        shape = self._shape
        if type(q) is not np.ndarray or q.dtype is not _FLOAT64 or q.shape != shape:
            return False
        values = q.tolist()
        if not (all(map(operator.le, self._low, values))
                and all(map(operator.le, values, self._high))):
            return False
        values = []
        for x in rates:
            if type(x) is not np.ndarray or x.dtype is not _FLOAT64 or x.shape != shape:
                return False
            values += x.tolist()
        # Every rate entry within +-RATE_BOUND if all their squares sum to at most
        # RATE_BOUND^2 (NaN, inf and overflows, inf in Python floats without a
        # warning, fail the comparison); the slow path decides the rest exactly.
        return sum(map(operator.mul, values, values)) <= _RATE_BOUND_SQUARED


def as_count(n, name: str, minimum: int, maximum: int | None = None) -> int:
    """Return ``n`` as an int in [minimum, maximum] or raise ValueError (bools are refused)."""
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {n!r}")
    if maximum is not None and n > maximum:
        raise ValueError(f"{name} must be an integer <= {maximum}, got {n!r}")
    return int(n)


def as_choice(value, name: str, allowed: tuple[str, ...]) -> str:
    """Return ``value`` if it is one of ``allowed``, or raise ValueError listing them."""
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"{name} = {value!r} is not one of {', '.join(map(repr, allowed))}")
    return value


def as_seed(seed, name: str = "seed") -> int:
    """Return ``seed`` as a non-negative int (numpy's seeds) or raise ValueError."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"{name} must be a non-negative integer, got {seed!r}")
    return int(seed)


def as_rng(rng, name: str = "rng", default: int | None = None) -> np.random.Generator:
    """A :class:`numpy.random.Generator` as it is, or a new one from a seed, or ValueError.

    ``None`` takes ``default`` as the seed (``None``: fresh entropy, not reproducible).
    """
    if isinstance(rng, np.random.Generator):
        return rng
    seed = default if rng is None else rng
    return np.random.default_rng(None if seed is None else as_seed(seed, name))


def check_finite_result(x: np.ndarray, what: str, inputs: str) -> np.ndarray:
    """Raise ValueError when a computed ``x`` overflowed: the ``inputs`` were too large.

    For the finite but huge arguments (say 1e200) that pass :func:`as_vector` and
    whose products overflow: no public function returns inf or NaN.
    """
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{what} is not finite: {inputs} too large")
    return x


def as_spd_matrix(K, name: str, n: int) -> np.ndarray:
    """A gain as an (n, n) symmetric positive definite matrix, or ValueError.

    ``K`` may be a scalar (times the identity), a diagonal of shape (n,), or a
    full (n, n) matrix.
    """
    arr = np.asarray(K, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape == (n,):
        arr = np.diag(arr)
    if arr.shape != (n, n):
        raise ValueError(f"{name} must be a scalar, shape ({n},) or ({n}, {n}), "
                         f"got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf")
    if not np.allclose(arr, arr.T, rtol=0.0, atol=1e-12 * max(1.0, np.abs(arr).max())):
        raise ValueError(f"{name} must be symmetric, got {name} - {name}^T with largest entry "
                         f"{np.abs(arr - arr.T).max():.3g}")
    smallest = float(np.linalg.eigvalsh(arr).min())
    if smallest <= 0:
        raise ValueError(f"{name} must be positive definite, got smallest eigenvalue "
                         f"{smallest:.3g} <= 0")
    return arr


def as_int_in(n, name: str, lower: int, upper: int) -> int:
    """Return ``n`` as an int in [lower, upper] or raise ValueError saying the range."""
    if (isinstance(n, bool) or not isinstance(n, int | np.integer)
            or not lower <= n <= upper):
        raise ValueError(f"{name} = {n!r} must be an integer in [{lower}, {upper}]")
    return int(n)


def as_float_in(x, name: str, lower: float, upper: float, unit: str = "",
                open_lower: bool = False, open_upper: bool = False) -> float:
    """Return ``x`` as a finite float in the interval, or ValueError naming it and the range.

    ``open_lower`` / ``open_upper`` exclude the ends: ``(lower, upper)`` and so on.
    """
    try:
        value = float(x)
    except (TypeError, ValueError):
        value = math.nan
    above = value > lower if open_lower else value >= lower
    below = value < upper if open_upper else value <= upper
    if not (math.isfinite(value) and above and below):
        left, right = "(" if open_lower else "[", ")" if open_upper else "]"
        shown = value if math.isfinite(value) or not isinstance(x, str) else repr(x)
        raise ValueError(f"{name} = {shown}{' ' + unit if unit else ''} is outside "
                         f"{left}{lower}, {upper}{right}")
    return value


MIN_STD = 1e-12
"""Smallest standard deviation a filter accepts. Its square (1e-24) is a normal float
far above underflow (a std of 1e-300 squares to exactly 0), so a covariance built
from it stays invertible; no real sensor is anywhere near that precise."""


def as_std(x, name: str, upper: float) -> float:
    """A standard deviation in [:data:`MIN_STD`, upper], or ValueError naming it."""
    return as_float_in(x, name, MIN_STD, upper)
