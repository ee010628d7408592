import dataclasses
import functools
import re

import numpy as np
import pytest

from pandalab import kinematics, planning, robot, task
from pandalab.sim import Faults, PandaSim


@pytest.mark.parametrize(("xy", "mass"), [((0.45, -0.15), 0.3), ((0.56, -0.27), 2.8)])
def test_pick_and_place_end_to_end(xy, mass):
    result = task.pick_and_place(xy, mass, seed=1, model="true")
    assert result.success, result.reason
    assert result.reason is None
    assert result.placement_error_m < 0.005
    assert abs(result.mass_estimate_kg - mass) < 0.05 * mass
    assert result.object_estimate_error_m < 0.005
    log = result.log
    # Every phase that moves ran, in order, and the object ended at the goal on the table.
    moving = [i for i, name in enumerate(task.PHASES) if name != "plan"]
    assert list(np.unique(log.phase)) == moving
    # exact: planning runs no simulation, its sim_s keeps its 0.0 default
    assert result.phases["plan"].wall_s > 0 and result.phases["plan"].sim_s == 0
    assert np.all(np.diff(log.phase) >= 0) and np.all(np.diff(log.t) > 0)
    final = log.object_position[-1]
    assert np.linalg.norm(final[:2] - task.GOAL_XY) == pytest.approx(result.placement_error_m)
    assert final[2] == pytest.approx(task.OBJECT_SIZE[2] / 2, abs=2e-3)
    assert result.sim_time_s == pytest.approx(log.t[-1] + 1e-3)
    assert sum(p.sim_s for p in result.phases.values()) == pytest.approx(result.sim_time_s)
    # The torques stayed within the Panda's limits, the estimates finite.
    assert np.all(np.abs(log.tau) <= robot.joint_limits().tau_max + 1e-9)
    assert np.isfinite(log.m_hat).all() and np.isfinite(log.q).all()


@pytest.mark.parametrize(("xy", "mass"), [((0.48, -0.22), 0.5), ((0.52, -0.14), 2.9)])
def test_pick_and_place_on_the_learned_model(xy, mass):
    """The demonstration's defaults: the adaptive law on the shipped learned arm model."""
    import torch

    threads_before, threads_during = torch.get_num_threads(), set()
    result = task.pick_and_place(xy, mass, seed=2,
                                 progress=lambda phase: threads_during.add(torch.get_num_threads()))
    assert threads_during == {1} and torch.get_num_threads() == threads_before
    assert result.success, result.reason
    assert result.placement_error_m < 0.005
    assert abs(result.mass_estimate_kg - mass) < 0.05 * mass
    assert np.abs(result.log.q - result.log.q_d).max() < task.MAX_TRACKING_ERROR
    # The planner's margin is around the reference; the motions that ran kept clear too.
    clearance = task.executed_clearance(result)
    assert list(clearance) == list(task.GUARDED_PHASES)
    assert min(clearance.values()) > 0.001
    assert task.transfer_clearance(result) == clearance["transfer"]
    with pytest.raises(ValueError, match=r"phases = \['lift'\] are not among the guarded"):
        task.executed_clearance(result, ("transfer", "lift"))
    ended_early = dataclasses.replace(result, log=dataclasses.replace(
        result.log, phase=np.zeros_like(result.log.phase)))     # as if still searching
    with pytest.raises(ValueError, match="no transfer phase"):
        task.transfer_clearance(ended_early)


@pytest.mark.parametrize(("xy", "mass", "stop"), [
    ((0.5826, -0.2233), 0.25, r"stopped by the clearance guard in the transfer phase: "
                              r"\S+ and the wall (came|would come, 0\.2 s ahead,) "
                              r"\d\.\d mm apart in the map"),
    ((0.5274, -0.2943), 3.0, r"tracking lost at .*: joint \d is [+-]0\.\d+ rad off, in the "
                             r"transfer phase \(a guarded motion allows 0\.075 rad"),
])
def test_an_arm_that_does_not_learn_the_load_is_stopped_before_the_wall(xy, mass, stop):
    """Without adaptation the arm lags under the box: the guard stops the carry as it
    nears the wall, or the lag itself stops it before it sets off (bench_task's
    payload-free peer, runs 5 and 0: it ended both in the wall before the guard).
    What ran kept clear of everything."""
    result = task.pick_and_place(xy, mass, seed=5 if mass < 1 else 0, adaptive=False)
    assert not result.success
    assert re.match(stop, result.reason), result.reason
    assert min(task.executed_clearance(result).values()) > 0.001


def test_the_rigid_law_and_the_tare_weigh_a_light_box_the_point_mass_law_misreads():
    """At 0.1 kg the hand's few mN m of moment weigh as much as the box. A point mass
    cannot produce a moment about the grasp point, so the point-mass law reads it as
    mass; the rigid law explains it with the first moment. The torque sensors' tare
    never reads either law (bench_task, run 16 of the 0.1 kg sweep: +15.0 % against
    +1.8 %, weighed +0.5 % under both)."""
    xy, mass = (0.5726, -0.2028), 0.1
    errors, weighed = {}, {}
    for law in task.PAYLOAD_LAWS:
        result = task.pick_and_place(xy, mass, seed=16, payload_law=law)
        assert result.success, result.reason
        assert result.placement_error_m < 0.005
        errors[law] = abs(result.mass_estimate_kg - mass) / mass
        weighed[law] = abs(result.weighed_mass_kg - mass) / mass
        # Joints 1-6 back within a milliradian of the empty reading; joint 7 turns
        # about the vertical, which gravity does not load.
        assert np.abs(result.weighing.q_offset[:6]).max() < 1e-3
    assert errors["point mass"] > 0.08 and errors["rigid"] < 0.05
    assert max(weighed.values()) < 0.03
    assert f"(weighed {result.weighed_mass_kg:.3f} kg)" in result.summary()


def test_the_path_goes_around_the_wall():
    """The straight joint-space path from the grasp to the goal runs into the wall."""
    with planning.CollisionChecker() as checker:
        checker.add_box(task.WALL_CENTRE, task.WALL_SIZE)
        above = [kinematics.ik(task.hand_down([*xy, 0.14]), robot.Q_READY)
                 for xy in ((0.5, -0.2), task.GOAL_XY)]
        assert all(checker.is_free(q) for q in above)
        assert not planning.edge_is_free(*above, checker.is_free)


def test_an_object_above_the_rated_payload_is_put_back():
    result = task.pick_and_place((0.45, -0.15), 4.5, seed=0, model="true")
    assert not result.success
    assert "too heavy" in result.reason and "rated payload of 3.0 kg" in result.reason
    assert result.weighed_mass_kg == pytest.approx(4.5, rel=0.01)
    assert f"weighed {result.weighed_mass_kg:.2f} kg" in result.reason
    final = result.log.object_position[-1]
    np.testing.assert_allclose(final, [0.45, -0.15, task.OBJECT_SIZE[2] / 2], atol=5e-3)
    assert result.log.fingers[-1] > task.OBJECT_SIZE[1] / 2      # the hand let go


def test_a_box_just_above_the_rated_payload_is_refused():
    """3.2 kg on the default pipeline: the check reads the torque sensors' tare."""
    result = task.pick_and_place((0.5, -0.2), 3.2, seed=0)
    assert not result.success and "too heavy" in result.reason
    assert result.weighed_mass_kg == pytest.approx(3.2, rel=0.01)


def test_a_slippery_object_is_reported_lost():
    result = task.pick_and_place((0.5, -0.2), 1.0, seed=0, model="true", object_friction=0.1)
    assert not result.success
    assert "slipped out of the grasp in the lift phase" in result.reason


def test_an_object_out_of_sight_is_not_found(monkeypatch):
    monkeypatch.setattr(task, "SEARCH_VIEWS", ((0.5, 0.3, 0.5),))     # looks at the goal
    result = task.pick_and_place((0.5, -0.2), 1.0, seed=0, model="true")
    assert not result.success
    assert result.reason == "object not found: no detection from 1 search views, 2 times each"
    assert result.object_estimate is None and result.object_estimate_error_m is None


def test_a_planning_failure_is_retried_then_reported(monkeypatch):
    # A planner with a budget too small to find the way around the wall.
    monkeypatch.setattr(task.planning, "rrt_connect",
                        functools.partial(planning.rrt_connect, max_iterations=2))
    result = task.pick_and_place((0.5, -0.2), 1.0, seed=0, model="true")
    assert not result.success
    assert result.reason.startswith("no collision-free path")
    assert "after 3 attempts" in result.reason


@pytest.mark.parametrize(("args", "kwargs", "match"), [
    (((0.7, -0.2), 1.0), {}, r"object_xy\[0\] = 0.700 m \(x\) is outside \[0.40, 0.60\]"),
    (((0.5, 0.0), 1.0), {}, r"object_xy\[1\] = 0.000 m \(y\) is outside"),
    (((0.5, np.nan), 1.0), {}, r"object_xy\[1\] = nan is not finite"),
    (((0.5, -0.2, 0.0), 1.0), {}, r"object_xy must have shape \(2,\)"),
    (((0.5, -0.2), -1.0), {}, r"object_mass = -1.0 is outside \(0, 10.0\]"),
    (((0.5, -0.2), 1.0), {"seed": -3}, "seed must be a non-negative integer"),
    (((0.5, -0.2), 1.0), {"speeed": 0.5}, "unknown option.*speeed.*valid options are"),
    (((0.5, -0.2), 1.0), {"model": "perfect"}, "model = 'perfect' is not one of"),
    (((0.5, -0.2), 1.0), {"payload_law": "sphere"},
     "payload_law = 'sphere' is not one of 'rigid', 'point mass'"),
    (((0.5, -0.2), 1.0), {"speed": 2.0}, r"speed = 2.0 is outside \(0, 1.0\]"),
    (((0.5, -0.2), 1.0), {"torque_noise_std": -0.1}, r"torque_noise_std = -0.1 is outside"),
])
def test_bad_input_is_refused_before_anything_runs(args, kwargs, match):
    with pytest.raises(ValueError, match=match):
        task.pick_and_place(*args, **kwargs)


# -- faults (pandalab.sim.Faults) -----------------------------------------------

def test_dropped_and_spiking_readings_are_bridged_and_gated():
    faults = Faults(reading_dropout=0.1, reading_spikes=0.01)
    result = task.pick_and_place((0.5, -0.2), 1.0, seed=0, model="true", faults=faults)
    assert result.success, result.reason
    assert result.faults.readings_dropped > 500 and result.faults.readings_spiked > 50
    assert result.readings_rejected >= result.faults.readings_spiked
    assert result.placement_error_m < 0.005
    assert abs(result.mass_estimate_kg - 1.0) < 0.05


def test_a_brief_occlusion_is_outlasted_by_the_search():
    result = task.pick_and_place((0.5, -0.2), 1.0, seed=0, model="true",
                                 faults=Faults(occlusion=(0.0, 2.0)))
    assert result.success, result.reason
    assert result.faults.frames_occluded == 1 and result.found_at == (1, 2)


def test_an_occlusion_over_the_first_round_is_seen_past_in_the_second():
    result = task.pick_and_place((0.5, -0.2), 1.0, seed=0, model="true",
                                 faults=Faults(occlusion=(0.0, 4.0)))
    assert result.success, result.reason
    # Each view of the first round looked once, saw nothing and moved on.
    assert result.faults.frames_occluded == len(task.SEARCH_VIEWS)
    assert result.found_at == (2, 1)
    assert result.object_estimate_error_m < 0.005
    # The object was first seen after the occlusion ended, which a clean search is not.
    clean = task.pick_and_place((0.5, -0.2), 1.0, seed=0, model="true")
    assert clean.found_at == (1, 1)
    assert clean.phases["search"].sim_s < 4.0 < result.phases["search"].sim_s


def test_lost_camera_frames_are_counted_and_the_run_goes_on(monkeypatch):
    lost = []
    camera_image = PandaSim.camera_image

    def counted(sim):
        image = camera_image(sim)
        lost.append(image is None)
        return image

    monkeypatch.setattr(PandaSim, "camera_image", counted)
    result = task.pick_and_place((0.5, -0.2), 1.0, seed=0, model="true",
                                 faults=Faults(frame_dropout=0.5))
    assert result.success, result.reason      # with this seed it copes
    assert result.faults.frames_dropped == sum(lost) > 0
    assert result.faults.frames_occluded == 0 and result.found_at is not None


def test_a_mass_change_in_the_hand_is_weighed_and_the_estimate_restarts_from_it():
    """The mass changes while the law pauses for the weighing: the tare disagrees with
    the law's 1 kg by more than LOAD_CHANGE_TOLERANCE, and the carry starts from the
    weighed 2 kg (from 1 kg the arm lags past GUARDED_MAX_ERROR in the transfer)."""
    result = task.pick_and_place((0.5, -0.2), 1.0, seed=0, model="true",
                                 faults=Faults(mass_change=(0.5, 2.0)))
    assert result.success, result.reason
    assert result.faults.mass_changed_at is not None
    log = result.log
    transfer = np.flatnonzero(log.phase == task.PHASES.index("transfer"))[0]
    assert abs(log.m_hat[transfer - 1] - 1.0) < 0.05              # the law: 1 kg
    assert log.m_hat[transfer] == pytest.approx(result.weighed_mass_kg, abs=1e-3)
    assert abs(result.weighed_mass_kg - 2.0) < 0.02
    assert abs(result.mass_estimate_kg - 2.0) < 0.02


def test_an_estimate_within_its_tolerance_of_the_weighed_mass_is_kept():
    relative, absolute = task.LOAD_CHANGE_TOLERANCE
    for weighed in (0.1, 3.0):
        allowed = relative * weighed + absolute
        assert not task._load_changed(weighed + 0.99 * allowed, weighed)
        assert not task._load_changed(weighed - 0.99 * allowed, weighed)
        assert task._load_changed(weighed - 1.01 * allowed, weighed)


def test_a_failing_grip_is_reported_as_a_slip_in_the_phase_it_happened():
    result = task.pick_and_place((0.5, -0.2), 1.0, seed=0, model="true",
                                 faults=Faults(slip_after=3.0))
    slipped_at = result.faults.slipped_at
    assert slipped_at is not None
    phase = task.PHASES[result.log.phase[np.searchsorted(result.log.t, slipped_at)]]
    assert phase == "transfer"
    assert not result.success
    assert f"slipped out of the grasp in the {phase} phase" in result.reason
    # Noticed within a check period and the fingers' closing, not at the goal.
    assert slipped_at < result.sim_time_s < slipped_at + task.GRIP_CHECK_PERIOD + 0.2
    assert f"noticed at t = {result.sim_time_s:.2f} s" in result.reason


def test_weak_motors_end_the_run_with_tracking_lost():
    result = task.pick_and_place((0.5, -0.2), 1.0, seed=0, model="true",
                                 faults=Faults(torque_scale=0.3))
    assert not result.success and result.reason.startswith("tracking lost")
    assert result.saturated_steps > 0
    # The time is the run's (since the pick and place began), and the motion's own.
    found = re.match(r"tracking lost at t = ([\d.]+) s \(([\d.]+) s into this motion\)",
                     result.reason)
    assert found, result.reason
    assert float(found[1]) == pytest.approx(result.sim_time_s, abs=1e-3)
    assert 0 < float(found[2]) < float(found[1])
    assert f"in the {task.PHASES[result.log.phase[-1]]} phase" in result.reason
    limits = robot.joint_limits()
    assert np.all((result.log.q >= limits.q_min - 0.05) & (result.log.q <= limits.q_max + 0.05))


def test_a_world_without_friction_gets_no_friction_compensation():
    # The default compensation follows the world: feeding forward friction that is
    # not there pushed the wrist away at once ("tracking lost" at 0.19 s).
    assert task._compensates(task.TaskOptions(friction="none")) is False
    assert task._compensates(task.TaskOptions()) is True
    assert task._compensates(task.TaskOptions(friction="none", friction_compensation=True))
    result = task.pick_and_place((0.5, -0.2), 1.0, seed=0, model="true", friction="none")
    assert result.success, result.reason
    assert abs(result.mass_estimate_kg - 1.0) < 0.05


def test_keyframes_grasp_the_centre_and_set_the_object_down_at_the_goal():
    """The pure keyframe function, no simulator: where the hand goes, and why."""
    centre = np.array([0.47, -0.23, task.OBJECT_SIZE[2] / 2 + 0.001])
    k = task.keyframes(centre)
    down = np.diag([1.0, -1.0, -1.0])
    for T in (k.pre_grasp, k.grasp, k.pre_place, k.place):
        np.testing.assert_allclose(T[:3, :3], down, atol=0)       # hand down, fingers along y
    top = centre[2] + task.OBJECT_SIZE[2] / 2
    np.testing.assert_allclose(k.grasp[:3, 3], [*centre[:2], top - task.GRASP_DEPTH],
                               rtol=0, atol=1e-12)
    for above, pose in ((k.pre_grasp, k.grasp), (k.pre_place, k.place)):
        np.testing.assert_allclose(above[:3, 3] - pose[:3, 3], [0, 0, task.CLEARANCE],
                                   rtol=0, atol=1e-12)
    # Held at the grasp point, the object's bottom is PLACE_HEIGHT above the table.
    bottom = k.place[2, 3] + task.GRASP_DEPTH - task.OBJECT_SIZE[2]
    assert bottom == pytest.approx(task.PLACE_HEIGHT, abs=1e-12)
    np.testing.assert_allclose(k.place[:2, 3], task.GOAL_XY, rtol=0, atol=0)
    with pytest.raises(ValueError, match=r"object_centre must have shape \(3,\)"):
        task.keyframes([0.5, 0.2])


def test_pick_and_place_with_the_ekf_estimates_the_payload_too():
    """joint_filter="ekf": the filter's mass state finds the object it is told about at
    the grasp; the estimates it gives the controller stay close to the truth."""
    result = task.pick_and_place((0.45, -0.2), 0.8, seed=0, model="true", joint_filter="ekf")
    assert result.success, result.reason
    assert result.placement_error_m < 0.005
    assert abs(result.mass_estimate_kg - 0.8) < 0.05 * 0.8
    log = result.log
    assert np.sqrt(np.mean((log.q_est - log.q) ** 2)) < 1e-3      # below the 1 mrad noise
    assert np.sqrt(np.mean((log.dq_est - log.dq) ** 2)) < 0.05


def test_the_tasks_ekf_follows_a_joint_breaking_away_from_stiction():
    """Seed 2 on the learned model: joint 7 sticks at the start of the approach, then
    slips. Without the filter's acceleration noise the estimate stayed at rest while the
    joint ran 0.077 rad away, and the guarded motion gave up."""
    result = task.pick_and_place((0.45, -0.2), 0.8, seed=2, joint_filter="ekf")
    assert result.success, result.reason
    log = result.log
    assert np.max(np.abs(log.q_est - log.q)) < 0.01


def test_the_tasks_ekf_starts_with_an_empty_hand():
    """Before the grasp the hand is empty, and the filter is sure of it: mass 0 +- 0.01 kg."""
    from pandalab.dynamics import PandaModel
    from pandalab.skills import EMPTY_HAND_STD

    with PandaModel() as model:
        f = task._joint_filter(task.TaskOptions(joint_filter="ekf"), model, None, 1e-3,
                               robot.Q_READY)
    assert f.payload_estimate == 0.0 and np.sqrt(f.P[-1, -1]) == pytest.approx(EMPTY_HAND_STD)

