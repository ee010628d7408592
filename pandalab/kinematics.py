r"""Forward kinematics and Jacobians of the Panda from its modified DH parameters.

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

Frames
------
``"link1"`` .. ``"link7"``, ``"flange"``, ``"hand"``, ``"grasp"`` (the default
of :func:`fk`, :func:`jacobian` and :func:`jacobian_dot`) and ``"camera"``
(the eye-in-hand camera, ``hand @ robot.T_HAND_CAMERA``).

Units: metres and radians throughout.
"""

from __future__ import annotations

import numpy as np

from pandalab import robot
from pandalab._checks import as_joint_vector, as_vector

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
_HAND = LINK_FRAMES.index("hand")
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


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product a x b of (..., 3) arrays (twice as fast as np.cross)."""
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def _check_q(q) -> np.ndarray:
    """Validate a joint vector once, at the public boundary."""
    return as_joint_vector(q, "q", _LIMITS.q_min, _LIMITS.q_max, "rad", tol=1e-9)


def _frame_index(frame: str) -> int:
    if frame not in FRAMES:
        raise ValueError(f"unknown frame {frame!r}; valid frames are {', '.join(FRAMES)}")
    return FRAMES.index(frame)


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


def _pose(poses: np.ndarray, index: int) -> np.ndarray:
    if FRAMES[index] == "camera":
        return poses[_HAND] @ robot.T_HAND_CAMERA
    return poses[index]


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
    index = _frame_index(frame)
    return _pose(_chain(_check_q(q)), index).copy()


def _jacobian_terms(q: np.ndarray, index: int):
    """Joint axes z_i, joint origins o_i (7, 3), the point p (3,), joints in use."""
    poses = _chain(q)
    n = min(index + 1, robot.N_JOINTS)    # link k moves with joints 1..k only
    z = poses[: robot.N_JOINTS, :3, 2]     # MDH: the z axis of frame i is joint axis i
    o = poses[: robot.N_JOINTS, :3, 3]
    p = _pose(poses, index)[:3, 3]
    return z, o, p, n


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
    z, o, p, n = _jacobian_terms(_check_q(q), _frame_index(frame))
    J = np.zeros((6, robot.N_JOINTS))
    J[:3, :n] = _cross(z[:n], p - o[:n]).T
    J[3:, :n] = z[:n].T
    return J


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
        Joint angles [rad] and velocities [rad/s].
    frame : str
        One of ``FRAMES`` (default ``"grasp"``).

    Returns
    -------
    numpy.ndarray, shape (6, 7)
        Linear rows first ([m/(rad s)]), then angular rows ([1/s]).
    """
    q = _check_q(q)
    dq = as_vector(dq, "dq", robot.N_JOINTS)
    z, o, p, n = _jacobian_terms(q, _frame_index(frame))
    z, o, w = z[:n], o[:n], z[:n] * dq[:n, None]   # w_j = z_j dq_j
    omega = np.cumsum(w, axis=0)                   # omega_i, inclusive sums
    # v_{o_i} = omega_i x o_i - sum_{j<=i} w_j x o_j (the j = i term vanishes).
    m = np.cumsum(_cross(w, o), axis=0)
    v_o = _cross(omega, o) - m
    v_p = _cross(omega[-1], p) - m[-1]
    dz = _cross(omega, z)
    dJ = np.zeros((6, robot.N_JOINTS))
    dJ[:3, :n] = (_cross(dz, p - o) + _cross(z, v_p - v_o)).T
    dJ[3:, :n] = dz.T
    return dJ


# --------------------------------------------------------------------------- #
# Pose helpers
# --------------------------------------------------------------------------- #

def _skew_vee(R: np.ndarray) -> np.ndarray:
    """vee((R - R^T) / 2) = sin(theta) u for a rotation by theta about u."""
    return 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])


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
        Rotation matrix.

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
    s_u = _skew_vee(R)
    s = np.linalg.norm(s_u)
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arctan2(s, c)
    if c > -0.5:   # theta < 120 deg: sin(theta) is large enough to divide by
        # theta / sin(theta) -> 1 as theta -> 0; atan2 keeps the ratio exact for tiny s.
        return (theta / s if s > 0.0 else 1.0) * s_u
    B = 0.5 * (R + R.T) - c * np.eye(3)            # (1 - c) u u^T
    k = int(np.argmax(np.diag(B)))
    u = B[:, k] / np.linalg.norm(B[:, k])
    if u @ s_u < 0:                                 # sign from sin(theta) u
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
    Tc, Tt = _as_pose(T_current, "T_current"), _as_pose(T_target, "T_target")
    e = np.empty(6)
    e[:3] = Tt[:3, 3] - Tc[:3, 3]
    e[3:] = rotation_vector(Tt[:3, :3] @ Tc[:3, :3].T)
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
    norm = np.linalg.norm(quat)
    if norm < 1e-6:
        raise ValueError(f"quat = {quat} has (near) zero norm")
    x, y, z, w = quat / norm
    v = np.array([x, y, z])
    skew = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return (w * w - v @ v) * np.eye(3) + 2.0 * np.outer(v, v) + 2.0 * w * skew
