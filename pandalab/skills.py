r"""The arm's motion skills, the verbs a task script is written in.

A :class:`Skills` holds the simulated world and the robot's software on it (the
adaptive controller, the joint filter, the collision checker of the robot's map,
a random generator) and offers what the arm can do: find a joint configuration
(:meth:`~Skills.ik`) and a path to it (:meth:`~Skills.plan`), move along a path
(:meth:`~Skills.move`, :meth:`~Skills.straight`), track a trajectory
(:meth:`~Skills.follow`), stand still (:meth:`~Skills.hold`), weigh what the hand
holds with the joint torque sensors (:meth:`~Skills.weigh`), close on an object
and let it go (:meth:`~Skills.grasp`, :meth:`~Skills.release`).

Every motion starts from where the last one's reference ended, so a script of
skills is one continuous reference, and every motion's log is kept under the
label of the phase that ran it. A skill that cannot do its work raises an error
whose message says why; the task ends with it as its reason.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from pandalab import collision, control, kinematics, loop, planning, robot, trajectory, weighing
from pandalab._checks import as_count, as_float_in, as_positive
from pandalab.errors import IKError, PlanningError, TaskAbortedError
from pandalab.estimation import JointFilter
from pandalab.joint_ekf import UNKNOWN_PAYLOAD
from pandalab.sim import PandaSim

_FINGER_TOLERANCE = 0.004   # a finger closer than this inside the object's half width: empty

PAYLOAD_PRIOR = (UNKNOWN_PAYLOAD["payload_mean"], UNKNOWN_PAYLOAD["payload_std"])
"""A joint filter's prior on the mass of a just-grasped object, mean and std [kg]."""

EMPTY_HAND_STD = 0.01
"""A joint filter's uncertainty in the payload once the hand has let go [kg]."""

STRAIGHT_SPEED = 0.2
"""Fraction of the velocity and acceleration limits of :meth:`Skills.straight` by default."""

WEIGH_SETTLE = 0.2
"""How long :meth:`Skills.weigh` holds still before it reads the torque sensors [s]."""
WEIGH_DURATION = 1.0
"""How long :meth:`Skills.weigh` averages the torque sensors [s]."""
WEIGH_CORRECTIONS = 2
"""Times :meth:`Skills.weigh` shifts its reference onto the asked configuration. Under
stiction one shift leaves about a third of the offset (for a 0.1-1 kg box, 1-3 mrad
before and under 1 mrad after two; a few mrad can stay on a wrist joint under a
heavy one)."""
WEIGH_OFFSET_PERIODS = 100
"""Periods whose mean estimated configuration measures the offset a shift corrects."""
MAX_WEIGH_SHIFT = 0.1
"""Largest shift of :meth:`Skills.weigh` [rad], a few times the largest static error
measured (about 0.04 rad, on the wrist under stiction);
a larger offset is not a tracking error, and the shift is not collision-checked."""
WEIGH_SPEED = 0.05
"""Fraction of the velocity and acceleration limits of the shift."""
GUARD_CLEARANCE = 0.005
"""Clearance in the map [m] at which a guarded motion (:meth:`Skills.move`) is stopped.
Half the planner's margin. The other half covers what the map does not see: the
held box's pose in the hand (from the camera's estimate, 1-3 mm off), the
estimate's own error, and the way the arm goes on while it stops."""
GUARD_HORIZON = 0.2
"""How far ahead [s] the guard also looks along the estimated velocity, so that a
motion is stopped before, not at, the floor: the arm runs on while it stops (looking
0.1 s ahead, the payload-free peer of bench_task, at up to 1 rad/s, still ended a
transfer in the wall after the guard had stopped it)."""
GUARDED_MAX_ERROR = 0.075
"""Estimated tracking error [rad] at which a guarded motion is given up. The guard
checks the configurations the arm runs through, not the one a stop leaves it in:
held at its reference, an arm that lags under a load it does not model sags from
there again (the payload-free peer of bench_task, allowed 0.1 rad, ended two
transfers in the wall after the guard had stopped them; allowed this, none came
within 3 mm). The adaptive pipelines' largest error in bench_task's planned
motions is 0.026 rad (learned model) and 0.043 (true model); 0.053 in a transfer
with a mass that doubled in the hand, restarted from the weighed mass (at 0.05 rad
it was given up)."""
PROTECTIVE_STOP = 0.3
"""How long the arm holds its reference still after the guard stops a motion [s]."""


class Skills:
    """The motion skills of the arm on one simulated world.

    Parameters
    ----------
    sim : PandaSim
        The world; its time step is the control period.
    controller : pandalab.control.AdaptiveController
    joint_filter : pandalab.estimation.JointFilter or pandalab.joint_ekf.JointEKF
        A filter with a payload-mass state is told when the hand grasps (the mass is
        unknown again) and lets go (it is zero).
    checker : pandalab.collision.CollisionChecker
        The robot's map, for IK solutions and plans.
    rng : numpy.random.Generator
        Draws the IK restarts and the planner's samples.
    record : callable
        Called before each control period; its (d,) results are kept in each
        motion's ``RunLog.recorded``.
    speed : float
        Fraction of the velocity and acceleration limits of :meth:`move` by default.
    planning_attempts : int
        RRT-Connect runs before :meth:`plan` fails.
    ik_attempts : int
        IK solutions tried before :meth:`ik` fails.
    max_error : float
        Estimated tracking error at which a motion is given up [rad] (a guarded one
        at :data:`GUARDED_MAX_ERROR` at most).
    grip_check_period : float
        How often the fingers are checked while an object is held [s], at least ``sim.dt``.
    guard_clearance : float
        Clearance in the map [m] at which a guarded motion stops, in (0, 0.1], and
        at most the map's margin when a motion is guarded.

    Attributes
    ----------
    phase : str
        The label of the motions logged from now on, named in the errors they raise.
    log : list of (str, pandalab.loop.RunLog)
        Every motion that ran, with its label, in order.
    held_width : float or None
        Width of the object held since :meth:`grasp` [m]; None with an empty hand.

    Examples
    --------
    A grasp on nothing ends with its reason:

    >>> from pandalab.collision import CollisionChecker
    >>> from pandalab.dynamics import PandaModel
    >>> with PandaSim() as sim, PandaModel() as model, CollisionChecker() as checker:
    ...     q0 = loop.first_reading(sim).q
    ...     joint_filter = JointFilter(sim.dt, 1e-3, q0=q0, model=model)
    ...     controller = control.AdaptiveController(model, sim.dt)
    ...     skills = Skills(sim, controller, joint_filter, checker,
    ...                     np.random.default_rng(0), record=lambda: [sim.fingers],
    ...                     speed=0.5, planning_attempts=3, ik_attempts=10,
    ...                     max_error=0.25, grip_check_period=0.1)
    ...     skills.grasp(0.04)    # doctest: +ELLIPSIS
    Traceback (most recent call last):
        ...
    pandalab.errors.TaskAbortedError: grasp failed: the fingers closed to ... mm object
    """

    def __init__(self, sim: PandaSim, controller: control.AdaptiveController,
                 joint_filter: JointFilter, checker: collision.CollisionChecker,
                 rng: np.random.Generator, *, record: Callable[[], np.ndarray], speed: float,
                 planning_attempts: int, ik_attempts: int, max_error: float,
                 grip_check_period: float, guard_clearance: float = GUARD_CLEARANCE):
        self.sim, self.controller, self.joint_filter = sim, controller, joint_filter
        self.checker, self.rng, self.record = checker, rng, record
        self.speed = as_positive(speed, "speed", 1.0)
        self.planning_attempts = as_count(planning_attempts, "planning_attempts", 1)
        self.ik_attempts = as_count(ik_attempts, "ik_attempts", 1)
        self.max_error = as_positive(max_error, "max_error")
        self.grip_check_period = as_float_in(grip_check_period, "grip_check_period", sim.dt,
                                             np.inf, "s")
        self.guard_clearance = as_positive(guard_clearance, "guard_clearance", 0.1)
        self.phase = ""
        self.log: list[tuple[str, loop.RunLog]] = []
        self.held_width: float | None = None
        self._sensing_torques = False

    @property
    def q_reference(self) -> np.ndarray:
        """Where the last motion's reference ended (not the noisy estimate) [rad], (7,)."""
        return self.log[-1][1].q_d[-1] if self.log else self.joint_filter.q

    # -- finding where to go -----------------------------------------------------
    def ik(self, T: np.ndarray, what: str, frame: str = "grasp") -> np.ndarray:
        """A collision-free configuration putting ``frame`` at ``T``, near the reference.

        The first attempt starts from :attr:`q_reference`, the others from a random
        elbow position; ``what`` names the pose in the error.
        """
        q0, residual = self.q_reference, None
        for _ in range(self.ik_attempts):
            try:
                q = kinematics.ik(T, q0, frame=frame, rng=self.rng, posture=q0)
            except IKError as error:
                residual = error.residual
            else:
                if self.checker.is_free(q):
                    return q
            # Another elbow position: joints 1 and 3 swing it about the shoulder-wrist line.
            q0 = robot.Q_READY.copy()
            q0[[0, 2]] += self.rng.uniform(-0.8, 0.8, 2)
        found = ("only solutions in collision" if residual is None
                 else f"residual {residual:.1e}")
        raise TaskAbortedError(f"no collision-free inverse kinematics solution {what} ({found})")

    def plan(self, q_goal: np.ndarray, what: str) -> list[np.ndarray]:
        """A shortcut RRT-Connect path from :attr:`q_reference` to ``q_goal``, free in the map.

        Every edge is certified by the checker's
        :meth:`~pandalab.collision.CollisionChecker.edge_is_free`.
        """
        q_start, reasons = self.q_reference, []
        is_free, edge_free = self.checker.is_free, self.checker.edge_is_free
        for _ in range(self.planning_attempts):
            try:
                path = planning.rrt_connect(q_start, q_goal, is_free, rng=self.rng,
                                            time_budget_s=10.0, edge_free=edge_free)
                return planning.shortcut(path, is_free, rng=self.rng, edge_free=edge_free)
            except PlanningError as error:
                reasons.append(error.reason)
        raise TaskAbortedError(f"no collision-free path {what} after "
                               f"{self.planning_attempts} attempts ({', '.join(reasons)})")

    # -- moving ------------------------------------------------------------------
    def move(self, path, speed: float | None = None, *, guarded: bool = False) -> None:
        """Follow the joint ``path`` (K, 7), timed at ``speed`` (default ``speed``).

        ``guarded``: a path free in the map (:meth:`plan`) is run under a
        :class:`~pandalab.collision.ClearanceGuard`: should the arm come within
        ``guard_clearance`` of a collision in the map, where it is or where
        its velocity leads within :data:`GUARD_HORIZON`, the reference stops, the
        arm holds it for :data:`PROTECTIVE_STOP`, and the skill raises
        :class:`~pandalab.errors.TaskAbortedError` naming the two bodies. A
        guarded motion also gives up at :data:`GUARDED_MAX_ERROR`.
        """
        self.follow(trajectory.time_parameterize(
            path, scale=self.speed if speed is None else speed), guarded=guarded)

    def straight(self, T: np.ndarray, speed: float = STRAIGHT_SPEED) -> np.ndarray:
        """Move the grasp point on a straight line to the pose ``T`` (4, 4); the joint
        path it took, shape (K, 7), which reversed (``move(path[::-1], speed)``)
        comes back to the very configuration it started from."""
        try:
            path = trajectory.cartesian_segment(self.q_reference, T)
        except IKError as error:
            raise TaskAbortedError(
                f"the straight-line motion has no IK solution ({error})") from error
        self.move(path, speed)
        return path

    def hold(self, duration: float) -> None:
        """Keep the arm at :attr:`q_reference` for ``duration`` [s]."""
        q = self.q_reference
        self.follow(trajectory.time_parameterize([q, q]), hold=duration)

    def weigh(self, at: np.ndarray | None = None, settle: float = WEIGH_SETTLE,
              duration: float = WEIGH_DURATION) -> weighing.StaticLoad:
        """Hold still, then read the joint torque sensors for ``duration``.

        The adaptive law pauses meanwhile: the shifts below creep under stiction,
        where the tracking error is friction's, not payload.

        Parameters
        ----------
        at : ndarray, shape (7,), optional
            The configuration to weigh at [rad], such as an earlier weighing's
            ``q``. After each ``settle`` the reference is shifted by what the arm
            is off it (its static tracking error), :data:`WEIGH_CORRECTIONS`
            times; a shift farther than :data:`MAX_WEIGH_SHIFT` is refused.
        settle : float
            How long the arm holds still before it reads, and after each shift [s].
        duration : float
            How long it reads [s], at least three periods.

        Returns
        -------
        pandalab.weighing.StaticLoad
            The Hann-weighted mean reading and estimated configuration (for
            :func:`pandalab.weighing.tare`).
        """
        settle = as_float_in(settle, "settle", self.sim.dt, 10.0, "s")
        duration = as_float_in(duration, "duration", 3 * self.sim.dt, 60.0, "s")
        adapting, self.controller.adapt = self.controller.adapt, False
        try:
            self.hold(settle)
            for _ in range(0 if at is None else WEIGH_CORRECTIONS):
                q_now = self.log[-1][1].q_est[-WEIGH_OFFSET_PERIODS:].mean(axis=0)
                offset = np.asarray(at) - q_now
                if np.abs(offset).max() > MAX_WEIGH_SHIFT:
                    raise TaskAbortedError(
                        f"the arm stands {1e3 * np.abs(offset).max():.1f} mrad off the "
                        f"configuration to weigh at, more than the "
                        f"{1e3 * MAX_WEIGH_SHIFT:.0f} mrad a shift may move it")
                q = self.q_reference
                self.move([q, q + offset], WEIGH_SPEED)
                self.hold(settle)
            first = len(self.log)
            self._sensing_torques = True
            self.hold(duration)
        finally:
            self._sensing_torques = False
            self.controller.adapt = adapting
        logs = [log for _, log in self.log[first:]]
        return weighing.static_load(np.vstack([log.q_est for log in logs]),
                                    np.vstack([log.tau_J for log in logs]))

    def follow(self, traj: trajectory.JointTrajectory, hold: float = 0.1, *,
               guarded: bool = False) -> None:
        """Track ``traj``, then hold its end for ``hold`` [s] (``guarded``: see :meth:`move`).

        While an object is held the motion runs in pieces of ``grip_check_period``,
        the grip checked after each; the pieces sample the very times of the whole.
        """
        dt = self.sim.dt
        steps = int(round((traj.duration + hold) / dt))
        piece = steps if self.held_width is None else int(round(self.grip_check_period / dt))
        guard = self._guard() if guarded else None
        for first in range(0, steps, piece):
            self._run(_Piece(traj, first, dt), min(piece, steps - first) * dt, guard)
            if self.held_width is not None:
                self._check_held()

    def _guard(self) -> collision.ClearanceGuard:
        if self.guard_clearance > self.checker.margin:
            raise ValueError(f"guard_clearance = {self.guard_clearance} m is above the "
                             f"map's margin of {self.checker.margin} m: a planned path "
                             "would stop the guard at once")
        return collision.ClearanceGuard(self.checker, self.guard_clearance,
                                        horizon=GUARD_HORIZON)

    def _run(self, traj: _Piece, duration: float,
             guard: collision.ClearanceGuard | None = None) -> None:
        max_error = self.max_error if guard is None else min(self.max_error, GUARDED_MAX_ERROR)
        log = loop.run(self.sim, self.controller, traj, duration=duration,
                       joint_filter=self.joint_filter, record=self.record,
                       max_error=max_error, stop_if=guard,
                       torque_sensors=self._sensing_torques,
                       motion_start=traj.first * self.sim.dt)
        if len(log.t):
            self.log.append((self.phase, log))
        if not log.stopped:
            return
        if guard is not None and guard.tripped is not None:
            stopped = f"stopped by the clearance guard in the {self.phase} phase: {log.stopped}"
            try:
                self.hold(PROTECTIVE_STOP)     # the reference stops where it was
            except TaskAbortedError as error:  # the stop failed too: say both
                raise TaskAbortedError(f"{stopped}; then {error}") from error
            raise TaskAbortedError(stopped)
        why = ("the motors saturated or the arm hit something" if guard is None else
               f"a guarded motion allows {GUARDED_MAX_ERROR} rad: the motors saturated, the "
               "arm hit something or it lags under a load its model lacks")
        raise TaskAbortedError(f"{log.stopped}, in the {self.phase} phase ({why})")

    # -- the hand ----------------------------------------------------------------
    def grasp(self, width: float) -> None:
        """Close the hand on an object ``width`` [m] across, and check that it holds it.

        The hand has no touch sensor: fingers closed past the object mean it is not there.
        """
        self.sim.close_gripper()
        self.hold(0.4)
        if self.sim.fingers < width / 2 - _FINGER_TOLERANCE:
            raise TaskAbortedError(f"grasp failed: the fingers closed to "
                                   f"{2e3 * self.sim.fingers:.0f} mm, narrower than the "
                                   f"{1e3 * width:.0f} mm object")
        self.held_width = width
        self._payload_changed(*PAYLOAD_PRIOR)

    def release(self) -> None:
        """Open the hand; from that instant the model carries no payload (keeping the
        estimate would push the emptied hand up: 0.15 rad at 3 kg)."""
        self.controller.adapt = False
        self.controller.m_hat = 0.0
        self.held_width = None
        self.sim.open_gripper()
        self._payload_changed(0.0, EMPTY_HAND_STD)
        self.hold(0.3)

    def _payload_changed(self, mass: float, std: float) -> None:
        if getattr(self.joint_filter, "has_payload_state", False):
            self.joint_filter.reset_payload(mass, std)

    def _check_held(self) -> None:
        if self.sim.fingers < self.held_width / 2 - _FINGER_TOLERANCE:
            raise TaskAbortedError(f"the object slipped out of the grasp in the "
                                   f"{self.phase} phase (noticed at t = {self.sim.t:.2f} s: "
                                   f"the fingers {2e3 * self.sim.fingers:.0f} mm apart)")


class _Piece:
    """A trajectory seen from its step ``first`` on: what ``loop.run`` tracks when a
    motion runs in pieces. It samples at ``(first + k) dt``, the very times of the
    motion run whole, so a motion in pieces is the same motion, bit for bit."""

    def __init__(self, traj: trajectory.JointTrajectory, first: int, dt: float):
        self.traj, self.first, self.dt = traj, first, dt

    def sample_many(self, times) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k = np.rint(np.asarray(times) / self.dt)
        return self.traj.sample_many((k + self.first) * self.dt)
