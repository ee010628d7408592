"""JointEKF: its F is the Jacobian of its own prediction, the learned model's
derivatives are right, and the filter that runs in the loop is consistent."""

import numpy as np
import pytest

from pandalab import consistency, control, filter_trials, robot
from pandalab.dynamics import PandaModel
from pandalab.joint_ekf import SETTINGS, UNKNOWN_PAYLOAD, JointEKF
from pandalab.sim import PandaSim

SIGMA_Q = 1e-3


@pytest.fixture(scope="module")
def model():
    with PandaModel() as m:
        yield m


def _state(seed: int = 0) -> np.ndarray:
    """[q, dq, d, m]: a configuration, velocities, a disturbance and a mass."""
    rng = np.random.default_rng(seed)
    return np.r_[robot.Q_READY + rng.normal(0, 0.2, 7), rng.normal(0, 0.5, 7),
                 rng.normal(0, 2.0, 7), 1.5]


CORRECTION = np.random.default_rng(1).normal(0, 0.01, 28)
"""Entries of a mass-matrix correction, as large as the learned model's error."""


def _layout(x: np.ndarray, disturbance: bool = True, payload_std=None, mass_correction=0,
            **_) -> np.ndarray:
    """The entries of ``[q, dq, d, m, dM]`` that a filter built with these options has."""
    keep = list(range(14)) + list(range(14, 21)) * disturbance + [21] * bool(payload_std)
    return np.r_[x[keep], CORRECTION[:mass_correction * (mass_correction + 1) // 2]]


def _predicted(model, x: np.ndarray, tau: np.ndarray, **kwargs) -> JointEKF:
    """The filter at ``x`` (its state) after one prediction; first order unless told
    (the second-order term depends on P, which F does not differentiate)."""
    kwargs = {"second_order": False, **kwargs}
    f = JointEKF(1e-3, SIGMA_Q, model=model, q0=x[:7], dq0=x[7:14], **kwargs)
    f.kf.x[14:, 0] = x[14:]
    f.predict(tau)
    return f


KINDS = {"disturbance": {}, "disturbance and compensated friction": {"coulomb": np.full(7, 0.3)},
         "disturbance and mass": {"payload_std": 1.0},
         "mass alone": {"payload_std": 1.0, "disturbance": False},
         "neither": {"disturbance": False},
         "disturbance and mass-matrix correction": {"mass_correction": 4},
         "all, with compensated friction": {"payload_std": 1.0, "mass_correction": 4,
                                            "coulomb": np.full(7, 0.3)}}


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("cached", [False, True])
def test_F_is_the_jacobian_of_the_prediction(model, kind, cached):
    arm = control.CachedModel(model, tolerance=0.1, first_order=True) if cached else model
    kwargs = KINDS[kind]
    x, tau = _layout(_state(), **kwargs), np.linspace(-5, 5, 7)
    f = _predicted(arm, x, tau, **kwargs)
    h = 1e-6
    numeric = np.stack([(_predicted(arm, x + e, tau, **kwargs).kf.x[:, 0]
                         - _predicted(arm, x - e, tau, **kwargs).kf.x[:, 0]) / (2 * h)
                        for e in np.eye(len(x)) * h], axis=1)
    assert np.allclose(f.kf.F, numeric, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("mass_correction", [0, 4])
def test_the_second_order_prediction_has_the_mass_s_moments(model, mass_correction):
    """With only the mass uncertain, m ~ N(1.5, 0.3^2), the one-step prediction of the
    velocities has the mean that Gauss-Hermite quadrature over the mass gives to
    O(P_mm^2), ten times closer than the first-order prediction's; its covariance is
    closer too (a truncated second-order filter drops the a_m a_mmm term of the same
    order, so not by as much)."""
    tau, std = np.linspace(-5, 5, 7), 0.3
    x = _layout(_state(), disturbance=False, payload_std=std, mass_correction=mass_correction)

    def predicted(mass: float, second_order: bool) -> JointEKF:
        f = JointEKF(1e-3, SIGMA_Q, model=model, q0=x[:7], dq0=x[7:14], payload_std=std,
                     disturbance=False, mass_correction=mass_correction, sigma_acc=0.0,
                     second_order=second_order)
        f.kf.x[14:, 0] = np.r_[mass, x[15:]]
        f.kf.P[:] = 0.0
        f.kf.P[14, 14] = std**2
        f.predict(tau)
        return f

    nodes, weights = np.polynomial.hermite_e.hermegauss(10)
    weights = weights / weights.sum()
    samples = np.array([predicted(1.5 + std * node, False).kf.x[7:14, 0] for node in nodes])
    mean = weights @ samples
    cov = (samples - mean).T @ np.diag(weights) @ (samples - mean)
    errors = {}
    for second_order in (False, True):
        f = predicted(1.5, second_order)
        errors[second_order] = (np.abs(f.kf.x[7:14, 0] - mean).max() / np.abs(mean).max(),
                                np.abs(f.kf.P[7:14, 7:14] - cov).max() / np.abs(cov).max())
    (mean_1, cov_1), (mean_2, cov_2) = errors[False], errors[True]
    assert mean_2 < mean_1 / 10 and cov_2 < cov_1, errors


def test_learned_model_derivatives_match_the_terms_they_come_from(model):
    """CachedModel's derivatives of the true model's terms are the analytical ones."""
    cached = control.CachedModel(model)
    q, dq, tau = _state()[:7], _state()[7:14], np.linspace(-5, 5, 7)
    for ours, pinocchio in zip(cached.forward_dynamics_derivatives(q, dq, tau),
                               model.forward_dynamics_derivatives(q, dq, tau), strict=True):
        assert np.allclose(ours, pinocchio, rtol=1e-7, atol=1e-7 * np.abs(pinocchio).max())


def test_pinocchio_derivatives_match_finite_differences(model):
    q, dq, tau = _state()[:7], _state()[7:14], np.linspace(-5, 5, 7)
    ddq, ddq_dq, ddq_dv, M_inv = model.forward_dynamics_derivatives(q, dq, tau)
    h = 1e-6
    for J, shift in ((ddq_dq, lambda e: (q + e, dq, tau)), (ddq_dv, lambda e: (q, dq + e, tau)),
                     (M_inv, lambda e: (q, dq, tau + e))):
        numeric = np.stack([(model.forward_dynamics(*shift(e)) - model.forward_dynamics(*shift(-e)))
                            / (2 * h) for e in np.eye(7) * h], axis=1)
        assert np.allclose(J, numeric, rtol=1e-5, atol=1e-6 * np.abs(J).max())
    assert np.allclose(ddq, model.forward_dynamics(q, dq, tau))


def _ekf(model, **settings):
    """A JointEKF factory for filter_trials.run, its estimate drawn from its prior."""
    return lambda q, rng: JointEKF(1e-3, SIGMA_Q, model=model, q0=q + rng.normal(0, SIGMA_Q, 7),
                                   dq0=rng.normal(0, 0.01, 7), **settings)


def test_the_filter_in_the_loop_is_consistent_with_the_true_model(model):
    """Run-averaged NEES of (q, dq) per 0.1 s window inside its 95 % band; NIS too;
    the gate refuses no good reading; the estimate beats the readings."""
    trials = [filter_trials.run(_ekf(model, **SETTINGS["true"]), model, seed, seconds=1.0)
              for seed in range(8)]
    figures = filter_trials.summary(trials)
    assert figures["fraction_of_windows_inside"] >= 0.8
    low, high = figures["window_nees_range"]
    assert low <= figures["median_window_nees"] <= high
    assert figures["nis_fraction_inside"] >= 0.9
    assert figures["readings_refused"] == 0
    assert figures["q_below_raw"] >= 5 and figures["dq_below_finite_differences"] >= 10
    # each joint's own (q_i, dq_i) NEES has mean 2 (8 runs x 0.5 s scatter it by ~0.5)
    assert all(1.0 < nees < 4.0 for nees in figures["joint_nees"]), figures["joint_nees"]


def test_the_mass_s_curvature_keeps_a_bad_start_from_locking_in(model):
    """Seed 249 of the benchmark's Monte Carlo starts with its velocity estimate 25
    mrad/s off on joint 2 and its mass 0.5 kg off: to first order the mass estimate
    turns the wrong way, and the filter stays overconfident by an order of magnitude;
    with the second-order term its windows stay in one run's band."""
    band = consistency.chi2_band(14, 1)
    windows = {}
    for second_order in (False, True):
        make = _ekf(model, **SETTINGS["true"], **UNKNOWN_PAYLOAD, second_order=second_order)
        trial = filter_trials.run(make, model, 249, seconds=1.0, payload=2.0)
        windows[second_order] = consistency.window_means(trial.nees, 100)
    assert windows[False].max() > 3 * band[1], windows[False]
    assert consistency.fraction_inside(windows[True], band) >= 0.9, windows[True]


def test_a_joint_nees_is_the_nees_of_its_own_two_states():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(14, 14))
    P, error = A @ A.T + 0.1 * np.eye(14), rng.normal(size=14)
    blocks = [consistency.normalised_error(error[[i, 7 + i]], P[np.ix_([i, 7 + i], [i, 7 + i])])
              for i in range(7)]
    np.testing.assert_allclose(filter_trials._joint_nees(error, P), blocks, rtol=1e-9)


def test_a_trial_records_the_readings_errors_as_the_noise_predicts(model):
    """The reading's error has the encoder's std, its finite difference sqrt(2) sigma /
    dt (aligned with the true velocity: a lag would add the arm's acceleration), and a
    filter with a mass state has its estimate recorded."""
    trial = filter_trials.run(_ekf(model, **SETTINGS["true"], **UNKNOWN_PAYLOAD), model,
                              seed=2, seconds=0.5, payload=1.0)
    rms = lambda x: float(np.sqrt(np.mean(x**2)))      # noqa: E731
    assert rms(trial.reading_error) == pytest.approx(SIGMA_Q, rel=0.05)
    assert rms(trial.finite_difference_error[1:]) == pytest.approx(
        np.sqrt(2) * SIGMA_Q / 1e-3, rel=0.05)
    assert trial.payload_estimate.shape == trial.nees.shape == (500,)
    assert abs(trial.payload_estimate[-1] - 1.0) < 3 * trial.payload_std[-1]


def test_disturbance_estimate_is_the_payloads_torque(model):
    """Holding an unknown 1 kg still, d-hat converges to its gravity torque."""
    with PandaSim(seed=3, joint_noise_std=SIGMA_Q) as sim:
        sim.set_payload(1.0)
        f = JointEKF(sim.dt, SIGMA_Q, model=model, disturbance_std=10.0, sigma_disturbance=1.0)
        filter_trials.hold(sim, f, model, robot.Q_READY, 1500)
        # M a + c + G + m (M_1 a + b_1) = tau: the arm's model misses d = -m b_1 at rest.
        payload_torque = -model.payload_dynamics(robot.Q_READY, np.zeros(7))[1]
        assert np.allclose(f.disturbance_estimate, payload_torque, atol=0.05 * np.abs(
            payload_torque).max())


def test_bad_input_is_refused_by_name(model):
    with pytest.raises(ValueError, match="forward_dynamics_derivatives"):
        JointEKF(1e-3, SIGMA_Q, model=object())
    with pytest.raises(ValueError, match="sigma_q"):
        JointEKF(1e-3, -1.0, model=model)
    with pytest.raises(ValueError, match="disturbance_std"):
        JointEKF(1e-3, SIGMA_Q, model=model, disturbance_std=0.0)
    with pytest.raises(ValueError, match="tau"):
        JointEKF(1e-3, SIGMA_Q, model=model).predict(np.full(7, np.nan))


def test_without_the_disturbance_state_it_has_14_states(model):
    f = JointEKF(1e-3, SIGMA_Q, model=model, disturbance=False)
    f.predict(model.gravity(robot.Q_READY))
    assert f.P.shape == (14, 14) and np.all(f.disturbance_estimate == 0)


def test_with_an_unknown_payload_the_filter_stays_consistent_and_finds_its_mass(model):
    """With the true model and an unknown 2 kg in the hand, from the uniform prior's
    moments: NEES inside its band as with an empty hand, the mass found in every run."""
    trials = [filter_trials.run(_ekf(model, **SETTINGS["true"], **UNKNOWN_PAYLOAD), model,
                                seed, seconds=1.0, payload=2.0) for seed in range(8)]
    figures = filter_trials.summary(trials)
    assert figures["fraction_of_windows_inside"] >= 0.8
    low, high = figures["window_nees_range"]
    assert low <= figures["median_window_nees"] <= high
    assert figures["readings_refused"] == 0
    for trial in trials:
        m, std = trial.payload_estimate[-1], trial.payload_std[-1]
        assert abs(m - 2.0) < min(0.05, 4 * std)


def test_a_stepwise_cached_model_is_refused(model):
    """A zeroth-order cache's terms jump at each refresh: torques the filter cannot explain."""
    with pytest.raises(ValueError, match="first_order=True"):
        JointEKF(1e-3, SIGMA_Q, model=control.CachedModel(model))


def test_mass_estimate_stays_physical(model):
    """A reading that pulls the mass below 0 leaves it at 0 (projection)."""
    f = JointEKF(1e-3, SIGMA_Q, model=model, payload_std=1.0)
    f.kf.P[21, :7] = f.kf.P[:7, 21] = 1e-4             # the mass correlated with q
    f.update(robot.Q_READY - 3e-3)
    assert f.payload_estimate == 0.0
    with pytest.raises(ValueError, match="payload_std"):
        JointEKF(1e-3, SIGMA_Q, model=model, payload_std=20.0)
    with pytest.raises(ValueError, match="payload_mean"):
        JointEKF(1e-3, SIGMA_Q, model=model, payload_std=1.0, payload_mean=-0.5)
    with pytest.raises(ValueError, match="payload_mean = 1.0 needs a mass state"):
        JointEKF(1e-3, SIGMA_Q, model=model, payload_mean=1.0)
    with pytest.raises(ValueError, match="sigma_payload = 0.3 needs a mass state"):
        JointEKF(1e-3, SIGMA_Q, model=model, sigma_payload=0.3)     # (was ignored)


def test_reset_payload_restarts_the_mass_state_alone(model):
    f = JointEKF(1e-3, SIGMA_Q, model=model, payload_std=1.0)
    for _ in range(20):
        f.predict(model.gravity(robot.Q_READY))
        f.update(robot.Q_READY)
    before = f.P
    f.reset_payload(0.5, 2.0)
    assert f.payload_estimate == 0.5 and f.P[21, 21] == 4.0
    assert np.all(f.P[21, :21] == 0) and np.array_equal(f.P[:21, :21], before[:21, :21])
    with pytest.raises(ValueError, match="std"):
        f.reset_payload(0.5, 0.0)
    with pytest.raises(ValueError, match="no payload-mass state"):
        JointEKF(1e-3, SIGMA_Q, model=model).reset_payload(0.0, 1.0)


@pytest.fixture(scope="module")
def ensemble():
    from pandalab.learning import pretrained
    return pretrained.load_ensemble()


def test_the_mass_correction_is_a_symmetric_block_of_constant_states(model):
    f = JointEKF(1e-3, SIGMA_Q, model=model, mass_correction=3)
    assert f.P.shape == (27, 27) and np.all(f.kf.Q[21:, :] == 0)
    assert np.array_equal(np.diag(f.P)[21:], np.full(6, 0.003**2))
    f.kf.x[21:, 0] = np.arange(1, 7)
    E = f.mass_correction_estimate
    assert np.array_equal(E, E.T) and np.all(E[3:] == 0) and np.all(E[:, 3:] == 0)
    assert E[0, 1] == 2 and E[2, 2] == 6
    assert np.all(JointEKF(1e-3, SIGMA_Q, model=model).mass_correction_estimate == 0)


def _walk(f: JointEKF) -> np.ndarray:
    return f.kf.Q[14:21, 14:21] / f.dt


def test_the_ensemble_sets_the_walk_from_the_rate_of_its_disagreement(ensemble):
    """No walk beyond sigma_d's until the window has filled; then sigma_d^2 I plus a
    positive semi-definite part proportional to ensemble_gain, larger in motion."""
    learned = control.CachedModel(ensemble.model, first_order=True)
    filters = {(gain, moving): JointEKF(1e-3, SIGMA_Q, model=learned, ensemble=ensemble,
                                        ensemble_gain=gain, sigma_disturbance=0.003)
               for gain in (1.0, 3.0) for moving in (False, True)}
    floor = 0.003**2 * np.eye(7)
    for k in range(52):
        for (_, moving), f in filters.items():
            assert k > 50 or np.allclose(_walk(f), floor, rtol=0, atol=1e-15)
            q = robot.Q_READY + (0.3 * np.sin(np.pi * k * 1e-3) if moving else 0.0)
            f.update(q)
            f.predict(learned.gravity(q) + (2.0 * np.cos(np.pi * k * 1e-3) if moving else 0.0))
    extra = {key: _walk(f) - floor for key, f in filters.items()}
    for part in extra.values():
        assert np.allclose(part, part.T) and np.linalg.eigvalsh(part)[0] > -1e-15
    assert np.allclose(extra[3.0, True], 3 * extra[1.0, True], rtol=1e-9, atol=1e-15)
    assert np.trace(extra[1.0, True]) > 100 * np.trace(extra[1.0, False])


def test_the_learned_models_filter_with_its_ensemble_is_consistent_in_the_loop(ensemble):
    """The learned model, an unknown 2 kg payload: the ensemble's filter keeps its NEES
    in the band where the plain learned settings leave it (seeds 0-7, 2 s)."""
    learned = control.CachedModel(ensemble.model, first_order=True)
    figures = {}
    for name, extra in (("learned", {}), ("learned_ensemble", {"ensemble": ensemble})):
        build = _ekf(learned, **SETTINGS[name], **UNKNOWN_PAYLOAD, **extra)
        figures[name] = filter_trials.summary(
            [filter_trials.run(build, learned, seed, payload=2.0) for seed in range(8)])
    ours, plain = figures["learned_ensemble"], figures["learned"]
    assert ours["fraction_of_windows_inside"] >= 0.9, ours["fraction_of_windows_inside"]
    assert ours["fraction_of_windows_inside"] > plain["fraction_of_windows_inside"]
    assert ours["readings_refused"] == 0
    assert ours["q_below_raw"] >= 5 and ours["dq_below_finite_differences"] >= 10
    assert all(1.0 < nees < 3.0 for nees in ours["joint_nees"]), ours["joint_nees"]


def test_bad_ensemble_options_are_refused_by_name(model, ensemble):
    learned = control.CachedModel(ensemble.model, first_order=True)
    for kwargs, name in (({"mass_correction": 8}, "mass_correction"),
                         ({"mass_correction": 2.5}, "mass_correction"),
                         ({"mass_correction": 2, "mass_correction_std": 0.0},
                          "mass_correction_std"),
                         ({"ensemble": object()}, "ensemble"),
                         ({"ensemble": ensemble, "disturbance": False}, "disturbance"),
                         ({"ensemble": ensemble, "ensemble_gain": 0.0}, "ensemble_gain"),
                         ({"ensemble": ensemble, "ensemble_window": 1e-3}, "ensemble_window"),
                         ({"ensemble": ensemble, "ensemble_every": 0}, "ensemble_every")):
        with pytest.raises(ValueError, match=name):
            JointEKF(1e-3, SIGMA_Q, model=learned, **kwargs)
