"""Tests of pandalab.collision: the certified edges of CollisionChecker.edge_is_free
and the ClearanceGuard on the motion that runs.

The checks of single configurations (is_free, distance, the pairs, held boxes) are in
tests/test_planning.py, beside the planners that use them.
"""

import re

import numpy as np
import pybullet as p
import pytest
from conftest import random_configurations

from pandalab import collision, kinematics, planning, robot
from pandalab.collision import DEFAULT_TOLERANCE, CollisionChecker
from pandalab.errors import SimulationClosedError

WALL_CENTRE, WALL_SIZE = (0.5, 0.05, 0.15), (0.3, 0.04, 0.3)
# Hand pointing down either side of the wall, and 3 cm into the table (as in test_planning).
Q_START = np.array([-0.115673, 0.247303, -0.262048, -2.261266, 0.105845, 2.497757, 0.330536])
Q_GOAL = np.array([0.120282, 0.379032, 0.428077, -2.091034, -0.235984, 2.424776, 1.485965])
Q_IN_TABLE = np.array([-0.003533, 0.567420, 0.001755, -2.468356, -0.008922, 3.035770, 0.792217])
FINE = 0.0005        # [rad]: about 1 mm of motion of any point between checks
T_HAND_BOX = np.eye(4)
T_HAND_BOX[2, 3] = robot.GRASP_OFFSET + 0.02   # a 4 x 4 x 8 cm box held 2 cm below the grasp point
BOX_SIZE = (0.04, 0.04, 0.08)


def scene(margin=collision.DEFAULT_MARGIN, held=False) -> CollisionChecker:
    """The table and the wall, and a box in the hand if ``held``."""
    checker = CollisionChecker(margin)
    checker.add_box(WALL_CENTRE, WALL_SIZE)
    if held:
        checker.attach(checker.add_box([0.0, 0.0, 5.0], BOX_SIZE), T_HAND_BOX)
        checker.fingers = BOX_SIZE[1] / 2
    return checker


def near_obstacles(rng, n) -> list[np.ndarray]:
    """``n`` configurations with the hand pointing down near the wall and the table."""
    lim = robot.joint_limits()
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    out = []
    while len(out) < n:
        T[:3, 3] = [rng.uniform(0.35, 0.65), rng.uniform(-0.25, 0.35), rng.uniform(0.05, 0.4)]
        q = kinematics.ik(T, robot.Q_READY, rng=rng)
        out.append(np.clip(q + rng.normal(0.0, 0.05, robot.N_JOINTS), lim.q_min, lim.q_max))
    return out


def sampled_free(q_a, q_b, is_free, resolution=FINE) -> bool:
    return planning.edge_is_free(q_a, q_b, is_free, resolution)


class Counting:
    """Counts the configurations a checker checks (each sets its arm once)."""

    def __init__(self, checker, monkeypatch):
        self.calls, set_configuration = 0, checker._set_configuration

        def counted(q):
            self.calls += 1
            set_configuration(q)
        monkeypatch.setattr(checker, "_set_configuration", counted)


# -- the guarantee ------------------------------------------------------------------
@pytest.mark.parametrize("held", [False, True])
def test_every_certified_edge_is_free_at_a_fine_resolution(held):
    """Accepted edges near the wall and table keep margin - tolerance at 0.0005 rad."""
    rng = np.random.default_rng(11 + held)
    with scene(held=held) as checker, \
            scene(checker.margin - DEFAULT_TOLERANCE, held=held) as loose, \
            scene(checker.margin + 0.001, held=held) as strict:
        qs = [q for q in near_obstacles(rng, 40) if checker.is_free(q)]
        accepted = rejected = 0
        closest = np.inf
        for _ in range(40):
            q_a, q_b = (qs[i] for i in rng.choice(len(qs), 2, replace=False))
            q_b = q_a + (q_b - q_a) * min(1.0, rng.uniform(0.05, 0.3) / np.linalg.norm(q_b - q_a))
            if checker.edge_is_free(q_a, q_b):
                accepted += 1
                assert sampled_free(q_a, q_b, loose.is_free)
                assert checker.is_free(q_a) and checker.is_free(q_b)
                closest = min(closest, *(loose.distance(q, 0.05)
                                         for q in np.linspace(q_a, q_b, 5)))
            else:
                rejected += 1
                # A configuration of the edge is nearer than the margin: a sweep that
                # moves no point more than about 1 mm finds one nearer than margin + 1 mm.
                assert not sampled_free(q_a, q_b, strict.is_free)
        assert accepted >= 10 and rejected >= 3
        assert closest < 0.03            # some accepted edges pass near an obstacle


def test_edges_through_obstacles_are_rejected():
    with scene() as checker:
        assert checker.is_free(Q_START) and checker.is_free(Q_GOAL)
        assert not checker.edge_is_free(Q_START, Q_GOAL)            # the wall
        assert not checker.edge_is_free(robot.Q_READY, Q_IN_TABLE)  # ends in the table
        assert not checker.edge_is_free(Q_IN_TABLE, robot.Q_READY)  # starts in it
        beyond = robot.Q_READY.copy()
        beyond[3] = robot.joint_limits().q_max[3] + 0.01
        assert checker.edge_is_free(robot.Q_READY, beyond) is False
        # A box the hand passes halfway, the ends free: found in the middle.
        q_b = robot.Q_READY + 0.3
        box = checker.add_box(kinematics.fk(robot.Q_READY + 0.15, "hand")[:3, 3],
                              [0.05, 0.05, 0.05])
        assert checker.is_free(robot.Q_READY) and checker.is_free(q_b)
        assert not checker.edge_is_free(robot.Q_READY, q_b)
        checker.remove(box)
        assert checker.edge_is_free(robot.Q_READY, q_b)


def test_a_zero_length_edge_is_its_configuration():
    with scene() as checker:
        for q in (robot.Q_READY, Q_START, Q_IN_TABLE):
            assert checker.edge_is_free(q, q.copy()) == checker.is_free(q)


@pytest.mark.parametrize("held", [False, True])
def test_pair_distances_change_no_faster_than_the_lever_arms_allow(held):
    """|d_k(q + dq) - d_k(q)| <= R_k . |dq| for every checked pair k."""
    rng = np.random.default_rng(5)
    with scene(held=held) as checker:
        pairs, arms = checker._scene().pairs, checker._scene().arms
        assert np.all(np.linalg.norm(arms, axis=1) <= checker.max_point_speed() + 1e-12)

        def distances(q):
            checker._set_configuration(q)
            return np.array([min(pt[8] for pt in p.getClosestPoints(
                a, b, 5.0, la, lb, physicsClientId=checker.client)) for a, la, b, lb in pairs])

        for q in near_obstacles(rng, 15):
            dq = rng.normal(size=robot.N_JOINTS)
            dq *= rng.uniform(0.01, 0.1) / np.linalg.norm(dq)
            change = np.abs(distances(q + dq) - distances(q))
            assert np.all(change <= arms @ np.abs(dq) + 1e-6)


@pytest.mark.parametrize("held", [False, True])
def test_apart_aabbs_bound_the_distance_from_below(held):
    """Where two AABBs are apart, their distance is at most the bodies' distance."""
    rng = np.random.default_rng(6)
    with scene(held=held) as checker:
        pairs = checker._scene().pairs
        for q in [*near_obstacles(rng, 10), *random_configurations(rng, 10)]:
            checker._set_configuration(q)
            sep = checker._separations(checker._scene())
            gap = np.linalg.norm(np.maximum(np.maximum(sep[:, :3], sep[:, 3:]), 0.0), axis=1)
            for k in np.flatnonzero(gap > 0.0):
                a, la, b, lb = pairs[k]
                points = p.getClosestPoints(a, b, 5.0, la, lb, physicsClientId=checker.client)
                assert gap[k] <= min(pt[8] for pt in points)


# -- the guard on the motion that runs ----------------------------------------------
def motion_into_the_wall(n: int = 400) -> list[np.ndarray]:
    """Configurations from Q_START, past the wall, to Q_GOAL: through the wall."""
    return [Q_START + s * (Q_GOAL - Q_START) for s in np.linspace(0.0, 1.0, n)]


@pytest.mark.parametrize("held", [False, True])
def test_the_guard_reports_exactly_the_configurations_nearer_than_its_floor(held):
    """check(q) is None if and only if every pair keeps the floor at q: the bound a
    pair skips a query on is below its distance, never above."""
    floor = 0.012
    with scene(held=held) as checker:
        guard = collision.ClearanceGuard(checker, floor)
        path = motion_into_the_wall()
        found = [guard.check(q) for q in path]
        exact = [checker.distance(q, 0.5) for q in path]
        assert [d is not None for d in found] == [d < floor for d in exact]
        assert any(d is not None for d in found) and found[0] is None
        for d, e in zip(found, exact, strict=True):
            if d is not None:
                assert d == pytest.approx(e, abs=1e-9)   # the nearest pair was queried
        # Far from the wall most periods query nothing: fewer than 8 pairs a period.
        assert guard.queries < 8 * len(path)


def test_the_guard_ahead_reports_exactly_the_configurations_ahead_below_its_floor():
    floor, horizon = 0.012, 0.2
    with scene() as checker:
        path = motion_into_the_wall()
        velocity = 0.3 * (path[1] - path[0]) / 0.01
        guard = collision.ClearanceGuard(checker, floor, horizon=horizon)
        found = [guard.check(q, velocity) for q in path]
        exact = [min(checker.distance(q, 0.5), checker.distance(q + horizon * velocity, 0.5))
                 for q in path]
        assert [d is not None for d in found] == [d < floor for d in exact]


def test_a_guard_refuses_a_configuration_that_is_not_a_finite_7_vector():
    with scene() as checker:
        guard = collision.ClearanceGuard(checker, 0.005)
        with pytest.raises(ValueError, match="q"):
            guard.check(np.full(7, np.nan))
        with pytest.raises(ValueError, match="q"):
            guard.check([0.0] * 6)
        with pytest.raises(ValueError, match="dq"):
            guard.check(Q_START, np.full(7, np.inf))
        assert guard.check(list(Q_START)) is None          # a list is a configuration


def test_the_guard_looks_ahead_along_the_velocity_and_names_the_bodies():
    path = motion_into_the_wall()
    with scene() as checker:
        wall = max(checker._names)              # the last box added
        checker._names[wall] = "the wall"
        first = {}
        for horizon in (0.0, 0.2):
            guard = collision.ClearanceGuard(checker, 0.005, horizon=horizon)
            velocity = (path[1] - path[0]) / 0.01        # one step per 10 ms
            first[horizon] = next(k for k, q in enumerate(path) if guard(q, velocity))
            assert guard.tripped[2] == (horizon > 0)          # found ahead, or where it is
            assert ("would come, 0.2 s ahead," in guard(path[first[horizon]], velocity)) == (
                horizon > 0)
            assert guard.tripped[1] in {f"panda_{link} and the wall"
                                        for link in ("hand", "leftfinger", "rightfinger",
                                                     "link7", "link6", "link5")}
        assert first[0.2] < first[0.0]
        assert guard(path[0], velocity) is None
        reason = collision.ClearanceGuard(checker, 0.005)(path[first[0.0]])
        assert re.fullmatch(r"panda_\w+ and the wall came -?\d+\.\d mm apart in the map, "
                            r"nearer than the guard's 5\.0 mm", reason)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"floor": 0.0}, r"floor = 0\.0 is outside \(0, 0\.1\]"),
    ({"floor": 0.2}, r"floor = 0\.2 is outside"),
    ({"floor": 0.01, "look_ahead": 0.0}, r"look_ahead = 0\.0 is outside"),
    ({"floor": 0.01, "horizon": -0.1}, r"horizon = -0\.1 is outside"),
])
def test_a_guard_with_bad_settings_is_refused_by_name(kwargs, match):
    with scene() as checker, pytest.raises(ValueError, match=match):
        collision.ClearanceGuard(checker, **kwargs)


def test_bodies_have_names():
    with CollisionChecker() as checker:
        box = checker.add_box([0.5, 0.0, 0.5], [0.1, 0.1, 0.1], name="the shelf")
        other = checker.add_box([0.5, 0.3, 0.5], [0.1, 0.1, 0.1])
        assert checker.body_name(box) == "the shelf"
        assert checker.body_name(other) == f"box {other}"
        assert checker.body_name(checker.table) == "the table"
        assert checker.body_name(checker.robot) == "panda_link0"
        assert checker.body_name(checker.robot, 3) == "panda_link4"


# -- the cost ------------------------------------------------------------------------
def test_free_edges_take_few_checks(monkeypatch):
    with scene() as checker:
        v_max = checker.max_point_speed()
        counter = Counting(checker, monkeypatch)
        q_a, q_b = robot.Q_READY, robot.Q_READY + 0.3
        length = np.linalg.norm(q_b - q_a)
        assert checker.edge_is_free(q_a, q_b)
        assert counter.calls <= 3 + length * v_max / DEFAULT_TOLERANCE       # the bound
        assert counter.calls < length / planning.DEFAULT_RESOLUTION / 10     # sampling's
        calls = counter.calls
        # The answer and the work depend on the edge alone, not on what came before.
        assert not checker.edge_is_free(Q_START, Q_GOAL)
        counter.calls = 0
        assert checker.edge_is_free(q_a, q_b) and counter.calls == calls


def test_a_smaller_tolerance_keeps_more_clearance_for_more_checks(monkeypatch):
    with scene() as checker:
        counter = Counting(checker, monkeypatch)
        counts = []
        for tolerance in (0.005, 0.0002):
            counter.calls = 0
            assert checker.edge_is_free(robot.Q_READY, Q_START, tolerance)
            counts.append(counter.calls)
        assert counts[0] <= counts[1]


# -- the scene -----------------------------------------------------------------------
def test_edges_see_held_dropped_and_removed_boxes():
    lift = Q_START, Q_START + np.array([0.0, -0.25, 0.0, 0.0, 0.0, 0.0, 0.0])   # hand goes up
    with scene() as checker:
        assert checker.edge_is_free(*lift)
        box = checker.add_box([0.0, 0.0, 5.0], BOX_SIZE)
        checker.attach(box, T_HAND_BOX)
        checker.fingers = BOX_SIZE[1] / 2
        low = kinematics.fk(Q_START)[:3, 3]
        # Dropped where the hand starts: the fixed box's AABB is read anew.
        checker.detach(box, low)
        assert not checker.edge_is_free(*lift)
        checker.remove(box)
        assert checker.edge_is_free(*lift)


def test_bad_input_raises_and_a_closed_checker_says_so():
    with scene() as checker:
        with pytest.raises(ValueError, match=r"q_a must have shape \(7,\), got \(6,\)"):
            checker.edge_is_free(np.zeros(6), Q_GOAL)
        with pytest.raises(ValueError, match=r"q_b\[2\] = nan is not finite"):
            checker.edge_is_free(Q_START, np.r_[0.0, 0.0, np.nan, -2.0, 0.0, 2.0, 0.0])
        for tolerance, text in ((0.0, r"0.0 is outside \(0, 0.1\]"), (0.2, "0.2 is outside")):
            with pytest.raises(ValueError, match=f"tolerance = {text}"):
                checker.edge_is_free(Q_START, Q_GOAL, tolerance)
    with pytest.raises(SimulationClosedError, match="closed"):
        checker.edge_is_free(Q_START, Q_GOAL)
