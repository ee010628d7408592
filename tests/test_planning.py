"""Tests of pandalab.planning: collision checking, edges, RRT, RRT-Connect, shortcutting."""

import numpy as np
import pybullet as p
import pytest
from conftest import random_configurations

from pandalab import PlanningError, collision, kinematics, planning, robot
from pandalab.collision import CollisionChecker
from pandalab.sim import PandaSim

WALL_CENTRE, WALL_SIZE = (0.5, 0.05, 0.15), (0.3, 0.04, 0.3)
# Hand pointing down with the grasp point at (0.5, -0.2, 0.15) and (0.5, 0.3, 0.15),
# either side of the wall (from kinematics.ik, rounded; test_configurations checks them).
Q_START = np.array([-0.115673, 0.247303, -0.262048, -2.261266, 0.105845, 2.497757, 0.330536])
Q_GOAL = np.array([0.120282, 0.379032, 0.428077, -2.091034, -0.235984, 2.424776, 1.485965])
# Hand pointing down, grasp point 3 cm below the table top at (0.45, 0, -0.03).
Q_IN_TABLE = np.array([-0.003533, 0.567420, 0.001755, -2.468356, -0.008922, 3.035770, 0.792217])
# Hand pointing down, grasp point 3 cm above the table at (0.45, 0.1, 0.03).
Q_LOW = np.array([0.060357, 0.397811, 0.123785, -2.492857, -0.188554, 2.883553, 1.142413])
# Elbow folded near its limit (q4 = -3.0), wrist bent back (q6 = 0.7): the hand
# and fingers hit link1 and link2.
Q_FOLDED = robot.Q_READY + np.array([0.0, 0.0, 0.0, -3.0 - robot.Q_READY[3],
                                     0.0, 0.7 - robot.Q_READY[5], 0.0])
DOWN = np.diag([1.0, -1.0, -1.0])


@pytest.fixture(scope="module")
def checker():
    with CollisionChecker() as c:
        c.add_box(WALL_CENTRE, WALL_SIZE)
        yield c


@pytest.fixture(scope="module")
def exact():
    """The same scene with margin 0: collision-free means no contact."""
    with CollisionChecker(margin=0.0) as c:
        c.add_box(WALL_CENTRE, WALL_SIZE)
        yield c


@pytest.fixture(scope="module")
def resolution_1mm(exact):
    """Joint resolution [rad] that moves no point of the robot more than 1 mm per check."""
    return 0.001 / exact.max_point_speed()


def edges_free(path, is_free, resolution):
    return all(planning.edge_is_free(a, b, is_free, resolution)
               for a, b in zip(path, path[1:], strict=False))


@pytest.fixture(scope="module")
def wall_path(checker):
    return planning.rrt_connect(Q_START, Q_GOAL, checker.is_free, rng=0)


# -- the configurations used below are what their comments say ---------------
@pytest.mark.parametrize("q, position", [(Q_START, (0.5, -0.2, 0.15)), (Q_GOAL, (0.5, 0.3, 0.15)),
                                         (Q_IN_TABLE, (0.45, 0.0, -0.03)),
                                         (Q_LOW, (0.45, 0.1, 0.03))])
def test_configurations(q, position):
    T = kinematics.fk(q)
    np.testing.assert_allclose(T[:3, 3], position, atol=1e-4)
    np.testing.assert_allclose(T[:3, :3], DOWN, atol=1e-4)


# -- is_free ----------------------------------------------------------------
def test_ready_pose_is_free_and_hand_in_table_is_not(checker):
    assert checker.is_free(robot.Q_READY)
    assert checker.is_free(Q_START) and checker.is_free(Q_GOAL)
    assert not checker.is_free(Q_IN_TABLE)
    assert checker.distance(Q_IN_TABLE) < -0.02     # fingertips 3.7 cm deep


def test_obstacle_around_the_hand():
    with CollisionChecker() as c:
        hand = kinematics.fk(robot.Q_READY, "hand")[:3, 3]
        box = c.add_box(hand, (0.05, 0.05, 0.05))
        assert not c.is_free(robot.Q_READY)
        c.remove(box)
        assert c.is_free(robot.Q_READY)


def test_margin_is_a_clearance():
    """Q_LOW keeps its fingertips about 2 cm above the table: free at 1 cm, not at 3 cm."""
    with CollisionChecker(margin=0.01) as narrow, CollisionChecker(margin=0.03) as wide:
        assert 0.01 < narrow.distance(Q_LOW) < 0.03
        assert narrow.is_free(Q_LOW)
        assert not wide.is_free(Q_LOW)


@pytest.mark.parametrize("q6, pair", [(0.7, None), (-0.0175, (4, 6))])
def test_self_collision(q6, pair):
    q = Q_FOLDED.copy()
    q[5] = q6
    with CollisionChecker(table=False) as c:
        assert not c.is_free(q)
        if pair is not None:   # q6 at its lower limit: link5 meets link7
            assert p.getClosestPoints(c.robot, c.robot, 0.0, *pair, physicsClientId=c.client)


def test_only_non_adjacent_pairs_are_checked():
    """Neighbours overlap in every configuration; the ready pose is still free."""
    assert len(collision.SELF_PAIRS) == 39
    excluded = {(a, b) for i, a in enumerate(collision.ROBOT_LINKS)
                for b in collision.ROBOT_LINKS[i + 1:]} - set(collision.SELF_PAIRS)
    neighbours = [(-1, 0), (0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 6), (6, 8), (8, 9),
                  (8, 10)]
    assert set(neighbours) <= excluded
    qs = [robot.Q_READY, *random_configurations(np.random.default_rng(1), 5)]
    with CollisionChecker(table=False) as c:
        assert c.is_free(robot.Q_READY)
        for q in qs:
            c.is_free(q)   # sets the configuration
            for a, b in neighbours:
                assert p.getClosestPoints(c.robot, c.robot, 0.0, a, b, physicsClientId=c.client)
            d = p.getClosestPoints(c.robot, c.robot, 0.1, 5, 8, physicsClientId=c.client)
            assert min(pt[8] for pt in d) == pytest.approx(0.028, abs=1e-3)   # link6-hand


def test_culling_agrees_with_checking_every_pair(checker):
    """The AABB culling never hides a pair within the margin."""
    pairs = checker._scene().pairs
    for q in random_configurations(np.random.default_rng(2), 60, margin=0.0):
        free = checker.is_free(q)   # also leaves the robot at q
        every_pair = not any(
            p.getClosestPoints(a, b, checker.margin, la, lb, physicsClientId=checker.client)
            for a, la, b, lb in pairs)
        assert free == every_pair


def test_outside_limits_is_not_free_and_bad_input_raises(checker):
    lim = robot.joint_limits()
    q = robot.Q_READY.copy()
    q[3] = lim.q_max[3] + 0.01
    assert checker.is_free(q) is False
    with pytest.raises(ValueError, match=r"q must have shape \(7,\), got \(6,\)"):
        checker.is_free(np.zeros(6))
    with pytest.raises(ValueError, match=r"q\[2\] = nan is not finite"):
        checker.is_free(np.r_[0.0, 0.0, np.nan, -2.0, 0.0, 2.0, 0.0])
    with pytest.raises(ValueError, match=r"margin = -0.01 is outside \[0, 0.1\]"):
        CollisionChecker(margin=-0.01)


# -- held object --------------------------------------------------------------
def test_held_box_is_checked_against_the_table():
    T_hand_box = np.eye(4)
    T_hand_box[2, 3] = robot.GRASP_OFFSET + 0.02   # hangs 6 cm below the grasp point
    with CollisionChecker() as c:
        assert c.is_free(Q_LOW)
        box = c.add_box([0.0, 0.0, 5.0], (0.04, 0.04, 0.08))
        c.attach(box, T_hand_box)
        assert not c.is_free(Q_LOW)               # the box reaches 3 cm into the table
        assert c.is_free(robot.Q_READY)           # not against the hand and fingers
        with CollisionChecker() as empty_handed:
            assert c.max_point_speed() > empty_handed.max_point_speed()
        c.detach(box, [0.0, 0.0, 5.0])
        assert c.is_free(Q_LOW)


# -- the resolution bound -----------------------------------------------------
def test_point_speed_bound(checker):
    bound = checker.max_point_speed()
    assert 1.5 < bound < 2.5                                     # [m/rad]
    assert planning.DEFAULT_RESOLUTION * bound < collision.DEFAULT_MARGIN
    rng = np.random.default_rng(3)
    for q in random_configurations(rng, 50):
        dq = rng.normal(size=7)
        dq *= 1e-3 / np.linalg.norm(dq)
        for frame in ("grasp", "hand", "link5"):
            moved = np.linalg.norm(kinematics.fk(q + dq, frame)[:3, 3]
                                   - kinematics.fk(q, frame)[:3, 3])
            assert moved <= bound * 1e-3


def test_edge_checks_the_middle_first():
    calls = []

    def outside_middle(q):
        calls.append(q.copy())
        return bool(np.linalg.norm(q - 0.5) > 0.05)

    assert not planning.edge_is_free(np.zeros(7), np.ones(7), outside_middle, 0.01)
    # ends, then the midpoint: three checks instead of about 130 for a sweep
    assert len(calls) == 3
    np.testing.assert_allclose(calls[-1], np.full(7, 0.5), atol=0.01)
    calls.clear()
    assert planning.edge_is_free(np.zeros(7), np.full(7, 0.3), outside_middle, 0.01)
    assert len(calls) == int(np.ceil(np.sqrt(7) * 0.3 / 0.01)) + 1


# -- planners ----------------------------------------------------------------
def test_rrt_connect_path_is_collision_free(wall_path, checker, exact, resolution_1mm):
    assert not planning.edge_is_free(Q_START, Q_GOAL, checker.is_free)   # the wall is in the way
    # exact: the ends of the path are copies of the query, not computed
    assert np.array_equal(wall_path[0], Q_START) and np.array_equal(wall_path[-1], Q_GOAL)
    assert all(q.shape == (7,) for q in wall_path)
    assert edges_free(wall_path, exact.is_free, resolution_1mm)


def test_rrt_connect_is_deterministic(wall_path, checker):
    again = planning.rrt_connect(Q_START, Q_GOAL, checker.is_free, rng=np.random.default_rng(0))
    assert len(again) == len(wall_path)
    assert all(np.array_equal(a, b) for a, b in zip(again, wall_path, strict=True))


def test_shortcut_is_shorter_and_free(wall_path, checker, exact, resolution_1mm):
    short = planning.shortcut(wall_path, checker.is_free, rng=0)
    assert np.array_equal(short[0], Q_START) and np.array_equal(short[-1], Q_GOAL)
    assert planning.path_length(short) <= planning.path_length(wall_path)
    assert planning.path_length(short) < 0.9 * planning.path_length(wall_path)
    assert edges_free(short, exact.is_free, resolution_1mm)


def test_planners_on_certified_edges(checker, exact, resolution_1mm):
    """edge_free replaces the sampled edges everywhere: tree steps, shortcuts, last pass."""
    seen = []

    def certified(q_a, q_b):
        seen.append(np.linalg.norm(q_b - q_a))
        return checker.edge_is_free(q_a, q_b)

    path = planning.rrt_connect(Q_START, Q_GOAL, checker.is_free, rng=0, edge_free=certified)
    assert np.array_equal(path[0], Q_START) and np.array_equal(path[-1], Q_GOAL)
    assert edges_free(path, exact.is_free, resolution_1mm)
    assert len(seen) > len(path) - 1
    again = planning.rrt_connect(Q_START, Q_GOAL, checker.is_free, rng=0,
                                 edge_free=checker.edge_is_free)
    assert all(np.array_equal(a, b) for a, b in zip(again, path, strict=True))
    seen.clear()
    short = planning.shortcut(path, checker.is_free, rng=0, edge_free=certified)
    assert len(seen) > 0
    assert np.array_equal(short[0], Q_START) and np.array_equal(short[-1], Q_GOAL)
    assert planning.path_length(short) < 0.9 * planning.path_length(path)
    assert edges_free(short, exact.is_free, resolution_1mm)
    with CollisionChecker() as c:
        path = planning.rrt(robot.Q_READY, Q_START, c.is_free, rng=1, goal_bias=0.2,
                            edge_free=c.edge_is_free)
        assert np.array_equal(path[-1], Q_START)
        assert all(c.edge_is_free(a, b) for a, b in zip(path, path[1:], strict=False))


def test_edge_free_must_be_callable(checker):
    with pytest.raises(TypeError, match="edge_free must be callable, got float"):
        planning.rrt_connect(Q_START, Q_GOAL, checker.is_free, edge_free=0.005)
    with pytest.raises(TypeError, match="edge_free must be callable"):
        planning.shortcut([Q_START, Q_GOAL], checker.is_free, edge_free="yes")


def test_a_path_whose_ends_see_each_other_shortcuts_to_the_straight_line():
    """And the generator ends where the 100 iterations would have left it."""
    with CollisionChecker() as c:
        path = planning.rrt_connect(robot.Q_READY, Q_START, c.is_free, rng=3)
        assert len(path) > 2
        for edge_free in (None, c.edge_is_free):
            rng, twin = np.random.default_rng(4), np.random.default_rng(4)
            short = planning.shortcut(path, c.is_free, rng=rng, edge_free=edge_free)
            assert len(short) == 2
            assert np.array_equal(short[0], path[0]) and np.array_equal(short[-1], path[-1])
            for _ in range(100):
                twin.uniform(0.0, 1.0, size=2)
            assert rng.bit_generator.state == twin.bit_generator.state


def test_rrt_with_goal_bias_solves_an_easy_query():
    with CollisionChecker() as c:
        path = planning.rrt(robot.Q_READY, Q_START, c.is_free, rng=1, goal_bias=0.2)
        assert np.array_equal(path[0], robot.Q_READY) and np.array_equal(path[-1], Q_START)
        assert edges_free(path, c.is_free, planning.DEFAULT_RESOLUTION)


@pytest.mark.parametrize("planner", [planning.rrt, planning.rrt_connect])
def test_infeasible_queries_fail_at_once(planner, checker):
    for q_start, q_goal, reason in [(Q_IN_TABLE, Q_GOAL, "start in collision"),
                                    (Q_START, Q_IN_TABLE, "goal in collision")]:
        with pytest.raises(PlanningError, match=reason) as info:
            planner(q_start, q_goal, checker.is_free, rng=0)
        assert info.value.reason == reason and info.value.iterations == 0
        assert info.value.closest is None and str(info.value) == f"planning failed: {reason}"
    beyond = Q_START.copy()
    beyond[0] = 3.0
    with pytest.raises(PlanningError) as info:
        planner(beyond, Q_GOAL, checker.is_free)
    assert info.value.reason == "start outside joint limits"


@pytest.mark.parametrize("planner", [planning.rrt, planning.rrt_connect])
def test_budgets(planner, checker):
    with pytest.raises(PlanningError, match="iteration budget after 3 iterations") as info:
        planner(Q_START, Q_GOAL, checker.is_free, rng=0, max_iterations=3)
    assert info.value.reason == "iteration budget" and info.value.iterations == 3
    # exact: closest starts as this very norm (the same computation) and only decreases
    assert 0.0 <= info.value.closest <= np.linalg.norm(Q_GOAL - Q_START)
    with pytest.raises(PlanningError) as info:
        planner(Q_START, Q_GOAL, checker.is_free, rng=0, time_budget_s=1e-9)
    assert info.value.reason == "time budget" and info.value.iterations == 0


def test_bad_queries_raise_value_error(checker):
    with pytest.raises(ValueError, match=r"q_start must have shape \(7,\), got \(6,\)"):
        planning.rrt_connect(np.zeros(6), Q_GOAL, checker.is_free)
    with pytest.raises(ValueError, match=r"q_start\[1\] = nan is not finite"):
        planning.rrt_connect(np.r_[0.0, np.nan, np.zeros(5)], Q_GOAL, checker.is_free)
    with pytest.raises(ValueError, match=r"step = 0.0 is outside \(0, 10.0\]"):
        planning.rrt_connect(Q_START, Q_GOAL, checker.is_free, step=0.0)
    with pytest.raises(TypeError, match="is_free must be callable"):
        planning.rrt_connect(Q_START, Q_GOAL, None)


# -- the simulator is left alone ----------------------------------------------
def test_checker_from_sim_plans_without_touching_the_sim():
    def true_state(world):   # read PyBullet, not PandaSim's cache
        states = p.getJointStates(world.body, list(range(12)), physicsClientId=world.client)
        return np.array([s[0] for s in states])

    with PandaSim() as world:
        wall = world.add_obstacle(WALL_CENTRE, WALL_SIZE)
        obj = world.add_object([0.6, -0.3, 0.02], mass=0.2)
        world.reset(Q_START)
        q_before, pose_before = true_state(world), world.object_pose(obj)
        with CollisionChecker.from_sim(world, exclude=(obj,)) as c:
            assert c.client != world.client
            assert set(c.sim_ids) == {world.table, wall} and c.table == c.sim_ids[world.table]
            assert not c.is_free(Q_IN_TABLE)
            assert not planning.edge_is_free(Q_START, Q_GOAL, c.is_free)   # the wall was copied
            path = planning.rrt_connect(Q_START, Q_GOAL, c.is_free, rng=2)
        assert len(path) > 2
        np.testing.assert_array_equal(true_state(world), q_before)
        np.testing.assert_array_equal(world.object_pose(obj)[0], pose_before[0])


def test_the_checker_moved_to_collision_and_its_old_names_still_import():
    assert planning.CollisionChecker is collision.CollisionChecker
    assert planning.DEFAULT_MARGIN == collision.DEFAULT_MARGIN
