"""Forward kinematics, Jacobians and pose helpers against PyBullet and finite differences."""

import xml.etree.ElementTree as ET

import numpy as np
import pybullet as p
import pytest
from conftest import random_configurations

from pandalab import kinematics, robot
from pandalab.errors import IKError

# PyBullet link index of every URDF link frame in kinematics.LINK_FRAMES.
BULLET_LINK = {"link1": 0, "link2": 1, "link3": 2, "link4": 3, "link5": 4, "link6": 5,
               "link7": 6, "flange": 7, "hand": 8, "grasp": 11}
ARM_FRAMES = ("link2", "link4", "link7", "flange", "hand", "grasp", "camera")


@pytest.fixture(scope="module")
def bullet():
    c = p.connect(p.DIRECT)
    body = p.loadURDF(str(robot.urdf_path()), useFixedBase=True,
                      flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c)
    yield c, body
    p.disconnect(physicsClientId=c)


def set_arm(bullet, q):
    c, body = bullet
    for j, qj in enumerate(q):
        p.resetJointState(body, j, float(qj), physicsClientId=c)


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def homogeneous(R=None, t=(0.0, 0.0, 0.0)):
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = t
    return T


def axis_angle(u, theta):
    """Rodrigues' formula, written independently of the module under test."""
    u = np.asarray(u, float) / np.linalg.norm(u)
    K = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K


def random_rotation(rng):
    return axis_angle(rng.normal(size=3), rng.uniform(0, np.pi))


# --------------------------------------------------------------------------- #
# The MDH table and the chain
# --------------------------------------------------------------------------- #

def test_mdh_transform_is_rotx_transx_rotz_transz(rng):
    for a, alpha, d, theta in rng.uniform(-2, 2, size=(20, 4)):
        expected = (homogeneous(rot_x(alpha)) @ homogeneous(t=(a, 0, 0))
                    @ homogeneous(rot_z(theta)) @ homogeneous(t=(0, 0, d)))
        np.testing.assert_allclose(kinematics.mdh_transform(a, alpha, d, theta), expected,
                                   atol=1e-15)


def test_mdh_table_reproduces_the_urdf_joint_origins():
    """Each row at theta = 0 is the <origin> of the matching URDF joint (pi/2 to 1e-11)."""
    joints = {j.get("name"): j for j in ET.parse(robot.urdf_path()).getroot().iter("joint")}
    names = [*robot.JOINT_NAMES, "panda_joint8", "panda_hand_joint", "panda_grasptarget_hand"]
    for name, (a, d, alpha, theta0) in zip(names, kinematics.MDH_TABLE, strict=True):
        origin = joints[name].find("origin")
        roll, pitch, yaw = (float(v) for v in origin.get("rpy").split())
        xyz = [float(v) for v in origin.get("xyz").split()]
        urdf = homogeneous(rot_z(yaw) @ rot_y(pitch) @ rot_x(roll), xyz)
        np.testing.assert_allclose(kinematics.mdh_transform(a, alpha, d, theta0), urdf,
                                   atol=1e-11, err_msg=name)
        if name in robot.JOINT_NAMES:  # the joint rotates about the new frame's z
            axis = [float(v) for v in joints[name].find("axis").get("xyz").split()]
            assert axis == [0.0, 0.0, 1.0], name


def test_link_poses_is_the_product_of_the_table_rows(rng):
    q = random_configurations(rng, 1)[0]
    T = np.eye(4)
    poses = kinematics.link_poses(q)
    assert poses.shape == (len(kinematics.LINK_FRAMES), 4, 4)
    theta = kinematics.MDH_TABLE[:, 3] + np.r_[q, np.zeros(3)]
    for k, ((a, d, alpha, _), th) in enumerate(zip(kinematics.MDH_TABLE, theta, strict=True)):
        T = T @ kinematics.mdh_transform(a, alpha, d, th)
        np.testing.assert_allclose(poses[k], T, atol=1e-14)
        # fk is Pinocchio on the URDF: the same chain, multiplied in another order.
        np.testing.assert_allclose(kinematics.fk(q, kinematics.LINK_FRAMES[k]), T, atol=1e-13)


def test_fk_matches_pybullet_link_frames(bullet, rng):
    c, body = bullet
    for q in random_configurations(rng, 50, margin=0.0):
        set_arm(bullet, q)
        poses = kinematics.link_poses(q)
        for k, frame in enumerate(kinematics.LINK_FRAMES):
            pos, quat = p.getLinkState(body, BULLET_LINK[frame], computeForwardKinematics=True,
                                       physicsClientId=c)[4:6]
            R_bullet = np.reshape(p.getMatrixFromQuaternion(quat), (3, 3))
            # getLinkState is single precision: ~3e-8 m, ~3e-7 in the rotation entries.
            np.testing.assert_allclose(poses[k, :3, 3], pos, atol=1e-6, err_msg=frame)
            np.testing.assert_allclose(poses[k, :3, :3], R_bullet, atol=1e-6, err_msg=frame)


def test_fk_default_is_the_grasp_point_and_camera_is_on_the_hand(rng):
    q = random_configurations(rng, 1)[0]
    np.testing.assert_array_equal(kinematics.fk(q), kinematics.fk(q, "grasp"))
    np.testing.assert_allclose(kinematics.fk(q, "camera"),
                               kinematics.fk(q, "hand") @ robot.T_HAND_CAMERA, atol=1e-14)
    T_hand, T_grasp = kinematics.fk(q, "hand"), kinematics.fk(q)
    np.testing.assert_allclose(T_grasp[:3, 3], T_hand[:3, 3] + robot.GRASP_OFFSET * T_hand[:3, 2],
                               atol=1e-14)


def test_fk_ready_pose_points_the_hand_down():
    T = kinematics.fk(robot.Q_READY)
    np.testing.assert_allclose(T[:3, 3], [0.30689, 0.0, 0.48528], atol=1e-5)
    np.testing.assert_allclose(T[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-12)


# --------------------------------------------------------------------------- #
# Jacobians
# --------------------------------------------------------------------------- #

def bullet_jacobian(bullet, q, link, point):
    """PyBullet's (6, 7) Jacobian of ``point`` given in the URDF frame of ``link``."""
    c, body = bullet
    # pybullet 3.2.7 takes localPosition in the URDF link frame, as its docstring says
    # (not the centre-of-mass frame of the Quickstart Guide): with the COM subtracted,
    # the hand cases below are off by 3 cm.
    zeros = [0.0] * 9
    lin, ang = p.calculateJacobian(body, link, [float(v) for v in point],
                                   [*map(float, q), 0.0, 0.0], zeros, zeros, physicsClientId=c)
    return np.vstack([np.array(lin)[:, :7], np.array(ang)[:, :7]])


@pytest.mark.parametrize("frame, link, point", [
    ("grasp", 11, [0.0, 0.0, 0.0]),
    ("grasp", 8, [0.0, 0.0, robot.GRASP_OFFSET]),      # same point, on the hand link
    ("flange", 7, [0.0, 0.0, 0.0]),
    ("link4", 3, [0.0, 0.0, 0.0]),                    # joints 5-7 do not move link4
    ("camera", 8, robot.T_HAND_CAMERA[:3, 3]),
])
def test_jacobian_matches_pybullet(bullet, rng, frame, link, point):
    for q in random_configurations(rng, 20, margin=0.0):
        set_arm(bullet, q)
        expected = bullet_jacobian(bullet, q, link, point)
        np.testing.assert_allclose(kinematics.jacobian(q, frame), expected, atol=1e-9)


def fd_jacobian(q, frame, h=1e-6):
    """Central differences of fk: positions, and the rotation vector of R(q+h) R(q-h)^T."""
    J = np.zeros((6, 7))
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = h
        Tp, Tm = kinematics.fk(q + dq, frame), kinematics.fk(q - dq, frame)
        J[:3, i] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
        J[3:, i] = kinematics.rotation_vector(Tp[:3, :3] @ Tm[:3, :3].T) / (2 * h)
    return J


@pytest.mark.parametrize("frame", ARM_FRAMES)
def test_jacobian_matches_finite_differences(rng, frame):
    for q in random_configurations(rng, 20, margin=1e-3):
        np.testing.assert_allclose(kinematics.jacobian(q, frame), fd_jacobian(q, frame),
                                   atol=1e-6)


@pytest.mark.parametrize("frame", ARM_FRAMES)
def test_jacobian_dot_matches_finite_differences(rng, frame):
    h = 1e-6
    for q in random_configurations(rng, 20, margin=1e-2):
        dq = rng.uniform(-2.0, 2.0, size=7)
        fd = (kinematics.jacobian(q + h * dq, frame)
              - kinematics.jacobian(q - h * dq, frame)) / (2 * h)
        np.testing.assert_allclose(kinematics.jacobian_dot(q, dq, frame), fd, atol=1e-6)


def test_jacobian_dot_gives_the_grasp_point_acceleration(rng):
    """a = J ddq + dJ dq along q(t) = q0 + dq t + ddq t^2 / 2, by second differences."""
    h = 1e-4
    q0 = random_configurations(rng, 1, margin=0.1)[0]
    dq, ddq = rng.uniform(-1, 1, size=7), rng.uniform(-1, 1, size=7)

    def position(t):
        return kinematics.fk(q0 + dq * t + ddq * t**2 / 2)[:3, 3]

    fd = (position(h) - 2 * position(0.0) + position(-h)) / h**2
    J, dJ = kinematics.jacobian(q0), kinematics.jacobian_dot(q0, dq)
    np.testing.assert_allclose(J[:3] @ ddq + dJ[:3] @ dq, fd, atol=1e-6)
    assert np.linalg.norm(dJ[:3] @ dq) > 1e-2  # the velocity-product term is not negligible


def test_link_jacobian_has_zero_columns_past_its_joint(rng):
    q = random_configurations(rng, 1)[0]
    J = kinematics.jacobian(q, "link3")
    np.testing.assert_array_equal(J[:, 3:], 0.0)     # exact: those columns are never written
    assert np.all(np.linalg.norm(J[3:, :3], axis=0) > 0.99)  # unit joint axes


# --------------------------------------------------------------------------- #
# Pose helpers
# --------------------------------------------------------------------------- #

def test_pose_error_is_zero_for_equal_poses(rng):
    T = kinematics.fk(random_configurations(rng, 1)[0])
    # R R^T is the identity only to rounding (exactly symmetric only if the BLAS kernel
    # sums (i, j) and (j, i) alike): zero to ~1e-16, not necessarily exactly.
    np.testing.assert_allclose(kinematics.pose_error(T, T), np.zeros(6), rtol=0, atol=1e-12)


def test_pose_error_of_a_known_motion(rng):
    Tc = homogeneous(random_rotation(rng), rng.normal(size=3))
    u, theta, d = np.array([1.0, -2.0, 0.5]) / np.sqrt(5.25), 0.3, np.array([0.01, -0.02, 0.03])
    Tt = homogeneous(axis_angle(u, theta) @ Tc[:3, :3], Tc[:3, 3] + d)  # world-frame motion
    np.testing.assert_allclose(kinematics.pose_error(Tc, Tt), np.r_[d, theta * u], atol=1e-14)


@pytest.mark.parametrize("theta", [0.0, 1e-12, 1e-7, 0.5, 2.0, 2.1, 3.0,
                                   np.pi - 1e-3, np.pi - 1e-6, np.pi - 1e-9])
def test_rotation_vector_recovers_axis_times_angle(rng, theta):
    for _ in range(10):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        np.testing.assert_allclose(kinematics.rotation_vector(axis_angle(u, theta)), theta * u,
                                   atol=1e-9)


def test_rotation_vector_at_exactly_pi_is_either_sign(rng):
    for _ in range(10):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        r = kinematics.rotation_vector(axis_angle(u, np.pi))
        assert np.linalg.norm(r) == pytest.approx(np.pi, abs=1e-12)
        assert min(np.linalg.norm(r - np.pi * u), np.linalg.norm(r + np.pi * u)) < 1e-7


@pytest.mark.parametrize("theta", [1e-7, 1e-4, 0.5, 3.0])
def test_the_scalar_pose_check_measures_the_distance_and_the_angle(rng, theta):
    """ik's check of the closed form: |p_t - p| and 2 asin(|R_t - R|_F / sqrt 8), the
    angle of R_t R^T (its rotation vector's norm), against the tolerances."""
    T = kinematics.fk(random_configurations(rng, 1)[0])
    d = rng.normal(size=3) * 1e-3
    T_t = homogeneous(axis_angle(rng.normal(size=3), theta) @ T[:3, :3], T[:3, 3] + d)
    distance = np.linalg.norm(d)
    assert np.linalg.norm(kinematics.pose_error(T, T_t)[3:]) == pytest.approx(theta, rel=1e-6)
    assert kinematics._within(T, T_t, distance * (1 + 1e-6), theta * (1 + 1e-6))
    assert not kinematics._within(T, T_t, distance * (1 - 1e-6), theta * (1 + 1e-6))
    assert not kinematics._within(T, T_t, distance * (1 + 1e-6), theta * (1 - 1e-6))


def test_quaternion_matches_pybullet(rng):
    for quat in rng.normal(size=(20, 4)):
        quat /= np.linalg.norm(quat)
        expected = np.reshape(p.getMatrixFromQuaternion(quat.tolist()), (3, 3))
        np.testing.assert_allclose(kinematics.quat_xyzw_to_matrix(quat), expected, atol=1e-12)


# --------------------------------------------------------------------------- #
# Validation at the boundary
# --------------------------------------------------------------------------- #

Q_BAD_JOINT4 = np.r_[robot.Q_READY[:3], 0.5, robot.Q_READY[4:]]


@pytest.mark.parametrize("bad, match", [
    (np.zeros(6), r"q must have shape \(7,\)"),
    (np.zeros((1, 7)), r"q must have shape \(7,\)"),
    (np.r_[robot.Q_READY[:2], np.nan, robot.Q_READY[3:]], r"q\[2\] = nan is not finite"),
    (Q_BAD_JOINT4, r"q\[3\] = 0\.5000 rad is outside \[-3\.0718, -0\.0698\]"),
    (Q_BAD_JOINT4.tolist(), r"q\[3\] = 0\.5000 rad is outside"),
])
@pytest.mark.parametrize("call", [
    kinematics.fk, kinematics.link_poses, kinematics.jacobian,
    lambda q: kinematics.jacobian_dot(q, np.zeros(7)),
])
def test_bad_configurations_are_rejected(bad, match, call):
    with pytest.raises(ValueError, match=match):
        call(bad)


def test_limits_have_a_tiny_tolerance_only():
    q = robot.Q_READY.copy()
    q[5] = robot.joint_limits().q_max[5] + 5e-10
    kinematics.fk(q)                      # rounding at the limit is accepted
    q[5] += 1e-6
    with pytest.raises(ValueError, match=r"q\[5\]"):
        kinematics.fk(q)


def test_lists_and_integers_are_accepted():
    q = [0, 0, 0, -1, 0, 1, 0]
    np.testing.assert_array_equal(kinematics.fk(q), kinematics.fk(np.array(q, dtype=float)))


def test_bad_velocity_and_frame_are_rejected():
    with pytest.raises(ValueError, match=r"dq\[1\] = inf is not finite"):
        kinematics.jacobian_dot(robot.Q_READY, [0.0, np.inf, 0, 0, 0, 0, 0])
    with pytest.raises(ValueError, match=r"unknown frame 'tcp'; valid frames are link1, .*grasp"):
        kinematics.jacobian(robot.Q_READY, frame="tcp")
    with pytest.raises(ValueError, match=r"R must have shape \(3, 3\)"):
        kinematics.rotation_vector(np.eye(4))


# --------------------------------------------------------------------------- #
# Inverse kinematics
# --------------------------------------------------------------------------- #

def pose_errors(q, T_target, frame="grasp"):
    """Position [m] and orientation [rad] error of fk(q) against T_target."""
    e = kinematics.pose_error(kinematics.fk(q, frame), T_target)
    return np.linalg.norm(e[:3]), np.linalg.norm(e[3:])


def within_limits(q):
    lim = robot.joint_limits()
    return bool(np.all(q >= lim.q_min) and np.all(q <= lim.q_max))


def test_ik_reaches_random_reachable_poses(rng):
    """The issue's targets on 200 poses: every one solved to the default tolerances."""
    for q_true in random_configurations(rng, 200, margin=0.0):
        T = kinematics.fk(q_true)
        q = kinematics.ik(T)
        position, orientation = pose_errors(q, T)
        assert position <= 1e-5 and orientation <= 1e-4
        assert within_limits(q)


def test_ik_solves_poses_whose_configuration_is_at_the_limits(rng):
    lim = robot.joint_limits()
    for q_true in random_configurations(rng, 10, margin=0.0):
        at_limit = rng.random(7) < 0.4
        q_true[at_limit] = np.where(rng.random(7) < 0.5, lim.q_min, lim.q_max)[at_limit]
        T = kinematics.fk(q_true)
        q = kinematics.ik(T)
        assert max(pose_errors(q, T)) <= 1e-4
        assert within_limits(q)


def test_ik_other_frame_and_tolerances(rng):
    q_true = random_configurations(rng, 1)[0]
    T = kinematics.fk(q_true, "hand")
    q = kinematics.ik(T, frame="hand", tol_position=1e-9, tol_orientation=1e-9)
    position, orientation = pose_errors(q, T, "hand")
    assert position <= 1e-9 and orientation <= 1e-9


def test_ik_from_a_nearby_guess_stays_on_its_branch(rng):
    """Seeded with a configuration near a solution, IK returns that solution's branch."""
    for q_true in random_configurations(rng, 20, margin=0.2):
        q0 = q_true + rng.normal(0.0, 0.02, 7)
        q = kinematics.ik(kinematics.fk(q_true), q0, posture=q0, max_restarts=0)
        assert np.abs(q - q_true).max() < 0.1


def a_pose_that_needs_restarts(rng, frame):
    """A reachable pose of ``frame`` on which the first descent (from the posture) fails."""
    for q_true in random_configurations(rng, 200, margin=0.0):
        T = kinematics.fk(q_true, frame)
        try:
            kinematics.ik(T, frame=frame, max_restarts=0)
        except IKError:
            return T
    raise AssertionError("every first descent converged")


def test_ik_restarts_are_deterministic_with_a_seed(rng):
    # link6 is not fixed to link 7: no closed form, so restarts do the work.
    T = a_pose_that_needs_restarts(rng, "link6")
    q_int = kinematics.ik(T, frame="link6", rng=7)
    np.testing.assert_array_equal(kinematics.ik(T, frame="link6", rng=7), q_int)
    np.testing.assert_array_equal(
        kinematics.ik(T, frame="link6", rng=np.random.default_rng(7)), q_int)
    np.testing.assert_array_equal(kinematics.ik(T, frame="link6"),
                                  kinematics.ik(T, frame="link6"))  # default seed 0
    assert max(pose_errors(q_int, T, "link6")) <= 1e-4


def test_ik_checks_the_seed_before_it_needs_it():
    with pytest.raises(ValueError, match=r"rng must be a non-negative integer, got -1"):
        kinematics.ik(kinematics.fk(robot.Q_READY), rng=-1)


@pytest.mark.parametrize("frame", kinematics.LINK7_FRAMES)
def test_ik_without_a_guess_is_exact_in_closed_form(rng, frame):
    """Frames on link 7 are solved in closed form: to rounding, not to the tolerances."""
    exact = 0
    for q_true in random_configurations(rng, 40, margin=0.0):
        T = kinematics.fk(q_true, frame)
        q = kinematics.ik(T, frame=frame)
        position, orientation = pose_errors(q, T, frame)
        assert position <= 1e-5 and orientation <= 1e-4 and within_limits(q)
        exact += position < 1e-12 and orientation < 1e-12
    assert exact >= 38        # the rest: a stretch of q7 narrower than the sampling


def test_ik_without_a_guess_is_near_the_posture(rng):
    """The closed form picks the sampled solution nearest the posture: mostly nearer
    than the configuration the pose came from, and nearer to a posture asked for."""
    lim = robot.joint_limits()
    posture = rng.uniform(lim.q_min, lim.q_max)
    nearer_middle = nearer_posture = 0
    for q_true in random_configurations(rng, 100, margin=0.0):
        T = kinematics.fk(q_true)
        q_middle, q_posture = kinematics.ik(T), kinematics.ik(T, posture=posture)
        middle = kinematics.Q_MIDDLE
        nearer_middle += np.linalg.norm(q_middle - middle) <= np.linalg.norm(q_true - middle)
        nearer_posture += (np.linalg.norm(q_posture - posture)
                           <= np.linalg.norm(q_middle - posture))
    assert nearer_middle >= 80
    assert nearer_posture >= 95


def test_ik_raises_with_the_residual_for_an_unreachable_pose():
    T = kinematics.fk(robot.Q_READY)
    T[:3, 3] += [2.0, 0.0, 0.0]         # 2.3 m from the base: the arm reaches about 1 m
    with pytest.raises(IKError, match=r"no configuration puts 'grasp' at T_target") as info:
        kinematics.ik(T, max_restarts=5)
    assert 1.0 < info.value.residual < 2.5     # the best is still more than 1 m away


def test_ik_posture_moves_the_solution_in_the_null_space(rng):
    """Asked for a posture that also solves the pose, IK lands nearer to it, on the pose."""
    nearer, distances = 0, []
    for q_true in random_configurations(rng, 20, margin=0.3):
        T = kinematics.fk(q_true)
        q0 = q_true + rng.normal(0.0, 0.3, 7)
        q0 = np.clip(q0, robot.joint_limits().q_min, robot.joint_limits().q_max)
        with_posture = kinematics.ik(T, q0, posture=q_true, max_restarts=0)
        without = kinematics.ik(T, q0, posture_gain=0.0, max_restarts=0)
        for q in (with_posture, without):
            position, orientation = pose_errors(q, T)
            assert position <= 1e-5 and orientation <= 1e-4
        d_with, d_without = (np.linalg.norm(q - q_true) for q in (with_posture, without))
        nearer += d_with < d_without
        distances.append((d_with, d_without))
    mean_with, mean_without = np.mean(distances, axis=0)
    assert nearer >= 15
    assert mean_with < 0.6 * mean_without


def rigid(R=None, t=(0.3, 0.0, 0.5)):
    return homogeneous(np.eye(3) if R is None else R, t)


@pytest.mark.parametrize("T, match", [
    (np.eye(3), r"T_target must have shape \(4, 4\), got \(3, 3\)"),
    (np.where(np.eye(4) == 1, np.nan, 0.0), r"T_target\[0, 0\] = nan is not finite"),
    (rigid(1.01 * np.eye(3)),
     r"T_target\[:3, :3\] is not orthonormal: max \|R\^T R - I\| = 2\.01e-02"),
    (rigid(np.diag([1.0, 1.0, -1.0])), r"determinant -1\.000000, expected \+1"),
    (np.vstack([rigid()[:3], [0.0, 0.0, 1.0, 1.0]]), r"last row \[0, 0, 0, 1\], got"),
])
def test_ik_rejects_a_target_that_is_not_a_rigid_transform(T, match):
    with pytest.raises(ValueError, match=match):
        kinematics.ik(T)


def test_ik_accepts_rounding_in_the_rotation():
    q_true = np.array([0.3, -0.5, 0.2, -2.0, 0.1, 1.8, 0.5])
    T = kinematics.fk(q_true)
    T[:3, :3] *= 1 + 2e-7               # R^T R - I = 4e-7 < 1e-6
    assert max(pose_errors(kinematics.ik(T), kinematics.fk(q_true))) < 1e-4


def test_ik_branches_contain_the_configuration(rng):
    for frame in kinematics.LINK7_FRAMES:
        for q_true in random_configurations(rng, 20, margin=0.0):
            T = kinematics.fk(q_true, frame)
            Q = kinematics.ik_branches(T, q_true[6], frame)
            assert np.nanmin(np.abs(Q - q_true).max(axis=1)) < 1e-9
            within = (np.nan_to_num(Q, nan=np.inf) <= robot.joint_limits().q_max).all(axis=1)
            for q in Q[within]:        # reported from the lower limits: fk accepts them
                position, orientation = pose_errors(q, T, frame)
                assert position < 1e-12 and orientation < 1e-12


def test_ik_branches_of_an_unreachable_pose_are_nan():
    T = kinematics.fk(robot.Q_READY)
    T[:3, 3] += [2.0, 0.0, 0.0]
    assert np.isnan(kinematics.ik_branches(T, 0.0)).all()


@pytest.mark.parametrize("kwargs, match", [
    (dict(q7=3.0), r"q7 = 3\.0 rad is outside \[-2\.8973, 2\.8973\]"),
    (dict(q7=np.nan), r"q7 = nan rad is outside"),
    (dict(frame="link6"), r"frame 'link6' is not fixed to link 7: the closed form takes "
                          r"one of link7, flange, hand, grasp, camera"),
    (dict(frame="tcp"), r"unknown frame 'tcp'"),
    (dict(T_target=np.eye(3)), r"T_target must have shape \(4, 4\), got \(3, 3\)"),
])
def test_ik_branches_rejects_bad_arguments(kwargs, match):
    arguments = dict(T_target=kinematics.fk(robot.Q_READY), q7=0.0) | kwargs
    with pytest.raises(ValueError, match=match):
        kinematics.ik_branches(**arguments)


@pytest.mark.parametrize("deviation, accepted", [(0.5e-6, True), (0.95e-6, True),
                                                 (1.05e-6, False)])
def test_check_pose_tolerance_is_that_of_the_rotation_check(deviation, accepted):
    """The scalar fast path and the array check agree on either side of 1e-6."""
    T = kinematics.fk(robot.Q_READY)
    T[0, :3] *= 1.0 + deviation / 2            # (R^T R - I)[0, 0] ~ deviation
    if accepted:
        assert kinematics.check_pose(T) is T
    else:
        with pytest.raises(ValueError, match=r"T\[:3, :3\] is not orthonormal"):
            kinematics.check_pose(T)


@pytest.mark.parametrize("kwargs, match", [
    (dict(q0=np.zeros(6)), r"q0 must have shape \(7,\)"),
    (dict(posture=Q_BAD_JOINT4), r"posture\[3\] = 0\.5000 rad is outside"),
    (dict(tol_position=0.0), r"tol_position = 0\.0 is outside \(0, inf\]"),
    (dict(posture_gain=1.5), r"posture_gain = 1\.5 is outside \[0, 1\.0\]"),
    (dict(max_restarts=-1), r"max_restarts must be an integer >= 0, got -1"),
    (dict(max_iterations=2.5), r"max_iterations must be an integer >= 1, got 2\.5"),
    (dict(frame="tcp"), r"unknown frame 'tcp'"),
])
def test_ik_rejects_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        kinematics.ik(kinematics.fk(robot.Q_READY), **kwargs)
