"""Tests of pandalab.learning.experiments, through it of the modules it gathers (rest,
gravity_experiment, acceleration, mass_experiment, friction_experiment, truth): labels
from what the robot measures."""

import numpy as np
import pytest
from conftest import random_configurations
from scipy.stats import qmc

from pandalab import robot
from pandalab.dynamics import PandaModel
from pandalab.learning import (
    acceleration,
    friction_experiment,
    gravity_experiment,
    mass_experiment,
    rest,
    truth,
)
from pandalab.learning import experiments as ex
from pandalab.learning.data import GravityDataset, MassDataset

LIMITS = robot.joint_limits()
MU = robot.coulomb_friction_levels()


# -- targets ---------------------------------------------------------------------------
def test_targets_stay_inside_the_shrunk_limits_and_above_the_table():
    q = ex.sample_targets(200, np.random.default_rng(0), margin=0.2)
    assert q.shape == (200, 7)
    assert np.all(q >= LIMITS.q_min + 0.2) and np.all(q <= LIMITS.q_max - 0.2)
    assert all(ex.above_table(qi) for qi in q)
    assert not ex.above_table(np.array([0.0, 1.7, 0.0, -0.1, 0.0, 1.0, 0.0]))  # hand down


def test_targets_are_seeded_and_cover_the_box_better_than_uniform_draws(rng):
    a = ex.sample_targets(64, np.random.default_rng(1))
    # exact: the same seeded draw twice
    assert np.array_equal(a, ex.sample_targets(64, np.random.default_rng(1)))
    assert not np.allclose(a, ex.sample_targets(64, np.random.default_rng(2)))
    margin = 0.1
    uniform = np.array([q for q in random_configurations(rng, 200, margin) if ex.above_table(q)])
    span = LIMITS.q_max - LIMITS.q_min - 2 * margin
    unit = [(x - LIMITS.q_min - margin) / span for x in (a, uniform[:64])]
    assert qmc.discrepancy(unit[0]) < qmc.discrepancy(unit[1])


# -- gravity -----------------------------------------------------------------------------
def test_gravity_labels_equal_the_true_gravity_at_a_tight_rest():
    ds = ex.collect_gravity(20, rest_tol=1e-7, progress=False)
    error = np.abs(ds.tau - ds.G_true)
    assert len(ds) == 20 and ds.band is None
    assert np.median(error.max(axis=1)) < 1e-6
    assert error.max() < 1e-5
    # exact: joint 1 has K_p = K_d = 0, so every command on it is 0 * (reading)
    np.testing.assert_array_equal(ds.tau[:, 0], 0.0)  # joint 1 carries no torque


def test_gravity_label_noise_falls_with_the_hold_window():
    """Encoder noise: the error ~ M (dq_end - dq_start) / (hold dt) falls about as 1/hold."""
    errors = [ex.gravity_label_error(ex.collect_gravity(
        15, joint_noise_std=ex.ENCODER_NOISE_STD, hold=hold, seed=3, progress=False)).overall
        for hold in (25, 200)]
    assert errors[1] < errors[0] / 3


def test_dry_friction_biases_gravity_labels_within_the_band_and_two_sides_cancel_it():
    raw = ex.collect_gravity(16, friction="dry", progress=False)
    error = raw.tau - raw.G_true
    np.testing.assert_array_equal(raw.band, np.tile(MU, (16, 1)))  # exact: a copy of mu
    # The arm rests inside the friction band (the iterative solver lets a few % slip by).
    assert np.all(np.abs(error) <= 1.1 * MU + 2e-3)
    assert np.sqrt(np.mean(error[:, 1:4] ** 2)) > 0.3 * MU[1:4].mean()  # of order mu
    two_sided = ex.collect_gravity(16, friction="dry", compensation="two_sided", progress=False)
    assert two_sided.band is None
    cut = ex.gravity_label_error(raw).overall / ex.gravity_label_error(two_sided).overall
    assert cut >= 5


# -- accelerations -------------------------------------------------------------------------
def test_the_quadratic_fit_recovers_a_constant_acceleration_exactly(rng):
    dt, w = 1e-3, 9
    q0, v, a = rng.normal(size=(3, 7))
    t = np.arange(w)[:, None] * dt
    # "Exactly" is up to rounding: angles of ~1 rad carry ~1e-16 rad of it, which the fit
    # divides by dt^2 = 1e-6 s^2, so ~1e-10 rad/s^2 absolute whatever a is (a relative
    # tolerance fails for a small component of a). A real slip (a dropped velocity
    # term, a wrong factor) is of the order of a itself.
    np.testing.assert_allclose(ex.estimate_acceleration(q0 + v * t + a * t**2 / 2, dt), a,
                               rtol=0, atol=1e-8)
    # Bullet's semi-implicit Euler from rest: q_i = q0 + a dt^2 i (i + 1) / 2.
    i = np.arange(w)[:, None]
    np.testing.assert_allclose(ex.estimate_acceleration(q0 + a * dt**2 * i * (i + 1) / 2, dt),
                               a, rtol=0, atol=1e-8)


@pytest.mark.parametrize("w", [5, 30])
def test_acceleration_noise_matches_the_least_squares_prediction(rng, w):
    dt, sigma = 1e-3, 3e-5
    predicted = ex.acceleration_noise_std(w, dt, sigma)
    closed_form = sigma / dt**2 * np.sqrt(720 / (w * (w**2 - 1) * (w**2 - 4)))
    assert predicted == pytest.approx(closed_form, rel=1e-9)
    fits = ex.estimate_acceleration(rng.normal(0.0, sigma, (w, 4000)), dt)
    assert np.std(fits) == pytest.approx(predicted, rel=0.1)


# -- mass matrix -----------------------------------------------------------------------------
def test_probe_set_is_well_conditioned_and_respects_the_torque_limits():
    assert np.linalg.cond(ex.HADAMARD_CORE) == pytest.approx(2 * np.sqrt(2))
    tau_rest = np.array([0.0, 80.0, -30.0, 20.0, 11.5, -2.0, 0.0])
    Delta = ex.probe_torques(tau_rest, probe_scale=3.0)
    assert np.all(np.abs(tau_rest)[:, None] + np.abs(Delta) <= LIMITS.tau_max[:, None])
    assert np.all(np.abs(Delta) > 0)


@pytest.mark.parametrize("probes, rest_tol", [("symmetric", None), ("one_sided", 1e-7)])
def test_one_step_probes_recover_the_mass_matrix_without_noise(probes, rest_tol):
    """Symmetric probes cancel the rest torque's error; one-sided ones need a tight rest."""
    ds = ex.collect_mass(4, method="velocity", probes=probes, rest_tol=rest_tol, progress=False)
    assert len(ds) == 4
    assert ex.mass_errors(ds).max() < 1e-6


def test_the_default_window_averages_encoder_noise_down():
    """At 3e-5 rad, 30 readings give a few percent; 12 readings (the noise-free
    favourite) leave tens of percent."""
    noisy = dict(joint_noise_std=ex.ENCODER_NOISE_STD, seed=1, progress=False)
    default = ex.mass_error(ex.collect_mass(10, **noisy))
    short = ex.mass_error(ex.collect_mass(10, window=12, **noisy))
    assert default < 0.05
    assert short > 3 * default


def test_window_tradeoff_shows_bias_growing_and_noise_falling():
    study = ex.window_tradeoff([8, 40], n_configs=3, progress=False)
    assert study.accel_noise_std[1] < study.accel_noise_std[0] / 30  # ~ w^-2.5
    assert study.bias[1] > 10 * study.bias[0]  # ~ w^2 and more
    assert study.error[0] > study.bias[0] and study.error[1] < study.error[0]


def test_mass_least_squares_fills_a_stuck_joint_from_symmetry(rng):
    M = PandaModel().mass_matrix(robot.Q_READY)
    Qdd = rng.normal(size=(7, 7))
    valid = np.ones((7, 7), bool)
    valid[3, 2] = False  # joint 4 stuck in probe 3: its friction torque is unknown
    net = M @ Qdd
    net[3, 2] += 0.5
    np.testing.assert_allclose(ex.mass_least_squares(net, Qdd, valid), M, atol=1e-10)
    assert np.abs(ex.mass_from_probes(net, Qdd) - M).max() > 1e-2


def test_dry_friction_spoils_mass_probes_and_coulomb_compensation_repairs_them():
    raw = ex.mass_error(ex.collect_mass(5, friction="dry", progress=False))
    compensated = ex.mass_error(ex.collect_mass(5, friction="dry", compensation="coulomb",
                                                progress=False))
    assert raw > 0.01
    assert compensated < raw / 3


def test_breakaway_experiment_finds_the_static_friction():
    np.testing.assert_allclose(ex.estimate_static_friction(1, progress=False), MU, rtol=0.05)


# -- the golden rule -------------------------------------------------------------------------
@pytest.fixture
def no_model(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("the true model was built while collecting labels")

    modules = (rest, gravity_experiment, acceleration, mass_experiment, friction_experiment,
               truth)
    holders = [module for module in modules if hasattr(module, "PandaModel")]
    assert holders, "no experiment module imports PandaModel: the fixture guards nothing"
    for module in holders:
        monkeypatch.setattr(module, "PandaModel", refuse)


@pytest.mark.parametrize("collect, kwargs", [
    (ex.collect_gravity, {}),
    (ex.collect_gravity, {"friction": "dry", "compensation": "two_sided"}),
    (ex.collect_mass, {}),
    (ex.collect_mass, {"friction": "dry", "compensation": "coulomb", "probes": "one_sided"}),
])
def test_labels_are_collected_without_the_true_model(no_model, collect, kwargs):
    ds = collect(2, with_truth=False, progress=False, **kwargs)
    assert len(ds) == 2
    assert getattr(ds, "G_true" if isinstance(ds, GravityDataset) else "M_true") is None


def test_truth_is_attached_afterwards_at_the_measured_configurations():
    ds = ex.collect_gravity(3, with_truth=False, progress=False)
    with PandaModel() as model:
        expected = [model.gravity(q) for q in ds.q]
    # exact: attach_truth runs this same model.gravity(q) loop
    np.testing.assert_array_equal(ex.attach_truth(ds).G_true, expected)
    with pytest.raises(ValueError, match="no G_true"):
        ex.gravity_label_error(ds)


def test_a_short_run_is_the_prefix_of_a_longer_one():
    """Targets and each target's noise stream are fixed by the seed."""
    kwargs = dict(joint_noise_std=1e-5, seed=4, with_truth=False, progress=False)
    short, long = ex.collect_gravity(2, **kwargs), ex.collect_gravity(4, **kwargs)
    # exact: the first two targets run the same seeded steps in both (one process)
    np.testing.assert_array_equal(short.tau, long.tau[:2])
    np.testing.assert_array_equal(short.q, long.q[:2])
    assert not np.allclose(long.tau[:2], ex.collect_gravity(2, **{**kwargs, "seed": 5}).tau)


# -- evaluation ------------------------------------------------------------------------------
def test_label_error_uses_sensible_denominators():
    G = np.column_stack([np.zeros(4), np.full((4, 6), 2.0)])
    err = np.zeros((4, 7))
    err[:, 1] = [0.1, -0.1, 0.1, -0.1]
    e = ex.gravity_label_error(GravityDataset(np.zeros((4, 7)), G + err, G_true=G))
    np.testing.assert_allclose(e.rms, [0, 0.1, 0, 0, 0, 0, 0])
    assert np.isnan(e.relative[0]) and e.relative[1] == pytest.approx(0.05)
    assert e.overall == pytest.approx(0.1 / np.sqrt(7) / (2 * np.sqrt(6 / 7)))


def test_mass_error_is_the_median_relative_frobenius_error():
    M = np.tile(np.eye(7), (3, 1, 1))
    estimates = M * np.array([1.1, 1.0, 0.5])[:, None, None]
    ds = MassDataset(np.zeros((3, 7)), estimates, M)
    np.testing.assert_allclose(ex.mass_errors(ds), [0.1, 0.0, 0.5])
    assert ex.mass_error(ds) == pytest.approx(0.1)


# -- input checks ---------------------------------------------------------------------------
@pytest.mark.parametrize("call, match", [
    (lambda: ex.collect_gravity(0), r"n must be an integer >= 1, got 0"),
    (lambda: ex.collect_gravity(2.5), r"n must be an integer >= 1, got 2.5"),
    (lambda: ex.collect_gravity(2, friction="sticky"), r"friction must be one of"),
    (lambda: ex.collect_gravity(2, compensation="both"), r"compensation = 'both' is not one of"),
    (lambda: ex.collect_gravity(2, hold=0), r"hold must be an integer >= 1"),
    (lambda: ex.collect_gravity(2, rest_tol=-1.0), r"rest_tol = -1.0 is outside"),
    (lambda: ex.collect_gravity(2, mu=-MU), r"mu must be >= 0"),
    (lambda: ex.collect_mass(2, window=2), r"window must be an integer >= 3, got 2"),
    (lambda: ex.collect_mass(2, method="spline"), r"method = 'spline' is not one of"),
    (lambda: ex.collect_mass(2, probes="random"), r"probes = 'random' is not one of"),
    (lambda: ex.collect_mass(2, compensation="two_sided"),
     r"compensation = 'two_sided' is not one of"),
    (lambda: ex.collect_mass(2, probe_scale=0.0), r"probe_scale = 0.0 is outside"),
    (lambda: ex.collect_mass(2, joint_noise_std=-1e-5), r"joint_noise_std = -1e-05"),
    (lambda: ex.sample_targets(3, np.random.default_rng(), margin=1.0), r"margin = 1.0"),
    (lambda: ex.estimate_acceleration(np.zeros((2, 7)), 1e-3), r"w >= 3, got \(2, 7\)"),
    (lambda: ex.acceleration_noise_std(2, 1e-3, 1e-5), r"window must be an integer >= 3"),
    (lambda: ex.window_tradeoff([]), r"at least one window"),
    (lambda: ex.estimate_static_friction(iterations=0), r"iterations must be an integer"),
    (lambda: ex.PDGains(np.full(7, -1.0), np.ones(7)), r"kp must be >= 0"),
])
def test_bad_input_is_refused_with_a_clear_message(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_acceleration_fit_is_well_posed_for_any_time_step():
    # The fit runs in steps, then divides by dt^2: a tiny dt neither makes the
    # design singular nor returns inf (hypothesis found dt = 9e-182 once).
    t = np.arange(5)[:, None]
    for dt in (1e-3, 1e-9, 1e-120):
        q = 3.0 * (t * dt) ** 2 / 2
        np.testing.assert_allclose(ex.estimate_acceleration(q, dt), [3.0], rtol=1e-6)
    assert ex.acceleration_noise_std(3, 9e-182, 0.0) == 0.0   # exact: 0 * finite
    with pytest.raises(ValueError, match="not finite: sigma or 1/dt too large"):
        ex.acceleration_noise_std(3, 1e-200, 1e-3)
    with pytest.raises(ValueError, match="not finite: q_window or 1/dt too large"):
        ex.estimate_acceleration(np.ones((3, 1)) + [[0.0], [1.0], [4.0]], 1e-200)
