import os
import subprocess
import sys

import numpy as np
import pybullet as p
import pytest
from conftest import random_configurations

from pandalab import SimulationClosedError, robot
from pandalab.dynamics import PandaModel
from pandalab.friction import JointFriction
from pandalab.sim import GRASP_LINK, HAND_LINK, CameraConfig, Faults, PandaSim


@pytest.fixture(scope="module")
def model():
    with PandaModel() as m:
        yield m


def test_defaults_match_the_design():
    with PandaSim() as sim:
        assert sim.dt == 1e-3
        assert p.getConnectionInfo(sim.client)["connectionMethod"] == p.DIRECT
        np.testing.assert_allclose(sim.q, robot.Q_READY)


def test_no_damping_kinetic_energy_is_conserved(model):
    """Under tau = G(q), M ddq + C dq = 0 conserves 1/2 dq^T M dq; Bullet's default
    damping of 0.04 would lose about 20% of it in 2 s."""
    with PandaSim(table=False) as sim:
        sim.reset(robot.Q_READY, dq=np.array([0.5, 0.0, 0.3, 0.0, 0.4, 0.0, 0.5]))

        def kinetic():
            return 0.5 * sim.dq @ model.mass_matrix(sim.q) @ sim.dq

        start = kinetic()
        for _ in range(2000):
            sim.step(model.gravity(sim.q))
        # Semi-implicit Euler drifts by about 2e-3 here; damping would take 0.2.
        assert kinetic() == pytest.approx(start, rel=1e-2)


def test_zero_torque_falls_under_gravity_and_clock_advances():
    with PandaSim(table=False) as sim:
        for _ in range(100):
            sim.step(np.zeros(7))
        assert sim.t == pytest.approx(0.1)
        assert np.linalg.norm(sim.q - robot.Q_READY) > 1e-3


def test_torque_is_clipped_to_the_limits(model):
    with PandaSim(table=False) as sim:
        q = sim.q
        sim.step(np.full(7, 1e3))
        # exact: the command is np.clip'ed to the limits
        np.testing.assert_array_equal(sim.tau_commanded, robot.joint_limits().tau_max)
        # The arm accelerated under the clipped torque, not the requested one.
        ddq = (sim.dq) / sim.dt
        expected = model.forward_dynamics(q, np.zeros(7), robot.joint_limits().tau_max)
        np.testing.assert_allclose(ddq, expected, atol=1e-6)


def test_gravity_compensation_holds_the_arm(model):
    with PandaSim() as sim:
        for _ in range(1000):
            sim.step(model.gravity(sim.q))
        assert np.max(np.abs(sim.q - robot.Q_READY)) < 1e-9


@pytest.mark.parametrize("iterations, creep", [(50, 1e-4), (200, 1e-7)])
def test_dry_friction_sticks_below_its_level(model, rng, iterations, creep):
    """0.8 mu on every joint for 0.2 s: a frictionless arm would move by ~1e-2 rad; the
    iterative solver leaves a creep that more iterations remove."""
    mu = robot.coulomb_friction_levels()
    with PandaSim(table=False, friction="dry", solver_iterations=iterations) as sim:
        for q in random_configurations(rng, 5):
            sim.reset(q)
            push = rng.choice([-1, 1], 7) * 0.8 * mu
            for _ in range(200):
                sim.step(model.gravity(q) + push)
            assert np.max(np.abs(sim.q - q)) < creep


def test_dry_friction_slips_above_its_level_and_stops_a_moving_arm(model):
    mu = robot.coulomb_friction_levels()
    with PandaSim(table=False, friction="dry") as sim:
        sim.reset(robot.Q_READY)
        push = np.zeros(7)
        push[0] = 3 * mu[0]
        for _ in range(200):
            sim.step(model.gravity(sim.q) + push)
        assert sim.q[0] - robot.Q_READY[0] > 1e-3
        # Coasting on gravity compensation alone, friction brings the arm to rest.
        for _ in range(2000):
            sim.step(model.gravity(sim.q))
        assert np.max(np.abs(sim.dq)) < 1e-6


def test_dry_friction_halves_the_acceleration_of_one_free_joint(model):
    """Joint 7 alone: tau = 2 mu gives (tau - mu) / M77, half the frictionless value."""
    levels = np.zeros(7)
    levels[6] = 0.5
    with PandaSim(table=False, friction=JointFriction("dry", levels)) as sim:
        q = robot.Q_READY
        tau = model.gravity(q)
        tau[6] += 1.0
        sim.step(tau)
        frictionless = model.forward_dynamics(q, np.zeros(7), tau)
        assert sim.dq[6] / sim.dt == pytest.approx(frictionless[6] / 2, rel=1e-6)


def test_viscous_friction_opposes_velocity_exactly(model, rng):
    b = np.full(7, 0.3)
    with PandaSim(table=False, friction=JointFriction("viscous", b)) as sim:
        q, dq, ddq = random_configurations(rng, 1)[0], rng.uniform(-1, 1, 7), np.zeros(7)
        sim.reset(q, dq)
        sim.step(model.inverse_dynamics(q, dq, ddq))
        expected = -np.linalg.solve(model.mass_matrix(q), b * dq)
        np.testing.assert_allclose((sim.dq - dq) / sim.dt, expected, atol=1e-6)


def hold_box(sim, mass):
    sim.reset(robot.Q_READY, fingers=0.02)
    box = sim.add_object(sim.link_pose(GRASP_LINK)[:3, 3], mass)
    sim.close_gripper()
    return box


def box_in_hand(sim, box):
    pos, _ = sim.object_pose(box)
    return (np.linalg.inv(sim.link_pose(HAND_LINK)) @ np.r_[pos, 1.0])[:3]


def test_grasp_holds_3kg_while_the_arm_moves_with_under_1mm_slip():
    with PandaSim() as sim, PandaModel(payload_mass=3.0, finger_opening=0.02) as loaded:
        box = hold_box(sim, 3.0)
        kp = np.array([600, 600, 600, 600, 250, 150, 50.0])
        kd = 2 * np.sqrt(kp) * np.sqrt([1, 1, 1, 1, 0.3, 0.3, 0.1])
        amplitude = np.array([0.4, 0.3, 0.3, 0.3, 0.4, 0.4, 0.4])  # up to 1.3 rad/s

        def pd_to(q_d):
            sim.step(loaded.gravity(sim.q) + kp * (q_d - sim.q) - kd * sim.dq)

        for _ in range(300):
            pd_to(robot.Q_READY)
        start = box_in_hand(sim, box)
        slip = 0.0
        for i in range(3000):
            pd_to(robot.Q_READY + amplitude * np.sin(np.pi * i * sim.dt))
            slip = max(slip, np.linalg.norm(box_in_hand(sim, box) - start))
        assert np.max(np.abs(sim.dq)) > 0.5  # it did move
        assert slip < 1e-3


def test_too_heavy_a_box_slips_out(model):
    with PandaSim() as sim:
        box = hold_box(sim, 8.0)
        for _ in range(500):
            sim.step(model.gravity(sim.q))
        assert sim.object_pose(box)[0][2] < 0.1


def test_gripper_opens_and_closes(model):
    with PandaSim() as sim:
        sim.reset(robot.Q_READY, fingers=0.0)
        sim.open_gripper()
        for _ in range(600):
            sim.step(model.gravity(sim.q))
        assert sim.fingers == pytest.approx(0.04, abs=1e-3)
        sim.close_gripper()
        for _ in range(600):
            sim.step(model.gravity(sim.q))
        assert sim.fingers == pytest.approx(0.0, abs=1e-3)


def test_joint_readings_are_noisy_seeded_and_unbiased():
    def readings(seed):
        with PandaSim(seed=seed, joint_noise_std=0.01, velocity_noise_std=0.05) as sim:
            return np.array([np.r_[sim.read_joints().q, sim.read_joints().dq]
                             for _ in range(2000)]), sim.q

    a, q_true = readings(7)
    b, _ = readings(7)
    np.testing.assert_array_equal(a, b)      # exact: the same seeded run twice
    assert np.std(a[:, :7] - q_true) == pytest.approx(0.01, rel=0.05)
    assert np.abs(np.mean(a[:, :7] - q_true)) < 1e-3
    c, _ = readings(8)
    assert not np.array_equal(a, c)


def camera_scene(model, **camera):
    sim = PandaSim(camera=CameraConfig(**camera))
    T_grasp = sim.link_pose(GRASP_LINK)
    box_xy = T_grasp[:2, 3] + np.array([0.03, -0.02])
    box = sim.add_object([*box_xy, 0.02], 0.2, colour=(0.1, 0.8, 0.1, 1))
    for _ in range(50):  # let the box settle on the table
        sim.step(model.gravity(sim.q))
    return sim, box


def test_camera_back_projects_the_box_top_to_its_true_position(model):
    sim, box = camera_scene(model)
    with sim:
        img = sim.camera_image()
        assert img.rgb.shape == (120, 160, 3) and img.rgb.dtype == np.uint8
        mask = img.segmentation == box
        assert mask.sum() > 20
        v, u = np.nonzero(mask)
        z = img.depth[v, u]
        K = img.K
        pts_cam = np.stack([(u + 0.5 - K[0, 2]) / K[0, 0] * z,
                            (v + 0.5 - K[1, 2]) / K[1, 1] * z, z, np.ones_like(z)])
        pts = (img.T_world_camera @ pts_cam)[:3].T
        true_pos, _ = sim.object_pose(box)
        top = pts[np.abs(pts[:, 2] - 0.04) < 3e-3]
        assert len(top) > 0.5 * len(pts)  # seen from above, mostly the top face
        np.testing.assert_allclose(top[:, :2].mean(axis=0), true_pos[:2], atol=3e-3)
        # The box is green in the picture.
        colour = img.rgb[mask].mean(axis=0)
        assert colour[1] > 2 * colour[0] and colour[1] > 2 * colour[2]


def test_camera_pose_looks_along_the_hand():
    with PandaSim() as sim:
        T = sim.camera_pose()
        np.testing.assert_allclose(T[:3, 2], sim.link_pose(HAND_LINK)[:3, 2], atol=1e-7)
        assert T[2, 2] < -0.99  # the ready pose looks straight down


def test_camera_noise_is_seeded():
    def depth(seed):
        with PandaSim(seed=seed, camera=CameraConfig(depth_noise_std=0.002)) as sim:
            return sim.camera_image().depth

    with PandaSim() as sim:
        clean = sim.camera_image().depth
    noisy = depth(3)
    np.testing.assert_array_equal(noisy, depth(3))      # exact: the same seeded run twice
    assert np.std(noisy - clean) == pytest.approx(0.002, rel=0.1)


def test_closed_sim_refuses_calls():
    sim = PandaSim()
    sim.close()
    assert sim.closed
    for call in (lambda: sim.q, lambda: sim.step(np.zeros(7)), sim.camera_image,
                 lambda: sim.reset(robot.Q_READY)):
        with pytest.raises(SimulationClosedError, match="closed"):
            call()
    sim.close()  # closing twice is harmless


@pytest.mark.parametrize("call, match", [
    (lambda s: s.step(np.zeros(6)), r"tau must have shape \(7,\), got \(6,\)"),
    (lambda s: s.step(np.r_[np.zeros(6), np.inf]), r"tau\[6\] = inf is not finite"),
    (lambda s: s.reset(np.r_[robot.Q_READY[:3], 0.5, robot.Q_READY[4:]]),
     r"q\[3\] = 0.5000 rad is outside \[-3.0718, -0.0698\]"),
    (lambda s: s.reset(robot.Q_READY, dq=np.full(7, 5.0)), r"dq\[0\] = 5.0000 rad/s"),
    (lambda s: s.add_object([0.5, 0, 0.02], mass=-1.0), r"mass = -1.0 is outside"),
    (lambda s: s.add_object([0.5, 0, 0.02], mass=1.0, size=(0.04, 0.04, 0)), r"size"),
    (lambda s: s.add_object([0.5, 0, 0.02], mass=1.0, colour=(2, 0, 0, 1)), r"colour"),
    (lambda s: s.open_gripper(0.2), r"width = 0.2 is outside"),
])
def test_bad_input_is_rejected(call, match):
    with PandaSim() as sim:
        with pytest.raises(ValueError, match=match):
            call(sim)


@pytest.mark.parametrize("kwargs, match", [
    ({"dt": 0.0}, "dt = 0.0"),
    ({"friction": "sticky"}, "friction must be one of"),
    ({"joint_noise_std": -1.0}, "joint_noise_std"),
])
def test_bad_options_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PandaSim(**kwargs)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"seed": -1}, r"seed must be a non-negative integer, got -1"),
    ({"seed": "a"}, r"seed must be a non-negative integer, got 'a'"),
    ({"seed": 2.5}, r"seed must be a non-negative integer, got 2.5"),
    ({"solver_iterations": 0}, r"solver_iterations = 0 must be an integer in \[1, 10000\]"),
    ({"solver_iterations": -5}, r"solver_iterations = -5 must be an integer in \[1, 10000\]"),
    ({"solver_iterations": float("nan")}, r"solver_iterations = nan must be an integer in"),
    ({"solver_iterations": 10**12}, r"solver_iterations = 1000000000000 must be an integer"),
    ({"camera": "hand"}, r"camera must be a pandalab.sim.CameraConfig, got str"),
])
def test_bad_seeds_and_solver_settings_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PandaSim(**kwargs)


@pytest.mark.parametrize("seed", [None, 0, 7, np.int64(3), 2**40])
def test_good_seeds_are_taken(seed):
    with PandaSim(seed=seed, solver_iterations=np.int64(20)) as sim:
        sim.step(np.zeros(7))


@pytest.mark.parametrize(("size", "match"), [
    ((0.0, 0.1, 0.1), r"size\[0\] = 0.0 m is outside \(0.0, 10.0\]"),
    ((0.1, -1.0, 1.0), r"size\[1\] = -1.0 m is outside \(0.0, 10.0\]"),
    ((0.1, 0.1, 1e300), r"size\[2\] = 1e\+300 m is outside \(0.0, 10.0\]"),
    ((0.1, np.nan, 0.1), r"size\[1\] = nan is not finite"),
])
def test_obstacles_need_a_size(size, match):
    with PandaSim() as sim:
        with pytest.raises(ValueError, match=match):
            sim.add_obstacle([0.5, 0.0, 0.2], size)
        sim.add_obstacle([0.5, 0.0, 0.2], (10.0, 0.1, 0.1))      # the bound itself is fine


def test_unknown_bodies_and_links_are_named_with_the_valid_ones():
    with PandaSim() as sim:
        box = sim.add_object([0.5, 0.0, 0.02], 0.2)
        valid = sorted([sim.body, sim.table, box])
        with pytest.raises(ValueError, match=rf"body = 12345 is not a body of this "
                           rf"simulation; valid ids are \[{', '.join(map(str, valid))}\]"):
            sim.object_pose(12345)
        with pytest.raises(ValueError, match="body = True"):
            sim.object_pose(True)
        for link in (99, -5, 1.5):
            with pytest.raises(ValueError, match=rf"link = {link} must be an integer in "
                               r"\[0, 11\]"):
                sim.link_pose(link)
        for body in valid:
            assert np.isfinite(sim.object_pose(body)[0]).all()
        assert np.isfinite(sim.link_pose(11)).all() and np.isfinite(sim.link_pose(0)).all()


@pytest.mark.parametrize(("config", "match"), [
    ({"width": 0}, r"width = 0 must be an integer in \[1, 4096\]"),
    ({"height": 100_000}, r"height = 100000 must be an integer in \[1, 4096\]"),
    ({"width": 160.0}, r"width = 160.0 must be an integer"),
    ({"fov_vertical_deg": -10.0}, r"fov_vertical_deg = -10.0 deg is outside \(0.0, 180.0\)"),
    ({"fov_vertical_deg": 180.0}, r"fov_vertical_deg = 180.0 deg is outside \(0.0, 180.0\)"),
    ({"near": 0.0}, r"near = 0.0 m is outside \(0.0, 10.0\]"),
    ({"near": np.nan}, r"near = nan m is outside"),
    ({"far": 0.01}, r"far = 0.01 m is outside \(0.02, 1000.0\]"),
    ({"near": 0.5, "far": 0.5}, r"far = 0.5 m is outside \(0.5, 1000.0\]"),
    ({"depth_noise_std": -0.1}, r"depth_noise_std = -0.1 m is outside \[0.0, 1.0\]"),
    ({"rgb_noise_std": np.inf}, r"rgb_noise_std = inf is outside \[0.0, 255.0\]"),
])
def test_camera_config_is_checked_when_built(config, match):
    with pytest.raises(ValueError, match=match):
        CameraConfig(**config)


def test_sims_do_not_leak_physics_clients():
    code = ("import pybullet as p\nfrom pandalab.sim import PandaSim\n"
            "for _ in range(20):\n    with PandaSim() as s: pass\n"
            "c = p.connect(p.DIRECT); print(c)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env={**os.environ, "PYTHONWARNINGS": "ignore"})
    assert out.stdout.strip().splitlines()[-1] == "0"


def test_set_payload_is_a_point_mass_at_the_grasp_point():
    q = robot.Q_READY + 0.1
    tau_probe = np.array([1.0, 0.0, 0.5, 0.0, 0.0, 0.2, 0.0])
    with PandaSim(table=False) as sim, PandaModel(payload_mass=1.5) as truth:
        sim.set_payload(1.5)
        sim.reset(q)
        tau = truth.gravity(q) + tau_probe
        sim.step(tau)
        np.testing.assert_allclose(sim.dq / sim.dt, truth.forward_dynamics(q, np.zeros(7), tau),
                                   atol=1e-6)
        assert sim.payload_mass == 1.5
        with pytest.raises(ValueError, match="mass = 3.5"):
            sim.set_payload(3.5)


def test_faults_drop_and_spike_readings_and_lose_frames_repeatably():
    def run(seed):
        faults = Faults(reading_dropout=0.3, reading_spikes=0.2, frame_dropout=0.5)
        with PandaSim(seed=seed, faults=faults) as sim:
            readings = [sim.read_joints() for _ in range(1000)]
            frames = [sim.camera_image() is None for _ in range(10)]
            return readings, frames, sim.fault_log
    readings, frames, log = run(1)
    dropped = sum(r is None for r in readings)
    assert dropped == log.readings_dropped and 200 < dropped < 400
    spiked = [r for r in readings if r is not None and np.abs(r.q - robot.Q_READY).max() > 0.04]
    assert len(spiked) == log.readings_spiked > 100
    assert sum(frames) == log.frames_dropped > 0
    again = run(1)
    assert [r is None for r in again[0]] == [r is None for r in readings] and again[1] == frames


def test_an_occluded_object_is_not_in_the_picture_and_stays_put(model):
    with PandaSim(faults=Faults(occlusion=(0.0, 0.05))) as sim:
        box = sim.add_object([0.42, 0.06, 0.02], 0.3)
        before = sim.object_pose(box)
        hidden = sim.camera_image()
        assert not np.any(hidden.segmentation == box)
        # exact: the pose is saved and set back for the render, not computed
        np.testing.assert_array_equal(sim.object_pose(box)[0], before[0])
        for _ in range(60):
            sim.step(model.gravity(sim.q))
        assert np.any(sim.camera_image().segmentation == box)
        assert sim.fault_log.frames_occluded == 1


def test_weak_motors_clip_the_command():
    with PandaSim(faults=Faults(torque_scale=0.5)) as sim:
        sim.step(np.full(7, 1000.0))
        np.testing.assert_allclose(sim.tau_commanded, 0.5 * sim.limits.tau_max)


@pytest.mark.parametrize(("kwargs", "match"), [
    (dict(reading_dropout=1.5), r"reading_dropout = 1.5 is outside \[0, 1.0\]"),
    (dict(torque_scale=0.0), r"torque_scale = 0.0 is outside \(0, 1.0\]"),
    (dict(occlusion=(2.0, 1.0)), "must be a window"),
    (dict(mass_change=(0.5, -1.0)), "mass_change mass = -1.0"),
])
def test_bad_faults_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Faults(**kwargs)


def test_the_torque_sensors_read_the_gravity_load_that_stiction_partly_carries(model):
    """Commanding 97 % of G(q), the arm is held by the PD and stiction together; the
    sensors behind the gears read G(q) all the same."""
    q0 = robot.Q_READY + np.array([0.1, 0.2, -0.1, 0.1, 0.05, 0.1, 0.0])
    with PandaSim(table=False, friction="dry") as sim:
        sim.reset(q0)
        for _ in range(500):
            sim.step(0.97 * model.gravity(sim.q) - 200 * (sim.q - q0) - 20 * sim.dq)
        carried = model.gravity(sim.q) - sim.tau_commanded
        assert np.abs(carried).max() > 0.1          # the friction motors carry some of it
        np.testing.assert_allclose(sim.read_torques(), model.gravity(sim.q), atol=1e-3)


def test_the_torque_sensors_read_the_arm_s_dynamics_while_it_moves(model, rng):
    """Pushed above the dry level, a slipping arm's sensors read M ddq + C dq + G,
    the torque that reached the links: the command minus the friction."""
    with PandaSim(table=False, friction="dry") as sim:
        q, dq = random_configurations(rng, 1)[0], rng.uniform(-0.5, 0.5, 7)
        sim.reset(q, dq)
        tau = model.gravity(q) + rng.uniform(-2, 2, 7)
        sim.step(tau)
        ddq = (sim.dq - dq) / sim.dt
        np.testing.assert_allclose(sim.read_torques(), model.inverse_dynamics(q, dq, ddq),
                                   atol=2e-2)


def test_torque_noise_is_seeded_and_leaves_the_joint_readings_as_they_were():
    def run(torque_noise_std):
        with PandaSim(seed=3, joint_noise_std=1e-3, torque_noise_std=torque_noise_std) as sim:
            torques, joints = [], []
            for _ in range(500):
                torques.append(sim.read_torques())
                joints.append(sim.read_joints().q)
            return np.array(torques), np.array(joints)

    quiet, joints_quiet = run(0.0)
    noisy, joints_noisy = run(0.05)
    np.testing.assert_array_equal(joints_quiet, joints_noisy)     # exact: its own stream
    assert np.std(noisy - quiet) == pytest.approx(0.05, rel=0.05)
    np.testing.assert_array_equal(run(0.05)[0], noisy)             # exact: seeded


def test_a_bad_torque_noise_is_named():
    with pytest.raises(ValueError, match="torque_noise_std"):
        PandaSim(torque_noise_std=-0.1)
