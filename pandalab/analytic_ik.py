r"""Closed-form inverse kinematics of the Panda's arm, with joint 7 as the free parameter.

The seven joints leave one degree of redundancy; taking :math:`q_7` as its
parameter, as He and Liu (2021) do, the rest follows from the geometry of the MDH
table (the joint rows of :data:`pandalab.kinematics.MDH_TABLE`, read by
:meth:`ArmGeometry.from_mdh`):

* axes 1, 2 and 3 meet at the shoulder :math:`S = (0, 0, d_1)`; axes 5 and 6 meet
  at the wrist point :math:`W = O_5 = O_6`; axis 7 is offset from :math:`W` by
  :math:`a_6` along :math:`x_6`, and the flange sits on axis 7;
* **frame 6 from q7.** :math:`R_{06} = R_{07} R_z(-q_7) R_x(-\pi/2)` and
  :math:`W = p_{07} - a_6\, x_6`;
* **elbow, q4.** :math:`S`, the elbow :math:`O_4` and :math:`W` span a triangle in
  the plane normal to axis 4 with sides :math:`L_1 = \sqrt{a_3^2 + d_3^2}` and
  :math:`L_2 = \sqrt{a_4^2 + d_5^2}`, so :math:`|SW|` fixes the angle
  :math:`\beta` at the elbow (law of cosines) and
  :math:`q_4 = \varphi \pm \beta`, :math:`\varphi = \mathrm{atan2}(-d_3, -a_3) -
  \mathrm{atan2}(d_5, a_4)` (mod :math:`2\pi`): the arm bent on either side of straight;
* **arm plane.** That triangle can still swivel about the line :math:`SW`. In it,
  axis 5 (:math:`z_5 = y_4`) makes a fixed angle with :math:`SW`; it must be
  perpendicular to axis 6, :math:`z_5 \cdot z_6 = 0`, which two planes satisfy;
* **wrist, q5 and q6**, from :math:`R_{46} = R_{04}^T R_{06} =
  R_x(-\tfrac\pi2) R_z(q_5) R_x(\tfrac\pi2) R_z(q_6)`: its third column is
  :math:`(s_5, 0, c_5)`, its second row :math:`(s_6, c_6, 0)`;
* **shoulder, q1 to q3**, from :math:`z_3 = (c_1 s_2, s_1 s_2, c_2)`, the upper arm's
  direction, and the arm plane's normal: :math:`(q_1, q_2, q_3)` or
  :math:`(q_1 + \pi, -q_2, q_3 + \pi)`.

Up to :math:`2 \times 2 \times 2 = 8` solutions for each :math:`q_7`, numbered
``branch = 4 elbow + 2 plane + shoulder``: ``elbow`` 0 for
:math:`q_4 = \varphi + \beta` (bent as usual), 1 for the other side of straight
(:math:`q_4 = \varphi - \beta`, within the limits only near straight); ``plane``
0 or 1 for the two arm planes; ``shoulder`` 0 for :math:`\sin q_2 \ge 0`, 1 for
:math:`\sin q_2 \le 0`.  A branch does not exist when :math:`W` is out of the elbow's
reach, when no arm plane makes axis 5 perpendicular to axis 6, or at the
singularity where :math:`SW` lies along axis 6 (the arm plane is then free).
At the shoulder singularity :math:`q_2 = 0` only :math:`q_1 + q_3` is
determined; :math:`q_1 = 0` is returned (:math:`\pi` on the other shoulder).

:func:`nearest` resolves the redundancy: it samples :math:`q_7` over its range,
keeps the solutions within the joint limits and picks one by its distance to two
configurations (one choosing the branch, one the point along it).
:func:`pandalab.kinematics.ik` and :func:`pandalab.kinematics.ik_branches` are the
public API; they validate the poses that this module trusts.

Reference: Y. He and S. Liu, "Analytical inverse kinematics for Franka Emika
Panda - a geometric solver for 7-DOF manipulators with unconventional design",
ICCMA 2021.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from pandalab import robot

_TWO_PI = 2.0 * math.pi
_LIMITS = robot.joint_limits()
_LO = _LIMITS.q_min.tolist()
_HI = _LIMITS.q_max.tolist()
_NO_LIMIT = [math.inf] * robot.N_JOINTS
# Angles are reported in [q_min, q_min + 2 pi): a window that must hold each range.
assert all(lo >= -math.pi and hi < lo + _TWO_PI for lo, hi in zip(_LO, _HI, strict=True))

BRANCHES = 8
"""Closed-form solutions for one q7, ``4 elbow + 2 plane + shoulder``."""

Q7_SAMPLES = 16
r"""Values of :math:`q_7` that :func:`nearest` tries first, evenly over joint 7's range
(then as many again between them if none gives a solution within the limits)."""

_Q7_STEP = (_HI[6] - _LO[6]) / (Q7_SAMPLES - 1)
_Q7_GRID = [_LO[6] + k * _Q7_STEP for k in range(Q7_SAMPLES)]
_Q7_BETWEEN = [q7 + 0.5 * _Q7_STEP for q7 in _Q7_GRID[:-1]]
_SINGULAR = 1e-9          # |z3 x, y| below which q1 is taken as 0 (shoulder singularity)

# Rows of Craig's MDH table the derivation assumes: alpha_{i-1} of joints 1-7, and
# which entries are zero (a_{i-1}, d_i by row; every theta offset is zero).
_ALPHAS = (0.0, -math.pi / 2, math.pi / 2, math.pi / 2, -math.pi / 2, math.pi / 2,
           math.pi / 2)
_ZERO_A, _ZERO_D = (0, 1, 2, 5), (1, 3, 5, 6)


@dataclass(frozen=True)
class ArmGeometry:
    """Lengths of the Panda's arm that its closed-form inverse kinematics needs."""

    #: Base to shoulder, along :math:`z_0` [m].
    d1: float
    #: Shoulder to joint 3's origin, along :math:`z_3` [m].
    d3: float
    #: Joint 3's origin to the elbow :math:`O_4`, along :math:`x_3` [m].
    a3: float
    #: From the elbow, along :math:`x_4` [m].
    a4: float
    #: On to the wrist point :math:`W`, along :math:`z_5` [m].
    d5: float
    #: From :math:`W` to axis 7, along :math:`x_6` [m].
    a6: float

    @classmethod
    def from_mdh(cls, table) -> ArmGeometry:
        r"""Read the lengths from an MDH table with the Panda's structure, or ValueError.

        Parameters
        ----------
        table : array_like, shape (n, 4), n >= 7
            Rows ``(a_{i-1} [m], d_i [m], alpha_{i-1} [rad], theta offset [rad])`` as in
            :data:`pandalab.kinematics.MDH_TABLE`; rows 0-6 are the joints.  The twists
            must be those of the Panda, to 1e-9 rad, and the entries the derivation
            takes as zero must be zero.

        Examples
        --------
        >>> from pandalab.kinematics import MDH_TABLE
        >>> ArmGeometry.from_mdh(MDH_TABLE)
        ArmGeometry(d1=0.333, d3=0.316, a3=0.0825, a4=-0.0825, d5=0.384, a6=0.088)
        """
        table = np.asarray(table, dtype=float)
        if table.ndim != 2 or table.shape[0] < 7 or table.shape[1] != 4:
            raise ValueError(f"table must have shape (n >= 7, 4), got {table.shape}")
        if not np.isfinite(table[:7]).all():
            i, j = np.argwhere(~np.isfinite(table[:7]))[0]
            raise ValueError(f"table[{i}, {j}] = {table[i, j]} is not finite")
        expected = [(i, 2, alpha) for i, alpha in enumerate(_ALPHAS)]
        expected += [(i, 0, 0.0) for i in _ZERO_A] + [(i, 1, 0.0) for i in _ZERO_D]
        expected += [(i, 3, 0.0) for i in range(7)]
        for i, j, value in expected:
            if abs(table[i, j] - value) > 1e-9:
                raise ValueError(f"table[{i}, {j}] = {table[i, j]:.6g}, but the closed form "
                                 f"assumes the Panda's {value:.6g} there")
        geometry = cls(d1=float(table[0, 1]), d3=float(table[2, 1]), a3=float(table[3, 0]),
                       a4=float(table[4, 0]), d5=float(table[4, 1]), a6=float(table[6, 0]))
        if math.hypot(geometry.a3, geometry.d3) == 0 or math.hypot(geometry.a4,
                                                                   geometry.d5) == 0:
            raise ValueError(f"the upper arm or the forearm has zero length: {geometry}")
        return geometry

    @functools.cached_property
    def _elbow(self) -> tuple[float, float, float]:
        r""":math:`L_1^2 + L_2^2`, :math:`1 / (2 L_1 L_2)` and :math:`\varphi` of the elbow."""
        L1, L2 = math.hypot(self.a3, self.d3), math.hypot(self.a4, self.d5)
        phi = math.atan2(-self.d3, -self.a3) - math.atan2(self.d5, self.a4)
        return L1 * L1 + L2 * L2, 0.5 / (L1 * L2), phi


def _prepare(g: ArmGeometry, T_07: np.ndarray) -> tuple:
    """Constants of one pose for :func:`_solve`: Python floats, for scalar arithmetic."""
    (x7x, y7x, z7x, px), (x7y, y7y, z7y, py), (x7z, y7z, z7z, pz), _ = T_07.tolist()
    pz -= g.d1                                  # P = S -> O_7 in the world frame
    return (px * x7x + py * x7y + pz * x7z, px * y7x + py * y7y + pz * y7z,   # P in frame 7
            px * z7x + py * z7y + pz * z7z, x7x, x7y, x7z, y7x, y7y, y7z, z7x, z7y, z7z,
            px, py, pz, g.a3, g.d3, g.a4, g.d5, g.a6, *g._elbow)


def _solve(pose: tuple, q7: float, hi: list[float], out: list) -> None:
    """Append ``(branch, q)`` for each branch at ``q7`` with every ``q[j] <= hi[j]``.

    Angles are reported in ``[q_min[j], q_min[j] + 2 pi)``, q7 as given.
    """
    (a, b, cz, x7x, x7y, x7z, y7x, y7y, y7z, z7x, z7y, z7z, px, py, pz,
     a3, d3, a4, d5, a6, l_sum, l_prod, phi) = pose
    lo1, lo2, lo3, lo4, lo5, lo6, _ = _LO
    hi1, hi2, hi3, hi4, hi5, hi6, _ = hi
    c7, s7 = math.cos(q7), math.sin(q7)
    # S -> W in frame 6: x6 = c7 x7 - s7 y7, y6 = -z7, z6 = s7 x7 + c7 y7.
    dx, dz = c7 * a - s7 * b - a6, s7 * a + c7 * b
    r2 = dx * dx + dz * dz + cz * cz
    cos_beta = (l_sum - r2) * l_prod                  # law of cosines at the elbow
    if not -1.0 <= cos_beta <= 1.0 or r2 == 0.0:
        return                                        # W out of the elbow's reach
    beta = math.acos(cos_beta)
    rinv = 1.0 / math.sqrt(r2)
    wx, wy, wz = dx * rinv, -cz * rinv, dz * rinv     # u = SW / |SW| in frame 6
    rho2 = 1.0 - wz * wz
    if rho2 <= 0.0:
        return                                        # SW along axis 6: plane undetermined
    rho = math.sqrt(rho2)
    irho = 1.0 / rho
    world = None
    for elbow in (0, 1):
        q4 = lo4 + (phi + (-beta if elbow else beta) - lo4) % _TWO_PI
        if q4 > hi4:
            continue
        c4, s4 = math.cos(q4), math.sin(q4)
        # SW in frame 4 is (W_4 - S_4) / |SW|, S_4 = R_z(-q4) (-a3, -d3), W_4 = (a4, d5).
        ux = (a4 + a3 * c4 + d3 * s4) * rinv
        uy = (d5 - a3 * s4 + d3 * c4) * rinv
        if ux == 0.0:
            continue                                  # axis 5 along SW
        # y4 = uy u + ux m, m = the in-plane normal to u; y4 . z6 = 0 needs m . z6 = t rho.
        t = -uy / ux * wz * irho
        if not -1.0 <= t <= 1.0:
            continue                                  # no plane: axis 5 cannot be _|_ axis 6
        c = math.sqrt(1.0 - t * t)
        A, B = s4 * ux + c4 * uy, c4 * ux - s4 * uy   # z3 = A u + B m
        for plane in (0, 1):
            sc = -c if plane else c
            # m = t e1 + sc e2 and n = u x m (the plane's normal, z4), where
            # e1 = (z6 - wz u) / rho and e2 = u x z6 / rho; first in frame 6.
            q5 = math.atan2(ux * wz - uy * t * rho, -sc * rho)    # (x4 . z6, z4 . z6)
            if q5 < lo5:
                q5 += _TWO_PI
            if q5 > hi5:
                continue
            mx, my = (sc * wy - t * wz * wx) * irho, (-t * wz * wy - sc * wx) * irho
            q6 = math.atan2(uy * wx + ux * mx, uy * wy + ux * my)   # (y4 . x6, y4 . y6)
            if q6 < lo6:
                q6 += _TWO_PI
            if q6 > hi6:
                continue
            if world is None:                         # u, e1, e2 in the world frame
                x6x, x6y, x6z = c7 * x7x - s7 * y7x, c7 * x7y - s7 * y7y, c7 * x7z - s7 * y7z
                z6x, z6y, z6z = s7 * x7x + c7 * y7x, s7 * x7y + c7 * y7y, s7 * x7z + c7 * y7z
                uwx, uwy, uwz = ((px - a6 * x6x) * rinv, (py - a6 * x6y) * rinv,
                                 (pz - a6 * x6z) * rinv)
                e1x, e1y, e1z = ((z6x - wz * uwx) * irho, (z6y - wz * uwy) * irho,
                                 (z6z - wz * uwz) * irho)
                e2x, e2y, e2z = ((wx * z7x + wy * x6x) * irho, (wx * z7y + wy * x6y) * irho,
                                 (wx * z7z + wy * x6z) * irho)
                world = True
            Bt, Bs = B * t, B * sc
            Zx, Zy, Zz = A * uwx + Bt * e1x + Bs * e2x, A * uwy + Bt * e1y + Bs * e2y, \
                A * uwz + Bt * e1z + Bs * e2z
            q2 = math.atan2(math.hypot(Zx, Zy), Zz)
            if q2 > hi2 and -q2 < lo2:
                continue
            Nx, Ny = t * e2x - sc * e1x, t * e2y - sc * e1y
            if abs(Zx) + abs(Zy) > _SINGULAR:
                q1 = math.atan2(Zy, Zx)
                q3 = math.atan2(sc * e1z - t * e2z, Zy * Nx - Zx * Ny)
            else:                                     # q2 = 0: R_03 = R_z(q1 + q3)
                q1, q3 = 0.0, math.atan2(Nx * Zz, -Ny)
            branch = 4 * elbow + 2 * plane
            p1 = q1 + _TWO_PI if q1 < lo1 else q1
            p2 = q2 + _TWO_PI if q2 < lo2 else q2
            p3 = q3 + _TWO_PI if q3 < lo3 else q3
            if p1 <= hi1 and p2 <= hi2 and p3 <= hi3:
                out.append((branch, [p1, p2, p3, q4, q5, q6, q7]))
            # The other shoulder: (q1 + pi, -q2, q3 + pi).
            q1, q3 = q1 - math.copysign(math.pi, q1), q3 - math.copysign(math.pi, q3)
            p1 = q1 + _TWO_PI if q1 < lo1 else q1
            p2 = -q2 + _TWO_PI if -q2 < lo2 else -q2
            p3 = q3 + _TWO_PI if q3 < lo3 else q3
            if p1 <= hi1 and p2 <= hi2 and p3 <= hi3:
                out.append((branch + 1, [p1, p2, p3, q4, q5, q6, q7]))


def branches(geometry: ArmGeometry, T_07: np.ndarray, q7: float) -> np.ndarray:
    r"""Every closed-form solution for the pose of link 7 with joint 7 at ``q7``.

    Parameters
    ----------
    geometry : ArmGeometry
    T_07 : numpy.ndarray, shape (4, 4)
        Pose of ``panda_link7`` in the world frame, a rigid transform (not checked:
        :func:`pandalab.kinematics.ik_branches` validates it).
    q7 : float
        Joint 7 [rad], finite.

    Returns
    -------
    numpy.ndarray, shape (8, 7)
        Row ``branch`` (numbered as in the module's docstring) holds the joint angles
        [rad], each in ``[q_min, q_min + 2 pi)`` of its joint (so it is within the limits
        when it is at most ``q_max``), with ``q7`` as given; NaN where the branch does
        not exist.  The limits are not applied.
    """
    found: list = []
    _solve(_prepare(geometry, T_07), float(q7), _NO_LIMIT, found)
    Q = np.full((BRANCHES, robot.N_JOINTS), np.nan)
    for branch, q in found:
        Q[branch] = q
    return Q


def nearest(geometry: ArmGeometry, T_07: np.ndarray, q_branch: np.ndarray,
            q_goal: np.ndarray) -> np.ndarray | None:
    r"""A closed-form solution within the joint limits: on the branch nearest ``q_branch``,
    the one nearest ``q_goal``, of those at sampled values of :math:`q_7`.

    :math:`q_7` is sampled at :data:`Q7_SAMPLES` values evenly over its range and at
    ``q_branch[6]`` and ``q_goal[6]``; of the solutions within the limits, the one
    nearest ``q_branch`` (Euclidean distance in joint space) gives the branch.  Along
    that branch, over the consecutive samples where it stays within the limits, the
    one nearest ``q_goal`` is returned: nearest to within the sampling, for a branch
    can change fast with :math:`q_7` (near the values where it meets another), and a
    stretch within the limits narrower than the sampling can be missed.

    Parameters
    ----------
    geometry : ArmGeometry
    T_07 : numpy.ndarray, shape (4, 4)
        Pose of ``panda_link7`` in the world frame, a rigid transform (not checked).
    q_branch, q_goal : numpy.ndarray, shape (7,)
        Joint angles [rad] within the limits (not checked).

    Returns
    -------
    numpy.ndarray, shape (7,) or None
        Joint angles [rad] within ``robot.joint_limits()``, or None when no sample
        (nor as many again between them) has a solution within the limits.
    """
    pose = _prepare(geometry, T_07)
    lo7, hi7 = _LO[6], _HI[6]
    extra = {min(max(float(q_branch[6]), lo7), hi7), min(max(float(q_goal[6]), lo7), hi7)}
    samples = sorted({*_Q7_GRID, *extra})
    found: list = []
    for q7 in samples:
        _solve(pose, q7, _HI, found)
    if not found:                                     # a narrow stretch: sample between
        samples = _Q7_BETWEEN
        for q7 in samples:
            _solve(pose, q7, _HI, found)
    if not found:
        return None
    q_branch_list, goal = q_branch.tolist(), q_goal.tolist()
    distances = [math.dist(q, q_branch_list) for _, q in found]
    branch, q_best = found[distances.index(min(distances))]
    sample_of = {q7: k for k, q7 in enumerate(samples)}
    on_branch = {sample_of[q[6]]: q for b, q in found if b == branch}
    k = sample_of[q_best[6]]
    if q_goal is not q_branch and not np.array_equal(q_goal, q_branch):
        # Along the branch, the consecutive samples where it stays within the limits.
        first = last = k
        while first - 1 in on_branch:
            first -= 1
        while last + 1 in on_branch:
            last += 1
        k = min(range(first, last + 1), key=lambda i: math.dist(on_branch[i], goal))
    return np.array(on_branch[k])
