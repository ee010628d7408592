"""The Lyapunov analyses of pandalab.symbolic: every dV/dt identity proved on the
two-link arm, the proposal's flaws shown by counterexamples, the closed loops in
numbers, and bad input."""

import dataclasses

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from pandalab.lyapunov import projection_lemma
from pandalab.symbolic import (
    TWO_LINK_PARAMS,
    LyapunovAnalysis,
    adaptive_pd_gravity_lyapunov,
    closed_loop_ode,
    desired_symbols,
    gain_matrix,
    gravity_regressor,
    is_zero,
    lambdify_dynamics,
    mass_matrix_derivative,
    pd_gravity_lyapunov,
    planar_arm,
    proposal_candidate,
    proposal_lyapunov,
    slotine_li_lyapunov,
)

GAINS = dict(K_P=np.diag([30.0, 20.0]), K_D=np.diag([10.0, 5.0]), Lambda=[5.0, 5.0],
             Gamma=np.full(5, 20.0))


def quad(x, A, y=None):
    return (sp.Matrix(x).T * sp.Matrix(A) * sp.Matrix(x if y is None else y))[0, 0]


def gains_for(analysis, **overrides):
    gains = {k: GAINS[k] for k in analysis.gains} | overrides
    if "Gamma" in gains:
        gains["Gamma"] = np.full(len(analysis.symbols["a"]), 20.0)
    return gains


def moving(t):
    """A smooth desired motion of the two joints [rad, rad/s, rad/s^2]."""
    w = np.array([1.3, 1.9])
    return 0.4 * np.sin(w * t) + 0.3, 0.4 * w * np.cos(w * t), -0.4 * w**2 * np.sin(w * t)


@pytest.fixture(scope="module")
def arm():
    return planar_arm(2)


@pytest.fixture(scope="module")
def slotine():
    return slotine_li_lyapunov(2)


# -- the identities ---------------------------------------------------------------------------

@pytest.mark.parametrize("build", [pd_gravity_lyapunov, adaptive_pd_gravity_lyapunov,
                                   slotine_li_lyapunov,
                                   lambda n: proposal_lyapunov(n, position_term=True)],
                         ids=["pd_gravity", "adaptive_pd_gravity", "slotine_li",
                              "proposal_repaired"])
def test_dV_dt_equals_the_claim(build):
    analysis = build(2)
    assert isinstance(analysis, LyapunovAnalysis)
    assert analysis.holds(), analysis.residual()
    assert analysis.residual() == 0
    assert analysis.assumptions


def test_claims_are_the_textbook_expressions(arm, slotine):
    pd = pd_gravity_lyapunov(arm)
    assert is_zero(pd.claim + quad(arm.dq, pd.gains["K_D"]))
    s = slotine.symbols["s"]
    assert is_zero(slotine.claim + quad(s, slotine.gains["K_D"]))
    # s = dq~ + Lambda q~ and dq_r = dq_d - Lambda q~ with q~ = q - q_d
    q_d, dq_d, _ = desired_symbols(2)
    Lam = slotine.gains["Lambda"]
    assert all(is_zero(e) for e in s - (arm.dq - dq_d + Lam * (arm.q - q_d)))
    assert all(is_zero(e) for e in slotine.symbols["dq_r"] - (dq_d - Lam * (arm.q - q_d)))
    assert all(is_zero(e) for e in slotine.symbols["a_tilde"]
               - (slotine.symbols["a_hat"] - slotine.symbols["a"]))


def test_the_shortcut_dV_ddq_equals_M_e_holds(arm, slotine):
    # _along_closed_loop replaces dV/d(dq) . ddq by e^T M ddq: check that premise.
    cases = [(slotine, slotine.symbols["s"]), (pd_gravity_lyapunov(arm), arm.dq),
             (adaptive_pd_gravity_lyapunov(arm), arm.dq),
             (proposal_lyapunov(arm), proposal_lyapunov(arm).symbols["dq_tilde"])]
    for analysis, e in cases:
        grad = sp.Matrix([sp.diff(analysis.V, x) for x in arm.dq])
        assert all(is_zero(g) for g in grad - arm.M * e), analysis.name


def test_skew_symmetry_is_what_cancels_the_velocity_terms(arm):
    # Same C dq, but dM/dt - 2C' is not skew: the identity fails by s^T (dM/2 - C') s.
    h = arm.m[1] * arm.l[0] * arm.r[1] * sp.sin(arm.q[1])
    dq1, dq2 = arm.dq
    C_other = sp.ImmutableMatrix([[-2 * h * dq2, -h * dq2], [h * dq1, 0]])
    assert all(is_zero(e) for e in C_other * arm.dq - arm.C * arm.dq)
    other = slotine_li_lyapunov(dataclasses.replace(arm, C=C_other))
    assert not other.holds()
    s = other.symbols["s"]
    M_dot = mass_matrix_derivative(arm.M, arm.q, arm.dq)
    assert is_zero(other.V_dot - other.claim - quad(s, M_dot / 2 - C_other))


def test_the_update_law_is_what_cancels_the_parameter_error(slotine):
    free = slotine_li_lyapunov(2, update=False)
    a_t, Y, s = (free.symbols[k] for k in ("a_tilde", "Y", "s"))
    a_hat_dot = sp.Matrix(sp.symbols("ahatdot1:6", real=True))
    Gamma = free.gains["Gamma"]
    expected = (a_t.T * (Gamma.inv() * a_hat_dot + Y.T * s))[0, 0]
    assert is_zero(free.V_dot - free.claim - expected)
    # ... and -Gamma Y^T s is the rate the full analysis uses
    for k, x in enumerate(slotine.symbols["a_hat"]):
        assert is_zero(slotine.rates[x] + (Gamma * Y.T * s)[k])


def test_gravity_regressor_reproduces_G(arm):
    Y_g, a_g = gravity_regressor(arm)
    assert Y_g.shape == (2, 2)
    assert all(is_zero(e) for e in Y_g * a_g - arm.G)


# -- the proposal -----------------------------------------------------------------------------

def test_eq8_as_written_is_not_a_function_of_the_state_and_can_be_negative(arm):
    V, sym = proposal_candidate(arm)
    assert any(V.has(x) for x in sym["ddq_tilde"])        # depends on the acceleration error
    at = {x: 0 for x in (*sym["q_tilde"], *sym["a_tilde"])}
    at |= {a: -v for a, v in zip(sym["ddq_tilde"], sym["dq_tilde"], strict=True)}
    V_at = V.xreplace(at)
    assert is_zero(V_at + quad(sym["dq_tilde"], arm.M) / 2)  # = -1/2 dq~^T M dq~
    M = lambdify_dynamics(arm, TWO_LINK_PARAMS).M([0.3, -0.4])
    dq_t = np.array([1.0, -0.5])
    assert -0.5 * dq_t @ M @ dq_t < 0


def test_eq10_leaves_a_sign_indefinite_term(arm):
    written = proposal_lyapunov(arm)
    assert not written.holds()
    q_t, dq_t = written.symbols["q_tilde"], written.symbols["dq_tilde"]
    assert is_zero(written.residual() - quad(dq_t, written.gains["K_P"], q_t))
    # a state where dV/dt > 0 with the model exact (a-hat = a)
    ode = closed_loop_ode(written, TWO_LINK_PARAMS, dict(K_P=20.0, K_D=5.0, Gamma=1.0),
                          lambda t: (np.array([0.3, 0.2]), np.zeros(2), np.zeros(2)))
    x = np.concatenate([[0.8, 0.2], [0.1, 0.0], ode.a])
    assert ode.V_dot(0.0, x) == pytest.approx(-5.0 * 0.1**2 + 20.0 * 0.5 * 0.1)
    assert ode.V_dot(0.0, x) > 0


def test_eq12_with_dq_tilde_is_what_the_derivation_gives(arm):
    free = proposal_lyapunov(arm, update=False)
    a_t, Y, dq_t, q_t = (free.symbols[k] for k in ("a_tilde", "Y", "dq_tilde", "q_tilde"))
    a_hat_dot = sp.Matrix(sp.symbols("ahatdot1:6", real=True))
    G = free.gains["Gamma"]
    eq12 = (-quad(dq_t, free.gains["K_D"]) + (a_t.T * (G * a_hat_dot + Y.T * dq_t))[0, 0]
            + quad(dq_t, free.gains["K_P"], q_t))          # + the term Eq. 10 leaves behind
    assert is_zero(free.V_dot - eq12)


def test_repaired_proposal_is_stable_but_q_tilde_need_not_vanish(arm):
    adaptive = adaptive_pd_gravity_lyapunov(arm)
    assert adaptive.holds()
    Y_g, a_t, q_t = (adaptive.symbols[k] for k in ("Y", "a_tilde", "q_tilde"))
    at_rest = {x: 0 for x in arm.dq}
    # At dq = 0 the closed loop is M ddq = Y_g a~ - K_P q~ and a-hat stops ...
    rest = adaptive.M_ddq.xreplace(at_rest) - (Y_g * a_t - adaptive.gains["K_P"] * q_t)
    assert all(is_zero(e) for e in rest)
    assert all(is_zero(adaptive.rates[x].xreplace(at_rest)) for x in adaptive.symbols["a_hat"])
    # ... so q_d = q - K_P^-1 Y_g(q) a~ makes (q, 0, a + a~) an equilibrium with q~ != 0.
    K_P = GAINS["K_P"]
    q, a_tilde = np.array([0.4, 0.3]), np.array([-0.5, 0.1])
    Yg = np.array([[np.cos(q[0]), np.cos(q.sum())], [0.0, np.cos(q.sum())]]) * 9.81
    q_d = q - np.linalg.solve(K_P, Yg @ a_tilde)
    ode = closed_loop_ode(adaptive, TWO_LINK_PARAMS, gains_for(adaptive), q_d)
    x = np.concatenate([q, np.zeros(2), ode.a + a_tilde])
    assert np.abs(ode.rhs(0.0, x)).max() < 1e-12
    assert np.linalg.norm(q - q_d) > 0.1


# -- in numbers -------------------------------------------------------------------------------

def test_slotine_li_V_decreases_along_a_simulated_run_as_dV_dt_says(slotine):
    ode = closed_loop_ode(slotine, TWO_LINK_PARAMS, gains_for(slotine), moving)
    x0 = np.concatenate([[0.0, -0.2], [0.0, 0.0], np.zeros(5)])
    sol = solve_ivp(ode.rhs, (0.0, 1.0), x0, rtol=1e-9, atol=1e-11, dense_output=True)
    t = np.linspace(0.0, 1.0, 201)
    V = np.array([ode.V(ti, sol.sol(ti)) for ti in t])
    assert np.diff(V).max() <= 1e-9 * V[0]
    assert V[-1] < 0.5 * V[0]
    h = 1e-5
    for ti in (0.2, 0.7):
        fd = (ode.V(ti + h, sol.sol(ti + h)) - ode.V(ti - h, sol.sol(ti - h))) / (2 * h)
        assert ode.V_dot(ti, sol.sol(ti)) == pytest.approx(fd, rel=1e-5, abs=1e-8)
    s = slotine.symbols["s"]
    K_D = GAINS["K_D"]
    q, dq, _ = ode.split(sol.sol(0.5))
    q_d, dq_d, _ = moving(0.5)
    s_num = dq - dq_d + 5.0 * (q - q_d)
    assert ode.V_dot(0.5, sol.sol(0.5)) == pytest.approx(-s_num @ K_D @ s_num)
    assert s.shape == (2, 1)


def test_pd_gravity_reaches_the_set_point():
    analysis = pd_gravity_lyapunov(2)
    q_d = np.array([0.8, 0.6])
    ode = closed_loop_ode(analysis, TWO_LINK_PARAMS, gains_for(analysis), q_d)
    run = ode.simulate(np.zeros(4), 8.0, samples=401)
    assert run.q.shape == (401, 2) and run.a_hat.shape == (401, 0)
    assert np.abs(run.q[-1] - q_d).max() < 1e-4
    assert np.diff(run.V).max() <= 1e-9 * run.V[0]
    assert ode.tau(0.0, np.zeros(4)) == pytest.approx(
        lambdify_dynamics(planar_arm(2), TWO_LINK_PARAMS).G([0.0, 0.0]) + GAINS["K_P"] @ q_d)


# -- bad input --------------------------------------------------------------------------------

@pytest.mark.parametrize("n", [0, -1, 7, 2.0, True])
def test_bad_link_counts_raise(n):
    with pytest.raises(ValueError, match=r"link count, an integer in \[1, 6\]; got"):
        slotine_li_lyapunov(n)


def test_bad_arm_and_gain_symbols_raise():
    with pytest.raises(ValueError, match="arm must be a SymbolicArm or a link count"):
        pd_gravity_lyapunov("2")
    with pytest.raises(ValueError, match="n must be an integer >= 1"):
        gain_matrix("K_D", 0)
    with pytest.raises(ValueError, match="n must be an integer"):
        desired_symbols(0)


@pytest.mark.parametrize("gains, match", [
    (dict(K_D=np.diag([10.0, 5.0]), Lambda=[5.0, 5.0]), r"missing \['Gamma'\]"),
    (dict(GAINS), r"unknown \['K_P'\]"),
    (dict(K_D=np.array([[1.0, 2.0], [2.0, 1.0]]), Lambda=5.0, Gamma=1.0),
     "K_D must be positive definite, got smallest eigenvalue -1"),
    (dict(K_D=np.array([[1.0, 0.5], [0.0, 1.0]]), Lambda=5.0, Gamma=1.0),
     "K_D must be symmetric"),
    (dict(K_D=1.0, Lambda=np.array([[5.0, 1.0], [1.0, 5.0]]), Gamma=1.0),
     "Lambda must be diagonal"),
    (dict(K_D=1.0, Lambda=5.0, Gamma=-1.0), r"Gamma = -1.0 is outside \(0"),
    (dict(K_D=np.ones(3), Lambda=5.0, Gamma=1.0), r"K_D must be a scalar, shape \(2,\)"),
    (dict(K_D=[np.nan, 1.0], Lambda=5.0, Gamma=1.0), "K_D contains NaN"),
])
def test_bad_gains_raise(slotine, gains, match):
    with pytest.raises(ValueError, match=match):
        closed_loop_ode(slotine, TWO_LINK_PARAMS, gains, moving)


def test_bad_references_values_and_analyses_raise(slotine):
    pd = pd_gravity_lyapunov(2)
    pd_gains = dict(K_P=1.0, K_D=1.0)
    with pytest.raises(ValueError, match="constant set point"):
        closed_loop_ode(pd, TWO_LINK_PARAMS, pd_gains, moving)
    with pytest.raises(ValueError, match=r"reference must have shape \(2,\)"):
        closed_loop_ode(pd, TWO_LINK_PARAMS, pd_gains, [0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="missing"):
        closed_loop_ode(pd, {"m1": 1.0}, pd_gains, [0.1, 0.2])
    with pytest.raises(ValueError, match="no update law"):
        closed_loop_ode(slotine_li_lyapunov(2, update=False), TWO_LINK_PARAMS,
                        dict(K_D=1.0, Lambda=1.0, Gamma=1.0), moving)
    with pytest.raises(ValueError, match="analysis must be a LyapunovAnalysis"):
        closed_loop_ode("slotine", TWO_LINK_PARAMS, pd_gains, [0.1, 0.2])
    ode = closed_loop_ode(slotine, TWO_LINK_PARAMS, dict(K_D=1.0, Lambda=1.0, Gamma=1.0),
                          lambda t: (np.array([np.nan, 0.0]), np.zeros(2), np.zeros(2)))
    with pytest.raises(ValueError, match=r"q_d\[0\] = nan is not finite"):
        ode.rhs(0.0, np.zeros(9))
    with pytest.raises(ValueError, match=r"x must have shape \(9,\)"):
        ode.rhs(0.0, np.zeros(4))
    with pytest.raises(ValueError, match=r"duration = -1.0 is outside"):
        ode.simulate(np.zeros(9), -1.0)
    with pytest.raises(ValueError, match="samples must be an integer >= 2"):
        ode.simulate(np.zeros(9), 1.0, samples=1)


def _other_factorisation(arm):
    """A C' with the arm's C' dq but dM/dt - 2C' not skew-symmetric."""
    h = arm.m[1] * arm.l[0] * arm.r[1] * sp.sin(arm.q[1])
    dq1, dq2 = arm.dq
    C_other = sp.ImmutableMatrix([[-2 * h * dq2, -h * dq2], [h * dq1, 0]])
    assert all(is_zero(e) for e in C_other * arm.dq - arm.C * arm.dq)
    return dataclasses.replace(arm, C=C_other)


def test_the_pd_proofs_need_only_the_energy_balance(arm):
    """dq^T (dM/dt - 2C') dq = 0 for any C' with the arm's C' dq: both PD laws keep their
    identity with a C' that breaks the skew symmetry (which Slotine and Li's needs)."""
    other = _other_factorisation(arm)
    assert pd_gravity_lyapunov(other).holds()
    assert adaptive_pd_gravity_lyapunov(other).holds()
    assert not slotine_li_lyapunov(other).holds()


def test_a_disturbance_torque_enters_dV_as_s_d(arm):
    disturbed = slotine_li_lyapunov(arm, disturbance=True)
    assert disturbed.holds()
    s, d = disturbed.symbols["s"], disturbed.symbols["d"]
    assert is_zero(disturbed.V_dot + quad(s, disturbed.gains["K_D"]) - (s.T * d)[0, 0])


def test_the_identity_holds_for_an_inertia_scaled_damping(arm, slotine):
    """K_D is never differentiated: K_D(q) = kappa M(q), as on the Panda, keeps it."""
    kappa = sp.Symbol("kappa", positive=True)
    K_D = slotine.gains["K_D"]
    scaled = {K_D[i, j]: kappa * arm.M[i, j] for i in range(2) for j in range(2)}
    assert is_zero((slotine.V_dot - slotine.claim).xreplace(scaled))
    s = slotine.symbols["s"]
    assert is_zero(slotine.claim.xreplace(scaled) + kappa * quad(s, arm.M))


def test_the_projection_never_moves_the_estimate_away_from_a_mass_inside():
    lemma = projection_lemma()
    u, w = sp.Symbol("u", positive=True), sp.Symbol("w", nonnegative=True)
    for change in lemma.values():
        assert change.is_nonpositive and is_zero(change + u * (u + 2 * w))
