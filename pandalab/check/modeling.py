"""Checkers for the exercises of the Modeling part.

The Panda in PyBullet (``book/modeling/panda-in-pybullet.ipynb``):
:func:`kinetic_energy`, :func:`heaviest_gravity_joint`, :func:`payload_gravity` and
:func:`hidden_damping`. Euler-Lagrange with sympy
(``book/modeling/euler-lagrange-sympy.ipynb``): :func:`pendulum_inertia`,
:func:`two_link_gravity`, :func:`base_parameter_count` and
:func:`christoffel_skew_symmetry`.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from pandalab import robot, symbolic
from pandalab.check._results import CheckResult, choice, compare, exercise
from pandalab.dynamics import PandaModel

__all__ = ["base_parameter_count", "christoffel_skew_symmetry", "heaviest_gravity_joint",
           "hidden_damping", "kinetic_energy", "payload_gravity", "pendulum_inertia",
           "two_link_gravity"]


def _model(payload_mass: float = 0.0) -> PandaModel:
    return PandaModel(payload_mass=payload_mass)


# ------------------------------------------------------------- the Panda in PyBullet

@exercise("compute")
def kinetic_energy(answer, q, dq) -> CheckResult:
    r"""Exercise: the arm's kinetic energy :math:`T = \tfrac12 \dot q^\top M(q) \dot q` [J].

    Parameters
    ----------
    answer : float or None
        The reader's :math:`T` [J].
    q, dq : array_like, shape (7,)
        The configuration [rad] and joint velocities [rad/s] the exercise names.
    """
    with _model() as model:
        expected = 0.5 * dq @ model.mass_matrix(q) @ dq
    return compare(answer, expected, "kinetic energy", rtol=1e-6, atol=1e-9)


@exercise("compute")
def heaviest_gravity_joint(answer) -> CheckResult:
    """Exercise: which joint (1 to 7) carries the largest gravity torque at the ready pose.

    Parameters
    ----------
    answer : int or None
        A joint number, counted from 1 as the book does.
    """
    with _model() as model:
        G = model.gravity(robot.Q_READY)
    expected = int(np.argmax(np.abs(G))) + 1
    if answer is None:
        return CheckResult.no_answer("replace None with a joint number")
    if answer == expected:
        return CheckResult(True, f"joint {expected} holds {abs(G[expected - 1]):.1f} N m")
    if answer == expected - 1:
        return CheckResult(False, "joints are numbered from 1 here; your answer looks 0-based")
    if not isinstance(answer, int | np.integer) or not 1 <= answer <= 7:
        return CheckResult(False, f"answer with a joint number from 1 to 7, got {answer!r}")
    return CheckResult(False, f"joint {answer} holds {abs(G[answer - 1]):.1f} N m; "
                              "look for the joint with the largest |G_i|")


@exercise("compute")
def payload_gravity(answer, q, mass: float) -> CheckResult:
    r"""Exercise: the extra gravity torque of a point mass at the grasp point,
    :math:`\Delta G = -m J_p(q)^\top g` [N m], shape (7,).

    Parameters
    ----------
    answer : array_like, shape (7,), or None
        The reader's :math:`\Delta G` [N m].
    q : array_like, shape (7,)
        The configuration [rad].
    mass : float
        The point mass :math:`m` [kg].
    """
    q = np.asarray(q, dtype=float)
    with _model() as bare, _model(mass) as loaded:
        expected = loaded.gravity(q) - bare.gravity(q)
    return compare(answer, expected, "payload gravity torque", rtol=1e-6, atol=1e-8)


_HIDDEN_DAMPING = {
    "a": "No: τ = G(q) depends on q only. It cancels gravity, not a torque that opposes "
         "the velocity, and the model has no damping term to cancel it with.",
    "b": "Yes: Bullet's damping is a torque against the motion, so it takes energy out "
         "at every step and T falls steadily (by about a fifth in two seconds). Nothing "
         "in τ = G(q) puts it back, so the energy check would blame the model for a "
         "term that only the world has.",
    "c": "No: damping only removes energy. The integrator's drift is what the page "
         "measured with the damping off, and it is tiny.",
    "d": "No: check 2 uses only the model's M and C, which know nothing of the "
         "simulator's damping; it would pass as before. The energy check is the one that "
         "compares the model with the world.",
}


@exercise("why")
def hidden_damping(answer) -> CheckResult:
    r"""Exercise: what the coasting test would show had ``PandaSim`` kept Bullet's
    default damping, and why.

    Under :math:`\tau = G(q)` the kinetic energy stayed constant. With Bullet's
    default link damping left on: (a) it would still stay constant, since
    :math:`\tau = G(q)` cancels the damping too; (b) it would fall steadily, since
    damping removes energy that :math:`\tau = G(q)` does not put back; (c) it would
    grow, since the integrator adds energy; (d) the energy would stay constant but
    the skew-symmetry check would fail. The right one is (b).

    Parameters
    ----------
    answer : str or None
        One of ``"a"``, ``"b"``, ``"c"``, ``"d"``.
    """
    return choice(answer, "b", _HIDDEN_DAMPING, "what default damping would do")


# -------------------------------------------------------- Euler-Lagrange with sympy

def _numbers(params: Mapping[str, float], arm: symbolic.SymbolicArm) -> dict[str, float]:
    """The entries of ``params`` that ``arm`` has, by name."""
    names = {str(s) for s in arm.parameters}
    missing = sorted(names - set(params))
    if missing:
        raise ValueError(f"params must give {sorted(names)}; missing {missing}")
    return {k: float(v) for k, v in params.items() if k in names}


def _close(answer, expected: float | np.ndarray) -> bool:
    try:
        arr = np.asarray(answer, dtype=float)
    except (TypeError, ValueError):
        return False
    return arr.shape == np.shape(expected) and bool(np.allclose(arr, expected, rtol=1e-6))


@exercise("compute")
def pendulum_inertia(answer, params: Mapping[str, float]) -> CheckResult:
    r"""Exercise: the :math:`1 \times 1` mass matrix of a physical pendulum [kg m^2].

    One link of ``symbolic.planar_arm(1)`` turning about its joint:
    :math:`M = I_1 + m_1 r_1^2`, the inertia about the joint (parallel-axis theorem).

    Parameters
    ----------
    answer : float or None
        The reader's :math:`M_{11}` [kg m^2].
    params : mapping
        ``m1``, ``l1``, ``r1``, ``I1``, ``g`` in SI units, as the exercise states them.
    """
    arm = symbolic.planar_arm(1)
    p = _numbers(params, arm)
    expected = float(symbolic.lambdify_dynamics(arm, p).M([0.0])[0, 0])
    slips = [(p["I1"], "that is the inertia about the centre of mass; the link turns "
                       "about the joint, so add m1 r1^2 (parallel-axis theorem)"),
             (p["m1"] * p["r1"] ** 2, "that is the point-mass part alone; the link "
                                      "also spins about its own centre of mass: add I1"),
             (p["I1"] + p["m1"] * p["l1"] ** 2, "the centre of mass is at r1 from the "
                                                "joint, not at the link's length l1")]
    if answer is not None:
        for value, hint in slips:
            if _close(answer, value):
                return CheckResult(False, f"pendulum M [kg m^2]: {hint}")
    return compare(answer, expected, "pendulum M [kg m^2]")


@exercise("compute")
def two_link_gravity(answer, params: Mapping[str, float], q) -> CheckResult:
    r"""Exercise: the gravity torques :math:`G(q)` [N m] of the two-link arm, shape (2,).

    .. math:: G = g \begin{pmatrix} (m_1 r_1 + m_2 l_1)\cos q_1 + m_2 r_2 \cos(q_1 + q_2) \\
              m_2 r_2 \cos(q_1 + q_2) \end{pmatrix}

    Parameters
    ----------
    answer : array_like, shape (2,), or None
        The reader's :math:`G(q)` [N m].
    params : mapping
        The arm's parameters by name (e.g. ``two_link.TWO_LINK_PARAMS``), SI units.
    q : array_like, shape (2,)
        The joint angles [rad].
    """
    arm = symbolic.planar_arm(2)
    p = _numbers(params, arm)
    q = np.asarray(q, dtype=float)
    expected = symbolic.lambdify_dynamics(arm, p).G(q)
    c1, c12 = np.cos(q[0]), np.cos(q.sum())
    no_elbow = p["g"] * np.array([p["m1"] * p["r1"] * c1 + p["m2"] * p["r2"] * c12,
                                  p["m2"] * p["r2"] * c12])
    sines = p["g"] * np.array([(p["m1"] * p["r1"] + p["m2"] * p["l1"]) * np.sin(q[0])
                               + p["m2"] * p["r2"] * np.sin(q.sum()),
                               p["m2"] * p["r2"] * np.sin(q.sum())])
    if answer is not None and _close(answer, no_elbow):
        return CheckResult(False, "gravity torque G(q): joint 1 also carries link 2's mass "
                                  "at the elbow, the term m2 l1 cos q1")
    if answer is not None and _close(answer, sines):
        return CheckResult(False, "gravity torque G(q): with y up, the lever arm of a weight "
                                  "is its horizontal distance, cos of the angle, not sin")
    return compare(answer, expected, "gravity torque G(q) [N m]")


@exercise("compute")
def base_parameter_count(answer, n: int) -> CheckResult:
    """Exercise: how many base parameters :func:`pandalab.symbolic.regressor` finds for
    a planar arm of ``n`` links.

    One inertia about its joint and one first moment of mass per link, and one coupling
    per pair of links (neighbours or not): :math:`n + n(n-1)/2 + n`.

    Parameters
    ----------
    answer : int or None
        The predicted count.
    n : int
        The number of links, from 1 to 6.
    """
    arm = symbolic.planar_arm(n)
    expected = len(symbolic.regressor(arm)[1])
    name = f"base-parameter count for n = {n}"
    if answer is None:
        return CheckResult.no_answer(f"replace None with your {name}")
    if isinstance(answer, bool) or not isinstance(answer, int | np.integer):
        return CheckResult(False, f"{name}: answer with an int, got {answer!r}")
    if answer == expected:
        return CheckResult(True, f"{name}: {expected}, as symbolic.regressor finds")
    if answer == 3 * n - 1:
        return CheckResult(False, f"{name}: you coupled only neighbouring links; for n = 3, "
                                  "a holds l1 m3 r3, a coupling of links 1 and 3")
    if answer == 4 * n:
        return CheckResult(False, f"{name}: that counts m, l, r and I of every link; the "
                                  "base parameters are the products that appear, merged")
    more = "too many" if answer > expected else "too few"
    return CheckResult(False, f"{name}: {answer} is {more}; count inertias, first moments "
                              "and couplings in a for n = 3, then see how each kind grows")


_CHRISTOFFEL = {
    "a": "No: C′ gives the same C′q̇ as the Christoffel C, as the page checked, so the "
         "torques along every motion are the same.",
    "b": "No: q̇ᵀ(Ṁ − 2C)q̇ = 0 holds for every factorisation. It depends on C only "
         "through Cq̇, which they all share, and it is zero because the energy balance "
         "Ṫ = q̇ᵀ(τ − G) holds whatever C is called.",
    "c": "Yes: the proof's quadratic form is in s = (d/dt)q̃ + Λq̃, not in q̇. Cs differs "
         "between factorisations (only Cq̇ is fixed), and sᵀ(Ṁ − 2C)s vanishes for "
         "every s only if the matrix Ṁ − 2C is skew-symmetric.",
    "d": "No: neither C is symmetric. The Christoffel C of the two-link arm has −hq̇₂ "
         "and −h(q̇₁ + q̇₂) in its first row, hq̇₁ and 0 in its second.",
}


@exercise("why")
def christoffel_skew_symmetry(answer) -> CheckResult:
    r"""Exercise: why the control law needs the Christoffel :math:`C`, not any matrix
    with the right :math:`C\dot q`.

    The page's :math:`C'` gives the same :math:`C'\dot q`, yet the Lyapunov proofs
    cannot use it: (a) :math:`C'\dot q` gives other torques; (b)
    :math:`\dot q^\top(\dot M - 2C')\dot q \ne 0`; (c) the proofs need
    :math:`s^\top(\dot M - 2C)s = 0` for a vector :math:`s \ne \dot q`, which holds for
    every :math:`s` only if :math:`\dot M - 2C` is skew-symmetric; (d) :math:`C'` is
    not symmetric and the Christoffel :math:`C` is. The right one is (c).

    Parameters
    ----------
    answer : str or None
        One of ``"a"``, ``"b"``, ``"c"``, ``"d"``.
    """
    return choice(answer, "c", _CHRISTOFFEL, "why the Christoffel C")
