import numpy as np
import pytest
from scipy import stats

from pandalab import kinematics, perception, robot
from pandalab.dynamics import PandaModel
from pandalab.estimation import (
    MAX_REJECTIONS,
    SMALLEST_STD,
    JointFilter,
    LandmarkFilter,
    PerJointKalmanFilter,
    gate_threshold,
)
from pandalab.perception import Detection
from pandalab.sim import CameraConfig, PandaSim


def test_joint_filter_is_consistent_on_its_own_model():
    """Monte Carlo on the filter's own process (white acceleration noise): the mean
    NEES over runs stays inside the 95% chi-square band of 14 degrees of freedom."""
    rng = np.random.default_rng(0)
    dt, sigma_q, sigma_a, runs, steps = 1e-3, 1e-3, 5.0, 40, 150
    nees = np.zeros((runs, steps))
    for r in range(runs):
        f = JointFilter(dt, sigma_q, sigma_acc=sigma_a)
        # Cholesky, not the default SVD: the prior P is diagonal with two 7-fold
        # eigenvalues, so its singular vectors (and the draw) change completely with
        # the last bit of the LAPACK kernel; its Cholesky factor is unique.
        x = f.kf.x[:, 0] + rng.multivariate_normal(np.zeros(14), f.P, method="cholesky")
        for k in range(steps):
            x = f.kf.F @ x + f.kf.B @ rng.normal(0, sigma_a, 7)
            f.predict(np.zeros(7))
            f.update(x[:7] + rng.normal(0, sigma_q, 7))
            error = x - np.r_[f.q, f.dq]
            nees[r, k] = error @ np.linalg.solve(f.P, error)
    lo, hi = stats.chi2.ppf([0.025, 0.975], 14 * runs) / runs
    inside = np.mean((nees.mean(axis=0) > lo) & (nees.mean(axis=0) < hi))
    # The 150 steps are correlated, so the fraction inside the band varies with the
    # seed: at least 0.84 over 90 seeds of this consistent filter, but 12 % of them at
    # or below 0.9; a filter whose acceleration noise is off by 1.5x either way: 0.03-0.2.
    assert inside > 0.8
    assert nees.mean() == pytest.approx(14, rel=0.1)


def tracking_run(sigma_q, model, seconds=1.0, seed=3):
    """PD + gravity tracking of a sine in the sim; returns truth, readings and estimates."""
    true_model = PandaModel()
    f = JointFilter(1e-3, sigma_q, model=model)
    with PandaSim(seed=seed, joint_noise_std=sigma_q) as sim:
        out = {k: [] for k in ("q", "dq", "z", "q_hat", "dq_hat")}
        for k in range(int(seconds / sim.dt)):
            reading = sim.read_joints()
            f.update(reading.q)
            q_d = robot.Q_READY + 0.3 * np.sin(2 * np.pi * 0.5 * k * sim.dt)
            tau = true_model.gravity(f.q) + 200 * (q_d - f.q) - 20 * f.dq
            for key, value in (("q", sim.q), ("dq", sim.dq), ("z", reading.q),
                               ("q_hat", f.q), ("dq_hat", f.dq)):
                out[key].append(value)
            sim.step(tau)
            f.predict(sim.tau_commanded)
    return {k: np.array(v) for k, v in out.items()}


def rms(a):
    return float(np.sqrt(np.mean(a**2)))


def test_model_based_filter_meets_the_targets_and_beats_constant_velocity():
    with PandaModel() as model:
        run = tracking_run(1e-3, model, seconds=1.5)
    cv = tracking_run(1e-3, None, seconds=1.5)
    skip = 500  # the first 0.5 s: the filters converge from the prior
    raw = rms(run["z"][skip:] - run["q"][skip:])
    finite_diff = rms(np.diff(run["z"], axis=0)[skip:] / 1e-3 - run["dq"][skip + 1:])
    ours_q = rms(run["q_hat"][skip:] - run["q"][skip:])
    ours_dq = rms(run["dq_hat"][skip:] - run["dq"][skip:])
    assert raw / ours_q >= 5
    assert finite_diff / ours_dq >= 10
    assert rms(cv["dq_hat"][skip:] - cv["dq"][skip:]) > 2 * ours_dq


def test_joint_filter_rejects_bad_input():
    f = JointFilter(1e-3, 1e-3)
    with pytest.raises(ValueError, match=r"q_measured must have shape \(7,\)"):
        f.update(np.zeros(6))
    with pytest.raises(ValueError, match=r"tau\[0\] = nan"):
        f.predict(np.full(7, np.nan))
    with pytest.raises(ValueError, match="sigma_q"):
        JointFilter(1e-3, -1.0)
    with pytest.raises(ValueError, match="dq_measured is required"):
        JointFilter(1e-3, 1e-3, sigma_dq=0.01).update(robot.Q_READY)


def test_landmark_filter_converges_to_the_object_from_noisy_detections():
    rng = np.random.default_rng(1)
    K = CameraConfig().intrinsics()
    T = kinematics.fk(robot.Q_READY, "camera")
    p_true = T[:3, 3] + T[:3, :3] @ np.array([0.02, -0.01, 0.4])
    f = LandmarkFilter(p_true + [0.03, -0.02, 0.04], sigma_p0=0.1, sigma_depth=0.01)
    errors = []
    for _ in range(20):
        z = perception.project(p_true, K, T) + rng.normal(0, [1.0, 1.0, 0.01])
        det = perception.Detection(z[0], z[1], z[2], 50, np.zeros((1, 1), bool))
        assert f.update(det, K, T)
        errors.append(np.linalg.norm(f.p - p_true))
    assert errors[-1] < 5e-3
    assert errors[-1] < errors[0]
    assert f.n_updates == 20


def test_landmark_filter_ignores_missing_detections():
    f = LandmarkFilter(np.array([0.5, 0.0, 0.02]))
    before = f.P
    assert not f.update(None, np.eye(3), np.eye(4))
    np.testing.assert_array_equal(f.P, before)
    assert f.n_updates == 0


def test_the_gate_rejects_a_spike_and_keeps_good_readings():
    rng = np.random.default_rng(0)
    f = JointFilter(1e-3, sigma_q=1e-3, gate=gate_threshold())
    for _ in range(200):                       # settle on noisy readings of a still arm
        f.predict(np.zeros(7))
        assert f.update(robot.Q_READY + rng.normal(0, 1e-3, 7))
    before = f.q
    spike = robot.Q_READY + rng.normal(0, 1e-3, 7)
    spike[3] += 0.05
    f.predict(np.zeros(7))
    assert not f.update(spike) and f.rejected == 1
    np.testing.assert_allclose(f.q, before, atol=1e-4)    # only the prediction moved it


def test_the_gate_gives_way_after_too_many_rejections():
    f = JointFilter(1e-3, sigma_q=1e-3, gate=gate_threshold())
    moved = robot.Q_READY + 0.05               # the arm really is elsewhere
    accepted = [f.update(moved) for _ in range(MAX_REJECTIONS + 1)]
    assert accepted[:MAX_REJECTIONS] == [False] * MAX_REJECTIONS and accepted[-1]


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"sigma_q": 1e-300}, r"sigma_q = 1e-300 is outside \[1e-12, 1.0\]"),
    ({"sigma_q": 0.0}, r"sigma_q = 0.0 is outside \[1e-12, 1.0\]"),
    ({"sigma_acc": 1e-200}, r"sigma_acc = 1e-200 is outside \[1e-12, 10000.0\]"),
    ({"sigma_dq": 1e-20}, r"sigma_dq = 1e-20 is outside \[1e-12, 10.0\]"),
])
def test_joint_filter_refuses_a_std_whose_square_vanishes(kwargs, match):
    with pytest.raises(ValueError, match=match):
        JointFilter(1e-3, **{"sigma_q": 1e-3, **kwargs})


@pytest.mark.parametrize("sigma_dq", [None, SMALLEST_STD])
def test_the_smallest_std_keeps_the_filter_finite(sigma_dq):
    # The floor itself: the innovation covariance stays invertible, the estimate finite.
    assert SMALLEST_STD**2 > 0
    f = JointFilter(1e-3, SMALLEST_STD, sigma_dq=sigma_dq)
    for _ in range(5):
        f.predict(np.zeros(7))
        assert f.update(robot.Q_READY + 1.0, None if sigma_dq is None else np.zeros(7))
    assert np.isfinite(f.q).all() and np.isfinite(f.P).all()
    np.testing.assert_allclose(f.q, robot.Q_READY + 1.0, atol=1e-9)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"sigma_p0": 0.0}, r"sigma_p0 = 0.0 is outside \[1e-12, 10.0\]"),
    ({"sigma_pixel": 1e-100}, r"sigma_pixel = 1e-100 is outside \[1e-12, 100.0\]"),
    ({"sigma_depth": 1e-13}, r"sigma_depth = 1e-13 is outside \[1e-12, 1.0\]"),
])
def test_landmark_filter_refuses_a_std_whose_square_vanishes(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LandmarkFilter([0.0, 0.0, 1.0], **kwargs)


@pytest.mark.parametrize(("detection", "match"), [
    (Detection(np.nan, 60.0, 1.0, 10, None), r"detection.u = nan px is not finite"),
    (Detection(80.0, np.inf, 1.0, 10, None), r"detection.v = inf px is not finite"),
    (Detection(80.0, 60.0, np.nan, 10, None),
     r"detection.depth = nan m is outside \(0.0, 1000.0\]"),
    (Detection(80.0, 60.0, -1.0, 10, None), r"detection.depth = -1.0 m is outside"),
    ((80.0, 60.0, 1.0), r"detection must be a pandalab.perception.Detection or None, got tuple"),
])
def test_landmark_filter_refuses_a_detection_it_cannot_fuse(detection, match):
    f = LandmarkFilter([0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match=match):
        f.update(detection, CameraConfig().intrinsics(), np.eye(4))
    assert f.n_updates == 0 and np.array_equal(f.p, [0.0, 0.0, 1.0])


@pytest.mark.parametrize("sigma_dq", [None, 0.05])
def test_the_gate_distance_is_the_innovation_of_filterpy(sigma_dq, rng):
    """mahalanobis2 reads S off P's leading block: the same as y' (H P H' + R)^-1 y."""
    f = JointFilter(1e-3, 1e-3, sigma_dq=sigma_dq)
    for _ in range(3):
        f.predict(rng.normal(size=7))
        z = np.r_[robot.Q_READY + rng.normal(0, 1e-3, 7),
                  rng.normal(0, 0.05, 7)][:f.kf.dim_z]
        kf = f.kf
        y = z - (kf.H @ kf.x).ravel()
        expected = y @ np.linalg.solve(kf.H @ kf.P @ kf.H.T + kf.R, y)
        assert f.mahalanobis2(z) == pytest.approx(expected, rel=1e-9)
        f.update(z[:7], None if sigma_dq is None else z[7:])


def _agree(ours, reference, names) -> None:
    """Each attribute equal to rounding, relative to the largest entry of filterpy's."""
    for name in names:
        expected = getattr(reference, name)
        np.testing.assert_allclose(getattr(ours, name), expected, rtol=1e-9,
                                   atol=1e-12 * np.abs(expected).max(), err_msg=name)


def _filterpy_twin(ours):
    """filterpy's general KalmanFilter with ``ours``'s matrices and state, copied."""
    from filterpy.kalman import KalmanFilter

    twin = KalmanFilter(dim_x=ours.dim_x, dim_z=ours.dim_z, dim_u=ours.dim_u)
    for name in ("x", "F", "B", "Q", "P", "H", "R"):
        setattr(twin, name, getattr(ours, name).copy())
    return twin


def _step_both(ours, reference, rng, after_predict=None):
    """One predict (random torque) and one update (a noisy reading) of both filters."""
    u = rng.normal(0.0, 5.0, (7, 1))
    ours.predict(u=u)
    reference.predict(u=u)
    if after_predict is not None:
        after_predict()
    z = reference.x[:ours.dim_z, 0] + rng.normal(0.0, 1e-3, ours.dim_z)
    ours.update(z)
    reference.update(z.reshape(-1, 1))


@pytest.mark.parametrize("sigma_dq", [None, 0.05])
def test_the_joint_filters_update_is_filterpys(sigma_dq, rng):
    """The joint filter's predict and update (per joint without velocity readings,
    in slices of P with them) against filterpy's own on the same filter: estimates,
    covariances, gains and likelihoods agree to rounding over 200 steps."""

    ours = JointFilter(1e-3, 1e-3, sigma_dq=sigma_dq).kf
    assert isinstance(ours, PerJointKalmanFilter) == (sigma_dq is None)
    reference = _filterpy_twin(ours)
    for _ in range(200):
        _step_both(ours, reference, rng,
                   after_predict=lambda: _agree(ours, reference, ("x_prior", "P_prior")))
        _agree(ours, reference, ("x", "P", "K", "S", "SI", "y", "x_post", "P_post"))
        assert ours.log_likelihood == pytest.approx(reference.log_likelihood, rel=1e-9)


def test_the_per_joint_filter_keeps_the_joints_apart(rng):
    """Every covariance the per-joint filter computes has only its four diagonals:
    the entries coupling two joints stay exactly zero, and the form is detected."""
    f = JointFilter(1e-3, 1e-3)
    coupling = ~np.tile(np.eye(7, dtype=bool), (2, 2))
    for _ in range(100):
        f.predict(rng.normal(0.0, 5.0, 7))
        f.update(f.q + rng.normal(0.0, 1e-3, 7))
        assert f.kf._per_joint() is not None
        assert np.all(f.P[coupling] == 0.0)
        assert np.all(np.linalg.eigvalsh(f.P) > 0)


def test_a_coupled_matrix_makes_the_per_joint_filter_filterpys(rng):
    """A Q that couples joints is not of the per-joint form: the filter then runs
    filterpy's general equations, and agrees with filterpy from there on."""

    ours = JointFilter(1e-3, 1e-3).kf
    coupled = ours.Q.copy()
    coupled[0, 1] = coupled[1, 0] = 0.5 * coupled[0, 0]
    ours.Q = coupled
    reference = _filterpy_twin(ours)
    for _ in range(20):
        _step_both(ours, reference, rng)
        assert ours._per_joint() is None
        _agree(ours, reference, ("x", "P", "K"))


def test_an_h_put_in_later_gets_filterpys_general_update(rng):
    from filterpy.kalman import KalmanFilter

    ours = JointFilter(1e-3, 1e-3).kf
    reference = KalmanFilter(dim_x=14, dim_z=7, dim_u=7)
    H = np.hstack([np.eye(7), 1e-3 * np.eye(7)])       # q + dt dq, not the first states
    ours.H = H
    for name in ("x", "F", "B", "Q", "P", "H", "R"):
        setattr(reference, name, getattr(ours, name).copy())
    z = rng.normal(0.0, 1e-3, 7)
    ours.update(z)
    reference.update(z.reshape(-1, 1))
    np.testing.assert_allclose(ours.x, reference.x, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(ours.P, reference.P, rtol=1e-12, atol=1e-18)
