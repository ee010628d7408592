import numpy as np
import pytest
from conftest import random_configurations

from pandalab import SimulationClosedError, robot
from pandalab.dynamics import PandaModel
from pandalab.sim import PandaSim


@pytest.fixture(scope="module")
def model():
    with PandaModel() as m:
        yield m


def random_states(rng, n):
    qs = random_configurations(rng, n)
    return qs, rng.uniform(-1.5, 1.5, (n, 7)), rng.uniform(-3, 3, (n, 7))


def test_mass_matrix_is_symmetric_positive_definite(model, rng):
    for q in random_configurations(rng, 50):
        M = model.mass_matrix(q)
        assert M.shape == (7, 7)
        np.testing.assert_allclose(M, M.T, atol=1e-12)
        assert np.linalg.eigvalsh(M)[0] > 1e-4


def test_mdot_minus_2c_is_skew_symmetric(model, rng):
    h = 1e-6
    for q, dq, _ in zip(*random_states(rng, 20), strict=True):
        # dM/dt along the motion, by a central difference of M(q + t dq).
        M_dot = (model.mass_matrix(q + h * dq) - model.mass_matrix(q - h * dq)) / (2 * h)
        S = M_dot - 2 * model.coriolis(q, dq)
        assert np.max(np.abs(S + S.T)) < 1e-6


def test_equation_of_motion_matches_inverse_dynamics(model, rng):
    for q, dq, ddq in zip(*random_states(rng, 20), strict=True):
        lhs = model.mass_matrix(q) @ ddq + model.coriolis(q, dq) @ dq + model.gravity(q)
        np.testing.assert_allclose(lhs, model.inverse_dynamics(q, dq, ddq), rtol=0, atol=1e-8)


def test_christoffel_symbols_are_symmetric_and_match_the_mass_matrix(model, rng):
    q = random_configurations(rng, 1)[0]
    gamma = model.christoffel(q)
    np.testing.assert_allclose(gamma, gamma.transpose(0, 2, 1), atol=1e-12)
    h = 1e-6
    dM = np.stack([(model.mass_matrix(q + h * e) - model.mass_matrix(q - h * e)) / (2 * h)
                   for e in np.eye(7)], axis=-1)  # dM[i, j, k] = dM_ij / dq_k
    expected = 0.5 * (dM + dM.transpose(0, 2, 1) - dM.transpose(2, 0, 1))
    np.testing.assert_allclose(gamma, expected, atol=1e-6)


def test_one_sim_step_reproduces_the_commanded_acceleration(model, rng):
    """The model is the simulator's: one step under its torque gives its acceleration."""
    worst = 0.0
    with PandaSim(table=False) as sim:
        for q, dq, ddq in zip(*random_states(rng, 30), strict=True):
            sim.reset(q, dq)
            sim.step(model.inverse_dynamics(q, dq, ddq))
            worst = max(worst, np.max(np.abs((sim.dq - dq) / sim.dt - ddq)))
    assert worst < 1e-6


def test_forward_dynamics_inverts_inverse_dynamics(model, rng):
    for q, dq, ddq in zip(*random_states(rng, 10), strict=True):
        tau = model.inverse_dynamics(q, dq, ddq)
        np.testing.assert_allclose(model.forward_dynamics(q, dq, tau), ddq, atol=1e-9)


def test_coriolis_vector_equals_matrix_times_velocity(model, rng):
    q, dq, _ = random_states(rng, 1)
    np.testing.assert_allclose(model.coriolis_vector(q[0], dq[0]),
                               model.coriolis(q[0], dq[0]) @ dq[0], atol=1e-10)


def test_point_payload_adds_its_weight_through_the_jacobian(model, rng):
    """G with a point mass m at the grasp point is G + m J_p^T (-g)."""
    from pandalab import kinematics

    m = 2.0
    with PandaModel(payload_mass=m) as loaded:
        for q in random_configurations(rng, 10):
            J_p = kinematics.jacobian(q)[:3]
            expected = model.gravity(q) - m * J_p.T @ robot.GRAVITY
            np.testing.assert_allclose(loaded.gravity(q), expected, atol=1e-9)
            dM = loaded.mass_matrix(q) - model.mass_matrix(q)
            np.testing.assert_allclose(dM, m * J_p.T @ J_p, atol=1e-9)


def test_gravity_is_nonzero_and_at_the_expected_scale(model):
    G = model.gravity(robot.Q_READY)
    assert np.abs(G[1]) > 1.0  # the shoulder holds the arm up
    assert G[0] == pytest.approx(0.0, abs=1e-9)  # joint 1 axis is vertical


@pytest.mark.parametrize("bad, match", [
    (np.zeros(6), r"q must have shape \(7,\)"),
    (np.full(7, np.nan), r"q\[0\] = nan is not finite"),
    (np.r_[robot.Q_READY[:3], 0.5, robot.Q_READY[4:]], r"q\[3\] = 0.5000 rad is outside"),
])
def test_bad_configurations_are_rejected(model, bad, match):
    with pytest.raises(ValueError, match=match):
        model.mass_matrix(bad)


def test_payload_above_rating_is_rejected():
    with pytest.raises(ValueError, match=r"payload_mass = 4.0 is outside \[0, 3.0\]"):
        PandaModel(payload_mass=4.0)


def test_closed_model_refuses_queries():
    m = PandaModel()
    m.close()
    with pytest.raises(SimulationClosedError, match="closed"):
        m.gravity(robot.Q_READY)


def test_reference_torque_is_m_ddq_r_plus_c_dq_r_plus_g(model, rng):
    for q, dq, ddq_r in zip(*random_states(rng, 10), strict=True):
        dq_r = rng.uniform(-1.5, 1.5, 7)
        expected = (model.mass_matrix(q) @ ddq_r + model.coriolis(q, dq) @ dq_r
                    + model.gravity(q))
        np.testing.assert_allclose(model.reference_torque(q, dq, dq_r, ddq_r), expected,
                                   atol=1e-10)


def test_payload_regressor_is_the_torque_of_one_kilogram(rng):
    with PandaModel() as bare, PandaModel(payload_mass=2.0) as loaded:
        for q, dq, ddq in zip(*random_states(rng, 5), strict=True):
            Y = bare.payload_regressor(q, dq, dq, ddq)
            np.testing.assert_allclose(bare.inverse_dynamics(q, dq, ddq) + 2.0 * Y,
                                       loaded.inverse_dynamics(q, dq, ddq), atol=1e-9)
            # The same from the loaded model: the arm's own terms cancel.
            np.testing.assert_allclose(loaded.payload_regressor(q, dq, dq, ddq), Y, atol=1e-9)


def test_adaptive_terms_are_the_reference_torque_and_the_payload_regressor(model, rng):
    q = random_configurations(rng, 1)[0]
    dq, dq_r, ddq_r = rng.uniform(-1, 1, (3, 7))
    reference, Y = model.adaptive_terms(q, dq, dq_r, ddq_r)
    np.testing.assert_allclose(reference, model.reference_torque(q, dq, dq_r, ddq_r), atol=1e-12)
    np.testing.assert_allclose(Y, model.payload_regressor(q, dq, dq_r, ddq_r), atol=1e-12)
