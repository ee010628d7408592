r"""Kalman filters (filterpy) for the joints and for the object's position.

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

:class:`LandmarkFilter` is an extended Kalman filter on the object's world
position :math:`p`, a static landmark, observed through the camera as
:math:`z = h(p) = (u, v, \text{depth})` (:func:`pandalab.perception.project`), with
the error that every detection shares as a state beside it and the camera pose's
uncertainty, from the joint filter's covariance, in each detection's noise;
:class:`UnscentedLandmarkFilter` is the same model in an unscented Kalman filter.
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import (
    ExtendedKalmanFilter,
    KalmanFilter,
    MerweScaledSigmaPoints,
    UnscentedKalmanFilter,
)
from scipy import stats

from pandalab import kinematics, robot
from pandalab._checks import (
    MIN_STD,
    as_float_in,
    as_positive,
    as_spd_matrix,
    as_std,
    as_vector,
)
from pandalab._linalg import spd_inverse
from pandalab.dynamics import PointMassPayload, loaded_forward_dynamics
from pandalab.perception import Detection, back_project, project, project_jacobian

N = robot.N_JOINTS

SMALLEST_STD = MIN_STD
"""Smallest standard deviation the filters accept (1e-12): its square, 1e-24, is a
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
        kf = ReadingsFirstKalmanFilter(dim_x=2 * N, dim_z=N if self.sigma_dq is None else 2 * N,
                                       dim_u=N)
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
        if self.model is None:
            return np.zeros(N)
        # The estimate may overshoot a limit by noise; the model is queried inside them.
        q, dq = np.clip(self.q, self.limits.q_min, self.limits.q_max), self.dq
        if self.coulomb is not None:
            tau = tau - friction_estimate(self.coulomb, dq)
        if payload_mass == 0.0 or not self.carry_payload:
            return self.model.forward_dynamics(q, dq, tau)
        if self._payload_terms is None:
            self._payload_terms = PointMassPayload()
        return loaded_forward_dynamics(self.model, self._payload_terms, q, dq, tau,
                                       payload_mass)

    def predict(self, tau: np.ndarray, payload_mass: float = 0.0) -> None:
        """Propagate one period under the commanded torque ``tau`` [N m], shape (7,).

        ``payload_mass`` [kg], in [0, 10]: the estimated mass in the hand (ignored
        without a model, or when the filter was built with ``carry_payload=False``).
        """
        tau = as_vector(tau, "tau", N)
        payload_mass = as_float_in(payload_mass, "payload_mass", 0.0, 10.0, "kg")
        # x = F x + B u;  P = F P F' + Q
        self.kf.predict(u=self.predicted_acceleration(tau, payload_mass).reshape(-1, 1))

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

    Its :meth:`update` is filterpy's, Joseph form included, with the products by
    :math:`H` taken as slices: :math:`S = H P H^\top + R` is the leading block of
    :math:`P` plus :math:`R`, and :math:`P H^\top` is :math:`P`'s leading columns.
    Split in two, :meth:`innovation` then :meth:`correct`, it lets a gate use the
    same :math:`S^{-1}` as the gain. ``H`` is set at construction; an ``H`` put in
    its place later makes :meth:`update` filterpy's general one.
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


SHARED_BIAS_PIXEL = 0.4
"""Default standard deviation [px] of the centroid error that every detection of one
search shares (:class:`LandmarkFilter`): what the detector's centroid misses of the top
face's centre (where the renderer samples a pixel, perspective, the sides' pixels)
does not average over views a few centimetres apart. With the eye-in-hand camera of
:class:`pandalab.sim.CameraConfig` over the pick and place's object region
(``benchmarks/bench_landmark.py``), that shared error's RMS is about 0.55 px; the
views' differences let the filter estimate part of it, and 0.4 px brings the mean
NEES over 60 seeded calibration runs near its 3 degrees of freedom."""

SHARED_BIAS_DEPTH = 0.0025
"""Default standard deviation [m] of the depth error that every detection of one search
shares: the median over the top face's pixels, cut to the nearest ones
(``perception.detect(nearest_face=...)``), is biased by that cut. The RMS of that
shared error in the runs that set :data:`SHARED_BIAS_PIXEL`, at 1 cm depth noise."""


def projection_joint_jacobian(p_world, K: np.ndarray, q) -> np.ndarray:
    r"""Jacobian of the measurement of a fixed world point with respect to the joint
    angles that place the camera, :math:`\partial h / \partial q`, shape (3, 7).

    With :math:`h(p; q)` = ``perception.project(p, K, kinematics.fk(q, "camera"))``,
    the camera's twist :math:`(v, \omega) = J(q)\,\dot q`
    (:func:`pandalab.kinematics.jacobian`) moves the point in the camera's frame by
    :math:`\dot p_C = -R_{WC}^\top (v + \omega \times (p - t_{WC}))`, so

    .. math:: \frac{\partial h}{\partial q} = -\frac{\partial h}{\partial p}
              \left(J_v - [p - t_{WC}]_\times J_\omega\right),

    with :math:`\partial h/\partial p` from :func:`pandalab.perception.project_jacobian`.
    """
    T = kinematics.fk(q, "camera")
    J = kinematics.jacobian(q, "camera")
    r = as_vector(p_world, "p_world", 3) - T[:3, 3]
    skew = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
    return -project_jacobian(p_world, K, T) @ (J[:3] - skew @ J[3:])


class LandmarkFilter:
    r"""EKF of a static object's world position from camera detections.

    The state is the object's position :math:`p` and, unless both of its standard
    deviations are 0, the detection error that every detection shares,
    :math:`b = (b_u, b_v, b_\text{depth})`, which a filter of :math:`p` alone would take
    for independent noise and average away as :math:`1/n`, the way it averages the
    rest. Each detection measures

    .. math:: z = h(p; q) + b + w, \qquad
              w \sim \mathcal N\!\left(0,\; R + H_q P_{qq} H_q^\top\right),

    where :math:`R` = diag(sigma_pixel², sigma_pixel², sigma_depth²) is the detection's
    own noise and :math:`H_q P_{qq} H_q^\top` the camera pose's, from the joint
    filter's covariance :math:`P_{qq}` through :func:`projection_joint_jacobian`
    (when :meth:`update` is given ``q`` and ``P_q``). :math:`Q = 0`: the object
    does not move while it is looked for. :math:`b` is observable only as far as
    the views differ, so the covariance of :math:`p` stops shrinking at about the
    bias's size in the world, as the error does.

    Every standard deviation of the detection's own noise is at least
    :data:`SMALLEST_STD`; the shared bias's may be 0 (both 0: the filter of
    :math:`p` alone, the state and covariance of shape (3,) and (3, 3)).

    Parameters
    ----------
    p0 : ndarray, shape (3,)
        Prior position [m] (e.g. the first detection back-projected).
    sigma_p0 : float
        Prior standard deviation of each coordinate [m].
    sigma_pixel : float
        Standard deviation of one detection's centroid [px].
    sigma_depth : float
        Standard deviation of one detection's depth [m].
    sigma_bias_pixel : float
        Standard deviation of the centroid error shared by every detection [px], in
        [0, 100].
    sigma_bias_depth : float
        Standard deviation of the depth error shared by every detection [m], in [0, 1].

    Examples
    --------
    >>> from pandalab import kinematics, perception, robot
    >>> from pandalab.sim import CameraConfig
    >>> K, q = CameraConfig().intrinsics(), robot.Q_READY
    >>> T = kinematics.fk(q, "camera")
    >>> p = T[:3, 3] + T[:3, :3] @ [0.02, -0.01, 0.4]        # 0.4 m in front
    >>> u, v, depth = perception.project(p, K, T)
    >>> f = LandmarkFilter(p + 0.01)
    >>> f.update(perception.Detection(u, v, depth, 100, None), K, T,
    ...          q=q, P_q=np.eye(7) * 1e-8)
    True
    >>> bool(np.linalg.norm(f.p - p) < 0.01), f.P.shape
    (True, (3, 3))
    """

    def __init__(self, p0: np.ndarray, sigma_p0: float = 0.05, *, sigma_pixel: float = 1.0,
                 sigma_depth: float = 0.01, sigma_bias_pixel: float = SHARED_BIAS_PIXEL,
                 sigma_bias_depth: float = SHARED_BIAS_DEPTH):
        p0 = as_vector(p0, "p0", 3)
        variances = [as_std(sigma_p0, "sigma_p0", 10.0) ** 2] * 3
        bias = (as_float_in(sigma_bias_pixel, "sigma_bias_pixel", 0.0, 100.0, "px"),) * 2 + (
            as_float_in(sigma_bias_depth, "sigma_bias_depth", 0.0, 1.0, "m"),)
        self.dim_bias = 3 if any(bias) else 0
        if self.dim_bias:
            # A zero std kept at the floor: the UKF's sigma points need a Cholesky factor.
            variances += [max(s, SMALLEST_STD) ** 2 for s in bias]
        self.R = np.diag([as_std(sigma_pixel, "sigma_pixel", 100.0) ** 2] * 2
                         + [as_std(sigma_depth, "sigma_depth", 1.0) ** 2])
        self._build(np.r_[p0, np.zeros(self.dim_bias)], np.diag(variances))
        self.n_updates = 0

    def _build(self, x0: np.ndarray, P0: np.ndarray) -> None:
        self.ekf = ExtendedKalmanFilter(dim_x=len(x0), dim_z=3)
        self.ekf.x = x0.reshape(-1, 1)
        self.ekf.P = P0
        self.ekf.Q = np.zeros_like(P0)  # the object does not move while it is looked for
        self.ekf.R = self.R.copy()

    @classmethod
    def from_detection(cls, detection: Detection, K: np.ndarray, T_world_camera: np.ndarray,
                       *, q: np.ndarray | None = None, P_q: np.ndarray | None = None,
                       sigma_p0: float = 0.05, **noise) -> LandmarkFilter:
        """A filter that has fused its first detection: the prior at that detection
        back-projected, ``sigma_p0`` wide, then :meth:`update` with it, so that
        :attr:`P` is the detection's own covariance. ``noise`` takes the constructor's
        keyword arguments."""
        if detection is None:
            raise ValueError("detection must be a pandalab.perception.Detection, got None: "
                             "a filter needs a first detection")
        _check_detection(detection)
        p0 = back_project(detection.u, detection.v, detection.depth, K, T_world_camera)
        landmark = cls(p0, sigma_p0, **noise)
        landmark.update(detection, K, T_world_camera, q=q, P_q=P_q)
        return landmark

    @property
    def _x(self) -> np.ndarray:
        return self.ekf.x[:, 0]

    @property
    def _P(self) -> np.ndarray:
        return self.ekf.P

    @property
    def p(self) -> np.ndarray:
        """Estimated position [m], shape (3,)."""
        return self._x[:3].copy()

    @property
    def P(self) -> np.ndarray:
        """Covariance of the estimated position [m^2], shape (3, 3)."""
        return self._P[:3, :3].copy()

    @property
    def bias(self) -> np.ndarray:
        """Estimated shared detection error ``(b_u, b_v, b_depth)`` [px, px, m], shape (3,)
        (zeros without the bias state)."""
        return self._x[3:6].copy() if self.dim_bias else np.zeros(3)

    def measurement_noise(self, K: np.ndarray, q: np.ndarray | None = None,
                          P_q: np.ndarray | None = None) -> np.ndarray:
        r"""Covariance of one detection's independent error, :math:`R + H_q P_{qq}
        H_q^\top` [px², px², m²], shape (3, 3), :math:`H_q` at the current estimate
        (:math:`R` alone without ``P_q``)."""
        if P_q is None:
            return self.R.copy()
        if q is None:
            raise ValueError("q is required with P_q: the camera's Jacobian is taken at q")
        P_q = as_spd_matrix(P_q, "P_q", N)
        H_q = projection_joint_jacobian(self._x[:3], K, q)
        return self.R + H_q @ P_q @ H_q.T

    def _h(self, x: np.ndarray, K: np.ndarray, T: np.ndarray) -> np.ndarray:
        """The measurement a state predicts, ``project(p) + b``, shape (3,)."""
        z = project(x[:3], K, T)
        return z + x[3:6] if self.dim_bias else z

    def update(self, detection: Detection | None, K: np.ndarray,
               T_world_camera: np.ndarray, *, q: np.ndarray | None = None,
               P_q: np.ndarray | None = None) -> bool:
        """Fuse one detection seen from the camera pose ``T_world_camera``.

        ``q`` [rad], shape (7,), and ``P_q`` [rad²], shape (7, 7), are the joint
        estimate and its covariance that gave the pose (``T_world_camera`` =
        ``kinematics.fk(q, "camera")``; ``P_q`` the leading block of
        :attr:`JointFilter.P`): the pose's uncertainty then adds to the detection's
        noise. Without them the pose is taken as exact.

        Returns False (and changes nothing) for ``None``: no detection is not a
        measurement. A detection with a non-finite ``u`` or ``v``, or a depth
        outside (0, 1000] m, raises ValueError: it would make the estimate NaN.
        """
        if detection is None:
            return False
        _check_detection(detection)
        R = self.measurement_noise(K, q, P_q)
        self._fuse(detection.z, K, T_world_camera, R)
        self.n_updates += 1
        return True

    def _fuse(self, z: np.ndarray, K: np.ndarray, T: np.ndarray, R: np.ndarray) -> None:
        def h(x):
            return self._h(x[:, 0], K, T).reshape(-1, 1)

        def H(x):
            H_p = project_jacobian(x[:3, 0], K, T)
            return np.hstack([H_p, np.eye(3)]) if self.dim_bias else H_p

        # Linearise h at the prior: K = P H' (H P H' + R)^-1;  x = x + K (z - h(x))
        self.ekf.update(z.reshape(-1, 1), HJacobian=H, Hx=h, R=R)


class UnscentedLandmarkFilter(LandmarkFilter):
    r""":class:`LandmarkFilter`'s model in filterpy's unscented Kalman filter.

    Instead of linearising :math:`h` at the estimate, each update passes
    :math:`2n + 1` sigma points of the state (``MerweScaledSigmaPoints`` with
    :math:`\alpha = 1, \beta = 2, \kappa = 0`: all mean weights 0 or positive, the
    points :math:`\sqrt n` standard deviations out) through :math:`h` and takes
    the mean and covariance of what comes out. The camera pose's noise enters
    through the same :math:`H_q P_{qq} H_q^\top` as in the EKF. The constructor,
    :meth:`~LandmarkFilter.from_detection` and :meth:`~LandmarkFilter.update` are
    :class:`LandmarkFilter`'s.
    """

    def _build(self, x0: np.ndarray, P0: np.ndarray) -> None:
        n = len(x0)
        points = MerweScaledSigmaPoints(n, alpha=1.0, beta=2.0, kappa=0.0)
        self.ukf = UnscentedKalmanFilter(dim_x=n, dim_z=3, dt=1.0, hx=None,
                                         fx=lambda x, dt: x, points=points)
        self.ukf.x = x0.copy()
        self.ukf.P = P0
        self.ukf.Q = np.zeros_like(P0)   # the object does not move
        self.ukf.R = self.R.copy()

    @property
    def _x(self) -> np.ndarray:
        return self.ukf.x

    @property
    def _P(self) -> np.ndarray:
        return self.ukf.P

    def _fuse(self, z: np.ndarray, K: np.ndarray, T: np.ndarray, R: np.ndarray) -> None:
        # Q = 0: predict only draws the sigma points of the current estimate.
        self.ukf.predict()
        self.ukf.update(z, R=R, hx=lambda x: self._h(x, K, T))


def _check_detection(detection) -> None:
    """ValueError unless ``detection`` is a Detection with finite u, v and depth > 0."""
    if not isinstance(detection, Detection):
        raise ValueError(f"detection must be a pandalab.perception.Detection or None, got "
                         f"{type(detection).__name__}")
    for name in ("u", "v"):
        value = getattr(detection, name)
        if not np.isfinite(value):
            raise ValueError(f"detection.{name} = {value} px is not finite")
    as_float_in(detection.depth, "detection.depth", 0.0, 1e3, "m", open_lower=True)
