"""The tare of the joint torque sensors (pandalab.weighing)."""

import numpy as np
import pytest
from conftest import random_configurations

from pandalab import kinematics, robot, weighing
from pandalab.dynamics import PandaModel, RigidPayload, rigid_payload_parameters

ZERO = np.zeros(7)


@pytest.fixture(scope="module")
def model():
    with PandaModel() as m:
        yield m


def _held(model, q, mass, centre):
    """Torque sensors at rest, ``q``: the arm and a rigid box at ``centre`` (grasp frame)."""
    box = RigidPayload().regressor(q, ZERO, ZERO, ZERO) @ rigid_payload_parameters(mass, centre)
    return model.gravity(q) + box


def test_a_box_off_its_grasp_point_is_weighed_with_its_moment(model, rng):
    """The tare's mass is the box's, and its moment is h x m g, from the rigid-body
    regressor of pandalab.dynamics (an independent model of the same load)."""
    centre = np.array([0.03, -0.01, 0.02])
    for q in random_configurations(rng, 5, margin=0.3):
        q_loaded = q + rng.normal(0.0, 1e-3, 7)       # nearly the same configuration
        empty = weighing.StaticLoad(q, model.gravity(q), 1)
        loaded = weighing.StaticLoad(q_loaded, _held(model, q_loaded, 0.1, centre), 1)
        result = weighing.tare(loaded, empty, model)
        R = kinematics.fk(q_loaded)[:3, :3]
        assert result.mass == pytest.approx(0.1, rel=1e-6)
        np.testing.assert_allclose(result.moment, np.cross(R @ centre, 0.1 * robot.GRAVITY),
                                   atol=1e-6)
        assert result.residual < 1e-6


def test_what_the_model_gets_wrong_at_both_configurations_cancels(model, rng):
    """A gravity model off by a whole 0.5 kg at the hand weighs the 0.1 kg box to 1 %:
    only its change over the two configurations' 1 mrad difference enters."""
    class Biased:
        def gravity(self, q):
            return model.gravity(q) + weighing.wrench_regressor(q) @ [0.5, 0.0, 0.0, 0.0]

    q = random_configurations(rng, 1, margin=0.3)[0]
    q_loaded = q + rng.normal(0.0, 1e-3, 7)       # nearly the same configuration
    empty = weighing.StaticLoad(q, model.gravity(q), 1)
    loaded = weighing.StaticLoad(q_loaded, _held(model, q_loaded, 0.1, ZERO[:3]), 1)
    assert weighing.tare(loaded, empty, Biased()).mass == pytest.approx(0.1, rel=0.01)


def test_a_grip_moment_about_the_vertical_is_not_read_as_mass(model, rng):
    q = random_configurations(rng, 1, margin=0.3)[0]
    twist = weighing.wrench_regressor(q) @ [0.0, 0.0, 0.0, 0.03]
    empty = weighing.StaticLoad(q, model.gravity(q), 1)
    loaded = weighing.StaticLoad(q, _held(model, q, 0.1, ZERO[:3]) + twist, 1)
    result = weighing.tare(loaded, empty, model)
    assert result.mass == pytest.approx(0.1, rel=1e-6)
    assert result.moment[2] == pytest.approx(0.03, rel=1e-6)


def test_the_window_removes_the_tremor_s_inertial_torque(model, rng):
    """An arm trembling at rest, q = q0 + a sin(w t): its sensors read M ddq on top of
    G. The Hann window's mean leaves a tenth of what the plain mean keeps, or less."""
    q0 = random_configurations(rng, 1, margin=0.3)[0]
    t = np.arange(500) * 1e-3
    a, w = 1e-4, 2 * np.pi * 7.3
    q = q0 + a * np.sin(w * t)[:, None]
    ddq = -a * w**2 * np.sin(w * t)[:, None] * np.ones(7)
    M = model.mass_matrix(q0)
    tau = model.gravity(q0) + ddq @ M.T
    windowed = weighing.static_load(q, tau).tau_J - model.gravity(q0)
    plain = tau.mean(axis=0) - model.gravity(q0)
    assert np.abs(windowed).max() < 0.1 * np.abs(plain).max()


@pytest.mark.parametrize(("q", "tau", "match"), [
    (np.zeros((10, 6)), np.zeros((10, 6)), r"shape \(K, 7\), got \(10, 6\)"),
    (np.zeros((10, 7)), np.zeros((9, 7)), r"got \(10, 7\) and \(9, 7\)"),
    (np.zeros((2, 7)), np.zeros((2, 7)), r"the number of readings"),
])
def test_bad_readings_are_named(q, tau, match):
    with pytest.raises(ValueError, match=match):
        weighing.static_load(q, tau)
