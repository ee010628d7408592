"""The checkers of the filtering exercises: a right answer passes, a typical slip fails
with a message that names it, and None asks for an answer."""

import numpy as np
import pytest
from scipy import stats

from pandalab import check, consistency
from pandalab.check import filtering as checkers


def test_every_checker_of_the_module_is_registered_and_exported():
    for name in checkers.__all__:
        assert name in check.EXERCISES, name
        assert getattr(check, name) is getattr(checkers, name)
    kinds = {check.EXERCISES[name] for name in checkers.__all__}
    assert kinds == {"compute", "why"}


# ------------------------------------------------------------------ the scalar gain

def test_scalar_kalman_gain_is_the_prior_over_the_innovation_variance():
    P, R = 4e-6, 1e-6
    assert check.scalar_kalman_gain(0.8, P, R)
    assert not check.scalar_kalman_gain(0.7, P, R)
    assert "no answer yet" in check.scalar_kalman_gain(None, P, R).message


@pytest.mark.parametrize("wrong, slip", [(4.0, "S = P⁻ + R"), (0.2, "1 − K"),
                                         (2 / 3, "standard deviations"),
                                         (4e-6, "divides it")])
def test_scalar_kalman_gain_names_the_slip(wrong, slip):
    result = check.scalar_kalman_gain(wrong, 4e-6, 1e-6)
    assert not result and slip in result.message, result.message


def test_scalar_kalman_gain_refuses_a_variance_that_is_not_positive():
    with pytest.raises(ValueError, match="must be > 0, got 0.0"):
        check.scalar_kalman_gain(0.5, 0.0, 1.0)


# ------------------------------------------------------------------- the NEES band

def test_nees_band_is_the_chi2_quantiles_of_the_sum_over_the_runs():
    dof, runs = 14, 8
    low, high = stats.chi2.ppf([0.025, 0.975], dof * runs) / runs
    assert check.nees_band((low, high), dof, runs)
    assert check.nees_band([low, high], dof, runs)
    assert np.allclose((low, high), consistency.chi2_band(dof, runs))
    assert not check.nees_band((high, low), dof, runs)
    assert "no answer yet" in check.nees_band(None, dof, runs).message
    assert "shape (2,)" in check.nees_band(low, dof, runs).message


@pytest.mark.parametrize("make, slip", [
    (lambda d, n: stats.chi2.ppf([0.025, 0.975], d * n), "divide both ends by N"),
    (lambda d, n: stats.chi2.ppf([0.025, 0.975], d), "band of one run"),
    (lambda d, n: stats.chi2.ppf([0.05, 0.95], d * n) / n, "2.5 % in each tail"),
    (lambda d, n: d + np.array([-1, 1]) * 1.96 * np.sqrt(2 * d / n), "normal approximation"),
])
def test_nees_band_names_the_slip(make, slip):
    result = check.nees_band(make(14, 8), 14, 8)
    assert not result and slip in result.message, result.message


# ---------------------------------------------------------------- the diagnosis

def test_consistency_diagnosis_accepts_one_option_and_explains_every_other():
    assert check.EXERCISES["consistency_diagnosis"] == "why"
    assert check.consistency_diagnosis("b") and check.consistency_diagnosis(" B ")
    for wrong in "acd":
        result = check.consistency_diagnosis(wrong)
        assert not result and len(result.message) > 40, (wrong, result.message)
    assert "below its band" in check.consistency_diagnosis("c").message
    assert "no answer yet" in check.consistency_diagnosis(None).message
    assert "answer with one of" in check.consistency_diagnosis("e").message
