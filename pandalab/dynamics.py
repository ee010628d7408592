r"""The robot's own model of itself: :math:`M(q)\ddot q + C(q, \dot q)\dot q + G(q) = \tau`.

:class:`PandaModel` answers dynamics queries from the same URDF as the
simulator, in a PyBullet physics client of its own. It has to be its own client:
Bullet caches the model behind ``calculateInverseDynamics`` and
``calculateMassMatrix`` at the first query, so a mass changed later in the
simulator's client is seen by the simulation but not by these queries (bullet3
issue 4809).

The fingers are part of the model as they are of the simulator: both treat them
as locked to the hand (finger velocity and acceleration zero), so the 7x7
quantities here are those of the arm with the hand and fingers rigidly attached.

The Coriolis matrix is built from the Christoffel symbols of the first kind,

.. math:: C_{ij} = \sum_k \Gamma_{ijk} \dot q_k, \qquad
          \Gamma_{ijk} = \tfrac12 \left( \frac{\partial M_{ij}}{\partial q_k}
          + \frac{\partial M_{ik}}{\partial q_j} - \frac{\partial M_{jk}}{\partial q_i} \right),

the choice for which :math:`\dot M - 2C` is skew-symmetric. The symbols are read
off exact inverse-dynamics queries instead of differentiating :math:`M`
numerically: the velocity term :math:`c(q, \dot q) = \mathrm{ID}(q, \dot q, 0) - G(q)
= \sum_{jk} \Gamma_{ijk} \dot q_j \dot q_k` is a quadratic form in :math:`\dot q`
with the symbols (symmetric in :math:`j, k`) as its coefficients, so

.. math:: \Gamma_{\cdot jj} = c(q, e_j), \qquad
          \Gamma_{\cdot jk} = \tfrac12 \left( c(q, e_j + e_k) - c(q, e_j) - c(q, e_k) \right).
"""

from __future__ import annotations

import itertools

import numpy as np
import pybullet as p

from pandalab import robot
from pandalab._checks import RATE_BOUND, as_bounded_vector, as_joint_vector, as_positive
from pandalab._lifetime import OwnsClient
from pandalab.errors import SimulationClosedError

N = robot.N_JOINTS

Q_TOLERANCE = 0.05
"""How far outside the joint limits a queried ``q`` may be [rad]: measured and
estimated states overshoot the limits by noise and by Bullet's soft limit
constraints; the model's geometry stays valid there."""


def _rate(x, name: str) -> np.ndarray:
    """A velocity, acceleration or torque (7,), each entry within +-RATE_BOUND."""
    return as_bounded_vector(x, name, N, RATE_BOUND)


class PandaModel(OwnsClient):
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
        self._client = p.connect(p.DIRECT)
        c = self._client
        p.setGravity(*robot.GRAVITY, physicsClientId=c)
        self._body = self._load(self.payload_mass)
        self._unit_body: int | None = None     # one more kilogram, for payload_regressor

    def _load(self, payload_mass: float) -> int:
        body = p.loadURDF(str(robot.urdf_path()), useFixedBase=True,
                          flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=self._client)
        if payload_mass > 0:
            # Before the first query: Bullet caches the model there (see module doc).
            p.changeDynamics(body, 11, mass=payload_mass,
                             localInertiaDiagonal=[0.0, 0.0, 0.0], physicsClientId=self._client)
        return body

    # -- boundary -----------------------------------------------------------
    def _q(self, q) -> np.ndarray:
        if self._client is None:
            raise SimulationClosedError("this PandaModel is closed; create a new one")
        return as_joint_vector(q, "q", self.limits.q_min, self.limits.q_max, "rad",
                               tol=Q_TOLERANCE)

    def _full(self, x: np.ndarray, finger: float = 0.0) -> list[float]:
        """A 9-joint list for PyBullet (lists only: numpy arrays can segfault it)."""
        return [*x.tolist(), finger, finger]

    def _id(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray,
            body: int | None = None) -> np.ndarray:
        body = self._body if body is None else body
        tau = p.calculateInverseDynamics(body, self._full(q, self.finger_opening),
                                         self._full(dq), self._full(ddq),
                                         physicsClientId=self._client)
        return np.array(tau[:N])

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
        q = self._q(q)
        M = p.calculateMassMatrix(self._body, self._full(q, self.finger_opening),
                                  physicsClientId=self._client)
        return np.array(M)[:N, :N]

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Gravity torque :math:`G(q)` [N m], shape (7,)."""
        q = self._q(q)
        return self._id(q, np.zeros(N), np.zeros(N))

    def coriolis_vector(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        r"""Velocity torque :math:`c = C(q, \dot q)\dot q` [N m], shape (7,): one query."""
        q, dq = self._q(q), _rate(dq, "dq")
        return self._id(q, dq, np.zeros(N)) - self._id(q, np.zeros(N), np.zeros(N))

    def christoffel(self, q: np.ndarray) -> np.ndarray:
        r"""Christoffel symbols of the first kind :math:`\Gamma_{ijk}(q)`, shape (7, 7, 7).

        Symmetric in the last two indices; ``C = christoffel(q) @ dq``.
        """
        q = self._q(q)
        zero = np.zeros(N)
        g = self._id(q, zero, zero)
        eye = np.eye(N)
        c_single = [self._id(q, eye[j], zero) - g for j in range(N)]
        gamma = np.empty((N, N, N))
        for j in range(N):
            gamma[:, j, j] = c_single[j]
        for j, k in itertools.combinations(range(N), 2):
            c_pair = self._id(q, eye[j] + eye[k], zero) - g
            gamma[:, j, k] = gamma[:, k, j] = (c_pair - c_single[j] - c_single[k]) / 2
        return gamma

    def coriolis(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        r"""Coriolis and centrifugal matrix :math:`C(q, \dot q)`, shape (7, 7) [N m s].

        The Christoffel choice: :math:`\dot M - 2C` is skew-symmetric and
        :math:`C \dot q` equals the velocity terms of the inverse dynamics.
        """
        dq = _rate(dq, "dq")
        return self.christoffel(q) @ dq

    def reference_torque(self, q: np.ndarray, dq: np.ndarray, dq_r: np.ndarray,
                         ddq_r: np.ndarray) -> np.ndarray:
        r"""The model term of the adaptive law, :math:`M\ddot q_r + C(q, \dot q)\dot q_r + G`.

        Three inverse-dynamics queries instead of the 7x7 :math:`C` (28): the
        velocity term is the symmetric bilinear form :math:`B(\dot q, \dot q_r) =
        C(q, \dot q)\dot q_r` with :math:`B(v, v) = c(q, v)`, so by polarisation
        :math:`B(a, b) = (c(q, a + b) - c(q, a - b))/4`, in which :math:`G` cancels.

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
        q = self._q(q)
        dq, dq_r = _rate(dq, "dq"), _rate(dq_r, "dq_r")
        return self._reference_torque(q, dq, dq_r, _rate(ddq_r, "ddq_r"), self._body)

    def _reference_torque(self, q, dq, dq_r, ddq_r, body: int) -> np.ndarray:
        zero = np.zeros(N)
        velocity_term = (self._id(q, dq + dq_r, zero, body)
                         - self._id(q, dq - dq_r, zero, body)) / 4
        return self._id(q, zero, ddq_r, body) + velocity_term

    def payload_regressor(self, q: np.ndarray, dq: np.ndarray, dq_r: np.ndarray,
                          ddq_r: np.ndarray) -> np.ndarray:
        r"""Reference torque per kilogram of payload at the grasp point, :math:`Y_m` [N m/kg].

        The torque is linear in a point mass, so :math:`Y_m` is the difference of
        :meth:`reference_torque` between this model and a copy carrying one more
        kilogram: the arm's own terms cancel exactly, leaving the payload's
        kinematics, :math:`J_p^\top(J_p\ddot q_r + \dot J_p\dot q_r - g)`
        (:func:`pandalab.control.point_mass_regressor`, which this equals to
        rounding). Three inverse-dynamics queries in C++: a few times faster than
        the Jacobian and its derivative in numpy, which matters at 1 kHz.

        Parameters are as for :meth:`reference_torque`; returns shape (7,).
        """
        q = self._q(q)
        dq, dq_r = _rate(dq, "dq"), _rate(dq_r, "dq_r")
        ddq_r = _rate(ddq_r, "ddq_r")
        if self._unit_body is None:
            self._unit_body = self._load(self.payload_mass + 1.0)
        return (self._reference_torque(q, dq, dq_r, ddq_r, self._unit_body)
                - self._reference_torque(q, dq, dq_r, ddq_r, self._body))

    def adaptive_terms(self, q: np.ndarray, dq: np.ndarray, dq_r: np.ndarray,
                       ddq_r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`reference_torque` and :meth:`payload_regressor` together, in six
        inverse-dynamics queries instead of nine: what the adaptive law needs each period.

        Returns
        -------
        reference : ndarray, shape (7,)
            [N m].
        Y_m : ndarray, shape (7,)
            [N m/kg].
        """
        q = self._q(q)
        dq, dq_r = _rate(dq, "dq"), _rate(dq_r, "dq_r")
        ddq_r = _rate(ddq_r, "ddq_r")
        if self._unit_body is None:
            self._unit_body = self._load(self.payload_mass + 1.0)
        reference = self._reference_torque(q, dq, dq_r, ddq_r, self._body)
        return reference, self._reference_torque(q, dq, dq_r, ddq_r, self._unit_body) - reference

    def payload_dynamics(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r"""What one more kilogram at the grasp point adds to :math:`M` and to :math:`c + G`.

        .. math:: M_1 = J_p^\top J_p, \qquad b_1 = J_p^\top(\dot J_p \dot q - g)

        per kilogram, from the copy of the model that carries it (as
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
        if self._unit_body is None:
            self._unit_body = self._load(self.payload_mass + 1.0)
        zero = np.zeros(N)
        M = [np.array(p.calculateMassMatrix(body, self._full(q, self.finger_opening),
                                            physicsClientId=self._client))[:N, :N]
             for body in (self._unit_body, self._body)]
        bias = [self._id(q, dq, zero, body) for body in (self._unit_body, self._body)]
        return M[0] - M[1], bias[0] - bias[1]

    def inverse_dynamics(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        r"""Torque for a motion, :math:`\tau = M\ddot q + C\dot q + G` [N m], shape (7,)."""
        q = self._q(q)
        return self._id(q, _rate(dq, "dq"), _rate(ddq, "ddq"))

    def forward_dynamics(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        r"""Acceleration under a torque, :math:`\ddot q = M^{-1}(\tau - C\dot q - G)` [rad/s^2]."""
        q, dq, tau = self._q(q), _rate(dq, "dq"), _rate(tau, "tau")
        bias = self._id(q, dq, np.zeros(N))
        return np.linalg.solve(self.mass_matrix(q), tau - bias)
