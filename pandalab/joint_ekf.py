r"""An extended Kalman filter of the arm's state and of the torque its model misses.

:class:`JointEKF` estimates :math:`x = [q, \dot q, d] \in \mathbb{R}^{21}` from noisy
encoder readings, where :math:`d` is a joint-torque disturbance: whatever the
robot's model does not explain (an unknown payload, friction, the learned
model's error). Its prediction is the simulator's own semi-implicit Euler step of
the model's forward dynamics under the commanded torque plus :math:`d`,

.. math:: a = f(q, \dot q, \tau + d), \quad \dot q^+ = \dot q + \Delta t\, a, \quad
          q^+ = q + \Delta t\, \dot q^+, \quad d^+ = d + w, \quad
          w \sim N(0, \sigma_d^2 \Delta t\, I),

and its covariance propagates with the Jacobian of that step at the estimate,

.. math:: F = \begin{bmatrix}
          I + \Delta t^2 A_q & \Delta t I + \Delta t^2 A_{\dot q} & \Delta t^2 M^{-1} \\
          \Delta t A_q & I + \Delta t A_{\dot q} & \Delta t M^{-1} \\
          0 & 0 & I \end{bmatrix}, \qquad
          A_q = \frac{\partial a}{\partial q}, \;
          A_{\dot q} = \frac{\partial a}{\partial \dot q}, \;
          M^{-1} = \frac{\partial a}{\partial \tau},

:math:`P^- = F P F^\top + Q`. The model supplies the derivatives
(``forward_dynamics_derivatives``: Pinocchio's analytical ones for
:class:`~pandalab.dynamics.PandaModel`, those of the cached learned terms for
:class:`~pandalab.control.CachedModel`). The readings are the first seven states,
:math:`H = [I \; 0 \; 0]`, so the update is filterpy's linear one
(:class:`~pandalab.estimation.ReadingsFirstKalmanFilter`).

:class:`pandalab.estimation.JointFilter` is the simpler filter the chapter starts
from: the model's acceleration as a known input and the constant kinematic
:math:`F` (the :math:`A` blocks dropped), no disturbance state.
"""

from __future__ import annotations

import numpy as np

from pandalab import robot
from pandalab._checks import as_positive, as_std, as_vector
from pandalab.estimation import (
    FRICTION_SMOOTHING_ESTIMATE,
    MAX_REJECTIONS,
    ReadingsFirstKalmanFilter,
    friction_estimate,
    gate_threshold,
)

N = robot.N_JOINTS

GATE_FALSE_ALARM = 1e-6
"""Probability that the default gate refuses a good reading: about one in a
thousand seconds of readings at 1 kHz."""


class JointEKF:
    r"""Extended Kalman filter of the joint positions and velocities and of a
    joint-torque disturbance.

    Parameters
    ----------
    dt : float
        Filter period [s], the control period, in (0, 1].
    sigma_q : float
        Standard deviation of the position readings [rad], in [1e-12, 1].
    model : object with ``forward_dynamics_derivatives(q, dq, tau)``
        The robot's model (:class:`~pandalab.dynamics.PandaModel`, or a learned one
        through :class:`~pandalab.control.CachedModel`).
    sigma_acc : float
        White acceleration noise [rad/s^2] on every joint: what the model misses
        that is not a slowly varying torque.
    sigma_disturbance : float
        Random-walk intensity of the disturbance [N m/sqrt(s)]: how fast what the
        model misses may change. 0 keeps the disturbance at its prior (a constant).
    disturbance_std : float or array_like, shape (7,)
        Prior standard deviation of the disturbance [N m] (its prior mean is 0).
    disturbance : bool
        Whether the filter has the disturbance state (21 states) or not (14).
    q0, dq0 : ndarray, shape (7,), optional
        Initial estimate (default: the ready pose at rest), with standard
        deviations ``sigma_q`` and ``sigma_dq0``.
    sigma_dq0 : float
        Prior standard deviation of the velocities [rad/s].
    coulomb : array_like, shape (7,), optional
        Coulomb friction levels [N m] that the commanded torque compensates: the
        prediction takes :func:`~pandalab.estimation.friction_estimate` off it, and
        its derivative in :math:`\dot q` is part of :math:`A_{\dot q}`.
    gate : float, optional
        Outlier gate on the squared Mahalanobis distance of a reading (the NIS):
        default the :math:`\chi^2(7)` quantile that a good reading exceeds with
        probability :data:`GATE_FALSE_ALARM`. After
        :data:`~pandalab.estimation.MAX_REJECTIONS` refusals in a row the next
        reading is taken anyway.

    Attributes
    ----------
    nis : float
        The NIS :math:`y^\top S^{-1} y` of the last reading (gated or not).
    rejected : int
        Readings the gate refused, in total.

    Examples
    --------
    >>> from pandalab.dynamics import PandaModel
    >>> with PandaModel() as model:
    ...     f = JointEKF(1e-3, 1e-3, model=model)
    ...     f.predict(model.gravity(robot.Q_READY))
    ...     f.update(robot.Q_READY + 1e-3)
    ...     f.P.shape, f.disturbance_estimate.shape
    True
    ((21, 21), (7,))
    """

    carry_payload = False
    """The payload's torque is in the disturbance state: :meth:`predict` takes no mass."""

    def __init__(self, dt: float, sigma_q: float, *, model, sigma_acc: float = 1e-4,
                 sigma_disturbance: float = 1.0, disturbance_std=1.0, disturbance: bool = True,
                 q0: np.ndarray | None = None, dq0: np.ndarray | None = None,
                 sigma_dq0: float = 0.01, coulomb=None, gate: float | None = None):
        if not hasattr(model, "forward_dynamics_derivatives"):
            raise ValueError(f"model must offer forward_dynamics_derivatives(q, dq, tau); a "
                             f"{type(model).__name__} does not (wrap it in "
                             "pandalab.control.CachedModel)")
        self.dt = as_positive(dt, "dt", 1.0)
        self.sigma_q = as_std(sigma_q, "sigma_q", 1.0)
        self.model = model
        self.sigma_acc = as_positive(sigma_acc, "sigma_acc", 1e4, allow_zero=True)
        self.sigma_disturbance = as_positive(sigma_disturbance, "sigma_disturbance", 1e3,
                                             allow_zero=True)
        self.n = 3 * N if disturbance else 2 * N
        self.coulomb = None if coulomb is None else as_vector(coulomb, "coulomb", N)
        self.gate = gate_threshold(N, GATE_FALSE_ALARM) if gate is None else as_positive(
            gate, "gate", 1e6)
        self.limits = robot.joint_limits()
        q0 = robot.Q_READY if q0 is None else as_vector(q0, "q0", N)
        dq0 = np.zeros(N) if dq0 is None else as_vector(dq0, "dq0", N)
        prior = [np.full(N, self.sigma_q), np.full(N, as_std(sigma_dq0, "sigma_dq0", 10.0))]
        if disturbance:
            prior.append(np.broadcast_to(np.asarray(disturbance_std, dtype=float), (N,)))
            as_vector(prior[-1], "disturbance_std", N)
            if np.any(prior[-1] <= 0):
                raise ValueError(f"disturbance_std must be > 0, got {disturbance_std}")
        self.kf = ReadingsFirstKalmanFilter(dim_x=self.n, dim_z=N)
        self.kf.x = np.r_[q0, dq0, np.zeros(self.n - 2 * N)].reshape(-1, 1)
        self.kf.P = np.diag(np.concatenate(prior) ** 2)
        self.kf.R = np.eye(N) * self.sigma_q**2
        self.kf.Q = self._process_noise()
        self.nis = 0.0
        self.rejected = 0
        self._rejected_in_row = 0

    def _process_noise(self) -> np.ndarray:
        dt, Q = self.dt, np.zeros((self.n, self.n))
        B = np.vstack([dt**2 * np.eye(N), dt * np.eye(N)])
        Q[:2 * N, :2 * N] = B @ B.T * self.sigma_acc**2
        Q[2 * N:, 2 * N:] = np.eye(self.n - 2 * N) * self.sigma_disturbance**2 * dt
        return Q

    @property
    def q(self) -> np.ndarray:
        """Estimated joint angles [rad], shape (7,)."""
        return self.kf.x[:N, 0].copy()

    @property
    def dq(self) -> np.ndarray:
        """Estimated joint velocities [rad/s], shape (7,)."""
        return self.kf.x[N:2 * N, 0].copy()

    @property
    def disturbance_estimate(self) -> np.ndarray:
        """Estimated joint-torque disturbance [N m], shape (7,) (zeros without the state)."""
        return self.kf.x[2 * N:, 0].copy() if self.n > 2 * N else np.zeros(N)

    @property
    def P(self) -> np.ndarray:
        """Covariance of ``[q, dq, d]`` (or ``[q, dq]``), shape (21, 21) or (14, 14)."""
        return self.kf.P.copy()

    def predict(self, tau: np.ndarray) -> None:
        """Propagate one period under the commanded torque ``tau`` [N m], shape (7,)."""
        tau = as_vector(tau, "tau", N)
        x, dt = self.kf.x[:, 0], self.dt
        # The estimate may overshoot a limit by noise; the model is queried inside them.
        q = np.clip(x[:N], self.limits.q_min, self.limits.q_max)
        dq, d = x[N:2 * N], x[2 * N:]
        if d.size:
            tau = tau + d
        if self.coulomb is not None:
            tau = tau - friction_estimate(self.coulomb, dq)
        a, A_q, A_dq, M_inv = self.model.forward_dynamics_derivatives(q, dq, tau)
        if self.coulomb is not None:
            slope = self.coulomb / FRICTION_SMOOTHING_ESTIMATE / np.cosh(
                dq / FRICTION_SMOOTHING_ESTIMATE) ** 2
            A_dq = A_dq - M_inv * slope
        dq_next = dq + dt * a
        self.kf.x = np.r_[x[:N] + dt * dq_next, dq_next, d].reshape(-1, 1)
        F = self._jacobian(A_q, A_dq, M_inv)
        self.kf.F = F
        self.kf.P = F @ self.kf.P @ F.T + self.kf.Q
        self.kf.x_prior, self.kf.P_prior = self.kf.x.copy(), self.kf.P.copy()

    def _jacobian(self, A_q: np.ndarray, A_dq: np.ndarray, M_inv: np.ndarray) -> np.ndarray:
        """:math:`F`, the Jacobian of one semi-implicit Euler step."""
        dt, eye, F = self.dt, np.eye(N), np.eye(self.n)
        velocity = np.hstack([dt * A_q, eye + dt * A_dq, dt * M_inv][: self.n // N])
        F[N:2 * N] = velocity
        F[:N, :N] += dt * velocity[:, :N]          # q+ = q + dt dq+
        F[:N, N:] = dt * velocity[:, N:]
        return F

    def update(self, q_measured: np.ndarray) -> bool:
        """Correct with one reading of the encoders.

        Returns
        -------
        bool
            False when the gate refused the reading (the estimate is unchanged).
        """
        z = as_vector(q_measured, "q_measured", N)
        y, S, S_inv = self.kf.innovation(z)
        self.nis = float(y @ S_inv @ y)
        if self.nis > self.gate and self._rejected_in_row < MAX_REJECTIONS:
            self.rejected += 1
            self._rejected_in_row += 1
            return False
        self._rejected_in_row = 0
        self.kf.correct(z, y, S, S_inv)
        return True
