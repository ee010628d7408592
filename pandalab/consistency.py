r"""Does a filter's covariance tell the truth? NEES, NIS and their chi-square bands.

A filter reports an estimate :math:`\hat x` and a covariance :math:`P`. If it is
*consistent*, its error :math:`e = x - \hat x` is distributed as :math:`N(0, P)`,
so the normalised estimation error squared

.. math:: \epsilon = e^\top P^{-1} e \sim \chi^2(n), \qquad n = \dim x,

has mean :math:`n`. Averaged over :math:`N` independent runs, :math:`N\bar\epsilon
\sim \chi^2(Nn)`, whose two-sided 95 % interval divided by :math:`N` is the band
the average must stay in (Bar-Shalom, Li and Kirubarajan, *Estimation with
Applications to Tracking and Navigation*, 2001, sec. 5.4). The truth is known
only in simulation; what a real robot can check is the same statistic of its
innovations :math:`y = z - H\hat x^-` with their covariance :math:`S`, the NIS
:math:`y^\top S^{-1} y \sim \chi^2(\dim z)`.

Examples
--------
>>> low, high = chi2_band(dof=14, runs=20)
>>> round(low, 1), round(high, 1)
(11.8, 16.4)
>>> round(fraction_inside(np.array([12.0, 14.0, 20.0]), (low, high)), 3)   # 2 of 3
0.667
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from pandalab._checks import as_float_in
from pandalab._linalg import spd_solve


def normalised_error(error: np.ndarray, covariance: np.ndarray) -> float:
    r""":math:`e^\top P^{-1} e` for an error (or innovation) ``error`` of shape (n,) and
    its covariance, shape (n, n), symmetric positive definite: the NEES (or NIS)."""
    error = np.asarray(error, dtype=float)
    return float(error @ spd_solve(np.asarray(covariance, dtype=float), error))


def chi2_band(dof: int, runs: int = 1, level: float = 0.95) -> tuple[float, float]:
    r"""Two-sided ``level`` interval of the average of ``runs`` independent
    :math:`\chi^2(\text{dof})` variables: :math:`\chi^2_{Nn}` quantiles over :math:`N`.

    Raises
    ------
    ValueError
        If ``dof`` or ``runs`` is not a positive integer, or ``level`` is not in (0, 1).
    """
    dof, runs = _count(dof, "dof"), _count(runs, "runs")
    level = as_float_in(level, "level", 0.0, 1.0, "", open_lower=True, open_upper=True)
    tail = (1.0 - level) / 2
    return tuple(float(stats.chi2.ppf(p, dof * runs) / runs) for p in (tail, 1.0 - tail))


def window_means(values: np.ndarray, window: int) -> np.ndarray:
    """Means of consecutive windows of ``window`` samples of a 1-D series (a last,
    shorter window is dropped)."""
    window = _count(window, "window")
    values = np.asarray(values, dtype=float)
    usable = len(values) // window * window
    if usable == 0:
        raise ValueError(f"window = {window} is longer than the series ({len(values)} samples)")
    return values[:usable].reshape(-1, window).mean(axis=1)


def fraction_inside(values: np.ndarray, band: tuple[float, float]) -> float:
    """Fraction of ``values`` inside the closed interval ``band = (low, high)``."""
    low, high = band
    values = np.asarray(values, dtype=float)
    return float(np.mean((values >= low) & (values <= high)))


def _count(value, name: str) -> int:
    """``value`` as a positive integer, or ValueError naming it."""
    if isinstance(value, bool) or not float(value).is_integer() or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)
