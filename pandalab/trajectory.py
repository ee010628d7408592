r"""Joint trajectories within the Panda's limits, and straight Cartesian segments.

:func:`time_parameterize` turns a joint path (waypoints from a planner, or from
:func:`cartesian_segment`) into a :class:`JointTrajectory`: desired joint angles,
velocities and accelerations :math:`q_d(t), \dot q_d(t), \ddot q_d(t)` that pass
through every waypoint, start and end at rest, are continuous up to the
acceleration (the adaptive controller feeds :math:`\ddot q_d` forward) and stay
within ``robot.joint_limits()``'s velocity and acceleration limits.

Design
------
The path is cut into *runs*, rest-to-rest pieces: the arm stops where one run
ends and the next begins.  Each run is a geometric curve :math:`P(u)` through its
waypoints (a cubic spline in the chord length :math:`u` [rad], so :math:`C^2`; two
waypoints give the straight segment) travelled with a minimum-jerk time law

.. math::

    u(t) = U\, m(t / T), \qquad m(\tau) = 10\tau^3 - 15\tau^4 + 6\tau^5 ,

which has zero velocity and acceleration at both ends of the run, so

.. math::

    q_d = P(u), \qquad \dot q_d = P'(u)\,\dot u, \qquad
    \ddot q_d = P''(u)\,\dot u^2 + P'(u)\,\ddot u

are continuous across runs too.  Velocities scale with :math:`1/T` and
accelerations with :math:`1/T^2`, so the shortest duration :math:`T` of a run
within the limits follows from one dense evaluation at :math:`T = 1`.

The whole path starts as one run; a run whose spline strays more than
``max_deviation`` from the straight segments between its waypoints, or leaves the
joint limits, is split at its sharpest corner, until every run is acceptable (a
run of two waypoints is its straight segment).

Trade-offs: at a stop the path is followed exactly (the straight joint-space
segment a planner checked for collisions), but stopping costs time; through the
waypoints of a run the arm keeps moving, at most ``max_deviation`` off the segments.
Planner paths turn sharply at their few waypoints after shortcutting, so they stop
there; the many nearly collinear waypoints of a Cartesian segment form one run.  One
time law per run is not time-optimal (only the most demanding point of a run meets a
limit), and the jerk is bounded but jumps at the waypoints and at the ends.

Units: radians and seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

from pandalab import kinematics, robot
from pandalab._checks import as_count, as_joint_vector, as_positive, check_within
from pandalab.errors import IKError

_LIMITS = robot.joint_limits()
_MIN_SEGMENT = 1e-12      # waypoints closer than this [rad] are one waypoint
_LIMIT_TOL = 1e-9         # rounding accepted at the joint limits, as in kinematics
_SAMPLES_PER_RUN = 2000   # evaluations of a run at T = 1 for its duration ...
_SAMPLES_PER_SEGMENT = 32  # ... plus these per segment between its waypoints
_DURATION_MARGIN = 1.01   # headroom for peaks between the samples
_CARTESIAN_STEP = 0.005   # default spacing of cartesian_segment's points [m] ...
_CARTESIAN_ANGLE_STEP = 0.05   # ... and [rad]
MAX_CARTESIAN_POINTS = 2000
"""Most points of :func:`cartesian_segment` (10 m at the default 5 mm spacing, five times
the Panda's reach). A goal that needs more is not one the arm can reach (ValueError)."""


# --------------------------------------------------------------------------- #
# The minimum-jerk time law m(tau) and its derivatives
# --------------------------------------------------------------------------- #

def _min_jerk(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r""":math:`m, m', m''` of :math:`m(\tau) = 10\tau^3 - 15\tau^4 + 6\tau^5`."""
    t2 = tau * tau
    m = t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2)
    dm = 30.0 * t2 * (1.0 - tau) ** 2
    ddm = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)
    return m, dm, ddm


def _min_jerk_inverse(fraction: np.ndarray) -> np.ndarray:
    """tau with m(tau) = fraction, by bisection (m is strictly increasing on [0, 1])."""
    lo, hi = np.zeros_like(fraction), np.ones_like(fraction)
    for _ in range(60):                      # 2^-60: below the rounding of tau
        mid = 0.5 * (lo + hi)
        below = _min_jerk(mid)[0] < fraction
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    return 0.5 * (lo + hi)


# --------------------------------------------------------------------------- #
# Runs: rest-to-rest pieces of the trajectory
# --------------------------------------------------------------------------- #

@dataclass(frozen=True, eq=False)
class _Curve:
    """Cubic spline P(u) through m waypoints in their chord length u [rad]."""

    u: np.ndarray            # knots, (m,), u[0] = 0, u[-1] = U
    c: np.ndarray            # coefficients, (4, m - 1, 7): P = c0 x^3 + c1 x^2 + c2 x + c3

    @property
    def U(self) -> float:
        return float(self.u[-1])

    @classmethod
    def through(cls, points: np.ndarray) -> _Curve:
        """The curve through ``points`` (m, 7), m >= 2."""
        u = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
        # not-a-knot: two points give the straight segment, three a parabola.
        return cls(u, CubicSpline(u, points, bc_type="not-a-knot").c)

    def derivatives(self, u: np.ndarray):
        """P, P', P'' at ``u`` (n,), three (n, 7) arrays (Horner's rule on the pieces)."""
        i = np.clip(np.searchsorted(self.u, u, side="right") - 1, 0, len(self.u) - 2)
        x = (u - self.u[i])[:, None]
        c0, c1, c2, c3 = self.c[:, i]
        return (((c0 * x + c1) * x + c2) * x + c3, (3.0 * c0 * x + 2.0 * c1) * x + c2,
                6.0 * c0 * x + 2.0 * c1)

    def within_limits(self) -> bool:
        """Whether P stays within the joint limits (exactly: the extrema of each cubic
        piece are at its ends or at the roots of its derivative, a quadratic)."""
        c0, c1, c2, c3 = self.c                         # each (m - 1, 7), x in [0, h]
        h = np.diff(self.u)[:, None]
        a, b = 3.0 * c0, 2.0 * c1                       # P' = a x^2 + b x + c2
        disc = np.sqrt(np.maximum(b * b - 4.0 * a * c2, 0.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            # -c2 / b is the root when a = 0; otherwise it only adds a value of P to check.
            roots = [(-b + disc) / (2.0 * a), (-b - disc) / (2.0 * a), -c2 / b, h]
        values = [c3]
        for x in roots:
            x = np.where(np.isfinite(x) & (x > 0.0) & (x <= h), x, 0.0)
            values.append(((c0 * x + c1) * x + c2) * x + c3)
        values = np.stack(values)
        return bool(np.all(values >= _LIMITS.q_min - _LIMIT_TOL)
                    and np.all(values <= _LIMITS.q_max + _LIMIT_TOL))

    def deviation(self) -> float:
        """Largest distance [rad] of P from the straight segments between its waypoints
        (sampled, 32 points a segment)."""
        x = np.diff(self.u)[:, None] * np.linspace(0.0, 1.0, _SAMPLES_PER_SEGMENT)
        c0, c1, c2, c3 = (c[:, None, :] for c in self.c)      # (m - 1, 1, 7)
        x = x[:, :, None]
        v = ((c0 * x + c1) * x + c2) * x                      # P - w_i, (m - 1, S, 7)
        d = v[:, -1:, :]                                      # w_{i+1} - w_i
        s = np.clip(np.sum(v * d, axis=2, keepdims=True) / np.sum(d * d, axis=2, keepdims=True),
                    0.0, 1.0)
        return float(np.linalg.norm(v - s * d, axis=2).max())

    def knot_taus(self) -> np.ndarray:
        """Normalised times at which a run along the curve passes its waypoints, (m,)."""
        tau = _min_jerk_inverse(self.u / self.U)
        tau[0], tau[-1] = 0.0, 1.0                    # exactly, not to the bisection's 1e-18
        return tau

    def state(self, tau: np.ndarray, T: float):
        r"""q, dq, ddq of the run :math:`P(U m(\tau))` of duration T [s] at normalised
        times ``tau`` (n,): three (n, 7) arrays."""
        m, dm, ddm = _min_jerk(tau)
        du, ddu = self.U * dm / T, self.U * ddm / T**2    # u' and u'' in time
        P, dP, ddP = self.derivatives(self.U * m)
        return P, dP * du[:, None], ddP * (du**2)[:, None] + dP * ddu[:, None]


@dataclass(frozen=True, eq=False)
class _Run:
    """One rest-to-rest piece: q_d(t) = P(U m((t - t0) / T)) for t in [t0, t0 + T]."""

    curve: _Curve
    t0: float                # start time [s]
    T: float                 # duration [s]

    def state(self, t: np.ndarray):
        return self.curve.state(np.clip((t - self.t0) / self.T, 0.0, 1.0), self.T)


def _duration(curve: _Curve, dq_max: np.ndarray, ddq_max: np.ndarray) -> float:
    r"""Shortest duration [s] of a run along ``curve`` within the limits.

    .. math::

        T = \max\Big(\max_\tau \max_j \frac{|\dot q_j(\tau; 1)|}{\dot q_{j,\max}},\;
                     \sqrt{\max_\tau \max_j \frac{|\ddot q_j(\tau; 1)|}{\ddot q_{j,\max}}}\Big)
    """
    knots = curve.knot_taus()
    between = np.linspace(knots[:-1], knots[1:], _SAMPLES_PER_SEGMENT, axis=1).ravel()
    tau = np.concatenate([np.linspace(0.0, 1.0, _SAMPLES_PER_RUN), between])
    _, dq, ddq = curve.state(tau, 1.0)
    velocity_ratio = np.max(np.abs(dq) / dq_max)
    acceleration_ratio = np.max(np.abs(ddq) / ddq_max)
    return _DURATION_MARGIN * max(velocity_ratio, math.sqrt(acceleration_ratio))


def _turn_angles(points: np.ndarray) -> np.ndarray:
    """Angle [rad] between the segments into and out of each interior waypoint, (m - 2,)."""
    d = np.diff(points, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.arccos(np.clip(np.sum(d[:-1] * d[1:], axis=1), -1.0, 1.0))


def _run_curves(points: np.ndarray, max_deviation: float) -> list[_Curve]:
    """Curves of the runs through the distinct ``points`` (m, 7), in order."""
    curves, pending = [], [points]
    while pending:                            # a stack, not recursion: paths can be long
        run = pending.pop()
        curve = _Curve.through(run)
        if len(run) == 2 or (curve.within_limits() and curve.deviation() <= max_deviation):
            curves.append(curve)
        else:
            k = 1 + int(np.argmax(_turn_angles(run)))      # split at the sharpest corner
            pending += [run[k:], run[: k + 1]]
    return curves


def _build_runs(points: np.ndarray, max_deviation: float, dq_max: np.ndarray,
                ddq_max: np.ndarray) -> list[_Run]:
    """Runs through the distinct ``points``, timed back to back."""
    runs, t0 = [], 0.0
    for curve in _run_curves(points, max_deviation):
        T = _duration(curve, dq_max, ddq_max)
        runs.append(_Run(curve, t0, T))
        t0 += T
    return runs


# --------------------------------------------------------------------------- #
# Public API
# --------------------------------------------------------------------------- #

@dataclass(frozen=True, eq=False)
class JointTrajectory:
    r"""Desired joint motion :math:`q_d(t)`, :math:`t \in [0, T]`, from :func:`time_parameterize`.

    Attributes
    ----------
    waypoints : numpy.ndarray, shape (K, 7)
        The path it passes through [rad].
    waypoint_times : numpy.ndarray, shape (K,)
        When it passes each waypoint [s]; the first is 0, the last ``duration``.
    """

    waypoints: np.ndarray
    waypoint_times: np.ndarray
    _runs: tuple[_Run, ...] = field(repr=False)
    _starts: np.ndarray = field(init=False, repr=False)   # start time of each run [s]

    def __post_init__(self):
        object.__setattr__(self, "_starts", np.array([run.t0 for run in self._runs]))

    @property
    def duration(self) -> float:
        """Time from the first waypoint to the last [s]."""
        return float(self.waypoint_times[-1])

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Desired state at time ``t`` [s], clamped to ``[0, duration]``.

        A 1 kHz loop does better to take its whole reference from one call of
        :meth:`sample_many`, which evaluates every sample in one pass.

        Returns
        -------
        q, dq, ddq : numpy.ndarray, shape (7,) each
            [rad], [rad/s], [rad/s^2].
        """
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"t = {t} is not finite")
        if not self._runs:
            return self.waypoints[0].copy(), np.zeros(robot.N_JOINTS), np.zeros(robot.N_JOINTS)
        q, dq, ddq = self._runs[self._run_index(t)].state(np.array([t]))
        return q[0], dq[0], ddq[0]

    def sample_many(self, times) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Desired states at ``times`` (N,) [s], each clamped to ``[0, duration]``.

        Returns
        -------
        q, dq, ddq : numpy.ndarray, shape (N, 7) each
            [rad], [rad/s], [rad/s^2]; time on axis 0.

        Examples
        --------
        >>> from pandalab.robot import Q_READY
        >>> traj = time_parameterize([Q_READY, Q_READY + 0.2])
        >>> q, dq, ddq = traj.sample_many([0.0, traj.duration / 2, traj.duration])
        >>> print(np.round(q[:, 0], 3), np.round(dq[[0, 2], 0], 3))
        [0.  0.1 0.2] [0. 0.]
        """
        t = np.asarray(times, dtype=float)
        if t.ndim != 1 or not np.isfinite(t).all():
            raise ValueError(f"times must be a finite array of shape (N,), got shape {t.shape}")
        q = np.tile(self.waypoints[0], (len(t), 1))
        dq, ddq = np.zeros_like(q), np.zeros_like(q)
        which = self._run_index(t)
        for k in np.unique(which) if self._runs else ():
            mask = which == k
            q[mask], dq[mask], ddq[mask] = self._runs[k].state(t[mask])
        return q, dq, ddq

    def _run_index(self, t):
        """Run that time(s) ``t`` fall in; each run clamps its normalised time to [0, 1],
        so times before 0 and after ``duration`` take the ends."""
        return np.maximum(np.searchsorted(self._starts, t, side="right") - 1, 0)


def _as_path(path) -> np.ndarray:
    """A finite (K, 7) path with K >= 2 inside the joint limits, or ValueError."""
    try:
        P = np.array(path, dtype=float)
    except (TypeError, ValueError) as error:    # ragged, or not numbers
        raise ValueError(f"path must be an array of shape (K, 7): {error}") from None
    if P.ndim != 2 or P.shape[1] != robot.N_JOINTS or len(P) < 2:
        raise ValueError(f"path must have shape (K, 7) with K >= 2 waypoints, got {P.shape}")
    if not np.isfinite(P).all():
        k, j = np.argwhere(~np.isfinite(P))[0]
        raise ValueError(f"path[{k}, {j}] = {P[k, j]} is not finite")
    for k, q in enumerate(P):
        check_within(q, _LIMITS.q_min, _LIMITS.q_max, f"path[{k}]", "rad", tol=_LIMIT_TOL)
    P.setflags(write=False)
    return P


def time_parameterize(path, *, scale: float = 1.0,
                      max_deviation: float = 0.005) -> JointTrajectory:
    r"""Time a joint path within the Panda's velocity and acceleration limits.

    The trajectory passes through every waypoint, starts and ends at rest, is
    continuous in :math:`q_d, \dot q_d, \ddot q_d`, and keeps
    :math:`|\dot q_{d,j}| \le s\,\dot q_{j,\max}`,
    :math:`|\ddot q_{d,j}| \le s\,\ddot q_{j,\max}` for the ``scale`` :math:`s`; see the
    module docstring for the construction (rest-to-rest runs, each a cubic spline
    travelled with a minimum-jerk time law).

    Parameters
    ----------
    path : array_like, shape (K, 7)
        Waypoints [rad], ``K >= 2``, within the joint limits.  Repeated consecutive
        waypoints are passed at the same time.
    scale : float
        Fraction in (0, 1] of the velocity and acceleration limits to use.
    max_deviation : float
        How far [rad] (Euclidean, in joint space) ``q_d`` may stray from the straight
        segments between the waypoints; 0 stops at every waypoint, which follows the
        path exactly.

    Returns
    -------
    JointTrajectory

    Raises
    ------
    ValueError
        A bad path, ``scale`` or ``max_deviation``.

    Examples
    --------
    Joint 1 turning by 0.5 rad at half speed is velocity limited: the minimum-jerk
    peak velocity is 1.875 * 0.5 rad / T = 0.5 * 2.175 rad/s, so T = 0.862 s (+1 %).

    >>> from pandalab.robot import Q_READY
    >>> goal = Q_READY + [0.5, 0, 0, 0, 0, 0, 0]
    >>> traj = time_parameterize([Q_READY, goal], scale=0.5)
    >>> print(f"{traj.duration:.3f} s")
    0.871 s
    """
    P = _as_path(path)
    scale = as_positive(scale, "scale", upper=1.0)
    max_deviation = as_positive(max_deviation, "max_deviation", allow_zero=True)
    distinct = np.concatenate([[True], np.linalg.norm(np.diff(P, axis=0), axis=1) > _MIN_SEGMENT])
    points = P[distinct]
    if len(points) == 1:                      # the path does not move
        return JointTrajectory(P, np.zeros(len(P)), ())
    runs = _build_runs(points, max_deviation, scale * _LIMITS.dq_max, scale * _LIMITS.ddq_max)
    # Each distinct waypoint is the start of one run or the end of the last; repeated
    # waypoints take the time of the one they repeat.
    times = np.concatenate([run.t0 + run.T * run.curve.knot_taus()[:-1] for run in runs]
                           + [[runs[-1].t0 + runs[-1].T]])
    waypoint_times = times[np.cumsum(distinct) - 1]
    waypoint_times.setflags(write=False)
    return JointTrajectory(P, waypoint_times, tuple(runs))


def cartesian_segment(q_start, T_goal, *, frame: str = "grasp", n_points: int | None = None,
                      max_joint_step: float = 0.1) -> np.ndarray:
    r"""Joint path that moves ``frame`` on a straight line to ``T_goal`` (approach, lift).

    The pose is interpolated between :math:`T_0 = \mathrm{fk}(q_\text{start})` and
    :math:`T_1 =` ``T_goal`` with one parameter :math:`s_k = k / (n - 1)`: the
    position linearly, the orientation along the geodesic (slerp),

    .. math::

        p(s) = p_0 + s\,(p_1 - p_0), \qquad
        R(s) = \exp\!\big(s\,[\mathrm{rotvec}(R_1 R_0^T)]_\times\big)\, R_0 ,

    and each point is solved by :func:`kinematics.ik <pandalab.kinematics.ik>` seeded with, and
    drawn towards
    (posture), the previous solution, without restarts, so that the path stays on one
    branch.

    Parameters
    ----------
    q_start : array_like, shape (7,)
        Start configuration [rad].
    T_goal : array_like, shape (4, 4)
        Goal pose of ``frame`` in the world frame.
    frame : str
        One of ``kinematics.FRAMES`` (default ``"grasp"``).
    n_points : int, optional
        Points including both ends, in [2, :data:`MAX_CARTESIAN_POINTS`]; default one
        per 5 mm or 0.05 rad of the motion, whichever gives more.
    max_joint_step : float
        Largest accepted change of any joint between consecutive points [rad]; a
        larger one means that IK jumped branch (near a singularity or a limit).

    Returns
    -------
    numpy.ndarray, shape (n_points, 7)
        Joint path [rad]; the first row is ``q_start``.  Time it with
        :func:`time_parameterize`.

    Raises
    ------
    IKError
        A point is unreachable from the previous one (``residual`` as in
        :func:`kinematics.ik <pandalab.kinematics.ik>`), or the solution jumps by more than
        ``max_joint_step``.
    ValueError
        A bad argument, or a goal so far that the default ``n_points`` would exceed
        :data:`MAX_CARTESIAN_POINTS`.

    Examples
    --------
    >>> from pandalab.robot import Q_READY
    >>> T_goal = kinematics.fk(Q_READY)
    >>> T_goal[2, 3] -= 0.1                          # 10 cm straight down
    >>> path = cartesian_segment(Q_READY, T_goal)
    >>> path.shape
    (21, 7)
    """
    q_start = as_joint_vector(q_start, "q_start", _LIMITS.q_min, _LIMITS.q_max, "rad",
                              tol=_LIMIT_TOL)
    T_goal = kinematics.check_pose(T_goal, "T_goal")
    max_joint_step = as_positive(max_joint_step, "max_joint_step")
    targets = _interpolate_poses(kinematics.fk(q_start, frame), T_goal, n_points)
    path = [q_start]
    for k, T in enumerate(targets[1:], start=1):
        path.append(_next_point(path[-1], T, frame, k, len(targets), max_joint_step))
    return np.array(path)


def _interpolate_poses(T0: np.ndarray, T1: np.ndarray, n_points: int | None) -> np.ndarray:
    """Poses on the straight line / geodesic from T0 to T1, shape (n, 4, 4)."""
    dp = T1[:3, 3] - T0[:3, 3]
    r = kinematics.rotation_vector(T1[:3, :3] @ T0[:3, :3].T)
    if n_points is None:
        steps = max(np.linalg.norm(dp) / _CARTESIAN_STEP,
                    np.linalg.norm(r) / _CARTESIAN_ANGLE_STEP)
        if not steps < MAX_CARTESIAN_POINTS:            # also inf: a goal at 1e300 m
            raise ValueError(f"T_goal is {np.linalg.norm(dp):.4g} m from the start pose: the "
                             f"segment would need more than {MAX_CARTESIAN_POINTS} points")
        n_points = max(2, math.ceil(steps) + 1)
    n_points = as_count(n_points, "n_points", minimum=2, maximum=MAX_CARTESIAN_POINTS)
    s = np.linspace(0.0, 1.0, n_points)
    T = np.tile(np.eye(4), (n_points, 1, 1))
    T[:, :3, :3] = Rotation.from_rotvec(s[:, None] * r).as_matrix() @ T0[:3, :3]
    T[:, :3, 3] = T0[:3, 3] + s[:, None] * dp
    return T


def _next_point(q_prev: np.ndarray, T: np.ndarray, frame: str, k: int, n: int,
                max_joint_step: float) -> np.ndarray:
    """IK of point k of n, continuous with the previous solution."""
    try:
        q = kinematics.ik(T, q_prev, frame=frame, posture=q_prev, max_restarts=0)
    except IKError as exc:
        raise IKError(f"point {k} of {n - 1} of the Cartesian segment is unreachable from "
                      f"point {k - 1}: {exc}", exc.residual) from exc
    step = np.abs(q - q_prev)
    if step.max() > max_joint_step:
        j = int(np.argmax(step))
        raise IKError(f"joint {j + 1} jumps by {step[j]:.3f} rad between points {k - 1} and "
                      f"{k} of the Cartesian segment (max_joint_step = {max_joint_step} rad): "
                      f"it passes near a singularity or a joint limit")
    return q
