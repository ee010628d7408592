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
from pandalab._checks import RATE_BOUND, Bounds, as_bounded_vector, as_positive
from pandalab.errors import SimulationClosedError

N = robot.N_JOINTS

Q_TOLERANCE = 0.05
"""How far outside the joint limits a queried ``q`` may be [rad]: measured and
estimated states overshoot the limits by noise and by Bullet's soft limit
constraints; the model's geometry stays valid there."""

_JOINT_ANGLES = Bounds(robot.joint_limits().q_min, robot.joint_limits().q_max, "rad",
                       tol=Q_TOLERANCE)


def _rate(x, name: str) -> np.ndarray:
    """A velocity, acceleration or torque (7,), each entry within +-RATE_BOUND."""
    return as_bounded_vector(x, name, N, RATE_BOUND)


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
    :data:`pandalab._checks.RATE_BOUND`; anything else raises ValueError.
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
        arm = rigid_body.arm_model(self.finger_opening)
        model = rigid_body.with_point_mass(arm, self.payload_mass)
        unit = rigid_body.point_mass_only(arm)
        # Each model with its own workspace: the arm with its payload, the same in
        # zero gravity (velocity terms), and one kilogram alone (payload terms).
        self._models = {name: (m, m.createData()) for name, m in (
            ("arm", model), ("free", rigid_body.without_gravity(model)), ("unit", unit),
            ("unit_free", rigid_body.without_gravity(unit)))}
        self._arm, self._arm_data = self._models["arm"]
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
        if not self._open:
            raise SimulationClosedError("this PandaModel is closed; create a new one")
        return _JOINT_ANGLES(q, "q")

    def _rnea(self, which: str, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        model, data = self._models[which]
        return pin.rnea(model, data, q, dq, ddq)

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
        return pin.crba(self._arm, self._arm_data, self._q(q))

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Gravity torque :math:`G(q)` [N m], shape (7,)."""
        return pin.computeGeneralizedGravity(self._arm, self._arm_data, self._q(q))

    def coriolis_vector(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        r"""Velocity torque :math:`c = C(q, \dot q)\dot q` [N m], shape (7,): one query."""
        q, dq = self._q(q), _rate(dq, "dq")
        return self._rnea("free", q, dq, np.zeros(N))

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
        q, dq = self._q(q), _rate(dq, "dq")
        return pin.computeCoriolisMatrix(self._arm, self._arm_data, q, dq)

    def _checked_reference(self, q, dq, dq_r, ddq_r):
        return self._q(q), _rate(dq, "dq"), _rate(dq_r, "dq_r"), _rate(ddq_r, "ddq_r")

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
        return self._reference_torque("", *self._checked_reference(q, dq, dq_r, ddq_r))

    def _reference_torque(self, which: str, q, dq, dq_r, ddq_r) -> np.ndarray:
        """reference_torque of the arm (``which = ""``) or of the unit mass (``"unit"``)."""
        zero = np.zeros(N)
        free = f"{which}_free" if which else "free"
        velocity_term = (self._rnea(free, q, dq + dq_r, zero)
                         - self._rnea(free, q, dq - dq_r, zero)) / 4
        return self._rnea(which or "arm", q, zero, ddq_r) + velocity_term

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
        return self._reference_torque("unit", *self._checked_reference(q, dq, dq_r, ddq_r))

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
        state = self._checked_reference(q, dq, dq_r, ddq_r)
        return self._reference_torque("", *state), self._reference_torque("unit", *state)

    def payload_dynamics(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r"""What one more kilogram at the grasp point adds to :math:`M` and to :math:`c + G`.

        .. math:: M_1 = J_p^\top J_p, \qquad b_1 = J_p^\top(\dot J_p \dot q - g)

        per kilogram, from the model of that kilogram alone (as
        :meth:`payload_regressor`): for predicting the motion of the arm with an
        estimated payload (:class:`pandalab.control.EstimatedPayloadModel`).

        Returns
        -------
        M_1 : ndarray, shape (7, 7)
            [kg m^2/kg].
        b_1 : ndarray, shape (7,)
            [N m/kg].
        """
        q, dq = self._q(q), _rate(dq, "dq")
        unit, data = self._models["unit"]
        return pin.crba(unit, data, q), pin.rnea(unit, data, q, dq, np.zeros(N))

    def inverse_dynamics(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        r"""Torque for a motion, :math:`\tau = M\ddot q + C\dot q + G` [N m], shape (7,)."""
        q, dq, ddq = self._q(q), _rate(dq, "dq"), _rate(ddq, "ddq")
        return pin.rnea(self._arm, self._arm_data, q, dq, ddq)

    def forward_dynamics(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        r"""Acceleration under a torque, :math:`\ddot q = M^{-1}(\tau - C\dot q - G)` [rad/s^2].

        Featherstone's articulated-body algorithm: :math:`O(n)`, no matrix inverted.
        """
        q, dq, tau = self._q(q), _rate(dq, "dq"), _rate(tau, "tau")
        return pin.aba(self._arm, self._arm_data, q, dq, tau)
