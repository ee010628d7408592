r"""Forward and inverse kinematics and Jacobians of the Panda from its modified DH parameters.

Franka describes the arm with Craig's *modified* Denavit-Hartenberg (MDH)
convention: frame :math:`i` sits on the axis of joint :math:`i` (its z axis *is*
the joint axis) and is reached from frame :math:`i-1` by

.. math::

    {}^{i-1}T_i = \mathrm{Rot}_x(\alpha_{i-1})\,\mathrm{Trans}_x(a_{i-1})\,
                  \mathrm{Rot}_z(\theta_i)\,\mathrm{Trans}_z(d_i),

with :math:`\theta_i = q_i` for the seven revolute joints.  These frames are
exactly the URDF link frames ``panda_link1`` .. ``panda_link7``; fixed rows add
the flange (``panda_link8``), the hand and the grasp point between the fingertips
(``panda_grasptarget``).  All poses are in the world frame, which is the base
frame of the arm (the robot is loaded at the origin).

Two evaluations of one chain
----------------------------
:func:`mdh_transform` and :func:`link_poses` are the chain as the book derives
it, a product of the table's rows in numpy. :func:`fk`, :func:`jacobian`,
:func:`jacobian_dot` and :func:`ik`, which control loops call thousands of times
a second, evaluate the same frames with Pinocchio (:mod:`pandalab.rigid_body`)
from the URDF, whose joint origins are the table's rows; the two agree to
rounding (``tests/test_kinematics.py``).

Frames
------
``"link1"`` .. ``"link7"``, ``"flange"``, ``"hand"``, ``"grasp"`` (the default
of :func:`fk`, :func:`jacobian` and :func:`jacobian_dot`) and ``"camera"``
(the eye-in-hand camera, ``hand @ robot.T_HAND_CAMERA``).

Inverse kinematics
------------------
:func:`ik` solves for a full pose (position and orientation) within the joint
limits: by damped least squares from a first guess, with a posture term in the null
space and random restarts, and, for the frames fixed to link 7, in closed form with
joint 7 as the free parameter (:mod:`pandalab.analytic_ik`, from the lengths of
``MDH_TABLE``); :func:`ik_branches` lists the closed form's solutions for one value
of joint 7; :func:`check_pose` validates a homogeneous transform.

Units: metres and radians throughout.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from pandalab import analytic_ik, rigid_body, robot
from pandalab._checks import (
    Bounds,
    as_bounded_vector,
    as_count,
    as_float_in,
    as_positive,
    as_rng,
    as_seed,
    as_vector,
)
from pandalab._linalg import spd_solve
from pandalab.errors import IKError

# --------------------------------------------------------------------------- #
# Modified DH table of the Panda, Franka Control Interface documentation,
# "Robot and interface specifications -> Denavit-Hartenberg parameters"
# (https://frankaemika.github.io/docs/control_parameters.html).  Each row gives
# the step from the previous frame: a_{i-1} [m], d_i [m], alpha_{i-1} [rad] and
# the constant part of theta_i [rad].  The joint origins of the URDF match row
# by row (e.g. joint3: rpy = (pi/2, 0, 0), xyz = (0, -0.316, 0) is
# Rot_x(pi/2) Trans_z(0.316)); a test checks the result against PyBullet.
# --------------------------------------------------------------------------- #
_PI_2 = np.pi / 2
MDH_TABLE = np.array([
    # a [m]    d [m]               alpha [rad]  theta offset [rad]
    [0.0,      0.333,              0.0,         0.0],          # joint 1 -> panda_link1
    [0.0,      0.0,                -_PI_2,      0.0],          # joint 2 -> panda_link2
    [0.0,      0.316,              _PI_2,       0.0],          # joint 3 -> panda_link3
    [0.0825,   0.0,                _PI_2,       0.0],          # joint 4 -> panda_link4
    [-0.0825,  0.384,              -_PI_2,      0.0],          # joint 5 -> panda_link5
    [0.0,      0.0,                _PI_2,       0.0],          # joint 6 -> panda_link6
    [0.088,    0.0,                _PI_2,       0.0],          # joint 7 -> panda_link7
    [0.0,      0.107,              0.0,         0.0],          # fixed: flange (panda_link8)
    [0.0,      0.0,                0.0,         -np.pi / 4],   # fixed: panda_hand, -45 deg
    [0.0,      robot.GRASP_OFFSET, 0.0,         0.0],          # fixed: grasp point
])
r"""Rows ``(a, d, alpha, theta_offset)`` in the column order of Franka's table
(:func:`mdh_transform` takes them in the order of the product instead); rows 0-6
are the revolute joints with :math:`\theta_i = q_i + \text{offset}_i`, rows 7-9
are fixed: flange, hand and grasp point."""
MDH_TABLE.setflags(write=False)

LINK_FRAMES = ("link1", "link2", "link3", "link4", "link5", "link6", "link7",
               "flange", "hand", "grasp")
"""Frames returned by :func:`link_poses`, in order (one per row of ``MDH_TABLE``)."""
FRAMES = (*LINK_FRAMES, "camera")
"""Every frame name accepted by :func:`fk`, :func:`jacobian` and :func:`jacobian_dot`."""

# Precomputed columns so that the chain is a handful of vector operations.
_A, _D, _ALPHA, _THETA0 = MDH_TABLE.T
_CA, _SA = np.cos(_ALPHA), np.sin(_ALPHA)
_N_ROWS = len(MDH_TABLE)
_LIMITS = robot.joint_limits()


def mdh_transform(a: float, alpha: float, d: float, theta: float) -> np.ndarray:
    r"""One step of Craig's modified DH convention.

    .. math::

        T = \mathrm{Rot}_x(\alpha)\,\mathrm{Trans}_x(a)\,\mathrm{Rot}_z(\theta)\,
            \mathrm{Trans}_z(d)
          = \begin{bmatrix}
              c_\theta & -s_\theta & 0 & a \\
              s_\theta c_\alpha & c_\theta c_\alpha & -s_\alpha & -s_\alpha d \\
              s_\theta s_\alpha & c_\theta s_\alpha & c_\alpha & c_\alpha d \\
              0 & 0 & 0 & 1
            \end{bmatrix}

    Parameters
    ----------
    a, d : float
        Link length along the previous x and offset along the new z [m].
    alpha, theta : float
        Twist about the previous x and joint angle about the new z [rad].

    Returns
    -------
    numpy.ndarray, shape (4, 4)
        Pose of frame :math:`i` in frame :math:`i-1`.

    Examples
    --------
    >>> mdh_transform(0.0825, np.pi / 2, 0.0, 0.0).round(4)[:3]
    array([[ 1.    , -0.    ,  0.    ,  0.0825],
           [ 0.    ,  0.    , -1.    , -0.    ],
           [ 0.    ,  1.    ,  0.    ,  0.    ]])
    """
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array([
        [ct, -st, 0.0, a],
        [st * ca, ct * ca, -sa, -sa * d],
        [st * sa, ct * sa, ca, ca * d],
        [0.0, 0.0, 0.0, 1.0],
    ])


# The theta-independent entries of every row of MDH_TABLE, filled in once.
_MDH_CONST = np.zeros((_N_ROWS, 4, 4))
_MDH_CONST[:, 0, 3] = _A
_MDH_CONST[:, 1, 2], _MDH_CONST[:, 1, 3] = -_SA, -_SA * _D
_MDH_CONST[:, 2, 2], _MDH_CONST[:, 2, 3] = _CA, _CA * _D
_MDH_CONST[:, 3, 3] = 1.0
_CA_SA = np.stack([_CA, _SA], axis=1)


def _mdh_steps(theta: np.ndarray) -> np.ndarray:
    """:func:`mdh_transform` of every row of MDH_TABLE at once, shape (10, 4, 4)."""
    ct, st = np.cos(theta), np.sin(theta)
    T = _MDH_CONST.copy()
    T[:, 0, 0], T[:, 0, 1] = ct, -st
    T[:, 1:3, 0] = st[:, None] * _CA_SA      # (s_theta c_alpha, s_theta s_alpha)
    T[:, 1:3, 1] = ct[:, None] * _CA_SA      # (c_theta c_alpha, c_theta s_alpha)
    return T


_JOINT_ANGLES = Bounds(_LIMITS.q_min, _LIMITS.q_max, "rad", tol=1e-9)

# The chain in Pinocchio, and one workspace for it (the functions below are not
# meant to be called from several threads at once).
_MODEL = rigid_body.arm_model()
_DATA = _MODEL.createData()
_FRAME_IDS = {frame: rigid_body.frame_id(_MODEL, frame) for frame in FRAMES}
_WORLD = pin.LOCAL_WORLD_ALIGNED     # Jacobians at the frame's origin, world axes


def _check_q(q, name: str = "q") -> np.ndarray:
    """Validate a joint vector once, at the public boundary."""
    return _JOINT_ANGLES(q, name)


def _frame_id(frame: str) -> int:
    """Pinocchio's index of one of ``FRAMES``, or ValueError."""
    index = _FRAME_IDS.get(frame) if isinstance(frame, str) else None
    if index is None:
        raise ValueError(f"unknown frame {frame!r}; valid frames are {', '.join(FRAMES)}")
    return index


def _placement(q: np.ndarray, index: int) -> np.ndarray:
    """World pose (4, 4) of frame ``index`` at a validated ``q``."""
    pin.forwardKinematics(_MODEL, _DATA, q)
    return pin.updateFramePlacement(_MODEL, _DATA, index).homogeneous


def _placement_and_jacobian(q: np.ndarray, index: int) -> tuple[np.ndarray, np.ndarray]:
    """World pose (4, 4) and geometric Jacobian (6, 7) of frame ``index``."""
    pin.computeJointJacobians(_MODEL, _DATA, q)
    T = pin.updateFramePlacement(_MODEL, _DATA, index).homogeneous
    return T, pin.getFrameJacobian(_MODEL, _DATA, index, _WORLD)


def _chain(q: np.ndarray) -> np.ndarray:
    """World poses of ``LINK_FRAMES`` for a validated ``q``, shape (10, 4, 4)."""
    theta = _THETA0.copy()
    theta[: robot.N_JOINTS] += q
    steps = _mdh_steps(theta)
    poses = np.empty_like(steps)
    poses[0] = steps[0]                       # the base frame is the world frame
    for i in range(1, _N_ROWS):               # 0T_i = 0T_{i-1} (i-1)T_i
        np.dot(poses[i - 1], steps[i], out=poses[i])   # dot: half the overhead of @
    return poses


def link_poses(q) -> np.ndarray:
    r"""World poses of every URDF link frame of the arm.

    .. math:: {}^0T_k = \prod_{i=1}^{k} {}^{i-1}T_i

    Parameters
    ----------
    q : array_like, shape (7,)
        Joint angles [rad], within ``robot.joint_limits()``.

    Returns
    -------
    numpy.ndarray, shape (10, 4, 4)
        ``poses[k]`` is the pose of ``LINK_FRAMES[k]``: ``panda_link1`` ..
        ``panda_link7`` (k = 0..6), the flange ``panda_link8`` (7), ``panda_hand``
        (8) and ``panda_grasptarget`` (9).  Units: m.
    """
    return _chain(_check_q(q))


def fk(q, frame: str = "grasp") -> np.ndarray:
    r"""Forward kinematics: pose of ``frame`` in the world frame.

    Parameters
    ----------
    q : array_like, shape (7,)
        Joint angles [rad], within ``robot.joint_limits()``.
    frame : str
        One of ``FRAMES``; the default is the grasp point between the fingertips.

    Returns
    -------
    numpy.ndarray, shape (4, 4)
        Homogeneous transform :math:`{}^0T_\text{frame}` (rotation, position [m]).

    Examples
    --------
    In the ready pose the grasp point is 0.31 m in front of the base, 0.49 m up
    (y = 0), and the hand's approach axis z points straight down:

    >>> from pandalab.robot import Q_READY
    >>> T = fk(Q_READY)
    >>> print(f"x = {T[0, 3]:.4f} m, y = {abs(T[1, 3]):.4f} m, z = {T[2, 3]:.4f} m")
    x = 0.3069 m, y = 0.0000 m, z = 0.4853 m
    >>> bool(np.allclose(T[:3, 2], [0.0, 0.0, -1.0]))
    True
    """
    index = _frame_id(frame)
    return _placement(_check_q(q), index)


def jacobian(q, frame: str = "grasp") -> np.ndarray:
    r"""Geometric Jacobian of ``frame`` in the world frame.

    For revolute joints with world axis :math:`z_i` through the point :math:`o_i`
    and the frame origin :math:`p`,

    .. math::

        J_i = \begin{bmatrix} z_i \times (p - o_i) \\ z_i \end{bmatrix},
        \qquad
        \begin{bmatrix} v \\ \omega \end{bmatrix} = J(q)\,\dot q ,

    and :math:`J_i = 0` for joints beyond the frame's link.

    Parameters
    ----------
    q : array_like, shape (7,)
        Joint angles [rad].
    frame : str
        One of ``FRAMES`` (default ``"grasp"``).

    Returns
    -------
    numpy.ndarray, shape (6, 7)
        Linear rows first ([m/rad]), then angular rows ([rad/rad]).
    """
    index = _frame_id(frame)
    return pin.computeFrameJacobian(_MODEL, _DATA, _check_q(q), index, _WORLD)


def jacobian_dot(q, dq, frame: str = "grasp") -> np.ndarray:
    r"""Time derivative :math:`\dot J(q, \dot q)` of :func:`jacobian` along ``dq``.

    Differentiating each column, with :math:`\omega_i = \sum_{j \le i} z_j \dot q_j`
    the angular velocity of link :math:`i`, :math:`\dot z_i = \omega_i \times z_i`
    and the point velocities :math:`v_p = J_v \dot q`,
    :math:`v_{o_i} = \sum_{j < i} z_j \times (o_i - o_j)\,\dot q_j`:

    .. math::

        \dot J_i = \begin{bmatrix}
            \dot z_i \times (p - o_i) + z_i \times (v_p - v_{o_i}) \\ \dot z_i
        \end{bmatrix}

    so that :math:`\dot v = J \ddot q + \dot J \dot q` (e.g. for the payload
    regressor).

    Parameters
    ----------
    q, dq : array_like, shape (7,)
        Joint angles [rad] and velocities [rad/s], each ``|dq[j]| <= 1e6``.
    frame : str
        One of ``FRAMES`` (default ``"grasp"``).

    Returns
    -------
    numpy.ndarray, shape (6, 7)
        Linear rows first ([m/(rad s)]), then angular rows ([1/s]).
    """
    return jacobian_and_derivative(q, dq, frame)[1]


def jacobian_and_derivative(q, dq, frame: str = "grasp") -> tuple[np.ndarray, np.ndarray]:
    """:func:`jacobian` and :func:`jacobian_dot` from one pass over the chain.

    For loops that need both (the payload regressor at 1 kHz).

    Returns
    -------
    J, dJ : numpy.ndarray, shape (6, 7) each
    """
    index = _frame_id(frame)
    q = _check_q(q)
    dq = as_bounded_vector(dq, "dq", robot.N_JOINTS, unit="rad/s")
    pin.computeJointJacobiansTimeVariation(_MODEL, _DATA, q, dq)
    pin.updateFramePlacement(_MODEL, _DATA, index)
    return (pin.getFrameJacobian(_MODEL, _DATA, index, _WORLD),
            pin.getFrameJacobianTimeVariation(_MODEL, _DATA, index, _WORLD))


# --------------------------------------------------------------------------- #
# Pose helpers
# --------------------------------------------------------------------------- #

def rotation_vector(R) -> np.ndarray:
    r"""Rotation vector :math:`\theta u` of a rotation matrix, :math:`0 \le \theta \le \pi`.

    From Rodrigues' formula
    :math:`R = \cos\theta\, I + \sin\theta\, [u]_\times + (1 - \cos\theta)\, u u^T`:
    the skew part gives :math:`\sin\theta\, u`, the trace :math:`\cos\theta`.
    Near :math:`\theta = \pi` the skew part vanishes, so the axis is read from the
    symmetric part :math:`(R + R^T)/2 - \cos\theta\, I = (1 - \cos\theta)\, u u^T`.

    Parameters
    ----------
    R : array_like, shape (3, 3)
        Rotation matrix: finite, orthonormal and of determinant +1 to 1e-6, or
        ValueError.

    Returns
    -------
    numpy.ndarray, shape (3,)
        :math:`\theta u` [rad].

    Examples
    --------
    >>> rotation_vector(np.diag([1.0, -1.0, -1.0])).round(6)   # pi about x
    array([3.141593, 0.      , 0.      ])
    """
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"R must have shape (3, 3), got {R.shape}")
    if not np.isfinite(R).all():
        i, j = np.argwhere(~np.isfinite(R))[0]
        raise ValueError(f"R[{i}, {j}] = {R[i, j]} is not finite")
    _check_rotation(R, "R")
    return _rotation_vector(R)


def _rotation_vector(R: np.ndarray) -> np.ndarray:
    """:func:`rotation_vector` of a (3, 3) float array, in scalar arithmetic.

    IK evaluates it every iteration: on nine Python floats numpy's per-call overhead
    is avoided.
    """
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    # vee((R - R^T) / 2) = sin(theta) u
    x, y, z = 0.5 * (r21 - r12), 0.5 * (r02 - r20), 0.5 * (r10 - r01)
    s = math.sqrt(x * x + y * y + z * z)
    c = min(max((r00 + r11 + r22 - 1.0) / 2.0, -1.0), 1.0)
    theta = math.atan2(s, c)
    if c > -0.5:   # theta < 120 deg: sin(theta) is large enough to divide by
        # theta / sin(theta) -> 1 as theta -> 0; atan2 keeps the ratio exact for tiny s.
        k = theta / s if s > 0.0 else 1.0
        return np.array([k * x, k * y, k * z])
    B = 0.5 * (R + R.T) - c * np.eye(3)            # (1 - c) u u^T
    i = int(np.argmax(np.diag(B)))
    u = B[:, i] / np.linalg.norm(B[:, i])
    if u @ (x, y, z) < 0:                           # sign from sin(theta) u
        u = -u
    return theta * u


def pose_error(T_current, T_target) -> np.ndarray:
    r"""Error that takes ``T_current`` to ``T_target``, in the world frame.

    .. math::

        e = \begin{bmatrix} p_t - p_c \\ \mathrm{rotvec}(R_t R_c^T) \end{bmatrix}

    Parameters
    ----------
    T_current, T_target : array_like, shape (4, 4)
        Homogeneous poses in the world frame.

    Returns
    -------
    numpy.ndarray, shape (6,)
        Position error [m], then orientation error as a rotation vector [rad].
    """
    return _pose_error(_as_pose(T_current, "T_current"), _as_pose(T_target, "T_target"))


def _pose_error(Tc: np.ndarray, Tt: np.ndarray) -> np.ndarray:
    """:func:`pose_error` of (4, 4) float arrays."""
    e = np.empty(6)
    e[:3] = Tt[:3, 3] - Tc[:3, 3]
    e[3:] = _rotation_vector(Tt[:3, :3] @ Tc[:3, :3].T)
    return e


def _as_pose(T, name: str) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"{name} must have shape (4, 4), got {T.shape}")
    return T


def quat_xyzw_to_matrix(quat) -> np.ndarray:
    r"""Rotation matrix of a quaternion in PyBullet's order ``(x, y, z, w)``.

    .. math::

        R = (w^2 - v^T v)\, I + 2\, v v^T + 2 w\, [v]_\times,
        \qquad v = (x, y, z)

    The quaternion is normalised first (PyBullet's are single precision).

    Examples
    --------
    >>> quat_xyzw_to_matrix([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)]).round(6)
    array([[ 0., -1.,  0.],
           [ 1.,  0.,  0.],
           [ 0.,  0.,  1.]])
    """
    quat = as_vector(quat, "quat", 4)
    largest = np.abs(quat).max()
    if largest < 1e-6:
        raise ValueError(f"quat = {quat} has (near) zero norm")
    quat = quat / largest            # the same rotation, and a norm that cannot overflow
    x, y, z, w = quat / np.linalg.norm(quat)
    v = np.array([x, y, z])
    skew = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return (w * w - v @ v) * np.eye(3) + 2.0 * np.outer(v, v) + 2.0 * w * skew


# --------------------------------------------------------------------------- #
# Inverse kinematics
# --------------------------------------------------------------------------- #

Q_MIDDLE = (_LIMITS.q_min + _LIMITS.q_max) / 2
"""Middle of the joint ranges [rad], the default posture and first guess of :func:`ik`."""
Q_MIDDLE.setflags(write=False)

_POSE_TOL = 1e-6          # accepted deviation of T_target from a rigid transform
# Damping lambda = mu E + _LAMBDA_BIAS [m^2 = rad^2]: the floor only keeps the system
# regular; larger floors slow the convergence to poses at the reach boundary, where
# the Jacobian is nearly singular.
_LAMBDA_BIAS = 1e-8
_MU_UP, _MU_DOWN, _MU_MIN, _MU_MAX = 4.0, 0.5, 1e-3, 1e6   # mu after reject/accept, bounds
_EPS_NULL = 1e-4          # damping of the null-space projector [m^2 = rad^2]
_POSTURE_PROGRESS = 0.5   # a step with the posture term must at least halve E
# A descent has stalled when E has not halved in 8 iterations while above 1e-6
# (|e| ~ 1.4 mm): below that it is slow, not stuck (a pose at the reach boundary).
_STALL_WINDOW, _STALL_RATIO, _STALL_ENERGY = 8, 0.5, 1e-6
# Odd restarts start in the middle half of each joint range: descents from there
# succeed half as often again as from anywhere (they are rarely pinned against a
# limit); even ones use the whole range, for poses reachable only near the limits.
_RESTART_LOW = _LIMITS.q_min + 0.25 * (_LIMITS.q_max - _LIMITS.q_min)
_RESTART_HIGH = _LIMITS.q_max - 0.25 * (_LIMITS.q_max - _LIMITS.q_min)

# The closed form (analytic_ik) solves for the pose of link 7: the frames fixed to it,
# each with (7T_frame)^-1 from the table's fixed rows, so that 0T_7 = 0T_frame (7T_frame)^-1.
_ARM = analytic_ik.ArmGeometry.from_mdh(MDH_TABLE)
_T_7 = {"link7": np.eye(4)}
for _frame, (_a, _d, _alpha, _theta) in zip(("flange", "hand", "grasp"), MDH_TABLE[7:],
                                            strict=True):
    _T_7[_frame] = _T_7[LINK_FRAMES[LINK_FRAMES.index(_frame) - 1]] @ mdh_transform(
        _a, _alpha, _d, _theta)
_T_7["camera"] = _T_7["hand"] @ robot.T_HAND_CAMERA
_FROM_LINK7 = {frame: np.linalg.inv(T) for frame, T in _T_7.items()}
LINK7_FRAMES = tuple(_FROM_LINK7)
"""Frames fixed to link 7, which :func:`ik` and :func:`ik_branches` solve in closed form."""


def check_pose(T, name: str = "T") -> np.ndarray:
    """Return ``T`` as a float (4, 4) rigid transform or raise ValueError saying why.

    Checks the shape, finiteness, the last row ``[0, 0, 0, 1]`` and that the rotation
    block is orthonormal with determinant +1, each to 1e-6.

    Examples
    --------
    >>> check_pose(np.diag([1.0, 1.0, -1.0, 1.0]), "T_target")
    Traceback (most recent call last):
    ...
    ValueError: T_target[:3, :3] has determinant -1.000000, expected +1 (a reflection)
    """
    if (type(T) is np.ndarray and T.shape == (4, 4) and T.dtype == np.float64
            and _is_rigid(T.tolist())):
        return T
    T = _as_pose(T, name)
    if not np.isfinite(T).all():
        i, j = np.argwhere(~np.isfinite(T))[0]
        raise ValueError(f"{name}[{i}, {j}] = {T[i, j]} is not finite")
    if np.abs(T[3] - (0.0, 0.0, 0.0, 1.0)).max() > _POSE_TOL:
        raise ValueError(f"{name} must have the last row [0, 0, 0, 1], got {T[3]}")
    _check_rotation(T[:3, :3], f"{name}[:3, :3]")
    return T


def _is_rigid(rows: list[list[float]]) -> bool:
    """Fast path of :func:`check_pose`, in scalar arithmetic: True only if the slow path
    would accept the pose (its tolerance is 0.9 of the slow path's, which decides the rest)."""
    (r00, r01, r02, x), (r10, r11, r12, y), (r20, r21, r22, z), (a, b, c, d) = rows
    tol = 0.9 * _POSE_TOL
    # The sum is finite only if every entry is (a huge one may overflow: the slow path).
    if not (math.isfinite(r00 + r01 + r02 + x + r10 + r11 + r12 + y + r20 + r21 + r22 + z
                          + a + b + c + d)
            and abs(a) <= tol and abs(b) <= tol and abs(c) <= tol and abs(d - 1.0) <= tol):
        return False
    # R^T R - I, column by column, and det R.
    gram = (r00 * r00 + r10 * r10 + r20 * r20 - 1.0, r01 * r01 + r11 * r11 + r21 * r21 - 1.0,
            r02 * r02 + r12 * r12 + r22 * r22 - 1.0, r00 * r01 + r10 * r11 + r20 * r21,
            r00 * r02 + r10 * r12 + r20 * r22, r01 * r02 + r11 * r12 + r21 * r22)
    det = (r00 * (r11 * r22 - r12 * r21) - r01 * (r10 * r22 - r12 * r20)
           + r02 * (r10 * r21 - r11 * r20))
    return max(map(abs, gram)) <= tol and abs(det - 1.0) <= tol


def _check_rotation(R: np.ndarray, name: str) -> None:
    """ValueError unless the finite (3, 3) ``R`` is orthonormal with determinant +1, to 1e-6."""
    with np.errstate(over="ignore", invalid="ignore"):  # a huge R: inf or NaN, refused
        deviation = np.abs(R.T @ R - np.eye(3)).max()
    if not deviation <= _POSE_TOL:
        raise ValueError(f"{name} is not orthonormal: max |R^T R - I| = "
                         f"{deviation:.2e} > {_POSE_TOL:.0e}")
    det = np.linalg.det(R)
    if abs(det - 1.0) > _POSE_TOL:
        raise ValueError(f"{name} has determinant {det:.6f}, expected +1 (a reflection)")


def _energy(e: np.ndarray) -> float:
    """E = e^T e / 2: metres and radians weigh alike (1 rad ~ 1 m, the arm's reach)."""
    return 0.5 * float(e @ e)


def _converged(e: np.ndarray, tol_position: float, tol_orientation: float) -> bool:
    return bool(e[:3] @ e[:3] <= tol_position**2 and e[3:] @ e[3:] <= tol_orientation**2)


def _within(T: np.ndarray, T_target: np.ndarray, tol_position: float,
            tol_orientation: float) -> bool:
    r""":func:`_converged` for two poses, in scalar arithmetic: the position error and the
    angle of :math:`R_t R^T`, :math:`\theta = 2 \arcsin(\|R_t - R\|_F / \sqrt 8)`."""
    (r00, r01, r02, x), (r10, r11, r12, y), (r20, r21, r22, z) = (T[:3] - T_target[:3]).tolist()
    frobenius = math.sqrt(r00 * r00 + r01 * r01 + r02 * r02 + r10 * r10 + r11 * r11
                          + r12 * r12 + r20 * r20 + r21 * r21 + r22 * r22)
    return (x * x + y * y + z * z <= tol_position**2
            and 2.0 * math.asin(min(frobenius / math.sqrt(8.0), 1.0)) <= tol_orientation)


def _lm_step(J: np.ndarray, e: np.ndarray, lam: float,
             d_posture: np.ndarray | None) -> np.ndarray:
    r"""Damped step towards the pose plus the posture step in the null space of J.

    .. math::

        \Delta q = (J^T J + \lambda I)^{-1} J^T e
                 + \epsilon (J^T J + \epsilon I)^{-1} \Delta q_p

    The second term is the damped null-space projection
    :math:`(I - (J^T J + \epsilon I)^{-1} J^T J)\,\Delta q_p`; a small fixed
    :math:`\epsilon` keeps it a projection however large the task damping is.
    """
    JtJ = J.T @ J
    diagonal = slice(None, None, J.shape[1] + 1)        # of the flattened n x n matrix
    A = JtJ.copy()
    A.flat[diagonal] += lam
    dq = spd_solve(A, J.T @ e)
    if d_posture is not None:
        JtJ.flat[diagonal] += _EPS_NULL
        dq += _EPS_NULL * spd_solve(JtJ, d_posture)
    return dq


def _free_joints(q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """Joints not pressed against a limit by ``dq``, shape (7,) bool."""
    return ~(((q <= _LIMITS.q_min) & (dq < 0.0)) | ((q >= _LIMITS.q_max) & (dq > 0.0)))


def _limited_step(J: np.ndarray, e: np.ndarray, lam: float, q: np.ndarray,
                  d_posture: np.ndarray | None) -> np.ndarray:
    """:func:`_lm_step`, re-solved without the joints that it pushes into a limit
    (clamping alone would lose their share of the step and stall at the limit)."""
    dq = _lm_step(J, e, lam, d_posture)
    free = _free_joints(q, dq)
    if not free.all():
        dq = np.zeros(robot.N_JOINTS)
        dq[free] = _lm_step(J[:, free], e, lam, None if d_posture is None else d_posture[free])
    return dq


def _lm_descent(T_target: np.ndarray, q: np.ndarray, index: int, posture: np.ndarray,
                posture_gain: float, tols: tuple[float, float], max_iterations: int):
    """One Levenberg-Marquardt descent from ``q``: (q, e, converged)."""
    T, J = _placement_and_jacobian(q, index)
    e = _pose_error(T, T_target)
    E = _energy(e)
    mu, with_posture, history = 1.0, posture_gain > 0.0, [E]
    for _ in range(max_iterations):
        if _converged(e, *tols):
            return q, e, True
        # Sugihara's damping: large far from the target (gradient-like steps), small
        # near it (Gauss-Newton, quadratic convergence); mu adapts on accept/reject.
        lam = mu * E + _LAMBDA_BIAS
        d_posture = posture_gain * (posture - q) if with_posture else None
        q_new = np.clip(q + _limited_step(J, e, lam, q, d_posture),
                        _LIMITS.q_min, _LIMITS.q_max)
        T, J_new = _placement_and_jacobian(q_new, index)
        e_new = _pose_error(T, T_target)
        E_new = _energy(e_new)
        if E_new < (_POSTURE_PROGRESS if with_posture else 1.0) * E:
            q, e, E, J = q_new, e_new, E_new, J_new
            mu = max(mu * _MU_DOWN, _MU_MIN)
        elif with_posture:
            # The null-space step moves the hand at second order; once that is what
            # limits the progress, the posture has done its part for this descent.
            with_posture = False
        else:
            mu *= _MU_UP
        history.append(E)
        stalled = (len(history) > _STALL_WINDOW and E > _STALL_ENERGY
                   and E > _STALL_RATIO * history[-1 - _STALL_WINDOW])
        if stalled or mu > _MU_MAX:
            break
    return q, e, _converged(e, *tols)


def ik(T_target, q0=None, *, frame: str = "grasp", rng=None, max_restarts: int = 50,
       max_iterations: int = 100, tol_position: float = 1e-5, tol_orientation: float = 1e-4,
       posture=None, posture_gain: float = 0.3) -> np.ndarray:
    r"""Inverse kinematics: joint angles that put ``frame`` at the pose ``T_target``.

    *Order.* Given ``q0``, a descent (below) starts from it, which stays on the branch
    of ``q0``.  Without ``q0``, or when that descent fails, a frame fixed to link 7
    (:data:`LINK7_FRAMES`) is solved in closed form; then descents start from random
    configurations.

    *Closed form.* The pose of link 7 is solved with joint 7 as the free parameter
    (:func:`pandalab.analytic_ik.nearest`): of the solutions within the limits at
    :math:`q_7` sampled over its range, the one nearest ``q0`` (or ``posture``) picks
    the branch (elbow, arm plane and shoulder, :func:`ik_branches`), and along that
    branch the sampled solution nearest ``posture`` (nearest ``q0`` when
    ``posture_gain`` is 0) is taken.  It is checked with the forward kinematics; one
    that misses the tolerances (near a singularity) is polished by a descent.

    *Descent.* Levenberg-Marquardt (damped least squares) on the full pose error
    :math:`e(q) = \mathrm{pose\_error}(T(q), T_\text{target})` (world frame, position
    [m] and rotation vector [rad], weighted alike), with a posture term in the null
    space of the Jacobian :math:`J` and every iterate clamped into the joint limits:

    .. math::

        \Delta q = (J^T J + \lambda I)^{-1} J^T e
                 + \epsilon (J^T J + \epsilon I)^{-1}\, k_p (q_p - q),

        \lambda = \mu E + \lambda_0, \quad E = \tfrac12 e^T e .

    *Damping.* :math:`\lambda` grows with the error (Sugihara 2011): gradient-like
    steps far from the target, Gauss-Newton steps (quadratic convergence) near it.
    A step that does not lower :math:`E` is rejected and retried with :math:`4\mu`;
    an accepted one halves :math:`\mu`.

    *Posture.* :math:`\epsilon (J^T J + \epsilon I)^{-1} = I - (J^T J + \epsilon I)^{-1}
    J^T J` projects onto the null space of :math:`J`: seven joints for six pose
    coordinates leave one self-motion (the elbow swinging about the shoulder-wrist
    line), which the term uses to move towards ``posture``.  A step with it must halve
    :math:`E`; the first time one does not, the term is dropped for the rest of the
    descent (its second-order motion of the hand would otherwise slow the final
    convergence).

    *Limits.* Joints at a limit that a step would push further out are frozen and
    the step re-solved without them.

    *Restarts.* A descent that stalls (:math:`E` not halved in 8 iterations, a local
    minimum, usually against a limit) is followed by one from a random configuration
    drawn with ``rng``: alternately from the middle half of each joint range and from
    the whole range.  The least-error configuration of all descents is reported when
    none converges.

    Parameters
    ----------
    T_target : array_like, shape (4, 4)
        Desired pose of ``frame`` in the world frame (rotation, position [m]).
    q0 : array_like, shape (7,), optional
        First guess [rad], within the limits: the first descent starts from it, and it
        picks the closed form's branch.  Default none: the closed form first, its branch
        picked by ``posture``, and the first descent from ``posture``.
    frame : str
        One of ``FRAMES`` (default ``"grasp"``).
    rng : numpy.random.Generator or int, optional
        Source of the descents' restart configurations.  The default is the fixed seed
        0, so that ``ik`` is a deterministic function of its arguments.
    max_restarts : int
        Random restarts after the first descent, in [0, 10000].
    max_iterations : int
        Iterations per descent, in [1, 100000].
    tol_position, tol_orientation : float
        Success when :math:`\|e_p\| \le` ``tol_position`` [m] and
        :math:`\|e_\omega\| \le` ``tol_orientation`` [rad].
    posture : array_like, shape (7,), optional
        Preferred configuration :math:`q_p` [rad]; default ``Q_MIDDLE``, the middle of
        the joint ranges (the classic choice: it keeps the joints away from their limits).
    posture_gain : float
        :math:`k_p \in [0, 1]`, fraction of the way to ``posture`` asked per descent
        iteration; 0 disables the posture term, and the closed form then stays nearest
        ``q0``.

    Returns
    -------
    numpy.ndarray, shape (7,)
        Joint angles [rad], within ``robot.joint_limits()``.

    Raises
    ------
    IKError
        No descent met the tolerances (e.g. the pose is out of reach); ``residual`` is
        the norm of the best pose error reached [m and rad combined].
    ValueError
        ``T_target`` is not a rigid transform, or another argument is invalid.

    Notes
    -----
    Without ``q0``, a pose of a link-7 frame that the closed form solves at a sampled
    :math:`q_7` needs no descent, and ``rng``, ``max_restarts`` and ``max_iterations``
    play no part; an unreachable pose costs all 51 descents
    (``benchmarks/bench_ik.py`` times both).

    Examples
    --------
    >>> from pandalab.robot import Q_READY
    >>> T = fk(Q_READY)
    >>> T[:3, 3] += [0.1, 0.2, -0.1]     # 10 cm forward, 20 cm left, 10 cm down
    >>> q = ik(T, Q_READY)               # a descent from the ready pose
    >>> bool(np.linalg.norm(fk(q)[:3, 3] - T[:3, 3]) < 1e-5)
    True
    >>> q = ik(T)                        # the closed form: exact to rounding
    >>> bool(np.abs(fk(q) - T).max() < 1e-12)
    True
    """
    T_target = check_pose(T_target, "T_target")
    index = _frame_id(frame)
    posture = Q_MIDDLE if posture is None else _check_q(posture, "posture")
    q_first = posture if q0 is None else _check_q(q0, "q0")
    # Clamped: the limits accept rounding of 1e-9 rad, the iterates none.
    q = np.clip(q_first, _LIMITS.q_min, _LIMITS.q_max)
    tols = (as_positive(tol_position, "tol_position"),
            as_positive(tol_orientation, "tol_orientation"))
    posture_gain = as_positive(posture_gain, "posture_gain", upper=1.0, allow_zero=True)
    max_restarts = as_count(max_restarts, "max_restarts", minimum=0, maximum=10_000)
    max_iterations = as_count(max_iterations, "max_iterations", minimum=1, maximum=100_000)
    if not (rng is None or isinstance(rng, np.random.Generator)):
        as_seed(rng, "rng")            # checked now; the generator is made for restarts only

    best_q, best_e = q, None
    if q0 is not None:             # the descent from q0 first: it stays on q0's branch
        best_q, best_e, converged = _lm_descent(T_target, q, index, posture, posture_gain,
                                                tols, max_iterations)
        if converged:
            return best_q
    to_link7 = _FROM_LINK7.get(frame)
    if to_link7 is not None:
        q_closed = analytic_ik.nearest(_ARM, T_target @ to_link7, q_first,
                                       posture if posture_gain > 0.0 else q_first)
        if q_closed is not None:
            if _within(_placement(q_closed, index), T_target, *tols):
                return q_closed
            q_closed, e, converged = _lm_descent(T_target, q_closed, index, posture, 0.0,
                                                 tols, max_iterations)
            if converged:
                return q_closed
            if best_e is None or e @ e < best_e @ best_e:
                best_q, best_e = q_closed, e

    rng = as_rng(rng, default=0)
    for attempt in range(0 if q0 is None else 1, max_restarts + 1):
        if attempt > 0:
            q = (rng.uniform(_RESTART_LOW, _RESTART_HIGH) if attempt % 2
                 else rng.uniform(_LIMITS.q_min, _LIMITS.q_max))
        q, e, converged = _lm_descent(T_target, q, index, posture, posture_gain, tols,
                                      max_iterations)
        if converged:
            return q
        if best_e is None or e @ e < best_e @ best_e:
            best_q, best_e = q, e
    raise IKError(f"no configuration puts {frame!r} at T_target within {tols[0]:.1e} m and "
                  f"{tols[1]:.1e} rad after {max_restarts + 1} descents: the best is "
                  f"{np.linalg.norm(best_e[:3]):.3g} m and {np.linalg.norm(best_e[3:]):.3g} "
                  f"rad away (q = {np.array2string(best_q, precision=3)})",
                  float(np.linalg.norm(best_e)))


def ik_branches(T_target, q7, frame: str = "grasp") -> np.ndarray:
    r"""The closed form's solutions that put ``frame`` at ``T_target`` with joint 7 at ``q7``.

    Up to eight, from two elbows, two arm planes and two shoulders
    (:mod:`pandalab.analytic_ik`), whether or not they are within the joint limits.

    Parameters
    ----------
    T_target : array_like, shape (4, 4)
        Pose of ``frame`` in the world frame (rotation, position [m]).
    q7 : float
        Joint 7 [rad], within its limits.
    frame : str
        One of :data:`LINK7_FRAMES` (default ``"grasp"``).

    Returns
    -------
    numpy.ndarray, shape (8, 7)
        Row ``4 elbow + 2 plane + shoulder`` holds that branch's joint angles [rad],
        each in ``[q_min, q_min + 2 pi)`` of its joint, so that the row is within the
        limits when no entry exceeds ``q_max``; a row of NaN where the branch does not
        exist (the wrist out of the elbow's reach, no arm plane with axis 5
        perpendicular to axis 6, or the shoulder-wrist line along axis 6).

    Raises
    ------
    ValueError
        ``T_target`` is not a rigid transform, ``q7`` is outside joint 7's limits or
        ``frame`` is not fixed to link 7.

    Examples
    --------
    At the ready pose's q7 all eight branches exist; one is within the limits, the
    ready pose itself (the usual elbow, arm plane 1, :math:`q_2 < 0`):

    >>> from pandalab.robot import Q_READY, joint_limits
    >>> Q = ik_branches(fk(Q_READY), Q_READY[6])
    >>> int(np.isfinite(Q).all(axis=1).sum())
    8
    >>> within = (np.nan_to_num(Q, nan=np.inf) <= joint_limits().q_max).all(axis=1)
    >>> np.flatnonzero(within)
    array([3])
    >>> bool(np.abs(Q[3] - Q_READY).max() < 1e-12)
    True
    """
    T_target = check_pose(T_target, "T_target")
    _frame_id(frame)
    if frame not in _FROM_LINK7:
        raise ValueError(f"frame {frame!r} is not fixed to link 7: the closed form takes "
                         f"one of {', '.join(LINK7_FRAMES)}")
    q7 = as_float_in(q7, "q7", float(_LIMITS.q_min[6]), float(_LIMITS.q_max[6]), "rad")
    return analytic_ik.branches(_ARM, T_target @ _FROM_LINK7[frame], q7)
