r"""Kalman filters (filterpy) of the object's position from the hand camera's detections.

:class:`LandmarkFilter` is an extended Kalman filter on the object's world
position :math:`p`, a static landmark, observed through the camera as
:math:`z = h(p) = (u, v, \text{depth})` (:func:`pandalab.perception.project`), with
the error that every detection shares as a state beside it and the camera pose's
uncertainty, from the joint filter's covariance, in each detection's noise;
:class:`UnscentedLandmarkFilter` is the same model in an unscented Kalman filter.
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

from pandalab import kinematics, robot
from pandalab._checks import MIN_STD, as_float_in, as_spd_matrix, as_std, as_vector
from pandalab.perception import Detection, back_project, project, project_jacobian

N = robot.N_JOINTS

SMALLEST_STD = MIN_STD
"""Smallest standard deviation of a detection's own noise that the filters accept (1e-12)."""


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
        :attr:`JointFilter.P <pandalab.estimation.JointFilter.P>`): the pose's uncertainty then
        adds to the detection's noise. Without them the pose is taken as exact.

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
