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


# ------------------------------------------------------ the mass from the disturbance

B_1 = np.array([0.0, -2.98, 0.01, 4.57, 0.0, 0.78, 0.0])      # [N m/kg], at rest
D_HAT = -1.2 * B_1 + np.array([0.17, 0.01, 0.05, -0.01, -0.01, 0.01, 0.06])   # [N m]
P_D = np.diag([0.22, 0.27, 0.25, 0.24, 0.15, 0.15, 0.11]) ** 2
P_D[1, 3] = P_D[3, 1] = -0.2 * 0.27 * 0.24                     # [N^2 m^2]


def test_payload_mass_least_squares_is_the_projection_on_b1():
    expected = -(B_1 @ D_HAT) / (B_1 @ B_1)
    assert abs(expected - 1.2) < 0.01
    assert check.payload_mass_least_squares(expected, D_HAT, B_1)
    assert check.payload_mass_least_squares(1.2, -1.2 * B_1, B_1)   # no noise: exact
    assert not check.payload_mass_least_squares(1.25, D_HAT, B_1)
    assert "no answer yet" in check.payload_mass_least_squares(None, D_HAT, B_1).message


def test_weighted_payload_mass_uses_the_information_of_the_estimate():
    W = np.linalg.inv(P_D)
    expected = -(B_1 @ W @ D_HAT) / (B_1 @ W @ B_1)
    assert check.payload_mass_least_squares(expected, D_HAT, B_1, P_D)
    ordinary = check.payload_mass_least_squares(-(B_1 @ D_HAT) / (B_1 @ B_1), D_HAT, B_1,
                                                P_D)
    assert not ordinary and "ordinary least squares" in ordinary.message
    as_weight = check.payload_mass_least_squares(-(B_1 @ P_D @ D_HAT) / (B_1 @ P_D @ B_1),
                                                 D_HAT, B_1, P_D)
    assert not as_weight and "not by P_d itself" in as_weight.message
    W_diag = np.diag(1 / np.diag(P_D))
    diagonal = check.payload_mass_least_squares(
        -(B_1 @ W_diag @ D_HAT) / (B_1 @ W_diag @ B_1), D_HAT, B_1, P_D)
    assert not diagonal and "correlations" in diagonal.message


@pytest.mark.parametrize("make, slip", [
    (lambda b, d: (b @ d) / (b @ b), "the sign"),
    (lambda b, d: -(b @ d) / np.linalg.norm(b), "not by the norm √"),
    (lambda b, d: (b @ d) / np.linalg.norm(b), "mind the sign"),
    (lambda b, d: np.linalg.norm(d) / np.linalg.norm(b), "ratio of the lengths"),
    (lambda b, d: -(d @ d) / (b @ d), "fits b_1 to d̂"),
])
def test_payload_mass_least_squares_names_the_slip(make, slip):
    result = check.payload_mass_least_squares(make(B_1, D_HAT), D_HAT, B_1)
    assert not result and slip in result.message, result.message


def test_payload_mass_least_squares_refuses_bad_inputs():
    with pytest.raises(ValueError, match=r"b_1 must have shape \(7,\), got \(3,\)"):
        check.payload_mass_least_squares(1.0, D_HAT, B_1[:3])
    with pytest.raises(ValueError, match="b_1 must not be zero"):
        check.payload_mass_least_squares(1.0, D_HAT, np.zeros(7))
    with pytest.raises(ValueError, match="symmetric positive definite"):
        check.payload_mass_least_squares(1.0, D_HAT, B_1, -P_D)
    with pytest.raises(ValueError, match=r"P_d must have shape \(7, 7\), got \(2, 2\)"):
        check.payload_mass_least_squares(1.0, D_HAT, B_1, np.eye(2))
