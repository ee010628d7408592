"""Checkers for the exercises on filtering: the Kalman gain, the chi-square band of a
consistency test, and what a filter's NEES and NIS say about its tuning.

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
