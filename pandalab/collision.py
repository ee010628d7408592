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
edge resolution must be"). :meth:`CollisionChecker.edge_is_free` goes further:
from the clearance at each checked configuration and such bounds, pair by pair,
it certifies the whole straight edge between them (conservative advancement),
with long steps where the arm is far from everything. :class:`ClearanceGuard`
applies the same bounds to the motion that runs, one control period at a time,
and reports the first configuration nearer the map than its floor.
"""

from __future__ import annotations

import functools
import itertools
import math
import operator
import xml.etree.ElementTree as ET
from collections import deque
from collections.abc import Iterable
from typing import NamedTuple

import numpy as np

from pandalab import kinematics, robot, sim
from pandalab._checks import (
    as_joint_vector,
    as_positive,
    as_vector,
)
from pandalab._lifetime import OwnsClient
from pandalab._pybullet import p
from pandalab.errors import SimulationClosedError

DEFAULT_MARGIN = 0.01
"""Clearance a free configuration keeps between any two checked bodies [m]."""
DEFAULT_TOLERANCE = 0.001
"""Clearance an edge certified by :meth:`CollisionChecker.edge_is_free` may lose between
two of its checks [m]: every configuration of the edge keeps ``margin - tolerance``."""
WORLD_EXTENT = 100.0
"""Largest coordinate of a box centre and largest box edge accepted [m]. Bullet's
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
r"""Link pairs checked for self-collision, those with at least two arm joints between them.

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


@functools.cache
def _chain_lengths() -> np.ndarray:
    r"""``L[i, k]``: upper bound on :math:`\|o_k - o_i\|` between joint origins [m].

    Consecutive MDH origins are :math:`\sqrt{a_{j-1}^2 + d_j^2}` apart whatever
    the joint angles; the triangle inequality sums these steps.
    """
    step = np.hypot(kinematics.MDH_TABLE[: robot.N_JOINTS, 0],
                    kinematics.MDH_TABLE[: robot.N_JOINTS, 1])
    reach = np.cumsum(step)
    L = np.maximum(reach[None, :] - reach[:, None], 0.0)
    L.setflags(write=False)
    return L


def _lever_arms(first: int, last: int, radius: float) -> np.ndarray:
    r"""``R[i]`` = :math:`L_{i,\text{last}} + r` for joints ``first .. last``, else 0 [m], (7,).

    ``R[i]`` bounds the distance from joint ``i`` (0-based) to the points of a
    body moved last by joint ``last`` (``radius`` about that joint's origin).
    Relative to a body moved only by joints ``0 .. first - 1``, its points move
    by at most :math:`\sum_i R_i |\Delta q_i| \le \|R\|_2 \|\Delta q\|_2` along a
    straight joint-space segment: the joints that move both bodies rigidly
    leave their distance as it is.
    """
    R = np.zeros(robot.N_JOINTS)
    R[first: last + 1] = _chain_lengths()[first: last + 1, last] + radius
    return R


def _point_speed_bound(radius: np.ndarray) -> float:
    r""":math:`v_\max = \max_k \sqrt{\sum_{i \le k} (L_{ik} + r_k)^2}` [m/rad].

    ``radius[k]`` bounds the distance of the points moved by joints 1..k+1 from
    the origin of joint k+1.
    """
    L = _chain_lengths()
    bounds = [np.sqrt(np.sum((L[: k + 1, k] + radius[k]) ** 2)) for k in range(robot.N_JOINTS)]
    return float(max(bounds))


class _Scene(NamedTuple):
    """What a check reads and compares, built once per scene change.

    ``flat`` holds the bodies' AABBs ``(lo, hi)``, six numbers each: the moving
    bodies' first (rewritten by each check), then the still ones' (read once: the
    base and the fixed boxes never move). ``flat[lo] - flat[hi]`` is, for each
    pair, ``(lo_A - hi_B, lo_B - hi_A)``: the pair is apart by more than ``t``
    along an axis when one entry exceeds ``t``.
    """

    moving: list[tuple[int, int]]               # (body id, link) read at each check
    flat: np.ndarray                            # (6 n,) AABB buffer [m]
    pairs: list[tuple[int, int, int, int]]      # (body A, link A, body B, link B)
    lo: np.ndarray                              # (P, 6) indices into flat
    hi: np.ndarray                              # (P, 6) indices into flat
    arms: np.ndarray                            # (P, 7) lever arms, see _lever_arms [m]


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
    stopping at the first contact: a few tens of microseconds per check. The
    AABBs of the base and the fixed boxes, which never move, are read once per
    scene change.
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
        self._q_min, self._q_max = self.limits.q_min.tolist(), self.limits.q_max.tolist()
        self._client = p.connect(p.DIRECT)
        self.robot = p.loadURDF(str(robot.urdf_path()), [0, 0, 0], useFixedBase=True,
                                physicsClientId=self._client)
        self._boxes: dict[int, np.ndarray] = {}         # box id -> edge lengths [m]
        self._names: dict[int, str] = {}                # box id -> name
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
        self._scene_cache = None      # the fingers' reach changed

    def add_box(self, position, size, quaternion=None, name: str | None = None) -> int:
        """Add a fixed box and return its id.

        Parameters
        ----------
        position : array_like, shape (3,)
            Centre in the world [m].
        size : array_like, shape (3,)
            Edge lengths [m], each > 0.
        quaternion : array_like, shape (4,), optional
            Orientation ``(x, y, z, w)``; default: aligned with the world axes.
        name : str, optional
            What :meth:`body_name` calls it (default ``"box <id>"``).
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
        self._names[box] = f"box {box}" if name is None else str(name)
        self._scene_cache = None
        return box

    def remove(self, box_id: int) -> None:
        """Remove a box (held or not)."""
        self._check_box(box_id)
        p.removeBody(box_id, physicsClientId=self.client)
        del self._boxes[box_id], self._names[box_id]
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

    def _scene(self) -> _Scene:
        """The bodies a check reads and the pairs it compares (:class:`_Scene`).

        Bodies are (body id, link): the robot links, the held boxes, the fixed
        boxes. Pairs are (body A, link A, body B, link B), world pairs first:
        contacts with the table are the most frequent, and a check stops at the
        first one. Built once per scene change.
        """
        if self._scene_cache is None:
            c = self.client
            held = [(box, -1) for box in self._held]
            fixed = [(box, -1) for box in self._boxes if box not in self._held]
            links = [(self.robot, link) for link in ROBOT_LINKS]
            pairs = [(m, f) for m in links[1:] + held for f in fixed]   # not the base
            pairs += [(h, link) for h in held for link in links
                      if link[1] not in _HAND_AND_FINGERS]
            pairs += [((self.robot, a), (self.robot, b)) for a, b in SELF_PAIRS]
            moving, still = links[1:] + held, links[:1] + fixed
            index = {b: i for i, b in enumerate(moving + still)}
            ij = np.array([(index[a], index[b]) for a, b in pairs], dtype=int).reshape(-1, 2)
            a6, b6 = 6 * ij[:, :1], 6 * ij[:, 1:]
            xyz = np.arange(3)
            flat = np.empty(6 * len(index))
            flat[6 * len(moving):] = [x for body, link in still
                                      for x in _flatten(p.getAABB(body, link, physicsClientId=c))]
            self._scene_cache = _Scene(
                moving, flat, [(*a, *b) for a, b in pairs],
                lo=np.hstack([a6 + xyz, b6 + xyz]), hi=np.hstack([b6 + 3 + xyz, a6 + 3 + xyz]),
                arms=self._pair_arms(pairs))
        return self._scene_cache

    def _moved_by(self) -> dict[tuple[int, int], tuple[int, float]]:
        """For each moving body, (joints that move it, radius about the last one's origin [m]).

        A link or box moved by joints 1..k is rigid in the frame of joint k, so its
        radius is the same in every configuration: it is read where the arm is.
        """
        c = self.client
        frames_of = list(ARM_LINKS) + list(_HAND_AND_FINGERS)
        states = p.getLinkStates(self.robot, frames_of, computeForwardKinematics=True,
                                 physicsClientId=c)
        T = {link: _pose_matrix(s[4], s[5]) for link, s in zip(frames_of, states, strict=True)}
        names = {p.getJointInfo(self.robot, link, physicsClientId=c)[12].decode(): link
                 for link in T}
        out = {}
        for name, V in _collision_vertices().items():
            if name in names:
                link = names[name]
                n = _moving_joints(link)
                world = V @ T[link][:3, :3].T + T[link][:3, 3]
                out[(self.robot, link)] = (
                    n, float(np.max(np.linalg.norm(world - T[n - 1][:3, 3], axis=1))))
        for box, (pos, orn) in self._held.items():
            T_box = T[sim.HAND_LINK] @ _pose_matrix(pos, orn)
            corners = _box_corners(self._boxes[box]) @ T_box[:3, :3].T + T_box[:3, 3]
            out[(box, -1)] = (robot.N_JOINTS, float(np.max(np.linalg.norm(
                corners - T[robot.N_JOINTS - 1][:3, 3], axis=1))))
        return out

    def _pair_arms(self, pairs) -> np.ndarray:
        """Lever arms of each pair (:func:`_lever_arms`), shape (P, 7) [m].

        The body moved by more joints moves relative to the other by the joints
        between them only, ``R @ |dq|`` at most.
        """
        moved = self._moved_by()
        arms = np.zeros((len(pairs), robot.N_JOINTS))
        for k, (a, b) in enumerate(pairs):
            (n_a, _), (n_b, r_b) = sorted((moved.get(a, (0, 0.0)), moved.get(b, (0, 0.0))))
            arms[k] = _lever_arms(n_a, n_b - 1, r_b)
        return arms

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

    def _within_limits(self, q: np.ndarray) -> bool:
        values = q.tolist()   # seven comparisons each way, as Python floats
        return (all(map(operator.le, self._q_min, values))
                and all(map(operator.le, values, self._q_max)))

    def _separations(self, scene: _Scene) -> np.ndarray:
        """``(lo_A - hi_B, lo_B - hi_A)`` of every pair's AABBs where the arm is now, (P, 6) [m]."""
        c = self._client
        flat = scene.flat
        flat[: 6 * len(scene.moving)] = [x for body, link in scene.moving
                                         for x in _flatten(p.getAABB(body, link,
                                                                     physicsClientId=c))]
        return flat[scene.lo] - flat[scene.hi]

    def _candidates(self, threshold: float) -> list[tuple[int, int, int, int]]:
        """Pairs whose AABBs, grown by ``threshold`` [m], overlap (world pairs first)."""
        scene = self._scene()
        near = np.flatnonzero(self._separations(scene).max(axis=1) <= threshold)
        return [scene.pairs[k] for k in near.tolist()]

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
        if not self._within_limits(q):
            return False
        c, m = self.client, self.margin   # raises once closed
        self._set_configuration(q)
        for body_a, link_a, body_b, link_b in self._candidates(m):
            if p.getClosestPoints(body_a, body_b, m, link_a, link_b, physicsClientId=c):
                return False
        return True

    def edge_is_free(self, q_a, q_b, tolerance: float = DEFAULT_TOLERANCE) -> bool:
        r"""Whether the straight segment from ``q_a`` to ``q_b`` keeps clear, certified.

        Conservative advancement. Along the segment :math:`q(s) = q_a + s u`,
        :math:`u = (q_b - q_a) / \|q_b - q_a\|_2`, the distance of a checked
        pair :math:`k` changes by at most :math:`v_k |\Delta s|` with

        .. math:: v_k = \sum_i R_{ki} |u_i| \;\le\; v_\max,

        :math:`R_{ki}` bounding the distance from joint :math:`i` to the points
        of the pair's body moved by more joints, over the joints between the two
        bodies only (the others move both rigidly). Where every pair is
        :math:`d_k \ge` ``margin`` apart, no pair comes closer than ``margin -
        tolerance`` within

        .. math:: \sigma = \min_k \frac{d_k - (\text{margin} - \text{tolerance})}{v_k}

        either side along the edge. The ends are checked first, then the middle
        of each stretch not yet certified, breadth first (a collision in the
        middle is found early, as by :func:`pandalab.planning.edge_is_free`).
        :math:`d_k` is the pair's distance from ``getClosestPoints``, or a
        lower bound where that already allows the step: the distance of the
        pair's AABBs, or its distance at an earlier check of this edge less
        :math:`v_k` times the way since.

        The guarantee, for Bullet's distances: True means every configuration
        :math:`q_a + t (q_b - q_a)`, :math:`t \in [0, 1]`, is within the joint
        limits and keeps every checked pair at least ``margin - tolerance``
        apart, and both ends are free (:meth:`is_free`). False means some
        configuration of the segment is not free: an end outside the limits or
        a checked configuration nearer than ``margin``. (Sampling at a
        resolution :math:`\delta` guarantees ``margin`` :math:`- v_\max \delta`
        between its samples.) Each check certifies at least ``tolerance``
        :math:`/ v_\max` either side or all that was left, so an edge of length
        :math:`\ell` takes at most :math:`3 + \ell v_\max / \text{tolerance}`
        checks, far fewer where the clearance is large. The answer depends on
        the arguments and the scene alone.

        Parameters
        ----------
        q_a, q_b : array_like, shape (7,)
            End configurations [rad].
        tolerance : float
            Clearance the edge may lose between checks [m], in (0, 0.1].

        Raises
        ------
        ValueError
            If an end has the wrong shape or a non-finite entry, or
            ``tolerance`` is out of range.

        Examples
        --------
        A box where the hand passes halfway:

        >>> with CollisionChecker() as checker:
        ...     q_b = robot.Q_READY + 0.3
        ...     print(checker.edge_is_free(robot.Q_READY, q_b))
        ...     middle = kinematics.fk(robot.Q_READY + 0.15, "hand")[:3, 3]
        ...     box = checker.add_box(middle, [0.05, 0.05, 0.05])
        ...     print(checker.is_free(robot.Q_READY), checker.is_free(q_b),
        ...           checker.edge_is_free(robot.Q_READY, q_b))
        True
        True True False
        """
        q_a = as_vector(q_a, "q_a", robot.N_JOINTS)
        q_b = as_vector(q_b, "q_b", robot.N_JOINTS)
        tolerance = as_positive(tolerance, "tolerance", 0.1)
        _ = self.client   # raises once closed
        if not (self._within_limits(q_a) and self._within_limits(q_b)):
            return False
        return _Advancement(self, q_a, q_b, tolerance).covers()

    def body_name(self, body: int, link: int = -1) -> str:
        """A body of the map in words: a robot link's URDF name, "the table", or the
        box's name (:meth:`add_box`)."""
        if body == self.robot:
            return ("panda_link0" if link == -1 else
                    p.getJointInfo(body, link, physicsClientId=self.client)[12].decode())
        return "the table" if body == self.table else self._names[body]

    def _pair_distance(self, pair: tuple[int, int, int, int], threshold: float) -> float:
        """Distance of one pair [m], or ``threshold`` if they are at least that far apart."""
        body_a, link_a, body_b, link_b = pair
        points = p.getClosestPoints(body_a, body_b, threshold, link_a, link_b,
                                    physicsClientId=self._client)
        return min((point[8] for point in points), default=threshold)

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
        radius = np.zeros(robot.N_JOINTS)
        for n, r in self._moved_by().values():
            radius[n - 1] = max(radius[n - 1], r)
        return _point_speed_bound(radius)


class _Advancement:
    """Conservative advancement over one edge of a :class:`CollisionChecker`.

    Remembers, for every pair, a lower bound on its distance (``known`` [m]) at
    an arc length of the edge (``at`` [rad]): ``known - v |s - at|`` still bounds
    it at arc length ``s``.
    """

    def __init__(self, checker: CollisionChecker, q_a: np.ndarray, q_b: np.ndarray,
                 tolerance: float):
        self.checker, self.q_a, self.q_b = checker, q_a, q_b
        self.delta = q_b - q_a
        self.length = math.sqrt(float(self.delta @ self.delta))
        self.floor = checker.margin - tolerance
        self.scene = checker._scene()
        # How fast each pair's distance can change per radian along the edge [m/rad]
        direction = np.abs(self.delta) / self.length if self.length > 0.0 else self.delta
        self.speed = np.maximum(self.scene.arms @ direction, _LEAST_SPEED)
        self.speeds = self.speed.tolist()
        self.known = np.full(len(self.scene.pairs), -np.inf)
        self.at = np.zeros(len(self.scene.pairs))

    def covers(self) -> bool:
        """Whether checks certify all of [0, length]: the ends, then middles breadth first."""
        length = self.length
        step_b = self.step(length, length)
        step_a = None if step_b is None else self.step(0.0, max(length - step_b, 0.0))
        if step_a is None:
            return False
        gaps = deque([(step_a, length - step_b)] if step_a < length - step_b else [])
        while gaps:
            lo, hi = gaps.popleft()
            mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
            step = self.step(mid, half)
            if step is None:
                return False
            if step >= half:     # all of [lo, hi] (mid +- half may round off by an ulp)
                continue
            if mid - step > lo:
                gaps.append((lo, mid - step))
            if mid + step < hi:
                gaps.append((mid + step, hi))
        return True

    def step(self, s: float, reach: float) -> float | None:
        """The step [rad] certified either side of arc length ``s``, at most ``reach``.

        None if the configuration at ``s`` is not free. Pairs whose bound is below
        the margin are queried exactly (one nearer than the margin ends the
        edge); then those whose bound limits the step, tightest first, until the
        next bound allows the step found.
        """
        checker, scene, floor, margin = self.checker, self.scene, self.floor, self.checker.margin
        if s == 0.0:
            q = self.q_a
        elif s == self.length:
            q = self.q_b
        else:
            q = self.q_a + (s / self.length) * self.delta
        checker._set_configuration(q)
        sep = checker._separations(scene)
        sep = np.maximum(sep[:, :3], sep[:, 3:])
        np.maximum(sep, 0.0, out=sep)
        bound = np.sqrt(np.einsum("ij,ij->i", sep, sep))   # the AABBs' distance
        np.maximum(bound, self.known - self.speed * np.abs(s - self.at), out=bound)
        best, speed, ahead = reach, self.speeds, self.length
        near = np.flatnonzero(bound < margin).tolist()
        # Each exact query looks as far as the whole edge needs: what it finds
        # bounds the pair at the later checks too, for the same cost.
        for k in near:
            threshold = max(margin, floor + speed[k] * ahead)
            d = self._distance(k, s, threshold)
            if d < margin:
                return None
            if d < threshold:    # else the pair allows the step
                best = min(best, (d - floor) / speed[k])
        steps = (bound - floor) / self.speed
        steps[near] = np.inf
        tight = np.flatnonzero(steps < best)
        for k in tight[np.argsort(steps[tight])].tolist():
            if steps[k] >= best:
                break
            threshold = floor + speed[k] * ahead
            d = self._distance(k, s, threshold)
            if d < margin:       # only if Bullet's distance disagrees with its AABBs
                return None
            if d < threshold:
                best = min(best, (d - floor) / speed[k])
        return best

    def _distance(self, k: int, s: float, threshold: float) -> float:
        """Pair ``k``'s distance where the arm is (``threshold`` if not nearer), remembered."""
        d = self.checker._pair_distance(self.scene.pairs[k], threshold)
        self.known[k], self.at[k] = d, s
        return d


_LEAST_SPEED = 1e-6
"""Speed bound [m/rad] given to pairs that no joint moves relative to each other."""


class ClearanceGuard:
    r"""Watches the configurations a motion runs through for one nearer the map than ``floor``.

    The planner keeps its margin around the reference; the arm runs the reference
    plus its tracking error. A guard checks the motion that runs, one estimated
    configuration per control period, with the lever-arm bounds of
    :meth:`CollisionChecker.edge_is_free`: pair :math:`k`, last measured at
    :math:`q_k` (distance :math:`d_k`), is at least

    .. math:: d_k - R_k^\top |q - q_k| \;\ge\; d_k - R_k^\top |q_a - q_k|
              - R_k^\top |q - q_a|

    apart at :math:`q` (:math:`R_k` its lever arms, :math:`q_a` the configuration
    of the last measurement of any pair), and is measured again only once that
    bound falls below ``floor``. A period costs one (P, 7) matrix-vector product,
    or a 7-vector dot product while even the largest lever arms leave every pair
    above the floor. A measurement looks up to ``look_ahead`` beyond the floor,
    so a pair far from everything is measured once per ``look_ahead`` of way.
    With a ``horizon``, the configuration the velocity leads to is watched the
    same way beside the current one (with bounds of its own). ``check(q, dq)`` is
    None exactly when every pair keeps the floor at ``q`` and, with a horizon, at
    ``q + horizon * dq`` (for Bullet's distances).

    Parameters
    ----------
    checker : CollisionChecker
        The map. Its scene (boxes, held boxes, fingers) must not change while the
        guard watches.
    floor : float
        Clearance [m] below which :meth:`check` reports, in (0, 0.1].
    look_ahead : float
        How far beyond ``floor`` a measurement looks [m], in (0, 1].
    horizon : float
        How far ahead [s], in [0, 1], :meth:`check` also looks along the velocity.
    """

    def __init__(self, checker: CollisionChecker, floor: float, look_ahead: float = 0.1,
                 horizon: float = 0.0):
        self.checker = checker
        self.horizon = as_positive(horizon, "horizon", 1.0, allow_zero=True)
        self.floor = as_positive(floor, "floor", 0.1)
        self.threshold = self.floor + as_positive(look_ahead, "look_ahead", 1.0)
        self.scene = checker._scene()
        self._largest_arms = self.scene.arms.max(axis=0)
        # The current configuration (0) and the one ahead (1), each with its own
        # measurements, anchor and slack (the bound's room above the floor at the anchor).
        self._watches = [_Watch(len(self.scene.pairs)) for _ in range(2)]
        self.queries = 0
        self.tripped: tuple[float, str, bool] | None = None

    def check(self, q, dq=None) -> float | None:
        """None if every pair keeps ``floor`` at ``q`` (7,) [rad] and at ``q + horizon *
        dq`` (``dq`` [rad/s]); else the smallest clearance found [m] (negative is
        penetration), and ``tripped`` says between which bodies, and whether ahead.

        Raises
        ------
        ValueError
            If ``q`` or ``dq`` is not a finite 7-vector.
        """
        q = as_vector(q, "q", robot.N_JOINTS)
        dq = None if dq is None else as_vector(dq, "dq", robot.N_JOINTS)
        return self._checked(q, dq)

    def _checked(self, q: np.ndarray, dq: np.ndarray | None) -> float | None:
        self.tripped = None
        nearest = self._check(q, 0)
        if nearest is None and dq is not None and self.horizon:
            nearest = self._check(q + self.horizon * dq, 1)
        return nearest

    def _check(self, q: np.ndarray, row: int) -> float | None:
        watch, arms = self._watches[row], self.scene.arms
        way = np.abs(q - watch.anchor)
        if self._largest_arms @ way < watch.least_slack:
            return None
        near = np.flatnonzero(arms @ way >= watch.slack)
        if len(near) == 0:
            return None
        checker, pairs, nearest, which = self.checker, self.scene.pairs, np.inf, 0
        checker._set_configuration(q)
        for k in near.tolist():
            watch.known[k] = d = checker._pair_distance(pairs[k], self.threshold)
            watch.at[k] = q
            if d < nearest:
                nearest, which = d, k
        self.queries += len(near)
        watch.anchor_at(q, arms, self.floor)
        if nearest >= self.floor:
            return None
        a, b = pairs[which][:2], pairs[which][2:]
        self.tripped = (nearest, f"{checker.body_name(*a)} and {checker.body_name(*b)}",
                        row == 1)
        return nearest

    def __call__(self, q: np.ndarray, dq: np.ndarray | None = None) -> str | None:
        """:meth:`check` as a reason to stop (for :func:`pandalab.loop.run`'s ``stop_if``,
        which passes its own finite estimates: unchecked)."""
        if self._checked(q, dq) is None:
            return None
        distance, bodies, ahead = self.tripped
        when = f"would come, {self.horizon:g} s ahead," if ahead else "came"
        return (f"{bodies} {when} {1e3 * distance:.1f} mm apart in the map, nearer than "
                f"the guard's {1e3 * self.floor:.1f} mm")


class _Watch:
    """One watched configuration's measurements: pair ``k`` was ``known[k]`` apart at
    ``at[k]``; ``slack[k]`` is its bound's room above the floor at ``anchor``."""

    def __init__(self, pairs: int):
        self.known = np.full(pairs, -np.inf)
        self.at = np.zeros((pairs, robot.N_JOINTS))
        self.anchor = np.zeros(robot.N_JOINTS)
        self.slack = np.full(pairs, -np.inf)
        self.least_slack = -np.inf

    def anchor_at(self, q: np.ndarray, arms: np.ndarray, floor: float) -> None:
        self.anchor = q.copy()
        self.slack = self.known - floor - np.einsum("ij,ij->i", arms, np.abs(q - self.at))
        self.least_slack = float(self.slack.min())


def _flatten(aabb) -> tuple[float, ...]:
    """``((x, y, z), (x, y, z))`` of ``getAABB`` as six numbers."""
    lo, hi = aabb
    return lo + hi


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
