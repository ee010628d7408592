"""The rigid payload: its ten-parameter regressor and the adaptive law on it."""

import numpy as np
import pinocchio as pin
import pytest
from conftest import random_configurations

from pandalab import control, rigid_body, robot, trajectory
from pandalab.dynamics import (
    RIGID_PAYLOAD_PARAMETERS,
    PandaModel,
    PointMassPayload,
    RigidPayload,
    rigid_payload_parameters,
)
from pandalab.sim import GRASP_LINK, PandaSim

Q0 = robot.Q_READY
LONG_BOX = (0.12, 0.04, 0.08)         # [m], gripped 3 cm from its centre along the hand's x


@pytest.fixture(scope="module")
def payload():
    return RigidPayload()


def _loaded(theta_body: pin.Inertia) -> tuple[pin.Model, pin.Model]:
    """The arm model, and a copy that carries ``theta_body`` (grasp frame) in the hand."""
    arm = rigid_body.arm_model()
    grasp = arm.frames[rigid_body.frame_id(arm, "grasp")]
    loaded = pin.Model(arm)
    loaded.inertias[grasp.parentJoint] = (loaded.inertias[grasp.parentJoint]
                                          + grasp.placement.act(theta_body))
    return arm, loaded


def test_the_regressor_times_the_parameters_is_what_the_body_adds(payload, rng):
    centre, inertia = np.array([0.03, -0.01, 0.02]), np.diag([1e-3, 2e-3, 3e-3])
    theta = rigid_payload_parameters(0.5, centre, inertia)
    arm, loaded = _loaded(pin.Inertia(0.5, centre, inertia))
    arm_data, loaded_data = arm.createData(), loaded.createData()
    for q in random_configurations(rng, 5):
        dq, ddq = rng.standard_normal(7), rng.standard_normal(7)
        added = pin.rnea(loaded, loaded_data, q, dq, ddq) - pin.rnea(arm, arm_data, q, dq, ddq)
        np.testing.assert_allclose(payload.regressor(q, dq, dq, ddq) @ theta, added,
                                   rtol=0, atol=1e-12 * max(1.0, np.abs(added).max()))


def test_the_mass_column_is_the_point_mass_regressor(payload, rng):
    point = PointMassPayload()
    for q in random_configurations(rng, 5):
        dq, dq_r, ddq_r = rng.standard_normal((3, 7))
        np.testing.assert_allclose(payload.regressor(q, dq, dq_r, ddq_r)[:, 0],
                                   point.regressor(q, dq, dq_r, ddq_r), rtol=0, atol=1e-12)


def test_the_velocity_terms_are_symmetric_in_the_two_velocities(payload, rng):
    q, a, b = Q0, rng.standard_normal(7), rng.standard_normal(7)
    zero = np.zeros(7)
    np.testing.assert_allclose(payload.regressor(q, a, b, zero), payload.regressor(q, b, a, zero),
                               rtol=0, atol=1e-12)


def test_parameters_of_a_point_mass_off_the_grasp_point():
    theta = rigid_payload_parameters(2.0, [0.0, 0.03, 0.0])
    np.testing.assert_allclose(theta, [2.0, 0.0, 0.06, 0.0, 0.0018, 0.0, 0.0, 0.0, 0.0, 0.0018],
                               rtol=0, atol=1e-15)


@pytest.mark.parametrize(("kwargs", "match"), [
    (dict(mass=-1.0), "mass"),
    (dict(mass=1.0, centre=[0.0, 0.0]), "centre"),
    (dict(mass=1.0, inertia=np.eye(2)), r"inertia must be a finite \(3, 3\) array"),
])
def test_bad_payload_parameters_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        rigid_payload_parameters(**kwargs)


@pytest.mark.parametrize(("parameters", "match"), [
    (("h_x",), "must start with 'm'"),
    (("m", "h_z", "h_x"), "follow the order"),
    (("m", "mass"), r"\['mass'\] are not among"),
])
def test_the_controller_refuses_parameters_it_cannot_adapt(parameters, match):
    with PandaModel() as model, pytest.raises(ValueError, match=match):
        control.RigidPayloadController(model, 1e-3, parameters=parameters)


def test_a_negative_gain_is_refused_by_name():
    with PandaModel() as model, pytest.raises(ValueError, match="gamma for h_y"):
        control.RigidPayloadController(model, 1e-3, gamma=[5.0, 0.3, -0.3, 0.3])


def test_a_gain_per_parameter_or_one_for_all():
    with PandaModel() as model:
        ctrl = control.RigidPayloadController(model, 1e-3, gamma=2.0)
        np.testing.assert_array_equal(ctrl.Gamma, 2.0)        # exact: copied
        defaults = control.RigidPayloadController(model, 1e-3)
        assert defaults.Gamma.tolist() == [5.0, 0.3, 0.3, 0.3]
        with pytest.raises(ValueError, match=r"one entry per parameter \(4\), got shape \(3,\)"):
            control.RigidPayloadController(model, 1e-3, gamma=[5.0, 0.3, 0.3])


def test_the_mass_alone_is_the_point_mass_law(rng):
    """With the mass as its only parameter the law is AdaptiveController's, step by step."""
    with PandaModel() as model:
        point = control.AdaptiveController(model, 1e-3, gamma=20.0)
        rigid = control.RigidPayloadController(model, 1e-3, parameters=("m",), gamma=20.0)
        for q in random_configurations(rng, 20):
            state = (q, *rng.standard_normal((4, 7)))
            np.testing.assert_allclose(rigid.command(*state), point.command(*state),
                                       rtol=0, atol=1e-10)
            assert rigid.m_hat == pytest.approx(point.m_hat, abs=1e-12)
        assert rigid.m_average == pytest.approx(point.m_average, abs=1e-12)


def test_lyapunov_function_of_the_rigid_law_falls_on_a_point_mass():
    """An exact model and a point mass, a rigid payload with h = 0: V falls a hundredfold
    and never rises beyond the discretisation."""
    motion = trajectory.time_parameterize([Q0, Q0 + np.array([0.6, 0.4, -0.5, 0.5, 0.6,
                                                              -0.4, 0.8]), Q0], scale=0.7)
    with (PandaModel() as model, PandaModel(payload_mass=2.0) as truth,
          PandaSim(table=False) as sim):
        sim.set_payload(2.0)
        sim.reset(Q0)
        ctrl = control.RigidPayloadController(model, sim.dt)
        log = control.run(sim, ctrl, motion, duration=motion.duration + 0.5, truth=truth,
                          true_mass=2.0)
    assert log.V[-1] < 1e-2 * log.V[0]
    assert np.diff(log.V).max() < 1e-3 * log.V[0]
    # The mass, and the centre across the hand's axis; along the axis (z) an offset is
    # a shift along gravity whenever the hand points down, and this motion excites it
    # only weakly: V falls without it.
    assert abs(ctrl.m_hat - 2.0) < 0.01 and np.abs(ctrl.centre_estimate[:2]).max() < 0.002


def _carry_off_centre(make):
    """Grip the long box 3 cm off its centre, lift and carry it: (controller, log,
    the box's centre in the grasp frame when gripped [m])."""
    start = robot.Q_READY
    end = start + np.array([0.8, 0.2, 0.0, 0.3, 0.0, -0.2, 0.0])
    motion = trajectory.time_parameterize([start, end, start], scale=0.5)
    with PandaSim() as sim, PandaModel(finger_opening=0.02) as arm:
        sim.reset(start, fingers=0.02)
        grasp = sim.link_pose(GRASP_LINK)
        box_centre = grasp[:3, 3] + grasp[:3, 0] * 0.03          # 3 cm along the hand's x
        box = sim.add_object(box_centre, 1.0, size=LONG_BOX)
        sim.close_gripper()
        controller = make(arm)
        control.run(sim, controller, trajectory.time_parameterize([start, start]),
                    duration=0.3)
        centre = (np.linalg.inv(sim.link_pose(GRASP_LINK))
                  @ np.r_[sim.object_pose(box)[0], 1.0])[:3]
        log = control.run(sim, controller, motion, duration=motion.duration + 0.5)
    return controller, log, centre


def test_the_rigid_law_finds_an_off_centre_box_the_point_mass_cannot():
    point, point_log, _ = _carry_off_centre(
        lambda arm: control.AdaptiveController(arm, 1e-3, gamma=20.0))
    rigid, rigid_log, centre = _carry_off_centre(
        lambda arm: control.RigidPayloadController(arm, 1e-3, gamma=[20.0, 0.3, 0.3, 0.3]))
    assert abs(centre[0] - 0.03) < 0.005                     # the grip is 3 cm off centre
    assert abs(point.m_hat - 1.0) > 0.05                       # the point mass: a compromise
    assert abs(rigid.m_hat - 1.0) < 0.01
    assert np.linalg.norm(rigid.theta_hat[1:] / rigid.m_hat - centre) < 0.005
    assert rigid_log.tracking_rms() < 0.5 * point_log.tracking_rms()


def test_the_parameter_names_are_pinocchios_order():
    assert RIGID_PAYLOAD_PARAMETERS[:4] == ("m", "h_x", "h_y", "h_z")
    inertia = pin.Inertia(1.0, np.zeros(3), np.diag([1.0, 2.0, 3.0]))
    params = dict(zip(RIGID_PAYLOAD_PARAMETERS, inertia.toDynamicParameters(), strict=True))
    assert (params["I_xx"], params["I_yy"], params["I_zz"]) == (1.0, 2.0, 3.0)
