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

Two modules build on this one: :mod:`pandalab.lyapunov` proves the control laws'
:math:`\dot V` identities on these arms, and :mod:`pandalab.two_link` is a
two-link arm in PyBullet made to match :func:`planar_arm`. Their names still
import from here, as they did before the split.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import sympy as sp
from sympy.simplify.fu import TR10i

from pandalab._checks import as_vector

N_MIN, N_MAX = 1, 6
"""Range of link counts :func:`planar_arm` derives (the cost grows steeply with the links)."""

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

    #: Number of links.
    n: int
    #: Joint angles q_i [rad].
    q: sp.ImmutableMatrix
    #: Joint velocities [rad/s].
    dq: sp.ImmutableMatrix
    #: Joint accelerations [rad/s^2].
    ddq: sp.ImmutableMatrix
    #: Link masses [kg].
    m: tuple[sp.Symbol, ...]
    #: Link lengths, joint i to joint i + 1 [m].
    l: tuple[sp.Symbol, ...]
    #: Joint i to the centre of mass of link i [m].
    r: tuple[sp.Symbol, ...]
    #: Inertia about the centre of mass [kg m^2].
    I: tuple[sp.Symbol, ...]
    #: Gravitational acceleration, along -y [m/s^2].
    g: sp.Symbol
    #: Centre of mass of each link, (2, 1) [m].
    p_c: tuple[sp.ImmutableMatrix, ...]
    #: Kinetic energy [J].
    T: sp.Expr
    #: Potential energy [J].
    V: sp.Expr
    #: Mass matrix [kg m^2].
    M: sp.ImmutableMatrix
    #: Coriolis matrix, Christoffel form [kg m^2/s].
    C: sp.ImmutableMatrix
    #: Gravity torques [N m].
    G: sp.ImmutableMatrix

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
        """Every parameter symbol (masses, lengths, COM distances, inertias, then g)."""
        return (*self.m, *self.l, *self.r, *self.I, self.g)

    @property
    def inertial_parameters(self) -> tuple[sp.Symbol, ...]:
        """The unknowns :func:`regressor` groups into base parameters (all but g)."""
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
        Number of links, in [1, 6]; the cost grows steeply with n.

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

    #: Number of links.
    n: int
    #: Lambdified :math:`M(q)`, of the n angles (use :meth:`M`).
    M_fn: Callable
    #: Lambdified :math:`C(q, \dot q)`, of the n angles and the n velocities (use :meth:`C`).
    C_fn: Callable
    #: Lambdified :math:`G(q)`, of the n angles (use :meth:`G`).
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
        Every entry of ``arm.parameters`` by name, e.g. :data:`pandalab.two_link.TWO_LINK_PARAMS`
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
    >>> from pandalab.two_link import TWO_LINK_PARAMS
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


__all__ = [
    "N_MAX", "N_MIN", "NumericDynamics", "SymbolicArm", "check_regressor",
    "christoffel_matrix", "christoffel_symbols", "euler_lagrange", "gravity_vector",
    "is_skew_symmetric", "is_zero", "kinetic_energy", "lambdify_dynamics",
    "lambdify_regressor", "mass_matrix_derivative", "mass_matrix_from_energy", "planar_arm",
    "reference_symbols", "regressor", "simplify_trig", "skew_residual",
]

_MOVED = {"lyapunov": ("LyapunovAnalysis", "gain_matrix", "desired_symbols",
                       "gravity_regressor", "pd_gravity_lyapunov",
                       "adaptive_pd_gravity_lyapunov", "slotine_li_lyapunov",
                       "proposal_candidate", "proposal_lyapunov", "ClosedLoopRun",
                       "ClosedLoopODE", "closed_loop_ode"),
          "two_link": ("TWO_LINK_PARAMS", "two_link_urdf_text", "two_link_urdf_path",
                       "TwoLinkBullet")}


def __getattr__(name: str):
    """The Lyapunov analyses and the two-link rig moved to their own modules; their
    old names here still import."""
    import importlib

    for module, names in _MOVED.items():
        if name in names:
            return getattr(importlib.import_module(f"pandalab.{module}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
