r"""The demonstration: find a box with the hand camera, carry it around a wall to a goal.

The scene (world frame at the robot's base, table top at z = 0):

* the object, a red box of :data:`OBJECT_SIZE` and unknown mass, standing
  upright and axis-aligned anywhere with x in :data:`OBJECT_REGION_X` and y in
  :data:`OBJECT_REGION_Y`;
* the goal, :data:`GOAL_XY` on the table, on the other side of
* a wall (:data:`WALL_CENTRE`, :data:`WALL_SIZE`) that the straight joint-space
  path from the object to the goal runs into.

:func:`pick_and_place` runs the whole loop of the book on it: search views with
the eye-in-hand camera, detections fused by the landmark filter, inverse
kinematics for the grasp, RRT-Connect around the wall, timed trajectories, and the
adaptive controller (on the learned arm model by default) estimating the object's
mass once it is held, with noisy joint readings filtered by the Kalman filter and
dry friction in every joint. The pipeline knows the scene's fixed parts (table,
wall, goal) and the object's size and colour; it never reads the object's true
position or mass, which only grade the result at the end.

A run is a script of the phases in :data:`PHASES` written in the arm's motion
skills (:class:`pandalab.skills.Skills`: ik, plan, move, straight, hold, weigh,
grasp, release), with its grasp and place poses from :func:`keyframes`, a pure function
of the object's estimate; the phase timings and the log are kept apart from both.
The motions of :data:`GUARDED_PHASES` run under a clearance guard on the robot's
map, and :func:`executed_clearance` re-checks what they did against the truth.

Failures end in the result, with a reason: the object not found, no plan, a grasp
that closed on nothing, a weighed mass above the rated payload (the object is
put back down), the object lost on the way, tracking lost (with the phase, and
the time on the simulator's clock, which starts with the run), a motion stopped by
the guard short of a collision (with the two bodies).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from pandalab import collision, control, joint_ekf, kinematics, loop, perception, robot
from pandalab import planning as planning  # the skills' planner, as task.planning
from pandalab._checks import as_choice, as_positive, as_vector
from pandalab.dynamics import PandaModel
from pandalab.errors import TaskAbortedError
from pandalab.estimation import JointFilter
from pandalab.landmark import LandmarkFilter
from pandalab.sim import CameraConfig, FaultLog, Faults, PandaSim
from pandalab.skills import EMPTY_HAND_STD, STRAIGHT_SPEED, Skills
from pandalab.weighing import Weighing, tare

OBJECT_REGION_X = (0.40, 0.60)
"""Where the object may stand, x [m]."""
OBJECT_REGION_Y = (-0.30, -0.10)
"""Where the object may stand, y [m]."""
OBJECT_SIZE = (0.04, 0.04, 0.08)
"""Edge lengths of the object [m], known to the robot (its mass is not)."""
OBJECT_COLOUR = (0.85, 0.1, 0.1, 1.0)
"""RGBA of the object, which the detector looks for."""
GOAL_XY = np.array([0.50, 0.30])
"""Where the object is to be put down [m]."""
WALL_CENTRE = (0.50, 0.10, 0.125)
"""Centre of the wall between the region and the goal [m]. Midway, so that the
forearm reaching down to the region's edge keeps clear of it."""
WALL_SIZE = (0.30, 0.04, 0.25)
"""Edge lengths of the wall [m]."""

SEARCH_VIEWS = ((0.50, -0.20, 0.50), (0.42, -0.12, 0.55), (0.58, -0.28, 0.55))
"""Camera positions of the search, each looking straight down [m]."""
SEARCH_ROUNDS = 2
"""Times the search views are visited before the object is declared not found (a
second round sees past a brief occlusion or lost frames)."""
LOOK_AROUND = ((0.0, 0.0), (0.06, 0.0), (-0.06, 0.0), (0.0, 0.05), (0.0, -0.05))
"""Offsets of joints 1 and 2 [rad] around a view that saw the object. Detections
from several poses average the pose-dependent bias, not only the pixel noise."""
TOP_FACE_BAND = 0.02
"""Depth band of the pixels taken as the object's top face [m] (4 sigma of the
default depth noise; the box's sides span its 8 cm height)."""
GRASP_DEPTH = OBJECT_SIZE[2] / 2
"""How far below the object's top the grasp point goes [m]. To its centre, where
the controller's payload model (a point mass at the grasp point) puts its mass."""
CLEARANCE = 0.10
"""Height of the pre-grasp and pre-place poses above the grasp and place poses [m]."""
OUTLIER_GATE = 400.0
"""Squared Mahalanobis distance above which the joint filter refuses a reading (20
sigma). The chi-square quantile (30 for a false alarm in 1e4) also refuses the good
readings of a filter whose model is briefly off, as when a heavy object leaves
the table before its mass is estimated; a 0.05 rad spike is at 50 sigma."""
MAX_TRACKING_ERROR = 0.25
"""Estimated tracking error [rad] at which a motion is given up (normally < 0.01;
lifting 3 kg before its mass is estimated sags the wrist by 0.1)."""
GRIP_CHECK_PERIOD = 0.1
"""How often the finger opening is checked while the object is held [s]. A box
that slides out is noticed within this (plus the fingers' 40 ms to close past
the tolerance), in the phase it happened, not at the end of the transfer."""
IK_ATTEMPTS = 10
"""IK solutions tried (from the current pose, then from random ones) for a free one."""
PHASES = ("search", "plan", "approach", "grasp", "lift", "transfer", "place", "release",
          "retreat")
"""The phases of a pick and place, in order."""


TORQUE_NOISE_STD = 0.05
"""Default noise of the joint torque sensors [N m], an assumption (Franka does not
state one)."""

RATED_PAYLOAD_MARGIN = 0.01
"""How far above the rated payload the weighed mass may read before the object is
refused, relative: the tare's error from 1 to 3 kg is below half of this
(bench_task: 0.2 % at most), so a box at the rating is not refused for it."""

LOAD_CHANGE_TOLERANCE = (0.1, 0.05)
"""How far the adaptive estimate may differ from the weighed mass after the lift before
the task takes the load as changed in the hand, relative and absolute [-, kg]: the
estimate at the end of the lift is within 5 % for all but the lightest boxes
(bench_task), and within a few hundredths of a kilogram for those."""


def _load_changed(m_hat: float, weighed: float) -> bool:
    relative, absolute = LOAD_CHANGE_TOLERANCE
    return abs(m_hat - weighed) > relative * weighed + absolute


PAYLOAD_LAWS = ("rigid", "point mass")
"""The payload models the task's adaptive law can assume (``TaskOptions.payload_law``)."""


@dataclass(frozen=True)
class TaskOptions:
    r"""How :func:`pick_and_place` runs; every field has the demonstration's default.

    Attributes
    ----------
    model : {"learned", "true"}
        The arm model of the controller and the joint filter: the networks of the
        modeling chapter (:func:`pandalab.learning.pretrained.load`) or
        :class:`~pandalab.dynamics.PandaModel`.
    adaptive : bool
        Adapt the mass estimate (False: the payload-free model throughout).
    adaptation_gain : float
        :math:`\gamma` of the adaptive law: faster against noisier.
    payload_law : {"rigid", "point mass"}
        What the adaptive law assumes the object is: a rigid body whose mass and
        first moment it adapts, so that a moment at the hand (a box gripped off
        its centre) is not read as a wrong mass
        (:class:`~pandalab.control.RigidPayloadController`, the first moment's
        gain :data:`~pandalab.control.RIGID_PAYLOAD_GAINS`; the lift adapts the
        mass alone, and the box is set down with the mass alone), or a point mass
        at the grasp point (:class:`~pandalab.control.AdaptiveController`).
    friction : {"dry", "none"}
        Joint friction in the simulated world.
    friction_compensation : bool, optional
        Feed forward the arm's identified Coulomb friction. None (the default):
        exactly when the world has friction; compensating friction that is not
        there pushes the arm as hard the other way.
    joint_noise_std : float
        Encoder noise [rad].
    torque_noise_std : float
        Noise of the joint torque sensors [N m], which weigh the object
        (:func:`pandalab.weighing.tare`).
    depth_noise_std : float
        Camera depth noise [m].
    rgb_noise_std : float
        Camera colour noise [0-255 levels].
    speed : float
        Fraction of the velocity and acceleration limits for the free motions.
    planning_attempts : int
        RRT-Connect attempts (new seeds) before a plan fails.
    rated_payload : float
        Heavier objects are refused, weighed by the tare (with
        :data:`RATED_PAYLOAD_MARGIN`) [kg].
    object_friction : float
        Friction coefficient of the object's surfaces, part of the scene: a
        slippery object slips out of the grasp.
    faults : pandalab.sim.Faults, optional
        Faults injected into the simulated robot (dropped or spiking readings,
        lost or occluded frames, a mass change or a slip after lift-off, weaker
        motors); what they did is in ``PickPlaceResult.faults``.
    joint_filter : {"kalman", "ekf"}
        The joint filter: :class:`~pandalab.estimation.JointFilter`, which takes
        the controller's mass estimate as an input, or
        :class:`~pandalab.joint_ekf.JointEKF` with its disturbance and mass states
        (:data:`EKF_DISTURBANCE`, :data:`~pandalab.joint_ekf.UNKNOWN_PAYLOAD` for
        the mass).
    gui : bool
        Show PyBullet's window.
    """

    model: str = "learned"
    adaptive: bool = True
    adaptation_gain: float = 5.0
    payload_law: str = "rigid"
    friction: str = "dry"
    friction_compensation: bool | None = None
    joint_noise_std: float = 1e-3
    torque_noise_std: float = TORQUE_NOISE_STD
    depth_noise_std: float = 0.005
    rgb_noise_std: float = 5.0
    speed: float = 0.5
    planning_attempts: int = 3
    rated_payload: float = robot.RATED_PAYLOAD_KG
    object_friction: float = 1.0
    faults: Faults | None = None
    joint_filter: str = "kalman"
    gui: bool = False

    def __post_init__(self):
        for name in ("adaptive", "friction_compensation", "gui"):
            value = getattr(self, name)
            if not (isinstance(value, bool | np.bool_)
                    or (value is None and name == "friction_compensation")):
                raise ValueError(f"{name} = {value!r} must be True or False"
                                 + (" (or None)" if name == "friction_compensation" else ""))
        as_choice(self.model, "model", ("learned", "true"))
        as_choice(self.friction, "friction", ("dry", "none"))
        as_choice(self.joint_filter, "joint_filter", ("kalman", "ekf"))
        as_choice(self.payload_law, "payload_law", PAYLOAD_LAWS)
        as_positive(self.joint_noise_std, "joint_noise_std", 0.01, allow_zero=True)
        as_positive(self.torque_noise_std, "torque_noise_std", 10.0, allow_zero=True)
        as_positive(self.depth_noise_std, "depth_noise_std", 0.05, allow_zero=True)
        as_positive(self.rgb_noise_std, "rgb_noise_std", 50.0, allow_zero=True)
        as_positive(self.speed, "speed", 1.0)
        as_positive(self.adaptation_gain, "adaptation_gain", 1e4)
        as_positive(self.rated_payload, "rated_payload", robot.RATED_PAYLOAD_KG)
        as_positive(self.object_friction, "object_friction", 10.0)
        if isinstance(self.planning_attempts, bool) or not isinstance(
                self.planning_attempts, int) or not 1 <= self.planning_attempts <= 20:
            raise ValueError(f"planning_attempts = {self.planning_attempts!r} must be an "
                             "integer in [1, 20]")


def _adaptive_law(options: TaskOptions, model, dt: float) -> control.AdaptiveController:
    """The task's adaptive controller, adaptation off until the grasp."""
    common = {"m_max": 2 * options.rated_payload, "adapt": False, "rest_speed": 0.01,
              "coulomb": robot.coulomb_friction_levels() if _compensates(options) else None}
    if options.payload_law == "point mass":
        return control.AdaptiveController(model, dt, gamma=options.adaptation_gain, **common)
    first_moment = control.RIGID_PAYLOAD_GAINS["h"]
    return control.RigidPayloadController(
        model, dt, gamma=[options.adaptation_gain] + 3 * [first_moment], **common)


@contextmanager
def _mass_alone(controller: control.AdaptiveController) -> Iterator[None]:
    """Adapt only the mass for a while (a rigid law's other gains held at zero).

    The lift is short, and the carry starts from its last estimate: the first
    moment, slow by design, would take part of the box's torque there and leave
    the mass low (6 % at 1 kg).
    """
    if not isinstance(controller, control.RigidPayloadController):
        yield
        return
    kept = controller.Gamma.copy()
    controller.Gamma[1:] = 0.0
    try:
        yield
    finally:
        controller.Gamma = kept


def _compensates(options: TaskOptions) -> bool:
    """Whether the controller feeds the identified Coulomb friction forward."""
    if options.friction_compensation is None:
        return options.friction != "none"
    return bool(options.friction_compensation)


@dataclass
class PhaseTiming:
    """Simulated and wall-clock time spent in one phase [s]."""

    #: Simulated time [s].
    sim_s: float = 0.0
    #: Wall-clock time [s].
    wall_s: float = 0.0


@dataclass
class TaskLog:
    """Time series of a pick and place, one row per control period.

    ``q``, ``dq``, ``object_position``, ``object_quaternion`` (xyzw) and ``fingers``
    (the opening of each finger [m]) are the simulator's truth, kept for the replay
    and for grading; the pipeline decided on its own readings, and on ``q_est``,
    ``dq_est``, the joint filter's estimates.
    """

    #: Time of each row [s], shape (K,).
    t: np.ndarray
    #: True joint angles [rad], shape (K, 7).
    q: np.ndarray
    #: Desired joint angles [rad], shape (K, 7).
    q_d: np.ndarray
    #: Commanded joint torques [N m], shape (K, 7).
    tau: np.ndarray
    #: The adaptive law's payload-mass estimate [kg], shape (K,).
    m_hat: np.ndarray
    #: Opening of each finger [m], shape (K,).
    fingers: np.ndarray
    #: The object's true position [m], shape (K, 3).
    object_position: np.ndarray
    #: The object's true orientation (xyzw), shape (K, 4).
    object_quaternion: np.ndarray
    #: Index into PHASES of each row.
    phase: np.ndarray
    #: True joint velocities [rad/s], shape (K, 7).
    dq: np.ndarray
    #: The joint filter's angles [rad], shape (K, 7).
    q_est: np.ndarray
    #: The joint filter's velocities [rad/s], shape (K, 7).
    dq_est: np.ndarray


@dataclass
class PickPlaceResult:
    """What :func:`pick_and_place` did.

    Attributes
    ----------
    success : bool
        The object stands within 2 cm of the goal and the hand has let go.
    reason : str or None
        Why not, when ``success`` is False.
    placement_error_m : float
        Distance of the object's final position from :data:`GOAL_XY`, in the
        table plane [m] (wherever it ended).
    mass_estimate_kg : float
        The controller's estimate above the goal, before the object is put down:
        the mean of its estimate over the carry (see
        :meth:`~pandalab.control.AdaptiveController.restart_average`) [kg]. A run
        that stopped before gives the estimate at the end of the lift, or the
        weighed mass if the two disagreed (:data:`LOAD_CHANGE_TOLERANCE`; 0 before
        the lift).
    weighing : pandalab.weighing.Weighing or None
        The object weighed by the joint torque sensors after the lift, against the
        empty hand above the object before the descent, at nearly the same
        configuration (:func:`pandalab.weighing.tare`): friction is not in it, and
        the arm model enters only through the small difference of the two
        configurations. The rated-payload check reads it. None if the run stopped
        before; its mass is :attr:`weighed_mass_kg`.
    sim_time_s : float
        Simulated duration [s].
    wall_time_s : float
        Wall-clock duration [s].
    object_estimate : ndarray, shape (3,) or None
        Where the camera put the object's centre [m].
    object_estimate_error_m : float or None
        Its distance from the true initial centre [m] (grading only).
    phases : dict of str to PhaseTiming
    faults : FaultLog
        What the injected faults did (all zero without faults).
    readings_rejected : int
        Joint readings the filter's outlier gate refused.
    saturated_steps : int
        Control periods in which some joint's command hit its torque limit.
    found_at : tuple of 2 ints or None
        ``(round, view)`` of the search, both counted from 1, whose look found the
        object (``(2, 1)``: the first view of the second round); None if not found.
    log : TaskLog
    """

    success: bool
    reason: str | None
    placement_error_m: float
    mass_estimate_kg: float
    weighing: Weighing | None
    sim_time_s: float
    wall_time_s: float
    object_estimate: np.ndarray | None
    object_estimate_error_m: float | None
    phases: dict[str, PhaseTiming]
    faults: FaultLog
    readings_rejected: int
    saturated_steps: int
    found_at: tuple[int, int] | None
    log: TaskLog = field(repr=False)

    @property
    def weighed_mass_kg(self) -> float | None:
        """The weighed mass [kg] (``weighing``), None if the run stopped before."""
        return None if self.weighing is None else self.weighing.mass

    def replay_boxes(self) -> list[dict]:
        """The wall and the object as keyword arguments of :class:`pandalab.viz.BoxTrack`."""
        return [dict(name="wall", size=WALL_SIZE, colour=(0.6, 0.6, 0.65),
                     positions=np.asarray(WALL_CENTRE)),
                dict(name="object", size=OBJECT_SIZE, colour=OBJECT_COLOUR[:3],
                     positions=self.log.object_position,
                     quaternions=self.log.object_quaternion)]

    def summary(self) -> str:
        """One line for a terminal or a notebook."""
        outcome = "success" if self.success else f"failed: {self.reason}"
        weighed = ("" if self.weighed_mass_kg is None
                   else f" (weighed {self.weighed_mass_kg:.3f} kg)")
        return (f"{outcome}; placement error {1e3 * self.placement_error_m:.1f} mm, "
                f"mass estimate {self.mass_estimate_kg:.3f} kg{weighed}, "
                f"{self.sim_time_s:.1f} s simulated in {self.wall_time_s:.1f} s")


def hand_down(position) -> np.ndarray:
    """Grasp pose at ``position`` [m] with the hand pointing down, fingers along y."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = as_vector(position, "position", 3)
    return T


def check_object_xy(object_xy) -> np.ndarray:
    """``object_xy`` as a (2,) array inside the object region, or ValueError."""
    xy = as_vector(object_xy, "object_xy", 2)
    for i, (axis, (low, high)) in enumerate(zip("xy", (OBJECT_REGION_X, OBJECT_REGION_Y),
                                                strict=True)):
        if not low <= xy[i] <= high:
            raise ValueError(f"object_xy[{i}] = {xy[i]:.3f} m ({axis}) is outside "
                             f"[{low:.2f}, {high:.2f}]")
    return xy


@dataclass(frozen=True)
class Keyframes:
    """The grasp-point poses a pick and place passes through (world frame, (4, 4) each).

    Every pose points the hand down with the fingers along the world's y axis, the
    way the object's faces are aligned.
    """

    #: :data:`CLEARANCE` above the grasp.
    pre_grasp: np.ndarray
    #: :data:`GRASP_DEPTH` below the object's top, at its centre.
    grasp: np.ndarray
    #: :data:`CLEARANCE` above the place.
    pre_place: np.ndarray
    #: The grasp point when the object stands at :data:`GOAL_XY`.
    place: np.ndarray


PLACE_HEIGHT = 0.002
"""How far above the table the object's bottom is when the hand lets it go [m]."""


def keyframes(object_centre) -> Keyframes:
    """The :class:`Keyframes` for an object whose centre is estimated at ``object_centre``.

    A pure function of the estimate and the task's constants (:data:`GOAL_XY`,
    :data:`OBJECT_SIZE`, :data:`GRASP_DEPTH`, :data:`CLEARANCE`,
    :data:`PLACE_HEIGHT`): no simulator, no planner.

    Parameters
    ----------
    object_centre : array_like, shape (3,)
        Estimated centre of the object [m].

    Examples
    --------
    >>> k = keyframes([0.5, -0.2, 0.04])
    >>> k.grasp[:3, 3].round(3).tolist(), k.pre_grasp[2, 3].round(3)
    ([0.5, -0.2, 0.04], np.float64(0.14))
    """
    centre = as_vector(object_centre, "object_centre", 3)
    grasp = hand_down(centre + [0.0, 0.0, OBJECT_SIZE[2] / 2 - GRASP_DEPTH])
    place = hand_down([*GOAL_XY, OBJECT_SIZE[2] - GRASP_DEPTH + PLACE_HEIGHT])
    return Keyframes(grasp @ _lift(CLEARANCE), grasp, place @ _lift(CLEARANCE), place)


class _PickAndPlace:
    """One run: the world, the robot's software and its skills, and the phase script."""

    def __init__(self, object_xy: np.ndarray, object_mass: float, seed: int,
                 options: TaskOptions, progress: Callable[[str], None] | None):
        self.options = options
        camera = CameraConfig(depth_noise_std=options.depth_noise_std,
                              rgb_noise_std=options.rgb_noise_std)
        friction = None if options.friction == "none" else options.friction
        self.sim = PandaSim(gui=options.gui, friction=friction, seed=seed,
                            joint_noise_std=options.joint_noise_std,
                            torque_noise_std=options.torque_noise_std, camera=camera,
                            faults=options.faults)
        self.sim.add_obstacle(WALL_CENTRE, WALL_SIZE, (0.6, 0.6, 0.65, 1.0))
        self.box = self.sim.add_object([*object_xy, OBJECT_SIZE[2] / 2], object_mass,
                                       size=OBJECT_SIZE, colour=OBJECT_COLOUR,
                                       lateral_friction=options.object_friction)
        self.true_centre = self.sim.object_pose(self.box)[0]
        # The robot's software from here on: its models, filters and map.
        self.model = _arm_model(options.model, options.joint_filter)
        self.controller = _adaptive_law(options, self.model, self.sim.dt)
        self.joint_filter = _joint_filter(options, self.model, self.controller.coulomb,
                                          self.sim.dt, loop.first_reading(self.sim).q)
        self.checker = collision.CollisionChecker()
        self.checker.add_box(WALL_CENTRE, WALL_SIZE, name="the wall")
        self.skills = Skills(self.sim, self.controller, self.joint_filter, self.checker,
                             np.random.default_rng(seed), record=self._record,
                             speed=options.speed, planning_attempts=options.planning_attempts,
                             ik_attempts=IK_ATTEMPTS, max_error=MAX_TRACKING_ERROR,
                             grip_check_period=GRIP_CHECK_PERIOD)
        self.clock = _PhaseClock(progress)
        self.object_estimate: np.ndarray | None = None
        self.found_at: tuple[int, int] | None = None
        self.mass_estimate = 0.0
        self.weighing: Weighing | None = None

    def close(self) -> None:
        self.sim.close()
        self.checker.close()
        if isinstance(self.model, PandaModel):
            self.model.close()

    def _record(self) -> np.ndarray:
        """The truth kept each period for the replay: the object's pose, the fingers."""
        position, quaternion = self.sim.object_pose(self.box)
        return np.concatenate([position, quaternion, [self.sim.fingers]])

    def _enter(self, phase: str) -> None:
        self.clock.enter(phase)
        self.skills.phase = phase

    # -- the phases ------------------------------------------------------------
    def search(self) -> None:
        """Visit the search views until one sees the object: :attr:`object_estimate`."""
        self._enter("search")
        for round_ in range(1, SEARCH_ROUNDS + 1):
            for number, view in enumerate(SEARCH_VIEWS, start=1):
                q_view = self.skills.ik(hand_down(view), "for a search view", frame="camera")
                self.skills.move(self.skills.plan(q_view, "to a search view"), guarded=True)
                if self._look_around(q_view):
                    self.found_at = (round_, number)
                    return
        raise TaskAbortedError(f"object not found: no detection from {len(SEARCH_VIEWS)} search "
                               f"views, {SEARCH_ROUNDS} times each")

    def _look_around(self, q_view: np.ndarray) -> bool:
        """Look from the :data:`LOOK_AROUND` poses about ``q_view``, fusing what is seen
        into :attr:`object_estimate`; False when the first look sees nothing."""
        landmark = None
        for offset in LOOK_AROUND:
            q = q_view.copy()
            q[:2] += offset
            if not np.allclose(q, self.skills.q_reference):
                self.skills.move([self.skills.q_reference, q], guarded=True)
            self.skills.hold(0.1)
            image = self.sim.camera_image()
            detection = None if image is None else perception.detect(
                image, OBJECT_COLOUR, nearest_face=TOP_FACE_BAND)
            if detection is None:
                if landmark is None:
                    return False              # nothing at the view's centre: next view
                continue
            # The camera's pose from the joint estimate, and that estimate's uncertainty.
            q_hat, P_q = self.joint_filter.q, self.joint_filter.P[:7, :7]
            T_camera = kinematics.fk(q_hat, "camera")
            if landmark is None:
                landmark = LandmarkFilter.from_detection(
                    detection, image.K, T_camera, q=q_hat, P_q=P_q, sigma_p0=0.05,
                    sigma_pixel=1.0, sigma_depth=max(self.options.depth_noise_std, 1e-3))
            else:
                landmark.update(detection, image.K, T_camera, q=q_hat, P_q=P_q)
        top = landmark.p
        self.object_estimate = top - np.array([0.0, 0.0, OBJECT_SIZE[2] / 2])
        return True

    def pick(self) -> None:
        """Plan to the object, weigh the empty hand above it, approach, grasp, lift it
        back to the same configuration and weigh it there: ``weighing``."""
        poses = keyframes(self.object_estimate)
        self._enter("plan")
        self.checker.fingers = robot.FINGER_OPENING_MAX
        path = self.skills.plan(self.skills.ik(poses.pre_grasp, "above the object"),
                                "to the object")
        self._enter("approach")
        self.skills.move(path, guarded=True)
        empty = self.skills.weigh()
        self._enter("grasp")        # down to the box, unguarded: the fingers go round it
        descent = self.skills.straight(poses.grasp)
        self.skills.grasp(OBJECT_SIZE[1])
        self.controller.adapt = self.options.adaptive
        self._enter("lift")
        with _mass_alone(self.controller):
            self.skills.move(descent[::-1], STRAIGHT_SPEED)
            loaded = self.skills.weigh(at=empty.q)
        # The model's own gravity, not a cache's: the correction is a difference of
        # a few milliradians, below a cache's refresh distance.
        self.weighing = tare(loaded, empty, getattr(self.model, "model", self.model))
        if self.options.adaptive and _load_changed(self.controller.m_hat,
                                                   self.weighing.mass):
            # The torque sensors weighed a load the law has not learned: it changed in
            # the hand while the law paused. Carry on from what was weighed.
            self.controller.m_hat = float(np.clip(self.weighing.mass, 0.0,
                                                  self.controller.m_max))
        self.mass_estimate = self.controller.m_hat
        if self.weighing.mass > (1 + RATED_PAYLOAD_MARGIN) * self.options.rated_payload:
            self._put_back(poses.grasp)

    def _put_back(self, T_grasp: np.ndarray) -> None:
        """Set the object down at ``T_grasp``, let go, back off; then end the run."""
        weighed = self.weighing.mass
        self.skills.straight(T_grasp @ _lift(0.003))
        self.skills.release()
        self.skills.straight(hand_down(kinematics.fk(self.skills.q_reference)[:3, 3]
                                       + [0, 0, CLEARANCE]))
        raise TaskAbortedError(f"the object is too heavy: weighed {weighed:.2f} kg, above "
                               f"the rated payload of {self.options.rated_payload:.1f} kg; "
                               "put back down")

    def place(self) -> None:
        """Carry the object around the wall, put it down at the goal, let go, back off."""
        self._enter("transfer")
        self._carry_in_the_map()
        poses = keyframes(self.object_estimate)
        path = self.skills.plan(self.skills.ik(poses.pre_place, "above the goal"), "to the goal")
        self.controller.restart_average()
        self.skills.move(path, guarded=True)
        # The estimate above the goal, before the table takes any of the weight
        # (contact forces are not payload, so the adaptation stops here): the mean
        # over the carry, which the placement then uses too.
        self.mass_estimate = self.controller.m_average
        self.controller.m_hat = self.mass_estimate
        self.controller.adapt = False
        if isinstance(self.controller, control.RigidPayloadController):
            # The first moment's torque balances the box's weight about the grasp
            # point only while the box hangs; once the table carries it, that torque
            # would tip the box in the fingers as it lands: set it down as a point mass.
            self.controller.theta_hat[1:] = 0.0
        self._enter("place")
        self.skills.straight(poses.place)
        self.skills.hold(0.2)
        self._enter("release")
        self.skills.release()
        self._enter("retreat")
        self.skills.straight(poses.pre_place)

    def _carry_in_the_map(self) -> None:
        """Attach the estimated box, lifted by :data:`CLEARANCE`, to the hand in the map."""
        T_hand = kinematics.fk(self.skills.q_reference, "hand")
        box_id = self.checker.add_box(self.object_estimate + [0, 0, CLEARANCE], OBJECT_SIZE,
                                      name="the object")
        T_box = np.eye(4)
        T_box[:3, 3] = self.object_estimate + [0.0, 0.0, CLEARANCE]
        self.checker.fingers = OBJECT_SIZE[1] / 2
        self.checker.attach(box_id, np.linalg.inv(T_hand) @ T_box)


# -- the record ----------------------------------------------------------------------

class _PhaseClock:
    """Wall-clock time charged to each phase, and the ``progress`` callback told of each."""

    def __init__(self, progress: Callable[[str], None] | None):
        self.progress = progress
        self.wall_s = dict.fromkeys(PHASES, 0.0)
        self.phase = PHASES[0]
        self._start: float | None = None   # None before the first phase (the set-up)

    def enter(self, phase: str) -> None:
        self.stop()
        self.phase = phase
        if self.progress is not None:
            self.progress(phase)

    def stop(self) -> None:
        """Charge the time since the last phase change to that phase."""
        now = time.perf_counter()
        if self._start is not None:
            self.wall_s[self.phase] += now - self._start
        self._start = now


def _phase_timings(motions: list[tuple[str, loop.RunLog]], dt: float,
                   wall_s: dict[str, float]) -> dict[str, PhaseTiming]:
    """Each phase's simulated time, its motions' in order, beside its wall-clock time."""
    phases = {name: PhaseTiming(wall_s=wall_s[name]) for name in PHASES}
    for phase, log in motions:
        phases[phase].sim_s += log.t[-1] + dt
    return phases


def _task_log(motions: list[tuple[str, loop.RunLog]], dt: float) -> TaskLog:
    """The motions' logs end to end, on one clock, rows labelled by phase."""
    if not motions:
        empty = np.empty((0, robot.N_JOINTS))
        return TaskLog(np.empty(0), empty, empty, empty, np.empty(0), np.empty(0),
                       np.empty((0, 3)), np.empty((0, 4)), np.empty(0, dtype=int), empty,
                       empty, empty)
    t0 = np.cumsum([0.0] + [log.t[-1] + dt for _, log in motions[:-1]])
    cat = np.concatenate
    recorded = cat([log.recorded for _, log in motions])
    return TaskLog(cat([log.t + t for (_, log), t in zip(motions, t0, strict=True)]),
                   cat([log.q for _, log in motions]),
                   cat([log.q_d for _, log in motions]),
                   cat([log.tau for _, log in motions]),
                   cat([log.m_hat for _, log in motions]),
                   recorded[:, 7], recorded[:, :3], recorded[:, 3:7],
                   cat([np.full(len(log.t), PHASES.index(phase)) for phase, log in motions]),
                   *(cat([getattr(log, name) for _, log in motions])
                     for name in ("dq", "q_est", "dq_est")))


def _result(run: _PickAndPlace, reason: str | None, wall_s: float) -> PickPlaceResult:
    """What ``run`` did, graded against the truth; ``reason`` why it stopped, if it did."""
    run.clock.stop()
    sim, motions = run.sim, run.skills.log
    log = _task_log(motions, sim.dt)
    final = sim.object_pose(run.box)[0]
    placement_error = float(np.linalg.norm(final[:2] - GOAL_XY))
    success = reason is None and placement_error <= 0.02
    if reason is None and not success:
        reason = f"the object ended {1e2 * placement_error:.1f} cm from the goal"
    estimate_error = (None if run.object_estimate is None
                      else float(np.linalg.norm(run.object_estimate - run.true_centre)))
    tau_max = robot.joint_limits().tau_max * sim.faults.torque_scale
    saturated = control.saturated_periods(log.tau, tau_max)
    return PickPlaceResult(success, reason, placement_error, float(run.mass_estimate),
                           run.weighing,
                           float(sim.t), wall_s, run.object_estimate, estimate_error,
                           _phase_timings(motions, sim.dt, run.clock.wall_s), sim.fault_log,
                           run.joint_filter.rejected, saturated, run.found_at, log)


def _lift(height: float) -> np.ndarray:
    """Right-multiplied on a hand-down pose: ``height`` [m] straight up (hand z is down)."""
    T = np.eye(4)
    T[2, 3] = -height
    return T


@contextmanager
def _one_torch_thread(model: str) -> Iterator[None]:
    """Run the learned model's networks on one torch thread, then restore the setting.

    They are tiny: a pool of threads only adds its overhead, and contends with the
    simulator for the cores (``benchmarks/bench_task.py`` measures the difference).
    """
    if model != "learned":
        yield
        return
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


EKF_DISTURBANCE = {"sigma_disturbance": 0.3, "disturbance_std": 0.5, "sigma_payload": 0.3,
                   "sigma_acc": 2.0}
"""The disturbance and mass walk and the white acceleration noise of the task's
:class:`~pandalab.joint_ekf.JointEKF` [N m/sqrt(s), N m, kg/sqrt(s), rad/s^2]: besides
the arm model's error, the world's friction beyond its compensation and the grasp's
contacts. With the constant disturbance that the true model's consistency test uses
(:data:`pandalab.joint_ekf.SETTINGS`), the filter loses the arm at the first contact.
The acceleration noise is the task's Kalman filter's: it covers a joint breaking away
from stiction, which the compensated smooth Coulomb model does not predict. Without
it, the disturbance state had explained the stuck joint's torque, and the estimate
stayed at rest while joint 7 slipped away (0.077 rad off, beyond the guarded bound,
in one of 20 default pick and places)."""


def _joint_filter(options: TaskOptions, model, coulomb, dt: float, q0: np.ndarray):
    """The joint filter ``options.joint_filter`` on ``model``, its estimate starting at ``q0``."""
    sigma_q = max(options.joint_noise_std, 1e-5)
    if options.joint_filter == "kalman":
        return JointFilter(dt, sigma_q, sigma_acc=2.0, q0=q0, gate=OUTLIER_GATE, model=model,
                           coulomb=coulomb)
    # The hand starts empty; the skills restart the mass state at the grasp.
    return joint_ekf.JointEKF(dt, sigma_q, model=model, q0=q0, coulomb=coulomb,
                              **EKF_DISTURBANCE,
                              payload_mean=0.0, payload_std=EMPTY_HAND_STD)


def _arm_model(name: str, joint_filter: str):
    if name == "true":
        return PandaModel()
    from pandalab.learning import pretrained  # torch only when the learned model is used
    return control.CachedModel(pretrained.load(), first_order=joint_filter == "ekf")


GUARDED_PHASES = ("search", "approach", "transfer")
"""The phases whose motions (not their holds) run under the clearance guard. The paths
planned in the map and the small moves around a search view. The other phases go to
or from contact (down to the box and up with it, down to the table, away from it)."""


def executed_clearance(result: PickPlaceResult, phases: tuple[str, ...] = GUARDED_PHASES,
                       max_distance: float = 0.2) -> dict[str, float]:
    """Smallest distance [m], along each of ``phases`` as it ran, between the arm, the
    object, the table and the wall (the standing object too, which the robot's map
    leaves out before the grasp).

    The planner keeps its margin around the *reference*, and the guard around the
    estimate in the robot's map; the arm runs neither exactly, so what counts is
    the motion that ran. This re-checks it against the truth, in a
    :class:`~pandalab.collision.CollisionChecker` with no margin (self-collision,
    arm and object against the table and the wall): the simulator's joint angles
    at every control period of the phase; the fingers open as wide as they were
    (or as they closed on the object); the object standing where the simulator
    put it, or in the transfer held where the simulator held it (its pose in the
    hand at the transfer's start). Negative is penetration. Phases that did not
    run are left out.

    Raises
    ------
    ValueError
        If ``phases`` names a phase that is not one of :data:`GUARDED_PHASES`.
    """
    unknown = sorted(set(phases) - set(GUARDED_PHASES))
    if unknown:
        raise ValueError(f"phases = {unknown} are not among the guarded phases "
                         f"{GUARDED_PHASES}")
    log = result.log
    out = {}
    with collision.CollisionChecker(margin=0.0) as checker:   # one world for every phase
        checker.add_box(WALL_CENTRE, WALL_SIZE)
        for phase in phases:
            rows = np.flatnonzero(log.phase == PHASES.index(phase))
            if len(rows):
                out[phase] = _phase_clearance(checker, log, rows, phase == "transfer",
                                              max_distance)
    return out


def _phase_clearance(checker: collision.CollisionChecker, log: TaskLog, rows: np.ndarray,
                     held: bool, max_distance: float) -> float:
    """Smallest distance along ``rows`` of ``log`` in ``checker``, the object added held
    or standing for the phase, and removed after it."""
    from scipy.spatial.transform import Rotation

    first = rows[0]
    box = checker.add_box(log.object_position[first], OBJECT_SIZE, log.object_quaternion[first])
    # Held: as they closed on the box; else their widest in the phase (open).
    opening = log.fingers[first] if held else log.fingers[rows].max()
    checker.fingers = min(float(opening), robot.FINGER_OPENING_MAX)
    if held:
        T_box = np.eye(4)
        T_box[:3, :3] = Rotation.from_quat(log.object_quaternion[first]).as_matrix()
        T_box[:3, 3] = log.object_position[first]
        checker.attach(box, np.linalg.inv(kinematics.fk(log.q[first], "hand")) @ T_box)
    try:
        return min(checker.distance(log.q[k], max_distance) for k in rows)
    finally:
        checker.remove(box)


def transfer_clearance(result: PickPlaceResult, max_distance: float = 0.2) -> float:
    """:func:`executed_clearance` of the transfer [m]: the executed carry, the object
    held where the simulator held it.

    Raises
    ------
    ValueError
        If the run ended before its transfer.
    """
    clearance = executed_clearance(result, ("transfer",), max_distance)
    if "transfer" not in clearance:
        raise ValueError("the run has no transfer phase (it ended before: "
                         f"{result.reason})")
    return clearance["transfer"]


def pick_and_place(object_xy, object_mass: float, seed: int = 0, *,
                   progress: Callable[[str], None] | None = None,
                   **options) -> PickPlaceResult:
    """Find the object, pick it up, carry it around the wall and put it down at the goal.

    Parameters
    ----------
    object_xy : array_like, shape (2,)
        Where the object stands [m], inside :data:`OBJECT_REGION_X` x
        :data:`OBJECT_REGION_Y` (the pipeline never reads it).
    object_mass : float
        Its mass [kg], in (0, 10] (the pipeline never reads it either; above the
        rated 3 kg it should refuse).
    seed : int
        Seeds the sensor noise, IK restarts and the planner: same seed, same run.
    progress : callable, optional
        Called with each phase's name as it starts.
    **options
        Fields of :class:`TaskOptions`.

    Returns
    -------
    PickPlaceResult
        Failures are results too (``success`` False, with a ``reason``).

    Raises
    ------
    ValueError
        A position outside the region, a mass outside (0, 10] kg, an unknown option.
    """
    xy = check_object_xy(object_xy)
    mass = as_positive(object_mass, "object_mass", 10.0)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    unknown = sorted(set(options) - set(TaskOptions.__dataclass_fields__))
    if unknown:
        raise ValueError(f"unknown option(s) {', '.join(unknown)}; valid options are "
                         f"{', '.join(TaskOptions.__dataclass_fields__)}")
    if progress is not None and not callable(progress):
        raise ValueError(f"progress must be a callable taking a phase name, got {progress!r}")
    task_options = TaskOptions(**options)
    with _one_torch_thread(task_options.model):
        run = _PickAndPlace(xy, mass, int(seed), task_options, progress)
        start = time.perf_counter()
        reason = None
        try:
            try:
                run.search()
                run.pick()
                run.place()
            except TaskAbortedError as failure:
                reason = str(failure)
            return _result(run, reason, time.perf_counter() - start)
        finally:   # also when something raises: no PyBullet client outlives the run
            run.close()
