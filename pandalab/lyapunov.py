r"""Lyapunov analyses of the control laws, proved in sympy.

Each analysis closes the loop of a control law around a symbolic arm
(:func:`pandalab.symbolic.planar_arm`) and differentiates a Lyapunov candidate
along it (:func:`pd_gravity_lyapunov`, :func:`adaptive_pd_gravity_lyapunov`,
:func:`slotine_li_lyapunov`, and the proposal's own candidate and law,
:func:`proposal_candidate` and :func:`proposal_lyapunov`), so that each
:math:`\dot V` identity is proved by :func:`pandalab.symbolic.is_zero`;
:func:`closed_loop_ode` turns an analysis into numbers for an ODE solver.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import NamedTuple

import numpy as np
import sympy as sp

from pandalab import symbolic
from pandalab._checks import as_count, as_positive, as_spd_matrix, as_vector
from pandalab.symbolic import (
    NumericDynamics,
    SymbolicArm,
    _check_n,
    _substitutions,
    is_zero,
    lambdify_dynamics,
    planar_arm,
    reference_symbols,
    regressor,
    simplify_trig,
)

# == Lyapunov analysis of the control laws ====================================================
#
# Each analysis closes the loop of one control law around a SymbolicArm and returns dV/dt
# along the closed loop's solutions, so that a test proves "dV/dt = claim" with is_zero.
# No property of C is assumed on the way. What makes the velocity terms vanish depends
# on the quadratic form: in dq (PD laws) it is the energy balance dq^T (dM/dt - 2C) dq = 0,
# true of any C with the arm's C dq; in s or in the error rate (tracking laws) it is the
# skew symmetry of dM/dt - 2C, which the Christoffel C has and not every C does (tests).
#
# Sign conventions (Slotine and Li's, and the ones the proposal's Eq. 9 and 11 imply):
# q~ = q - q_d, a~ = a-hat - a.


@dataclass(frozen=True)
class LyapunovAnalysis:
    r"""A control law, its closed loop, and a Lyapunov candidate's derivative along it.

    The closed loop is :math:`M(q)\,\ddot q = f` with ``f = M_ddq`` (that is,
    :math:`\tau - C\dot q - G`), and the rate :math:`\dot x` is ``rates[x]`` for every
    other symbol that changes in time (:math:`q`, :math:`q_d`, :math:`\dot q_d`,
    :math:`\hat a`). ``V_dot`` is :math:`\dot V = \sum_x \partial V/\partial x\,\dot x`
    along it, expanded; ``claim`` is what the proof arrives at.
    Built by :func:`pd_gravity_lyapunov`, :func:`adaptive_pd_gravity_lyapunov`,
    :func:`slotine_li_lyapunov` and :func:`proposal_lyapunov`.
    """

    #: Name of the control law.
    name: str
    #: The arm the loop is closed around.
    arm: SymbolicArm
    #: The control law's torque, shape (n, 1) [N m].
    tau: sp.ImmutableMatrix
    #: The closed loop's :math:`M(q)\ddot q = \tau - C\dot q - G`, shape (n, 1).
    M_ddq: sp.ImmutableMatrix
    #: The time derivatives of :math:`q`, :math:`q_d`, :math:`\dot q_d` and :math:`\hat a`
    #: (that of :math:`\dot q` follows from ``M_ddq``).
    rates: Mapping[sp.Symbol, sp.Expr]
    #: The Lyapunov candidate [J].
    V: sp.Expr
    #: :math:`\dot V` along the closed loop [W].
    V_dot: sp.Expr
    #: What the proof says :math:`\dot V` equals.
    claim: sp.Expr
    #: ``q_d``, ``dq_d``, ``ddq_d``, ``q_tilde``, ``a``, ``a_hat``, ``Y``, ... by name.
    symbols: Mapping[str, sp.ImmutableMatrix]
    #: The law's gains by name, ``K_P``, ``K_D``, ``Lambda``, ``Gamma`` (those it has).
    gains: Mapping[str, sp.ImmutableMatrix]
    #: True if :math:`q_d` is a constant set point.
    regulation: bool
    #: What the result needs, in words.
    assumptions: tuple[str, ...]

    def holds(self) -> bool:
        r"""Whether :math:`\dot V` equals ``claim`` identically (by
        :func:`~pandalab.symbolic.is_zero`)."""
        return is_zero(self.V_dot - self.claim)

    def residual(self) -> sp.Expr:
        r""":math:`\dot V - \text{claim}`, simplified: zero when :meth:`holds`."""
        e = sp.expand(self.V_dot - self.claim)
        return sp.S.Zero if is_zero(e) else sp.factor_terms(simplify_trig(e))


def gain_matrix(name: str, n: int, *, diagonal: bool = False) -> sp.ImmutableMatrix:
    r"""A symbolic gain matrix: symmetric, positive symbols on the diagonal.

    Entry :math:`(i, j)` is the symbol ``{name}{i}{j}`` (1-based), the same symbol
    for :math:`(j, i)`; off-diagonal symbols are real. With ``diagonal=True`` the
    entries are ``{name}{i}`` on the diagonal and zero elsewhere. Positive diagonal
    entries do not make the matrix positive definite: the analyses need that as an
    assumption, not as a property of the symbols.

    Examples
    --------
    >>> gain_matrix("K_D", 2)
    Matrix([
    [K_D11, K_D12],
    [K_D12, K_D22]])
    >>> gain_matrix("Gamma", 2, diagonal=True)
    Matrix([
    [Gamma1,      0],
    [     0, Gamma2]])
    """
    n = as_count(n, "n", 1)
    if diagonal:
        return sp.ImmutableMatrix(sp.diag(*sp.symbols(f"{name}1:{n + 1}", positive=True)))

    def entry(i: int, j: int) -> sp.Symbol:
        i, j = min(i, j), max(i, j)
        kind = {"positive": True} if i == j else {"real": True}
        return sp.Symbol(f"{name}{i + 1}{j + 1}", **kind)

    return sp.ImmutableMatrix(n, n, entry)


def desired_symbols(n: int) -> tuple[sp.ImmutableMatrix, sp.ImmutableMatrix, sp.ImmutableMatrix]:
    r"""Symbols of the desired motion :math:`q_d, \dot q_d, \ddot q_d`, (n, 1) each.

    >>> desired_symbols(2)[1].T
    Matrix([[qdot_d1, qdot_d2]])
    """
    n = _check_n(n)
    return tuple(sp.ImmutableMatrix(sp.symbols(f"{stem}1:{n + 1}", real=True))
                 for stem in ("q_d", "qdot_d", "qddot_d"))


def gravity_regressor(arm: SymbolicArm) -> tuple[sp.ImmutableMatrix, sp.ImmutableMatrix]:
    r"""Gravity written as a regressor times base parameters, :math:`G(q) = Y_g(q)\, a_g`.

    :func:`~pandalab.symbolic.regressor` at :math:`\dot q_r = \ddot q_r = 0`: only the first
    moments of mass remain.

    >>> regressor_g, a_g = gravity_regressor(planar_arm(2))
    >>> a_g.T
    Matrix([[l1*m2 + m1*r1, m2*r2]])
    """
    zero = sp.ImmutableMatrix.zeros(arm.n, 1)
    return _cached_regressor(_as_arm(arm), zero, zero)


@functools.lru_cache(maxsize=32)
def _cached_regressor(arm: SymbolicArm, dq_r, ddq_r):
    return regressor(arm, dq_r, ddq_r)


def _as_arm(arm: SymbolicArm | int) -> SymbolicArm:
    if isinstance(arm, SymbolicArm):
        return arm
    try:
        return planar_arm(arm)
    except ValueError:
        raise ValueError(f"arm must be a SymbolicArm or a link count, an integer in "
                         f"[{symbolic.N_MIN}, {symbolic.N_MAX}]; got {arm!r}") from None


def _quadratic(x: sp.MatrixBase, A: sp.MatrixBase, y: sp.MatrixBase | None = None) -> sp.Expr:
    """x^T A y (y = x by default), not expanded: differentiating the factored form is
    several times faster than differentiating its expansion."""
    return (sp.Matrix(x).T * sp.Matrix(A) * sp.Matrix(x if y is None else y))[0, 0]


def _along_closed_loop(V: sp.Expr, e: sp.MatrixBase, M_ddq: sp.MatrixBase,
                       rates: Mapping[sp.Symbol, sp.Expr]) -> sp.Expr:
    r"""dV/dt along :math:`M\ddot q = f`, for a V whose velocity dependence is 1/2 e^T M e.

    Then :math:`\partial V / \partial \dot q = M e` (as :math:`\partial e/\partial \dot q = I`)
    and the acceleration enters only as :math:`e^\top M \ddot q = e^\top f`: no
    :math:`M^{-1}` is needed. Everything else is the chain rule through ``rates``.
    """
    dV = sum((sp.diff(V, x) * rate for x, rate in rates.items()), sp.S.Zero)
    dV += (sp.Matrix(e).T * sp.Matrix(M_ddq))[0, 0]
    return sp.expand(dV)


def _analysis(arm, name, tau, V, e, rates, claim, symbols, gains, regulation, assumptions,
              disturbance=None):
    # Kept as built (not expanded): lambdify with cse evaluates the factored form fast.
    applied = sp.Matrix(tau) if disturbance is None else sp.Matrix(tau) + disturbance
    M_ddq = sp.ImmutableMatrix(applied - arm.C * arm.dq - arm.G)
    rates = {**{q_i: dq_i for q_i, dq_i in zip(arm.q, arm.dq, strict=True)}, **rates}
    V_dot = _along_closed_loop(V, e, M_ddq, rates)
    return LyapunovAnalysis(
        name=name, arm=arm, tau=sp.ImmutableMatrix(tau), M_ddq=M_ddq,
        rates=MappingProxyType(rates), V=V, V_dot=V_dot, claim=sp.expand(claim),
        symbols=MappingProxyType({k: sp.ImmutableMatrix(v) for k, v in symbols.items()}),
        gains=MappingProxyType(dict(gains)), regulation=regulation,
        assumptions=tuple(assumptions))


def _estimate(a: sp.MatrixBase, update: bool, rate: sp.MatrixBase):
    """a-hat symbols, a~ = a-hat - a, and the rates of a-hat (free symbols if not update)."""
    p = len(a)
    a_hat = sp.ImmutableMatrix(sp.symbols(f"ahat1:{p + 1}", real=True))
    a_hat_dot = (sp.Matrix(rate) if update
                 else sp.Matrix(sp.symbols(f"ahatdot1:{p + 1}", real=True)))
    rates = {a_hat[k]: a_hat_dot[k] for k in range(p)}
    return a_hat, sp.ImmutableMatrix(a_hat - a), rates


_SKEW = ("C is the Christoffel matrix, so dM/dt - 2C is skew-symmetric: "
         "s^T (dM/dt/2 - C) s = 0 is what cancels the velocity terms")
_ENERGY = ("C dq is the arm's Coriolis and centrifugal torque: the energy balance "
           "dq^T (dM/dt/2 - C) dq = 0, true of any such C (skew symmetry not needed), "
           "cancels the velocity terms")
_SPD = "gains symmetric positive definite; M(q) symmetric positive definite and bounded"


def pd_gravity_lyapunov(arm: SymbolicArm | int = 2) -> LyapunovAnalysis:
    r"""PD with gravity compensation to a set point, and its energy-like Lyapunov function.

    .. math:: \tau = G(q) - K_P \tilde q - K_D \dot q,

    .. math:: V = \tfrac12 \dot q^\top M(q) \dot q + \tfrac12 \tilde q^\top K_P \tilde q,
              \qquad \dot V = -\dot q^\top K_D \dot q

    with :math:`\tilde q = q - q_d` and :math:`q_d` constant.

    Assumptions: :math:`G` known exactly; :math:`q_d` constant; :math:`K_P, K_D`
    symmetric positive definite; :math:`C\dot q` the arm's velocity torque. The
    velocity terms cancel by the energy balance :math:`\dot q^\top(\dot M - 2C)\dot q
    = 0`, which holds for every factorisation :math:`C`, not only for the one that
    makes :math:`\dot M - 2C` skew-symmetric. Then
    :math:`V > 0` away from the set point and :math:`\dot V \le 0`: stable. On
    :math:`\dot V = 0` the velocity is zero, so :math:`M\ddot q = -K_P\tilde q`
    and only :math:`\tilde q = 0` is invariant: LaSalle's invariance principle
    (the loop is autonomous) gives :math:`q \to q_d` from every start.

    Parameters
    ----------
    arm : SymbolicArm or int
        The arm, or a link count for :func:`~pandalab.symbolic.planar_arm`.

    Returns
    -------
    LyapunovAnalysis
        ``holds()`` is True.

    Examples
    --------
    >>> pd_gravity_lyapunov(2).holds()
    True
    """
    return _pd_gravity(_as_arm(arm))


@functools.lru_cache(maxsize=8)
def _pd_gravity(arm: SymbolicArm) -> LyapunovAnalysis:
    n = arm.n
    q_d, _, _ = desired_symbols(n)
    K_P, K_D = gain_matrix("K_P", n), gain_matrix("K_D", n)
    q_t = arm.q - q_d
    tau = arm.G - K_P * q_t - K_D * arm.dq
    V = _quadratic(arm.dq, arm.M) / 2 + _quadratic(q_t, K_P) / 2
    rates = {x: sp.S.Zero for x in q_d}                          # a set point
    return _analysis(arm, "PD + gravity compensation", tau, V, arm.dq, rates,
                     -_quadratic(arm.dq, K_D), dict(q_d=q_d, q_tilde=q_t),
                     dict(K_P=K_P, K_D=K_D), True,
                     ("G(q) known exactly (gravity compensation)", "q_d constant", _SPD,
                      _ENERGY, "q -> q_d by LaSalle's invariance principle (autonomous loop)"))


def adaptive_pd_gravity_lyapunov(arm: SymbolicArm | int = 2) -> LyapunovAnalysis:
    r"""PD with adaptive gravity compensation to a set point.

    .. math:: \tau = Y_g(q)\,\hat a - K_P \tilde q - K_D \dot q, \qquad
              \dot{\hat a} = -\Gamma\, Y_g(q)^\top \dot q,

    .. math:: V = \tfrac12 \dot q^\top M \dot q + \tfrac12 \tilde q^\top K_P \tilde q
              + \tfrac12 \tilde a^\top \Gamma^{-1} \tilde a, \qquad
              \dot V = -\dot q^\top K_D \dot q

    with :math:`G(q) = Y_g(q)\,a` (:func:`gravity_regressor`),
    :math:`\tilde a = \hat a - a`, :math:`\Gamma` diagonal.

    Assumptions: gravity linear in the parameters; :math:`a` constant; :math:`q_d`
    constant; gains and :math:`\Gamma` symmetric positive definite; :math:`C\dot q` the
    arm's velocity torque (the energy balance, as in :func:`pd_gravity_lyapunov`,
    for any factorisation). The result gives stability (bounded :math:`\tilde q, \dot q,
    \tilde a`) and, by Barbalat's lemma, :math:`\dot q \to 0`; it does **not** give
    :math:`\tilde q \to 0`: every state with :math:`\dot q = 0` and
    :math:`K_P \tilde q = Y_g(q)\,\tilde a` is an equilibrium.

    >>> adaptive_pd_gravity_lyapunov(2).holds()
    True
    """
    return _adaptive_pd_gravity(_as_arm(arm))


@functools.lru_cache(maxsize=8)
def _adaptive_pd_gravity(arm: SymbolicArm) -> LyapunovAnalysis:
    n = arm.n
    q_d, _, _ = desired_symbols(n)
    Y_g, a = gravity_regressor(arm)
    K_P, K_D = gain_matrix("K_P", n), gain_matrix("K_D", n)
    Gamma = gain_matrix("Gamma", len(a), diagonal=True)
    q_t = arm.q - q_d
    a_hat, a_t, rates = _estimate(a, True, -Gamma * Y_g.T * arm.dq)
    tau = Y_g * a_hat - K_P * q_t - K_D * arm.dq
    V = (_quadratic(arm.dq, arm.M) + _quadratic(q_t, K_P) + _quadratic(a_t, Gamma.inv())) / 2
    rates |= {x: sp.S.Zero for x in q_d}
    return _analysis(arm, "adaptive PD + gravity compensation", tau, V, arm.dq, rates,
                     -_quadratic(arm.dq, K_D),
                     dict(q_d=q_d, q_tilde=q_t, a=a, a_hat=a_hat, a_tilde=a_t, Y=Y_g),
                     dict(K_P=K_P, K_D=K_D, Gamma=Gamma), True,
                     ("gravity linear in the parameters, G(q) = Y_g(q) a", "a constant",
                      "q_d constant", _SPD + "; Gamma symmetric positive definite", _ENERGY,
                      "stability only: dq -> 0 by Barbalat's lemma, but q~ need not go to 0 "
                      "(equilibria wherever dq = 0 and K_P q~ = Y_g(q) a~)"))


def slotine_li_lyapunov(arm: SymbolicArm | int = 2, *, update: bool = True,
                        disturbance: bool = False) -> LyapunovAnalysis:
    r"""Slotine and Li's adaptive tracking controller and its Lyapunov function.

    .. math:: s = \dot{\tilde q} + \Lambda \tilde q, \quad
              \dot q_r = \dot q_d - \Lambda \tilde q,

    .. math:: \tau = Y(q, \dot q, \dot q_r, \ddot q_r)\,\hat a - K_D s, \quad
              \dot{\hat a} = -\Gamma\, Y^\top s,

    .. math:: V = \tfrac12 s^\top M(q)\, s + \tfrac12 \tilde a^\top \Gamma^{-1} \tilde a,
              \qquad \dot V = -s^\top K_D s

    with :math:`\tilde q = q - q_d`, :math:`\tilde a = \hat a - a`,
    :math:`Y a = M\ddot q_r + C\dot q_r + G` (:func:`~pandalab.symbolic.regressor`), :math:`K_D`
    symmetric, :math:`\Lambda` and :math:`\Gamma` diagonal. The identity holds for
    any :math:`\Lambda`; its positive definiteness is needed only to get from
    :math:`s \to 0` to :math:`\tilde q \to 0`.

    Assumptions: the dynamics linear in the parameters; :math:`a` constant;
    :math:`\dot M - 2C` skew-symmetric; :math:`K_D, \Lambda, \Gamma` symmetric
    positive definite; :math:`q_d, \dot q_d, \ddot q_d` bounded. Then :math:`s` and
    :math:`\tilde a` stay bounded, :math:`\dot V` is uniformly continuous, and
    Barbalat's lemma gives :math:`s \to 0`; as :math:`\dot{\tilde q} = -\Lambda\tilde q + s`
    is a stable filter, :math:`\tilde q \to 0` and :math:`\dot{\tilde q} \to 0`.
    :math:`K_D` is not in :math:`V`, so it is never differentiated: the identity holds
    pointwise for a :math:`K_D(q)` too (the Panda's :math:`\kappa\hat M(q)`), and with
    :math:`K_D(q) \succeq kI`, :math:`k > 0`, :math:`\int_0^\infty k\|s\|^2 dt \le V(0)`
    with :math:`\dot s` bounded gives :math:`s \to 0` the same way.
    :math:`\hat a \to a` needs more: persistent excitation of the regressor along the
    desired trajectory, :math:`Y_d(t) = Y(q_d, \dot q_d, \dot q_d, \ddot q_d)`.

    Parameters
    ----------
    arm : SymbolicArm or int
    update : bool
        False leaves :math:`\dot{\hat a}` as free symbols ``ahatdot1..p``, to show
        the terms an update law must cancel.
    disturbance : bool
        True adds a joint torque :math:`d` the law does not know (symbols
        ``d1..dn``, ``symbols["d"]``: friction, a model's error) to the loop,
        :math:`M\ddot q = \tau + d - C\dot q - G`; the claim is then
        :math:`\dot V = -s^\top K_D s + s^\top d`.

    Returns
    -------
    LyapunovAnalysis
        ``holds()`` is True with ``update=True``.

    Examples
    --------
    >>> slotine_li_lyapunov(2).holds()
    True
    """
    return _slotine_li(_as_arm(arm), bool(update), bool(disturbance))


@functools.lru_cache(maxsize=8)
def _slotine_li(arm: SymbolicArm, update: bool, disturbance: bool = False) -> LyapunovAnalysis:
    n = arm.n
    q_d, dq_d, ddq_d = desired_symbols(n)
    # Lambda diagonal: the identity holds for any Lambda (it only shapes dq_r), and a
    # symmetric one makes the expansion 2.5x slower.
    K_D, Lam = gain_matrix("K_D", n), gain_matrix("Lambda", n, diagonal=True)
    q_t, dq_t = arm.q - q_d, arm.dq - dq_d
    dq_r = dq_d - Lam * q_t                                       # reference velocity
    ddq_r = ddq_d - Lam * dq_t
    s = sp.ImmutableMatrix((dq_t + Lam * q_t).applyfunc(sp.expand))   # = dq - dq_r
    Y_sym, a = _cached_regressor(arm, *reference_symbols(n))
    dq_r_sym, ddq_r_sym = reference_symbols(n)
    Y = Y_sym.xreplace({**dict(zip(dq_r_sym, dq_r, strict=True)),
                        **dict(zip(ddq_r_sym, ddq_r, strict=True))})
    Gamma = gain_matrix("Gamma", len(a), diagonal=True)
    a_hat, a_t, rates = _estimate(a, update, -Gamma * Y.T * s)
    tau = Y * a_hat - K_D * s
    V = _quadratic(s, arm.M) / 2 + _quadratic(a_t, Gamma.inv()) / 2
    rates |= {**dict(zip(q_d, dq_d, strict=True)), **dict(zip(dq_d, ddq_d, strict=True))}
    d = sp.ImmutableMatrix(sp.symbols(f"d1:{n + 1}", real=True)) if disturbance else None
    claim = -_quadratic(s, K_D) + (0 if d is None else (s.T * d)[0, 0])
    return _analysis(arm, "Slotine-Li adaptive" + " with a disturbance" * disturbance, tau, V,
                     s, rates, claim,
                     dict(q_d=q_d, dq_d=dq_d, ddq_d=ddq_d, q_tilde=q_t, s=s, dq_r=dq_r,
                          ddq_r=ddq_r, a=a, a_hat=a_hat, a_tilde=a_t, Y=Y,
                          **({} if d is None else {"d": d})),
                     dict(K_D=K_D, Lambda=Lam, Gamma=Gamma), False,
                     ("dynamics linear in the parameters, Y a = M ddq_r + C dq_r + G",
                      "a constant", _SKEW, _SPD + "; Lambda, Gamma symmetric positive definite",
                      "q_d, dq_d, ddq_d bounded: Barbalat's lemma then gives s -> 0, "
                      "hence q~ -> 0 and dq~ -> 0 (K_D may depend on q, if bounded below)",
                      "a-hat -> a only if the regressor along the desired trajectory, "
                      "Y(q_d, dq_d, dq_d, ddq_d), is persistently exciting"),
                     disturbance=d)


def projection_lemma() -> dict[str, sp.Expr]:
    r"""What clamping an estimate on :math:`[0, m_{\max}]` does to its squared error,
    for a true mass :math:`m` inside the interval.

    An update that takes the estimate to :math:`x`, a distance :math:`u > 0` past
    a bound, is clamped to that bound; let :math:`w \ge 0` be the true mass's
    distance inside it. The squared error changes by

    .. math:: (b - m)^2 - (x - m)^2 = w^2 - (u + w)^2 = -u\,(u + 2w) \le 0

    at either bound :math:`b`: the clamp never moves the estimate away from
    :math:`m`, so the parameter term :math:`\tilde m^2 / 2\gamma` of a Lyapunov
    function can only drop at a clamp, and :math:`\dot V \le -s^\top K_D s`
    survives the projection (:class:`pandalab.control.AdaptiveController`'s).

    Returns
    -------
    dict
        ``"upper"`` and ``"lower"``: the change of the squared error at each bound,
        expanded, in the symbols ``u`` (positive) and ``w`` (non-negative);
        sympy proves each ``is_nonpositive``.

    Examples
    --------
    >>> lemma = projection_lemma()
    >>> lemma["upper"], lemma["upper"].is_nonpositive
    (-u**2 - 2*u*w, True)
    """
    u = sp.Symbol("u", positive=True)
    w = sp.Symbol("w", nonnegative=True)
    m_max = sp.Symbol("m_max", positive=True)
    upper_true, lower_true = m_max - w, w        # the true mass, w inside each bound
    return {"upper": sp.expand((m_max - upper_true) ** 2 - (m_max + u - upper_true) ** 2),
            "lower": sp.expand((0 - lower_true) ** 2 - (-u - lower_true) ** 2)}


def proposal_candidate(arm: SymbolicArm | int = 2) -> tuple[sp.Expr, dict[str, sp.ImmutableMatrix]]:
    r"""The proposal's Lyapunov candidate (its Eq. 8) exactly as written.

    .. math:: V = \tfrac12 \left(\dot{\tilde q}^\top M(q)\, \ddot{\tilde q}
              + \tilde a^\top \Gamma \tilde a + \tilde q^\top K_p \tilde q\right)

    The first term pairs the velocity error with the *acceleration* error: it is a
    power [W], not an energy [J] like the others, it depends on
    :math:`\ddot{\tilde q}`, which is not part of the state, and it has no sign
    (:math:`\ddot{\tilde q} = -\dot{\tilde q}` makes it negative). The symbols
    ``ddq_tilde`` stand for :math:`\ddot{\tilde q}`.

    Returns
    -------
    V : sympy expression
    symbols : dict
        ``q_tilde``, ``dq_tilde``, ``ddq_tilde``, ``a_tilde`` (symbol columns) and the
        gains ``K_P`` (n x n, symmetric) and ``Gamma`` (diagonal).

    Examples
    --------
    >>> V, sym = proposal_candidate(1)
    >>> at = {sym["q_tilde"][0]: 0, sym["a_tilde"][0]: 0, sym["a_tilde"][1]: 0,
    ...       sym["ddq_tilde"][0]: -sym["dq_tilde"][0]}
    >>> sp.factor(V.subs(at))
    -qdottilde1**2*(I1 + m1*r1**2)/2
    """
    arm = _as_arm(arm)
    n, p = arm.n, len(_cached_regressor(arm, *reference_symbols(arm.n))[1])
    sym = {stem: sp.ImmutableMatrix(sp.symbols(f"{name}1:{n + 1}", real=True))
           for stem, name in (("q_tilde", "qtilde"), ("dq_tilde", "qdottilde"),
                              ("ddq_tilde", "qddottilde"))}
    sym["a_tilde"] = sp.ImmutableMatrix(sp.symbols(f"atilde1:{p + 1}", real=True))
    sym["K_P"], sym["Gamma"] = gain_matrix("K_P", n), gain_matrix("Gamma", p, diagonal=True)
    V = (_quadratic(sym["dq_tilde"], arm.M, sym["ddq_tilde"])
         + _quadratic(sym["a_tilde"], sym["Gamma"]) + _quadratic(sym["q_tilde"], sym["K_P"])) / 2
    return sp.expand(V), sym


def proposal_lyapunov(arm: SymbolicArm | int = 2, *, position_term: bool = False,
                      update: bool = True) -> LyapunovAnalysis:
    r"""The proposal's control law (its Eq. 10) with its candidate repaired.

    Candidate (Eq. 8 with :math:`\dot{\tilde q}^\top M \dot{\tilde q}` where it has
    :math:`\dot{\tilde q}^\top M \ddot{\tilde q}`, and :math:`\Gamma` where the
    proposal puts it):

    .. math:: V = \tfrac12 \left(\dot{\tilde q}^\top M \dot{\tilde q}
              + \tilde a^\top \Gamma \tilde a + \tilde q^\top K_p \tilde q\right)

    Law (Eq. 10, with :math:`\hat M \ddot q_d + \hat C \dot q_d + \hat G =
    Y(q, \dot q, \dot q_d, \ddot q_d)\,\hat a`) and the update its Eq. 12 implies
    (:math:`\Gamma \dot{\hat a} + Y^\top \dot{\tilde q} = 0`):

    .. math:: \tau = Y \hat a - K_d \dot{\tilde q} \;[- K_p \tilde q], \qquad
              \dot{\hat a} = -\Gamma^{-1} Y^\top \dot{\tilde q}

    ``claim`` is :math:`-\dot{\tilde q}^\top K_d \dot{\tilde q}`. As written
    (``position_term=False``) it does not hold: :math:`\dot V` keeps
    :math:`\dot{\tilde q}^\top K_p \tilde q`, which has no sign. With the
    :math:`-K_p\tilde q` term (``position_term=True``) it holds, under the
    assumptions of :func:`slotine_li_lyapunov` (linearity in the parameters,
    constant :math:`a`, skew symmetry); but :math:`\dot V` is then only negative
    *semi*-definite in :math:`(\tilde q, \dot{\tilde q}, \tilde a)`: stability, and by
    Barbalat's lemma :math:`\dot{\tilde q} \to 0`, not :math:`\tilde q \to 0`.
    At a constant :math:`q_d` this law is :func:`adaptive_pd_gravity_lyapunov`'s.

    Parameters
    ----------
    arm : SymbolicArm or int
    position_term : bool
        Add the :math:`-K_p \tilde q` that Eq. 9 calls for and Eq. 10 leaves out.
    update : bool
        False leaves :math:`\dot{\hat a}` as free symbols ``ahatdot1..p``.

    Examples
    --------
    >>> proposal_lyapunov(2).holds(), proposal_lyapunov(2, position_term=True).holds()
    (False, True)
    """
    return _proposal(_as_arm(arm), bool(position_term), bool(update))


@functools.lru_cache(maxsize=16)
def _proposal(arm: SymbolicArm, position_term: bool, update: bool) -> LyapunovAnalysis:
    n = arm.n
    q_d, dq_d, ddq_d = desired_symbols(n)
    K_P, K_D = gain_matrix("K_P", n), gain_matrix("K_D", n)
    q_t, dq_t = arm.q - q_d, arm.dq - dq_d
    Y_sym, a = _cached_regressor(arm, *reference_symbols(n))
    dq_r_sym, ddq_r_sym = reference_symbols(n)
    Y = Y_sym.xreplace({**dict(zip(dq_r_sym, dq_d, strict=True)),
                        **dict(zip(ddq_r_sym, ddq_d, strict=True))})
    Gamma = gain_matrix("Gamma", len(a), diagonal=True)
    a_hat, a_t, rates = _estimate(a, update, -Gamma.inv() * Y.T * dq_t)
    tau = Y * a_hat - K_D * dq_t - (K_P * q_t if position_term else sp.zeros(n, 1))
    V = (_quadratic(dq_t, arm.M) + _quadratic(a_t, Gamma) + _quadratic(q_t, K_P)) / 2
    rates |= {**dict(zip(q_d, dq_d, strict=True)), **dict(zip(dq_d, ddq_d, strict=True))}
    name = "proposal, Eq. 10" + (" with -K_p q~" if position_term else " as written")
    return _analysis(arm, name, tau, V, dq_t, rates, -_quadratic(dq_t, K_D),
                     dict(q_d=q_d, dq_d=dq_d, ddq_d=ddq_d, q_tilde=q_t, dq_tilde=dq_t,
                          a=a, a_hat=a_hat, a_tilde=a_t, Y=Y),
                     dict(K_P=K_P, K_D=K_D, Gamma=Gamma), False,
                     ("dynamics linear in the parameters", "a constant", _SKEW, _SPD,
                      "without -K_p q~ in the law, dV/dt keeps dq~^T K_p q~, of either sign"
                      if not position_term else
                      "stability only: dV/dt is negative semi-definite in (q~, dq~, a~); "
                      "Barbalat's lemma gives dq~ -> 0, not q~ -> 0"))


# -- the analyses in numbers ------------------------------------------------------------------


class ClosedLoopRun(NamedTuple):
    """A simulated closed loop sampled at ``t``: time series with time on axis 0."""

    #: Sample times, shape (N,) [s].
    t: np.ndarray
    #: Joint angles, shape (N, n) [rad].
    q: np.ndarray
    #: Joint velocities, shape (N, n) [rad/s].
    dq: np.ndarray
    #: Parameter estimates, shape (N, p).
    a_hat: np.ndarray
    #: The Lyapunov candidate along the run, shape (N,) [J].
    V: np.ndarray


class ClosedLoopODE(NamedTuple):
    r"""Numpy closed loop of a :class:`LyapunovAnalysis`, for ``scipy.integrate.solve_ivp``.

    The state is :math:`x = (q, \dot q, \hat a)`, shape (2n + p,) (p = 0 without
    adaptation). Built by :func:`closed_loop_ode`.
    """

    #: Number of joints.
    n: int
    #: Number of adapted parameters (0 without adaptation).
    p: int
    #: The true base parameters, shape (p,).
    a: np.ndarray
    #: The reference, ``t -> (q_d, dq_d, ddq_d)``, each of shape (n,).
    reference: Callable
    #: The arm's numeric :math:`M`, :math:`C`, :math:`G`.
    dynamics: NumericDynamics
    #: Lambdified ``"f"`` (:math:`M\ddot q` and :math:`\dot{\hat a}`), ``"V"``,
    #: ``"V_dot"`` and ``"tau"`` of :math:`(q, \dot q, \hat a, q_d, \dot q_d, \ddot q_d)`.
    fns: Mapping[str, Callable]

    def split(self, x) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``q`` (n,), ``dq`` (n,), ``a_hat`` (p,) from a state (2n + p,)."""
        x = as_vector(x, "x", 2 * self.n + self.p)
        return x[:self.n], x[self.n:2 * self.n], x[2 * self.n:]

    def _args(self, t, x):
        q, dq, a_hat = self.split(x)
        return (q, dq, a_hat, *self.reference(t))

    def _eval(self, key, t, x) -> np.ndarray:
        return np.asarray(self.fns[key](*self._args(t, x)), dtype=float)

    def rhs(self, t: float, x) -> np.ndarray:
        r""":math:`\dot x = (\dot q,\; M^{-1} f,\; \dot{\hat a})`, shape (2n + p,)."""
        q, dq, _ = self.split(x)
        f = self._eval("f", t, x).reshape(self.n + self.p)        # (M ddq, a-hat rate)
        return np.concatenate([dq, np.linalg.solve(self.dynamics.M(q), f[:self.n]), f[self.n:]])

    def tau(self, t: float, x) -> np.ndarray:
        """The control law's torque, shape (n,) [N m]."""
        return self._eval("tau", t, x).reshape(self.n)

    def V(self, t: float, x) -> float:
        """The Lyapunov candidate [J]."""
        return float(self._eval("V", t, x))

    def V_dot(self, t: float, x) -> float:
        """Its derivative along the closed loop, from the symbolic :math:`\\dot V` [W]."""
        return float(self._eval("V_dot", t, x))

    def simulate(self, x0, duration: float, samples: int = 501, rtol: float = 1e-8,
                 atol: float = 1e-10) -> ClosedLoopRun:
        """Integrate from ``x0`` (2n + p,) for ``duration`` [s] with ``solve_ivp`` (RK45)
        and sample ``samples`` equally spaced instants, both ends included."""
        from scipy.integrate import solve_ivp  # deferred: only runs need it

        x0 = as_vector(x0, "x0", 2 * self.n + self.p)
        duration = as_positive(duration, "duration")
        t = np.linspace(0.0, duration, as_count(samples, "samples", 2))
        sol = solve_ivp(self.rhs, (0.0, duration), x0, t_eval=t, rtol=rtol, atol=atol)
        if sol.status != 0:
            raise RuntimeError(f"the integration failed: {sol.message}")
        X = sol.y.T
        V = np.array([self.V(ti, xi) for ti, xi in zip(t, X, strict=True)])
        n = self.n
        return ClosedLoopRun(t, X[:, :n], X[:, n:2 * n], X[:, 2 * n:], V)


def _gain_values(name: str, value, S: sp.MatrixBase) -> dict[sp.Symbol, float]:
    """Numbers for the symbols of gain S: a positive scalar (times I), a (k,) diagonal,
    or a (k, k) symmetric positive definite matrix (diagonal where S is)."""
    k = S.shape[0]
    if np.ndim(value) == 0:
        as_positive(value, name)
    arr = as_spd_matrix(value, name, k)
    off = [(i, j) for i in range(k) for j in range(k) if S[i, j] == 0 and arr[i, j] != 0]
    if off:
        raise ValueError(f"{name} must be diagonal here; {name}[{off[0][0]}, {off[0][1]}] = "
                         f"{arr[off[0]]:.3g}")
    return {S[i, j]: float(arr[i, j]) for i in range(k) for j in range(k)
            if isinstance(S[i, j], sp.Symbol)}


def _as_reference(reference, n: int, regulation: bool) -> Callable:
    if callable(reference):
        if regulation:
            raise ValueError("reference must be a constant set point q_d of shape "
                             f"({n},) for a regulation law, got a callable")

        def moving(t):
            return tuple(as_vector(v, name, n) for v, name in
                         zip(reference(t), ("q_d", "dq_d", "ddq_d"), strict=True))
        return moving
    q_d = as_vector(reference, "reference", n).copy()
    zero = np.zeros(n)
    return lambda t: (q_d, zero, zero)


def closed_loop_ode(analysis: LyapunovAnalysis, values: Mapping[str | sp.Symbol, float],
                    gains: Mapping[str, object], reference) -> ClosedLoopODE:
    r"""The closed loop of ``analysis`` with numbers, ready for an ODE solver.

    Parameters
    ----------
    analysis : LyapunovAnalysis
    values : mapping
        The arm's parameters by name, e.g. :data:`~pandalab.two_link.TWO_LINK_PARAMS` (SI units).
    gains : mapping
        One entry per name in ``analysis.gains`` (``K_P``, ``K_D``, ``Lambda``,
        ``Gamma``): a positive scalar (times the identity), a (k,) diagonal or a
        (k, k) symmetric positive definite matrix (diagonal for ``Gamma``).
    reference : array_like (n,) or callable
        A set point :math:`q_d` [rad], or ``t -> (q_d, dq_d, ddq_d)`` for a
        tracking law (not allowed for a regulation law, whose proof needs a
        constant :math:`q_d`).

    Returns
    -------
    ClosedLoopODE

    Raises
    ------
    ValueError
        On missing or unknown parameters or gains, gains that are not symmetric
        positive definite, or a reference of the wrong shape or kind.

    Examples
    --------
    >>> from pandalab.two_link import TWO_LINK_PARAMS
    >>> ode = closed_loop_ode(pd_gravity_lyapunov(2), TWO_LINK_PARAMS,
    ...                       dict(K_P=20.0, K_D=5.0), [0.5, 0.5])
    >>> x = np.array([0.0, 0.0, 1.0, -1.0])
    >>> ode.V_dot(0.0, x)     # -dq^T K_D dq
    -10.0
    """
    if not isinstance(analysis, LyapunovAnalysis):
        raise ValueError(f"analysis must be a LyapunovAnalysis, got {type(analysis).__name__}")
    arm = analysis.arm
    missing = sorted(set(analysis.gains) - set(gains))
    unknown = sorted(set(gains) - set(analysis.gains))
    if missing or unknown:
        raise ValueError(f"gains must give exactly {sorted(analysis.gains)}; missing "
                         f"{missing}, unknown {unknown}")
    subs = _substitutions(arm, values)
    for name, S in analysis.gains.items():
        subs |= _gain_values(name, gains[name], S)
    free = {str(s) for s in analysis.V_dot.free_symbols if s.name.startswith("ahatdot")}
    if free:
        raise ValueError("analysis has no update law (built with update=False); "
                         f"free symbols {sorted(free)}")
    sym = analysis.symbols
    n = arm.n
    a_hat = sym.get("a_hat", sp.ImmutableMatrix.zeros(0, 1))
    q_d, dq_d, ddq_d = desired_symbols(n)
    args = [list(arm.q), list(arm.dq), list(a_hat), list(q_d), list(dq_d), list(ddq_d)]

    def fn(expr):
        return sp.lambdify(args, sp.sympify(expr).xreplace(subs), "numpy", cse=True)

    f = sp.Matrix([*analysis.M_ddq, *(analysis.rates[x] for x in a_hat)])   # one cse pass
    fns = {"f": fn(f), "V": fn(analysis.V),
           "V_dot": fn(analysis.V_dot), "tau": fn(analysis.tau)}
    a = np.array([float(e.xreplace(subs)) for e in sym.get("a", [])])
    return ClosedLoopODE(n, len(a_hat), a, _as_reference(reference, n, analysis.regulation),
                         lambdify_dynamics(arm, values), MappingProxyType(fns))



__all__ = [
    "ClosedLoopODE", "ClosedLoopRun", "LyapunovAnalysis", "adaptive_pd_gravity_lyapunov",
    "closed_loop_ode", "desired_symbols", "gain_matrix", "gravity_regressor",
    "pd_gravity_lyapunov", "projection_lemma", "proposal_candidate", "proposal_lyapunov",
    "slotine_li_lyapunov",
]
