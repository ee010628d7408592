"""The checkers of the Control part: a right answer passes, a typical slip fails with a
message that names it, and None asks for an answer."""

import numpy as np
import pytest

from pandalab import check, control, kinematics, robot
from pandalab.check import control as control_checks
from pandalab.dynamics import PandaModel

ZERO = np.zeros(7)
K_D_TWO_LINK = np.diag([10.0, 5.0])
K_P_TWO_LINK = np.diag([30.0, 20.0])
K_D_CONSTANT = (60.0, 60.0, 60.0, 60.0, 15.0, 15.0, 5.0)


@pytest.fixture(scope="module")
def model():
    with PandaModel() as m:
        yield m


def test_every_checker_of_the_part_is_registered_and_exported():
    for name in control_checks.__all__:
        assert name in check.EXERCISES, name
        assert getattr(check, name) is getattr(control_checks, name)
    kinds = {check.EXERCISES[name] for name in control_checks.__all__}
    assert kinds == {"compute", "why"}


# ------------------------------------------------------------- the Lyapunov chapter

def test_pd_gravity_power_is_minus_the_damped_velocity():
    q, dq = [0.2, -0.4], np.array([0.4, -1.2])
    right = -dq @ K_D_TWO_LINK @ dq
    assert check.pd_gravity_power(right, q, dq, K_D_TWO_LINK)
    assert check.pd_gravity_power(right, [1.0, 2.0], dq, K_D_TWO_LINK), "q does not enter"
    wrong = check.pd_gravity_power(-right, q, dq, K_D_TWO_LINK)
    assert not wrong and "opposite sign" in wrong.message
    no_gain = check.pd_gravity_power(-dq @ dq, q, dq, K_D_TWO_LINK)
    assert not no_gain and "K_D" in no_gain.message
    assert "no answer yet" in check.pd_gravity_power(None, q, dq, K_D_TWO_LINK).message


def test_proposal_power_has_the_left_over_term():
    q_t, dq_t = np.array([0.5, 0.0]), np.array([0.1, 0.0])
    right = -5.0 * dq_t @ dq_t + 20.0 * dq_t @ q_t
    assert right > 0
    assert check.proposal_power(right, q_t, dq_t, 20.0, 5.0)
    claimed = check.proposal_power(-5.0 * dq_t @ dq_t, q_t, dq_t, 20.0, 5.0)
    assert not claimed and "one more term" in claimed.message
    flipped = check.proposal_power(-5.0 * dq_t @ dq_t - 20.0 * dq_t @ q_t, q_t, dq_t,
                                   20.0, 5.0)
    assert not flipped and "plus sign" in flipped.message
    assert "no answer yet" in check.proposal_power(None, q_t, dq_t, 20.0, 5.0).message


def _gravity_regressor(q):
    g = 9.81
    return g * np.array([[np.cos(q[0]), np.cos(q[0] + q[1])], [0.0, np.cos(q[0] + q[1])]])


def test_adaptive_offset_solves_the_equilibrium_and_names_the_slips():
    q_rest, a_t = np.array([0.03, 0.07]), np.array([-1.2, -0.5])
    Y = _gravity_regressor(q_rest)
    right = np.linalg.solve(K_P_TWO_LINK, Y @ a_t)
    assert check.adaptive_offset(right, q_rest, a_t, K_P_TWO_LINK)
    assert check.adaptive_offset(right, q_rest, a_t, [30.0, 20.0]), "a diagonal will do"
    transposed = check.adaptive_offset(np.linalg.solve(K_P_TWO_LINK, Y.T @ a_t), q_rest,
                                       a_t, K_P_TWO_LINK)
    assert not transposed and "transpose" in transposed.message
    torque = check.adaptive_offset(Y @ a_t, q_rest, a_t, K_P_TWO_LINK)
    assert not torque and "solve K_P" in torque.message
    flipped = check.adaptive_offset(-right, q_rest, a_t, K_P_TWO_LINK)
    assert not flipped and "opposite sign" in flipped.message
    assert "no answer yet" in check.adaptive_offset(None, q_rest, a_t, K_P_TWO_LINK).message


def test_tracking_convergence_picks_what_dV_dt_vanishes_on():
    assert check.tracking_convergence("b")
    assert not check.tracking_convergence("c")
    assert "persistent excitation" in check.tracking_convergence("c").message
    assert "no answer yet" in check.tracking_convergence(None).message


# ------------------------------------------------------------- the payload chapter

def test_regressor_at_rest_is_minus_J_p_transposed_g():
    q = robot.Q_READY
    J_p = kinematics.jacobian(q)[:3]
    assert check.regressor_at_rest(-J_p.T @ robot.GRAVITY, q)
    flipped = check.regressor_at_rest(J_p.T @ robot.GRAVITY, q)
    assert not flipped and "opposite sign" in flipped.message
    rows = check.regressor_at_rest(np.zeros(3), q)
    assert not rows and "linear (first three) rows" in rows.message
    assert "no answer yet" in check.regressor_at_rest(None, q).message


def test_computed_torque_offset_needs_the_mass_matrix(model):
    q = robot.Q_READY
    Y = control.point_mass_regressor(q, ZERO, ZERO, ZERO)
    right = -np.linalg.solve(model.mass_matrix(q), 2.0 * Y) / 400.0
    assert check.computed_torque_offset(right, q, 2.0, 400.0)
    no_inertia = check.computed_torque_offset(-2.0 * Y / 400.0, q, 2.0, 400.0)
    assert not no_inertia and "mass matrix" in no_inertia.message
    per_kilogram = check.computed_torque_offset(right / 2.0, q, 2.0, 400.0)
    assert not per_kilogram
    assert "no answer yet" in check.computed_torque_offset(None, q, 2.0, 400.0).message


def test_damping_eigenvalue_names_a_missing_period(model):
    q, dt = robot.Q_READY, 1e-3
    rates = np.linalg.eigvals(np.linalg.solve(model.mass_matrix(q), np.diag(K_D_CONSTANT)))
    right = dt * rates.real.max()
    assert check.damping_eigenvalue(right, q, K_D_CONSTANT, dt)
    no_dt = check.damping_eigenvalue(right / dt, q, K_D_CONSTANT, dt)
    assert not no_dt and "period Δt" in no_dt.message
    assert "no answer yet" in check.damping_eigenvalue(None, q, K_D_CONSTANT, dt).message


def test_first_moment_gain_limit_names_the_factor_of_two(model):
    from pandalab.dynamics import RigidPayload

    q, dt = robot.Q_READY, 1e-3
    Y_h = RigidPayload().regressor(q, ZERO, ZERO, ZERO)[:, 1:4]
    largest = np.linalg.eigvalsh(Y_h.T @ np.linalg.solve(30.0 * model.mass_matrix(q), Y_h)).max()
    assert check.first_moment_gain_limit(2.0 / (dt * largest), q, 30.0, dt)
    half = check.first_moment_gain_limit(1.0 / (dt * largest), q, 30.0, dt)
    assert not half and "not 1" in half.message
    no_dt = check.first_moment_gain_limit(2.0 / largest, q, 30.0, dt)
    assert not no_dt and "period" in no_dt.message
    assert "no answer yet" in check.first_moment_gain_limit(None, q, 30.0, dt).message


@pytest.mark.parametrize("checker, right", [(check.noisy_adaptation_gain, "b"),
                                            (check.off_centre_grip, "c")])
def test_why_exercises_explain_every_option(checker, right):
    assert checker(right)
    assert checker(f" {right.upper()} ")
    for wrong in sorted({"a", "b", "c", "d"} - {right}):
        result = checker(wrong)
        assert not result and len(result.message) > 40, (wrong, result.message)
    assert "one of" in checker("e").message
    assert "no answer yet" in checker(None).message
