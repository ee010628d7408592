"""The Modeling part's checkers: the right answer passes, a typical slip is named, and
``None`` says there is no answer yet. (kinetic_energy, heaviest_gravity_joint and
payload_gravity are also tested in tests/test_check.py.)"""

import numpy as np
import pytest
import sympy as sp

from pandalab import check, robot, symbolic
from pandalab.dynamics import PandaModel

PENDULUM = dict(m1=0.8, l1=0.6, r1=0.3, I1=0.01, g=9.81)
Q_TWO = np.array([0.4, -1.1])


def _gravity_by_hand(p, q):
    c1, c12 = np.cos(q[0]), np.cos(q.sum())
    return p["g"] * np.array([(p["m1"] * p["r1"] + p["m2"] * p["l1"]) * c1
                              + p["m2"] * p["r2"] * c12, p["m2"] * p["r2"] * c12])


@pytest.mark.parametrize("checker", ["kinetic_energy", "heaviest_gravity_joint",
                                     "payload_gravity", "hidden_damping",
                                     "pendulum_inertia", "two_link_gravity",
                                     "base_parameter_count", "christoffel_skew_symmetry"])
def test_every_checker_is_registered_and_documented(checker):
    assert checker in check.modeling.__all__ and checker in check.__all__
    assert check.EXERCISES[checker] in ("compute", "why")
    assert "Exercise" in getattr(check, checker).__doc__


def test_the_why_exercises_are_registered_as_why():
    assert check.EXERCISES["hidden_damping"] == "why"
    assert check.EXERCISES["christoffel_skew_symmetry"] == "why"


# ------------------------------------------------------------- the Panda in PyBullet

def test_no_answer_yet_for_the_panda_exercises():
    dq = np.full(7, 0.1)
    for result in (check.kinetic_energy(None, robot.Q_READY, dq),
                   check.heaviest_gravity_joint(None),
                   check.payload_gravity(None, robot.Q_READY, 1.5),
                   check.hidden_damping(None)):
        assert not result and "no answer yet" in result.message


def test_kinetic_energy_names_a_sign_slip():
    dq = np.linspace(-0.5, 0.5, 7)
    with PandaModel() as model:
        energy = 0.5 * dq @ model.mass_matrix(robot.Q_READY) @ dq
    assert check.kinetic_energy(energy, robot.Q_READY, dq)
    assert "opposite sign" in check.kinetic_energy(-energy, robot.Q_READY, dq).message


def test_heaviest_gravity_joint_refuses_a_float():
    assert "from 1 to 7" in check.heaviest_gravity_joint(2.5).message


def test_hidden_damping_explains_each_option():
    assert check.hidden_damping("b") and check.hidden_damping(" B ")
    assert "depends on q only" in check.hidden_damping("a").message
    assert "only removes energy" in check.hidden_damping("c").message
    assert "know nothing of the simulator" in check.hidden_damping("d").message
    assert not check.hidden_damping("d")
    assert "one of 'a', 'b', 'c', 'd'" in check.hidden_damping("e").message


# -------------------------------------------------------- Euler-Lagrange with sympy

def test_pendulum_inertia_passes_the_parallel_axis_answer_and_names_slips():
    p = PENDULUM
    right = p["I1"] + p["m1"] * p["r1"] ** 2
    assert check.pendulum_inertia(right, p)
    assert "no answer yet" in check.pendulum_inertia(None, p).message
    assert "parallel-axis" in check.pendulum_inertia(p["I1"], p).message
    assert "add I1" in check.pendulum_inertia(p["m1"] * p["r1"] ** 2, p).message
    assert "not at the link's length" in check.pendulum_inertia(
        p["I1"] + p["m1"] * p["l1"] ** 2, p).message
    assert "factor 1/2" in check.pendulum_inertia(2 * right, p).message


def test_pendulum_inertia_says_which_parameter_is_missing():
    with pytest.raises(ValueError, match="missing.*I1"):
        check.pendulum_inertia(0.1, dict(m1=1.0, l1=1.0, r1=0.5, g=9.81))


def test_two_link_gravity_passes_the_closed_form_and_names_slips():
    p = symbolic.TWO_LINK_PARAMS
    right = _gravity_by_hand(p, Q_TWO)
    assert check.two_link_gravity(right, p, Q_TWO)
    assert "no answer yet" in check.two_link_gravity(None, p, Q_TWO).message
    assert "opposite sign" in check.two_link_gravity(-right, p, Q_TWO).message
    no_elbow = right - p["g"] * np.array([p["m2"] * p["l1"] * np.cos(Q_TWO[0]), 0.0])
    assert "m2 l1 cos q1" in check.two_link_gravity(no_elbow, p, Q_TWO).message
    assert "shape (2,)" in check.two_link_gravity(right[:1], p, Q_TWO).message


def test_two_link_gravity_names_sines_for_cosines():
    p = symbolic.TWO_LINK_PARAMS
    s1, s12 = np.sin(Q_TWO[0]), np.sin(Q_TWO.sum())
    sines = p["g"] * np.array([(p["m1"] * p["r1"] + p["m2"] * p["l1"]) * s1
                               + p["m2"] * p["r2"] * s12, p["m2"] * p["r2"] * s12])
    assert "not sin" in check.two_link_gravity(sines, p, Q_TWO).message


@pytest.mark.parametrize("n", [1, 2, 3])
def test_base_parameter_count_follows_the_regressor(n):
    expected = n + n * (n - 1) // 2 + n
    assert expected == len(symbolic.regressor(symbolic.planar_arm(n))[1])
    assert check.base_parameter_count(expected, n)
    assert not check.base_parameter_count(expected + 1, n)


def test_base_parameter_count_names_typical_slips():
    assert "no answer yet" in check.base_parameter_count(None, 3).message
    assert "neighbouring links" in check.base_parameter_count(8, 3).message
    assert "m, l, r and I" in check.base_parameter_count(12, 3).message
    assert "too few" in check.base_parameter_count(6, 3).message
    assert "an int" in check.base_parameter_count(9.0, 3).message


def test_christoffel_skew_symmetry_explains_each_option():
    assert check.christoffel_skew_symmetry("c")
    assert not check.christoffel_skew_symmetry("b")
    assert "every factorisation" in check.christoffel_skew_symmetry("b").message
    assert "same C′q̇" in check.christoffel_skew_symmetry("a").message
    assert "neither C is symmetric" in check.christoffel_skew_symmetry("d").message


def test_the_christoffel_options_state_true_facts():
    # The explanations of options (b), (c) and (d), on the two-link arm and the page's C'.
    arm = symbolic.planar_arm(2)
    q1, q2 = arm.q
    dq1, dq2 = arm.dq
    h = arm.m[1] * arm.l[0] * arm.r[1] * sp.sin(q2)
    C_other = sp.Matrix([[-2 * h * dq2, -h * dq2], [h * dq1, 0]])
    M_dot = symbolic.mass_matrix_derivative(arm.M, arm.q, arm.dq)
    S_other = M_dot - 2 * C_other
    assert all(symbolic.is_zero(e) for e in C_other * arm.dq - arm.C * arm.dq)
    # (b): the quadratic form in dq vanishes for C' too ...
    assert symbolic.is_zero((arm.dq.T * S_other * arm.dq)[0, 0])
    # (c): ... but not in another vector s, where the Christoffel C still gives zero.
    s = sp.Matrix(sp.symbols("s1 s2", real=True))
    assert not symbolic.is_zero((s.T * S_other * s)[0, 0])
    assert symbolic.is_zero((s.T * (M_dot - 2 * arm.C) * s)[0, 0])
    # (d): the Christoffel C is not symmetric.
    assert not symbolic.is_zero(arm.C[0, 1] - arm.C[1, 0])
    expected = sp.Matrix([[-h * dq2, -h * (dq1 + dq2)], [h * dq1, 0]])
    assert all(symbolic.is_zero(e) for e in arm.C - expected)
