"""Time parameterisation within the Panda's limits, and straight Cartesian segments."""

import numpy as np
import pytest
from conftest import random_configurations
from scipy.spatial.transform import Rotation

from pandalab import kinematics, robot
from pandalab.errors import IKError
from pandalab.trajectory import JointTrajectory, cartesian_segment, time_parameterize

LIM = robot.joint_limits()
DT = 1e-3                     # the control rate: 1 kHz


def planner_path(rng):
    """Five waypoints anywhere in the limits: sharp corners, as after shortcutting."""
    return random_configurations(rng, 5, margin=0.2)


def smooth_path():
    """Fifteen waypoints on a smooth joint-space curve: nearly collinear neighbours."""
    s = np.linspace(0.0, 1.0, 15)[:, None]
    return robot.Q_READY + np.hstack([0.8 * s, 0.3 * np.sin(np.pi * s), -0.5 * s,
                                      0.4 * s**2, 0.6 * s, -0.3 * s, s])


def approach_path():
    """A Cartesian approach: 12 cm down and 6 cm sideways with a 30 deg turn of the hand."""
    T_goal = kinematics.fk(robot.Q_READY)
    T_goal[:3, 3] += [0.0, 0.06, -0.12]
    T_goal[:3, :3] = Rotation.from_euler("z", 30, degrees=True).as_matrix() @ T_goal[:3, :3]
    return cartesian_segment(robot.Q_READY, T_goal), T_goal


PATHS = {"planner": lambda rng: planner_path(rng), "smooth": lambda rng: smooth_path(),
         "approach": lambda rng: approach_path()[0]}


def sampled(traj: JointTrajectory, dt=DT):
    t = np.arange(0.0, traj.duration, dt)
    return (t, *traj.sample_many(t))


# --------------------------------------------------------------------------- #
# time_parameterize
# --------------------------------------------------------------------------- #

@pytest.mark.parametrize("kind", PATHS)
@pytest.mark.parametrize("scale", [1.0, 0.4])
def test_velocity_and_acceleration_stay_within_the_scaled_limits(rng, kind, scale):
    traj = time_parameterize(PATHS[kind](rng), scale=scale)
    _, q, dq, ddq = sampled(traj)
    velocity = np.abs(dq) / (scale * LIM.dq_max)
    acceleration = np.abs(ddq) / (scale * LIM.ddq_max)
    assert velocity.max() <= 1.0 + 1e-9 and acceleration.max() <= 1.0 + 1e-9
    # ... and one of them is reached (within the 1 % margin): not needlessly slow.
    assert max(velocity.max(), acceleration.max()) > 0.95
    assert np.all(q >= LIM.q_min - 1e-9) and np.all(q <= LIM.q_max + 1e-9)


@pytest.mark.parametrize("kind", PATHS)
def test_passes_through_every_waypoint_in_order(rng, kind):
    path = PATHS[kind](rng)
    traj = time_parameterize(path)
    np.testing.assert_allclose(traj.sample_many(traj.waypoint_times)[0], path, atol=1e-12)
    # exact: the first time is 0.0 by construction, and duration is the last time itself
    assert traj.waypoint_times[0] == 0.0 and traj.waypoint_times[-1] == traj.duration
    assert np.all(np.diff(traj.waypoint_times) > 0.0)


@pytest.mark.parametrize("kind", PATHS)
def test_starts_and_ends_at_rest_and_clamps_time(rng, kind):
    path = PATHS[kind](rng)
    traj = time_parameterize(path)
    for t, q_end in ((0.0, path[0]), (traj.duration, path[-1])):
        q, dq, ddq = traj.sample(t)
        np.testing.assert_allclose(q, q_end, atol=1e-12)
        np.testing.assert_allclose(dq, 0.0, atol=1e-12)
        np.testing.assert_allclose(ddq, 0.0, atol=1e-12)
    # At t = duration the last run's normalised time ((t0 + T) - t0) / T is 1 only to
    # rounding, and ddq there is 60 (1 - tau) U / T^2 P': up to ~4e-14, not exactly 0
    # (in 132 of 300 random paths); past the end it is clamped to exactly 1.
    for outside, inside in ((-1.0, 0.0), (traj.duration + 1.0, traj.duration)):
        for a, b in zip(traj.sample(outside), traj.sample(inside), strict=True):
            np.testing.assert_allclose(a, b, atol=1e-12)


@pytest.mark.parametrize("kind", PATHS)
def test_q_dq_ddq_are_continuous(rng, kind):
    traj = time_parameterize(PATHS[kind](rng))
    _, q, dq, ddq = sampled(traj)
    # A sample-to-sample change is bounded by the largest next derivative times dt
    # (1e-3: the sampled maximum can miss the true one between samples).
    assert np.all(np.abs(np.diff(q, axis=0)) <= np.abs(dq).max(axis=0) * DT * (1 + 1e-3))
    assert np.all(np.abs(np.diff(dq, axis=0)) <= np.abs(ddq).max(axis=0) * DT * (1 + 1e-3))
    # ddq: its difference quotient does not grow when the step shrinks tenfold, as it
    # would (tenfold) at a jump; the jerk may jump, the acceleration may not.
    _, _, _, ddq_fine = sampled(traj, DT / 10)
    coarse = np.abs(np.diff(ddq, axis=0)).max() / DT
    fine = np.abs(np.diff(ddq_fine, axis=0)).max() / (DT / 10)
    assert fine < 1.5 * coarse
    # Left and right limits agree at the waypoints, where the pieces join.
    for t in traj.waypoint_times[1:-1]:
        left, right = traj.sample(t - 1e-10), traj.sample(t + 1e-10)
        for before, after, full in zip(left, right, (q, dq, ddq), strict=True):
            np.testing.assert_allclose(before, after, atol=1e-6 * np.abs(full).max())


@pytest.mark.parametrize("kind", PATHS)
def test_derivatives_match_finite_differences(rng, kind):
    traj = time_parameterize(PATHS[kind](rng))
    _, q, dq, ddq = sampled(traj)
    fd_dq = (q[2:] - q[:-2]) / (2 * DT)
    fd_ddq = (dq[2:] - dq[:-2]) / (2 * DT)
    # O(dt^2) for smooth pieces; O(dt) jerk jumps at the waypoints allow 0.5 %.
    assert np.abs(fd_dq - dq[1:-1]).max() <= 1e-4 * np.abs(dq).max()
    assert np.abs(fd_ddq - ddq[1:-1]).max() <= 5e-3 * np.abs(ddq).max()


def test_stops_at_sharp_corners_and_follows_the_segments_exactly(rng):
    path = planner_path(rng)
    traj = time_parameterize(path)
    _, dq, _ = traj.sample_many(traj.waypoint_times)
    np.testing.assert_allclose(dq, 0.0, atol=1e-12)
    for k in range(len(path) - 1):
        t = np.linspace(traj.waypoint_times[k], traj.waypoint_times[k + 1], 50)
        q = traj.sample_many(t)[0]
        d = path[k + 1] - path[k]
        fraction = (q - path[k]) @ d / (d @ d)
        np.testing.assert_allclose(q, path[k] + fraction[:, None] * d, atol=1e-12)
        # The fraction is a projection computed in floating point: it lies in [0, 1]
        # and never moves backwards up to its rounding (a few ulp of 1), not exactly.
        rounding = 1e-12
        assert np.all(np.diff(fraction) >= -rounding)
        assert -rounding <= fraction.min() and fraction.max() <= 1.0 + rounding


def test_keeps_moving_through_nearly_collinear_waypoints():
    path = smooth_path()
    traj = time_parameterize(path)
    _, dq, _ = traj.sample_many(traj.waypoint_times[1:-1])
    speed = np.linalg.norm(dq, axis=1)
    assert speed.min() > 0.1 * speed.max()
    stop_and_go = time_parameterize(path, max_deviation=0.0)
    assert traj.duration < 0.5 * stop_and_go.duration


def polyline_distance(q, path):
    """Distance of configurations q (n, 7) from the polyline through path (K, 7)."""
    d = np.diff(path, axis=0)                                       # (K - 1, 7)
    v = q[:, None, :] - path[None, :-1, :]                          # (n, K - 1, 7)
    s = np.clip(np.sum(v * d, axis=2) / np.sum(d * d, axis=1), 0.0, 1.0)
    return np.linalg.norm(v - s[:, :, None] * d, axis=2).min(axis=1)


@pytest.mark.parametrize("max_deviation", [0.005, 0.02])
def test_stays_within_max_deviation_of_the_segments(max_deviation):
    path = smooth_path()
    traj = time_parameterize(path, max_deviation=max_deviation)
    q = traj.sample_many(np.linspace(0.0, traj.duration, 5001))[0]
    deviation = polyline_distance(q, path).max()
    assert 1e-4 < deviation <= max_deviation * 1.01       # it does cut, within the bound


def test_a_spline_that_would_cross_a_limit_stops_at_its_waypoints():
    """Joint 4 reaches its upper limit at a waypoint where a spline would overshoot."""
    path = np.tile(robot.Q_READY, (5, 1))
    path[:, 0] = np.linspace(-1.0, 1.0, 5)
    path[:, 3] = [-0.6, -0.2, LIM.q_max[3], -0.1, -0.5]
    traj = time_parameterize(path, max_deviation=10.0)
    t = np.linspace(0.0, traj.duration, 20001)
    q = traj.sample_many(t)[0]
    assert np.all(q >= LIM.q_min - 1e-9) and np.all(q <= LIM.q_max + 1e-9)
    np.testing.assert_allclose(traj.sample_many(traj.waypoint_times)[1], 0.0, atol=1e-12)


def test_a_slower_scale_stretches_time_between_one_over_scale_and_its_square_root(rng):
    path = planner_path(rng)
    ratio = time_parameterize(path, scale=0.5).duration / time_parameterize(path).duration
    assert np.sqrt(2) - 1e-9 <= ratio <= 2 + 1e-9


def test_repeated_waypoints_are_passed_at_the_same_time():
    a, b = robot.Q_READY, robot.Q_READY + 0.1
    traj = time_parameterize([a, a, b, b])
    assert traj.waypoint_times[0] == traj.waypoint_times[1] == 0.0
    assert traj.waypoint_times[2] == traj.waypoint_times[3] == traj.duration > 0.0
    still = time_parameterize([a, a])
    assert still.duration == 0.0
    q, dq, ddq = still.sample(1.0)
    np.testing.assert_array_equal(q, a)
    assert not dq.any() and not ddq.any()


def test_sample_agrees_with_sample_many(rng):
    traj = time_parameterize(planner_path(rng))
    t = rng.uniform(0.0, traj.duration, 20)
    many = traj.sample_many(t)
    for i, ti in enumerate(t):
        # sample is the same elementwise arithmetic on a one-element array: equal to the bit
        for one, row in zip(traj.sample(ti), many, strict=True):
            np.testing.assert_allclose(one, row[i], atol=1e-15)


Q_OUT = np.r_[robot.Q_READY[:3], 0.5, robot.Q_READY[4:]]


@pytest.mark.parametrize("path, kwargs, match", [
    (robot.Q_READY, {}, r"path must have shape \(K, 7\) with K >= 2 waypoints, got \(7,\)"),
    ([robot.Q_READY], {}, r"got \(1, 7\)"),
    (np.zeros((3, 6)), {}, r"got \(3, 6\)"),
    ([robot.Q_READY, np.r_[np.nan, robot.Q_READY[1:]]], {}, r"path\[1, 0\] = nan is not finite"),
    ([robot.Q_READY, Q_OUT], {}, r"path\[1\]\[3\] = 0\.5000 rad is outside \[-3\.0718, -0\.0698\]"),
    ([robot.Q_READY, robot.Q_READY + 0.1], {"scale": 0.0}, r"scale = 0\.0 is outside \(0, 1\.0\]"),
    ([robot.Q_READY, robot.Q_READY + 0.1], {"scale": 1.5}, r"scale = 1\.5 is outside \(0, 1\.0\]"),
    ([robot.Q_READY, robot.Q_READY + 0.1], {"max_deviation": -0.1},
     r"max_deviation = -0\.1 is outside \[0, inf\]"),
])
def test_bad_arguments_are_rejected(path, kwargs, match):
    with pytest.raises(ValueError, match=match):
        time_parameterize(path, **kwargs)


def test_bad_sample_times_are_rejected():
    traj = time_parameterize([robot.Q_READY, robot.Q_READY + 0.1])
    with pytest.raises(ValueError, match=r"t = nan is not finite"):
        traj.sample(np.nan)
    with pytest.raises(ValueError, match=r"times must be a finite array of shape \(N,\)"):
        traj.sample_many([[0.0, 0.1]])


# --------------------------------------------------------------------------- #
# cartesian_segment
# --------------------------------------------------------------------------- #

def line_distance(p, p0, p1):
    """Distance of points p (n, 3) from the segment p0-p1."""
    d = p1 - p0
    s = np.clip((p - p0) @ d / (d @ d), 0.0, 1.0)
    return np.linalg.norm(p - (p0 + s[:, None] * d), axis=1)


def test_cartesian_points_lie_on_the_line_with_the_orientation_interpolated():
    path, T_goal = approach_path()
    T0 = kinematics.fk(robot.Q_READY)
    poses = np.array([kinematics.fk(q) for q in path])
    np.testing.assert_array_equal(path[0], robot.Q_READY)
    # 13.4 cm at 5 mm, 30 deg at 0.05 rad: 27 steps, set by the translation.
    assert len(path) == 28
    assert line_distance(poses[:, :3, 3], T0[:3, 3], T_goal[:3, 3]).max() < 1e-4
    s = np.linspace(0.0, 1.0, len(path))
    r = kinematics.rotation_vector(T_goal[:3, :3] @ T0[:3, :3].T)
    for sk, T in zip(s, poses, strict=True):
        np.testing.assert_allclose(T[:3, 3], T0[:3, 3] + sk * (T_goal[:3, 3] - T0[:3, 3]),
                                   atol=1e-4)
        R_slerp = Rotation.from_rotvec(sk * r).as_matrix() @ T0[:3, :3]
        assert np.linalg.norm(kinematics.rotation_vector(T[:3, :3] @ R_slerp.T)) < 1e-3
    assert np.abs(np.diff(path, axis=0)).max() <= 0.1
    assert np.all(path >= LIM.q_min) and np.all(path <= LIM.q_max)   # exact: ik clips


def test_a_timed_cartesian_path_stays_on_the_line():
    path, T_goal = approach_path()
    traj = time_parameterize(path)
    q = traj.sample_many(np.arange(0.0, traj.duration, DT))[0]
    q = np.clip(q, LIM.q_min, LIM.q_max)        # rounding at the limits, if any
    p = np.array([kinematics.fk(qk)[:3, 3] for qk in q])
    assert line_distance(p, kinematics.fk(robot.Q_READY)[:3, 3], T_goal[:3, 3]).max() < 1e-4


def test_a_pure_rotation_keeps_the_grasp_point():
    T0 = kinematics.fk(robot.Q_READY)
    T_goal = T0.copy()
    T_goal[:3, :3] = Rotation.from_euler("x", 20, degrees=True).as_matrix() @ T0[:3, :3]
    path = cartesian_segment(robot.Q_READY, T_goal, n_points=9)
    assert len(path) == 9
    p = np.array([kinematics.fk(q)[:3, 3] for q in path])
    assert np.linalg.norm(p - T0[:3, 3], axis=1).max() < 1e-5


def test_an_unreachable_point_raises_with_its_index_and_residual():
    T_goal = kinematics.fk(robot.Q_READY)
    T_goal[0, 3] += 1.0                          # 1.3 m forward: past the reach
    with pytest.raises(IKError, match=r"point \d+ of \d+ of the Cartesian segment is "
                                      r"unreachable") as info:
        # Steps grow without bound towards the reach boundary: let them, to get there.
        cartesian_segment(robot.Q_READY, T_goal, n_points=41, max_joint_step=1.0)
    assert info.value.residual > 0.0


def test_a_jump_between_points_is_rejected():
    T_goal = kinematics.fk(robot.Q_READY)
    T_goal[:3, 3] += [0.2, 0.2, -0.2]
    with pytest.raises(IKError, match=r"joint \d jumps by \d\.\d+ rad between points 0 and 1"):
        cartesian_segment(robot.Q_READY, T_goal, n_points=2)


@pytest.mark.parametrize("kwargs, match", [
    (dict(q_start=Q_OUT), r"q_start\[3\] = 0\.5000 rad is outside"),
    (dict(T_goal=2.0 * np.eye(4)), r"T_goal must have the last row \[0, 0, 0, 1\]"),
    (dict(T_goal=np.diag([1.0, 1.1, 1.0, 1.0])), r"T_goal\[:3, :3\] is not orthonormal"),
    (dict(n_points=1), r"n_points must be an integer >= 2, got 1"),
    (dict(max_joint_step=0.0), r"max_joint_step = 0\.0 is outside \(0, inf\]"),
])
def test_bad_cartesian_arguments_are_rejected(kwargs, match):
    args = dict(q_start=robot.Q_READY, T_goal=kinematics.fk(robot.Q_READY)) | kwargs
    with pytest.raises(ValueError, match=match):
        cartesian_segment(**args)
