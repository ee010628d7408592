"""Checkers for the exercises on filtering: the Kalman gain, the chi-square band of a
consistency test, what a filter's NEES and NIS say about its tuning, and the payload
mass that a disturbance estimate implies.

Each computes its reference from the library (:mod:`pandalab.consistency`) or, for a
``"why"`` exercise, knows the right option, and names the slip a wrong answer shows.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from pandalab import consistency
from pandalab.check._results import CheckResult, choice, compare, exercise

__all__ = [
    "consistency_diagnosis",
    "nees_band",
    "payload_mass_least_squares",
    "scalar_kalman_gain",
]


def _matches(answer, value, rtol: float) -> bool:
    """Whether ``answer`` is numeric, has ``value``'s shape and is close to it."""
    try:
        arr = np.asarray(answer, dtype=float)
    except (TypeError, ValueError):
        return False
    value = np.asarray(value, dtype=float)
    return arr.shape == value.shape and bool(np.allclose(arr, value, rtol=rtol, atol=0.0))


def _with_hints(answer, expected, name: str, candidates, rtol: float) -> CheckResult:
    """:func:`compare`, then the hint of the first ``(value, hint)`` the answer matches."""
    result = compare(answer, expected, name, rtol=rtol, atol=0.0)
    if result or answer is None:
        return result
    for value, hint in candidates:
        if _matches(answer, value, rtol):
            return CheckResult(False, f"{name}: {hint}")
    return result


@exercise("compute")
def scalar_kalman_gain(answer, P_prior: float, R: float) -> CheckResult:
    r"""Exercise: the gain :math:`K = P^- H^\top S^{-1}` of a one-state filter that
    reads its state directly (:math:`H = 1`), prior variance ``P_prior`` and reading
    variance ``R``: :math:`K = P^- / (P^- + R)`."""
    P_prior, R = float(P_prior), float(R)
    if P_prior <= 0 or R <= 0:
        raise ValueError(f"P_prior and R must be > 0, got {P_prior} and {R}")
    expected = P_prior / (P_prior + R)
    return _with_hints(answer, expected, "gain K", [
        (P_prior / R, "S is the variance of the innovation y = z − H x⁻, which holds both "
                      "the prediction's error and the reading's noise: S = P⁻ + R, not R"),
        (R / (P_prior + R), "that is 1 − K, the weight of the prediction; K weighs the "
                            "reading, and grows with the prediction's variance P⁻"),
        (np.sqrt(P_prior) / (np.sqrt(P_prior) + np.sqrt(R)),
         "P⁻ and R are variances already: add them as they are, do not add standard "
         "deviations"),
        (P_prior, "K = P⁻ S⁻¹: the innovation's variance S = P⁻ + R divides it"),
    ], rtol=1e-6)


@exercise("compute")
def nees_band(answer, dof: int, runs: int, level: float = 0.95) -> CheckResult:
    r"""Exercise: the two-sided ``level`` band ``(low, high)`` of the NEES averaged
    over ``runs`` independent runs of a filter with ``dof`` states: the
    :math:`\chi^2(N n)` quantiles divided by :math:`N`
    (:func:`pandalab.consistency.chi2_band`)."""
    expected = np.array(consistency.chi2_band(dof, runs, level))
    tail = (1.0 - level) / 2
    total = dof * runs
    undivided = stats.chi2.ppf([tail, 1.0 - tail], total)
    one_run = stats.chi2.ppf([tail, 1.0 - tail], dof)
    one_sided = stats.chi2.ppf([1.0 - level, level], total) / runs
    spread = stats.norm.ppf(1.0 - tail) * np.sqrt(2.0 * dof / runs)
    normal = np.array([dof - spread, dof + spread])
    result = _with_hints(answer, expected, "band (low, high)", [
        (undivided, "those are the quantiles of the sum N ε̄ ~ χ²(N n); the average "
                    "ε̄ is that sum divided by N: divide both ends by N"),
        (one_run, "that is the band of one run, χ²(n); the average over N runs "
                  "scatters less: its band is the χ²(N n) quantiles over N"),
        (one_sided, "a two-sided 95 % band leaves 2.5 % in each tail: the 0.025 and "
                    "0.975 quantiles, not 0.05 and 0.95"),
    ], rtol=1e-4)
    if not result and answer is not None and _matches(answer, normal, 0.05):
        return CheckResult(False, "band (low, high): that is the normal approximation, "
                                  "n ± 1.96 √(2n/N), close but not the χ² quantiles that "
                                  "scipy.stats.chi2.ppf gives")
    return result


@exercise("why")
def consistency_diagnosis(answer) -> CheckResult:
    """Exercise: a filter's NEES, in simulation, climbs far above its chi-square band
    while its NIS stays inside its own: what is wrong with the filter?"""
    options = {
        "a": "A too large R would make the filter trust its readings too little: its S "
             "would be too large and the NIS would fall below its band, not stay in it; "
             "and its P would be too large too, so the NEES would fall, not climb.",
        "b": "The filter is overconfident: its P is smaller than its real errors, in the "
             "states the readings do not show directly (the velocities, the disturbance). "
             "Its Q is too small for what its model gets wrong (here the dropped A "
             "blocks, so P ignores how errors grow between readings). The NIS cannot see "
             "it: at 1 mrad the reading's noise R is most of S = HP⁻Hᵀ + R, so the NIS "
             "follows the noise, whatever P says about the velocities.",
        "c": "A too large Q makes P too large: the filter is pessimistic and its NEES "
             "falls below its band (as the baseline JointFilter's does), it does not "
             "climb above it.",
        "d": "The band already accounts for the number of runs: fewer runs widen it, "
             "they do not move the average. A NEES that climbs window after window, "
             "far outside, is a property of the filter, not of the sample.",
    }
    return choice(answer, "b", options, "what the NEES and NIS say")


def _as_series(value, name: str, n: int | None = None) -> np.ndarray:
    """``value`` as a finite vector of shape (n,) (any length when ``n`` is None)."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 1 or (n is not None and arr.shape != (n,)):
        want = "(n,)" if n is None else f"({n},)"
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr}")
    return arr


@exercise("compute")
def payload_mass_least_squares(answer, d_hat, b_1, P_d=None) -> CheckResult:
    r"""Exercise: the point mass [kg] that best explains a joint-torque disturbance
    estimate :math:`\hat d` [N m] as the torque the mass exerts, :math:`\hat d \approx
    -m\,b_1` (:math:`b_1` [N m/kg]: what one kilogram at the grasp point adds to
    :math:`c + G`): the (weighted) least squares

    .. math:: m = -\frac{b_1^\top W \hat d}{b_1^\top W b_1}, \qquad
              W = P_d^{-1} \text{ (or } I \text{ when } P_d \text{ is None)},

    where :math:`P_d` is the covariance of :math:`\hat d`.

    Parameters
    ----------
    answer : float or None
        The reader's mass [kg].
    d_hat, b_1 : array_like, shape (n,)
        The disturbance estimate [N m] and the torque of one kilogram [N m/kg];
        ``b_1`` not zero.
    P_d : array_like, shape (n, n), optional
        The covariance of ``d_hat`` [N^2 m^2], symmetric positive definite.
    """
    d_hat = _as_series(d_hat, "d_hat")
    b_1 = _as_series(b_1, "b_1", len(d_hat))
    if not np.any(b_1):
        raise ValueError("b_1 must not be zero: no mass would explain any torque")
    identity = np.eye(len(d_hat))
    if P_d is None:
        W = identity
    else:
        P_d = np.asarray(P_d, dtype=float)
        if P_d.shape != identity.shape:
            raise ValueError(f"P_d must have shape {identity.shape}, got {P_d.shape}")
        if not np.allclose(P_d, P_d.T) or np.linalg.eigvalsh(P_d).min() <= 0:
            raise ValueError("P_d must be symmetric positive definite")
        W = np.linalg.inv(P_d)

    def weighted(W):
        return -(b_1 @ W @ d_hat) / (b_1 @ W @ b_1)

    expected = weighted(W)
    norm = np.sqrt(b_1 @ W @ b_1)
    w = "" if P_d is None else "W "      # how the hints write the weight
    formula = f"m = −b_1ᵀ{w}d̂ / (b_1ᵀ{w}b_1)"
    candidates = [
        (-expected, "the sign: b_1 is the torque needed to hold one kilogram, so the "
                    f"point mass pulls on the arm with −m b_1; d̂ ≈ −m b_1 gives {formula}"),
        (expected * norm, f"divide by the squared norm b_1ᵀ{w}b_1, not by the norm "
         "√(...): the projection on b_1's direction is a torque, and dividing once more "
         "by the norm makes it a mass"),
        (-expected * norm, f"divide by the squared norm b_1ᵀ{w}b_1, not by the norm, and "
         "mind the sign: d̂ ≈ −m b_1"),
        (np.sqrt(d_hat @ W @ d_hat) / norm, "that is the ratio of the lengths of d̂ and "
         "b_1: it ignores their directions and counts every part of d̂, also the part "
         "no point mass explains; least squares projects d̂ on b_1"),
    ]
    if b_1 @ W @ d_hat != 0:
        candidates.append((-(d_hat @ W @ d_hat) / (b_1 @ W @ d_hat), "that fits b_1 to "
                           "d̂ (b_1 ≈ −d̂/m); the model is d̂ ≈ −m b_1, with the noise in "
                           f"d̂: {formula}"))
    if P_d is not None:
        candidates += [
            (weighted(identity), "that is the ordinary least squares, every joint "
             "weighed alike; weigh them by the information W = P_d⁻¹, so that a joint "
             "whose d̂ the filter knows less well counts less"),
            (weighted(P_d), "P_d is the covariance of d̂: weigh by its inverse, "
             "W = P_d⁻¹, not by P_d itself"),
            (weighted(np.diag(1.0 / np.diag(P_d))), "that weighs each joint by its own "
             "variance and drops the correlations between the joints' d̂ that P_d "
             "holds: use the whole inverse, W = P_d⁻¹"),
        ]
    return _with_hints(answer, expected, "mass m", candidates, rtol=1e-6)
