"""The closed-form inverse kinematics against the MDH chain it inverts."""

import math

import numpy as np
import pytest
from conftest import random_configurations

from pandalab import analytic_ik, kinematics, robot

GEOMETRY = analytic_ik.ArmGeometry.from_mdh(kinematics.MDH_TABLE)
LIMITS = robot.joint_limits()


def chain_to_link7(q):
    """Pose of link 7 as the product of the table's rows: any q, also outside the limits."""
    T = np.eye(4)
    for (a, d, alpha, offset), theta in zip(kinematics.MDH_TABLE[:7], q, strict=True):
        T = T @ kinematics.mdh_transform(a, alpha, d, theta + offset)
    return T


def existing(Q):
    return np.isfinite(Q).all(axis=1)


def test_geometry_is_read_from_the_mdh_table():
    g = GEOMETRY
    table = kinematics.MDH_TABLE
    assert (g.d1, g.d3, g.a3, g.a4, g.d5, g.a6) == (table[0, 1], table[2, 1], table[3, 0],
                                                    table[4, 0], table[4, 1], table[6, 0])


@pytest.mark.parametrize("edit, match", [
    (lambda t: t[:6], r"table must have shape \(n >= 7, 4\), got \(6, 4\)"),
    (lambda t: t[:, :3], r"table must have shape \(n >= 7, 4\), got \(10, 3\)"),
    (lambda t: np.where(np.arange(4) == 1, np.nan, t), r"table\[0, 1\] = nan is not finite"),
    (lambda t: t + np.where((np.arange(10)[:, None] == 3) & (np.arange(4) == 2), 0.1, 0.0),
     r"table\[3, 2\] = 1\.6708, but the closed form assumes the Panda's 1\.5708 there"),
    (lambda t: t + np.where((np.arange(10)[:, None] == 5) & (np.arange(4) == 0), 0.01, 0.0),
     r"table\[5, 0\] = 0\.01, but the closed form assumes the Panda's 0 there"),
    (lambda t: t + np.where((np.arange(10)[:, None] == 6) & (np.arange(4) == 3), 0.2, 0.0),
     r"table\[6, 3\] = 0\.2, but the closed form assumes"),
    (lambda t: t * np.where(np.isin(np.arange(10), [2, 3])[:, None] & (np.arange(4) < 2),
                            0.0, 1.0),
     r"the upper arm or the forearm has zero length"),
])
def test_a_table_of_another_structure_is_refused(edit, match):
    with pytest.raises(ValueError, match=match):
        analytic_ik.ArmGeometry.from_mdh(edit(np.array(kinematics.MDH_TABLE)))


def test_branches_contain_the_configuration_and_every_one_reproduces_the_pose(rng):
    for q_true in random_configurations(rng, 200, margin=0.0):
        T_07 = kinematics.fk(q_true, "link7")
        Q = analytic_ik.branches(GEOMETRY, T_07, q_true[6])
        assert Q.shape == (analytic_ik.BRANCHES, robot.N_JOINTS)
        assert np.nanmin(np.abs(Q - q_true).max(axis=1)) < 1e-9
        for q in Q[existing(Q)]:
            np.testing.assert_allclose(chain_to_link7(q), T_07, atol=1e-12)
            assert q[6] == q_true[6]                      # q7 as given


def test_branches_are_distinct_and_numbered_by_elbow_plane_and_shoulder(rng):
    g = GEOMETRY
    phi = math.atan2(-g.d3, -g.a3) - math.atan2(g.d5, g.a4)      # q4 = phi +- beta
    for q_true in random_configurations(rng, 100):
        Q = analytic_ik.branches(GEOMETRY, kinematics.fk(q_true, "link7"), rng.uniform(-2, 2))
        exists = existing(Q).reshape(2, 2, 2)
        # A branch and its other arm plane and shoulder exist together: the limits
        # are not applied, so only the elbow's reach and the plane decide.
        assert (exists == exists[:, :1, :1]).all()
        rows = Q[existing(Q)]
        gaps = np.abs(rows[:, None] - rows[None]).max(axis=2) + np.eye(len(rows))
        assert len(rows) < 2 or gaps.min() > 1e-6
        for branch in np.flatnonzero(existing(Q)):
            q = Q[branch]
            elbow, shoulder = branch >> 2, branch & 1
            beta = (q[3] - phi) % (2 * np.pi)             # beta, or 2 pi - beta
            assert (beta <= np.pi + 1e-9) if elbow == 0 else (beta >= np.pi - 1e-9)
            assert (np.sin(q[1]) <= 0.0 if shoulder else np.sin(q[1]) >= 0.0)


def test_angles_are_reported_from_each_lower_limit(rng):
    for q_true in random_configurations(rng, 50):
        Q = analytic_ik.branches(GEOMETRY, kinematics.fk(q_true, "link7"), q_true[6])
        rows = Q[existing(Q)][:, :6]
        assert (rows >= LIMITS.q_min[:6]).all()
        assert (rows < LIMITS.q_min[:6] + 2 * np.pi).all()


def test_at_the_shoulder_singularity_q1_is_zero_and_q1_plus_q3_right():
    q_true = np.array([0.7, 0.0, -0.4, -1.5, 0.3, 1.2, 0.5])
    T_07 = kinematics.fk(q_true, "link7")
    Q = analytic_ik.branches(GEOMETRY, T_07, q_true[6])
    q = Q[np.nanargmin(np.abs(Q[:, 3:] - q_true[3:]).max(axis=1) + np.abs(Q[:, 1]))]
    assert q[0] == 0.0 and abs(q[1]) < 1e-9
    assert q[2] == pytest.approx(q_true[0] + q_true[2], abs=1e-9)
    np.testing.assert_allclose(chain_to_link7(q), T_07, atol=1e-12)


def test_an_out_of_reach_pose_has_no_branch():
    T_07 = kinematics.fk(robot.Q_READY, "link7")
    T_07[:3, 3] += [1.0, 0.0, 0.0]
    assert not existing(analytic_ik.branches(GEOMETRY, T_07, 0.0)).any()
    assert analytic_ik.nearest(GEOMETRY, T_07, kinematics.Q_MIDDLE, kinematics.Q_MIDDLE) is None


def within_limits(q):
    return bool((q >= LIMITS.q_min).all() and (q <= LIMITS.q_max).all())


def test_nearest_is_within_the_limits_and_reproduces_the_pose(rng):
    found = 0
    for q_true in random_configurations(rng, 200, margin=0.0):
        T_07 = kinematics.fk(q_true, "link7")
        q = analytic_ik.nearest(GEOMETRY, T_07, kinematics.Q_MIDDLE, kinematics.Q_MIDDLE)
        if q is None:
            continue
        found += 1
        assert within_limits(q)
        np.testing.assert_allclose(chain_to_link7(q), T_07, atol=1e-12)
    assert found >= 195         # a stretch narrower than the sampling is missed, rarely


def test_a_sampled_solution_is_its_own_nearest(rng):
    """q_branch[6] is sampled, so q_branch itself is a candidate at distance 0."""
    for q_true in random_configurations(rng, 50):
        T_07 = kinematics.fk(q_true, "link7")
        q = analytic_ik.nearest(GEOMETRY, T_07, q_true, q_true)
        np.testing.assert_allclose(q, q_true, atol=1e-9)


def test_the_goal_picks_the_point_along_the_branch(rng):
    """With q_goal a solution on q_branch's branch, the result is q_goal itself (it is
    sampled) unless limits split the branch between them; never farther than q_branch's."""
    exact = 0
    for q_true in random_configurations(rng, 50, margin=0.3):
        T_07 = kinematics.fk(q_true, "link7")
        q7_other = q_true[6] + rng.choice([-1, 1]) * rng.uniform(0.02, 0.05)
        Q = analytic_ik.branches(GEOMETRY, T_07, q7_other)
        if not existing(Q).any():
            continue
        branch = int(np.nanargmin(np.abs(Q - q_true).max(axis=1)))
        q_branch = Q[branch]
        if not within_limits(q_branch) or np.abs(q_branch - q_true).max() > 0.3:
            continue            # near a fold of the q7 parameter: the branch moves fast
        q = analytic_ik.nearest(GEOMETRY, T_07, q_branch, q_true)
        exact += np.abs(q - q_true).max() < 1e-9
        assert np.linalg.norm(q - q_true) <= np.linalg.norm(q_branch - q_true) + 1e-12
    assert exact >= 30
