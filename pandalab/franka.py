r"""The real arm: the robot's software inside libfranka's 1 kHz torque loop.

:class:`~pandalab.loop.RobotSoftware` has the shape of a real arm's control
callback, ``step(reading) -> torque``. :func:`run` gives it to a Franka arm, or to
a simulator that speaks the same network protocol, through ``pylibfranka``
(Franka's own Python binding of libfranka): each cycle it reads the robot's state
(``readOnce``), asks the software for a torque, and answers (``writeOnce``). What
changes on the way from PyBullet:

* **Gravity.** The robot adds its own gravity compensation to every torque it is
  sent, so the command excludes it: :math:`\tau_{cmd} = \tau - \hat G(q)`, with
  :math:`\hat G` from pandalab's model (the controller's). libfranka's own
  ``Model.gravity`` is not used: the protocol simulator answers it with zeros.
* **Torque rate.** The robot rejects a command that changes faster than
  :data:`MAX_TORQUE_RATE` (``controller_torque_discontinuity``); each command is
  held within that rate of the one before (libfranka's ``limitRate`` does the
  same for its C++ callbacks).
* **Every cycle answered.** A cycle the robot does not hear back from is lost;
  about twenty in a row stop it (``communication_constraints_violation``).
  ``control_command_success_rate`` is logged every cycle.
* **Collision thresholds and reflexes.** :class:`FrankaConfig` sets them before
  the motion; a reflex ends it, and :func:`run` raises
  :class:`~pandalab.errors.FrankaControlError` naming the reflex.
* **A clean finish.** The last command carries ``motion_finished``; a tracking
  loss, a wall-clock overrun or an exception in the software also finishes the
  motion before :func:`run` returns or raises.
* **The FR3's limits.** ``pylibfranka`` speaks protocol version 10, the Franka
  Research 3's: the reference is checked against :func:`fr3_limits` (from the
  FR3's URDF and libfranka), the command clipped to the FR3's torques.

The log is the simulator's :class:`~pandalab.loop.RunLog` (its ``q``, ``dq`` are
the robot's measurements, its ``tau`` the law's torque with gravity, as in
PyBullet), so the book's plots work on either; :class:`FrankaRun` adds what only
the protocol has: the torque on the wire, the cycle times and the success rate.

``pylibfranka`` is optional (``pip install 'pandalab[franka]'``): it is imported
when :func:`run` is called, never by ``import pandalab``.
"""

from __future__ import annotations

import functools
import gc
import importlib
import math
import os
import time
from dataclasses import dataclass, field

import numpy as np

from pandalab import robot
from pandalab._checks import as_positive, as_vector
from pandalab.control import PD, AdaptiveController, DynamicsModel
from pandalab.errors import FrankaControlError
from pandalab.estimation import JointFilter
from pandalab.joint_ekf import JointEKF
from pandalab.loop import RobotSoftware, RunLog
from pandalab.sim import JointReading
from pandalab.trajectory import JointTrajectory, time_parameterize

N = robot.N_JOINTS

CONTROL_PERIOD = 1e-3
"""The robot's control period [s]. One state and one command per millisecond."""

MAX_TORQUE_RATE = 1000.0 - 1e-3
"""Largest change of the command [N m/s] per joint, libfranka's ``kMaxTorqueRate``
(1000 N m/s) less its ``kLimitEps``, one epsilon inside the robot's check."""

EXTRA = "pip install 'pandalab[franka]'"
"""How to install the optional dependency (pylibfranka)."""


FR3_DAMPING = (60.0, 60.0, 60.0, 60.0, 15.0, 15.0, 5.0)
r"""A constant joint damping ``K_D`` [N m s/rad] for the adaptive law on the FR3.

The law's default damping scales with the model's inertia (30/s times
:math:`\hat M(q)`), which at the wrist is a few grams-metre-squared: against the
joint friction (and, in the simulator's FR3, the rotor inertia) that the Panda
model lacks, that is too soft, and joint 7 falls behind by tenths of a radian.
With a constant damping the same law tracks to millimetre-radians, on the FR3
and in PyBullet with dry friction alike (``benchmarks/bench_franka.py``).
PyBullet without friction prefers the default: with no rotor inertia, joints 1
and 3 near :math:`q_2 = 0` counter-rotate with very little inertia."""

TOUR_OFFSETS = ((0.4, 0.3, 0.2, 0.3, 0.4, 0.3, 0.4), (-0.4, 0.0, -0.2, 0.0, -0.4, 0.2, -0.4))
"""The offsets [rad] from :data:`pandalab.robot.Q_READY` that :func:`tour` visits."""


def tour(q_start: np.ndarray, *, scale: float = 0.25) -> JointTrajectory:
    """A first motion for an arm: from ``q_start`` to the ready pose, every joint
    swung both ways (:data:`TOUR_OFFSETS`), and back to ``q_start``, at ``scale``
    of the Panda's velocity and acceleration limits (``trajectory.time_parameterize``).

    From the protocol simulator's start, at the default scale, it lasts about 11 s.
    Every point is inside the Panda's and the FR3's joint limits when ``q_start`` is.

    Returns
    -------
    JointTrajectory
    """
    q_start = as_vector(q_start, "q_start", N)
    path = [q_start, robot.Q_READY, *(robot.Q_READY + np.array(d) for d in TOUR_OFFSETS),
            robot.Q_READY, q_start]
    return time_parameterize(path, scale=scale)


def _pylibfranka():
    """The ``pylibfranka`` module, or ImportError naming the extra that installs it."""
    try:
        return importlib.import_module("pylibfranka")
    except ImportError as exc:
        raise ImportError(f"pandalab.franka needs pylibfranka, which is optional: {EXTRA}"
                          ) from exc


@functools.cache
def fr3_limits() -> robot.JointLimits:
    """The Franka Research 3's joint limits, from ``pandalab/data/fr3_limits.csv``.

    From Franka's FR3 datasheet (the FCI documentation's "Robot and interface
    specifications"; the FR3 URDF's ``<limit>`` tags allow a few mrad more). They
    differ from the Panda's (:func:`pandalab.robot.joint_limits`): joint 6 reaches
    4.52 rad but not below 0.54 rad, joint 4 stops at -0.152 rad, every joint is
    faster, and every joint's acceleration limit is 10 rad/s^2.

    Examples
    --------
    >>> lim = fr3_limits()
    >>> print(lim.q_min[5], lim.q_max[5], lim.tau_max[0])
    0.5445 4.5169 87.0
    """
    return robot._read_joint_limits("fr3_limits.csv")


def _as_thresholds(x, name: str, n: int) -> tuple[float, ...]:
    values = as_vector(x, name, n)
    if np.any(values <= 0):
        i = int(np.flatnonzero(values <= 0)[0])
        raise ValueError(f"{name}[{i}] = {values[i]} must be positive")
    return tuple(values.tolist())


@dataclass(frozen=True)
class FrankaConfig:
    """How :func:`run` talks to the arm.

    The collision thresholds default to libfranka's examples'
    (``setDefaultBehavior``); a reflex fires when an estimated external torque or
    force exceeds the upper threshold.
    """

    realtime: bool = False
    """``RealtimeConfig.kEnforce`` if True (a real-time kernel, required on a real arm
    for a reliable loop), ``kIgnore`` if False (a desktop, a protocol simulator)."""
    #: Largest change of the command per joint [N m/s], at most 1000.
    max_torque_rate: float = MAX_TORQUE_RATE
    #: Joint torques above which a contact is reported [N m].
    lower_torque_thresholds: tuple = (20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0)
    #: Joint torques above which the reflex stops the arm [N m].
    upper_torque_thresholds: tuple = (20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0)
    #: Cartesian forces and torques above which a contact is reported [N, N m].
    lower_force_thresholds: tuple = (20.0, 20.0, 20.0, 25.0, 25.0, 25.0)
    #: Cartesian forces and torques above which the reflex stops the arm [N, N m].
    upper_force_thresholds: tuple = (20.0, 20.0, 20.0, 25.0, 25.0, 25.0)
    #: Largest :math:`|q - q_d(0)|` of a joint at the start [rad].
    start_tolerance: float = 0.02
    #: Tracking error at which the motion is finished early [rad], or None for never.
    max_error: float | None = 0.2
    #: Wall-clock bound [s], or None for twice the duration plus 5 s.
    timeout: float | None = None
    #: No garbage collection inside the loop.
    hold_gc: bool = True

    def __post_init__(self):
        as_positive(self.max_torque_rate, "max_torque_rate", 1000.0)
        as_positive(self.start_tolerance, "start_tolerance", 1.0)
        if self.max_error is not None:
            as_positive(self.max_error, "max_error", math.pi)
        if self.timeout is not None:
            as_positive(self.timeout, "timeout", 3600.0)
        for name, n in (("lower_torque_thresholds", N), ("upper_torque_thresholds", N),
                        ("lower_force_thresholds", 6), ("upper_force_thresholds", 6)):
            object.__setattr__(self, name, _as_thresholds(getattr(self, name), name, n))


@dataclass
class FrankaRun:
    """What happened in :func:`run`: the simulator's log and the protocol's figures.

    Attributes
    ----------
    log : RunLog
        As :func:`pandalab.loop.run` gives it; ``q``, ``dq`` are the robot's
        measurements, ``tau`` the law's torque (with gravity).
    tau_command : ndarray, shape (K, 7)
        What was sent [N m]: without gravity, clipped and rate limited.
    period : ndarray, shape (K,)
        The robot's time since the previous state [s] (libfranka's ``Duration``):
        1 ms, or a multiple when cycles were lost.
    interval : ndarray, shape (K,)
        Wall-clock time between the previous state's arrival and this one's [s]
        (the first is NaN): the loop's rate is its inverse.
    cycle_time : ndarray, shape (K,)
        Wall-clock time from a state's arrival to its answer [s]: the software's
        share of the cycle.
    success_rate : ndarray, shape (K,)
        The robot's ``control_command_success_rate`` in each state.
    reflexes : tuple of str
        Error flags the robot reported after the motion (empty on a clean run).
    """

    log: RunLog
    tau_command: np.ndarray
    period: np.ndarray
    interval: np.ndarray
    cycle_time: np.ndarray
    success_rate: np.ndarray
    reflexes: tuple[str, ...] = field(default=())

    def loop_rate(self) -> float:
        """Cycles per second of wall-clock time [Hz], over the whole run."""
        spans = self.interval[1:]
        return float(len(spans) / spans.sum()) if len(spans) else float("nan")

    def lost_cycles(self) -> int:
        """Robot cycles that went by without a command (periods beyond 1 ms)."""
        return int(np.sum(np.maximum(np.rint(self.period[1:] / CONTROL_PERIOD) - 1, 0)))

    def command_success_rate(self) -> float:
        """Commands per robot cycle over the run: 1 when every cycle was answered."""
        answered = len(self.period) - 1
        return answered / (answered + self.lost_cycles()) if answered > 0 else float("nan")


# --------------------------------------------------------------------------- #
# Checks at the edge
# --------------------------------------------------------------------------- #

def check_reference(reference: tuple[np.ndarray, np.ndarray, np.ndarray],
                    limits: robot.JointLimits | None = None) -> None:
    """Raise ValueError if the reference ``(q_d, dq_d, ddq_d)`` (each (K, 7)) leaves
    ``limits`` (default :func:`fr3_limits`), naming the joint, the time step, the
    value and the limit."""
    limits = fr3_limits() if limits is None else limits
    q_d, dq_d, ddq_d = reference
    for name, x, lo, hi, unit in (
            ("q_d", q_d, limits.q_min, limits.q_max, "rad"),
            ("dq_d", dq_d, -limits.dq_max, limits.dq_max, "rad/s"),
            ("ddq_d", ddq_d, -limits.ddq_max, limits.ddq_max, "rad/s^2")):
        outside = (x < lo) | (x > hi)
        if outside.any():
            k, j = (int(i) for i in np.argwhere(outside)[0])
            raise ValueError(f"{name}[{k}, {j}] = {x[k, j]:.4f} {unit} (joint {j + 1} at "
                             f"step {k}) is outside the FR3's [{lo[j]:.4f}, {hi[j]:.4f}]")


def _check_start(q: np.ndarray, q_d0: np.ndarray, tolerance: float) -> None:
    error = np.abs(q - q_d0)
    if error.max() > tolerance:
        j = int(np.argmax(error))
        raise ValueError(f"the arm's joint {j + 1} is at {q[j]:.4f} rad and the reference "
                         f"starts at {q_d0[j]:.4f} rad: |difference| = {error[j]:.4f} rad "
                         f"exceeds start_tolerance = {tolerance} rad (start the trajectory "
                         "where the arm is: read_state(address).q)")


def _reflexes(pylibfranka, message: str, errors=None) -> tuple[str, ...]:
    """libfranka's error names that ``message`` mentions or ``errors`` has set."""
    names = [n for n in dir(pylibfranka.Errors) if not n.startswith("_")]
    found = [n for n in names if n in message]
    if errors is not None:
        found += [n for n in names if n not in found and bool(getattr(errors, n, False))]
    return tuple(sorted(found))


def _franka_exceptions(pylibfranka) -> tuple[type[BaseException], ...]:
    names = ("ControlException", "CommandException", "NetworkException", "RealtimeException",
             "InvalidOperationException", "FrankaException")
    return tuple(getattr(pylibfranka, n) for n in names if hasattr(pylibfranka, n))


def read_state(address: str, *, realtime: bool = False) -> JointReading:
    """Connect to the arm at ``address``, read its joints once, and disconnect.

    Returns
    -------
    JointReading
        The measured ``q`` [rad] and ``dq`` [rad/s], shape (7,) each.
    """
    plf = _pylibfranka()
    arm = plf.Robot(_as_address(address), _realtime(plf, realtime))
    try:
        state = arm.read_once()
        return JointReading(np.array(state.q), np.array(state.dq))
    finally:
        del arm


def _as_address(address) -> str:
    if not isinstance(address, str) or not address.strip():
        raise ValueError(f"address must be the robot's IP address or host name, got {address!r}")
    return address.strip()


def _realtime(plf, enforce: bool):
    return plf.RealtimeConfig.kEnforce if enforce else plf.RealtimeConfig.kIgnore


# --------------------------------------------------------------------------- #
# The loop
# --------------------------------------------------------------------------- #

def run(address: str, controller: PD | AdaptiveController, trajectory: JointTrajectory, *,
        duration: float | None = None, joint_filter: JointFilter | JointEKF | None = None,
        model: DynamicsModel | None = None, config: FrankaConfig | None = None) -> FrankaRun:
    """Track ``trajectory`` with ``controller`` on the arm at ``address``.

    Parameters
    ----------
    address : str
        The robot's (or the protocol simulator's) IP address.
    controller : PDGravity, ComputedTorque or AdaptiveController
        The law, as in :func:`pandalab.loop.run`; its torque includes gravity (a
        PD without it would have the robot's gravity taken out: the arm falls).
    trajectory : JointTrajectory
        The reference, starting where the arm is (within
        ``config.start_tolerance``) and inside :func:`fr3_limits`; held at its end.
    duration : float, optional
        How long to run [s]; default the trajectory's duration.
    joint_filter : JointFilter, optional
        As in :func:`pandalab.loop.run`.
    model : PandaModel, optional
        Where :math:`\\hat G(q)`, the gravity the robot adds, comes from; default
        ``controller.model``. It should be the arm as the robot knows it (the
        payload the robot was told about, not the one being estimated).
    config : FrankaConfig, optional

    Returns
    -------
    FrankaRun
        Its ``log.stopped`` says why the run ended early (tracking lost), else None.

    Raises
    ------
    ValueError
        A reference outside the FR3's limits, or one that does not start at the arm.
    FrankaControlError
        libfranka failed: the robot stopped the motion (a reflex), the connection
        failed or was lost, or the robot refused a command; names the reflex.
    TimeoutError
        The loop overran ``config.timeout`` (the motion was finished first).
    ImportError
        pylibfranka is not installed.
    """
    config = FrankaConfig() if config is None else config
    address = _as_address(address)
    model = getattr(controller, "model", None) if model is None else model
    if model is None or not hasattr(model, "gravity"):
        raise ValueError("model: the controller has no model with gravity(q); pass model= "
                         "(the robot adds gravity, so the command must take it out)")
    software = RobotSoftware(controller, CONTROL_PERIOD, joint_filter)
    software.follow(trajectory, duration)
    steps = int(round((trajectory.duration if duration is None else duration) / CONTROL_PERIOD))
    steps = max(steps, 1)
    reference = tuple(r[:steps] for r in software.reference_samples)
    check_reference(reference)
    timeout = 2.0 * steps * CONTROL_PERIOD + 5.0 if config.timeout is None else config.timeout
    plf = _pylibfranka()
    link = _Connection(None)
    scheduling = _scheduling()
    try:
        try:
            link.arm = plf.Robot(address, _realtime(plf, config.realtime))
            link.arm.set_collision_behavior(list(config.lower_torque_thresholds),
                                            list(config.upper_torque_thresholds),
                                            list(config.lower_force_thresholds),
                                            list(config.upper_force_thresholds))
            state = link.arm.read_once()
        except _franka_exceptions(plf) as exc:    # before the motion: no reflex to name
            raise FrankaControlError(f"{str(exc).strip()} (connecting to {address})",
                                     _reflexes(plf, str(exc)), t=float("nan"),
                                     kind=type(exc).__name__) from exc
        _check_start(np.array(state.q), reference[0][0], config.start_tolerance)
        return _loop(plf, link, software, model, reference, steps, config, timeout,
                     np.array(state.tau_J_d))
    finally:
        link.close()
        _restore_scheduling(scheduling)


def _scheduling() -> tuple[int, int] | None:
    """The calling thread's scheduling policy and priority (None where the OS has none)."""
    if not hasattr(os, "sched_getscheduler"):
        return None
    return os.sched_getscheduler(0), os.sched_getparam(0).sched_priority


def _restore_scheduling(scheduling: tuple[int, int] | None) -> None:
    """Put the calling thread back to ``scheduling``: libfranka raises the thread that
    controls to the highest real-time priority whenever it may (as root, even with
    ``kIgnore``), and a Python program left at SCHED_FIFO 99 after the motion starves
    its own threads and passes the policy to every process it starts."""
    if scheduling is None:
        return
    policy, priority = scheduling
    if (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) != scheduling:
        os.sched_setscheduler(0, policy, os.sched_param(priority))


class _Connection:
    """The robot and its active control, held in one place so that closing drops the
    only references (pylibfranka has no close: the connection ends with the object,
    and a traceback that kept a local variable would keep it open)."""

    def __init__(self, arm):
        self.arm, self.control = arm, None

    def close(self) -> None:
        self.control = self.arm = None


def _loop(plf, link, software, model, reference, steps, config, timeout, tau_last) -> FrankaRun:
    tau_max = fr3_limits().tau_max
    step_max = config.max_torque_rate * CONTROL_PERIOD
    q_d, dq_d = reference[0], reference[1]
    rows = {k: np.full((steps, N), np.nan) for k in ("q", "dq", "q_est", "dq_est", "tau",
                                                     "tau_command")}
    m_hat, period, interval, cycle, success = (np.full(steps, np.nan) for _ in range(5))
    clock = time.perf_counter
    gravity = model.gravity
    failures = _franka_exceptions(plf)
    stopped, k, finished = None, 0, False
    gc_was_enabled = gc.isenabled()
    if config.hold_gc:
        gc.disable()
    try:
        link.control = link.arm.start_torque_control()
        deadline = clock() + timeout
        last_arrival = float("nan")
        for k in range(steps):
            state, duration = link.control.readOnce()
            arrival = clock()
            q, dq = np.array(state.q), np.array(state.dq)
            tau = software.step(JointReading(q, dq))
            # The robot adds gravity: send the rest, within its torque and rate limits.
            command = np.minimum(np.maximum(tau - gravity(q), -tau_max), tau_max)
            command = tau_last + np.minimum(np.maximum(command - tau_last, -step_max), step_max)
            error = float(np.abs(q - q_d[k]).max())
            if config.max_error is not None and error > config.max_error:
                j = int(np.argmax(np.abs(q - q_d[k])))
                stopped = (f"tracking lost at t = {k * CONTROL_PERIOD:.3f} s: joint {j + 1} "
                           f"is {q[j] - q_d[k][j]:+.3f} rad off")
            overrun = arrival > deadline
            last = k == steps - 1 or stopped is not None or overrun
            message = plf.Torques(command.tolist())
            if last:
                message.motion_finished = True
            link.control.writeOnce(message)
            finished = last
            answered = clock()
            rows["q"][k], rows["dq"][k] = q, dq
            rows["q_est"][k], rows["dq_est"][k] = software.q, software.dq
            rows["tau"][k], rows["tau_command"][k] = tau, command
            m_hat[k] = getattr(software.controller, "m_hat", 0.0)
            period[k], success[k] = duration.to_sec(), state.control_command_success_rate
            interval[k], cycle[k] = arrival - last_arrival, answered - arrival
            last_arrival, tau_last = arrival, command
            if overrun:
                raise TimeoutError(f"the loop ran past timeout = {timeout:.1f} s of wall "
                                   f"clock at step {k} of {steps}; the motion was finished")
            if last:
                break
    except failures as exc:
        finished = True          # libfranka ended the motion itself
        errors = None
        try:
            errors = link.arm.read_once().last_motion_errors
        except failures:
            pass
        raise FrankaControlError(str(exc).strip(), _reflexes(plf, str(exc), errors),
                                 t=k * CONTROL_PERIOD, kind=type(exc).__name__) from exc
    finally:
        if link.control is not None and not finished:
            # The software raised (or was interrupted) mid-motion: finish it cleanly.
            try:
                message = plf.Torques(tau_last.tolist())
                message.motion_finished = True
                link.control.readOnce()
                link.control.writeOnce(message)
            except failures:
                pass
        if config.hold_gc and gc_was_enabled:
            gc.enable()
    n = k + 1
    log = RunLog(np.arange(n) * CONTROL_PERIOD, rows["q"][:n], rows["dq"][:n], q_d[:n],
                 dq_d[:n], rows["q_est"][:n], rows["dq_est"][:n], rows["tau"][:n], m_hat[:n],
                 stopped=stopped)
    reflexes = ()
    try:
        reflexes = _reflexes(plf, "", link.arm.read_once().last_motion_errors)
    except failures:
        pass
    return FrankaRun(log, rows["tau_command"][:n], period[:n], interval[:n], cycle[:n],
                     success[:n], reflexes)
