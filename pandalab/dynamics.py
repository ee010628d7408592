r"""The robot's own model of itself: :math:`M(q)\ddot q + C(q, \dot q)\dot q + G(q) = \tau`.

:class:`PandaModel` answers dynamics queries with Pinocchio's rigid-body
algorithms (:mod:`pandalab.rigid_body`) on the same URDF as the simulator:
recursive Newton-Euler for the inverse dynamics, the composite rigid-body
algorithm for :math:`M`, the articulated-body algorithm for the forward
dynamics. ``tests/test_rigid_body.py`` checks every query against PyBullet's own
``calculateInverseDynamics`` and ``calculateMassMatrix``.

The fingers are part of the model as they are of the simulator: both treat them
as locked to the hand (finger velocity and acceleration zero), so the 7x7
quantities here are those of the arm with the hand and fingers rigidly attached.

The Coriolis matrix is the one built from the Christoffel symbols of the first kind,

.. math:: C_{ij} = \sum_k \Gamma_{ijk} \dot q_k, \qquad
          \Gamma_{ijk} = \tfrac12 \left( \frac{\partial M_{ij}}{\partial q_k}
          + \frac{\partial M_{ik}}{\partial q_j} - \frac{\partial M_{jk}}{\partial q_i} \right),

the choice for which :math:`\dot M - 2C` is skew-symmetric. Pinocchio computes
it directly (``computeCoriolisMatrix``); that it is the Christoffel choice
follows from two facts the tests check: :math:`C(q, \dot q)\dot q` is the velocity
term of the inverse dynamics, and the symbols :math:`\Gamma_{ijk} = C(q, e_k)_{ij}`
are symmetric in :math:`j, k` (the velocity term, a quadratic form in
:math:`\dot q`, has exactly one set of symmetric coefficients).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from pandalab import rigid_body, robot
from pandalab._checks import (
    RATE_BOUND,
    Bounds,
    StateBounds,
    as_bounded_vector,
    as_positive,
    as_vector,
)
from pandalab._linalg import spd_solve
from pandalab.errors import SimulationClosedError

N = robot.N_JOINTS

Q_TOLERANCE = 0.05
"""How far outside the joint limits a queried ``q`` may be [rad]. Measured and
estimated states overshoot the limits by noise and by Bullet's soft limit
constraints; the model's geometry stays valid there."""

_JOINT_ANGLES = Bounds(robot.joint_limits().q_min, robot.joint_limits().q_max, "rad",
                       tol=Q_TOLERANCE)
_VALID_STATE = StateBounds(_JOINT_ANGLES)    # the loop's fast path for q and its rates
_REFERENCE = ("dq", "dq_r", "ddq_r")         # the names of the adaptive law's rates
_ZERO = np.zeros(N)
_ZERO.setflags(write=False)


def _rate(x, name: str) -> np.ndarray:
    """A velocity, acceleration or torque (7,), each entry within +-RATE_BOUND."""
    return as_bounded_vector(x, name, N, RATE_BOUND)


def _state(names: tuple[str, ...], q, *rates) -> tuple[np.ndarray, ...]:
    """``(q, *rates)`` validated: all in one pass when they are valid float64 arrays
    (the control loop's case), else each on its own, for the error that names it."""
    if _VALID_STATE(q, *rates):
        return (q, *rates)
    return (_JOINT_ANGLES(q, "q"), *(_rate(x, name) for x, name in zip(rates, names,
                                                                       strict=True)))


class PointMassPayload:
    r"""What one kilogram at the grasp point adds to the arm's dynamics: pure kinematics.

    A point mass :math:`m` at the grasp point :math:`p(q)` adds :math:`m J_p^\top J_p`
    to :math:`M`, :math:`m J_p^\top \dot J_p` to :math:`C` and :math:`-m J_p^\top g`
    to :math:`G`. Each term is evaluated as the inverse dynamics of the arm's
    kinematics carrying that kilogram and nothing else
    (:func:`pandalab.rigid_body.point_mass_only`): exact, in one pass of recursive
    Newton-Euler, and the same for any model of the arm itself (true or learned).

    Parameters
    ----------
    finger_opening : float
        Opening of each finger [m] (it moves the grasp point not at all, but the
        model is built with the fingers locked).
    """

    def __init__(self, finger_opening: float = robot.FINGER_OPENING_MAX):
        opening = as_positive(finger_opening, "finger_opening", robot.FINGER_OPENING_MAX,
                              allow_zero=True)
        unit = rigid_body.point_mass_only(rigid_body.arm_model(opening))
        self._unit, self._unit_data = unit, unit.createData()
        free = rigid_body.without_gravity(unit)
        self._free, self._free_data = free, free.createData()

    def regressor(self, q: np.ndarray, dq: np.ndarray, dq_r: np.ndarray,
                  ddq_r: np.ndarray) -> np.ndarray:
        r""":math:`Y_m = J_p^\top(J_p\ddot q_r + \dot J_p(q, \dot q)\,\dot q_r - g)` [N m/kg].

        The velocity term is bilinear in :math:`(\dot q, \dot q_r)`, formed by
        polarisation as in :meth:`PandaModel.reference_torque`. Parameters as there;
        returns shape (7,).
        """
        return self._regressor(*_state(_REFERENCE, q, dq, dq_r, ddq_r))

    def _regressor(self, q, dq, dq_r, ddq_r) -> np.ndarray:
        velocity_term = (pin.rnea(self._free, self._free_data, q, dq + dq_r, _ZERO)
                         - pin.rnea(self._free, self._free_data, q, dq - dq_r, _ZERO))
        return pin.rnea(self._unit, self._unit_data, q, _ZERO, ddq_r) + 0.25 * velocity_term

    def dynamics(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r""":math:`M_1 = J_p^\top J_p` [kg m^2/kg] and :math:`b_1 = J_p^\top(\dot J_p
        \dot q - g)` [N m/kg], shapes (7, 7) and (7,)."""
        return self._dynamics(*_state(("dq",), q, dq))

    def _dynamics(self, q, dq) -> tuple[np.ndarray, np.ndarray]:
        return (pin.crba(self._unit, self._unit_data, q),
                pin.rnea(self._unit, self._unit_data, q, dq, _ZERO))

    def _inverse_dynamics_derivatives(self, q, dq, ddq
                                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        r"""The kilogram's inverse dynamics :math:`u = M_1\ddot q + b_1` [N m/kg] and its
        derivatives :math:`\partial u/\partial q`, :math:`\partial u/\partial \dot q` and
        :math:`M_1 = \partial u/\partial \ddot q` (Pinocchio's analytical RNEA derivatives)."""
        u_q, u_dq, M_1 = pin.computeRNEADerivatives(self._unit, self._unit_data, q, dq, ddq)
        return self._unit_data.tau.copy(), u_q.copy(), u_dq.copy(), M_1.copy()


RIGID_PAYLOAD_PARAMETERS = ("m", "h_x", "h_y", "h_z", "I_xx", "I_xy", "I_yy", "I_xz", "I_yz",
                            "I_zz")
"""The ten inertial parameters of a rigid payload, in the grasp frame and about its
origin (Pinocchio's order): the mass [kg], the first moment :math:`h = m c` of a
centre of mass at :math:`c` [kg m], and the inertia [kg m^2]."""


def rigid_payload_parameters(mass: float, centre=(0.0, 0.0, 0.0), inertia=None) -> np.ndarray:
    r"""The :data:`RIGID_PAYLOAD_PARAMETERS` of a body held in the hand, shape (10,).

    Parameters
    ----------
    mass : float
        [kg], in [0, 10].
    centre : array_like, shape (3,)
        Its centre of mass in the grasp frame [m].
    inertia : array_like, shape (3, 3), optional
        Its rotational inertia about that centre, in the grasp frame's axes
        [kg m^2]; default zero (a point mass at ``centre``).

    Examples
    --------
    A point mass 3 cm along the grasp frame's x: first moment 0.03 kg m per kg,
    inertia about the grasp point :math:`m(\|c\|^2 I - c c^\top)`.

    >>> rigid_payload_parameters(1.0, [0.03, 0.0, 0.0]).round(4).tolist()
    [1.0, 0.03, 0.0, 0.0, 0.0, 0.0, 0.0009, 0.0, 0.0, 0.0009]
    """
    mass = as_positive(mass, "mass", 10.0, allow_zero=True)
    centre = as_vector(centre, "centre", 3)
    inertia = np.zeros((3, 3)) if inertia is None else np.asarray(inertia, dtype=float)
    if inertia.shape != (3, 3) or not np.all(np.isfinite(inertia)):
        raise ValueError(f"inertia must be a finite (3, 3) array, got shape {inertia.shape}")
    return pin.Inertia(mass, centre, inertia).toDynamicParameters()


class RigidPayload:
    r"""What a rigid body held in the hand adds to the arm's dynamics: linear in its
    ten inertial parameters :math:`\theta` (:data:`RIGID_PAYLOAD_PARAMETERS`).

    A body's wrench on the link that holds it is linear in its spatial inertia, so
    its joint torques are :math:`Y_\theta(q, \dot q, \dot q_r, \ddot q_r)\,\theta`
    with :math:`Y_\theta` pure kinematics. Pinocchio's joint-torque regressor gives
    the columns of the last link, with :math:`\theta` in that link's frame; a fixed
    linear map (the parallel-axis theorem and a rotation) moves them to the grasp
    frame. The mass column, :math:`\theta = (1, 0, \dots, 0)`, is the point-mass
    regressor :math:`Y_m` of :class:`PointMassPayload`.

    Parameters
    ----------
    finger_opening : float
        Opening of each finger [m] (the model's fingers are locked at it).
    """

    def __init__(self, finger_opening: float = robot.FINGER_OPENING_MAX):
        opening = as_positive(finger_opening, "finger_opening", robot.FINGER_OPENING_MAX,
                              allow_zero=True)
        model = rigid_body.arm_model(opening)
        grasp = model.frames[rigid_body.frame_id(model, "grasp")]
        joint = grasp.parentJoint
        self._columns = slice(10 * (joint - 1), 10 * joint)
        self._model, self._data = model, model.createData()
        free = rigid_body.without_gravity(model)
        self._free, self._free_data = free, free.createData()
        self._to_link = _parameter_map(grasp.placement)

    def regressor(self, q: np.ndarray, dq: np.ndarray, dq_r: np.ndarray,
                  ddq_r: np.ndarray) -> np.ndarray:
        r""":math:`Y_\theta` [N m per unit of each parameter], shape (7, 10).

        The velocity terms are bilinear in :math:`(\dot q, \dot q_r)`, formed by
        polarisation as in :meth:`PointMassPayload.regressor`; parameters as there.
        """
        return self._regressor(*_state(_REFERENCE, q, dq, dq_r, ddq_r))

    def _regressor(self, q, dq, dq_r, ddq_r) -> np.ndarray:
        columns = self._columns
        inertial = pin.computeJointTorqueRegressor(self._model, self._data, q, _ZERO,
                                                   ddq_r)[:, columns]
        plus = pin.computeJointTorqueRegressor(self._free, self._free_data, q, dq + dq_r,
                                               _ZERO)[:, columns]
        minus = pin.computeJointTorqueRegressor(self._free, self._free_data, q, dq - dq_r,
                                                _ZERO)[:, columns]
        return (inertial + 0.25 * (plus - minus)) @ self._to_link


def _parameter_map(placement: pin.SE3) -> np.ndarray:
    """The (10, 10) matrix taking a body's parameters in the frame at ``placement``
    to the parameters of the same body in its parent's frame.

    The map is linear; it is found from ten bodies whose parameters span the space
    (seeded, so the same map every time), ``T = Theta_parent Theta^-1``.
    """
    rng = np.random.default_rng(0)
    bodies = []
    for _ in range(10):
        root = rng.standard_normal((3, 3))
        bodies.append(pin.Inertia(rng.uniform(0.5, 2.0), rng.uniform(-0.1, 0.1, 3),
                                  root @ root.T + np.eye(3)))
    local = np.column_stack([b.toDynamicParameters() for b in bodies])
    parent = np.column_stack([placement.act(b).toDynamicParameters() for b in bodies])
    return np.linalg.solve(local.T, parent.T).T


class PandaModel:
    r"""Rigid-body dynamics of the Panda with its identified inertials.

    Parameters
    ----------
    payload_mass : float
        A point mass at the grasp point [kg], in [0, 3] (the rated payload).
    finger_opening : float
        Opening of each finger [m]; the fingers are locked at it.

    Notes
    -----
    Queries accept ``q`` within the joint limits (give or take :data:`Q_TOLERANCE`)
    and velocities, accelerations and torques of magnitude up to
    1e6; anything else raises ValueError.
    :meth:`close` (or leaving a ``with`` block) ends the model's use: later queries
    raise :class:`~pandalab.errors.SimulationClosedError`.

    Examples
    --------
    >>> model = PandaModel()
    >>> M = model.mass_matrix(robot.Q_READY)
    >>> bool(np.all(np.linalg.eigvalsh(M) > 0))
    True
    """

    def __init__(self, payload_mass: float = 0.0,
                 finger_opening: float = robot.FINGER_OPENING_MAX):
        self.payload_mass = as_positive(payload_mass, "payload_mass", robot.RATED_PAYLOAD_KG,
                                        allow_zero=True)
        self.finger_opening = as_positive(finger_opening, "finger_opening",
                                          robot.FINGER_OPENING_MAX, allow_zero=True)
        self.limits = robot.joint_limits()
        model = rigid_body.with_point_mass(rigid_body.arm_model(self.finger_opening),
                                           self.payload_mass)
        # Each model with its own workspace: the arm with its payload, and the same
        # in zero gravity (its inverse dynamics at rest is the velocity term).
        self._arm, self._arm_data = model, model.createData()
        free = rigid_body.without_gravity(model)
        self._free, self._free_data = free, free.createData()
        self.payload = PointMassPayload(self.finger_opening)
        """What one more kilogram at the grasp point adds (:class:`PointMassPayload`)."""
        self._open = True

    def close(self) -> None:
        """End the model's use (closing twice is harmless)."""
        self._open = False

    def __enter__(self) -> PandaModel:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- boundary -----------------------------------------------------------
    def _q(self, q) -> np.ndarray:
        self._check_open()
        return _JOINT_ANGLES(q, "q")

    def _state(self, names: tuple[str, ...], q, *rates) -> tuple[np.ndarray, ...]:
        """The checks of a query: the queries inline the fast path, ``self._open and
        _VALID_STATE(q, *rates)``, and call this when it fails."""
        self._check_open()
        return _state(names, q, *rates)

    def _check_open(self) -> None:
        if not self._open:
            raise SimulationClosedError("this PandaModel is closed; create a new one")

    # -- queries ------------------------------------------------------------
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        r"""Joint-space inertia matrix.

        .. math:: M(q) \in \mathbb{R}^{7 \times 7}, \; M = M^\top \succ 0

        Parameters
        ----------
        q : ndarray, shape (7,)
            Joint angles [rad].

        Returns
        -------
        ndarray, shape (7, 7)
            [kg m^2].
        """
        return self._mass_matrix(self._q(q))

    def _mass_matrix(self, q: np.ndarray) -> np.ndarray:
        return pin.crba(self._arm, self._arm_data, q)

    def _bias(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        r""":math:`C\dot q + G`, the inverse dynamics at rest in acceleration."""
        return pin.rnea(self._arm, self._arm_data, q, dq, _ZERO)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Gravity torque :math:`G(q)` [N m], shape (7,)."""
        return pin.computeGeneralizedGravity(self._arm, self._arm_data, self._q(q))

    def coriolis_vector(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        r"""Velocity torque :math:`c = C(q, \dot q)\dot q` [N m], shape (7,): one query."""
        if not (self._open and _VALID_STATE(q, dq)):
            q, dq = self._state(("dq",), q, dq)
        return pin.rnea(self._free, self._free_data, q, dq, _ZERO)

    def christoffel(self, q: np.ndarray) -> np.ndarray:
        r"""Christoffel symbols of the first kind :math:`\Gamma_{ijk}(q)`, shape (7, 7, 7).

        Symmetric in the last two indices; ``C = christoffel(q) @ dq``. Column
        :math:`k` of the symbols is :math:`C(q, e_k)`, since :math:`C` is linear in
        :math:`\dot q`.
        """
        q = self._q(q)
        return np.stack([pin.computeCoriolisMatrix(self._arm, self._arm_data, q, e)
                         for e in np.eye(N)], axis=-1)

    def coriolis(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        r"""Coriolis and centrifugal matrix :math:`C(q, \dot q)`, shape (7, 7) [N m s].

        The Christoffel choice: :math:`\dot M - 2C` is skew-symmetric and
        :math:`C \dot q` equals the velocity terms of the inverse dynamics.
        """
        if not (self._open and _VALID_STATE(q, dq)):
            q, dq = self._state(("dq",), q, dq)
        return pin.computeCoriolisMatrix(self._arm, self._arm_data, q, dq)

    def _checked_reference(self, q, dq, dq_r, ddq_r):
        return self._state(_REFERENCE, q, dq, dq_r, ddq_r)

    def reference_torque(self, q: np.ndarray, dq: np.ndarray, dq_r: np.ndarray,
                         ddq_r: np.ndarray) -> np.ndarray:
        r"""The model term of the adaptive law, :math:`M\ddot q_r + C(q, \dot q)\dot q_r + G`.

        Three inverse-dynamics evaluations instead of the 7x7 :math:`C`: the
        velocity term is the symmetric bilinear form :math:`B(\dot q, \dot q_r) =
        C(q, \dot q)\dot q_r` with :math:`B(v, v) = c(q, v)`, so by polarisation
        :math:`B(a, b) = (c(q, a + b) - c(q, a - b))/4`, each :math:`c` in zero gravity.

        Parameters
        ----------
        q, dq : ndarray, shape (7,)
            Joint angles [rad] and velocities [rad/s].
        dq_r, ddq_r : ndarray, shape (7,)
            Reference velocity [rad/s] and acceleration [rad/s^2].

        Returns
        -------
        ndarray, shape (7,)
            [N m].
        """
        return self._reference_torque(*self._checked_reference(q, dq, dq_r, ddq_r))

    def _reference_torque(self, q, dq, dq_r, ddq_r) -> np.ndarray:
        velocity_term = (pin.rnea(self._free, self._free_data, q, dq + dq_r, _ZERO)
                         - pin.rnea(self._free, self._free_data, q, dq - dq_r, _ZERO))
        return pin.rnea(self._arm, self._arm_data, q, _ZERO, ddq_r) + 0.25 * velocity_term

    def payload_regressor(self, q: np.ndarray, dq: np.ndarray, dq_r: np.ndarray,
                          ddq_r: np.ndarray) -> np.ndarray:
        r"""Reference torque per kilogram of payload at the grasp point, :math:`Y_m` [N m/kg].

        The torque is linear in a point mass, so :math:`Y_m` is
        :meth:`reference_torque` of the arm's kinematics carrying one kilogram at
        the grasp point and nothing else: the payload's kinematics,
        :math:`J_p^\top(J_p\ddot q_r + \dot J_p\dot q_r - g)`
        (:func:`pandalab.control.point_mass_regressor`, which this equals to
        rounding).

        Parameters are as for :meth:`reference_torque`; returns shape (7,).
        """
        return self.payload._regressor(*self._checked_reference(q, dq, dq_r, ddq_r))

    def adaptive_terms(self, q: np.ndarray, dq: np.ndarray, dq_r: np.ndarray,
                       ddq_r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`reference_torque` and :meth:`payload_regressor` together, the inputs
        checked once: what the adaptive law needs each period.

        Returns
        -------
        reference : ndarray, shape (7,)
            [N m].
        Y_m : ndarray, shape (7,)
            [N m/kg].
        """
        return self._adaptive_terms(*self._checked_reference(q, dq, dq_r, ddq_r))

    def _adaptive_terms(self, q, dq, dq_r, ddq_r) -> tuple[np.ndarray, np.ndarray]:
        return self._reference_torque(q, dq, dq_r, ddq_r), self.payload._regressor(q, dq, dq_r,
                                                                                   ddq_r)

    def payload_dynamics(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r"""What one more kilogram at the grasp point adds to :math:`M` and to :math:`c + G`.

        .. math:: M_1 = J_p^\top J_p, \qquad b_1 = J_p^\top(\dot J_p \dot q - g)

        per kilogram (:meth:`PointMassPayload.dynamics`): for predicting the motion
        of the arm with an estimated payload (:func:`loaded_forward_dynamics`).

        Returns
        -------
        M_1 : ndarray, shape (7, 7)
            [kg m^2/kg].
        b_1 : ndarray, shape (7,)
            [N m/kg].
        """
        return self.payload._dynamics(*self._state(("dq",), q, dq))

    def inverse_dynamics(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        r"""Torque for a motion, :math:`\tau = M\ddot q + C\dot q + G` [N m], shape (7,)."""
        if not (self._open and _VALID_STATE(q, dq, ddq)):
            q, dq, ddq = self._state(("dq", "ddq"), q, dq, ddq)
        return pin.rnea(self._arm, self._arm_data, q, dq, ddq)

    def forward_dynamics(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        r"""Acceleration under a torque, :math:`\ddot q = M^{-1}(\tau - C\dot q - G)` [rad/s^2].

        Featherstone's articulated-body algorithm: :math:`O(n)`, no matrix inverted.
        """
        if not (self._open and _VALID_STATE(q, dq, tau)):
            q, dq, tau = self._state(("dq", "tau"), q, dq, tau)
        return pin.aba(self._arm, self._arm_data, q, dq, tau)

    def _forward_dynamics(self, q, dq, tau) -> np.ndarray:
        return pin.aba(self._arm, self._arm_data, q, dq, tau)

    def forward_dynamics_derivatives(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray
                                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        r"""The forward dynamics and its exact first derivatives (Pinocchio's analytical
        derivatives of the articulated-body algorithm).

        Returns
        -------
        ddq : ndarray, shape (7,)
            :math:`\ddot q = M^{-1}(\tau - C\dot q - G)` [rad/s^2].
        ddq_dq, ddq_dv : ndarray, shape (7, 7)
            :math:`\partial \ddot q / \partial q` [1/s^2] and
            :math:`\partial \ddot q / \partial \dot q` [1/s].
        M_inv : ndarray, shape (7, 7)
            :math:`\partial \ddot q / \partial \tau = M^{-1}` [1/(kg m^2)], symmetric.
        """
        q, dq, tau = self._state(("dq", "tau"), q, dq, tau)
        ddq_dq, ddq_dv, M_inv = pin.computeABADerivatives(self._arm, self._arm_data, q, dq, tau)
        return self._arm_data.ddq.copy(), ddq_dq.copy(), ddq_dv.copy(), M_inv.copy()


def loaded_forward_dynamics(model, payload: PointMassPayload, q: np.ndarray, dq: np.ndarray,
                            tau: np.ndarray, payload_mass: float) -> np.ndarray:
    r"""Acceleration of the arm of ``model`` carrying a point mass at the grasp point.

    .. math:: \ddot q = (M + m M_1)^{-1}\left(\tau - c - G - m\, b_1\right)

    with :math:`M_1, b_1` from ``payload`` (:meth:`PointMassPayload.dynamics`): what
    a joint filter predicts with once the hand holds an object whose mass the
    controller estimates.

    Parameters
    ----------
    model : object with ``mass_matrix(q)`` and ``inverse_dynamics(q, dq, ddq)``
        The arm without the payload (true or learned).
    payload : PointMassPayload
    q, dq, tau : ndarray, shape (7,)
        Joint angles [rad], velocities [rad/s] and torque [N m].
    payload_mass : float
        :math:`m` [kg], >= 0; at 0 this is ``model.forward_dynamics``.

    Returns
    -------
    ndarray, shape (7,)
        [rad/s^2].
    """
    q, dq, tau = _state(("dq", "tau"), q, dq, tau)
    m = as_positive(payload_mass, "payload_mass", allow_zero=True)
    return _loaded_forward_dynamics(model, payload, q, dq, tau, m)


def _loaded_forward_dynamics(model, payload: PointMassPayload, q: np.ndarray, dq: np.ndarray,
                             tau: np.ndarray, m: float) -> np.ndarray:
    """:func:`loaded_forward_dynamics` of checked inputs (a model's private twins of
    ``mass_matrix`` and of its inverse dynamics at rest, ``_bias``, where it has them)."""
    if hasattr(model, "_bias"):
        M, bias = model._mass_matrix(q), model._bias(q, dq)
    else:
        M, bias = model.mass_matrix(q), model.inverse_dynamics(q, dq, _ZERO)
    if m > 0:
        M_1, b_1 = payload._dynamics(q, dq)
        M, bias = M + m * M_1, bias + m * b_1
    return spd_solve(M, tau - bias)
