"""The checkers of the Perception and Planning part: the right answer passes, a typical
wrong one fails with a message that names the slip, and None says "no answer yet"."""

import numpy as np
import pytest

from pandalab import check, kinematics, perception, planning, robot
from pandalab.check import perception as checkers
from pandalab.sim import CameraConfig

Q_EX = np.array([0.3, -0.5, 0.2, -2.0, 0.1, 1.8, 0.5])


def test_every_checker_of_the_part_is_registered_and_exported():
    for name in checkers.__all__:
        assert name in check.EXERCISES, name
        assert getattr(check, name) is getattr(checkers, name)
    kinds = {check.EXERCISES[name] for name in checkers.__all__}
    assert kinds == {"compute", "why"}


# ------------------------------------------------------ Kalman filtering the joints

def test_finite_difference_noise_names_the_missing_square_root_of_two():
    assert check.finite_difference_noise(np.sqrt(2) * 1e-3 / 1e-3, 1e-3, 1e-3)
    one = check.finite_difference_noise(1.0, 1e-3, 1e-3)
    assert not one and "2σ²" in one.message
    added = check.finite_difference_noise(2.0, 1e-3, 1e-3)
    assert not added and "variances do" in added.message
    assert "divides it by Δt" in check.finite_difference_noise(np.sqrt(2) * 1e-3, 1e-3,
                                                               1e-3).message
    assert "no answer yet" in check.finite_difference_noise(None, 1e-3, 1e-3).message


def test_joint_process_noise_names_the_exact_integral_and_a_missing_square():
    dt, sigma_a = 1e-3, 0.5
    B = np.array([[dt**2], [dt]])
    assert check.joint_process_noise(B @ B.T * sigma_a**2, dt, sigma_a)
    B_exact = np.array([[dt**2 / 2], [dt]])
    exact = check.joint_process_noise(B_exact @ B_exact.T * sigma_a**2, dt, sigma_a)
    assert not exact and "semi-implicit Euler" in exact.message
    assert "squared" in check.joint_process_noise(B @ B.T * sigma_a, dt, sigma_a).message
    assert "shape (2, 2)" in check.joint_process_noise(B.T @ B, dt, sigma_a).message
    assert "no answer yet" in check.joint_process_noise(None, dt, sigma_a).message


@pytest.mark.parametrize("checker, right", [("nis_diagnosis", "a"),
                                            ("landmark_error_floor", "b"),
                                            ("ik_family", "a"),
                                            ("rrt_connect_checks", "b")])
def test_why_exercises_accept_one_option_and_explain_every_other(checker, right):
    judge = getattr(check, checker)
    assert check.EXERCISES[checker] == "why"
    assert judge(right) and judge(right.upper())
    for wrong in sorted({"a", "b", "c", "d"} - {right}):
        result = judge(wrong)
        assert not result and len(result.message) > 40, (wrong, result.message)
    assert "no answer yet" in judge(None).message
    assert "answer with one of" in judge("e").message


def test_nis_diagnosis_explains_why_a_large_r_lowers_the_nis():
    assert "below" in check.nis_diagnosis("b").message


# --------------------------------------------------------------- finding the object

@pytest.fixture(scope="module")
def K():
    return CameraConfig().intrinsics()


def test_camera_projection_names_an_uninverted_pose_and_swapped_pixels(K):
    p = np.array([0.40, 0.05, 0.0])
    T = kinematics.fk(robot.Q_READY, "camera")
    right = perception.project(p, K, T)
    assert check.camera_projection(right, p, K, robot.Q_READY)
    R, t = T[:3, :3], T[:3, 3]
    p_wrong = R @ p + t
    wrong = [K[0, 0] * p_wrong[0] / p_wrong[2] + K[0, 2],
             K[1, 1] * p_wrong[1] / p_wrong[2] + K[1, 2], p_wrong[2]]
    assert "T_WC⁻¹" in check.camera_projection(wrong, p, K, robot.Q_READY).message
    assert "swapped" in check.camera_projection(right[[1, 0, 2]], p, K,
                                                robot.Q_READY).message
    assert "no answer yet" in check.camera_projection(None, p, K, robot.Q_READY).message


def test_pixel_chromaticity_names_a_division_by_255():
    rgb = [100, 10, 10]
    assert check.pixel_chromaticity(np.array(rgb) / 120, rgb)
    result = check.pixel_chromaticity(np.array(rgb) / 255, rgb)
    assert not result and "r + g + b" in result.message
    assert "no answer yet" in check.pixel_chromaticity(None, rgb).message


# ------------------------------------------------------- kinematics and inverse kinematics

def test_grasp_position_names_the_argument_order_and_a_missing_row():
    expected = kinematics.fk(Q_EX)[:3, 3]
    assert check.grasp_position(expected, Q_EX)
    assert "(a, alpha, d, theta)" in check.grasp_position(_table_order(), Q_EX).message
    assert "last row" in check.grasp_position(kinematics.fk(Q_EX, "flange")[:3, 3],
                                              Q_EX).message
    assert "no answer yet" in check.grasp_position(None, Q_EX).message


def _table_order():
    # The slip of calling mdh_transform with the table's column order (a, d, alpha).
    T = np.eye(4)
    for (a, d, alpha, offset), q in zip(kinematics.MDH_TABLE, np.r_[Q_EX, 0.0, 0.0, 0.0],
                                        strict=True):
        T = T @ kinematics.mdh_transform(a, d, alpha, q + offset)
    return T[:3, 3]


def test_jacobian_column_names_a_flipped_cross_product_and_the_frame_off_by_one():
    expected = kinematics.jacobian(Q_EX)[:3, 0]
    assert check.jacobian_column(expected, Q_EX, 1)
    flipped = check.jacobian_column(-expected, Q_EX, 1)
    assert not flipped and "opposite sign" in flipped.message
    next_joint = kinematics.jacobian(Q_EX)[:3, 1]
    assert "frame k + 1" in check.jacobian_column(next_joint, Q_EX, 1).message
    assert "no answer yet" in check.jacobian_column(None, Q_EX, 1).message
    with pytest.raises(ValueError, match="joint must be"):
        check.jacobian_column(expected, Q_EX, 0)


def test_manipulability_names_a_missing_square_root():
    J = kinematics.jacobian(robot.Q_READY)
    w = np.sqrt(np.linalg.det(J @ J.T))
    assert check.manipulability(w, robot.Q_READY)
    assert "square root" in check.manipulability(w**2, robot.Q_READY).message
    assert "no answer yet" in check.manipulability(None, robot.Q_READY).message


# ------------------------------------------------------------- RRT and trajectories

def test_joint_path_length_names_the_distance_between_the_ends():
    path = [robot.Q_READY, robot.Q_READY + [0.3, 0, 0, 0.4, 0, 0, 0],
            robot.Q_READY + [0.3, 0, 0, 0.4, 0, 0, 0.5]]
    assert check.joint_path_length(1.0, path)
    ends = check.joint_path_length(np.linalg.norm(path[-1] - path[0]), path)
    assert not ends and "straight distance" in ends.message
    assert "no answer yet" in check.joint_path_length(None, path).message


def test_min_jerk_duration_names_the_constant_speed_move():
    v = robot.joint_limits().dq_max[0]
    assert check.min_jerk_duration(1.875 / v, 1.0, v)
    constant = check.min_jerk_duration(1.0 / v, 1.0, v)
    assert not constant and "constant speed" in constant.message
    assert "no answer yet" in check.min_jerk_duration(None, 1.0, v).message


def test_configuration_is_free_explains_the_fingers_straddling_the_wall():
    wall_centre, wall_size = (0.5, 0.05, 0.15), (0.3, 0.04, 0.3)
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [0.45, 0.05, 0.28]
    q = kinematics.ik(T, robot.Q_READY)
    with planning.CollisionChecker(margin=0.01) as checker:
        checker.add_box(wall_centre, wall_size)
        free = checker.is_free(q)
    assert free, "the fingers straddle the wall: the exercise's premise"
    assert check.configuration_is_free(True, q, wall_centre, wall_size)
    wrong = check.configuration_is_free(False, q, wall_centre, wall_size)
    assert not wrong and "fingers" in wrong.message
    assert "True or False" in check.configuration_is_free("yes", q, wall_centre,
                                                          wall_size).message
    assert "no answer yet" in check.configuration_is_free(None, q, wall_centre,
                                                          wall_size).message


# ------------------------------------------------- the landmark filter's covariance

def test_ellipsoid_quantile_names_the_one_dimensional_threshold_and_the_box():
    assert check.ellipsoid_quantile(7.8147, 3, 0.95)
    one_d = check.ellipsoid_quantile(1.96**2, 3, 0.95)
    assert not one_d and "one-dimensional" in one_d.message
    assert "box" in check.ellipsoid_quantile(3 * 1.96**2, 3, 0.95).message
    assert "square root" in check.ellipsoid_quantile(np.sqrt(7.8147), 3, 0.95).message
    assert (check.ellipsoid_quantile(None).message
            == "no answer yet: replace None with your ellipsoid threshold")


def test_bias_floor_std_names_an_inverted_pixel_size_and_a_square_root_of_n():
    args = (0.4, 0.45, 144.85)
    assert check.bias_floor_std(0.4 * 0.45 / 144.85, *args)
    assert "z/f_x" in check.bias_floor_std(0.4 * 144.85 / 0.45, *args).message
    assert "angle" in check.bias_floor_std(0.4 / 144.85, *args).message
    assert "average away" in check.bias_floor_std(0.4 * 0.45 / 144.85 / np.sqrt(20),
                                                  *args).message
    assert (check.bias_floor_std(None, *args).message
            == "no answer yet: replace None with your floor's standard deviation")


def test_overconfidence_fix_accepts_the_bias_state_and_explains_every_other():
    assert check.EXERCISES["overconfidence_fix"] == "why"
    assert check.overconfidence_fix("b") and check.overconfidence_fix("B")
    for wrong in "acd":
        result = check.overconfidence_fix(wrong)
        assert not result and len(result.message) > 40
    assert "no answer yet" in check.overconfidence_fix(None).message
