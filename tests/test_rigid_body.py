"""The Pinocchio models (pandalab.rigid_body) are the simulator's: PyBullet's own
inverse dynamics and mass matrix on the same URDF give the same numbers."""

import numpy as np
import pinocchio as pin
import pybullet as p
import pytest
from conftest import random_configurations

from pandalab import rigid_body, robot
from pandalab.dynamics import PandaModel

GRASP_LINK = 11   # panda_grasptarget in PyBullet's link order


def bullet_body(payload_mass: float):
    c = p.connect(p.DIRECT)
    p.setGravity(*robot.GRAVITY, physicsClientId=c)
    body = p.loadURDF(str(robot.urdf_path()), useFixedBase=True,
                      flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c)
    if payload_mass > 0:   # a point mass at the grasp point, as in PandaSim.set_payload
        p.changeDynamics(body, GRASP_LINK, mass=payload_mass,
                         localInertiaDiagonal=[0.0, 0.0, 0.0], physicsClientId=c)
    return c, body


@pytest.mark.parametrize("payload_mass, opening", [(0.0, 0.04), (2.0, 0.04), (0.7, 0.01)])
def test_panda_model_is_pybullets_inverse_dynamics_and_mass_matrix(rng, payload_mass,
                                                                   opening):
    c, body = bullet_body(payload_mass)
    try:
        with PandaModel(payload_mass, opening) as model:
            for q in random_configurations(rng, 20):
                dq, ddq = rng.uniform(-2, 2, (2, 7))
                q9, f9 = [*q.tolist(), opening, opening], [*dq.tolist(), 0.0, 0.0]
                a9 = [*ddq.tolist(), 0.0, 0.0]
                tau = p.calculateInverseDynamics(body, q9, f9, a9, physicsClientId=c)[:7]
                M = np.array(p.calculateMassMatrix(body, q9, physicsClientId=c))[:7, :7]
                # Bullet's own queries round to about 1e-10 N m.
                np.testing.assert_allclose(model.inverse_dynamics(q, dq, ddq), tau,
                                           rtol=0, atol=1e-8)
                np.testing.assert_allclose(model.mass_matrix(q), M, rtol=0, atol=1e-8)
    finally:
        p.disconnect(physicsClientId=c)


def test_the_arm_model_has_seven_joints_and_every_frame():
    model = rigid_body.arm_model()
    assert model.nq == model.nv == robot.N_JOINTS
    assert [model.names[j] for j in range(1, model.njoints)] == list(robot.JOINT_NAMES)
    for name in rigid_body.FRAME_NAMES.values():
        assert model.existFrame(name), name
    np.testing.assert_array_equal(model.gravity.linear, robot.GRAVITY)


def test_a_point_mass_adds_its_weight_and_nothing_else(rng):
    arm = rigid_body.arm_model()
    hand_mass = arm.inertias[robot.N_JOINTS].mass
    loaded = rigid_body.with_point_mass(arm, 1.5)
    alone = rigid_body.point_mass_only(arm, 1.5)
    grasp = rigid_body.frame_id(arm, "grasp")
    data = [m.createData() for m in (arm, loaded, alone)]
    for q in random_configurations(rng, 5):
        dq, ddq = rng.uniform(-2, 2, (2, 7))
        tau = [pin.rnea(m, d, q, dq, ddq) for m, d in zip((arm, loaded, alone), data,
                                                             strict=True)]
        np.testing.assert_allclose(tau[1], tau[0] + tau[2], rtol=0, atol=1e-10)
        # The point mass alone: m J_p^T (a_p - g), a_p = J_p ddq + dJ_p dq.
        pin.computeJointJacobiansTimeVariation(arm, data[0], q, dq)
        pin.updateFramePlacements(arm, data[0])
        J = pin.getFrameJacobian(arm, data[0], grasp, pin.LOCAL_WORLD_ALIGNED)[:3]
        dJ = pin.getFrameJacobianTimeVariation(arm, data[0], grasp, pin.LOCAL_WORLD_ALIGNED)[:3]
        expected = 1.5 * J.T @ (J @ ddq + dJ @ dq - robot.GRAVITY)
        np.testing.assert_allclose(tau[2], expected, rtol=0, atol=1e-10)
    # The copies leave the cached arm model as it was (exactly: nothing was computed).
    assert arm.inertias[robot.N_JOINTS].mass == hand_mass
    assert loaded.inertias[robot.N_JOINTS].mass == pytest.approx(hand_mass + 1.5, abs=1e-12)
