"""The object's estimate: the landmark EKF and UKF with the camera pose's uncertainty
and the detection error that every detection shares."""

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter
from scipy import stats

from pandalab import filter_trials, kinematics, perception, robot, task
from pandalab.dynamics import PandaModel
from pandalab.estimation import JointFilter
from pandalab.landmark import LandmarkFilter, UnscentedLandmarkFilter, projection_joint_jacobian
from pandalab.perception import Detection
from pandalab.sim import CameraConfig, PandaSim

K = CameraConfig().intrinsics()
Q = robot.Q_READY
T = kinematics.fk(Q, "camera")
P_TRUE = T[:3, 3] + T[:3, :3] @ np.array([0.02, -0.01, 0.4])   # 0.4 m in front
P_Q = np.diag(np.full(7, 2e-4**2))


def _detection(z) -> Detection:
    return Detection(float(z[0]), float(z[1]), float(z[2]), 100, None)


def test_projection_joint_jacobian_matches_finite_differences():
    eps = 1e-6
    numeric = np.column_stack([
        (perception.project(P_TRUE, K, kinematics.fk(Q + eps * e, "camera"))
         - perception.project(P_TRUE, K, kinematics.fk(Q - eps * e, "camera"))) / (2 * eps)
        for e in np.eye(7)])
    analytic = projection_joint_jacobian(P_TRUE, K, Q)
    assert analytic.shape == (3, 7)
    np.testing.assert_allclose(analytic, numeric, rtol=1e-6, atol=1e-6)
    assert np.abs(analytic[:2]).max() > 10.0    # pixels per radian: not a zero Jacobian


def test_the_pose_uncertainty_adds_to_the_detection_noise():
    f = LandmarkFilter(P_TRUE)
    H_q = projection_joint_jacobian(P_TRUE, K, Q)
    np.testing.assert_allclose(f.measurement_noise(K, Q, P_Q), f.R + H_q @ P_Q @ H_q.T,
                               rtol=1e-12)
    np.testing.assert_array_equal(f.measurement_noise(K), f.R)
    # 0.2 mrad on seven joints at 0.4 m: about a tenth of a pixel, more than nothing.
    extra = np.sqrt(np.diag(f.measurement_noise(K, Q, P_Q) - f.R))
    assert 0.02 < extra[0] < 1.0 and 0.02 < extra[1] < 1.0


def test_without_its_bias_the_filter_is_filterpys_ekf_of_the_position():
    z = perception.project(P_TRUE, K, T) + [0.7, -0.4, 0.003]
    f = LandmarkFilter(P_TRUE + 0.01, sigma_bias_pixel=0.0, sigma_bias_depth=0.0)
    assert f.dim_bias == 0
    R = f.measurement_noise(K, Q, P_Q)       # H_q at the prior, where update takes it
    f.update(_detection(z), K, T, q=Q, P_q=P_Q)
    ekf = ExtendedKalmanFilter(3, 3)
    ekf.x, ekf.P = (P_TRUE + 0.01).reshape(-1, 1), np.eye(3) * 0.05**2
    ekf.update(z.reshape(-1, 1), lambda x: perception.project_jacobian(x[:, 0], K, T),
               lambda x: perception.project(x[:, 0], K, T).reshape(-1, 1),
               R=R)
    np.testing.assert_allclose(f.p, ekf.x[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(f.P, ekf.P, rtol=1e-9, atol=1e-15)


def test_one_update_by_hand():
    """K = P H' (H P H' + R)^-1, x = x + K (z - h(x)), P = (I - K H) P (I - K H)' + K R K'."""
    f = LandmarkFilter(P_TRUE + [0.01, -0.005, 0.02])
    x, P = np.r_[P_TRUE + [0.01, -0.005, 0.02], 0, 0, 0], f.ekf.P.copy()
    z = perception.project(P_TRUE, K, T)
    H = np.hstack([perception.project_jacobian(x[:3], K, T), np.eye(3)])
    R = f.measurement_noise(K, Q, P_Q)
    gain = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    x = x + gain @ (z - perception.project(x[:3], K, T))
    I_KH = np.eye(6) - gain @ H
    f.update(_detection(z), K, T, q=Q, P_q=P_Q)
    np.testing.assert_allclose(f.p, x[:3], atol=1e-12)
    np.testing.assert_allclose(f.bias, x[3:], atol=1e-12)
    np.testing.assert_allclose(f.P, (I_KH @ P @ I_KH.T + gain @ R @ gain.T)[:3, :3],
                               rtol=1e-9, atol=1e-15)


def test_the_shared_bias_floors_the_covariance():
    """From one view the shared error and p are one: P stops at the bias's size, where
    the filter of p alone shrinks as 1/n."""
    z = perception.project(P_TRUE, K, T)
    with_bias = LandmarkFilter.from_detection(_detection(z), K, T, sigma_pixel=0.3,
                                              sigma_depth=1e-3)
    alone = LandmarkFilter.from_detection(_detection(z), K, T, sigma_pixel=0.3,
                                          sigma_depth=1e-3, sigma_bias_pixel=0.0,
                                          sigma_bias_depth=0.0)
    for _ in range(99):
        with_bias.update(_detection(z), K, T)
        alone.update(_detection(z), K, T)
    J = np.linalg.inv(perception.project_jacobian(P_TRUE, K, T))
    floor = J @ np.diag([0.4**2, 0.4**2, 0.0025**2]) @ J.T      # the default bias
    assert np.trace(with_bias.P) > 0.9 * np.trace(floor)
    assert np.trace(alone.P) < 0.02 * np.trace(floor)


def test_from_detection_starts_at_the_back_projection_with_its_covariance():
    z = perception.project(P_TRUE, K, T)
    f = LandmarkFilter.from_detection(_detection(z), K, T, q=Q, P_q=P_Q)
    np.testing.assert_allclose(f.p, P_TRUE, atol=1e-9)
    # The bias is one more noise to a single detection: P = (P0^-1 + H' (R + B)^-1 H)^-1.
    H = perception.project_jacobian(P_TRUE, K, T)
    R_b = f.measurement_noise(K, Q, P_Q) + np.diag([0.4**2, 0.4**2, 0.0025**2])
    expected = np.linalg.inv(np.eye(3) / 0.05**2 + H.T @ np.linalg.solve(R_b, H))
    assert f.n_updates == 1
    np.testing.assert_allclose(f.P, expected, rtol=1e-6, atol=1e-12)
    assert np.trace(f.P) < 0.1 * 3 * 0.05**2
    with pytest.raises(ValueError, match="got None: a filter needs a first detection"):
        LandmarkFilter.from_detection(None, K, T)


def test_the_ukf_agrees_with_the_ekf_where_h_is_nearly_linear():
    rng = np.random.default_rng(3)
    z0 = perception.project(P_TRUE, K, T)
    ekf = LandmarkFilter(P_TRUE + 0.002, 0.005, sigma_pixel=0.3, sigma_depth=1e-3)
    ukf = UnscentedLandmarkFilter(P_TRUE + 0.002, 0.005, sigma_pixel=0.3, sigma_depth=1e-3)
    for _ in range(10):
        det = _detection(z0 + rng.normal(0, [0.3, 0.3, 1e-3]))
        assert ekf.update(det, K, T, q=Q, P_q=P_Q) and ukf.update(det, K, T, q=Q, P_q=P_Q)
    assert np.linalg.norm(ukf.p - ekf.p) < 2e-5
    np.testing.assert_allclose(ukf.P, ekf.P, rtol=0.05, atol=1e-9)
    assert not ukf.update(None, K, T) and ukf.n_updates == 10


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"sigma_bias_pixel": -0.1}, r"sigma_bias_pixel = -0.1 px is outside \[0.0, 100.0\]"),
    ({"sigma_bias_depth": np.nan}, r"sigma_bias_depth = nan m is outside \[0.0, 1.0\]"),
    ({"sigma_bias_depth": 2.0}, r"sigma_bias_depth = 2.0 m is outside \[0.0, 1.0\]"),
])
@pytest.mark.parametrize("cls", [LandmarkFilter, UnscentedLandmarkFilter])
def test_a_bad_bias_std_is_refused(cls, kwargs, match):
    with pytest.raises(ValueError, match=match):
        cls(P_TRUE, **kwargs)


@pytest.mark.parametrize(("extra", "match"), [
    ({"P_q": P_Q}, r"q is required with P_q"),
    ({"q": Q, "P_q": np.eye(6)}, r"P_q must be a scalar, shape \(7,\) or \(7, 7\), got shape"),
    ({"q": Q, "P_q": -P_Q}, r"P_q must be positive definite"),
    ({"q": Q, "P_q": np.full((7, 7), np.nan)}, r"P_q contains NaN or inf"),
    ({"q": Q[:6], "P_q": P_Q}, r"q must have shape \(7,\)"),
])
def test_a_bad_joint_covariance_is_refused_and_changes_nothing(extra, match):
    f = LandmarkFilter(P_TRUE)
    before = f.P
    with pytest.raises(ValueError, match=match):
        f.update(_detection(perception.project(P_TRUE, K, T)), K, T, **extra)
    assert f.n_updates == 0 and np.array_equal(f.P, before)


# ------------------------------------------------ the filter that runs, in the simulator
RUNS, LOOKS, SETTLE = 12, 20, 150


def _scan(model, seed):
    """The task's look-around at the first search view over a box anywhere in the
    region, 1 cm depth noise: each detection with the joint filter's q and P_qq."""
    rng = np.random.default_rng(seed)
    xy = [rng.uniform(*task.OBJECT_REGION_X), rng.uniform(*task.OBJECT_REGION_Y)]
    q_view = kinematics.ik(task.hand_down(task.SEARCH_VIEWS[0]), frame="camera", rng=0)
    camera = CameraConfig(depth_noise_std=0.01, rgb_noise_std=5.0)
    looks = []
    with PandaSim(seed=seed, joint_noise_std=1e-3, camera=camera) as sim:
        box = sim.add_object([*xy, task.OBJECT_SIZE[2] / 2], 0.3, size=task.OBJECT_SIZE,
                             colour=task.OBJECT_COLOUR)
        sim.reset(q_view)
        joint_filter = JointFilter(sim.dt, 1e-3, model=model, q0=q_view)
        for i in range(LOOKS):
            q_d = q_view.copy()
            q_d[:2] += task.LOOK_AROUND[i % len(task.LOOK_AROUND)]
            filter_trials.hold(sim, joint_filter, model, q_d, SETTLE)
            image = sim.camera_image()
            looks.append((perception.detect(image, task.OBJECT_COLOUR,
                                            nearest_face=task.TOP_FACE_BAND),
                          image.K, joint_filter.q, joint_filter.P[:7, :7]))
        top = sim.object_pose(box)[0] + [0.0, 0.0, task.OBJECT_SIZE[2] / 2]
    return top, looks


def _fuse(looks, pose: bool, **noise):
    landmark = None
    for detection, K_image, q, P_q in looks:
        extra = {"q": q, "P_q": P_q} if pose else {}
        T_camera = kinematics.fk(q, "camera")
        if landmark is None:
            landmark = LandmarkFilter.from_detection(detection, K_image, T_camera, **extra,
                                                     **noise)
        else:
            landmark.update(detection, K_image, T_camera, **extra)
    return landmark


@pytest.fixture(scope="module")
def scans():
    with PandaModel() as model:
        return [_scan(model, seed) for seed in range(2000, 2000 + RUNS)]


def test_the_object_estimate_is_calibrated_across_the_region(scans):
    """The 95 % ellipsoid holds the truth in a fraction of runs inside the binomial band
    of RUNS runs; the estimate is within 5 mm after 20 detections in every run."""
    assert all(d is not None for _, looks in scans for d, *_ in looks)
    chi2 = stats.chi2.ppf(0.95, 3)
    # 99 % two-sided band of a consistent filter's fraction inside: [0.75, 1] at 12 runs.
    lo, hi = stats.binom.ppf([0.005, 0.995], RUNS, 0.95) / RUNS
    inside, inside_old, errors = [], [], []
    for top, looks in scans:
        for name, landmark in (("new", _fuse(looks, True, sigma_pixel=0.25,
                                             sigma_depth=0.0013)),
                               ("old", _fuse(looks, False, sigma_bias_pixel=0.0,
                                             sigma_bias_depth=0.0))):
            e = landmark.p - top
            (inside if name == "new" else inside_old).append(
                e @ np.linalg.solve(landmark.P, e) <= chi2)
            if name == "new":
                errors.append(np.linalg.norm(e))
    assert max(errors) < 5e-3
    assert lo <= np.mean(inside) <= hi
    # The old filter, the position alone with the pose taken as exact, is overconfident.
    assert np.mean(inside_old) < lo
