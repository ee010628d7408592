r"""The robot's software as one call per control period, and the loop that runs it.

A real robot's torque controller is a callback: every millisecond it gets one
joint reading and must return one torque. :class:`RobotSoftware` has that shape,
``step(reading) -> torque``, and holds everything between the two:

1. the joint filter's correction with the reading (or its prediction alone, when
   the reading is missing);
2. the reference at this period, from the trajectory being followed;
3. the controller's torque for the estimate and the reference;
4. the filter's prediction for the next period under that torque and the
   controller's current payload estimate.

The filter gets the payload estimate as an input each period; it never holds the
controller. :func:`run` steps :class:`RobotSoftware` on the simulator and records
what happened, with the simulator's truth beside what the software believed.
"""

from __future__ import annotations

import operator
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from pandalab import robot
from pandalab._checks import as_positive, as_vector
from pandalab.control import AdaptiveController, EstimatedPayloadModel, saturated_periods
from pandalab.dynamics import Q_TOLERANCE

N = robot.N_JOINTS
_Q_MIN, _Q_MAX = robot.joint_limits().q_min, robot.joint_limits().q_max
_LOWEST, _HIGHEST = (_Q_MIN - Q_TOLERANCE).tolist(), (_Q_MAX + Q_TOLERANCE).tolist()


def _steps(trajectory, duration: float | None, dt: float) -> int:
    """Control periods in ``duration`` [s] (default: the trajectory's)."""
    duration = trajectory.duration if duration is None else as_positive(duration, "duration",
                                                                         3600.0)
    return int(round(duration / dt))


class RobotSoftware:
    """Estimator, controller and reference behind ``step(reading) -> torque``.

    Parameters
    ----------
    controller : PD, PDGravity, ComputedTorque or AdaptiveController
        The law; an adaptive one's ``m_hat`` is the filter's payload input.
    dt : float
        Control period [s], in (0, 0.1].
    joint_filter : JointFilter or JointEKF, optional
        Filters the readings and predicts with the commanded torque (and, if it
        carries the payload, the controller's mass estimate); without one the
        controller gets the last reading as it is.

    Attributes
    ----------
    q : ndarray, shape (7,)
        The joint angles the controller was given in the last period (estimate
        or reading) [rad].
    dq : ndarray, shape (7,)
        The velocities it was given [rad/s].
    k : int
        Periods since :meth:`follow` was last called.

    Examples
    --------
    >>> from pandalab import control, trajectory
    >>> from pandalab.dynamics import PandaModel
    >>> from pandalab.sim import JointReading
    >>> with PandaModel() as model:
    ...     software = RobotSoftware(control.PDGravity(model), dt=1e-3)
    ...     standstill = trajectory.time_parameterize([robot.Q_READY, robot.Q_READY])
    ...     software.follow(standstill)
    ...     tau = software.step(JointReading(robot.Q_READY, np.zeros(7)))
    ...     bool(np.allclose(tau, model.gravity(robot.Q_READY)))
    True
    """

    def __init__(self, controller, dt: float, joint_filter=None):
        self.controller = controller
        self.dt = as_positive(dt, "dt", 0.1)
        self.joint_filter = joint_filter
        self.q: np.ndarray | None = None
        self.dq: np.ndarray | None = None
        self.k = 0
        self.reference_samples: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        """``(q_d, dq_d, ddq_d)`` of every period of the motion, shapes (K, 7)."""
        # A filter that predicts with control.EstimatedPayloadModel (the older way)
        # reads m-hat from the controller itself, and one that does not carry the
        # payload (JointEKF estimates its own): neither gets the payload input.
        self._payload_input = (getattr(joint_filter, "carry_payload", False) and not isinstance(
            getattr(joint_filter, "model", None), EstimatedPayloadModel))
        # Checked once, here at the edge: the reading (by the filter's update, or
        # below without one) and the reference (by the trajectory). Inside, the
        # controller's and the filter's private twins, for inputs already checked.
        self._command = getattr(controller, "_command", controller.command)
        self._predict = (getattr(joint_filter, "_predict", None) if self._payload_input
                         else None) or getattr(joint_filter, "predict", None)

    def follow(self, trajectory, duration: float | None = None) -> None:
        """Track ``trajectory`` from its start, held at its end, for ``duration`` [s]
        (default: the trajectory's)."""
        steps = _steps(trajectory, duration, self.dt)
        # At least the start: a motion of no duration holds its first point.
        self.reference_samples = trajectory.sample_many(np.arange(max(steps, 1)) * self.dt)
        self.k = 0

    @property
    def reference(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q_d, dq_d, ddq_d)`` of the current period, each shape (7,)."""
        if self.reference_samples is None:
            raise RuntimeError("no reference: call follow(trajectory) first")
        q_d, dq_d, ddq_d = self.reference_samples
        k = min(self.k, len(q_d) - 1)     # held at the end
        return q_d[k], dq_d[k], ddq_d[k]

    def estimate(self, reading) -> tuple[np.ndarray, np.ndarray]:
        """Take in this period's reading (None: missing) and return the state the
        controller will be given, ``(q, dq)``."""
        if self.joint_filter is not None:
            if reading is not None:        # a missing reading: the prediction stands
                self.joint_filter.update(reading.q)
            self.q, self.dq = self.joint_filter.q, self.joint_filter.dq
        elif reading is not None:
            self.q, self.dq = as_vector(reading.q, "reading.q", N), as_vector(reading.dq,
                                                                             "reading.dq", N)
        elif self.q is None:
            raise RuntimeError("no joint reading yet and no filter to predict one")
        return self.q, self.dq

    def command(self) -> np.ndarray:
        """The torque for the state :meth:`estimate` returned, then the filter's
        prediction and the next period."""
        tau = self._command(self.q, self.dq, *self.reference)
        if self.joint_filter is not None:
            if self._payload_input:
                self._predict(tau, float(getattr(self.controller, "m_hat", 0.0)))
            else:
                self._predict(tau)
        self.k += 1
        return tau

    def step(self, reading) -> np.ndarray:
        """One control period: a joint reading (or None) in, the torque [N m] out."""
        self.estimate(reading)
        return self.command()


def _lost(q: np.ndarray, q_d: np.ndarray, t: float, max_error: float,
          clock: float | None = None) -> str | None:
    """Why the run must stop (tracking lost, or the arm at a joint limit), or None.

    ``t`` is the time into this motion [s], ``clock`` the simulator's (``sim.t``): a
    run is often one motion of many, and its own time alone does not say when.
    """
    values = q.tolist()
    if (max(map(abs, map(operator.sub, values, q_d.tolist()))) <= max_error
            and all(map(operator.le, _LOWEST, values))
            and all(map(operator.le, values, _HIGHEST))):
        return None
    error = np.abs(q - q_d)
    outside = np.flatnonzero((q < _Q_MIN - Q_TOLERANCE) | (q > _Q_MAX + Q_TOLERANCE))
    when = _when(t, clock)
    if error.max() > max_error:
        j = int(np.argmax(error))
        return f"tracking lost at {when}: joint {j + 1} is {q[j] - q_d[j]:+.3f} rad off"
    j = int(outside[0])
    return f"tracking lost at {when}: joint {j + 1} at {q[j]:+.3f} rad, past its limit"


def _when(t: float, clock: float | None) -> str:
    """A time into this motion [s] in words, with the simulator's clock when known."""
    return f"t = {t:.3f} s" if clock is None else f"t = {clock:.3f} s ({t:.3f} s into this motion)"


def first_reading(sim, attempts: int = 1000):
    """The first joint reading ``sim`` gives (faults may drop some), or RuntimeError."""
    for _ in range(attempts):
        reading = sim.read_joints()
        if reading is not None:
            return reading
    raise RuntimeError(f"no joint reading in {attempts} attempts: every reading is dropped")


@dataclass
class RunLog:
    """What happened in :func:`run`, one row per control period.

    Attributes
    ----------
    t : ndarray, shape (K,)
        Time since the start [s].
    q : ndarray, shape (K, 7)
        The true joint angles (for evaluation and replays) [rad].
    dq : ndarray, shape (K, 7)
        The true joint velocities [rad/s].
    q_d : ndarray, shape (K, 7)
        The reference [rad].
    dq_d : ndarray, shape (K, 7)
        The reference's velocity [rad/s].
    q_est : ndarray, shape (K, 7)
        What the controller was given as q (reading or filter estimate) [rad].
    dq_est : ndarray, shape (K, 7)
        What it was given as dq [rad/s].
    tau : ndarray, shape (K, 7)
        The commanded (clipped) torque [N m].
    m_hat : ndarray, shape (K,)
        The controller's mass estimate (NaN-free; zeros for non-adaptive laws).
    V : ndarray, shape (K,) or None
        The Lyapunov function, when a truth model was given.
    recorded : ndarray, shape (K, d) or None
        What ``record`` returned each period.
    tau_J : ndarray, shape (K, 7) or None
        The joint torque sensors' readings after each period's step
        (:meth:`pandalab.sim.PandaSim.read_torques`), when asked for.
    stopped : str or None
        Why the run stopped before its end (``max_error`` exceeded, or
        ``stop_if``'s reason), else None.
    """

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    q_d: np.ndarray
    dq_d: np.ndarray
    q_est: np.ndarray
    dq_est: np.ndarray
    tau: np.ndarray
    m_hat: np.ndarray
    V: np.ndarray | None = field(default=None)
    recorded: np.ndarray | None = field(default=None)
    stopped: str | None = field(default=None)
    tau_J: np.ndarray | None = field(default=None)

    def tracking_rms(self) -> float:
        """RMS over time and joints of the true tracking error :math:`q - q_d` [rad]."""
        return float(np.sqrt(np.mean((self.q - self.q_d) ** 2)))

    def max_error(self) -> float:
        """Largest absolute tracking error of any joint [rad]."""
        return float(np.abs(self.q - self.q_d).max())

    def saturated_periods(self) -> int:
        """Periods in which some joint's command sat at its torque limit: there the
        law was not the one its Lyapunov proof is about."""
        return saturated_periods(self.tau)


def run(sim, controller, trajectory, *, duration: float | None = None, joint_filter=None,
        truth=None, true_mass: float = 0.0,
        record: Callable[[], np.ndarray] | None = None,
        max_error: float | None = None,
        stop_if: Callable[[np.ndarray, np.ndarray], str | None] | None = None,
        torque_sensors: bool = False, motion_start: float = 0.0) -> RunLog:
    """Track ``trajectory`` with ``controller`` on ``sim``, from the sim's current state.

    Each period: read the joints (noisy, as configured in ``sim``), pass the
    reading to a :class:`RobotSoftware` made of ``controller`` and
    ``joint_filter``, apply its torque, step. A missing reading
    (``sim.read_joints()`` returning None, a fault) leaves the filter's prediction
    standing; without a filter the last reading is reused.

    Parameters
    ----------
    sim : PandaSim
        The world; its time step is the control period.
    controller : PD, PDGravity, ComputedTorque or AdaptiveController
    trajectory : JointTrajectory
        The reference; held at its end after ``trajectory.duration``.
    duration : float, optional
        Simulated time [s]; default the trajectory's duration.
    joint_filter : JointFilter, optional
        Filters the readings (predicts with the commanded torque and, for an
        adaptive controller, its payload estimate).
    truth : PandaModel, optional
        The true arm with its payload: when given with an adaptive controller, V
        is recorded (evaluation only; the controller never sees it).
    true_mass : float
        The true payload for V [kg].
    record : callable, optional
        Called before each step; its (d,) results are kept in ``RunLog.recorded``
        (e.g. an object's pose and the gripper opening, for a replay).
    max_error : float, optional
        Stop when the estimated tracking error of any joint exceeds this [rad],
        or a joint is past its limit (the log then ends there and says why in
        ``stopped``, with the time on the simulator's clock ``sim.t`` and into
        the motion, ``motion_start`` included): a controller that has lost the
        reference should not drive the arm on.
    stop_if : callable, optional
        Called with the estimated configuration and velocity each period, after the
        ``max_error`` check: a string it returns stops the run as ``max_error``
        does, with that string as the reason (e.g. a
        :class:`~pandalab.collision.ClearanceGuard`).
    torque_sensors : bool
        Keep the joint torque sensors' readings in ``RunLog.tau_J``.
    motion_start : float
        How far into its motion this run starts [s], for the time into the motion
        that ``stopped`` gives (a motion run in pieces).

    Returns
    -------
    RunLog
    """
    software = RobotSoftware(controller, sim.dt, joint_filter)
    software.follow(trajectory, duration)
    steps = _steps(trajectory, duration, sim.dt)
    q_d, dq_d = (r[:steps] for r in software.reference_samples[:2])
    t = np.arange(steps) * sim.dt
    log = {k: np.empty((steps, N)) for k in ("q", "dq", "q_est", "dq_est", "tau")}
    m_hat = np.zeros(steps)
    record_v = truth is not None and isinstance(controller, AdaptiveController)
    V = np.empty(steps) if record_v else None
    recorded = [] if record is not None else None
    tau_J = np.empty((steps, N)) if torque_sensors else None
    for k in range(steps):
        reading = sim.read_joints()
        if reading is None and joint_filter is None and software.q is None:
            reading = first_reading(sim)
        q, dq = software.estimate(reading)
        into = motion_start + t[k]
        stopped = None if max_error is None else _lost(q, q_d[k], into, max_error,
                                                       getattr(sim, "t", None))
        if not stopped and stop_if is not None:
            why = stop_if(q, dq)
            if why is not None:
                stopped = f"{why}, at {_when(into, getattr(sim, 't', None))}"
        if stopped:
            return _truncated(RunLog(t, log["q"], log["dq"], q_d, dq_d, log["q_est"],
                                     log["dq_est"], log["tau"], m_hat, V, _stack(recorded),
                                     tau_J=tau_J), k, stopped)
        log["q"][k], log["dq"][k] = sim.q, sim.dq
        if record is not None:
            recorded.append(record())
        if record_v:
            V[k] = controller.lyapunov(truth.mass_matrix(sim.q), true_mass, sim.q, sim.dq,
                                       q_d[k], dq_d[k])
        tau = software.command()
        m_hat[k] = getattr(controller, "m_hat", 0.0)
        log["q_est"][k], log["dq_est"][k], log["tau"][k] = q, dq, tau
        sim.step(tau)
        if tau_J is not None:
            tau_J[k] = sim.read_torques()
    return RunLog(t, log["q"], log["dq"], q_d, dq_d, log["q_est"], log["dq_est"], log["tau"],
                  m_hat, V, _stack(recorded), tau_J=tau_J)


def _stack(recorded: list | None) -> np.ndarray | None:
    if recorded is None:
        return None
    return np.array(recorded).reshape(len(recorded), -1) if recorded else np.empty((0, 0))


def _truncated(log: RunLog, k: int, stopped: str) -> RunLog:
    """The first ``k`` rows of ``log`` (those that ran), with the reason it stopped."""
    rows = {name: getattr(log, name)[:k] for name in
            ("t", "q", "dq", "q_d", "dq_d", "q_est", "dq_est", "tau", "m_hat")}
    return RunLog(**rows, V=None if log.V is None else log.V[:k],
                  recorded=None if log.recorded is None else log.recorded[:k], stopped=stopped,
                  tau_J=None if log.tau_J is None else log.tau_J[:k])
