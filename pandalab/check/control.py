"""Checkers for the exercises of the Control part.

The Lyapunov chapter's references come from :mod:`pandalab.symbolic` (the
closed loops of the two-link arm whose derivatives it proves), the adaptive
payload chapter's from :mod:`pandalab.control` and the Panda's model.
"""

from __future__ import annotations

import functools

import numpy as np
import sympy as sp

from pandalab import control, lyapunov, symbolic, two_link
from pandalab.check._results import CheckResult, choice, compare, exercise
from pandalab.dynamics import PandaModel, RigidPayload

__all__ = ["adaptive_offset", "computed_torque_offset", "damping_eigenvalue",
           "first_moment_gain_limit", "noisy_adaptation_gain", "off_centre_grip",
           "pd_gravity_power", "proposal_power", "regressor_at_rest", "tracking_convergence"]

_ZERO = np.zeros(control.N)


def _gain(K, n: int = 2) -> np.ndarray:
    """A gain as an (n, n) matrix: a scalar times the identity, a diagonal, or a matrix."""
    K = np.asarray(K, dtype=float)
    if K.ndim == 0:
        return float(K) * np.eye(n)
    return np.diag(K) if K.ndim == 1 else K


def _key(K) -> tuple[float, ...]:
    """A hashable form of a gain, for the caches below."""
    return tuple(_gain(K).ravel())


def _close(answer, expected, rtol: float = 1e-6, atol: float = 1e-9) -> bool:
    """Whether ``answer`` is a finite array of ``expected``'s shape, close to it."""
    try:
        arr = np.asarray(answer, dtype=float)
    except (TypeError, ValueError):
        return False
    expected = np.asarray(expected, dtype=float)
    return arr.shape == expected.shape and bool(np.allclose(arr, expected, rtol=rtol,
                                                            atol=atol))


def _hint(result: CheckResult, hint: str) -> CheckResult:
    """``result`` with ``hint`` added to its message."""
    return CheckResult(result.passed, f"{result.message}. {hint}")


# ------------------------------------------------- the Lyapunov chapter (two links)

@functools.lru_cache(maxsize=8)
def _pd_gravity_ode(K_D: tuple[float, ...]) -> lyapunov.ClosedLoopODE:
    # K_P and the set point do not enter dV/dt; any valid ones do.
    return lyapunov.closed_loop_ode(lyapunov.pd_gravity_lyapunov(2), two_link.TWO_LINK_PARAMS,
                                    dict(K_P=1.0, K_D=np.reshape(K_D, (2, 2))), [0.0, 0.0])


@exercise("compute")
def pd_gravity_power(answer, q, dq, K_D) -> CheckResult:
    r"""Exercise: :math:`\dot V` [W] of PD with gravity compensation on the two-link arm,
    at the state ``q`` [rad], ``dq`` [rad/s], with the damping ``K_D`` [N m s/rad].

    The reference is the derivative ``pandalab.lyapunov.pd_gravity_lyapunov`` proves,
    evaluated by :func:`pandalab.lyapunov.closed_loop_ode`.
    """
    x = np.concatenate([np.asarray(q, dtype=float), np.asarray(dq, dtype=float)])
    expected = _pd_gravity_ode(_key(K_D)).V_dot(0.0, x)
    result = compare(answer, expected, "V̇ [W]", rtol=1e-6, atol=1e-9)
    dq = x[2:]
    if not result and answer is not None and _close(answer, -dq @ dq):
        return _hint(result, "The damping weighs the velocities: V̇ = −q̇ᵀ K_D q̇, "
                             "with the gain inside")
    return result


_PROPOSAL_SET_POINT = (0.3, 0.2)   # [rad]; with the exact model dV/dt depends on errors only


@functools.lru_cache(maxsize=8)
def _proposal_ode(K_p: tuple[float, ...], K_d: tuple[float, ...]) -> lyapunov.ClosedLoopODE:
    q_d = np.array(_PROPOSAL_SET_POINT)
    return lyapunov.closed_loop_ode(
        lyapunov.proposal_lyapunov(2), two_link.TWO_LINK_PARAMS,
        dict(K_P=np.reshape(K_p, (2, 2)), K_D=np.reshape(K_d, (2, 2)), Gamma=1.0),
        lambda t: (q_d, np.zeros(2), np.zeros(2)))


@exercise("compute")
def proposal_power(answer, q_tilde, dq_tilde, K_p, K_d) -> CheckResult:
    r"""Exercise: :math:`\dot V` [W] of the proposal's Eq. 10 with the exact model
    (:math:`\hat a = a`), at the errors ``q_tilde`` [rad], ``dq_tilde`` [rad/s] from a
    set point at rest, with the gains ``K_p`` [N m/rad] and ``K_d`` [N m s/rad].

    The reference is ``pandalab.lyapunov.proposal_lyapunov``'s derivative, evaluated
    by :func:`pandalab.lyapunov.closed_loop_ode`.
    """
    q_t, dq_t = np.asarray(q_tilde, dtype=float), np.asarray(dq_tilde, dtype=float)
    ode = _proposal_ode(_key(K_p), _key(K_d))
    x = np.concatenate([np.array(_PROPOSAL_SET_POINT) + q_t, dq_t, ode.a])
    result = compare(answer, ode.V_dot(0.0, x), "V̇ [W]", rtol=1e-6, atol=1e-9)
    if result or answer is None:
        return result
    if _close(answer, -dq_t @ _gain(K_d) @ dq_t):
        return _hint(result, "That is what Eq. 11 and 12 claim; sympy found one more term "
                             "that Eq. 10 leaves behind, (dq̃/dt)ᵀ K_p q̃")
    if _close(answer, -dq_t @ _gain(K_d) @ dq_t - dq_t @ _gain(K_p) @ q_t):
        return _hint(result, "The left-over term comes with a plus sign: Eq. 9 asks the "
                             "law to cancel it with −K_p q̃, and Eq. 10 does not")
    return result


@functools.lru_cache(maxsize=1)
def _gravity_regressor():
    Y_g, _ = lyapunov.gravity_regressor(symbolic.planar_arm(2))
    arm = symbolic.planar_arm(2)
    return sp.lambdify([list(arm.q)], Y_g.xreplace(
        {arm.g: two_link.TWO_LINK_PARAMS["g"]}), "numpy")


@exercise("compute")
def adaptive_offset(answer, q_rest, a_tilde, K_P) -> CheckResult:
    r"""Exercise: the resting offset :math:`\tilde q` [rad] of adaptive gravity
    compensation on the two-link arm, from the equilibrium condition
    :math:`K_P\tilde q = Y_g(q)\,\tilde a` at the resting pose ``q_rest`` [rad], with
    the parameter error ``a_tilde`` (estimate minus truth) and the stiffness ``K_P``.

    The reference solves that condition with ``pandalab.lyapunov.gravity_regressor``.
    """
    q_rest = np.asarray(q_rest, dtype=float)
    a_t = np.asarray(a_tilde, dtype=float)
    K_P = _gain(K_P)
    Y_g = np.asarray(_gravity_regressor()(q_rest), dtype=float)
    expected = np.linalg.solve(K_P, Y_g @ a_t)
    if answer is not None and not _close(answer, expected, 1e-5, 1e-7):
        if _close(answer, -expected, 1e-5, 1e-7):
            return CheckResult(False, "q̃ at rest has the opposite sign: ã is the estimate "
                                      "minus the truth, and q̃ = q − q_d")
        if _close(answer, np.linalg.solve(K_P, Y_g.T @ a_t), 1e-5, 1e-7):
            return CheckResult(False, "you used the transpose of Y_g: its row i is joint "
                                      "i's gravity torque per parameter (row 2 has no "
                                      "cos q1 term)")
        if _close(answer, Y_g @ a_t, 1e-5, 1e-7):
            return CheckResult(False, "that is the torque K_P q̃ [N m], not the angle: "
                                      "solve K_P q̃ = Y_g ã for q̃")
    return compare(answer, expected, "q̃ at rest [rad]", rtol=1e-5, atol=1e-7)


_TRACKING_OPTIONS = {
    "a": "Where Γ stands in V changes nothing but its name (adaptive gravity "
         "compensation uses Γ⁻¹ too, and stops with an offset); and neither law makes "
         "the parameter error decay: â is free to end wrong in both.",
    "b": "Barbalat's lemma only ever gives V̇ → 0, so what a law delivers is what its "
         "V̇ vanishes on. For Slotine and Li that is s = 0, the stable filter "
         "dq̃/dt = −Λq̃, so q̃ → 0 follows; the repaired proposal's V̇ is zero "
         "whenever dq̃/dt = 0, at any q̃, so it gives only dq̃/dt → 0.",
    "c": "â → a is not claimed: it needs persistent excitation, and at the set "
         "point the estimate ended with the inertial parameters far off while q̃ "
         "still went to zero.",
    "d": "Both arguments use Barbalat's lemma along a moving q_d (LaSalle's principle "
         "is for loops that do not depend on time). The difference is what V̇ "
         "vanishes on, not the lemma.",
}


@exercise("why")
def tracking_convergence(answer) -> CheckResult:
    r"""Exercise: why Slotine and Li's law gives :math:`\tilde q \to 0` and the
    repaired proposal does not, though both have a negative semi-definite
    :math:`\dot V` and both use Barbalat's lemma: (a) where :math:`\Gamma` stands in
    :math:`V`, (b) what :math:`\dot V` vanishes on (:math:`s = 0` against
    :math:`\dot{\tilde q} = 0`), (c) :math:`\hat a \to a`, (d) LaSalle against Barbalat.
    """
    return choice(answer, "b", _TRACKING_OPTIONS, "the reason")


# ------------------------------------------------- the adaptive payload chapter (Panda)

@exercise("compute")
def regressor_at_rest(answer, q) -> CheckResult:
    r"""Exercise: the point-mass regressor at rest, :math:`Y_m = -J_p(q)^\top g`
    [N m/kg], shape (7,): the gravity torque of one kilogram at the grasp point.

    The reference is :func:`pandalab.control.point_mass_regressor` with every rate zero.
    """
    expected = control.point_mass_regressor(q, _ZERO, _ZERO, _ZERO)
    result = compare(answer, expected, "Y_m at rest [N m/kg]", rtol=1e-9, atol=1e-12)
    if not result and answer is not None and np.shape(answer) != expected.shape:
        return _hint(result, "Use the linear (first three) rows of the Jacobian: "
                             "J_p has shape (3, 7), so J_pᵀ g has shape (7,)")
    return result


@exercise("compute")
def computed_torque_offset(answer, q_rest, mass, K_P) -> CheckResult:
    r"""Exercise: the steady error :math:`e = q - q_d` [rad] of computed torque with
    the nominal model (no payload) holding ``mass`` [kg] at rest at ``q_rest``, with
    the stiffness ``K_P`` [1/s²]: from :math:`-\hat M(q) K_P e = m\, Y_m(q, 0, 0, 0)`.

    The reference uses :class:`pandalab.dynamics.PandaModel` and
    :func:`pandalab.control.point_mass_regressor`.
    """
    q_rest = np.asarray(q_rest, dtype=float)
    Y = control.point_mass_regressor(q_rest, _ZERO, _ZERO, _ZERO)
    with PandaModel() as model:
        M = model.mass_matrix(q_rest)
    expected = -np.linalg.solve(M, mass * Y) / K_P
    result = compare(answer, expected, "steady error [rad]", rtol=1e-6, atol=1e-9)
    if result or answer is None:
        return result
    if _close(answer, -mass * Y / K_P):
        return _hint(result, "Computed torque scales K_P e by the model's mass matrix: "
                             "solve with M̂(q) rather than dividing by K_P alone")
    if _close(answer, -mass * (M @ Y) / K_P):
        return _hint(result, "You multiplied by M̂(q); the error is M̂⁻¹ times the "
                             "torque (np.linalg.solve)")
    if _close(answer, -np.linalg.solve(M, Y) / K_P):
        return _hint(result, "Y_m is the torque per kilogram: multiply by the mass")
    return result


@exercise("compute")
def damping_eigenvalue(answer, q, K_D, dt) -> CheckResult:
    r"""Exercise: the largest eigenvalue of :math:`\Delta t\, M(q)^{-1} K_D` at ``q``
    for the diagonal damping ``K_D`` [N m s/rad] (7,) and the period ``dt`` [s], with
    the payload-free :class:`pandalab.dynamics.PandaModel`; above 2 the damping alone
    is unstable.
    """
    K = np.diag(np.asarray(K_D, dtype=float))
    with PandaModel() as model:
        M = model.mass_matrix(np.asarray(q, dtype=float))
    expected = dt * np.linalg.eigvals(np.linalg.solve(M, K)).real.max()
    result = compare(answer, expected, "largest eigenvalue of Δt M⁻¹K_D", rtol=1e-6)
    if result or answer is None:
        return result
    if _close(answer, expected / dt):
        return _hint(result, "Multiply by the period Δt: the eigenvalues of M⁻¹K_D "
                             "are rates [1/s]")
    if _close(answer, dt * np.linalg.eigvals(M @ K).real.max()):
        return _hint(result, "That is M K_D; the limit is on M⁻¹K_D (np.linalg.solve)")
    return result


_GAIN_OPTIONS = {
    "a": "V̇ = −sᵀ K_D s holds for every gain γ > 0: the loop stays stable, and the "
         "faster gain even tracked better.",
    "b": "The update integrates γ Y_mᵀ s, and with noisy readings s holds the "
         "filter's residual noise and lag as well as the true error: a larger γ puts "
         "more of that into m̂ at each step, so the estimate swings around the truth "
         "for longer and wanders further from it. A smaller γ averages over a longer "
         "window, at the price of learning more slowly.",
    "c": "The projection acts only while m̂ is at 0 or 3 kg: the γ = 20 estimate "
         "touches the bound early on, but its later swings around 2 kg, and its end, "
         "lie well inside [0, 3] kg.",
    "d": "The filter predicts with whatever m̂ the loop hands it, at any gain; the "
         "run with the bare arm in the filter was the other one, far worse.",
}


@exercise("why")
def noisy_adaptation_gain(answer) -> CheckResult:
    r"""Exercise: with 1 mrad encoder noise and the filter predicting with the
    estimated payload, why does :math:`\gamma = 20` stay in the 5 % band later, and
    end further from the truth, than :math:`\gamma = 5`?
    (a) the Lyapunov argument fails at the larger gain, (b) the larger gain
    integrates more of the noise in :math:`s` into :math:`\hat m`, (c) the projection
    clips the faster estimate, (d) the filter falls back on the bare arm.
    """
    return choice(answer, "b", _GAIN_OPTIONS, "the reason")


_GRIP_OPTIONS = {
    "a": "The slip the page measures is small for both boxes, a millimetre or so; it "
         "cannot explain a tenth of the mass.",
    "b": "The rotational inertia is a small fraction of the wrist's own, and the "
         "centred box, whose estimate is right, has it too.",
    "c": "The weight acts to the side of the grasp point, a moment about it that a "
         "point mass at the grasp point cannot produce at any mass. The law settles on "
         "the mass that best explains the torques along the carry, and at rest the "
         "wrist holds the rest of the moment with its spring K_D Λ q̃, which takes a "
         "large error.",
    "d": "Both boxes weigh 2 kg, and the estimate stays below the 3 kg bound.",
}


@exercise("why")
def off_centre_grip(answer) -> CheckResult:
    r"""Exercise: why the box gripped 3 cm off its centre ends with :math:`\hat m`
    about a tenth off and the wrist far from its reference, when the centred box
    does not: (a) it slips, (b) its rotational inertia, (c) its weight's moment about
    the grasp point, (d) it is heavier.
    """
    return choice(answer, "c", _GRIP_OPTIONS, "the reason")


@exercise("compute")
def first_moment_gain_limit(answer, q, damping, dt) -> CheckResult:
    r"""Exercise: the largest gain :math:`\Gamma_h` (the same for :math:`h_x, h_y, h_z`)
    for which the first moment's update is stable at rest at ``q``, with
    :math:`K_D = \kappa M(q)` (``damping`` :math:`\kappa` [1/s], the payload-free
    :class:`pandalab.dynamics.PandaModel`) and the period ``dt`` [s]:
    :math:`2 / (\Delta t\, \lambda_{\max}(Y_h^\top K_D^{-1} Y_h))`, with :math:`Y_h`
    the first-moment columns of :class:`pandalab.dynamics.RigidPayload`'s regressor.
    """
    q = np.asarray(q, dtype=float)
    Y_h = RigidPayload().regressor(q, _ZERO, _ZERO, _ZERO)[:, 1:4]
    with PandaModel() as model:
        K_D = damping * model.mass_matrix(q)
    largest = np.linalg.eigvalsh(Y_h.T @ np.linalg.solve(K_D, Y_h)).max()
    expected = 2.0 / (dt * largest)
    result = compare(answer, expected, "largest stable Γ_h", rtol=1e-6)
    if result or answer is None:
        return result
    if _close(answer, 1.0 / (dt * largest)):
        return _hint(result, "The limit is 2, not 1: the update's factor per period, "
                             "1 − Δt Γ λ, must stay above −1")
    if _close(answer, 2.0 / largest):
        return _hint(result, "Divide by the period Δt as well: λ is a rate [1/s]")
    return result
