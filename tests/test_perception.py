import numpy as np
import pytest

from pandalab import kinematics, perception, robot
from pandalab.dynamics import PandaModel
from pandalab.sim import GRASP_LINK, PandaSim

RED = (0.85, 0.1, 0.1, 1.0)
BLUE = (0.1, 0.2, 0.9, 1.0)


@pytest.fixture(scope="module")
def scene():
    """The ready pose looking down at a red box on the table."""
    sim = PandaSim()
    model = PandaModel()
    xy = sim.link_pose(GRASP_LINK)[:2, 3] + [0.04, 0.02]
    box = sim.add_object([*xy, 0.02], 0.3, colour=RED)
    for _ in range(50):
        sim.step(model.gravity(sim.q))
    yield sim, box
    sim.close()
    model.close()


def test_detection_matches_the_segmentation_ground_truth(scene):
    sim, box = scene
    image = sim.camera_image()
    det = perception.detect(image, RED)
    truth = image.segmentation == box
    assert det is not None
    overlap = (det.mask & truth).sum() / truth.sum()
    assert overlap > 0.9 and (det.mask & ~truth).sum() <= 0.05 * truth.sum()


def test_back_projected_detection_lands_on_the_box_top(scene):
    sim, box = scene
    image = sim.camera_image()
    det = perception.detect(image, RED)
    p = perception.back_project(det.u, det.v, det.depth, image.K, image.T_world_camera)
    true_pos, _ = sim.object_pose(box)
    np.testing.assert_allclose(p[:2], true_pos[:2], atol=4e-3)
    assert p[2] == pytest.approx(0.04, abs=3e-3)  # the top face, 4 cm above the table


def test_camera_pose_from_kinematics_matches_the_simulators(scene):
    sim, _ = scene
    np.testing.assert_allclose(kinematics.fk(sim.q, "camera"), sim.camera_pose(), atol=1e-6)


def test_project_inverts_back_project():
    K = np.array([[100.0, 0, 80], [0, 100.0, 60], [0, 0, 1]])
    T = kinematics.fk(robot.Q_READY, "camera")
    p = perception.back_project(30.5, 70.2, 0.6, K, T)
    np.testing.assert_allclose(perception.project(p, K, T), [30.5, 70.2, 0.6], atol=1e-9)


def test_project_jacobian_matches_finite_differences():
    K = np.array([[100.0, 0, 80], [0, 100.0, 60], [0, 0, 1]])
    T = kinematics.fk(robot.Q_READY, "camera")
    p = perception.back_project(50, 40, 0.5, K, T)
    h = 1e-6
    numeric = np.column_stack([(perception.project(p + h * e, K, T)
                                - perception.project(p - h * e, K, T)) / (2 * h)
                               for e in np.eye(3)])
    np.testing.assert_allclose(perception.project_jacobian(p, K, T), numeric, atol=1e-6)


def test_another_colour_is_not_detected(scene):
    sim, _ = scene
    assert perception.detect(sim.camera_image(), BLUE) is None


def test_object_out_of_view_gives_no_detection():
    with PandaSim() as sim:
        sim.add_object([0.45, -0.6, 0.02], 0.3, colour=RED)  # far to the side
        assert perception.detect(sim.camera_image(), RED) is None


def test_partly_occluded_object_is_still_located(scene):
    sim, box = scene
    true_pos, _ = sim.object_pose(box)
    cover = sim.add_obstacle([true_pos[0] - 0.02, true_pos[1], 0.06], (0.03, 0.08, 0.005))
    try:
        image = sim.camera_image()
        det = perception.detect(image, RED)
        visible = (image.segmentation == box).sum()
        assert det is not None and det.n_pixels <= visible
        p = perception.back_project(det.u, det.v, det.depth, image.K, image.T_world_camera)
        assert np.linalg.norm(p[:2] - true_pos[:2]) < 0.025  # biased to the visible half
    finally:
        import pybullet as pb

        pb.removeBody(cover, physicsClientId=sim.client)


def test_bad_depth_is_rejected():
    with pytest.raises(ValueError, match="depth = -1"):
        perception.back_project(1, 1, -1, np.eye(3), np.eye(4))
    with pytest.raises(ValueError, match="behind the camera"):
        perception.project([0, 0, -1], np.eye(3), np.eye(4))


def test_scan_locates_the_box_within_5mm_after_20_noisy_detections():
    """The chapter's scan: 1 cm depth noise, 1 mrad joint noise, pose from the joint filter."""
    from pandalab.estimation import JointFilter, LandmarkFilter
    from pandalab.sim import CameraConfig

    camera = CameraConfig(depth_noise_std=0.01, rgb_noise_std=5.0)
    with PandaSim(seed=0, joint_noise_std=1e-3, camera=camera) as sim, PandaModel() as model:
        box = sim.add_object([0.42, 0.06, 0.02], 0.3, colour=RED)
        joint_filter = JointFilter(sim.dt, 1e-3, model=model)
        kp, kd = np.array([300, 300, 300, 300, 60, 60, 20.0]), np.array([30, 30, 30, 30, 6, 6, 2.0])
        views = [(0, 0), (0.1, 0), (-0.1, 0), (0, 0.08), (0, -0.08)]
        landmark = None
        for i in range(20):
            q_view = robot.Q_READY + np.r_[views[i % 5], np.zeros(5)]
            for _ in range(150):
                joint_filter.update(sim.read_joints().q)
                sim.step(model.gravity(joint_filter.q) + kp * (q_view - joint_filter.q)
                         - kd * joint_filter.dq)
                joint_filter.predict(sim.tau_commanded)
            image = sim.camera_image()
            T = kinematics.fk(joint_filter.q, "camera")
            det = perception.detect(image, RED)
            assert det is not None
            if landmark is None:
                landmark = LandmarkFilter(
                    perception.back_project(det.u, det.v, det.depth, image.K, T))
            else:
                landmark.update(det, image.K, T)
        top = sim.object_pose(box)[0] + [0, 0, 0.02]
        assert np.linalg.norm(landmark.p - top) < 5e-3
        assert landmark.n_updates == 19


def test_projection_of_a_far_point_stays_finite():
    # f x / z is computed as f (x / z): a point 1e306 m away along a finite ray does
    # not overflow (the fuzz test found inf there).
    K = np.array([[144.85281374, 0.0, 80.0], [0.0, 144.85281374, 60.0], [0.0, 0.0, 1.0]])
    far = np.full(3, 1.24104813e306)
    z = perception.project(far, K, np.eye(4))
    np.testing.assert_allclose(z[:2], K[:2, :2] @ [1.0, 1.0] + K[:2, 2], rtol=1e-12)
    assert np.all(np.isfinite(perception.project_jacobian(far, K, np.eye(4))))
