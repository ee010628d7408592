r"""The simulated world, the course's ground truth: a Panda on a table in PyBullet.

:class:`PandaSim` steps the arm under torque control at 1 kHz with everything a
real Panda would feel (identified inertials, optional joint friction, contacts,
a gripper holding a box) and gives out only what a real robot's sensors give:
noisy joint readings and eye-in-hand RGB-D images. Its true state (``q``,
``dq``, object poses) is there for checking results, never for controllers.

Set-up choices, each needed for the simulation to agree with the model
(:mod:`pandalab.dynamics`) and each tested:

* Link and joint damping are zeroed (Bullet adds 0.04 to every body).
* The default velocity motors of the arm are disabled (force 0) unless dry
  friction uses them: a velocity motor with target 0 and force :math:`\mu_j`,
  left on while the torque is sent every step, is Coulomb friction with true
  stiction. The solver is iterative: with 50 iterations an arm held by
  stiction creeps by about 1e-5 rad in 0.2 s, with 200 by about 1e-8.
* The fingers are held by position motors and coupled by a gear constraint, so
  they move with the hand as the model assumes (finger accelerations zero).
* The constraint solver runs all its iterations (residual threshold 0): with
  Bullet's default early exit the held fingers couple about 1e-2 rad/s^2 of
  error into the arm; without it one step reproduces the model to 1e-12.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pandalab import robot
from pandalab._checks import (
    as_float_in,
    as_int_in,
    as_joint_vector,
    as_positive,
    as_seed,
    as_vector,
)
from pandalab._lifetime import OwnsClient
from pandalab._pybullet import p
from pandalab.errors import SimulationClosedError
from pandalab.friction import JointFriction, as_friction

ARM_JOINTS = list(range(robot.N_JOINTS))
"""PyBullet joint indices of the arm."""
FINGER_JOINTS = [9, 10]
"""PyBullet joint indices of the two fingers."""
HAND_LINK = 8
"""PyBullet link index of ``panda_hand``."""
GRASP_LINK = 11
"""PyBullet link index of ``panda_grasptarget``."""

TABLE_SIZE = (1.3, 1.6, 0.05)
"""Table extent along x, y, z [m]; its top is the plane z = 0."""
TABLE_CENTRE = (0.35, 0.0, -0.025)
"""Centre of the table in the world frame [m], in front of the robot's base."""

MAX_IMAGE_SIDE = 4096
"""Largest camera width or height [px]. TinyRenderer allocates the whole frame, and a
10^5 x 10^5 image makes PyBullet abort (out of memory) instead of raising."""
MAX_SOLVER_ITERATIONS = 10_000
"""Most constraint-solver iterations per step (the default is 50; 10^4 already makes
one step take about a second)."""
MAX_OBSTACLE_EDGE = 10.0
"""Longest edge of an obstacle [m]. Ten times the robot's reach."""

GRASP_FORCE = 70.0
"""Default squeezing force of the hand [N], the Franka Hand's continuous force."""
FINGER_SPEED = 0.1
"""Closing and opening speed of each finger [m/s] (the Franka Hand's range is 0.05 to 0.1)."""


@dataclass(frozen=True)
class CameraConfig:
    """The eye-in-hand RGB-D camera.

    Mounted at :data:`pandalab.robot.T_HAND_CAMERA`, looking along the hand's z.
    Checked when built (ValueError naming the field): ``width`` and ``height``
    integers in [1, :data:`MAX_IMAGE_SIDE`], ``fov_vertical_deg`` in (0, 180),
    ``0 < near <= 10`` and ``near < far <= 1000`` [m], noise levels >= 0.
    """

    #: Image width [px].
    width: int = 160
    #: Image height [px].
    height: int = 120
    #: Vertical field of view [deg].
    fov_vertical_deg: float = 45.0
    #: Near clipping plane [m].
    near: float = 0.02
    #: Far clipping plane [m].
    far: float = 2.0
    #: Gaussian noise on metric depth [m].
    depth_noise_std: float = 0.0
    #: Gaussian noise on colour [0..255 levels].
    rgb_noise_std: float = 0.0

    def __post_init__(self):
        # Checked here, once: PyBullet turns a bad size into an abort, near = 0 into inf depth.
        for name in ("width", "height"):
            as_int_in(getattr(self, name), name, 1, MAX_IMAGE_SIDE)
        as_float_in(self.fov_vertical_deg, "fov_vertical_deg", 0.0, 180.0, "deg",
                    open_lower=True, open_upper=True)
        as_float_in(self.near, "near", 0.0, 10.0, "m", open_lower=True)
        as_float_in(self.far, "far", self.near, 1e3, "m", open_lower=True)
        as_float_in(self.depth_noise_std, "depth_noise_std", 0.0, 1.0, "m")
        as_float_in(self.rgb_noise_std, "rgb_noise_std", 0.0, 255.0)

    def intrinsics(self) -> np.ndarray:
        r"""Pinhole intrinsics :math:`K`, shape (3, 3) [px].

        .. math:: f_y = \frac{H/2}{\tan(\mathrm{fov}/2)},\; f_x = f_y,\;
                  c_x = W/2,\; c_y = H/2

        Pixel ``(row v, column u)`` has its centre at ``(u + 0.5, v + 0.5)``.
        """
        fy = (self.height / 2) / np.tan(np.radians(self.fov_vertical_deg) / 2)
        return np.array([[fy, 0.0, self.width / 2], [0.0, fy, self.height / 2], [0, 0, 1.0]])


@dataclass(frozen=True)
class CameraImage:
    """One rendered RGB-D frame.

    ``T_world_camera`` is the optical frame (OpenCV convention: x along image
    columns, y along rows, z forward), so a pixel at depth ``z`` back-projects to
    ``T_world_camera @ [z (u - cx)/fx, z (v - cy)/fy, z, 1]``.
    """

    #: The colour image, uint8, shape (H, W, 3).
    rgb: np.ndarray
    #: Metric depth along the optical axis [m], shape (H, W).
    depth: np.ndarray
    #: PyBullet body id of each pixel, -1 for the background, shape (H, W).
    segmentation: np.ndarray
    #: The pinhole intrinsics [px], shape (3, 3).
    K: np.ndarray
    #: The optical frame's pose in the world, shape (4, 4).
    T_world_camera: np.ndarray


@dataclass(frozen=True)
class JointReading:
    """What the joint encoders report: the true state plus Gaussian noise."""

    #: Joint angles [rad], shape (7,).
    q: np.ndarray
    #: Joint velocities [rad/s], shape (7,).
    dq: np.ndarray


@dataclass(frozen=True)
class Faults:
    """Faults to inject into the simulated robot, all off by default.

    Each is drawn from the simulator's seeded generator, so a faulty run is as
    repeatable as a clean one.

    Attributes
    ----------
    reading_dropout : float
        Probability that a joint reading is missing: ``read_joints`` returns None.
    reading_spikes : float
        Probability that a reading carries an outlier of ``spike_size`` on one joint.
    spike_size : float
        Size of an outlier [rad].
    frame_dropout : float
        Probability that a camera frame is lost: ``camera_image`` returns None.
    occlusion : tuple of 2 floats, optional
        Simulated-time window [s] in which the objects are hidden from the camera.
    mass_change : tuple of 2 floats, optional
        ``(delay, mass)``: ``delay`` seconds after an object first rises 5 cm above
        the table (lift-off), its mass becomes ``mass`` [kg].
    slip_after : float, optional
        That many seconds after lift-off the grip fails: the fingers squeeze with
        :data:`WEAK_GRIP` only, and the object slides out. (Lowering the
        object's friction instead does not work: Bullet keeps the friction of a
        contact from when it formed.)
    torque_scale : float
        Fraction of the torque limits the motors deliver, in (0, 1]: commands
        saturate earlier.
    """

    reading_dropout: float = 0.0
    reading_spikes: float = 0.0
    spike_size: float = 0.05
    frame_dropout: float = 0.0
    occlusion: tuple[float, float] | None = None
    mass_change: tuple[float, float] | None = None
    slip_after: float | None = None
    torque_scale: float = 1.0

    def __post_init__(self):
        for name in ("reading_dropout", "reading_spikes", "frame_dropout"):
            as_positive(getattr(self, name), name, 1.0, allow_zero=True)
        as_positive(self.spike_size, "spike_size", 1.0)
        as_positive(self.torque_scale, "torque_scale", 1.0)
        if self.occlusion is not None:
            start, end = as_vector(self.occlusion, "occlusion", 2)
            if not 0 <= start < end:
                raise ValueError(f"occlusion = {self.occlusion} must be a window "
                                 "0 <= start < end [s]")
        if self.mass_change is not None:
            delay, mass = as_vector(self.mass_change, "mass_change", 2)
            as_positive(delay, "mass_change delay", 3600.0, allow_zero=True)
            as_positive(mass, "mass_change mass", 10.0)
        if self.slip_after is not None:
            as_positive(self.slip_after, "slip_after", 3600.0, allow_zero=True)

    @property
    def any(self) -> bool:
        """Whether any fault is on."""
        return self != Faults()


@dataclass
class FaultLog:
    """What :class:`Faults` did during a run (counts, and when the events fired [s])."""

    #: Encoder readings dropped (the last one repeated).
    readings_dropped: int = 0
    #: Encoder readings that carried a spike.
    readings_spiked: int = 0
    #: Camera frames dropped.
    frames_dropped: int = 0
    #: Camera frames with the object hidden.
    frames_occluded: int = 0
    #: When the last object left the table [s], or None.
    lift_off_time: float | None = None
    #: When the object's mass changed [s], or None.
    mass_changed_at: float | None = None
    #: When the grip failed [s], or None.
    slipped_at: float | None = None


LIFT_OFF_HEIGHT = 0.05
"""How far above its start an object must rise to count as lifted [m] (faults)."""
WEAK_GRIP = 1.0
"""Squeezing force of the hand after ``Faults.slip_after`` [N]."""


def _as_edges(size, upper: float) -> np.ndarray:
    """A box's edge lengths as a (3,) array, each in (0, upper] [m], or ValueError."""
    edges = as_vector(size, "size", 3)
    for i, edge in enumerate(edges):
        as_float_in(edge, f"size[{i}]", 0.0, upper, "m", open_lower=True)
    return edges


class PandaSim(OwnsClient):
    r"""The Panda on a table in PyBullet, stepped under torque control.

    Parameters
    ----------
    gui : bool
        Open PyBullet's window instead of the headless DIRECT mode.
    dt : float
        Time step [s]; the Panda's control interface runs at 1 kHz.
    friction : {None, "none", "viscous", "dry"} or JointFriction
        Joint friction; names take the default levels of
        :meth:`pandalab.friction.JointFriction.from_name`.
    seed : int, optional
        Seed of the sensor noise and the faults, a non-negative integer (None:
        fresh entropy, not repeatable).
    joint_noise_std : float
        Standard deviation of the joint position readings [rad].
    velocity_noise_std : float
        Standard deviation of the joint velocity readings [rad/s].
    torque_noise_std : float
        Standard deviation of the joint torque sensors' readings [N m]
        (:meth:`read_torques`), drawn from their own stream of ``seed``.
    camera : CameraConfig
        The eye-in-hand camera.
    table : bool
        Put the table (top at z = 0) under the robot.
    solver_iterations : int
        Constraint-solver iterations per step, in [1, :data:`MAX_SOLVER_ITERATIONS`]
        (dry friction on 7 coupled joints needs at least 5).
    faults : Faults, optional
        Faults to inject (:class:`Faults`); what they did is in ``fault_log``.

    Examples
    --------
    >>> with PandaSim() as sim:
    ...     sim.reset(robot.Q_READY)
    ...     sim.step(np.zeros(7))
    ...     bool(sim.q[3] < 0)
    True
    """

    def __init__(self, gui: bool = False, dt: float = 1e-3,
                 friction: str | JointFriction | None = None, seed: int | None = None,
                 joint_noise_std: float = 0.0, velocity_noise_std: float = 0.0,
                 torque_noise_std: float = 0.0, camera: CameraConfig | None = None,
                 table: bool = True,
                 solver_iterations: int = 50, faults: Faults | None = None):
        self.dt = as_positive(dt, "dt", upper=0.01)
        self.friction = as_friction(friction)
        self.joint_noise_std = as_positive(joint_noise_std, "joint_noise_std", 1.0, True)
        self.velocity_noise_std = as_positive(velocity_noise_std, "velocity_noise_std", 10.0,
                                              True)
        self.camera = camera or CameraConfig()
        self.faults = faults or Faults()
        if not isinstance(self.faults, Faults):
            raise ValueError(f"faults must be a pandalab.sim.Faults, got {type(faults).__name__}")
        self.torque_noise_std = as_positive(torque_noise_std, "torque_noise_std", 10.0, True)
        self.fault_log = FaultLog()
        self.rng = np.random.default_rng(None if seed is None else as_seed(seed))
        # Its own stream, so that reading the torques leaves the other noise as it was.
        self._torque_rng = np.random.default_rng(
            None if seed is None else np.random.SeedSequence(seed).spawn(1)[0])
        solver_iterations = as_int_in(solver_iterations, "solver_iterations", 1,
                                      MAX_SOLVER_ITERATIONS)
        if camera is not None and not isinstance(camera, CameraConfig):
            raise ValueError(f"camera must be a pandalab.sim.CameraConfig, got "
                             f"{type(camera).__name__}")
        self.limits = robot.joint_limits()
        self._client = p.connect(p.GUI if gui else p.DIRECT)
        self._objects: list[int] = []
        self._bodies: set[int] = set()     # every id object_pose accepts
        self.t = 0.0
        self.tau_commanded = np.zeros(robot.N_JOINTS)
        self._tau_applied: np.ndarray | None = None    # none since the last reset
        self.payload_mass = 0.0
        self._state: tuple[np.ndarray, np.ndarray] | None = None
        self._friction_applied = np.zeros(robot.N_JOINTS)   # refreshed with _state
        self._configure_engine(solver_iterations)
        self.body = self._load_panda()
        self._bodies.add(self.body)
        self._n_links = p.getNumJoints(self.body, physicsClientId=self._client)
        self.table = None
        if table:
            self.table = self.add_obstacle(TABLE_CENTRE, TABLE_SIZE, (0.55, 0.45, 0.35, 1.0))
            # The base plate stands on the table; their contact would only cost time.
            p.setCollisionFilterPair(self.body, self.table, -1, -1, 0,
                                     physicsClientId=self._client)
        self.reset(robot.Q_READY)

    # -- set-up -------------------------------------------------------------
    def _configure_engine(self, solver_iterations: int) -> None:
        c = self._client
        p.setGravity(*robot.GRAVITY, physicsClientId=c)
        p.setTimeStep(self.dt, physicsClientId=c)
        p.setPhysicsEngineParameter(numSolverIterations=solver_iterations,
                                    solverResidualThreshold=0.0, physicsClientId=c)

    def _load_panda(self) -> int:
        c = self._client
        body = p.loadURDF(str(robot.urdf_path()), [0, 0, 0], useFixedBase=True,
                          flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c)
        for link in range(-1, p.getNumJoints(body, physicsClientId=c)):
            p.changeDynamics(body, link, linearDamping=0.0, angularDamping=0.0,
                             jointDamping=0.0, physicsClientId=c)
        gear = p.createConstraint(body, FINGER_JOINTS[0], body, FINGER_JOINTS[1],
                                  p.JOINT_GEAR, [1, 0, 0], [0, 0, 0], [0, 0, 0],
                                  physicsClientId=c)
        p.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=50, physicsClientId=c)
        return body

    def _apply_joint_friction_motors(self) -> None:
        """Velocity motors at 0 hold the arm with the dry level (0 disables them)."""
        forces = self.friction.levels if self.friction.kind == "dry" else np.zeros(7)
        p.setJointMotorControlArray(self.body, ARM_JOINTS, p.VELOCITY_CONTROL,
                                    targetVelocities=[0.0] * 7, forces=forces.tolist(),
                                    physicsClientId=self._client)

    # -- state --------------------------------------------------------------
    @property
    def client(self) -> int:
        """The PyBullet physics client id (raises once closed)."""
        if self._client is None:
            raise SimulationClosedError("this PandaSim is closed; create a new one")
        return self._client

    def reset(self, q: np.ndarray = robot.Q_READY, dq: np.ndarray | None = None,
              fingers: float = robot.FINGER_OPENING_MAX) -> None:
        """Put the arm at ``q`` with velocity ``dq`` (default 0), fingers at rest.

        Parameters
        ----------
        q : ndarray, shape (7,)
            Joint angles [rad], within the joint limits.
        dq : ndarray, shape (7,), optional
            Joint velocities [rad/s], within the velocity limits.
        fingers : float
            Opening of each finger [m], in [0, 0.04].
        """
        c = self.client
        q = as_joint_vector(q, "q", self.limits.q_min, self.limits.q_max, "rad")
        dq = np.zeros(7) if dq is None else as_joint_vector(
            dq, "dq", -self.limits.dq_max, self.limits.dq_max, "rad/s")
        fingers = as_positive(fingers, "fingers", robot.FINGER_OPENING_MAX, allow_zero=True)
        for j in ARM_JOINTS:
            p.resetJointState(self.body, j, q[j], dq[j], physicsClientId=c)
        for j in FINGER_JOINTS:
            p.resetJointState(self.body, j, fingers, 0.0, physicsClientId=c)
        self._apply_joint_friction_motors()
        self._finger_target = fingers
        self._finger_force = GRASP_FORCE / 2
        self._drive_fingers()
        self.tau_commanded = np.zeros(7)
        self._tau_applied = None
        self._state = None

    def _read_state(self) -> tuple[np.ndarray, np.ndarray]:
        c = self.client  # raises once closed, even when the state is cached
        if self._state is None:
            states = p.getJointStates(self.body, ARM_JOINTS, physicsClientId=c)
            self._state = (np.array([s[0] for s in states]), np.array([s[1] for s in states]))
            # What each velocity motor (dry friction, 0 without it) applied last step.
            self._friction_applied = np.array([s[3] for s in states])
        return self._state

    def read_torques(self) -> np.ndarray:
        r"""The joint torque sensors [N m], shape (7,): the torque each joint passed
        to its link in the last step, plus seeded Gaussian noise (``torque_noise_std``);
        zero (and noise) after :meth:`reset`, before any step.

        Like the Panda's (``tau_J`` in libfranka's robot state), the sensors sit
        behind the gears, so joint friction is not in their reading: they read
        :math:`M(q)\ddot q + C(q, \dot q)\dot q + G(q)` of the arm with what it
        holds, and an arm at rest reads its gravity load even where stiction
        carries part of it. (Dry friction's share is what its velocity motor
        applied in that step.)
        """
        link = np.zeros(robot.N_JOINTS)
        if self._tau_applied is not None:
            self._read_state()
            link = self._tau_applied + self._friction_applied
        return link + self._torque_rng.normal(0.0, self.torque_noise_std, robot.N_JOINTS)

    @property
    def q(self) -> np.ndarray:
        """True joint angles [rad], shape (7,). For checking, not for control."""
        return self._read_state()[0].copy()

    @property
    def dq(self) -> np.ndarray:
        """True joint velocities [rad/s], shape (7,). For checking, not for control."""
        return self._read_state()[1].copy()

    @property
    def fingers(self) -> float:
        """Opening of each finger [m] (mean of the two)."""
        (left, *_), (right, *_) = p.getJointStates(self.body, FINGER_JOINTS,
                                                  physicsClientId=self.client)
        return 0.5 * (left + right)

    def read_joints(self) -> JointReading | None:
        """Encoder readings: true state plus seeded Gaussian noise.

        None when :class:`Faults` drops the reading; with ``reading_spikes`` one
        joint of a reading may be off by ``spike_size``.
        """
        q, dq = self._read_state()
        reading = JointReading(q + self.rng.normal(0.0, self.joint_noise_std, 7),
                               dq + self.rng.normal(0.0, self.velocity_noise_std, 7))
        return self._faulty_reading(reading) if self.faults.any else reading

    def _faulty_reading(self, reading: JointReading) -> JointReading | None:
        faults, log = self.faults, self.fault_log
        if self.rng.random() < faults.reading_dropout:
            log.readings_dropped += 1
            return None
        if self.rng.random() < faults.reading_spikes:
            log.readings_spiked += 1
            q = reading.q.copy()
            q[self.rng.integers(7)] += faults.spike_size * self.rng.choice((-1.0, 1.0))
            return JointReading(q, reading.dq)
        return reading

    # -- stepping -----------------------------------------------------------
    def step(self, tau: np.ndarray) -> None:
        """Apply joint torques for one time step.

        Parameters
        ----------
        tau : ndarray, shape (7,)
            Commanded torques [N m]; clipped to the torque limits (the clipped
            value is kept in ``tau_commanded``). Viscous friction, when on, is
            added by the world, not counted in the command.
        """
        c = self.client
        tau_max = self.limits.tau_max * self.faults.torque_scale
        tau = np.minimum(np.maximum(as_vector(tau, "tau", 7), -tau_max), tau_max)
        self.tau_commanded = tau
        applied = tau
        if self.friction.kind == "viscous":
            applied = tau - self.friction.levels * self._read_state()[1]
        self._tau_applied = applied
        p.setJointMotorControlArray(self.body, ARM_JOINTS, p.TORQUE_CONTROL,
                                    forces=applied.tolist(), physicsClientId=c)
        p.stepSimulation(physicsClientId=c)
        self.t += self.dt
        self._state = None
        if self._objects and (self.faults.mass_change or self.faults.slip_after is not None):
            self._object_events()

    def _object_events(self) -> None:
        """Mass change and slip, timed from the last object's lift-off."""
        faults, log, body = self.faults, self.fault_log, self._objects[-1]
        if log.lift_off_time is None:
            if self.object_pose(body)[0][2] > self._object_start_z + LIFT_OFF_HEIGHT:
                log.lift_off_time = self.t
            return
        since = self.t - log.lift_off_time
        if faults.mass_change and log.mass_changed_at is None and since >= faults.mass_change[0]:
            p.changeDynamics(body, -1, mass=float(faults.mass_change[1]),
                             physicsClientId=self.client)
            log.mass_changed_at = self.t
        if (faults.slip_after is not None and log.slipped_at is None
                and since >= faults.slip_after):
            self._finger_force = WEAK_GRIP / 2
            self._drive_fingers()
            log.slipped_at = self.t

    # -- gripper ------------------------------------------------------------
    def _drive_fingers(self) -> None:
        for j in FINGER_JOINTS:  # only the one-joint call takes a speed limit
            p.setJointMotorControl2(self.body, j, p.POSITION_CONTROL,
                                    targetPosition=self._finger_target,
                                    force=self._finger_force, maxVelocity=FINGER_SPEED,
                                    physicsClientId=self.client)

    def open_gripper(self, width: float = 2 * robot.FINGER_OPENING_MAX) -> None:
        """Open the hand to ``width`` [m] (0 to 0.08); the fingers move as the sim steps."""
        width = as_positive(width, "width", 2 * robot.FINGER_OPENING_MAX, allow_zero=True)
        self._finger_target = width / 2
        self._finger_force = GRASP_FORCE / 2
        self._drive_fingers()

    def close_gripper(self, force: float = GRASP_FORCE) -> None:
        """Close the hand, squeezing whatever is between the fingers with ``force`` [N]."""
        self._finger_force = as_positive(force, "force", 140.0) / 2
        self._finger_target = 0.0
        self._drive_fingers()

    def set_payload(self, mass: float) -> None:
        """Make the hand carry a point mass of ``mass`` [kg] (0 to 3) at the grasp point.

        The payload the adaptive controller's regressor assumes, exactly: for
        experiments that need the true payload to be a point mass (a held box is
        close to one, not equal) and to change it during a run.
        """
        mass = as_positive(mass, "mass", robot.RATED_PAYLOAD_KG, allow_zero=True)
        # A tiny inertia: Bullet's articulated-body solver needs a non-singular link.
        p.changeDynamics(self.body, GRASP_LINK, mass=mass, localInertiaDiagonal=[1e-9] * 3,
                         physicsClientId=self.client)
        self.payload_mass = mass

    # -- objects ------------------------------------------------------------
    def _add_box(self, position, size, colour, mass: float) -> int:
        c = self.client
        half = (_as_edges(size, MAX_OBSTACLE_EDGE) / 2).tolist()
        colour = as_vector(colour, "colour", 4)
        if np.any((colour < 0) | (colour > 1)):
            raise ValueError(f"colour must be RGBA in [0, 1], got {colour}")
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        visual = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=colour.tolist(),
                                     physicsClientId=c)
        body = p.createMultiBody(mass, shape, visual, as_vector(position, "position", 3).tolist(),
                                 physicsClientId=c)
        self._bodies.add(body)
        return body

    def add_object(self, position: np.ndarray, mass: float,
                   size: tuple[float, float, float] = (0.04, 0.04, 0.04),
                   colour: tuple[float, float, float, float] = (0.85, 0.1, 0.1, 1.0),
                   lateral_friction: float = 1.0) -> int:
        """Add a free box (the object to pick) and return its PyBullet body id.

        Parameters
        ----------
        position : ndarray, shape (3,)
            Centre of the box in the world [m].
        mass : float
            Mass [kg], in (0, 10].
        size : tuple of 3 floats
            Edge lengths [m], each in (0, 0.5].
        colour : tuple of 4 floats
            RGBA in [0, 1].
        lateral_friction : float
            Coulomb friction coefficient of its surfaces.
        """
        mass = as_positive(mass, "mass", 10.0)
        size_arr = _as_edges(size, 0.5)
        body = self._add_box(position, size_arr, colour, mass)
        # Uniform solid box; passed with the mass so Bullet keeps it (it recomputes otherwise).
        inertia = mass / 12 * np.array([size_arr[1] ** 2 + size_arr[2] ** 2,
                                        size_arr[0] ** 2 + size_arr[2] ** 2,
                                        size_arr[0] ** 2 + size_arr[1] ** 2])
        p.changeDynamics(body, -1, mass=mass, localInertiaDiagonal=inertia.tolist(),
                         lateralFriction=as_positive(lateral_friction, "lateral_friction", 5.0),
                         linearDamping=0.0, angularDamping=0.0, physicsClientId=self.client)
        self._objects.append(body)
        self._object_start_z = float(as_vector(position, "position", 3)[2])
        return body

    def add_obstacle(self, position: np.ndarray, size: tuple[float, float, float],
                     colour: tuple[float, float, float, float] = (0.5, 0.5, 0.55, 1.0)) -> int:
        """Add a fixed box (an obstacle) and return its PyBullet body id.

        ``size`` holds its edge lengths [m], each in (0, :data:`MAX_OBSTACLE_EDGE`].
        """
        return self._add_box(position, size, colour, mass=0.0)

    def object_pose(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """True pose of a body: position (3,) [m] and quaternion (4,) xyzw.

        ``body`` is an id this simulator gave out (the robot's ``body``, the table,
        an obstacle or an object); any other raises ValueError.
        """
        if isinstance(body, bool) or body not in self._bodies:
            raise ValueError(f"body = {body!r} is not a body of this simulation; valid ids "
                             f"are {sorted(self._bodies)}")
        pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
        return np.array(pos), np.array(quat)

    def link_pose(self, link: int) -> np.ndarray:
        """True world pose of a robot link's URDF frame, (4, 4).

        ``link`` is a PyBullet link index of the Panda, in [0, 11] (e.g.
        :data:`HAND_LINK`, :data:`GRASP_LINK`).
        """
        link = as_int_in(link, "link", 0, self._n_links - 1)
        state = p.getLinkState(self.body, link, computeForwardKinematics=True,
                               physicsClientId=self.client)
        T = np.eye(4)
        T[:3, :3] = np.reshape(p.getMatrixFromQuaternion(state[5]), (3, 3))
        T[:3, 3] = state[4]
        return T

    # -- camera -------------------------------------------------------------
    def camera_pose(self) -> np.ndarray:
        """True pose of the camera's optical frame in the world, (4, 4)."""
        return self.link_pose(HAND_LINK) @ robot.T_HAND_CAMERA

    def camera_image(self) -> CameraImage | None:
        """Render the eye-in-hand camera (TinyRenderer) and add the configured noise.

        None when :class:`Faults` loses the frame; inside ``Faults.occlusion`` the
        objects are not in the picture.
        """
        if self.faults.any and self.rng.random() < self.faults.frame_dropout:
            self.fault_log.frames_dropped += 1
            return None
        occluded = (self.faults.occlusion is not None
                    and self.faults.occlusion[0] <= self.t < self.faults.occlusion[1])
        if not occluded:
            return self._render()
        self.fault_log.frames_occluded += 1
        # Out of the picture for this one render, then back exactly as they were.
        c = self.client
        saved = [(body, p.getBasePositionAndOrientation(body, physicsClientId=c),
                  p.getBaseVelocity(body, physicsClientId=c)) for body in self._objects]
        for body, (_, quat), _ in saved:
            p.resetBasePositionAndOrientation(body, [0.0, 0.0, -10.0], quat, physicsClientId=c)
        try:
            return self._render()
        finally:
            for body, (pos, quat), (lin, ang) in saved:
                p.resetBasePositionAndOrientation(body, pos, quat, physicsClientId=c)
                p.resetBaseVelocity(body, lin, ang, physicsClientId=c)

    def _render(self) -> CameraImage:
        cam = self.camera
        T = self.camera_pose()
        eye, forward, down = T[:3, 3], T[:3, 2], T[:3, 1]
        view = p.computeViewMatrix(eye.tolist(), (eye + forward).tolist(), (-down).tolist(),
                                   physicsClientId=self.client)
        proj = p.computeProjectionMatrixFOV(cam.fov_vertical_deg, cam.width / cam.height,
                                            cam.near, cam.far, physicsClientId=self.client)
        _, _, rgba, depth_buffer, seg = p.getCameraImage(
            cam.width, cam.height, view, proj, renderer=p.ER_TINY_RENDERER,
            flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX, physicsClientId=self.client)
        rgb = np.reshape(rgba, (cam.height, cam.width, 4))[:, :, :3].astype(float)
        d = np.reshape(depth_buffer, (cam.height, cam.width))
        # OpenGL depth buffer to metric depth along the optical axis.
        depth = cam.far * cam.near / (cam.far - (cam.far - cam.near) * d)
        seg = np.reshape(seg, (cam.height, cam.width)).astype(np.int64)
        body_id = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
        if cam.rgb_noise_std > 0:
            rgb = rgb + self.rng.normal(0.0, cam.rgb_noise_std, rgb.shape)
        if cam.depth_noise_std > 0:
            depth = depth + self.rng.normal(0.0, cam.depth_noise_std, depth.shape)
        return CameraImage(np.clip(np.rint(rgb), 0, 255).astype(np.uint8), depth, body_id,
                           cam.intrinsics(), T)

    # -- lifetime -----------------------------------------------------------
    @property
    def closed(self) -> bool:
        return self._client is None

