import contextlib
import re

import numpy as np
import pytest

from pandalab import collision, control, kinematics, loop, robot, trajectory
from pandalab import skills as skills_module
from pandalab.dynamics import PandaModel
from pandalab.errors import TaskAbortedError
from pandalab.estimation import JointFilter
from pandalab.sim import Faults, PandaSim
from pandalab.skills import Skills, _Piece


@contextlib.contextmanager
def arm_skills(seed: int = 0, faults: Faults | None = None, **settings):
    """Skills on a fresh world with noisy encoders, on the true arm model."""
    with PandaSim(seed=seed, joint_noise_std=1e-3, faults=faults) as sim, PandaModel() as model, \
            collision.CollisionChecker() as checker:
        joint_filter = JointFilter(sim.dt, 1e-3, sigma_acc=2.0,
                                   q0=loop.first_reading(sim).q, model=model)
        yield Skills(sim, control.AdaptiveController(model, sim.dt), joint_filter, checker,
                     np.random.default_rng(seed), record=lambda: [sim.fingers],
                     **{"speed": 0.5, "planning_attempts": 3, "ik_attempts": 10,
                        "max_error": 0.25, "grip_check_period": 0.1, **settings})


def test_a_trajectory_in_pieces_samples_the_times_of_the_whole():
    dt, piece = 1e-3, 100
    traj = trajectory.time_parameterize([robot.Q_READY, robot.Q_READY + 0.3], scale=0.5)
    steps = int(round(traj.duration / dt)) + 50
    whole = traj.sample_many(np.arange(steps) * dt)
    pieces = [_Piece(traj, first, dt).sample_many(np.arange(min(piece, steps - first)) * dt)
              for first in range(0, steps, piece)]
    for sampled, in_pieces in zip(whole, zip(*pieces, strict=True), strict=True):
        assert np.array_equal(sampled, np.concatenate(in_pieces))


def test_a_motion_with_an_object_held_runs_in_pieces_and_is_the_same_motion():
    path = [robot.Q_READY, robot.Q_READY + 0.2]
    logs = []
    for held in (None, 0.0):     # width 0: the grip check runs and never fails
        with arm_skills() as skills:
            skills.held_width = held
            skills.move(path)
            logs.append([log for _, log in skills.log])
    whole, pieces = logs
    assert len(whole) == 1
    assert len(pieces) == int(np.ceil(len(whole[0].t) / 100)) > 1
    assert all(len(log.t) == 100 for log in pieces[:-1])
    for name in ("q", "q_d", "tau", "q_est"):
        assert np.array_equal(getattr(whole[0], name),
                              np.concatenate([getattr(log, name) for log in pieces]))


def test_a_grasp_on_nothing_fails_and_holds_nothing():
    with arm_skills() as skills:
        skills.phase = "grasp"
        with pytest.raises(TaskAbortedError, match=r"grasp failed: the fingers closed to \d+ mm, "
                                              r"narrower than the 40 mm object"):
            skills.grasp(0.04)
        assert skills.held_width is None
        assert [(label, len(log.t)) for label, log in skills.log] == [("grasp", 400)]


def test_lost_tracking_ends_the_motion_and_names_its_phase():
    with arm_skills(max_error=0.05, faults=Faults(torque_scale=0.05)) as skills:   # the arm sags
        skills.phase = "approach"
        with pytest.raises(TaskAbortedError, match=r"^tracking lost at t = .*, in the "
                                              r"approach phase"):
            skills.hold(2.0)
        [(label, log)] = skills.log
        assert label == "approach" and log.stopped and len(log.t) < 2000


def test_an_unreachable_pose_fails_with_the_residual():
    with arm_skills(ik_attempts=2) as skills:
        T = kinematics.fk(robot.Q_READY)
        T[:3, 3] = [2.0, 0.0, 0.5]           # beyond the arm's reach
        with pytest.raises(TaskAbortedError, match=r"no collision-free inverse kinematics solution "
                                              r"out of reach \(residual \d\.\de[+-]\d+\)"):
            skills.ik(T, "out of reach")


def test_weighing_comes_back_to_the_configuration_asked_for():
    """Weighed where it stood, after a 5 mrad move away: the shifts bring joints 1-6
    back within a milliradian, and the reading is the arm's gravity load (at the
    filter's estimate of q, a milliradian or so off: 50 N m/rad of gradient)."""
    with arm_skills() as skills, PandaModel() as model:
        empty = skills.weigh(duration=0.3)
        q = skills.q_reference
        skills.move([q, q + 0.005])
        again = skills.weigh(at=empty.q, duration=0.3)
        assert np.abs(again.q - empty.q)[:6].max() < 1e-3
        np.testing.assert_allclose(again.tau_J, model.gravity(again.q), atol=0.15)
        assert skills.controller.adapt                   # the law's switch as it was


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"duration": 0.0}, r"duration = 0.0 s is outside"),
    ({"duration": 0.002}, r"duration = 0.002 s is outside"),
    ({"settle": 0.0}, r"settle = 0.0 s is outside"),
])
def test_a_weighing_too_short_is_refused_by_name(kwargs, match):
    with arm_skills() as skills, pytest.raises(ValueError, match=match):
        skills.weigh(**kwargs)


def test_a_weighing_far_off_the_configuration_asked_for_is_refused():
    with arm_skills() as skills:
        with pytest.raises(TaskAbortedError, match=r"mrad off the configuration to weigh at"):
            skills.weigh(at=skills.q_reference + 0.2, duration=0.1)


def test_a_guarded_motion_stops_short_of_an_obstacle_the_plan_did_not_know():
    """A block put where the hand passes after the path was made: the guard stops the
    motion and the arm holds; the motion that ran, the simulator's, kept clear of it."""
    swing, size = np.array([1.2, 0, 0, 0, 0, 0, 0]), (0.04, 0.04, 0.04)  # joint 1 [rad], [m]
    with arm_skills() as skills:
        q_a = skills.q_reference
        q_b, middle = q_a + swing, kinematics.fk(q_a + swing / 2, "hand")[:3, 3]
        skills.sim.add_obstacle(middle, size)
        block = skills.checker.add_box(middle, size, name="the block")
        reference = [q_a + s * (q_b - q_a) for s in np.linspace(0, 1, 50)]
        assert skills.checker.distance(q_a) > 0.015
        assert min(skills.checker.distance(q) for q in reference) < 0    # runs into it
        skills.phase = "approach"
        with pytest.raises(TaskAbortedError, match=r"^stopped by the clearance guard in the "
                           r"approach phase: panda_\w+ and the block (came|would come, "
                           r"0\.2 s ahead,) \d\.\d mm apart in the map, nearer than the "
                           r"guard's 5\.0 mm, at t = "):
            skills.move([q_a, q_b], guarded=True)
        (_, moving), (_, stop) = skills.log
        assert moving.stopped and stop.stopped is None
        assert len(stop.t) == int(round(skills_module.PROTECTIVE_STOP / 1e-3))
        ran = np.vstack([moving.q, stop.q])
        with collision.CollisionChecker(table=False) as exact:
            exact.add_box(middle, size)
            assert min(exact.distance(q) for q in ran[::5]) > 0.001
        assert skills.checker.body_name(block) == "the block"


def test_a_stop_that_fails_too_keeps_the_guards_reason(monkeypatch):
    swing, size = np.array([1.2, 0, 0, 0, 0, 0, 0]), (0.04, 0.04, 0.04)
    with arm_skills() as skills:
        q_a = skills.q_reference
        middle = kinematics.fk(q_a + swing / 2, "hand")[:3, 3]
        skills.sim.add_obstacle(middle, size)
        skills.checker.add_box(middle, size, name="the block")

        def slips(duration):
            raise TaskAbortedError("the object slipped out of the grasp")
        monkeypatch.setattr(skills, "hold", slips)
        with pytest.raises(TaskAbortedError, match=r"^stopped by the clearance guard .* "
                           r"and the block .*; then the object slipped out of the grasp$"):
            skills.move([q_a, q_a + swing], guarded=True)


def test_a_guarded_motion_allows_a_smaller_tracking_error():
    """An arm too weak to hold itself (5 % of its torque) sags: a guarded motion gives
    up at GUARDED_MAX_ERROR, not at the skills' own max_error."""
    with arm_skills(max_error=0.25, faults=Faults(torque_scale=0.05)) as skills:
        q = skills.q_reference
        with pytest.raises(TaskAbortedError, match=r"tracking lost at .*: joint \d is "
                                                   r"[+-]0\.07\d rad off"):
            skills.move([q, q], guarded=True)


def test_a_guard_above_the_maps_margin_is_refused_by_name():
    with arm_skills(guard_clearance=0.02) as skills:
        q = skills.q_reference
        skills.move([q, q])                        # unguarded: the margin does not matter
        with pytest.raises(ValueError, match=r"guard_clearance = 0\.02 m is above the map's "
                                             r"margin of 0\.01 m"):
            skills.move([q, q], guarded=True)
    with pytest.raises(ValueError, match=r"guard_clearance = 0\.0 is outside \(0, 0\.1\]"):
        with arm_skills(guard_clearance=0.0):
            pass


def test_a_motion_in_pieces_that_stops_gives_the_time_into_the_whole_motion():
    """With an object held a motion runs in 0.1 s pieces; the reason's time into the
    motion counts from the motion's start, not the piece's."""
    with arm_skills(max_error=0.25, faults=Faults(torque_scale=0.2)) as skills:
        skills.held_width = 0.0                 # the grip check runs and never fails
        with pytest.raises(TaskAbortedError) as stopped:
            skills.hold(2.0)
        into = float(re.search(r"\(([\d.]+) s into this motion\)", str(stopped.value))[1])
        ran = sum(len(log.t) for _, log in skills.log) * skills.sim.dt
        assert len(skills.log) > 1 and into == pytest.approx(ran, abs=1.5e-3)
