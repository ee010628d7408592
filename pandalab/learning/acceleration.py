r"""Accelerations from a window of encoder readings: a least-squares quadratic.

The mass experiment (:mod:`pandalab.learning.mass_experiment`) measures each
probe's effect with it. The fit's noise falls with the window
(:func:`acceleration_noise_std`), while the bias of what changes during the window
grows (:func:`~pandalab.learning.mass_experiment.window_tradeoff`).
"""

from __future__ import annotations

import numpy as np

from pandalab._checks import as_count, as_positive, check_finite_result
from pandalab.learning.rest import MAX_STEPS


# -- accelerations -----------------------------------------------------------------
def _fit_design(w: int) -> np.ndarray:
    """Columns 1, i, i^2/2 at the reading indices i = 0..w-1.

    The fit is done in steps, not seconds, and its acceleration divided by dt^2
    afterwards: with t_i = i dt a tiny dt would underflow t^2 and make the design
    singular, while this one is the same well-conditioned matrix for every dt.
    """
    i = np.arange(w, dtype=float)
    return np.column_stack([np.ones(w), i, i**2 / 2])


def estimate_acceleration(q_window: np.ndarray, dt: float) -> np.ndarray:
    r"""Acceleration from a window of angle readings: a least-squares quadratic.

    .. math:: q(t_i) = q_0 + v\,t_i + \tfrac12 a\,t_i^2 + \varepsilon_i,
              \quad t_i = i\,\Delta t,\; i = 0 \dots w-1

    The velocity term is kept free: Bullet's semi-implicit Euler step moves a
    constantly accelerated joint by :math:`q_i = q_0 + a\Delta t^2 i(i+1)/2`, a
    quadratic whose linear term :math:`a\Delta t/2` a fit with :math:`v = 0` would
    mistake for acceleration. With it, a constant acceleration is recovered exactly.

    Parameters
    ----------
    q_window : ndarray, shape (w, n)
        Readings at :math:`t_i`, time on axis 0, w >= 3 [rad].
    dt : float
        Time between readings [s].

    Returns
    -------
    ndarray, shape (n,)
        Fitted :math:`a` [rad/s^2].

    Examples
    --------
    >>> t = np.arange(5)[:, None] * 1e-3
    >>> estimate_acceleration(0.1 + 0.2 * t + 3.0 * t**2 / 2, 1e-3).round(6)
    array([3.])
    """
    q_window = np.asarray(q_window, dtype=float)
    if q_window.ndim != 2 or q_window.shape[0] < 3:
        raise ValueError(f"q_window must have shape (w, n) with w >= 3, got {q_window.shape}")
    if not np.isfinite(q_window).all():
        raise ValueError("q_window has entries that are not finite")
    dt = as_positive(dt, "dt", 1.0)
    coef, *_ = np.linalg.lstsq(_fit_design(len(q_window)), q_window, rcond=None)
    with np.errstate(over="ignore"):     # an overflow is reported just below
        a = coef[2] / dt / dt
    return check_finite_result(a, "the fitted acceleration", "q_window or 1/dt")


def acceleration_noise_std(window: int, dt: float, sigma: float) -> float:
    r"""Std of the fitted acceleration for white encoder noise, from the LS covariance.

    .. math:: \operatorname{std}(\hat a) = \sigma \sqrt{[(A^\top A)^{-1}]_{aa}}
              = \frac{\sigma}{\Delta t^2}\sqrt{\frac{720}{w(w^2-1)(w^2-4)}}

    with :math:`A` the design matrix of :func:`estimate_acceleration`: it falls as
    :math:`w^{-5/2}`, while the bias of the velocity terms grows as :math:`w^2`.
    At w = 3 it is the second difference's :math:`\sqrt 6\,\sigma/\Delta t^2`.

    Parameters
    ----------
    window : int
        Readings in the fit, >= 3.
    dt : float
        Time between readings [s].
    sigma : float
        Encoder noise std [rad], >= 0.

    Returns
    -------
    float
        [rad/s^2].

    Examples
    --------
    >>> round(acceleration_noise_std(3, 1e-3, 1e-5), 3)  # sqrt(6) * 1e-5 / 1e-6
    24.495
    """
    window = as_count(window, "window", 3, MAX_STEPS)
    dt = as_positive(dt, "dt", 1.0)
    sigma = as_positive(sigma, "sigma", 1.0, allow_zero=True)
    A = _fit_design(window)
    with np.errstate(over="ignore"):     # an overflow is reported just below
        std = sigma * np.sqrt(np.linalg.inv(A.T @ A)[2, 2]) / dt / dt
    return float(check_finite_result(std, "the acceleration noise std", "sigma or 1/dt"))
