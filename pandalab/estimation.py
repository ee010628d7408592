r"""Kalman filters (filterpy) for the joints.

:class:`JointFilter` estimates the arm's state :math:`x = [q, \dot q] \in \mathbb{R}^{14}`
from noisy encoder readings. Its prediction integrates an acceleration over one
step,

.. math:: x_{k+1} = F x_k + B \ddot q_k, \qquad
          F = \begin{bmatrix} I & \Delta t I \\ 0 & I \end{bmatrix}, \quad
          B = \begin{bmatrix} \Delta t^2 I \\ \Delta t I \end{bmatrix},

where :math:`\ddot q_k` is what the robot's model predicts from the commanded
torque, :math:`\ddot q = M^{-1}(\tau - C\dot q - G)` (or zero: the
constant-velocity model). :math:`B` follows the simulator's semi-implicit Euler
step, :math:`\dot q_{k+1} = \dot q_k + \Delta t \ddot q_k`,
:math:`q_{k+1} = q_k + \Delta t \dot q_{k+1}`; the exact integral of a constant
acceleration would put :math:`\tfrac12 \Delta t^2` in it, an error of
:math:`\tfrac12 \Delta t^2 \ddot q` per step that the light wrist joints, whose
accelerations reach tens of rad/s^2, turn into most of their estimation error.

The process noise is white acceleration noise,
:math:`Q = B B^\top \sigma_a^2`: the model's error as an acceleration. With the
model, :math:`\sigma_a` only has to cover what the model misses (friction, a
payload); without it, it must cover every acceleration the arm makes, so the
filter trusts its prediction less and the readings more.

Once the hand holds an object, the prediction takes its mass as an input,
``predict(tau, payload_mass)``: the controller's current estimate, passed in by
the robot's software each period (:class:`pandalab.loop.RobotSoftware`), so that
the filter never holds the controller.

:class:`LandmarkFilter`, the filter of the object's position, lives in
:mod:`pandalab.landmark` (imported here too, under its older address).
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy import stats

from pandalab import robot
from pandalab._checks import MIN_STD, as_float_in, as_positive, as_std, as_vector
from pandalab._linalg import spd_inverse
from pandalab.dynamics import PointMassPayload, _loaded_forward_dynamics
from pandalab.landmark import (  # noqa: F401  (their older address)
    SHARED_BIAS_DEPTH,
    SHARED_BIAS_PIXEL,
    LandmarkFilter,
    UnscentedLandmarkFilter,
    projection_joint_jacobian,
)

N = robot.N_JOINTS

SMALLEST_STD = MIN_STD
"""Smallest standard deviation the filters accept (1e-12). Its square, 1e-24, is a
normal float far from underflow (1e-300 squares to exactly 0, a singular innovation
covariance), and no real sensor is anywhere near as precise."""


MAX_REJECTIONS = 20
"""Readings in a row the gate of :class:`JointFilter` may refuse (20 ms at 1 kHz)."""

FRICTION_SMOOTHING_ESTIMATE = 0.01
"""Estimated velocity [rad/s] over which the joint filter's friction prediction
changes sign (tanh): wider than the controller's, because the estimate is noisy."""


def friction_estimate(coulomb: np.ndarray, dq: np.ndarray) -> np.ndarray:
    r"""Coulomb friction at an estimated velocity, :math:`\mu \odot \tanh(\dot q /
    v_\epsilon)` [N m], :math:`v_\epsilon` = :data:`FRICTION_SMOOTHING_ESTIMATE`.

    What the filter takes off a torque that compensates friction: otherwise it
    would predict the compensation as acceleration (in the wrist, 0.15 N m on
    0.007 kg m^2 is 20 rad/s^2).
    """
    return coulomb * np.tanh(dq / FRICTION_SMOOTHING_ESTIMATE)


def _input(tau, payload_mass) -> tuple[np.ndarray, float]:
    """The torque [N m] and payload [kg] of a prediction, checked."""
    return (as_vector(tau, "tau", N),
            as_float_in(payload_mass, "payload_mass", 0.0, 10.0, "kg"))


def gate_threshold(n: int = N, false_alarm: float = 1e-4) -> float:
    """Chi-square gate for ``n`` readings that a good reading exceeds with probability
    ``false_alarm``.

    Examples
    --------
    >>> round(gate_threshold(7, 1e-4), 2)
    29.88
    """
    return float(stats.chi2.ppf(1.0 - as_positive(false_alarm, "false_alarm", 0.5), n))


class JointFilter:
    r"""Kalman filter of the joint positions and velocities.

    Parameters
    ----------
    dt : float
        Filter period [s], the control period.
    sigma_q : float
        Standard deviation of the position readings [rad] (R = sigma_q^2 I), in
        [:data:`SMALLEST_STD`, 1] (a smaller one squares to a covariance that is
        singular, or zero). The other standard deviations have the same floor.
    model : object with ``forward_dynamics(q, dq, tau)``, optional
        The robot's model (:class:`~pandalab.dynamics.PandaModel` or a learned
        one); None gives the constant-velocity filter.
    sigma_acc : float
        Process noise as an acceleration [rad/s^2]. Defaults: 0.5 with a model
        (what it misses), 20 without (the arm's own accelerations).
    sigma_dq : float, optional
        Standard deviation of velocity readings [rad/s]; when given, updates use
        them too.
    q0, dq0 : ndarray, shape (7,), optional
        Initial estimate (default: the ready pose at rest), with standard
        deviations ``sigma_q`` and 0.1 rad/s.
    carry_payload : bool
        Whether the prediction carries the payload mass that :meth:`predict` is
        given (default). False predicts with the arm alone, the mistake that the
        chapter "Adaptive control with an unknown payload" shows.
    coulomb : array_like, shape (7,), optional
        Coulomb friction levels [N m] that the commanded torque compensates (as
        :class:`~pandalab.control.AdaptiveController` does): the prediction takes
        :func:`friction_estimate` off the torque. Needs ``model``.
    gate : float, optional
        Outlier gate: a reading whose innovation has a squared Mahalanobis
        distance :math:`y^\top S^{-1} y` above ``gate`` is rejected (for 7
        readings, :func:`gate_threshold` gives the chi-square quantile). After
        :data:`MAX_REJECTIONS` rejections in a row the next reading is taken
        anyway: then it is the estimate that is off, not the sensor.

    Examples
    --------
    >>> f = JointFilter(1e-3, sigma_q=1e-3)
    >>> f.predict(np.zeros(7))
    >>> f.update(robot.Q_READY + 1e-3)
    True
    >>> f.q.shape, f.dq.shape
    ((7,), (7,))
    """

    def __init__(self, dt: float, sigma_q: float, *, model=None,
                 sigma_acc: float | None = None, sigma_dq: float | None = None,
                 q0: np.ndarray | None = None, dq0: np.ndarray | None = None,
                 carry_payload: bool = True, coulomb=None, gate: float | None = None):
        self.dt = as_positive(dt, "dt", 1.0)
        # Each std at least MIN_STD: its square must not underflow to 0, which would
        # make R, and with it the innovation covariance, singular.
        self.sigma_q = as_std(sigma_q, "sigma_q", 1.0)
        self.model = model
        # The model's private twin for checked inputs, where it has one.
        self._forward_dynamics = (None if model is None else
                                  getattr(model, "_forward_dynamics", None)
                                  or model.forward_dynamics)
        default_acc = 0.5 if model is not None else 20.0
        self.sigma_acc = as_std(default_acc if sigma_acc is None else sigma_acc,
                                "sigma_acc", 1e4)
        self.sigma_dq = None if sigma_dq is None else as_std(sigma_dq, "sigma_dq", 10.0)
        self.limits = robot.joint_limits()
        q0 = robot.Q_READY if q0 is None else as_vector(q0, "q0", N)
        dq0 = np.zeros(N) if dq0 is None else as_vector(dq0, "dq0", N)
        self.kf = self._build(q0, dq0)
        self.coulomb = None if coulomb is None else as_vector(coulomb, "coulomb", N)
        if self.coulomb is not None and model is None:
            raise ValueError("coulomb needs a model: the constant-velocity filter predicts "
                             "no torque's effect")
        self.carry_payload = bool(carry_payload)
        self._payload_terms: PointMassPayload | None = None     # built at the first payload
        self.gate = None if gate is None else as_positive(gate, "gate", 1e6)
        self.rejected = 0          # readings refused by the gate, in total
        self._rejected_in_row = 0

    def _build(self, q0: np.ndarray, dq0: np.ndarray) -> KalmanFilter:
        dt, eye, zero = self.dt, np.eye(N), np.zeros((N, N))
        # Position readings alone keep every joint's filter apart (PerJointKalmanFilter).
        kf = (PerJointKalmanFilter(N) if self.sigma_dq is None
              else ReadingsFirstKalmanFilter(dim_x=2 * N, dim_z=2 * N, dim_u=N))
        kf.x = np.r_[q0, dq0].reshape(-1, 1)
        kf.F = np.block([[eye, dt * eye], [zero, eye]])
        kf.B = np.vstack([dt**2 * eye, dt * eye])
        kf.Q = kf.B @ kf.B.T * self.sigma_acc**2
        kf.P = np.diag(np.r_[np.full(N, self.sigma_q**2), np.full(N, 0.1**2)])
        if self.sigma_dq is None:
            kf.R = eye * self.sigma_q**2
        else:
            kf.R = np.diag(np.r_[np.full(N, self.sigma_q**2), np.full(N, self.sigma_dq**2)])
        return kf

    @property
    def q(self) -> np.ndarray:
        """Estimated joint angles [rad], shape (7,)."""
        return self.kf.x[:N, 0].copy()

    @property
    def dq(self) -> np.ndarray:
        """Estimated joint velocities [rad/s], shape (7,)."""
        return self.kf.x[N:, 0].copy()

    @property
    def P(self) -> np.ndarray:
        """Covariance of the estimate ``[q, dq]``, shape (14, 14)."""
        return self.kf.P.copy()

    def predicted_acceleration(self, tau: np.ndarray, payload_mass: float = 0.0) -> np.ndarray:
        """The model's :math:`\\ddot q` at the current estimate (zero without a model),
        with a point mass of ``payload_mass`` [kg] at the grasp point."""
        return self._predicted_acceleration(*_input(tau, payload_mass))

    def _predicted_acceleration(self, tau: np.ndarray, payload_mass: float) -> np.ndarray:
        if self.model is None:
            return np.zeros(N)
        # The estimate may overshoot a limit by noise; the model is queried inside them.
        x = self.kf.x[:, 0]
        q = np.minimum(np.maximum(x[:N], self.limits.q_min), self.limits.q_max)
        dq = x[N:].copy()
        if self.coulomb is not None:
            tau = tau - friction_estimate(self.coulomb, dq)
        if payload_mass == 0.0 or not self.carry_payload:
            return self._forward_dynamics(q, dq, tau)
        if self._payload_terms is None:
            self._payload_terms = PointMassPayload()
        return _loaded_forward_dynamics(self.model, self._payload_terms, q, dq, tau,
                                        payload_mass)

    def predict(self, tau: np.ndarray, payload_mass: float = 0.0) -> None:
        """Propagate one period under the commanded torque ``tau`` [N m], shape (7,).

        ``payload_mass`` [kg], in [0, 10]: the estimated mass in the hand (ignored
        without a model, or when the filter was built with ``carry_payload=False``).
        """
        self._predict(*_input(tau, payload_mass))

    def _predict(self, tau: np.ndarray, payload_mass: float) -> None:
        # x = F x + B u;  P = F P F' + Q
        self.kf.predict(u=self._predicted_acceleration(tau, payload_mass).reshape(-1, 1))

    def update(self, q_measured: np.ndarray, dq_measured: np.ndarray | None = None) -> bool:
        """Correct with one reading of the encoders (and of the velocities, if configured).

        Returns
        -------
        bool
            False when the gate rejected the reading (the estimate is unchanged).
        """
        z = as_vector(q_measured, "q_measured", N)
        if self.sigma_dq is not None:
            if dq_measured is None:
                raise ValueError("dq_measured is required: the filter was built with sigma_dq")
            z = np.r_[z, as_vector(dq_measured, "dq_measured", N)]
        y, S, S_inv = self.kf.innovation(z)
        if self.gate is not None and y @ S_inv @ y > self.gate:
            if self._rejected_in_row < MAX_REJECTIONS:
                self.rejected += 1
                self._rejected_in_row += 1
                return False
        self._rejected_in_row = 0
        # K = P H' S^-1;  x = x + K y;  P = (I - K H) P (I - K H)' + K R K'
        self.kf.correct(z, y, S, S_inv)
        return True

    def mahalanobis2(self, z: np.ndarray) -> float:
        r"""Squared Mahalanobis distance of a reading from the prediction, :math:`y^T S^{-1} y`.

        ``z`` holds the readings, the first ``len(z)`` states (:math:`H = [I \; 0]`).
        """
        y, _, S_inv = self.kf.innovation(as_vector(np.ravel(z), "z", self.kf.dim_z))
        return float(y @ S_inv @ y)


class ReadingsFirstKalmanFilter(KalmanFilter):
    r"""filterpy's linear Kalman filter for readings that are the first states,
    :math:`H = [I \; 0]`: the joint filter's case.

    Its ``update`` is filterpy's, Joseph form included, with the products by
    :math:`H` taken as slices: :math:`S = H P H^\top + R` is the leading block of
    :math:`P` plus :math:`R`, and :math:`P H^\top` is :math:`P`'s leading columns.
    Split in two, :meth:`innovation` then :meth:`correct`, it lets a gate use the
    same :math:`S^{-1}` as the gain. ``H`` is set at construction; an ``H`` put in
    its place later makes ``update`` filterpy's general one.
    """

    def __init__(self, dim_x: int, dim_z: int, dim_u: int = 0):
        super().__init__(dim_x=dim_x, dim_z=dim_z, dim_u=dim_u)
        self.H = self._readings_first = np.eye(dim_z, dim_x)

    def innovation(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``y = z - H x``, :math:`S` and :math:`S^{-1}` for readings ``z`` of shape (dim_z,)."""
        n = self.dim_z
        S = self.P[:n, :n] + self.R
        return z - self.x[:n, 0], S, spd_inverse(S)

    def correct(self, z: np.ndarray, y: np.ndarray, S: np.ndarray, S_inv: np.ndarray) -> None:
        """The update with :meth:`innovation`'s ``y``, ``S`` and ``S_inv`` for ``z``."""
        n, P = self.dim_z, self.P
        K = P[:, :n] @ S_inv
        I_KH = self._I.copy()
        I_KH[:, :n] -= K
        self.x = self.x + (K @ y)[:, None]
        self.P = I_KH @ P @ I_KH.T + K @ self.R @ K.T
        self.y, self.S, self.SI, self.K, self.z = y[:, None], S, S_inv, K, z[:, None].copy()
        self.x_post, self.P_post = self.x.copy(), self.P.copy()
        self._log_likelihood = self._likelihood = self._mahalanobis = None

    def update(self, z, R=None, H=None) -> None:
        """filterpy's update; with the filter's own ``R`` and ``H``, in slices."""
        if z is None or R is not None or H is not None or self.H is not self._readings_first:
            super().update(z, R, H)
            return
        z = np.reshape(np.asarray(z, dtype=float), self.dim_z)
        self.correct(z, *self.innovation(z))


class PerJointKalmanFilter(ReadingsFirstKalmanFilter):
    r"""filterpy's Kalman filter of ``n`` joints' angles and velocities that run apart.

    With :math:`x = [q, \dot q]`, :math:`H = [I \; 0]`,

    .. math:: F = \begin{bmatrix} I & f I \\ 0 & I \end{bmatrix}, \quad
              B = \begin{bmatrix} b_q I \\ b_v I \end{bmatrix}, \quad
              Q = \begin{bmatrix} Q_{qq} I & Q_{qv} I \\ Q_{qv} I & Q_{vv} I
              \end{bmatrix}

    and diagonal :math:`R` (scalars :math:`f, b, Q` and the entries of :math:`R`
    read from the matrices), a covariance made of four diagonal blocks,
    :math:`P = [\operatorname{diag} a, \operatorname{diag} b; \operatorname{diag} b,
    \operatorname{diag} c]`, stays so through every predict and update: the filter
    is ``n`` two-state filters that share only their input. :meth:`predict` and
    ``update`` then compute them on those diagonals, all joints at once,

    .. math:: a^- = a + 2 f b + f^2 c + Q_{qq}, \quad b^- = b + f c + Q_{qv}, \quad
              c^- = c + Q_{vv};
    .. math:: s = a + r, \quad k = (a, b)/s, \quad
              (a, b, c)^+ = (a r/s, \; b r/s, \; c - b^2/s),

    on filterpy's own ``x`` and ``P`` (changed in place), setting its ``K``, ``S``,
    ``SI``, ``y``, priors and posteriors as filterpy does. The update is filterpy's
    Joseph form for the optimal gain, written out per joint; both stay positive
    definite. While ``F``, ``B``, ``Q``, ``R``, ``H`` and ``P`` do not have that form
    (or one of them is replaced by a matrix that lacks it) the filter is
    filterpy's general one.

    Parameters
    ----------
    n : int
        Joints (the state has ``2 n`` entries, the readings and the input ``n``).
    """

    def __init__(self, n: int):
        super().__init__(dim_x=2 * n, dim_z=n, dim_u=n)
        self._checked: tuple | None = None      # the matrices the diagonals were read from
        self._diagonals: tuple | None = None

    def _per_joint(self) -> tuple | None:
        """The views and scalars of the per-joint form, or None where it does not hold."""
        c = self._checked
        if (c is None or self.P is not c[5] or self.x is not c[6] or self.Q is not c[2]
                or self.F is not c[0] or self.B is not c[1] or self.R is not c[3]
                or self.H is not c[4]):
            self._checked = (self.F, self.B, self.Q, self.R, self.H, self.P, self.x)
            self._diagonals = self._read_diagonals()
        return self._diagonals

    def _read_diagonals(self) -> tuple | None:
        n, F, B, Q, R, P = self.dim_z, self.F, self.B, self.Q, self.R, self.P
        eye, zero = np.eye(n), np.zeros((n, n))
        f, b_q, b_v = F[0, n], B[0, 0], B[n, 0]
        blocks = [Q[0, 0], Q[0, n], Q[n, n]]
        if not (self.H is self._readings_first and self._alpha_sq == 1.0
                and B.shape == (2 * n, n) and P.flags.c_contiguous and P.dtype == np.float64
                and self.x.shape == (2 * n, 1) and self.x.flags.c_contiguous
                and self.x.dtype == np.float64
                and np.array_equal(F, np.block([[eye, f * eye], [zero, eye]]))
                and np.array_equal(B, np.vstack([b_q * eye, b_v * eye]))
                and np.array_equal(Q, np.block([[blocks[0] * eye, blocks[1] * eye],
                                                [blocks[1] * eye, blocks[2] * eye]]))
                and np.array_equal(R, np.diag(np.diag(R)))
                and np.array_equal(P, _four_diagonals(P, n))):
            return None
        flat, step = P.reshape(-1), 2 * n + 1   # (i, j) of P is flat[2 n i + j]
        a, b, b_t, c = (flat[start:start + n * step:step]
                        for start in (0, n, 2 * n * n, 2 * n * n + n))
        # The same entries as joint j's 2x2 covariance P_j = per_joint[j], and x as
        # the rows (q, dq): views, so that the products below write into P and x.
        item = P.itemsize
        per_joint = np.lib.stride_tricks.as_strided(
            P, shape=(n, 2, 2), strides=(step * item, 2 * n * n * item, n * item))
        F_j = np.array([[1.0, f], [0.0, 1.0]])
        Q_j = np.array([[blocks[0], blocks[1]], [blocks[1], blocks[2]]])
        return (a, b, b_t, c, np.diag(R).copy(), per_joint, self.x.reshape(2, n),
                F_j, F_j.T.copy(), np.array([[b_q], [b_v]]), Q_j)

    def predict(self, u=None, B=None, F=None, Q=None) -> None:
        """filterpy's predict; per joint when it holds and no matrix is passed in."""
        diagonals = None if B is not None or F is not None or Q is not None or u is None \
            else self._per_joint()
        if diagonals is None:
            super().predict(u, B, F, Q)
            return
        *_, per_joint, rows, F_j, F_j_T, B_j, Q_j = diagonals
        rows[...] = F_j @ rows + B_j * np.reshape(u, -1)       # x = F x + B u
        per_joint[...] = F_j @ per_joint @ F_j_T + Q_j         # P = F P F' + Q
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()

    def correct(self, z: np.ndarray, y: np.ndarray, S: np.ndarray, S_inv: np.ndarray) -> None:
        """The update with :meth:`innovation`'s ``y``, ``S`` and ``S_inv`` for ``z``."""
        diagonals = self._per_joint()
        if diagonals is None:
            super().correct(z, y, S, S_inv)
            return
        a, b, b_t, c, r, *_ = diagonals
        n, s = self.dim_z, S.diagonal()
        k_q, k_v = a / s, b / s
        self.x[:n, 0] += k_q * y
        self.x[n:, 0] += k_v * y
        K = np.zeros((2 * n, n))
        flat = K.reshape(-1)          # (i, i) and (n + i, i) of K
        flat[:n * n:n + 1] = k_q
        flat[n * n::n + 1] = k_v
        c -= k_v * b
        shrink = r / s
        a *= shrink
        b *= shrink
        b_t[:] = b
        self.y, self.S, self.SI, self.K, self.z = y[:, None], S, S_inv, K, z[:, None].copy()
        self.x_post, self.P_post = self.x.copy(), self.P.copy()
        self._log_likelihood = self._likelihood = self._mahalanobis = None

    def innovation(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``y = z - H x``, :math:`S` and :math:`S^{-1}` (diagonal, per joint)."""
        diagonals = self._per_joint()
        if diagonals is None:
            return super().innovation(z)
        s = diagonals[0] + diagonals[4]
        return z - self.x[:self.dim_z, 0], _diagonal_matrix(s), _diagonal_matrix(1.0 / s)


def _diagonal_matrix(d: np.ndarray) -> np.ndarray:
    """``np.diag(d)`` of a vector, without its dispatch."""
    n = len(d)
    D = np.zeros((n, n))
    D.reshape(-1)[::n + 1] = d
    return D


def _four_diagonals(P: np.ndarray, n: int) -> np.ndarray:
    """``P`` with only the diagonals of its four (n, n) blocks kept."""
    mask = np.tile(np.eye(n, dtype=bool), (2, 2))
    return np.where(mask, P, 0.0)
