r"""Collision checking and sampling-based motion planning in the Panda's joint space.

A motion planner asks one question thousands of times: *is this configuration
free?*  :class:`CollisionChecker` answers it for a copy of the world (table,
obstacle boxes, a held object) in a PyBullet client of its own, so planning never
disturbs the simulator.  The planners see it only as a function
``is_free(q) -> bool``, which makes them usable with any checker.

* :func:`edge_is_free` checks a straight joint-space segment at a stated
  resolution, midpoints first.
* :func:`rrt` grows one tree from the start with a goal bias;
  :func:`rrt_connect` (Kuffner and LaValle, ICRA 2000) grows one tree from each
  end and greedily connects them.
* :func:`shortcut` shortens a path by random straight shortcuts;
  :func:`path_length` measures it.

How fine the edge resolution must be
------------------------------------
Moving along a joint-space segment by :math:`\Delta q`, a point :math:`p` of the
robot travels at most :math:`\|J_v(q)\|_2 \|\Delta q\|_2`. Every column of
:math:`J_v` is :math:`z_i \times (p - o_i)`, so with :math:`R_i` a bound on
the distance from joint :math:`i` to any point it carries,

.. math::

    \|J_v\|_2 \le \|J_v\|_F \le \sqrt{\textstyle\sum_i R_i^2} = v_\max ,

where :math:`R_i` is the length of the kinematic chain from joint :math:`i` to
the link plus that link's radius (:meth:`CollisionChecker.max_point_speed`;
about 2 m/rad for the Panda with an open hand).  Consecutive checks
:math:`\delta` apart in joint space therefore move every point at most
:math:`v_\max \delta`, and if each check keeps a clearance ``margin`` between
every pair of bodies, the whole segment is collision-free as long as
:math:`v_\max \delta <` ``margin`` (two points of the robot can approach each
other by at most the sum of their motions from the nearer check,
:math:`2 \cdot v_\max \delta / 2`). The defaults, ``margin = 0.01`` m and
``resolution = 0.005`` rad, give :math:`v_\max \delta \approx 9.8` mm.
"""

from __future__ import annotations

import functools
import itertools
import math
import time
import xml.etree.ElementTree as ET
from collections import deque
from collections.abc import Callable, Iterable, Sequence

import numpy as np
import pybullet as p

from pandalab import kinematics, robot, sim
from pandalab._checks import (
    as_count,
    as_joint_vector,
    as_positive,
    as_rng,
    as_vector,
    check_finite_result,
)
from pandalab._lifetime import OwnsClient
from pandalab.errors import PlanningError, SimulationClosedError

DEFAULT_MARGIN = 0.01
"""Clearance a free configuration keeps between any two checked bodies [m]."""
DEFAULT_RESOLUTION = 0.005
"""Largest joint-space distance between two checks along an edge [rad] (L2 norm)."""
MAX_EDGE_CHECKS = 100_000
"""Most checks one edge may take: the diagonal of the joint ranges (about 10 rad) at
0.0001 rad. An edge that needs more is refused (ValueError) before any check: its
ends or its resolution are not what the caller meant."""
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


# --------------------------------------------------------------------------- #
# Edges
# --------------------------------------------------------------------------- #

IsFree = Callable[[np.ndarray], bool]
"""A configuration validity test: ``is_free(q) -> bool`` for ``q`` of shape (7,)."""


@functools.lru_cache(maxsize=256)
def _bisection_fractions(n: int, include_start: bool) -> np.ndarray:
    """Fractions ``i / n`` of a segment in the order checked: end, then midpoints.

    Halving the intervals breadth first visits 1/2, 1/4, 3/4, 1/8, ...: a
    collision in the middle of an edge, the likeliest place, is found after a
    few checks instead of half of them.
    """
    order = [0, n] if include_start else [n]
    queue = deque([(0, n)])
    while queue:
        lo, hi = queue.popleft()
        if hi - lo >= 2:
            mid = (lo + hi) // 2
            order.append(mid)
            queue.extend(((lo, mid), (mid, hi)))
    fractions = np.array(order, dtype=float) / n
    fractions.setflags(write=False)
    return fractions


def _check_count(length: float, resolution: float) -> int:
    """Checks on an edge of ``length`` [rad] at ``resolution``: at most MAX_EDGE_CHECKS."""
    if not length / resolution <= MAX_EDGE_CHECKS:      # also catches inf and NaN
        raise ValueError(f"an edge of length {length:.4g} rad needs more than "
                         f"{MAX_EDGE_CHECKS} checks at resolution = {resolution:.4g} rad: "
                         f"check the ends (q_a, q_b) or coarsen the resolution")
    return max(1, math.ceil(length / resolution))


def _segment_free(q_a: np.ndarray, q_b: np.ndarray, is_free: IsFree, resolution: float,
                  include_start: bool) -> bool:
    delta = q_b - q_a
    n = _check_count(float(np.linalg.norm(delta)), resolution)
    Q = q_a + np.outer(_bisection_fractions(n, include_start), delta)
    Q[int(include_start)] = q_b   # the end exactly, not q_a + (q_b - q_a)
    for q in Q:
        if not is_free(q):
            return False
    return True


def edge_is_free(q_a, q_b, is_free: IsFree, resolution: float = DEFAULT_RESOLUTION) -> bool:
    r"""Whether the straight joint-space segment from ``q_a`` to ``q_b`` is free.

    The segment is checked at :math:`n + 1` evenly spaced configurations,

    .. math:: q_a + \tfrac{i}{n} (q_b - q_a), \quad i = 0..n, \qquad
              n = \max\!\left(1, \left\lceil \|q_b - q_a\|_2 / \delta \right\rceil\right),

    the two ends first, then midpoints breadth first (1/2, 1/4, 3/4, ...), and
    stops at the first collision. With :math:`v_\max` from
    :meth:`CollisionChecker.max_point_speed`, no point of the robot moves more
    than :math:`v_\max \delta` between two checks (about 1 cm for the default
    :math:`\delta` = 0.005 rad; :math:`\delta = 0.001 / v_\max \approx 0.0005`
    rad keeps it under 1 mm).

    Parameters
    ----------
    q_a, q_b : array_like, shape (7,)
        End configurations [rad].
    is_free : callable
        ``is_free(q) -> bool``.
    resolution : float
        Largest joint-space distance :math:`\delta` between checks [rad], > 0.

    Raises
    ------
    ValueError
        Bad ends or resolution, or an edge that needs more than
        :data:`MAX_EDGE_CHECKS` checks.

    Examples
    --------
    >>> outside = lambda q: bool(np.linalg.norm(q - 0.5) > 0.1)   # a ball of radius 0.1
    >>> edge_is_free(np.zeros(7), np.ones(7), outside)
    False
    >>> edge_is_free(np.zeros(7), np.full(7, 0.3), outside)
    True
    """
    if not callable(is_free):
        raise TypeError(f"is_free must be callable, got {type(is_free).__name__}")
    q_a = as_vector(q_a, "q_a", robot.N_JOINTS)
    q_b = as_vector(q_b, "q_b", robot.N_JOINTS)
    resolution = as_positive(resolution, "resolution", 1.0)
    return _segment_free(q_a, q_b, is_free, resolution, include_start=True)


# --------------------------------------------------------------------------- #
# Trees
# --------------------------------------------------------------------------- #

class _Tree:
    """Nodes (N, 7) and parent indices in growable arrays; nearest by brute force."""

    def __init__(self, root: np.ndarray, capacity: int = 1024):
        self.nodes = np.empty((capacity, robot.N_JOINTS))
        self.parents = np.empty(capacity, dtype=int)
        self.nodes[0], self.parents[0], self.size = root, -1, 1

    def add(self, q: np.ndarray, parent: int) -> int:
        if self.size == len(self.nodes):   # double: amortised O(1) appends
            self.nodes = np.concatenate([self.nodes, np.empty_like(self.nodes)])
            self.parents = np.concatenate([self.parents, np.empty_like(self.parents)])
        self.nodes[self.size], self.parents[self.size] = q, parent
        self.size += 1
        return self.size - 1

    def nearest(self, q: np.ndarray) -> tuple[int, float]:
        """Index of the node closest to ``q`` and its distance [rad] (L2)."""
        d2 = np.sum((self.nodes[: self.size] - q) ** 2, axis=1)
        i = int(np.argmin(d2))
        return i, math.sqrt(d2[i])

    def path_from_root(self, i: int) -> list[np.ndarray]:
        path = []
        while i >= 0:
            path.append(self.nodes[i].copy())
            i = self.parents[i]
        return path[::-1]


class _Budget:
    """Stops a planner after ``max_iterations`` or ``time_budget_s`` [s]."""

    def __init__(self, max_iterations: int, time_budget_s: float):
        self.max_iterations = as_count(max_iterations, "max_iterations", 1)
        self.deadline = time.perf_counter() + as_positive(time_budget_s, "time_budget_s")

    def exhausted(self, iteration: int) -> str | None:
        if iteration >= self.max_iterations:
            return "iteration budget"
        if time.perf_counter() > self.deadline:
            return "time budget"
        return None


def _check_query(q_start, q_goal, is_free: IsFree) -> tuple[np.ndarray, np.ndarray]:
    """Validate a planning query: ValueError for bad input, PlanningError if infeasible."""
    if not callable(is_free):
        raise TypeError(f"is_free must be callable, got {type(is_free).__name__}")
    q_start = as_vector(q_start, "q_start", robot.N_JOINTS).copy()
    q_goal = as_vector(q_goal, "q_goal", robot.N_JOINTS).copy()
    lim = robot.joint_limits()
    for name, q in (("start", q_start), ("goal", q_goal)):
        if np.any(q < lim.q_min) or np.any(q > lim.q_max):
            raise PlanningError(reason=f"{name} outside joint limits")
        if not is_free(q):
            raise PlanningError(reason=f"{name} in collision")
    return q_start, q_goal


def _steer(q_from: np.ndarray, q_to: np.ndarray, distance: float, step: float) -> np.ndarray:
    """``q_to`` if within ``step`` of ``q_from``, else the point ``step`` along the way."""
    if distance <= step:
        return q_to.copy()
    return q_from + (step / distance) * (q_to - q_from)


def _extend(tree: _Tree, q_target: np.ndarray, is_free: IsFree, step: float,
            resolution: float) -> int | None:
    """EXTEND: one step from the nearest node towards ``q_target``; the new node or None."""
    i, distance = tree.nearest(q_target)
    q_new = _steer(tree.nodes[i], q_target, distance, step)
    if not _segment_free(tree.nodes[i], q_new, is_free, resolution, include_start=False):
        return None
    return tree.add(q_new, i)


def _connect(tree: _Tree, q_target: np.ndarray, is_free: IsFree, step: float,
             resolution: float) -> tuple[int, bool]:
    """CONNECT: EXTEND repeatedly towards ``q_target`` until reached or trapped.

    After the first step the walk continues from the node just added (it is on
    the straight line to the target), saving a nearest-neighbour search per step.
    Returns the last node reached (the nearest one if none was added) and
    whether it is ``q_target``.
    """
    i, distance = tree.nearest(q_target)
    while True:
        q_new = _steer(tree.nodes[i], q_target, distance, step)
        if not _segment_free(tree.nodes[i], q_new, is_free, resolution, include_start=False):
            return i, False
        i = tree.add(q_new, i)
        if distance <= step:
            return i, True
        distance -= step


def _join(start_tree: _Tree, i_start: int, goal_tree: _Tree, i_goal: int) -> list[np.ndarray]:
    """Start root to the meeting node, then back down the goal tree to its root."""
    # The meeting configuration is a node of both trees: keep one copy.
    return start_tree.path_from_root(i_start) + goal_tree.path_from_root(i_goal)[::-1][1:]


def _check_step(step: float, resolution: float) -> tuple[float, float]:
    return as_positive(step, "step", 10.0), as_positive(resolution, "resolution", 1.0)


# --------------------------------------------------------------------------- #
# Planners
# --------------------------------------------------------------------------- #

def rrt(q_start, q_goal, is_free: IsFree, rng: np.random.Generator | int | None = None, *,
        step: float = 0.5, goal_bias: float = 0.1, max_iterations: int = 20_000,
        time_budget_s: float = 30.0, resolution: float = DEFAULT_RESOLUTION
        ) -> list[np.ndarray]:
    r"""Rapidly-exploring random tree from ``q_start`` with a goal bias (LaValle 1998).

    Each iteration draws :math:`q_\text{rand}` (the goal with probability
    ``goal_bias``, else uniform within the joint limits), steps from the nearest
    node :math:`q_\text{near}` towards it,

    .. math:: q_\text{new} = q_\text{near} + \min\!\left(1,
              \frac{\text{step}}{\|q_\text{rand} - q_\text{near}\|}\right)
              (q_\text{rand} - q_\text{near}),

    keeps :math:`q_\text{new}` if the edge is free (:func:`edge_is_free`), and
    stops once a free edge joins :math:`q_\text{new}` to the goal within one step.

    Parameters
    ----------
    q_start, q_goal : array_like, shape (7,)
        Start and goal configurations [rad].
    is_free : callable
        ``is_free(q) -> bool``, e.g. :meth:`CollisionChecker.is_free`.
    rng : numpy.random.Generator or int, optional
        Source of the samples (a seed for a new generator): same rng, same path.
    step : float
        Largest joint-space step of one extension [rad] (L2 norm).
    goal_bias : float
        Probability of sampling the goal, in [0, 1].
    max_iterations : int
        Samples drawn before giving up.
    time_budget_s : float
        Wall-clock time before giving up [s].
    resolution : float
        Edge-checking resolution [rad], see :func:`edge_is_free`.

    Returns
    -------
    list of numpy.ndarray, each shape (7,)
        Configurations from exactly ``q_start`` to exactly ``q_goal``; the
        straight segments between them are free at ``resolution``.

    Raises
    ------
    ValueError
        Wrong shape or non-finite ``q_start``/``q_goal``, bad parameters.
    PlanningError
        ``reason`` is ``"start outside joint limits"``, ``"goal outside joint
        limits"``, ``"start in collision"``, ``"goal in collision"`` (at once),
        ``"iteration budget"`` or ``"time budget"``; ``closest`` is the smallest
        distance of the tree to the goal [rad].
    """
    step, resolution = _check_step(step, resolution)
    goal_bias = as_positive(goal_bias, "goal_bias", 1.0, allow_zero=True)
    q_start, q_goal = _check_query(q_start, q_goal, is_free)
    rng, budget = as_rng(rng), _Budget(max_iterations, time_budget_s)
    lim = robot.joint_limits()
    tree = _Tree(q_start)
    closest = float(np.linalg.norm(q_goal - q_start))
    iteration = 0
    while (reason := budget.exhausted(iteration)) is None:
        iteration += 1
        q_rand = q_goal if rng.random() < goal_bias else rng.uniform(lim.q_min, lim.q_max)
        i = _extend(tree, q_rand, is_free, step, resolution)
        if i is None:
            continue
        to_goal = float(np.linalg.norm(q_goal - tree.nodes[i]))
        closest = min(closest, to_goal)
        if to_goal <= step and _segment_free(tree.nodes[i], q_goal, is_free, resolution,
                                             include_start=False):
            path = tree.path_from_root(i)
            return path if to_goal == 0.0 else [*path, q_goal.copy()]
    raise PlanningError(reason=reason, iterations=iteration, closest=closest)


def rrt_connect(q_start, q_goal, is_free: IsFree, rng: np.random.Generator | int | None = None,
                *, step: float = 0.5, max_iterations: int = 20_000, time_budget_s: float = 30.0,
                resolution: float = DEFAULT_RESOLUTION) -> list[np.ndarray]:
    r"""RRT-Connect (Kuffner and LaValle, ICRA 2000): two trees, extend and connect.

    Trees :math:`T_a` and :math:`T_b` grow from the start and the goal. Each
    iteration draws :math:`q_\text{rand}` uniformly within the joint limits,
    EXTENDs :math:`T_a` one ``step`` towards it (as in :func:`rrt`) to
    :math:`q_\text{new}`, then CONNECTs :math:`T_b` to :math:`q_\text{new}`:
    repeated steps along the straight line until it reaches :math:`q_\text{new}`
    (a path) or is blocked. Then the trees swap roles.

    Parameters
    ----------
    q_start, q_goal : array_like, shape (7,)
        Start and goal configurations [rad].
    is_free : callable
        ``is_free(q) -> bool``, e.g. :meth:`CollisionChecker.is_free`.
    rng : numpy.random.Generator or int, optional
        Source of the samples (a seed for a new generator): same rng, same path.
    step : float
        Largest joint-space step of one extension [rad] (L2 norm).
    max_iterations : int
        Samples drawn before giving up.
    time_budget_s : float
        Wall-clock time before giving up [s].
    resolution : float
        Edge-checking resolution [rad], see :func:`edge_is_free`.

    Returns
    -------
    list of numpy.ndarray, each shape (7,)
        Configurations from exactly ``q_start`` to exactly ``q_goal``; the
        straight segments between them are free at ``resolution``.

    Raises
    ------
    ValueError
        Wrong shape or non-finite ``q_start``/``q_goal``, bad parameters.
    PlanningError
        ``reason`` is ``"start outside joint limits"``, ``"goal outside joint
        limits"``, ``"start in collision"``, ``"goal in collision"`` (at once),
        ``"iteration budget"`` or ``"time budget"``; ``closest`` is the smallest
        joint-space gap between the two trees seen [rad].

    Examples
    --------
    Around a ball of radius 0.5 rad in the middle of the straight line:

    >>> q_start, q_goal = robot.Q_READY, robot.Q_READY + 1.0
    >>> outside = lambda q: bool(np.linalg.norm(q - (q_start + 0.5)) > 0.5)
    >>> path = rrt_connect(q_start, q_goal, outside, rng=0)
    >>> bool(np.all(path[0] == q_start) and np.all(path[-1] == q_goal))
    True
    >>> all(edge_is_free(a, b, outside) for a, b in zip(path, path[1:]))
    True
    """
    step, resolution = _check_step(step, resolution)
    q_start, q_goal = _check_query(q_start, q_goal, is_free)
    rng, budget = as_rng(rng), _Budget(max_iterations, time_budget_s)
    lim = robot.joint_limits()
    tree_a, tree_b = _Tree(q_start), _Tree(q_goal)
    start_tree = tree_a
    closest = float(np.linalg.norm(q_goal - q_start))
    iteration = 0
    while (reason := budget.exhausted(iteration)) is None:
        iteration += 1
        i_a = _extend(tree_a, rng.uniform(lim.q_min, lim.q_max), is_free, step, resolution)
        if i_a is not None:
            i_b, reached = _connect(tree_b, tree_a.nodes[i_a], is_free, step, resolution)
            if reached:
                if tree_a is start_tree:
                    return _join(tree_a, i_a, tree_b, i_b)
                return _join(tree_b, i_b, tree_a, i_a)
            closest = min(closest, float(np.linalg.norm(tree_a.nodes[i_a] - tree_b.nodes[i_b])))
        tree_a, tree_b = tree_b, tree_a
    raise PlanningError(reason=reason, iterations=iteration, closest=closest)


# --------------------------------------------------------------------------- #
# Post-processing
# --------------------------------------------------------------------------- #

def _as_path(path: Sequence) -> np.ndarray:
    try:
        Q = np.asarray(path, dtype=float)
    except (TypeError, ValueError) as error:    # ragged, or not numbers
        raise ValueError(f"path must be an array of shape (N >= 2, 7): {error}") from None
    if Q.ndim != 2 or Q.shape[1] != robot.N_JOINTS or len(Q) < 2:
        raise ValueError(f"path must have shape (N >= 2, 7), got {Q.shape}")
    if not np.all(np.isfinite(Q)):
        raise ValueError("path has non-finite entries")
    return Q


def path_length(path: Sequence) -> float:
    r"""Joint-space length :math:`\sum_k \|q_{k+1} - q_k\|_2` of a path [rad].

    >>> path_length([np.zeros(7), np.r_[3.0, 4.0, np.zeros(5)], np.r_[3.0, 4.0, 1.0, np.zeros(4)]])
    6.0
    """
    Q = _as_path(path)
    length = float(np.sum(np.linalg.norm(np.diff(Q, axis=0), axis=1)))
    return float(check_finite_result(length, "the path length", "path entries"))


def _point_at(Q: np.ndarray, s_cum: np.ndarray, s: float) -> tuple[int, np.ndarray]:
    """Segment index ``k`` and the point at arc length ``s`` on segment Q[k] -> Q[k+1]."""
    k = int(np.clip(np.searchsorted(s_cum, s, side="right") - 1, 0, len(Q) - 2))
    span = s_cum[k + 1] - s_cum[k]
    t = 0.0 if span == 0.0 else (s - s_cum[k]) / span
    return k, Q[k] + t * (Q[k + 1] - Q[k])


def _drop_redundant(Q: np.ndarray, is_free: IsFree, resolution: float) -> np.ndarray:
    """Greedily drop each waypoint whose neighbours see each other along a free edge."""
    keep = [Q[0]]
    for k in range(1, len(Q) - 1):
        if not _segment_free(keep[-1], Q[k + 1], is_free, resolution, include_start=False):
            keep.append(Q[k])
    keep.append(Q[-1])
    return np.array(keep)


def shortcut(path: Sequence, is_free: IsFree, rng: np.random.Generator | int | None = None,
             iterations: int = 100, resolution: float = DEFAULT_RESOLUTION
             ) -> list[np.ndarray]:
    r"""Shorten a path by random shortcuts, then drop redundant waypoints.

    Each iteration picks two arc lengths :math:`s_1 < s_2` uniformly along the
    path, the points :math:`q(s_1)` and :math:`q(s_2)` on it, and replaces the
    section between them by the straight segment if that is free
    (:func:`edge_is_free`, both ends included: the points lie between the
    checked samples of the old edges). A straight segment is never longer than
    the section it replaces, so the length never grows. A last pass drops
    every waypoint whose neighbours are joined by a free edge.

    Parameters
    ----------
    path : sequence of array_like, each shape (7,)
        At least two configurations [rad], e.g. from :func:`rrt_connect`.
    is_free : callable
        ``is_free(q) -> bool``.
    rng : numpy.random.Generator or int, optional
        Source of the random points.
    iterations : int
        Shortcuts attempted, >= 0.
    resolution : float
        Edge-checking resolution [rad].

    Returns
    -------
    list of numpy.ndarray, each shape (7,)
        A path with the same first and last configurations, not longer.
    """
    Q = _as_path(path)
    iterations = as_count(iterations, "iterations", 0)
    resolution = as_positive(resolution, "resolution", 1.0)
    _check_count(path_length(Q), resolution)
    rng = as_rng(rng)
    for _ in range(iterations):
        s_cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(Q, axis=0), axis=1))])
        s1, s2 = np.sort(rng.uniform(0.0, s_cum[-1], size=2))
        k1, q1 = _point_at(Q, s_cum, s1)
        k2, q2 = _point_at(Q, s_cum, s2)
        if k1 == k2:   # both on one straight segment: nothing to gain
            continue
        if _segment_free(q1, q2, is_free, resolution, include_start=True):
            Q = np.vstack([Q[: k1 + 1], q1, q2, Q[k2 + 1:]])
    Q = _drop_redundant(Q, is_free, resolution)
    return [q.copy() for q in Q]
