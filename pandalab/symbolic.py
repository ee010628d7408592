r"""Equations of motion by Euler-Lagrange, in sympy, for planar arms of n links.

The arm moves in a vertical plane with coordinates :math:`(x, y)`, gravity along
:math:`-y` and every joint axis horizontal (normal to the plane). Joint angles are
relative: link :math:`i` points at the absolute angle
:math:`\theta_i = q_1 + \dots + q_i` from the :math:`x` axis. Link :math:`i` has
mass :math:`m_i`, length :math:`l_i`, its centre of mass at the distance
:math:`r_i` from joint :math:`i` along the link, and the moment of inertia
:math:`I_i` about its centre of mass and the joint-axis direction.

From the Lagrangian :math:`L = T - V`,

.. math:: T = \sum_i \tfrac12 m_i\, v_{c_i}^\top v_{c_i} + \tfrac12 I_i\, \omega_i^2,
          \qquad V = \sum_i m_i\, g\, y_{c_i},

the Euler-Lagrange equations
:math:`\frac{d}{dt}\frac{\partial L}{\partial \dot q} - \frac{\partial L}{\partial q} = \tau`
take the form :math:`M(q)\ddot q + C(q, \dot q)\dot q + G(q) = \tau` with

.. math:: M = \frac{\partial^2 T}{\partial \dot q^2}, \qquad
          C_{ij} = \sum_k \Gamma_{ijk}\, \dot q_k, \qquad
          G = \frac{\partial V}{\partial q}.

The pieces are pure functions (:func:`kinetic_energy`, :func:`mass_matrix_from_energy`,
:func:`christoffel_matrix`, :func:`gravity_vector`, :func:`euler_lagrange`, ...) that
work on any sympy expressions; :func:`planar_arm` composes them. The properties the
control chapter relies on are checked here symbolically: :math:`\dot M - 2C` is
skew-symmetric (:func:`skew_residual`) and the dynamics are linear in a vector of base
parameters (:func:`regressor`).

Simplification is done by a fast rule of our own (:func:`simplify_trig`) and
zero tests by a canonical form (:func:`is_zero`), not by ``sp.simplify``, which
takes seconds on a three-link arm.

The section "Lyapunov analysis of the control laws" closes the loop of a control law
around an arm and differentiates a Lyapunov candidate along it
(:func:`pd_gravity_lyapunov`, :func:`adaptive_pd_gravity_lyapunov`,
:func:`slotine_li_lyapunov`, and the proposal's own candidate and law,
:func:`proposal_candidate` and :func:`proposal_lyapunov`), so that each
:math:`\dot V` identity is proved by :func:`is_zero`; :func:`closed_loop_ode` turns an
analysis into numbers for an ODE solver.

The module also carries a two-link URDF made to match the model
(:data:`TWO_LINK_PARAMS`, :func:`two_link_urdf_path`) and :class:`TwoLinkBullet`,
which loads it in PyBullet the way the rest of pandalab does, so that the
symbolic model can be checked against the simulator.
"""

from __future__ import annotations

import functools
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import NamedTuple

import numpy as np
import pybullet as p
import sympy as sp
from sympy.simplify.fu import TR10i

from pandalab._checks import as_count, as_positive, as_spd_matrix, as_vector
from pandalab._lifetime import OwnsClient
from pandalab.errors import SimulationClosedError

N_MIN, N_MAX = 1, 6
"""Range of link counts :func:`planar_arm` derives (six links take about 5 s)."""

# -- simplification ---------------------------------------------------------------------------


def simplify_trig(expr: sp.Expr) -> sp.Expr:
    r"""Fold products of sines and cosines into sums of angles, fast.

    Expands, rewrites :math:`\cos a \cos b + \sin a \sin b \to \cos(a - b)` (and the
    other sum formulas), then :math:`\sin^2 x \to 1 - \cos^2 x`. This is all that a
    planar arm's kinetic energy needs, at a fraction of the cost of ``sp.trigsimp``.

    Examples
    --------
    >>> a, b = sp.symbols("a b", real=True)
    >>> simplify_trig(sp.cos(a) * sp.cos(a + b) + sp.sin(a) * sp.sin(a + b))
    cos(b)
    >>> simplify_trig(3 * sp.sin(a)**2 + 3 * sp.cos(a)**2)
    3
    """
    # TR10i pairs terms quadratically: give it one small trig sum per non-trig factor.
    groups: dict[sp.Expr, list[sp.Expr]] = {}
    for term in sp.Add.make_args(sp.expand(sp.sympify(expr))):
        trig, rest = [], []
        for factor in sp.Mul.make_args(term):
            is_trig = factor.is_Number or isinstance(factor.as_base_exp()[0], sp.sin | sp.cos)
            (trig if is_trig else rest).append(factor)
        groups.setdefault(sp.Mul(*rest), []).append(sp.Mul(*trig))
    e = sp.Add(*(rest * TR10i(sp.Add(*trig)) for rest, trig in groups.items()))
    # sin^2 x -> 1 - cos^2 x, so that sin^2 + cos^2 cancels on expansion.
    e = e.replace(lambda t: t.is_Pow and isinstance(t.base, sp.sin) and t.exp.is_Integer
                  and t.exp >= 2,
                  lambda t: (t.base ** (t.exp % 2)
                             * (1 - sp.cos(t.base.args[0]) ** 2) ** (t.exp // 2)))
    return sp.expand(e)


def is_zero(expr: sp.Expr) -> bool:
    r"""Whether ``expr`` is identically zero, trigonometric identities included.

    A canonical form decides it: expand every sine and cosine of a sum into those of
    single symbols, then reduce the polynomial in :math:`s_x = \sin x`,
    :math:`c_x = \cos x` modulo :math:`s_x^2 + c_x^2 - 1` (odd powers of :math:`s_x`
    only). Exact for polynomials in sines and cosines of symbols, which is what the
    planar arms produce, and much faster than ``sp.simplify(expr) == 0``.

    Examples
    --------
    >>> x, y = sp.symbols("x y", real=True)
    >>> is_zero(sp.sin(x + y) - sp.sin(x) * sp.cos(y) - sp.cos(x) * sp.sin(y))
    True
    >>> is_zero(sp.sin(x)**2 - sp.cos(x)**2)
    False
    """
    e = sp.expand(sp.expand_trig(sp.sympify(expr)))
    if e == 0:
        return True
    sines = set(e.atoms(sp.sin))
    cosine_of = {f: sp.cos(f.args[0]) for f in sines}
    e = e.replace(lambda t: t.is_Pow and t.base in sines and t.exp.is_Integer and t.exp >= 2,
                  lambda t: t.base ** (t.exp % 2) * (1 - cosine_of[t.base] ** 2) ** (t.exp // 2))
    return sp.expand(e) == 0


def _zero_matrix_or_simplified(A: sp.MatrixBase) -> sp.ImmutableMatrix:
    return sp.ImmutableMatrix(A.shape[0], A.shape[1],
                              lambda i, j: 0 if is_zero(A[i, j]) else simplify_trig(A[i, j]))


# -- the building blocks ----------------------------------------------------------------------


def kinetic_energy(v_c: Sequence[sp.MatrixBase], omega: Sequence[sp.Expr],
                   m: Sequence[sp.Expr], I: Sequence[sp.Expr]) -> sp.Expr:
    r"""Kinetic energy of planar rigid links.

    .. math:: T = \sum_i \tfrac12 m_i\, v_{c_i}^\top v_{c_i} + \tfrac12 I_i\, \omega_i^2

    Parameters
    ----------
    v_c : sequence of sympy column matrices, each shape (2, 1)
        Velocity of each link's centre of mass [m/s].
    omega : sequence of sympy expressions
        Angular velocity of each link about the joint-axis direction [rad/s].
    m, I : sequences of sympy expressions
        Masses [kg] and moments of inertia about the centre of mass [kg m^2].

    Returns
    -------
    sympy expression
        :math:`T` [J], as built (not simplified; see :func:`simplify_trig`).

    Examples
    --------
    >>> v, w, m, I = sp.symbols("v omega m I")
    >>> kinetic_energy([sp.Matrix([v, 0])], [w], [m], [I])
    I*omega**2/2 + m*v**2/2
    """
    if not len(v_c) == len(omega) == len(m) == len(I):
        raise ValueError(f"v_c, omega, m and I must have one entry per link, got lengths "
                         f"{len(v_c)}, {len(omega)}, {len(m)}, {len(I)}")
    half = sp.Rational(1, 2)
    return sum((half * m_i * (v.T * v)[0, 0] + half * I_i * w ** 2
                for v, w, m_i, I_i in zip(v_c, omega, m, I, strict=True)), sp.S.Zero)


def mass_matrix_from_energy(T: sp.Expr, dq: sp.MatrixBase) -> sp.ImmutableMatrix:
    r"""Mass matrix as the Hessian of the kinetic energy in the velocities.

    .. math:: M_{ij}(q) = \frac{\partial^2 T}{\partial \dot q_i\, \partial \dot q_j}

    Parameters
    ----------
    T : sympy expression
        Kinetic energy, quadratic in ``dq``.
    dq : sympy column matrix, shape (n, 1)
        Joint velocity symbols.

    Returns
    -------
    sympy ImmutableMatrix, shape (n, n)
        Symmetric, entries passed through :func:`simplify_trig`.
    """
    H = sp.hessian(T, list(dq))
    return sp.ImmutableMatrix(H.shape[0], H.shape[1], lambda i, j: simplify_trig(H[i, j]))


def mass_matrix_derivative(M: sp.MatrixBase, q: sp.MatrixBase,
                           dq: sp.MatrixBase) -> sp.ImmutableMatrix:
    r"""Time derivative of the mass matrix along a motion.

    .. math:: \dot M = \sum_k \frac{\partial M}{\partial q_k}\, \dot q_k

    Returns
    -------
    sympy ImmutableMatrix, shape (n, n)
    """
    n = M.shape[0]
    M_dot = sp.zeros(n, n)
    for q_k, dq_k in zip(q, dq, strict=True):
        M_dot += M.diff(q_k) * dq_k
    return sp.ImmutableMatrix(M_dot.applyfunc(sp.expand))


def christoffel_symbols(M: sp.MatrixBase, q: sp.MatrixBase) -> sp.ImmutableDenseNDimArray:
    r"""Christoffel symbols of the first kind of the mass matrix.

    .. math:: \Gamma_{ijk} = \tfrac12 \left( \frac{\partial M_{ij}}{\partial q_k}
              + \frac{\partial M_{ik}}{\partial q_j} - \frac{\partial M_{jk}}{\partial q_i}
              \right)

    Returns
    -------
    sympy ImmutableDenseNDimArray, shape (n, n, n)
        ``Gamma[i, j, k]``, symmetric in ``j, k``.
    """
    n = M.shape[0]
    dM = [M.diff(q_k) for q_k in q]  # dM[k][i, j] = dM_ij / dq_k
    half = sp.Rational(1, 2)
    return sp.ImmutableDenseNDimArray(
        [[[sp.expand(half * (dM[k][i, j] + dM[j][i, k] - dM[i][j, k])) for k in range(n)]
          for j in range(n)] for i in range(n)], (n, n, n))


def christoffel_matrix(M: sp.MatrixBase, q: sp.MatrixBase,
                       dq: sp.MatrixBase) -> sp.ImmutableMatrix:
    r"""Coriolis and centrifugal matrix in the Christoffel form.

    .. math:: C_{ij}(q, \dot q) = \sum_k \Gamma_{ijk}(q)\, \dot q_k

    Of the many matrices with the same product :math:`C \dot q`, this is the one for
    which :math:`\dot M - 2C` is skew-symmetric (see :func:`skew_residual`).

    Parameters
    ----------
    M : sympy matrix, shape (n, n)
        Mass matrix in the joint angles ``q``.
    q, dq : sympy column matrices, shape (n, 1)
        Joint angle and velocity symbols.

    Returns
    -------
    sympy ImmutableMatrix, shape (n, n)
    """
    Gamma = christoffel_symbols(M, q)
    n = M.shape[0]
    return sp.ImmutableMatrix(n, n, lambda i, j: sp.expand(
        sum((Gamma[i, j, k] * dq[k] for k in range(n)), sp.S.Zero)))


def gravity_vector(V: sp.Expr, q: sp.MatrixBase) -> sp.ImmutableMatrix:
    r"""Gravity torques as the gradient of the potential energy.

    .. math:: G_i(q) = \frac{\partial V}{\partial q_i}

    Returns
    -------
    sympy ImmutableMatrix, shape (n, 1)
    """
    return sp.ImmutableMatrix([sp.expand(sp.diff(V, q_i)) for q_i in q])


def euler_lagrange(L: sp.Expr, q: sp.MatrixBase, dq: sp.MatrixBase,
                   ddq: sp.MatrixBase) -> sp.ImmutableMatrix:
    r"""Joint torques straight from the Euler-Lagrange equations.

    .. math:: \tau_i = \frac{d}{dt} \frac{\partial L}{\partial \dot q_i}
              - \frac{\partial L}{\partial q_i}, \qquad
              \frac{d}{dt} f = \sum_k \frac{\partial f}{\partial q_k} \dot q_k
              + \frac{\partial f}{\partial \dot q_k} \ddot q_k

    The direct route, to compare with :math:`M \ddot q + C \dot q + G`.

    Parameters
    ----------
    L : sympy expression
        Lagrangian :math:`T - V` in ``q`` and ``dq``.
    q, dq, ddq : sympy column matrices, shape (n, 1)
        Joint angle, velocity and acceleration symbols.

    Returns
    -------
    sympy ImmutableMatrix, shape (n, 1)
        :math:`\tau` [N m], expanded.

    Examples
    --------
    A point mass on a massless rod of length r, angle measured from the horizontal:

    >>> q, dq, ddq, m, r, g = sp.symbols("q qdot qddot m r g")
    >>> L = m * r**2 * dq**2 / 2 - m * g * r * sp.sin(q)
    >>> euler_lagrange(L, sp.Matrix([q]), sp.Matrix([dq]), sp.Matrix([ddq]))
    Matrix([[g*m*r*cos(q) + m*qddot*r**2]])
    """
    tau = []
    for q_i, dq_i in zip(q, dq, strict=True):
        p_i = sp.diff(L, dq_i)  # generalised momentum
        dp_dt = sum((sp.diff(p_i, q_k) * dq_k + sp.diff(p_i, dq_k) * ddq_k
                     for q_k, dq_k, ddq_k in zip(q, dq, ddq, strict=True)), sp.S.Zero)
        tau.append(sp.expand(dp_dt - sp.diff(L, q_i)))
    return sp.ImmutableMatrix(tau)


def skew_residual(M: sp.MatrixBase, C: sp.MatrixBase, q: sp.MatrixBase,
                  dq: sp.MatrixBase) -> sp.ImmutableMatrix:
    r"""Symmetric part (times two) of :math:`\dot M - 2C`, simplified: zero for a valid C.

    .. math:: S = \dot M - 2C, \qquad S + S^\top = 0
              \iff s^\top (\dot M - 2C)\, s = 0 \;\; \forall s

    Returns
    -------
    sympy ImmutableMatrix, shape (n, n)
        The zero matrix when ``C`` is the Christoffel matrix of ``M``.
    """
    S = mass_matrix_derivative(M, q, dq) - 2 * sp.Matrix(C)
    return _zero_matrix_or_simplified(S + S.T)


def is_skew_symmetric(A: sp.MatrixBase) -> bool:
    r"""Whether the square matrix ``A`` satisfies :math:`A + A^\top = 0` identically.

    Examples
    --------
    >>> x = sp.Symbol("x", real=True)
    >>> is_skew_symmetric(sp.Matrix([[0, sp.sin(x)], [-sp.sin(x), 0]]))
    True
    >>> is_skew_symmetric(sp.Matrix([[0, 1], [1, 0]]))
    False
    """
    rows, cols = A.shape
    if rows != cols:
        raise ValueError(f"A must be square, got shape {A.shape}")
    return all(is_zero(A[i, j] + A[j, i]) for i in range(rows) for j in range(i, rows))


# -- the planar arm ---------------------------------------------------------------------------


@dataclass(frozen=True)
class SymbolicArm:
    r"""A planar arm of ``n`` links and its equation of motion, all sympy.

    Column matrices are ``(n, 1)``; :math:`M` and :math:`C` are ``(n, n)``.
    Built by :func:`planar_arm`.
    """

    n: int
    q: sp.ImmutableMatrix        # joint angles q_i [rad]
    dq: sp.ImmutableMatrix       # joint velocities [rad/s]
    ddq: sp.ImmutableMatrix      # joint accelerations [rad/s^2]
    m: tuple[sp.Symbol, ...]     # link masses [kg]
    l: tuple[sp.Symbol, ...]     # link lengths, joint i to joint i + 1 [m]
    r: tuple[sp.Symbol, ...]     # joint i to the centre of mass of link i [m]
    I: tuple[sp.Symbol, ...]     # inertia about the centre of mass [kg m^2]
    g: sp.Symbol                 # gravitational acceleration, along -y [m/s^2]
    p_c: tuple[sp.ImmutableMatrix, ...]  # centre of mass of each link, (2, 1) [m]
    T: sp.Expr                   # kinetic energy [J]
    V: sp.Expr                   # potential energy [J]
    M: sp.ImmutableMatrix        # mass matrix [kg m^2]
    C: sp.ImmutableMatrix        # Coriolis matrix, Christoffel form [kg m^2/s]
    G: sp.ImmutableMatrix        # gravity torques [N m]

    @property
    def L(self) -> sp.Expr:
        """The Lagrangian :math:`T - V`."""
        return self.T - self.V

    @property
    def tau(self) -> sp.ImmutableMatrix:
        r""":math:`M \ddot q + C \dot q + G`, shape (n, 1), expanded."""
        return sp.ImmutableMatrix((self.M * self.ddq + self.C * self.dq + self.G)
                                  .applyfunc(sp.expand))

    @property
    def parameters(self) -> tuple[sp.Symbol, ...]:
        """Every parameter symbol: masses, lengths, COM distances, inertias, then g."""
        return (*self.m, *self.l, *self.r, *self.I, self.g)

    @property
    def inertial_parameters(self) -> tuple[sp.Symbol, ...]:
        """The unknowns :func:`regressor` groups into base parameters: all but g."""
        return (*self.m, *self.l, *self.r, *self.I)


def _check_n(n) -> int:
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or not N_MIN <= n <= N_MAX:
        raise ValueError(f"n must be an integer in [{N_MIN}, {N_MAX}], got {n!r}")
    return int(n)


def planar_arm(n: int) -> SymbolicArm:
    r"""Derive the equation of motion of a planar arm of ``n`` revolute links.

    The centre of mass of link :math:`i` and its angular velocity are

    .. math:: p_{c_i} = \sum_{j<i} l_j \begin{pmatrix}\cos\theta_j\\ \sin\theta_j\end{pmatrix}
              + r_i \begin{pmatrix}\cos\theta_i\\ \sin\theta_i\end{pmatrix},
              \qquad \omega_i = \dot q_1 + \dots + \dot q_i,

    with :math:`\theta_i = q_1 + \dots + q_i`; then :math:`v_{c_i} = J_{c_i}(q)\,\dot q`,
    :math:`T` by :func:`kinetic_energy`, :math:`V = \sum_i m_i g\, y_{c_i}`, and
    :math:`M`, :math:`C`, :math:`G` by :func:`mass_matrix_from_energy`,
    :func:`christoffel_matrix` and :func:`gravity_vector`. Results are cached: the
    same ``n`` returns the same object.

    Parameters
    ----------
    n : int
        Number of links, in [1, 6]; n = 3 takes under a second, n = 6 about 5 s.

    Returns
    -------
    SymbolicArm

    Raises
    ------
    ValueError
        If ``n`` is not an integer in [1, 6].

    Examples
    --------
    A single link is a physical pendulum, horizontal at :math:`q_1 = 0`:

    >>> arm = planar_arm(1)
    >>> arm.M
    Matrix([[I1 + m1*r1**2]])
    >>> arm.G
    Matrix([[g*m1*r1*cos(q1)]])
    >>> planar_arm(2).M[1, 1]
    I2 + m2*r2**2
    """
    return _planar_arm(_check_n(n))


@functools.lru_cache(maxsize=N_MAX)
def _planar_arm(n: int) -> SymbolicArm:
    q = sp.ImmutableMatrix(sp.symbols(f"q1:{n + 1}", real=True))
    dq = sp.ImmutableMatrix(sp.symbols(f"qdot1:{n + 1}", real=True))
    ddq = sp.ImmutableMatrix(sp.symbols(f"qddot1:{n + 1}", real=True))
    m = sp.symbols(f"m1:{n + 1}", positive=True)
    l = sp.symbols(f"l1:{n + 1}", positive=True)  # l and I: the textbook symbols
    r = sp.symbols(f"r1:{n + 1}", real=True)
    I = sp.symbols(f"I1:{n + 1}", positive=True)
    g = sp.Symbol("g", positive=True)

    theta = [sum(q[: i + 1], sp.S.Zero) for i in range(n)]       # absolute link angles

    def along(length, angle):
        return sp.Matrix([length * sp.cos(angle), length * sp.sin(angle)])

    p_c = [sum((along(l[j], theta[j]) for j in range(i)), sp.zeros(2, 1)) + along(r[i], theta[i])
           for i in range(n)]
    v_c = [pc.jacobian(q) * dq for pc in p_c]                         # v_ci = J_ci(q) dq
    omega = [sum(dq[: i + 1], sp.S.Zero) for i in range(n)]
    T = simplify_trig(kinetic_energy(v_c, omega, m, I))
    V = sum((m_i * g * pc[1] for m_i, pc in zip(m, p_c, strict=True)), sp.S.Zero)

    M = mass_matrix_from_energy(T, dq)
    M = M.applyfunc(lambda e: sp.collect(e, m))                       # group by link for reading
    C = christoffel_matrix(M, q, dq).applyfunc(lambda e: sp.collect(e, m, func=sp.factor_terms))
    G = gravity_vector(V, q).applyfunc(lambda e: sp.collect(e, g))
    return SymbolicArm(n=n, q=q, dq=dq, ddq=ddq, m=m, l=l, r=r, I=I, g=g,
                       p_c=tuple(sp.ImmutableMatrix(pc) for pc in p_c), T=T, V=V,
                       M=sp.ImmutableMatrix(M), C=C, G=sp.ImmutableMatrix(G))


# -- linearity in the parameters --------------------------------------------------------------


def reference_symbols(n: int) -> tuple[sp.ImmutableMatrix, sp.ImmutableMatrix]:
    r"""Symbols of a reference velocity and acceleration :math:`\dot q_r, \ddot q_r`, (n, 1) each.

    >>> reference_symbols(2)[0].T
    Matrix([[qdot_r1, qdot_r2]])
    """
    n = _check_n(n)
    return (sp.ImmutableMatrix(sp.symbols(f"qdot_r1:{n + 1}", real=True)),
            sp.ImmutableMatrix(sp.symbols(f"qddot_r1:{n + 1}", real=True)))


def _monomial_key(mono: sp.Expr, arm: SymbolicArm) -> tuple:
    """Sort base parameters: inertia-like (length^2) before first moments, then by links."""
    powers = mono.as_powers_dict()
    lengths = {**{s: 1 for s in (*arm.l, *arm.r)}, **{s: 2 for s in arm.I}}
    degree = sum(lengths.get(s, 0) * e for s, e in powers.items())
    links = sorted({int(str(s)[1:]) for s in powers if s in lengths})
    mass = min((int(str(s)[1:]) for s in powers if s in arm.m), default=0)
    return (-degree, len(links), links, mass, sp.default_sort_key(mono))


def _normalised_terms(column: list[sp.Expr]) -> dict[tuple[int, sp.Expr], sp.Expr]:
    """Column of expanded expressions as {(row, term without its number): number}."""
    terms: dict[tuple[int, sp.Expr], sp.Expr] = {}
    for row, entry in enumerate(column):
        for term in sp.Add.make_args(entry):
            if term == 0:
                continue
            number, rest = term.as_coeff_Mul()
            terms[(row, rest)] = terms.get((row, rest), 0) + number
    return {k: v for k, v in terms.items() if v != 0}


def regressor(arm: SymbolicArm, dq_r: sp.MatrixBase | None = None,
              ddq_r: sp.MatrixBase | None = None) -> tuple[sp.ImmutableMatrix, sp.ImmutableMatrix]:
    r"""Write the dynamics as a regressor times base parameters.

    .. math:: M(q)\,\ddot q_r + C(q, \dot q)\,\dot q_r + G(q)
              = Y(q, \dot q, \dot q_r, \ddot q_r)\; a

    The expanded left side is a polynomial in the inertial parameters
    (:math:`m_i, l_i, r_i, I_i`; :math:`g` is known and stays in :math:`Y`). Each
    parameter monomial (such as :math:`m_2 l_1 r_2`) first gets a column of its own;
    monomials whose columns are proportional are then merged into one base parameter
    (for two links :math:`I_1 + m_1 r_1^2 + m_2 l_1^2`). What is left is the classic
    set: for two links

    .. math:: a = \left(I_1 + m_1 r_1^2 + m_2 l_1^2,\; I_2 + m_2 r_2^2,\; m_2 l_1 r_2,\;
              m_1 r_1 + m_2 l_1,\; m_2 r_2\right)^\top .

    Parameters
    ----------
    arm : SymbolicArm
    dq_r, ddq_r : sympy column matrices, shape (n, 1), optional
        Reference velocity and acceleration (Slotine and Li); by default the
        symbols of :func:`reference_symbols`. Pass ``arm.dq, arm.ddq`` for the
        plain inverse dynamics.

    Returns
    -------
    Y : sympy ImmutableMatrix, shape (n, p)
    a : sympy ImmutableMatrix, shape (p, 1)
        Base parameters, inertia-like ones (length^2) first.

    Examples
    --------
    >>> Y, a = regressor(planar_arm(1))
    >>> a.T
    Matrix([[I1 + m1*r1**2, m1*r1]])
    >>> Y
    Matrix([[qddot_r1, g*cos(q1)]])
    """
    if dq_r is None or ddq_r is None:
        dq_default, ddq_default = reference_symbols(arm.n)
        dq_r = dq_default if dq_r is None else dq_r
        ddq_r = ddq_default if ddq_r is None else ddq_r
    tau = (arm.M * sp.Matrix(ddq_r) + arm.C * sp.Matrix(dq_r) + arm.G).applyfunc(sp.expand)
    theta = arm.inertial_parameters

    # One column per monomial in the parameters.
    columns: dict[sp.Expr, list[sp.Expr]] = {}
    for i in range(arm.n):
        for powers, coeff in sp.Poly(tau[i], *theta).terms():
            mono = sp.Mul(*(s ** e for s, e in zip(theta, powers, strict=True)))
            columns.setdefault(mono, [sp.S.Zero] * arm.n)[i] += coeff
    columns = {mono: [sp.expand(c) for c in col] for mono, col in columns.items()}

    # Merge proportional columns: y_k = c_k u  =>  sum_k y_k mono_k = u * sum_k c_k mono_k.
    groups: dict[frozenset, list[tuple[sp.Expr, sp.Expr, list[sp.Expr]]]] = {}
    for mono in sorted(columns, key=lambda mo: _monomial_key(mo, arm)):
        terms = _normalised_terms(columns[mono])
        lead = min(terms, key=lambda k: (k[0], sp.default_sort_key(k[1])))
        scale = terms[lead]
        shape = frozenset((k, v / scale) for k, v in terms.items())
        groups.setdefault(shape, []).append((mono, scale, columns[mono]))

    Y_cols, a = [], []
    for members in groups.values():
        _, rep_scale, rep_column = members[0]          # the first in sort order keeps factor 1
        Y_cols.append(rep_column)
        a.append(sum((scale / rep_scale * mono for mono, scale, _ in members), sp.S.Zero))
    Y = sp.ImmutableMatrix(arm.n, len(Y_cols), lambda i, k: Y_cols[k][i])
    return Y, sp.ImmutableMatrix(a)


def check_regressor(arm: SymbolicArm, Y: sp.MatrixBase | None = None,
                    a: sp.MatrixBase | None = None) -> bool:
    r"""Whether :math:`Y a = M \ddot q_r + C \dot q_r + G` holds identically.

    ``Y`` and ``a`` default to :func:`regressor` of ``arm`` (in the symbols of
    :func:`reference_symbols`).

    >>> check_regressor(planar_arm(2))
    True
    """
    dq_r, ddq_r = reference_symbols(arm.n)
    if Y is None or a is None:
        Y, a = regressor(arm, dq_r, ddq_r)
    tau = arm.M * ddq_r + arm.C * dq_r + arm.G
    residual = sp.Matrix(Y) * sp.Matrix(a) - tau
    return all(is_zero(e) for e in residual)


# -- numbers ----------------------------------------------------------------------------------


def _substitutions(arm: SymbolicArm, values: Mapping[str | sp.Symbol, float]) -> dict:
    by_name = {str(k): v for k, v in values.items()}
    names = [str(s) for s in arm.parameters]
    missing = [nm for nm in names if nm not in by_name]
    unknown = sorted(set(by_name) - set(names))
    if missing or unknown:
        raise ValueError(f"values must give exactly {names}; missing {missing}, "
                         f"unknown {unknown}")
    subs = {}
    for s in arm.parameters:
        value = float(by_name[str(s)])
        if not np.isfinite(value) or (s.is_positive and value <= 0):
            kind = "positive" if s.is_positive else "finite"
            raise ValueError(f"{s} = {value} must be {kind}")
        subs[s] = value
    return subs


class NumericDynamics(NamedTuple):
    """Numpy functions of a :class:`SymbolicArm` with numbers for its parameters."""

    n: int
    M_fn: Callable
    C_fn: Callable
    G_fn: Callable

    def M(self, q) -> np.ndarray:
        """Mass matrix, shape (n, n) [kg m^2], at ``q`` (n,) [rad]."""
        return np.asarray(self.M_fn(as_vector(q, "q", self.n)), dtype=float)

    def C(self, q, dq) -> np.ndarray:
        """Coriolis matrix, shape (n, n) [kg m^2/s], at ``q`` [rad], ``dq`` [rad/s]."""
        return np.asarray(self.C_fn(as_vector(q, "q", self.n), as_vector(dq, "dq", self.n)),
                          dtype=float)

    def G(self, q) -> np.ndarray:
        """Gravity torques, shape (n,) [N m]."""
        return np.asarray(self.G_fn(as_vector(q, "q", self.n)), dtype=float).reshape(self.n)

    def inverse_dynamics(self, q, dq, ddq) -> np.ndarray:
        r""":math:`\tau = M \ddot q + C \dot q + G`, shape (n,) [N m]."""
        dq, ddq = as_vector(dq, "dq", self.n), as_vector(ddq, "ddq", self.n)
        return self.M(q) @ ddq + self.C(q, dq) @ dq + self.G(q)


def lambdify_dynamics(arm: SymbolicArm,
                      values: Mapping[str | sp.Symbol, float]) -> NumericDynamics:
    r"""Numpy versions of :math:`M(q)`, :math:`C(q, \dot q)`, :math:`G(q)`.

    Parameters
    ----------
    arm : SymbolicArm
    values : mapping from parameter name (or symbol) to float
        Every entry of ``arm.parameters`` by name, e.g. :data:`TWO_LINK_PARAMS`
        for ``planar_arm(2)``; SI units.

    Returns
    -------
    NumericDynamics
        ``.M(q)`` (n, n), ``.C(q, dq)`` (n, n), ``.G(q)`` (n,) and
        ``.inverse_dynamics(q, dq, ddq)`` (n,).

    Raises
    ------
    ValueError
        If a parameter is missing, unknown, not finite, or not positive where it must be.

    Examples
    --------
    >>> pendulum = lambdify_dynamics(planar_arm(1), dict(m1=2.0, l1=1.0, r1=0.5,
    ...                                                   I1=0.1, g=9.81))
    >>> pendulum.M([0.3]), pendulum.G([0.0])
    (array([[0.6]]), array([9.81]))
    """
    subs = _substitutions(arm, values)
    q, dq = list(arm.q), list(arm.dq)
    M_fn = sp.lambdify([q], arm.M.xreplace(subs), "numpy")
    C_fn = sp.lambdify([q, dq], arm.C.xreplace(subs), "numpy")
    G_fn = sp.lambdify([q], arm.G.xreplace(subs), "numpy")
    return NumericDynamics(arm.n, M_fn, C_fn, G_fn)


def lambdify_regressor(arm: SymbolicArm, values: Mapping[str | sp.Symbol, float]
                       ) -> tuple[Callable, np.ndarray]:
    r"""Numpy regressor :math:`Y(q, \dot q, \dot q_r, \ddot q_r)` and the true :math:`a`.

    Returns
    -------
    Y : callable ``Y(q, dq, dq_r, ddq_r) -> ndarray`` of shape (n, p)
        With ``values["g"]`` substituted.
    a : ndarray, shape (p,)
        The base parameters at ``values``.

    Examples
    --------
    >>> Y, a = lambdify_regressor(planar_arm(2), TWO_LINK_PARAMS)
    >>> Y([0.1, 0.2], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]).shape, a.shape
    ((2, 5), (5,))
    """
    subs = _substitutions(arm, values)
    dq_r, ddq_r = reference_symbols(arm.n)
    Y, a = regressor(arm, dq_r, ddq_r)
    n = arm.n
    fn = sp.lambdify([list(arm.q), list(arm.dq), list(dq_r), list(ddq_r)],
                     Y.xreplace({arm.g: subs[arm.g]}), "numpy")

    def Y_fn(q, dq, dq_r, ddq_r) -> np.ndarray:
        return np.asarray(fn(as_vector(q, "q", n), as_vector(dq, "dq", n),
                             as_vector(dq_r, "dq_r", n), as_vector(ddq_r, "ddq_r", n)),
                          dtype=float)

    return Y_fn, np.array([float(e.xreplace(subs)) for e in a])


# -- the two-link arm in PyBullet -------------------------------------------------------------

TWO_LINK_PARAMS: Mapping[str, float] = MappingProxyType({
    "m1": 2.0, "m2": 1.2,       # link masses [kg]
    "l1": 0.5, "l2": 0.4,       # link lengths [m]
    "r1": 0.2, "r2": 0.15,      # joint to centre of mass along the link [m] (not l/2)
    "I1": 0.045, "I2": 0.018,   # inertia about the COM, joint-axis direction [kg m^2]
    "g": 9.81,                  # [m/s^2]
})
"""Parameters of ``pandalab/data/two_link.urdf``, keyed like ``planar_arm(2).parameters``."""

_URDF_NAME = "two_link.urdf"


def two_link_urdf_text(params: Mapping[str, float] = TWO_LINK_PARAMS) -> str:
    r"""URDF of the two-link planar arm with the given parameters.

    The world :math:`x`-:math:`z` plane is the arm's plane (PyBullet's gravity is
    along :math:`-z`, the model's :math:`y`). Both joints turn about :math:`-y`, so a
    positive angle lifts a link from :math:`+x` towards :math:`+z`, as in the model.
    Each link frame sits at its joint with :math:`x` along the link; the inertial
    origin is at :math:`(r_i, 0, 0)` and :math:`I_{yy} = I_i` is the inertia about
    the joint-axis direction (:math:`I_{zz} = I_i` and a small :math:`I_{xx}`, as for
    a thin rod; neither enters the planar motion). The fixed base has no mass.
    ``g`` is not part of a URDF: it is the physics client's setting.

    Parameters
    ----------
    params : mapping
        ``m1, m2, l1, l2, r1, r2, I1, I2`` (``g`` optional, unused) in SI units.

    Returns
    -------
    str
    """
    keys = ("m1", "m2", "l1", "l2", "r1", "r2", "I1", "I2")
    missing = [k for k in keys if k not in params]
    if missing:
        raise ValueError(f"params must give {list(keys)}; missing {missing}")
    v = {k: float(params[k]) for k in keys}
    for k in ("m1", "m2", "l1", "l2", "I1", "I2"):
        as_positive(v[k], k)
    for k in ("r1", "r2"):
        if not np.isfinite(v[k]):
            raise ValueError(f"{k} = {v[k]} is not finite")

    def link(i: int) -> str:
        m, l, r, I = v[f"m{i}"], v[f"l{i}"], v[f"r{i}"], v[f"I{i}"]
        return f"""  <link name="link{i}">
    <inertial>
      <origin xyz="{r!r} 0 0" rpy="0 0 0"/>
      <mass value="{m!r}"/>
      <inertia ixx="{round(I / 100, 12)!r}" ixy="0" ixz="0" iyy="{I!r}" iyz="0" izz="{I!r}"/>
    </inertial>
    <visual>
      <origin xyz="{l / 2!r} 0 0" rpy="0 0 0"/>
      <geometry><box size="{l!r} 0.03 0.03"/></geometry>
    </visual>
  </link>
"""

    def joint(i: int, parent: str, x: float) -> str:
        return f"""  <joint name="joint{i}" type="continuous">
    <parent link="{parent}"/>
    <child link="link{i}"/>
    <origin xyz="{x!r} 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
  </joint>
"""

    return ("<?xml version=\"1.0\"?>\n"
            "<!-- A two-link planar arm for pandalab.symbolic, written by two_link_urdf_text();\n"
            "     the arm moves in the x-z plane, both joints turn about -y. -->\n"
            "<robot name=\"two_link_planar\">\n"
            "  <link name=\"base\">\n"
            "    <inertial><mass value=\"0\"/>"
            "<inertia ixx=\"0\" ixy=\"0\" ixz=\"0\" iyy=\"0\" iyz=\"0\" izz=\"0\"/></inertial>\n"
            "  </link>\n"
            + joint(1, "base", 0.0) + link(1) + joint(2, "link1", v["l1"]) + link(2)
            + "</robot>\n")


def two_link_urdf_path() -> Path:
    """Path of the packaged ``two_link.urdf``, the text of :func:`two_link_urdf_text`
    for :data:`TWO_LINK_PARAMS`."""
    return Path(__file__).resolve().parent / "data" / _URDF_NAME


class TwoLinkBullet(OwnsClient):
    r"""The two-link arm in a headless PyBullet client of its own.

    Set up as pandalab sets up the Panda: inertia from the file
    (``URDF_USE_INERTIA_FROM_FILE``), zero damping on every link, the default
    velocity motors disabled, gravity :math:`(0, 0, -g)` set in this client (the
    dynamics queries use the client's gravity), Python lists to every
    ``calculate*`` call.

    Parameters
    ----------
    params : mapping
        As :data:`TWO_LINK_PARAMS` (the default, which loads the packaged URDF);
        other values are written to a temporary URDF.
    dt : float
        Time step [s].

    Examples
    --------
    >>> with TwoLinkBullet() as arm:
    ...     M = arm.mass_matrix([0.3, -0.5])
    >>> bool(np.allclose(M, lambdify_dynamics(planar_arm(2), TWO_LINK_PARAMS).M([0.3, -0.5])))
    True
    """

    n = 2

    def __init__(self, params: Mapping[str, float] = TWO_LINK_PARAMS, dt: float = 1e-3):
        g = as_positive(params.get("g", TWO_LINK_PARAMS["g"]), "g", upper=100.0)
        self.dt = as_positive(dt, "dt", upper=0.01)
        text = two_link_urdf_text(params)
        self._client = p.connect(p.DIRECT)
        c = self._client
        p.setGravity(0.0, 0.0, -g, physicsClientId=c)
        p.setTimeStep(self.dt, physicsClientId=c)
        flags = p.URDF_USE_INERTIA_FROM_FILE
        if text == two_link_urdf_text(TWO_LINK_PARAMS):
            self.body = p.loadURDF(str(two_link_urdf_path()), useFixedBase=True, flags=flags,
                                   physicsClientId=c)
        else:
            with tempfile.TemporaryDirectory() as folder:
                path = Path(folder) / _URDF_NAME
                path.write_text(text)
                self.body = p.loadURDF(str(path), useFixedBase=True, flags=flags,
                                       physicsClientId=c)
        for link in range(-1, self.n):
            p.changeDynamics(self.body, link, linearDamping=0.0, angularDamping=0.0,
                             jointDamping=0.0, physicsClientId=c)
        p.setJointMotorControlArray(self.body, list(range(self.n)), p.VELOCITY_CONTROL,
                                    forces=[0.0] * self.n, physicsClientId=c)

    @property
    def client(self) -> int:
        if self._client is None:
            raise SimulationClosedError("this TwoLinkBullet is closed; create a new one")
        return self._client

    def _list(self, x, name: str) -> list[float]:
        return as_vector(x, name, self.n).tolist()

    def mass_matrix(self, q) -> np.ndarray:
        """``calculateMassMatrix``, shape (2, 2) [kg m^2]."""
        return np.array(p.calculateMassMatrix(self.body, self._list(q, "q"),
                                              physicsClientId=self.client))

    def inverse_dynamics(self, q, dq, ddq) -> np.ndarray:
        """``calculateInverseDynamics``, shape (2,) [N m]."""
        return np.array(p.calculateInverseDynamics(
            self.body, self._list(q, "q"), self._list(dq, "dq"), self._list(ddq, "ddq"),
            physicsClientId=self.client))

    def gravity(self, q) -> np.ndarray:
        """Gravity torques, inverse dynamics at rest, shape (2,) [N m]."""
        return self.inverse_dynamics(q, [0.0, 0.0], [0.0, 0.0])

    def reset(self, q, dq=(0.0, 0.0)) -> None:
        """Put the arm at angles ``q`` [rad] with velocities ``dq`` [rad/s]."""
        for j, (qj, dqj) in enumerate(zip(self._list(q, "q"), self._list(dq, "dq"),
                                          strict=True)):
            p.resetJointState(self.body, j, qj, dqj, physicsClientId=self.client)

    def step(self, tau) -> None:
        """Apply the joint torques ``tau`` [N m] for one time step."""
        p.setJointMotorControlArray(self.body, list(range(self.n)), p.TORQUE_CONTROL,
                                    forces=self._list(tau, "tau"), physicsClientId=self.client)
        p.stepSimulation(physicsClientId=self.client)

    @property
    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles (2,) [rad] and velocities (2,) [rad/s]."""
        states = p.getJointStates(self.body, list(range(self.n)), physicsClientId=self.client)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])


# == Lyapunov analysis of the control laws ====================================================
#
# Each analysis closes the loop of one control law around a SymbolicArm and returns dV/dt
# along the closed loop's solutions, so that a test proves "dV/dt = claim" with is_zero.
# No property of C is assumed on the way: the skew symmetry of dM/dt - 2C is what makes
# the residual vanish, and a C without it leaves a residual (see the tests).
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

    name: str
    arm: SymbolicArm
    tau: sp.ImmutableMatrix                  # the control law, (n, 1) [N m]
    M_ddq: sp.ImmutableMatrix                # closed loop M(q) ddq = tau - C dq - G, (n, 1)
    rates: Mapping[sp.Symbol, sp.Expr]       # d/dt of q, q_d, dq_d, a-hat (dq via M_ddq)
    V: sp.Expr                               # the candidate [J]
    V_dot: sp.Expr                           # dV/dt along the closed loop [W]
    claim: sp.Expr                           # what the proof says V_dot equals
    symbols: Mapping[str, sp.ImmutableMatrix]  # q_d, dq_d, ddq_d, q_tilde, a, a_hat, Y, ...
    gains: Mapping[str, sp.ImmutableMatrix]  # K_P, K_D, Lambda, Gamma (those the law has)
    regulation: bool                         # True: q_d is a constant set point
    assumptions: tuple[str, ...]             # what the result needs, in words

    def holds(self) -> bool:
        r"""Whether :math:`\dot V` equals ``claim`` identically (by :func:`is_zero`)."""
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

    :func:`regressor` at :math:`\dot q_r = \ddot q_r = 0`: only the first moments of
    mass remain.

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
                         f"[{N_MIN}, {N_MAX}]; got {arm!r}") from None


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


def _analysis(arm, name, tau, V, e, rates, claim, symbols, gains, regulation, assumptions):
    # Kept as built (not expanded): lambdify with cse evaluates the factored form fast.
    M_ddq = sp.ImmutableMatrix(sp.Matrix(tau) - arm.C * arm.dq - arm.G)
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
_SPD = "gains symmetric positive definite; M(q) symmetric positive definite and bounded"


def pd_gravity_lyapunov(arm: SymbolicArm | int = 2) -> LyapunovAnalysis:
    r"""PD with gravity compensation to a set point, and its energy-like Lyapunov function.

    .. math:: \tau = G(q) - K_P \tilde q - K_D \dot q, \qquad
              V = \tfrac12 \dot q^\top M(q) \dot q + \tfrac12 \tilde q^\top K_P \tilde q,
              \qquad \dot V = -\dot q^\top K_D \dot q

    with :math:`\tilde q = q - q_d` and :math:`q_d` constant.

    Assumptions: :math:`G` known exactly; :math:`q_d` constant; :math:`K_P, K_D`
    symmetric positive definite; :math:`\dot M - 2C` skew-symmetric. Then
    :math:`V > 0` away from the set point and :math:`\dot V \le 0`: stable. On
    :math:`\dot V = 0` the velocity is zero, so :math:`M\ddot q = -K_P\tilde q`
    and only :math:`\tilde q = 0` is invariant: LaSalle's invariance principle
    (the loop is autonomous) gives :math:`q \to q_d` from every start.

    Parameters
    ----------
    arm : SymbolicArm or int
        The arm, or a link count for :func:`planar_arm`.

    Returns
    -------
    LyapunovAnalysis
        ``holds()`` is True.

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
                      _SKEW, "q -> q_d by LaSalle's invariance principle (autonomous loop)"))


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
    constant; gains and :math:`\Gamma` symmetric positive definite; :math:`\dot M - 2C`
    skew-symmetric. The result gives stability (bounded :math:`\tilde q, \dot q,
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
                      "q_d constant", _SPD + "; Gamma symmetric positive definite", _SKEW,
                      "stability only: dq -> 0 by Barbalat's lemma, but q~ need not go to 0 "
                      "(equilibria wherever dq = 0 and K_P q~ = Y_g(q) a~)"))


def slotine_li_lyapunov(arm: SymbolicArm | int = 2, *, update: bool = True) -> LyapunovAnalysis:
    r"""Slotine and Li's adaptive tracking controller and its Lyapunov function.

    .. math:: s = \dot{\tilde q} + \Lambda \tilde q, \quad
              \dot q_r = \dot q_d - \Lambda \tilde q, \quad
              \tau = Y(q, \dot q, \dot q_r, \ddot q_r)\,\hat a - K_D s, \quad
              \dot{\hat a} = -\Gamma\, Y^\top s,

    .. math:: V = \tfrac12 s^\top M(q)\, s + \tfrac12 \tilde a^\top \Gamma^{-1} \tilde a,
              \qquad \dot V = -s^\top K_D s

    with :math:`\tilde q = q - q_d`, :math:`\tilde a = \hat a - a`,
    :math:`Y a = M\ddot q_r + C\dot q_r + G` (:func:`regressor`), :math:`K_D`
    symmetric, :math:`\Lambda` and :math:`\Gamma` diagonal. The identity holds for
    any :math:`\Lambda`; its positive definiteness is needed only to get from
    :math:`s \to 0` to :math:`\tilde q \to 0`.

    Assumptions: the dynamics linear in the parameters; :math:`a` constant;
    :math:`\dot M - 2C` skew-symmetric; :math:`K_D, \Lambda, \Gamma` symmetric
    positive definite; :math:`q_d, \dot q_d, \ddot q_d` bounded. Then :math:`s` and
    :math:`\tilde a` stay bounded, :math:`\dot V` is uniformly continuous, and
    Barbalat's lemma gives :math:`s \to 0`; as :math:`\dot{\tilde q} = -\Lambda\tilde q + s`
    is a stable filter, :math:`\tilde q \to 0` and :math:`\dot{\tilde q} \to 0`.
    :math:`\hat a \to a` needs more: persistent excitation of :math:`Y` along the motion.

    Parameters
    ----------
    arm : SymbolicArm or int
    update : bool
        False leaves :math:`\dot{\hat a}` as free symbols ``ahatdot1..p``, to show
        the terms an update law must cancel.

    Returns
    -------
    LyapunovAnalysis
        ``holds()`` is True with ``update=True``.

    >>> slotine_li_lyapunov(2).holds()
    True
    """
    return _slotine_li(_as_arm(arm), bool(update))


@functools.lru_cache(maxsize=8)
def _slotine_li(arm: SymbolicArm, update: bool) -> LyapunovAnalysis:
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
    return _analysis(arm, "Slotine-Li adaptive", tau, V, s, rates, -_quadratic(s, K_D),
                     dict(q_d=q_d, dq_d=dq_d, ddq_d=ddq_d, q_tilde=q_t, s=s, dq_r=dq_r,
                          ddq_r=ddq_r, a=a, a_hat=a_hat, a_tilde=a_t, Y=Y),
                     dict(K_D=K_D, Lambda=Lam, Gamma=Gamma), False,
                     ("dynamics linear in the parameters, Y a = M ddq_r + C dq_r + G",
                      "a constant", _SKEW, _SPD + "; Lambda, Gamma symmetric positive definite",
                      "q_d, dq_d, ddq_d bounded: Barbalat's lemma then gives s -> 0, "
                      "hence q~ -> 0 and dq~ -> 0",
                      "a-hat -> a only if Y is persistently exciting along the motion"))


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

    >>> V, sym = proposal_candidate(1)
    >>> sp.factor(V.subs({sym["q_tilde"][0]: 0, sym["a_tilde"][0]: 0, sym["a_tilde"][1]: 0,
    ...                   sym["ddq_tilde"][0]: -sym["dq_tilde"][0]}))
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

    t: np.ndarray       # (N,) [s]
    q: np.ndarray       # (N, n) [rad]
    dq: np.ndarray      # (N, n) [rad/s]
    a_hat: np.ndarray   # (N, p) parameter estimates
    V: np.ndarray       # (N,) the Lyapunov candidate along the run


class ClosedLoopODE(NamedTuple):
    r"""Numpy closed loop of a :class:`LyapunovAnalysis`, for ``scipy.integrate.solve_ivp``.

    The state is :math:`x = (q, \dot q, \hat a)`, shape (2n + p,) (p = 0 without
    adaptation). Built by :func:`closed_loop_ode`.
    """

    n: int
    p: int
    a: np.ndarray                 # true base parameters (p,)
    reference: Callable           # t -> (q_d, dq_d, ddq_d), each (n,)
    dynamics: NumericDynamics
    fns: Mapping[str, Callable]   # lambdified f = (M_ddq, a_hat_dot), V, V_dot, tau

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
        The arm's parameters by name, e.g. :data:`TWO_LINK_PARAMS` (SI units).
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
    "N_MAX", "N_MIN", "TWO_LINK_PARAMS", "ClosedLoopODE", "ClosedLoopRun", "LyapunovAnalysis",
    "NumericDynamics", "SymbolicArm", "TwoLinkBullet", "adaptive_pd_gravity_lyapunov",
    "check_regressor", "christoffel_matrix", "christoffel_symbols", "closed_loop_ode",
    "desired_symbols", "euler_lagrange", "gain_matrix", "gravity_regressor", "gravity_vector",
    "is_skew_symmetric", "is_zero", "kinetic_energy", "lambdify_dynamics",
    "lambdify_regressor", "mass_matrix_derivative", "mass_matrix_from_energy",
    "pd_gravity_lyapunov", "planar_arm", "proposal_candidate", "proposal_lyapunov",
    "reference_symbols", "regressor", "simplify_trig", "skew_residual", "slotine_li_lyapunov",
    "two_link_urdf_path", "two_link_urdf_text",
]
