"""The robot's software as step(reading) -> torque, and the loop that runs it."""

import numpy as np
import pytest

from pandalab import control, loop, robot, trajectory
from pandalab.dynamics import PandaModel
from pandalab.estimation import JointFilter
from pandalab.sim import JointReading, PandaSim

DT = 1e-3


@pytest.fixture(scope="module")
def model():
    with PandaModel() as m:
        yield m


def motion():
    q1 = robot.Q_READY + np.r_[0.3, -0.2, 0.2, 0.3, -0.2, 0.3, 0.4]
    return trajectory.time_parameterize([robot.Q_READY, q1])


def adaptive(model):
    return control.AdaptiveController(model, DT, m_hat=1.5,
                                      coulomb=robot.coulomb_friction_levels())


def joint_filter(model, coulomb=None):
    return JointFilter(DT, 1e-3, model=model, sigma_acc=2.0, coulomb=coulomb)


def readings(rng, n):
    traj = motion()
    q_d, dq_d, _ = traj.sample_many(np.arange(n) * DT)
    return [JointReading(q + rng.normal(0, 1e-3, 7), dq) for q, dq in zip(q_d, dq_d,
                                                                         strict=True)]


def test_a_step_is_update_command_predict_with_the_payload_estimate(model, rng):
    """step() does what the loop's four lines did by hand, in that order, exactly
    (the same computations on the same numbers: equality is the claim)."""
    ctrl_a, ctrl_b = adaptive(model), adaptive(model)
    filt_a = joint_filter(model, ctrl_a.coulomb)
    filt_b = joint_filter(model, ctrl_b.coulomb)
    software = loop.RobotSoftware(ctrl_a, DT, filt_a)
    software.follow(motion())
    q_d, dq_d, ddq_d = motion().sample_many(np.arange(50) * DT)
    for k, reading in enumerate(readings(rng, 50)):
        tau = software.step(reading)
        filt_b.update(reading.q)
        expected = ctrl_b.command(filt_b.q, filt_b.dq, q_d[k], dq_d[k], ddq_d[k])
        filt_b.predict(expected, ctrl_b.m_hat)
        np.testing.assert_array_equal(tau, expected)
        np.testing.assert_array_equal(filt_a.q, filt_b.q)
    assert software.k == 50


def test_a_filter_with_its_own_payload_state_gets_no_payload_input(model, rng):
    """RobotSoftware with a JointEKF: predict(tau) alone, the same as by hand."""
    from pandalab.joint_ekf import JointEKF

    ctrl_a, ctrl_b = adaptive(model), adaptive(model)
    filt_a, filt_b = (JointEKF(DT, 1e-3, model=model, payload_std=1.0) for _ in range(2))
    software = loop.RobotSoftware(ctrl_a, DT, filt_a)
    software.follow(motion())
    q_d, dq_d, ddq_d = motion().sample_many(np.arange(20) * DT)
    for k, reading in enumerate(readings(rng, 20)):
        tau = software.step(reading)
        filt_b.update(reading.q)
        expected = ctrl_b.command(filt_b.q, filt_b.dq, q_d[k], dq_d[k], ddq_d[k])
        filt_b.predict(expected)
        np.testing.assert_array_equal(tau, expected)
        np.testing.assert_array_equal(filt_a.kf.x, filt_b.kf.x)


def test_the_filter_takes_the_payload_as_an_input_and_predicts_as_the_older_model(model, rng):
    """JointFilter.predict(tau, m) without the controller = EstimatedPayloadModel's."""
    ctrl = adaptive(model)
    ctrl.m_hat = 2.0
    older = control.EstimatedPayloadModel(model, ctrl)
    q0 = robot.Q_READY + 0.1
    new = JointFilter(DT, 1e-3, model=model, coulomb=ctrl.coulomb, q0=q0)
    for _ in range(5):
        tau = rng.uniform(-5, 5, 7)
        old_acc = older.forward_dynamics(new.q, new.dq, tau)
        np.testing.assert_allclose(new.predicted_acceleration(tau, 2.0), old_acc,
                                   rtol=0, atol=1e-9)
        new.predict(tau, 2.0)
    assert not any(v is ctrl for v in vars(new).values())


def test_a_missing_reading_leaves_the_prediction_or_the_last_reading(model, rng):
    first, second = readings(rng, 2)
    with_filter = loop.RobotSoftware(control.PDGravity(model), DT, joint_filter(model))
    with_filter.follow(motion())
    with_filter.step(first)
    predicted = with_filter.joint_filter.q
    q, _ = with_filter.estimate(None)
    np.testing.assert_array_equal(q, predicted)

    bare = loop.RobotSoftware(control.PDGravity(model), DT)
    bare.follow(motion())
    with pytest.raises(RuntimeError, match="no joint reading yet"):
        bare.step(None)
    bare.step(second)
    q, _ = bare.estimate(None)
    np.testing.assert_array_equal(q, second.q)


def test_the_reference_is_held_at_the_end_of_the_motion(model):
    software = loop.RobotSoftware(control.PD(), DT)
    traj = motion()
    software.follow(traj, duration=traj.duration + 0.05)
    software.k = len(software.reference_samples[0]) + 10
    np.testing.assert_allclose(software.reference[0], traj.sample(traj.duration)[0], atol=1e-9)
    fresh = loop.RobotSoftware(control.PD(), DT)
    with pytest.raises(RuntimeError, match="call follow"):
        _ = fresh.reference


def test_run_drives_the_software_on_the_simulator(model):
    traj = motion()
    with PandaSim(seed=3, joint_noise_std=1e-3) as sim:
        sim.reset(robot.Q_READY)
        ctrl = control.AdaptiveController(model, DT)
        log = loop.run(sim, ctrl, traj, joint_filter=joint_filter(model))
    assert log.q.shape == (len(log.t), 7) and log.stopped is None
    assert log.max_error() < 0.01


def test_a_run_that_stops_at_its_first_period_returns_its_reason(model):
    with PandaSim(seed=3) as sim:
        sim.reset(robot.Q_READY)
        far = trajectory.time_parameterize([robot.Q_READY + 0.5, robot.Q_READY + 0.5])
        log = loop.run(sim, control.PD(), far, duration=0.1, record=lambda: np.zeros(3),
                       max_error=0.1)
    assert len(log.t) == 0 and log.recorded.shape[0] == 0
    assert log.stopped.startswith("tracking lost at t = 0.000 s")


def test_stop_if_ends_the_run_with_its_reason_and_the_time(model):
    seen = []

    def stop_after_ten(q, dq):
        seen.append((q.copy(), dq.copy()))
        return "enough" if len(seen) > 10 else None

    with PandaSim(seed=3) as sim:
        sim.reset(robot.Q_READY)
        log = loop.run(sim, control.PD(), motion(), stop_if=stop_after_ten)
    assert len(log.t) == 10 and len(seen) == 11
    assert log.stopped == "enough, at t = 0.010 s (0.010 s into this motion)"
    np.testing.assert_array_equal(seen[9][0], log.q_est[9])   # given the estimate


def test_the_old_names_in_control_still_import():
    assert control.run is loop.run and control.RunLog is loop.RunLog
    assert control.first_reading is loop.first_reading
    from pandalab.control import RunLog, run  # noqa: F401
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        control.nothing  # noqa: B018
