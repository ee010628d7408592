import numpy as np
import pytest
from conftest import random_configurations

from pandalab import control, robot
from pandalab.dynamics import PandaModel
from pandalab.estimation import JointFilter
from pandalab.loop import RunLog
from pandalab.sim import PandaSim
from pandalab.trajectory import time_parameterize

Q0 = robot.Q_READY
ZERO = np.zeros(7)
TAU_MAX = robot.joint_limits().tau_max


@pytest.fixture(scope="module")
def model():
    with PandaModel() as m:
        yield m


@pytest.fixture(scope="module")
def motion():
    """Out and back through a wide swing of every joint, 1.6 s."""
    q1 = Q0 + np.array([0.6, 0.4, -0.5, 0.5, 0.6, -0.4, 0.8])
    return time_parameterize([Q0, q1, Q0], scale=0.7)


def track(controller, motion, mass, *, dt=1e-3, extra=0.5, truth=None, **sim_options):
    with PandaSim(table=False, dt=dt, **sim_options) as sim:
        sim.set_payload(mass)
        sim.reset(Q0)
        return control.run(sim, controller, motion, duration=motion.duration + extra,
                           truth=truth, true_mass=mass)


def filtered_adaptive(model):
    """An adaptive controller and a joint filter, which the loop gives its estimate."""
    ctrl = control.AdaptiveController(model, 1e-3)
    return ctrl, JointFilter(1e-3, sigma_q=1e-3, sigma_acc=2.0, q0=Q0, model=model)


# -- gains --------------------------------------------------------------------

def test_as_gain_accepts_scalar_diagonal_and_matrix():
    np.testing.assert_array_equal(control.as_gain(2.0, "K", n=3), 2 * np.eye(3))
    np.testing.assert_array_equal(control.as_gain([1, 2, 3], "K", n=3), np.diag([1, 2, 3]))
    A = np.array([[2.0, 0.5], [0.5, 1.0]])
    np.testing.assert_array_equal(control.as_gain(A, "K", n=2), A)


@pytest.mark.parametrize(("K", "match"), [
    (np.array([[1.0, 0.3], [0.0, 1.0]]), "K_D must be symmetric"),
    (np.array([[1.0, 2.0], [2.0, 1.0]]), "smallest eigenvalue -1"),
    ([1.0, 0.0], "smallest eigenvalue 0"),
    ([1.0, np.nan], "contains NaN or inf"),
    (np.ones(3), r"shape \(3,\)"),
    ([1.0, 2e6], r"K_D has an entry of magnitude 2e\+06, above the bound 1e\+06"),
])
def test_as_gain_rejects_what_is_not_spd(K, match):
    with pytest.raises(ValueError, match=match):
        control.as_gain(K, "K_D", n=2)


@pytest.mark.parametrize("kwargs", [dict(gamma=-1.0), dict(gamma=0.0), dict(Lambda=-1.0),
                                    dict(K_D=np.eye(7) - 2 * np.eye(7)[0]), dict(m_hat=3.5),
                                    dict(m_max=11.0), dict(damping=2000.0),
                                    dict(average_tolerance=0.0)])
def test_adaptive_controller_rejects_bad_parameters(model, kwargs):
    with pytest.raises(ValueError):
        control.AdaptiveController(model, 1e-3, **kwargs)


# -- regressor ----------------------------------------------------------------

def test_point_mass_regressor_is_the_payload_share_of_the_dynamics(model, rng):
    with PandaModel(payload_mass=2.5) as loaded:
        for q in random_configurations(rng, 10):
            dq, ddq = rng.uniform(-1.5, 1.5, (2, 7))
            Y = control.point_mass_regressor(q, dq, dq, ddq)
            np.testing.assert_allclose(model.inverse_dynamics(q, dq, ddq) + 2.5 * Y,
                                       loaded.inverse_dynamics(q, dq, ddq), atol=1e-9)
            # The 1 kHz path of PandaModel computes the same from two models.
            dq_r, ddq_r = rng.uniform(-1.5, 1.5, (2, 7))
            np.testing.assert_allclose(model.payload_regressor(q, dq, dq_r, ddq_r),
                                       control.point_mass_regressor(q, dq, dq_r, ddq_r),
                                       atol=1e-9)


def test_point_mass_velocity_term_is_symmetric_in_its_two_velocities(rng):
    # Why the regressor may use dJ(q, dq) dq_r: for a point, dJ(q, a) b = dJ(q, b) a
    # (the Hessian of p(q) is symmetric), the Christoffel choice of C.
    q = random_configurations(rng, 1)[0]
    a, b = rng.normal(size=(2, 7))
    Y_ab = control.point_mass_regressor(q, a, b, ZERO)
    Y_ba = control.point_mass_regressor(q, b, a, ZERO)
    np.testing.assert_allclose(Y_ab, Y_ba, atol=1e-12)


# -- the simple laws ------------------------------------------------------------

def test_pd_is_zero_on_the_reference_and_opposes_the_error():
    pd = control.PD(100.0, 10.0)
    # exact: q - q is 0.0, and gains times zeros are zeros
    np.testing.assert_array_equal(pd.command(Q0, ZERO, Q0, ZERO, ZERO), ZERO)
    tau = pd.command(Q0 + 0.01, ZERO, Q0, ZERO, ZERO)
    np.testing.assert_allclose(tau, -1.0)


def test_pd_with_gravity_holds_the_arm_still(model):
    ctrl = control.PDGravity(model)
    hold = time_parameterize([Q0, Q0])
    with PandaSim(table=False) as sim:
        log = control.run(sim, ctrl, hold, duration=1.0)
    assert log.max_error() < 1e-6


def test_a_lost_reference_stops_the_run_and_says_when_on_both_clocks(model):
    # A run that starts 0.3 s into the simulation: its own time and the simulator's differ.
    with PandaSim(table=False) as sim:
        for _ in range(300):
            sim.step(model.gravity(sim.q))
        log = control.run(sim, control.PD(1e-6, 1e-6), time_parameterize([Q0, Q0]),
                          duration=1.0, max_error=0.05)
        clock, q_stop = sim.t, sim.q
    assert log.stopped.startswith(f"tracking lost at t = {clock:.3f} s "
                                  f"({log.t[-1] + 1e-3:.3f} s into this motion): joint ")
    assert "rad off" in log.stopped
    assert 0.3 + log.t[-1] == pytest.approx(clock - 1e-3)
    # exact at 0.05: the run's own test, the same subtraction from q_d = Q0 (copied)
    assert np.abs(log.q_est[-1] - Q0).max() <= 0.05 < np.abs(q_stop - Q0).max()


def test_commands_are_clipped_to_the_torque_limits():
    tau = control.PD(1e5, 1.0).command(Q0 + 0.5, ZERO, Q0, ZERO, ZERO)
    np.testing.assert_allclose(tau, -TAU_MAX)


def test_computed_torque_with_the_true_model_tracks_closely(motion):
    with PandaModel(payload_mass=1.0) as truth:
        log = track(control.ComputedTorque(truth), motion, 1.0)
    assert log.max_error() < 1e-3


@pytest.mark.parametrize("name", ["q", "dq", "q_d", "dq_d", "ddq_d"])
def test_a_nan_never_reaches_the_torque(model, name):
    args = dict(q=Q0, dq=ZERO, q_d=Q0, dq_d=ZERO, ddq_d=ZERO)
    args[name] = np.full(7, np.nan)
    for ctrl in (control.PD(1.0, 1.0), control.PDGravity(model, 1.0, 1.0),
                 control.ComputedTorque(model), control.AdaptiveController(model, 1e-3)):
        with pytest.raises(ValueError, match=rf"{name}\[0\] = nan is not finite"):
            ctrl.command(**args)


def test_a_reference_of_the_wrong_shape_is_refused(model):
    ctrl = control.AdaptiveController(model, 1e-3)
    with pytest.raises(ValueError, match=r"q_d must have shape \(7,\)"):
        ctrl.command(Q0, ZERO, Q0[:6], ZERO, ZERO)
    assert ctrl.m_hat == 0.0          # nothing was integrated


# -- adaptation ---------------------------------------------------------------

@pytest.mark.parametrize("mass", [0.5, 2.0, 3.0])
def test_mass_estimate_converges_within_two_seconds(model, motion, mass):
    log = track(control.AdaptiveController(model, 1e-3), motion, mass)
    inside = np.abs(log.m_hat - mass) <= 0.05 * mass
    first = int(np.argmax(inside))
    assert inside[first:].all() and log.t[first] < 2.0


def test_lyapunov_function_never_increases_beyond_the_discretisation(model, motion):
    """dV/dt = -s'K_D s <= 0 in continuous time; a step of dt adds O(dt^2) at most
    (the law acts on the state at the start of the period)."""
    increases = []
    for dt in (1e-3, 5e-4):
        with PandaModel(payload_mass=2.0) as truth:
            log = track(control.AdaptiveController(model, dt), motion, 2.0, dt=dt, truth=truth)
        dV = np.diff(log.V)
        increases.append(dV.max())
        assert log.V[-1] < 1e-3 * log.V[0]
        assert dV.max() < 1e-3 * log.V[0]
    # Halving the step cuts the largest increase about fourfold: an O(dt^2) effect.
    assert increases[0] / increases[1] > 3.0


def test_projection_keeps_the_estimate_in_its_interval(model, motion):
    log = track(control.AdaptiveController(model, 1e-3, m_max=1.0), motion, 2.0)
    assert log.m_hat.max() == pytest.approx(1.0)
    log = track(control.AdaptiveController(model, 1e-3, m_hat=0.5, gamma=200.0), motion, 0.0)
    assert log.m_hat.min() >= 0.0 and log.m_hat[-1] < 0.01   # exact: m_hat is np.clip'ed


def test_frozen_adaptation_keeps_the_estimate(model, motion):
    log = track(control.AdaptiveController(model, 1e-3, m_hat=1.2, adapt=False), motion, 2.0)
    np.testing.assert_array_equal(log.m_hat, 1.2)     # exact: never updated, only copied


def test_a_creeping_reference_gets_the_whole_coulomb_level(model):
    """5 mrad/s, a joint that barely moves on a planned path: anything short of the
    level leaves the joint stuck, and its growing error is learned as payload."""
    mu = robot.coulomb_friction_levels()
    dq_d = np.full(7, 0.005)
    with_, without = (control.AdaptiveController(model, 1e-3, coulomb=c, adapt=False)
                      .command(Q0, dq_d, Q0, dq_d, ZERO) for c in (mu, None))
    assert np.all(with_ - without >= 0.98 * mu)


def test_the_average_is_the_mean_of_the_estimates_of_the_adapting_periods(model, motion):
    # A tolerance as wide as the interval: the climb from 0 to 1 kg restarts nothing.
    ctrl = control.AdaptiveController(model, 1e-3, rest_speed=0.01, average_tolerance=3.0)
    assert ctrl.m_average == ctrl.m_hat == 0.0        # nothing averaged yet
    log = track(ctrl, motion, 1.0)
    adapting = np.linalg.norm(log.dq_d, axis=1) > 0.01
    assert 0 < adapting.sum() < len(log.t)          # the motion rests at its ends
    # A running sum over ~1500 periods against np.mean's pairwise sum: they differ by
    # less than n eps = 2e-13 relative, not to the bit.
    assert ctrl.m_average == pytest.approx(log.m_hat[adapting].mean(), rel=1e-12)
    ctrl.restart_average()
    assert ctrl.m_average == ctrl.m_hat              # exact: with no period, m_hat itself


def test_the_average_restarts_when_the_estimate_leaves_it(model, motion):
    ctrl = control.AdaptiveController(model, 1e-3, average_tolerance=0.1)
    track(ctrl, motion, 1.0)
    before = ctrl.m_average
    ctrl.m_hat = before + 0.5                         # as if the mass had jumped
    q_d, dq_d, ddq_d = motion.sample(0.5 * motion.duration)
    ctrl.command(q_d, dq_d, q_d, dq_d, ddq_d)
    # exact: the mean of one period is (0.0 + m_hat) / 1, the new estimate itself
    assert ctrl.m_average == ctrl.m_hat != before


def test_the_average_has_less_spread_than_the_noisy_estimate(model, motion):
    """1 mrad encoder noise: the mean over the second half is closer than m_hat strays."""
    ctrl, jf = filtered_adaptive(model)
    with PandaSim(table=False, joint_noise_std=1e-3, seed=3) as sim:
        sim.set_payload(0.2)
        control.run(sim, ctrl, motion, joint_filter=jf)
        ctrl.restart_average()
        log = control.run(sim, ctrl, motion, joint_filter=jf)
    stray = np.abs(log.m_hat - 0.2).max()
    assert abs(ctrl.m_average - 0.2) < 0.1 * stray


def test_adaptive_control_beats_computed_torque_with_the_nominal_model(model, motion):
    nominal = track(control.ComputedTorque(model), motion, 2.0)
    adaptive = track(control.AdaptiveController(model, 1e-3), motion, 2.0)
    assert nominal.tracking_rms() > 5 * adaptive.tracking_rms()
    assert adaptive.saturated_periods() == 0


def test_saturated_periods_counts_the_periods_at_a_torque_limit():
    tau_max = robot.joint_limits().tau_max
    tau, zeros = np.zeros((4, 7)), np.zeros((4, 7))
    tau[1, 6] = -tau_max[6]                           # one joint at its limit is enough
    tau[2] = 0.999 * tau_max                          # near every limit is not
    tau[3] = np.clip(2 * tau_max, -tau_max, tau_max)  # clipped, as control._clip does
    log = RunLog(np.arange(4) * 1e-3, zeros, zeros, zeros, zeros, zeros, zeros, tau,
                 np.zeros(4))
    assert log.saturated_periods() == 2


def test_run_with_noise_and_the_joint_filter(model, motion):
    ctrl, jf = filtered_adaptive(model)
    with PandaSim(table=False, joint_noise_std=1e-3, seed=3) as sim:
        sim.set_payload(1.0)
        log = control.run(sim, ctrl, motion, joint_filter=jf, duration=motion.duration + 1.0)
    n = len(log.t)
    assert log.q.shape == log.q_est.shape == log.tau.shape == (n, 7) and log.V is None
    assert log.tracking_rms() < 5e-3
    assert abs(log.m_hat[-1] - 1.0) < 0.02


def test_estimated_payload_model_predicts_with_the_current_estimate(model, rng):
    ctrl = control.AdaptiveController(model, 1e-3, m_hat=2.0)
    predictor = control.EstimatedPayloadModel(model, ctrl)
    with PandaModel(payload_mass=2.0) as loaded:
        for q in random_configurations(rng, 5):
            dq, tau = rng.uniform(-1, 1, 7), rng.uniform(-5, 5, 7)
            np.testing.assert_allclose(predictor.forward_dynamics(q, dq, tau),
                                       loaded.forward_dynamics(q, dq, tau), atol=1e-8)


def test_payload_terms_are_the_jacobian_formulas(model, rng):
    """M_1 = J_p^T J_p and b_1 = J_p^T (dJ_p dq - g), with J_p from kinematics."""
    from pandalab import kinematics

    for q in random_configurations(rng, 5):
        dq = rng.uniform(-1.5, 1.5, 7)
        J, dJ = kinematics.jacobian_and_derivative(q, dq)
        M_1, b_1 = control.point_mass_dynamics(q, dq)
        np.testing.assert_allclose(M_1, J[:3].T @ J[:3], rtol=0, atol=1e-12)
        np.testing.assert_allclose(b_1, J[:3].T @ (dJ[:3] @ dq - robot.GRAVITY), rtol=0,
                                   atol=1e-12)
        for fast, kinematic in zip(model.payload_dynamics(q, dq), (M_1, b_1), strict=True):
            np.testing.assert_allclose(fast, kinematic, rtol=0, atol=1e-12)


def test_cached_model_agrees_with_its_model_and_refreshes_only_when_q_moves(model, rng):
    cached = control.CachedModel(model, tolerance=0.005)
    q = random_configurations(rng, 1)[0]
    dq, dq_r, ddq_r = rng.uniform(-1, 1, (3, 7))
    np.testing.assert_allclose(cached.reference_torque(q, dq, dq_r, ddq_r),
                               model.reference_torque(q, dq, dq_r, ddq_r), atol=1e-9)
    np.testing.assert_allclose(cached.forward_dynamics(q, dq, ddq_r),
                               model.forward_dynamics(q, dq, ddq_r), atol=1e-8)
    # Within the tolerance the terms are reused: exact in dq, off by O(tolerance) in q.
    near = q + 0.004
    tau = cached.inverse_dynamics(near, dq, ddq_r)
    assert cached.refreshes == 1
    assert np.abs(tau - model.inverse_dynamics(near, dq, ddq_r)).max() < 0.02 * np.abs(tau).max()
    cached.gravity(q + 0.006)
    assert cached.refreshes == 2


def test_a_stepwise_cache_evaluates_one_network_per_query(model, rng):
    """After the first query, a refresh evaluates M-hat and Gamma-hat; G-hat at the
    same point follows at the next query at another q: never both in one query."""
    calls = []

    class Counted:
        def mass_matrix(self, q):
            calls.append("M")
            return model.mass_matrix(q)

        def christoffel(self, q):
            return model.christoffel(q)

        def gravity(self, q):
            calls.append("G")
            return model.gravity(q)

    cached = control.CachedModel(Counted(), tolerance=0.005)
    q = random_configurations(rng, 1)[0]
    cached.gravity(q)
    assert calls == ["M", "G"]
    moved = q + 0.006
    calls.clear()
    np.testing.assert_allclose(cached.gravity(moved), model.gravity(q), rtol=1e-12)
    assert calls == ["M"] and cached.refreshes == 2
    calls.clear()
    np.testing.assert_allclose(cached.gravity(moved + 1e-4), model.gravity(moved),
                               rtol=1e-12)
    assert calls == ["G"] and cached.refreshes == 2


def test_a_first_order_cache_is_continuous_in_q(model, rng):
    """Extrapolated with its derivatives, the cached terms are off by O(tolerance^2)."""
    q = random_configurations(rng, 1)[0]
    dq, ddq = rng.uniform(-1, 1, (2, 7))
    near = q + 0.004
    errors = []
    for first_order in (False, True):
        cached = control.CachedModel(model, tolerance=0.005, first_order=first_order)
        cached.gravity(q)
        errors.append(np.abs(cached.inverse_dynamics(near, dq, ddq)
                             - model.inverse_dynamics(near, dq, ddq)).max())
        assert cached.refreshes == 1
    assert errors[1] < 0.05 * errors[0]
