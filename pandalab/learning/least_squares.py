r"""The classical baselines: gravity and the mass matrix are linear in the inertial parameters.

Both need what a roboticist has and a black-box network does not: the kinematics
(:data:`pandalab.kinematics.MDH_TABLE`). :func:`fit_gravity` fits the masses and
first moments to rest torques; :func:`fit_mass` fits masses, first moments and
inertias to mass matrices (:func:`mass_regressor`: 39 of the 70 combinations are
identifiable from :math:`M`, a test keeps it true).

**Gravity.** Link :math:`l` with mass :math:`m_l` and centre of mass :math:`c_l` (in its own
frame, pose :math:`(R_l, p_l)` in the world) has its centre of mass at
:math:`p_l + R_l c_l`; its potential energy is :math:`-m_l\, g^\top (p_l + R_l c_l)`.
Differentiating along joint :math:`i` (axis :math:`z_i` through :math:`o_i`, moving
every link :math:`l \ge i`),

.. math::

    \begin{aligned}
    G_i(q) &= -\sum_{l \ge i} g^\top \left( z_i \times
              \left( m_l p_l + R_l\, m_l c_l - m_l o_i \right) \right) \\
           &= \sum_{l \ge i} w_i^\top \left( (p_l - o_i)\, m_l + R_l\, (m_l c_l) \right),
    \qquad w_i = z_i \times g,
    \end{aligned}

which is linear in :math:`\theta_l = [m_l,\ m_l c_l] \in \mathbb{R}^4`:
:math:`G(q) = Y_g(q)\, \theta` with :math:`\theta \in \mathbb{R}^{28}` (seven links).

**The hand and fingers are folded into link 7.** They are rigidly attached to it
(the model and the simulator lock the fingers), so for gravity they are one body
with link 7: its mass is :math:`m_7 + m_\text{hand} + 2 m_\text{finger}` and its
first moment the sum of the three first moments expressed in the link-7 frame.
The fingers mirror each other about the hand's x-z plane, so their combined first
moment does not depend on the opening. A payload would be folded in the same way.

Not every parameter is identifiable from gravity: link 1 turns about the vertical
axis and never changes its height (its four columns are zero), link 2's mass and
:math:`z`-moment act on no joint either, and the distal masses enter only in
combinations: only 12 independent combinations of the 28 parameters are
identifiable (the rank of the stacked regressor over random configurations; a
test keeps it true).
:func:`fit_gravity` returns the minimum-norm least-squares solution and that
rank; the predicted torques, unlike the parameters, are unique.
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from pandalab import kinematics, robot
from pandalab._checks import as_joint_vector
from pandalab.dynamics import Q_TOLERANCE
from pandalab.learning.data import GravityDataset, MassDataset

N = robot.N_JOINTS
N_PARAMS = 4 * N
"""Size of :math:`\\theta`, ``[m_l, m_l c_lx, m_l c_ly, m_l c_lz]`` for links 1..7."""

_A, _D, _ALPHA, _THETA0 = kinematics.MDH_TABLE[:N].T
_CA, _SA = np.cos(_ALPHA), np.sin(_ALPHA)


def _link_frames(Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World rotations (N, 7, 3, 3) and origins (N, 7, 3) of links 1..7 for every row of Q.

    The modified-DH chain of :mod:`pandalab.kinematics`, batched over samples
    and not limited to the joint range (least squares may see noisy angles).
    """
    theta = Q + _THETA0
    ct, st = np.cos(theta), np.sin(theta)
    n = len(Q)
    # One step R_{i-1,i}, p_{i-1,i} per joint: mdh_transform, batched.
    R_step = np.zeros((n, N, 3, 3))
    R_step[..., 0, 0], R_step[..., 0, 1] = ct, -st
    R_step[..., 1, 0], R_step[..., 1, 1], R_step[..., 1, 2] = st * _CA, ct * _CA, -_SA
    R_step[..., 2, 0], R_step[..., 2, 1], R_step[..., 2, 2] = st * _SA, ct * _SA, _CA
    p_step = np.broadcast_to(np.stack([_A, -_SA * _D, _CA * _D], axis=-1), (n, N, 3))
    R = np.empty((n, N, 3, 3))
    p = np.empty((n, N, 3))
    R[:, 0], p[:, 0] = R_step[:, 0], p_step[:, 0]
    for i in range(1, N):
        # 0T_i = 0T_{i-1} (i-1)T_i
        R[:, i] = R[:, i - 1] @ R_step[:, i]
        p[:, i] = p[:, i - 1] + np.einsum("nab,nb->na", R[:, i - 1], p_step[:, i])
    return R, p


def _regressor_batch(Q: np.ndarray) -> np.ndarray:
    """:func:`gravity_regressor` of every row of Q, shape (N, 7, 28)."""
    R, p = _link_frames(Q)
    z, o = R[..., 2], p                                   # joint axes and points on them
    w = np.cross(z, robot.GRAVITY)                        # w_i = z_i x g, (N, 7, 3)
    Y = np.zeros((len(Q), N, N, 4))                       # (sample, joint i, link l, param)
    for i in range(N):
        lever = p[:, i:] - o[:, i, None]                  # p_l - o_i for l >= i
        Y[:, i, i:, 0] = np.einsum("na,nla->nl", w[:, i], lever)
        Y[:, i, i:, 1:] = np.einsum("na,nlab->nlb", w[:, i], R[:, i:])   # w_i^T R_l
    return Y.reshape(len(Q), N, N_PARAMS)


def gravity_regressor(q: np.ndarray) -> np.ndarray:
    r"""Gravity regressor :math:`Y_g(q)`, with :math:`G(q) = Y_g(q)\,\theta`.

    .. math:: Y_g[i, (l, 0)] = w_i^\top (p_l - o_i), \quad
              Y_g[i, (l, 1{:}4)] = w_i^\top R_l \quad (l \ge i), \qquad
              w_i = z_i \times g

    Parameters
    ----------
    q : ndarray, shape (7,) or (N, 7)
        Joint angles [rad]; any finite values (the formula holds outside the limits).

    Returns
    -------
    ndarray, shape (7, 28) or (N, 7, 28)
        Columns ordered link by link as ``[m_l, m_l c_l]``; units m^2/s^2 for a
        mass column and m/s^2 for a first-moment column, so that ``Y theta`` is in N m.

    Examples
    --------
    >>> Y = gravity_regressor(robot.Q_READY)
    >>> Y.shape
    (7, 28)
    >>> (Y @ true_gravity_parameters()).round(2) + 0.0      # G at the ready pose [N m]
    array([ 0.  , -3.99, -0.64, 22.02,  0.63,  2.28,  0.  ])
    """
    Q = np.asarray(q, dtype=float)
    if Q.shape[-1:] != (N,) or Q.ndim not in (1, 2):
        raise ValueError(f"q must have shape (7,) or (N, 7), got {Q.shape}")
    if not np.all(np.isfinite(Q)):
        raise ValueError("q contains NaN or inf")
    Y = _regressor_batch(np.atleast_2d(Q))
    return Y[0] if Q.ndim == 1 else Y


@functools.cache
def _finger_origin_in_hand() -> np.ndarray:
    """Origin of the finger joints in the hand frame [m], read from the model's URDF."""
    root = ET.parse(robot.urdf_path()).getroot()
    joint = root.find("joint[@name='panda_finger_joint1']")
    return np.array([float(v) for v in joint.find("origin").get("xyz").split()])


def true_gravity_parameters() -> np.ndarray:
    r"""The :math:`\theta` of the identified model (``robot.inertials()``), shape (28,).

    Link 7's entry holds link 7, the hand and both fingers as one rigid body (see
    the module docstring): :math:`m_7' = \sum m`, :math:`m_7' c_7' = \sum m\,
    ({}^7p + {}^7R\, c)` over the three bodies.
    """
    links = robot.inertials()
    theta = np.zeros((N, 4))
    for l in range(N):
        body = links[f"panda_link{l + 1}"]
        theta[l] = [body.mass, *(body.mass * body.com)]
    # Hand pose in link 7: the fixed MDH rows 7 (flange) and 8 (hand).
    T_7H = np.eye(4)
    for a, d, alpha, theta0 in kinematics.MDH_TABLE[N:N + 2]:
        T_7H = T_7H @ kinematics.mdh_transform(a, alpha, d, theta0)
    R_7H, p_7H = T_7H[:3, :3], T_7H[:3, 3]
    hand = links["panda_hand"]
    finger_mass = links["panda_leftfinger"].mass + links["panda_rightfinger"].mass
    # The finger frames sit at +-opening along the hand's y: the pair's moment has none.
    moments = [hand.mass * hand.com, finger_mass * _finger_origin_in_hand()]
    added_mass = hand.mass + finger_mass
    theta[N - 1, 0] += added_mass
    theta[N - 1, 1:] += added_mass * p_7H + R_7H @ np.sum(moments, axis=0)
    return theta.reshape(N_PARAMS)


@dataclass(frozen=True)
class GravityLS:
    r"""A gravity model fitted by linear least squares, :math:`\hat G(q) = Y_g(q)\hat\theta`.

    Attributes
    ----------
    theta : ndarray, shape (28,)
        Minimum-norm parameter estimate ``[m_l, m_l c_l]`` per link [kg, kg m].
    rank : int
        Numerical rank of the stacked regressor: the number of identifiable
        combinations of parameters (at most 28).
    singular_values : ndarray, shape (28,)
        Of the stacked regressor, largest first.
    rms_residual : float
        RMS of :math:`\tau - Y\hat\theta` over the training samples [N m].
    """

    theta: np.ndarray
    rank: int
    singular_values: np.ndarray
    rms_residual: float

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Gravity torque :math:`\\hat G(q)` [N m], shape (7,): ``PandaModel.gravity``'s twin."""
        lim = robot.joint_limits()
        q = as_joint_vector(q, "q", lim.q_min, lim.q_max, "rad", tol=Q_TOLERANCE)
        return _regressor_batch(q[None])[0] @ self.theta


def fit_gravity(ds: GravityDataset, rcond: float = 1e-8) -> GravityLS:
    r"""Fit :math:`\theta` to rest samples by least squares.

    .. math:: \hat\theta = \arg\min_\theta \sum_n \lVert \tau_n - Y_g(q_n)\theta \rVert^2
              \quad \text{(minimum norm among the minimisers)}

    With a friction band (``ds.band``) the label is the middle of the interval the
    true torque lies in; least squares fits it as if it were noise.

    Parameters
    ----------
    ds : GravityDataset
        Rest configurations ``q`` (N, 7) and holding torques ``tau`` (N, 7) [N m].
    rcond : float
        Singular values below ``rcond`` times the largest count as zero: those
        parameter combinations are left at zero instead of fitted to noise.

    Returns
    -------
    GravityLS

    Examples
    --------
    >>> from pandalab.dynamics import PandaModel
    >>> rng = np.random.default_rng(0)
    >>> lim = robot.joint_limits()
    >>> q = rng.uniform(lim.q_min, lim.q_max, size=(50, 7))
    >>> with PandaModel() as model:
    ...     G = np.array([model.gravity(qi) for qi in q])
    >>> fit = fit_gravity(GravityDataset(q, G + 0.01 * rng.standard_normal(G.shape)))
    >>> fit.rank < 28, fit.rms_residual < 0.02
    (True, True)
    """
    if not (np.isfinite(rcond) and 0 < rcond < 1):
        raise ValueError(f"rcond = {rcond} is outside (0, 1)")
    Y = _regressor_batch(np.asarray(ds.q, dtype=float)).reshape(-1, N_PARAMS)
    tau = np.asarray(ds.tau, dtype=float).reshape(-1)
    theta, _, rank, sv = np.linalg.lstsq(Y, tau, rcond=rcond)
    rms = float(np.sqrt(np.mean((tau - Y @ theta) ** 2)))
    return GravityLS(theta=theta, rank=int(rank), singular_values=sv, rms_residual=rms)


# --------------------------------------------------------------------------- #
# Mass matrix: linear in each link's mass, first moment and inertia
# --------------------------------------------------------------------------- #
N_MASS_PARAMS = 10 * N
"""Size of the mass-matrix parameter vector. Per link ``[m, m c (3), I_o (6)]``,
``I_o = [Ixx, Ixy, Ixz, Iyy, Iyz, Izz]`` about the link origin, in the link frame."""

_IU, _JU = np.triu_indices(N)


def _mass_regressor_batch(Q: np.ndarray) -> np.ndarray:
    """:func:`mass_regressor` of every row of Q, shape (n, 7, 7, 70)."""
    R, p = _link_frames(Q)
    z, o = R[..., 2], p                                   # joint axes and points on them
    n = len(Q)
    Y = np.zeros((n, N, N, N, 10))                        # (sample, i, j, link, param)
    for link in range(N):
        moved = np.arange(N) <= link                      # joints that move this link
        Jw = np.where(moved[None, :, None], z, 0.0)       # (n, joint, 3)
        Jo = np.cross(Jw, p[:, link, None] - o)           # velocity of the link origin
        Y[..., link, 0] = np.einsum("nia,nja->nij", Jo, Jo)
        # h . (Jo_j x Jw_i + Jo_i x Jw_j), h = R (m c): the cross term of the energy.
        X = np.cross(Jo[:, None, :, :], Jw[:, :, None, :])        # [n, i, j] = Jo_j x Jw_i
        Y[..., link, 1:4] = np.einsum("nab,nija->nijb", R[:, link], X + X.transpose(0, 2, 1, 3))
        a = np.einsum("nab,nia->nib", R[:, link], Jw)     # R^T omega per joint
        ai, aj = a[:, :, None, :], a[:, None, :, :]
        Y[..., link, 4] = ai[..., 0] * aj[..., 0]
        Y[..., link, 5] = ai[..., 0] * aj[..., 1] + ai[..., 1] * aj[..., 0]
        Y[..., link, 6] = ai[..., 0] * aj[..., 2] + ai[..., 2] * aj[..., 0]
        Y[..., link, 7] = ai[..., 1] * aj[..., 1]
        Y[..., link, 8] = ai[..., 1] * aj[..., 2] + ai[..., 2] * aj[..., 1]
        Y[..., link, 9] = ai[..., 2] * aj[..., 2]
    return Y.reshape(n, N, N, N_MASS_PARAMS)


def mass_regressor(q: np.ndarray) -> np.ndarray:
    r"""Mass-matrix regressor :math:`Y_M(q)`, with :math:`M_{ij}(q) = Y_M[i, j]\,\pi`.

    Link :math:`l` (origin :math:`p_l`, rotation :math:`R_l`) has the kinetic energy
    :math:`\tfrac12 m v_o^\top v_o + v_o^\top (\omega \times R_l\, m c)
    + \tfrac12 \omega^\top R_l I_o R_l^\top \omega`, with :math:`v_o = J_o \dot q`,
    :math:`\omega = J_\omega \dot q`, :math:`J_{\omega,i} = z_i`,
    :math:`J_{o,i} = z_i \times (p_l - o_i)` for the joints :math:`i \le l`, so

    .. math:: M = \sum_l m\, J_o^\top J_o + J_\omega^\top [h]_\times J_o
              - J_o^\top [h]_\times J_\omega + J_\omega^\top R_l I_o R_l^\top J_\omega,
              \qquad h = R_l\, m c,

    linear in :math:`\pi_l = [m, mc, I_o]` (the inertia about the link origin). The
    hand and fingers are rigid on link 7 and fold into its :math:`\pi_7`.

    Parameters
    ----------
    q : ndarray, shape (7,) or (n, 7)
        Joint angles [rad]; any finite values.

    Returns
    -------
    ndarray, shape (7, 7, 70) or (n, 7, 7, 70)
        Columns link by link as ``[m, mc_x, mc_y, mc_z, Ixx, Ixy, Ixz, Iyy, Iyz, Izz]``
        (units m^2, m and 1, so that ``Y pi`` is in kg m^2).

    Examples
    --------
    >>> mass_regressor(robot.Q_READY).shape
    (7, 7, 70)
    """
    Q = np.asarray(q, dtype=float)
    if Q.shape[-1:] != (N,) or Q.ndim not in (1, 2):
        raise ValueError(f"q must have shape (7,) or (N, 7), got {Q.shape}")
    if not np.all(np.isfinite(Q)):
        raise ValueError("q contains NaN or inf")
    Y = _mass_regressor_batch(np.atleast_2d(Q))
    return Y[0] if Q.ndim == 1 else Y


@dataclass(frozen=True)
class MassLS:
    r"""A mass matrix fitted by linear least squares, :math:`\hat M(q) = Y_M(q)\,\hat\pi`.

    Attributes
    ----------
    theta : ndarray, shape (70,)
        Minimum-norm estimate of ``[m, m c, I_o]`` per link [kg, kg m, kg m^2].
    rank : int
        Numerical rank of the weighted, stacked regressor: the number of
        identifiable parameter combinations.
    singular_values : ndarray, shape (70,)
        Of the weighted, stacked regressor, largest first.
    rms_residual : float
        RMS of the weighted residual over the training entries (units of the
        weights: 1 is the entry's scale :math:`D_i D_j`).
    """

    theta: np.ndarray
    rank: int
    singular_values: np.ndarray
    rms_residual: float

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        r""":math:`\hat M(q)` [kg m^2], shape (7, 7): ``PandaModel.mass_matrix``'s twin.

        Symmetric; positive definite only as far as :math:`\hat\pi` is physical.
        """
        lim = robot.joint_limits()
        q = as_joint_vector(q, "q", lim.q_min, lim.q_max, "rad", tol=Q_TOLERANCE)
        return _mass_regressor_batch(q[None])[0] @ self.theta

    def mass_matrices(self, q: np.ndarray) -> np.ndarray:
        r""":math:`\hat M` for every row of ``q`` (n, 7) [kg m^2], shape (n, 7, 7), unchecked."""
        return _mass_regressor_batch(np.atleast_2d(np.asarray(q, dtype=float))) @ self.theta


def fit_mass(ds: MassDataset, rcond: float = 1e-8) -> MassLS:
    r"""Fit :math:`\pi` to estimated mass matrices by weighted least squares.

    .. math:: \hat\pi = \arg\min_\pi \sum_n \sum_{i \le j}
              \left(\frac{M_{n,ij} - Y_M(q_n)_{ij}\,\pi}{D_i D_j}\right)^2,
              \qquad D_j = \sqrt{\overline{M_{jj}}}

    The weights are those of :func:`~pandalab.learning.training.train_mass`, so
    that both fit the same loss: unweighted, the shoulder's entries (up to 2 kg
    m^2) would drown the wrist's (0.007 kg m^2). Each symmetric pair counts once.

    Parameters
    ----------
    ds : MassDataset
    rcond : float
        Singular values below ``rcond`` times the largest count as zero.

    Returns
    -------
    MassLS

    Examples
    --------
    >>> from pandalab.dynamics import PandaModel
    >>> from pandalab.learning.data import MassDataset
    >>> lim = robot.joint_limits()
    >>> q = np.random.default_rng(0).uniform(lim.q_min, lim.q_max, size=(20, 7))
    >>> with PandaModel() as model:
    ...     M = np.array([model.mass_matrix(qi) for qi in q])
    >>> fit = fit_mass(MassDataset(q, M))
    >>> bool(np.allclose(fit.mass_matrices(q), M, atol=1e-9))
    True
    """
    if not (np.isfinite(rcond) and 0 < rcond < 1):
        raise ValueError(f"rcond = {rcond} is outside (0, 1)")
    M = np.asarray(ds.M, dtype=float)
    D = np.sqrt(np.clip(np.mean(np.diagonal(M, axis1=1, axis2=2), axis=0), 1e-300, None))
    w = 1.0 / (D[_IU] * D[_JU])
    Y = _mass_regressor_batch(np.asarray(ds.q, dtype=float))[:, _IU, _JU] * w[:, None]
    y = M[:, _IU, _JU] * w
    theta, _, rank, sv = np.linalg.lstsq(Y.reshape(-1, N_MASS_PARAMS), y.reshape(-1),
                                         rcond=rcond)
    rms = float(np.sqrt(np.mean((y.reshape(-1) - Y.reshape(-1, N_MASS_PARAMS) @ theta) ** 2)))
    return MassLS(theta=theta, rank=int(rank), singular_values=sv, rms_residual=rms)
