r"""Collision checking of the Panda in its world: is this configuration free?

A motion planner asks one question thousands of times: *is this configuration
free?*  :class:`CollisionChecker` answers it for a copy of the world (table,
obstacle boxes, a held object) in a PyBullet client of its own, so planning never
disturbs the simulator. The planners of :mod:`pandalab.planning` see it only as a
function ``is_free(q) -> bool``.

A free configuration keeps a clearance ``margin`` between every checked pair of
bodies; :meth:`CollisionChecker.max_point_speed` bounds how fast any point of the
robot moves per radian of joint motion, which is what lets a planner check an
edge at finitely many configurations (:mod:`pandalab.planning`, "How fine the
edge resolution must be").
"""

from __future__ import annotations

import functools
import itertools
import xml.etree.ElementTree as ET
from collections.abc import Iterable

import numpy as np
import pybullet as p

from pandalab import kinematics, robot, sim
from pandalab._checks import (
    as_joint_vector,
    as_positive,
    as_vector,
)
from pandalab._lifetime import OwnsClient
from pandalab.errors import SimulationClosedError

DEFAULT_MARGIN = 0.01
"""Clearance a free configuration keeps between any two checked bodies [m]."""
WORLD_EXTENT = 100.0
"""Largest coordinate of a box centre and largest box edge accepted [m]: Bullet's
collision queries work in single precision and answer wrongly far beyond it."""

ARM_LINKS = tuple(range(robot.N_JOINTS))
"""PyBullet link indices of ``panda_link1`` .. ``panda_link7``."""
ROBOT_LINKS = (-1, *ARM_LINKS, sim.HAND_LINK, *sim.FINGER_JOINTS)
"""PyBullet link indices of every link with a collision shape (-1 is ``panda_link0``;
the flange ``panda_link8`` and ``panda_grasptarget`` have none)."""
_HAND_AND_FINGERS = (sim.HAND_LINK, *sim.FINGER_JOINTS)


def _moving_joints(link: int) -> int:
    """How many arm joints move ``link``: 0 for the base, 7 for link7, hand, fingers."""
    return min(link + 1, robot.N_JOINTS)


SELF_PAIRS = tuple((a, b) for a, b in itertools.combinations(ROBOT_LINKS, 2)
                   if abs(_moving_joints(a) - _moving_joints(b)) >= 2)
r"""Link pairs checked for self-collision: those with at least two arm joints between them.

The excluded pairs are the ones no motion of the arm can bring into or out of
contact, measured over 300 random configurations with a 0.01 m margin:

* neighbours across one joint (link0-link1, ..., link6-link7, link7-hand through
  the flange): their convex hulls overlap by 1 to 52 mm in *every* configuration;
* hand-fingers (overlap 9 mm), link7-fingers (over 5 cm apart) and
  finger-finger (touch when the hand is closed): only the prismatic finger
  joints move them relative to each other, along the hand's y axis;
* link6-hand and link6-fingers: only joint 7 turns them relative to each other,
  about an axis of near symmetry; link6-hand clearance is 0.028 m at every
  configuration, the fingers are further away.

So :math:`\binom{11}{2} - 16 = 39` pairs are checked, among them the ones that
do collide, such as link5-link7 and link5-hand when joint 6 folds the wrist.
"""


# --------------------------------------------------------------------------- #
# Geometry of the collision meshes, for the point-speed bound
# --------------------------------------------------------------------------- #

def _obj_vertices(path: str) -> np.ndarray:
    """Vertices ``v x y z`` of a Wavefront OBJ file, shape (n, 3) [m]."""
    with open(path) as f:
        return np.array([[float(x) for x in line.split()[1:4]]
                         for line in f if line.startswith("v ")])


@functools.cache
def _collision_vertices() -> dict[str, np.ndarray]:
    """Collision-mesh vertices of every link, in the URDF link frame [m]."""
    out = {}
    for link in ET.parse(robot.urdf_path()).getroot().iter("link"):
        points = []
        for col in link.findall("collision"):
            V = _obj_vertices(col.find("geometry/mesh").get("filename"))
            origin = col.find("origin")
            if origin is not None:   # the right finger's mesh is turned by pi about z
                xyz = [float(x) for x in origin.get("xyz", "0 0 0").split()]
                rpy = [float(x) for x in origin.get("rpy", "0 0 0").split()]
                R = np.reshape(p.getMatrixFromQuaternion(p.getQuaternionFromEuler(rpy)), (3, 3))
                V = V @ R.T + xyz
            points.append(V)
        if points:
            out[link.get("name")] = np.vstack(points)
    return out


def _chain_lengths() -> np.ndarray:
    r"""``L[i, k]``: upper bound on :math:`\|o_k - o_i\|` between joint origins [m].

    Consecutive MDH origins are :math:`\sqrt{a_{j-1}^2 + d_j^2}` apart whatever
    the joint angles; the triangle inequality sums these steps.
    """
    step = np.hypot(kinematics.MDH_TABLE[: robot.N_JOINTS, 0],
                    kinematics.MDH_TABLE[: robot.N_JOINTS, 1])
    reach = np.cumsum(step)
    return np.maximum(reach[None, :] - reach[:, None], 0.0)


def _point_speed_bound(radius: np.ndarray) -> float:
    r""":math:`v_\max = \max_k \sqrt{\sum_{i \le k} (L_{ik} + r_k)^2}` [m/rad].

    ``radius[k]`` bounds the distance of the points moved by joints 1..k+1 from
    the origin of joint k+1.
    """
    L = _chain_lengths()
    bounds = [np.sqrt(np.sum((L[: k + 1, k] + radius[k]) ** 2)) for k in range(robot.N_JOINTS)]
    return float(max(bounds))


def _pose_matrix(position, quaternion) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.reshape(p.getMatrixFromQuaternion(quaternion), (3, 3))
    T[:3, 3] = position
    return T


def _box_corners(size: np.ndarray) -> np.ndarray:
    """The 8 corners of a box of edge lengths ``size`` centred at the origin, (8, 3)."""
    signs = np.array(list(itertools.product((-0.5, 0.5), repeat=3)))
    return signs * size


# --------------------------------------------------------------------------- #
# Collision checker
# --------------------------------------------------------------------------- #

class CollisionChecker(OwnsClient):
    r"""Collision checking of the Panda against itself, a table and boxes.

    The checker owns a PyBullet DIRECT client with a kinematic copy of the
    Panda (never the simulator's: resetting its joints would move the world's
    robot) and boxes for the table, obstacles and objects. A configuration is
    free when every checked pair of bodies is at least ``margin`` apart:

    .. math:: \mathrm{free}(q) \iff q_{\min} \le q \le q_{\max} \;\wedge\;
              \min_{(A, B)} d(A(q), B(q)) \ge \text{margin}

    over the pairs of :data:`SELF_PAIRS`, every moving link against every box
    (the base, which stands on the table and never moves, is not checked against
    boxes), and a held object against the boxes and the arm except the hand and
    fingers that hold it.

    Each check resets the joints, culls pairs whose axis-aligned bounding boxes
    (grown by the margin) are apart, and asks ``getClosestPoints`` with the
    margin as distance threshold for the remaining pairs, world pairs first,
    stopping at the first contact: a few tens of microseconds per check.
    Unlike PyBullet's contact manifolds, closest-point queries keep no state,
    so ``is_free(q)`` depends on ``q`` alone.

    Parameters
    ----------
    margin : float
        Safety margin [m], in [0, 0.1].
    table : bool
        Add the table of :class:`pandalab.sim.PandaSim` (top at z = 0).
    fingers : float
        Opening of each finger [m], in [0, 0.04]; open (the default) is the
        conservative choice.

    Attributes
    ----------
    robot : int
        Body id of the Panda in the checker's client.
    table : int or None
        Box id of the table.
    sim_ids : dict of int to int
        Box id of each body copied by :meth:`from_sim`, keyed by its sim body id.

    Examples
    --------
    >>> with CollisionChecker() as checker:
    ...     wall = checker.add_box([0.4, 0.0, 0.3], [0.1, 0.6, 0.6])
    ...     print(checker.is_free(robot.Q_READY))
    ...     checker.remove(wall)
    ...     print(checker.is_free(robot.Q_READY))
    False
    True
    """

    def __init__(self, margin: float = DEFAULT_MARGIN, *, table: bool = True,
                 fingers: float = robot.FINGER_OPENING_MAX):
        self.margin = as_positive(margin, "margin", 0.1, allow_zero=True)
        self.limits = robot.joint_limits()
        self._client = p.connect(p.DIRECT)
        self.robot = p.loadURDF(str(robot.urdf_path()), [0, 0, 0], useFixedBase=True,
                                physicsClientId=self._client)
        self._boxes: dict[int, np.ndarray] = {}         # box id -> edge lengths [m]
        self._held: dict[int, tuple[list, list]] = {}    # box id -> pose in the hand frame
        self._scene_cache = None
        self.sim_ids: dict[int, int] = {}
        self.fingers = fingers
        self.table = self.add_box(sim.TABLE_CENTRE, sim.TABLE_SIZE) if table else None

    @classmethod
    def from_sim(cls, world: sim.PandaSim, exclude: Iterable[int] = (),
                 margin: float = DEFAULT_MARGIN,
                 fingers: float = robot.FINGER_OPENING_MAX) -> CollisionChecker:
        """A checker holding a copy of every box of a :class:`~pandalab.sim.PandaSim`.

        Sizes and poses are read from the simulator's collision shapes
        (``getCollisionShapeData``, ``getBasePositionAndOrientation``), so the
        copy is where the bodies are now; the table is copied like any box.
        ``checker.sim_ids[body]`` is the copy's id, e.g. to :meth:`attach` the
        object once grasped.

        Parameters
        ----------
        world : PandaSim
            The simulator; it is only read.
        exclude : iterable of int
            Sim body ids not to copy (e.g. the object about to be grasped).
        margin, fingers : float
            As for :class:`CollisionChecker`.
        """
        checker = cls(margin, table=False, fingers=fingers)
        c = world.client
        skip = {world.body, *exclude}
        try:
            for body in (p.getBodyUniqueId(i, physicsClientId=c)
                         for i in range(p.getNumBodies(physicsClientId=c))):
                if body not in skip:
                    checker.sim_ids[body] = checker._copy_box(c, body)
        except ValueError:
            checker.close()
            raise
        if world.table is not None and world.table not in skip:
            checker.table = checker.sim_ids[world.table]
        return checker

    def _copy_box(self, client: int, body: int) -> int:
        shapes = p.getCollisionShapeData(body, -1, physicsClientId=client)
        if len(shapes) != 1 or shapes[0][2] != p.GEOM_BOX:
            kinds = [s[2] for s in shapes]
            raise ValueError(f"sim body {body} must be a single box (GEOM_BOX = {p.GEOM_BOX}), "
                             f"got shape types {kinds}")
        _, _, _, size, _, local_pos, local_orn = shapes[0]
        base_pos, base_orn = p.getBasePositionAndOrientation(body, physicsClientId=client)
        # The shape's frame is given relative to the body's centre-of-mass frame.
        pos, orn = p.multiplyTransforms(base_pos, base_orn, local_pos, local_orn)
        return self.add_box(pos, size, orn)

    # -- scene ----------------------------------------------------------------
    @property
    def client(self) -> int:
        """The checker's own PyBullet client id."""
        if self._client is None:
            raise SimulationClosedError("this CollisionChecker is closed; create a new one")
        return self._client

    @property
    def fingers(self) -> float:
        """Opening of each finger [m], in [0, 0.04]."""
        return self._fingers

    @fingers.setter
    def fingers(self, opening: float) -> None:
        self._fingers = as_positive(opening, "fingers", robot.FINGER_OPENING_MAX, allow_zero=True)
        for j in sim.FINGER_JOINTS:
            p.resetJointState(self.robot, j, self._fingers, physicsClientId=self.client)

    def add_box(self, position, size, quaternion=None) -> int:
        """Add a fixed box and return its id.

        Parameters
        ----------
        position : array_like, shape (3,)
            Centre in the world [m].
        size : array_like, shape (3,)
            Edge lengths [m], each > 0.
        quaternion : array_like, shape (4,), optional
            Orientation ``(x, y, z, w)``; default: aligned with the world axes.
        """
        size = as_vector(size, "size", 3)
        if np.any(size <= 0) or np.any(size > WORLD_EXTENT):
            raise ValueError(f"size must have edges in (0, {WORLD_EXTENT}] m, got {size}")
        position = _world_point(position, "position")
        orn = [0.0, 0.0, 0.0, 1.0] if quaternion is None else _unit_quaternion(quaternion)
        c = self.client
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=(size / 2).tolist(),
                                       physicsClientId=c)
        box = p.createMultiBody(0.0, shape, -1, position.tolist(), orn, physicsClientId=c)
        self._boxes[box] = size.copy()
        self._scene_cache = None
        return box

    def remove(self, box_id: int) -> None:
        """Remove a box (held or not)."""
        self._check_box(box_id)
        p.removeBody(box_id, physicsClientId=self.client)
        del self._boxes[box_id]
        self._held.pop(box_id, None)
        if box_id == self.table:
            self.table = None
        self._scene_cache = None

    def attach(self, box_id: int, T_hand_box) -> None:
        """Hold a box in the hand: it moves with the hand from now on.

        A held box is checked against the other boxes and the arm, but not
        against the hand and fingers that grip it.

        Parameters
        ----------
        box_id : int
            A box of this checker (e.g. ``checker.sim_ids[obj]``).
        T_hand_box : array_like, shape (4, 4)
            Pose of the box in the ``panda_hand`` frame [m].
        """
        self._check_box(box_id)
        T = kinematics.check_pose(T_hand_box, "T_hand_box")
        _world_point(T[:3, 3], "T_hand_box[:3, 3]")
        quat = _matrix_to_quaternion(T[:3, :3])
        self._held[box_id] = (T[:3, 3].tolist(), quat)
        self._scene_cache = None

    def detach(self, box_id: int, position, quaternion=None) -> None:
        """Let go of a held box, leaving it fixed at ``position`` [m], ``quaternion`` (xyzw)."""
        if box_id not in self._held:
            raise ValueError(f"box {box_id} is not held; held boxes: {sorted(self._held)}")
        orn = [0.0, 0.0, 0.0, 1.0] if quaternion is None else _unit_quaternion(quaternion)
        p.resetBasePositionAndOrientation(box_id, _world_point(position, "position").tolist(),
                                          orn, physicsClientId=self.client)
        del self._held[box_id]
        self._scene_cache = None

    def _check_box(self, box_id: int) -> None:
        _ = self.client    # raises once closed
        if box_id not in self._boxes:
            raise ValueError(f"box_id = {box_id} is not a box of this checker; "
                             f"boxes: {sorted(self._boxes)}")

    def _scene(self) -> tuple[list[tuple[int, int]], list[tuple[int, int, int, int]],
                              np.ndarray, np.ndarray]:
        """Bodies whose AABBs a check reads, pairs to check, and the pairs' AABB indices.

        Bodies are (body id, link): the robot links, the held boxes, the fixed
        boxes. Pairs are (body A, link A, body B, link B), world pairs first:
        contacts with the table are the most frequent, and a check stops at the
        first one. Built once per scene change.
        """
        if self._scene_cache is None:
            held = [(box, -1) for box in self._held]
            fixed = [(box, -1) for box in self._boxes if box not in self._held]
            links = [(self.robot, link) for link in ROBOT_LINKS]
            bodies = links + held + fixed
            pairs = [(m, f) for m in links[1:] + held for f in fixed]   # not the base
            pairs += [(h, link) for h in held for link in links
                      if link[1] not in _HAND_AND_FINGERS]
            pairs += [((self.robot, a), (self.robot, b)) for a, b in SELF_PAIRS]
            index = {b: i for i, b in enumerate(bodies)}
            ij = np.array([(index[a], index[b]) for a, b in pairs], dtype=int).reshape(-1, 2)
            # Flat indices into the (n, 6) array [lo, -hi] of the bodies' AABBs such
            # that their sum is (lo_A - hi_B, lo_B - hi_A) for each pair: a pair is
            # apart when one entry exceeds the threshold.
            take_a = 6 * ij[:, :1] + np.arange(6)
            take_b = 6 * ij[:, 1:] + np.array([3, 4, 5, 0, 1, 2])
            self._scene_cache = (bodies, [(*a, *b) for a, b in pairs], take_a, take_b)
        return self._scene_cache

    # -- queries ----------------------------------------------------------------
    def _set_configuration(self, q: np.ndarray) -> None:
        c = self._client
        p.resetJointStatesMultiDof(self.robot, ARM_LINKS, [[x] for x in q.tolist()],
                                   physicsClientId=c)
        if self._held:
            hand = p.getLinkState(self.robot, sim.HAND_LINK, computeForwardKinematics=True,
                                  physicsClientId=c)
            for box, (pos, orn) in self._held.items():
                world_pos, world_orn = p.multiplyTransforms(hand[4], hand[5], pos, orn)
                p.resetBasePositionAndOrientation(box, world_pos, world_orn, physicsClientId=c)

    def _candidates(self, threshold: float) -> list[tuple[int, int, int, int]]:
        """Pairs whose AABBs, grown by ``threshold`` [m], overlap (world pairs first)."""
        bodies, pairs, take_a, take_b = self._scene()
        c = self._client
        lo_hi = np.array([p.getAABB(body, link, physicsClientId=c) for body, link in bodies])
        lo_hi[:, 1] *= -1.0
        flat = lo_hi.ravel()
        apart = (flat[take_a] + flat[take_b] > threshold).any(axis=1)
        return [pairs[k] for k in np.flatnonzero(~apart)]

    def is_free(self, q) -> bool:
        """Whether ``q`` is inside the joint limits and keeps the margin everywhere.

        Parameters
        ----------
        q : array_like, shape (7,)
            Joint angles [rad]. Outside the limits gives False (planners probe).

        Raises
        ------
        ValueError
            If ``q`` has the wrong shape or a non-finite entry.
        """
        q = as_vector(q, "q", robot.N_JOINTS)
        if (q < self.limits.q_min).any() or (q > self.limits.q_max).any():
            return False
        c, m = self.client, self.margin   # raises once closed
        self._set_configuration(q)
        for body_a, link_a, body_b, link_b in self._candidates(m):
            if p.getClosestPoints(body_a, body_b, m, link_a, link_b, physicsClientId=c):
                return False
        return True

    def distance(self, q, max_distance: float = 0.2) -> float:
        """Smallest signed distance between checked bodies at ``q`` [m].

        Negative is penetration; ``max_distance`` is returned when nothing is
        closer than it.

        Parameters
        ----------
        q : array_like, shape (7,)
            Joint angles [rad], within the joint limits.
        max_distance : float
            Largest distance looked for [m], in (0, 1].
        """
        q = as_joint_vector(q, "q", self.limits.q_min, self.limits.q_max, "rad")
        max_distance = as_positive(max_distance, "max_distance", 1.0)
        c, d_min = self.client, max_distance   # raises once closed
        self._set_configuration(q)
        for body_a, link_a, body_b, link_b in self._candidates(max_distance):
            for point in p.getClosestPoints(body_a, body_b, max_distance, link_a, link_b,
                                            physicsClientId=c):
                d_min = min(d_min, point[8])
        return d_min

    def max_point_speed(self) -> float:
        r"""Upper bound :math:`v_\max` on how far any checked point moves per radian [m/rad].

        .. math:: \|\Delta p\| \le v_\max \|\Delta q\|_2, \qquad
                  v_\max = \max_k \sqrt{\textstyle\sum_{i \le k} (L_{ik} + r_k)^2}

        with :math:`L_{ik}` the chain length from joint :math:`i` to joint
        :math:`k` (sum of the MDH steps :math:`\sqrt{a^2 + d^2}`) and
        :math:`r_k` the largest distance from joint :math:`k` to a vertex of
        a collision mesh it moves last (for joint 7: link7, hand, fingers at the
        current opening, held boxes). An edge checked at resolution
        ``delta`` [rad] moves no point more than ``max_point_speed() * delta``
        between two checks.
        """
        c = self.client
        self._set_configuration(robot.Q_READY)
        frames = p.getLinkStates(self.robot, list(ARM_LINKS) + list(_HAND_AND_FINGERS),
                                 computeForwardKinematics=True, physicsClientId=c)
        T = {link: _pose_matrix(s[4], s[5])
             for link, s in zip(list(ARM_LINKS) + list(_HAND_AND_FINGERS), frames, strict=True)}
        names = {p.getJointInfo(self.robot, link, physicsClientId=c)[12].decode(): link
                 for link in T}
        radius = np.zeros(robot.N_JOINTS)
        for name, V in _collision_vertices().items():
            if name in names:
                link = names[name]
                k = _moving_joints(link) - 1
                world = V @ T[link][:3, :3].T + T[link][:3, 3]
                radius[k] = max(radius[k], np.max(np.linalg.norm(world - T[k][:3, 3], axis=1)))
        for box, (pos, orn) in self._held.items():
            T_box = T[sim.HAND_LINK] @ _pose_matrix(pos, orn)
            corners = _box_corners(self._boxes[box]) @ T_box[:3, :3].T + T_box[:3, 3]
            radius[-1] = max(radius[-1], np.max(np.linalg.norm(corners - T[6][:3, 3], axis=1)))
        return _point_speed_bound(radius)


def _world_point(x, name: str) -> np.ndarray:
    """A finite (3,) point with coordinates within +-WORLD_EXTENT [m], or ValueError."""
    point = as_vector(x, name, 3)
    if np.any(np.abs(point) > WORLD_EXTENT):
        i = int(np.argmax(np.abs(point)))
        raise ValueError(f"{name}[{i}] = {point[i]:.4g} m is outside "
                         f"[{-WORLD_EXTENT}, {WORLD_EXTENT}]")
    return point


def _unit_quaternion(quaternion) -> list[float]:
    quat = as_vector(quaternion, "quaternion", 4)
    norm = np.linalg.norm(quat)
    if not 0.99 < norm < 1.01:
        raise ValueError(f"quaternion must have unit norm, got {quat} (norm {norm:.4f})")
    return (quat / norm).tolist()


def _matrix_to_quaternion(R: np.ndarray) -> list[float]:
    """Quaternion ``(x, y, z, w)`` of a rotation matrix (via its rotation vector)."""
    rotvec = kinematics.rotation_vector(R)
    angle = np.linalg.norm(rotvec)
    axis = rotvec / angle if angle > 0 else np.zeros(3)
    return [*(np.sin(angle / 2) * axis).tolist(), float(np.cos(angle / 2))]
