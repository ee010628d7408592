r"""Sampling-based motion planning in the Panda's joint space.

The planners see the world only as a function ``is_free(q) -> bool``, which
makes them usable with any checker; :class:`pandalab.collision.CollisionChecker`
is the Panda's (``planning.CollisionChecker`` is its old name here).

* :func:`edge_is_free` checks a straight joint-space segment at a stated
  resolution, midpoints first. Every planner takes an ``edge_free`` instead,
  e.g. :meth:`CollisionChecker.edge_is_free <pandalab.collision.CollisionChecker.edge_is_free>`,
  which certifies the whole segment from the clearances it measures (see below).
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
the link plus that link's radius
(:meth:`CollisionChecker.max_point_speed <pandalab.collision.CollisionChecker.max_point_speed>`;
about 2 m/rad for the Panda with an open hand).  Consecutive checks
:math:`\delta` apart in joint space therefore move every point at most
:math:`v_\max \delta`, and if each check keeps a clearance ``margin`` between
every pair of bodies, the whole segment is collision-free as long as
:math:`v_\max \delta <` ``margin`` (two points of the robot can approach each
other by at most the sum of their motions from the nearer check,
:math:`2 \cdot v_\max \delta / 2`). The defaults, ``margin = 0.01`` m and
``resolution = 0.005`` rad, give :math:`v_\max \delta \approx 9.8` mm.

The same bound read the other way round needs no resolution: where a check
measures a clearance :math:`d`, no point can close the gap to
:math:`\text{margin} - \text{tolerance}` within :math:`(d - \text{margin} +
\text{tolerance}) / v_\max` of it, so the next check can be that far along.
:meth:`CollisionChecker.edge_is_free <pandalab.collision.CollisionChecker.edge_is_free>` checks
edges so (conservative
advancement, pair by pair), which certifies every configuration of the edge,
not only the samples, and takes far fewer checks where the arm is clear of
everything.
"""

from __future__ import annotations

import functools
import math
import time
from collections import deque
from collections.abc import Callable, Sequence

import numpy as np

from pandalab import robot
from pandalab._checks import (
    as_count,
    as_positive,
    as_rng,
    as_vector,
    check_finite_result,
)
from pandalab.collision import DEFAULT_MARGIN, CollisionChecker  # noqa: F401 (old names)
from pandalab.errors import PlanningError

DEFAULT_RESOLUTION = 0.005
"""Largest joint-space distance between two checks along an edge [rad] (L2 norm)."""
MAX_EDGE_CHECKS = 100_000
"""Most checks one edge may take. The diagonal of the joint ranges (about 10 rad) at
0.0001 rad. An edge that needs more is refused (ValueError) before any check: its
ends or its resolution are not what the caller meant."""


# --------------------------------------------------------------------------- #
# Edges
# --------------------------------------------------------------------------- #

IsFree = Callable[[np.ndarray], bool]
"""A configuration validity test, ``is_free(q) -> bool`` for ``q`` of shape (7,)."""
EdgeFree = Callable[[np.ndarray, np.ndarray], bool]
"""An edge validity test, ``edge_free(q_a, q_b) -> bool``, true if the straight segment
between two configurations of shape (7,) is free, both ends included, e.g.
:meth:`CollisionChecker.edge_is_free <pandalab.collision.CollisionChecker.edge_is_free>`."""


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
    with np.errstate(over="ignore"):      # an overflow is refused by _check_count
        n = _check_count(float(np.linalg.norm(delta)), resolution)
    Q = q_a + np.outer(_bisection_fractions(n, include_start), delta)
    Q[int(include_start)] = q_b   # the end exactly, not q_a + (q_b - q_a)
    for q in Q:
        if not is_free(q):
            return False
    return True


def _edge_test(is_free: IsFree, resolution: float, edge_free: EdgeFree | None,
               include_start: bool) -> EdgeFree:
    """``edge_free`` if given, else sampling at ``resolution`` (the start checked or not)."""
    if edge_free is None:
        return functools.partial(_segment_free, is_free=is_free, resolution=resolution,
                                 include_start=include_start)
    if not callable(edge_free):
        raise TypeError(f"edge_free must be callable, got {type(edge_free).__name__}")
    return edge_free


def edge_is_free(q_a, q_b, is_free: IsFree, resolution: float = DEFAULT_RESOLUTION) -> bool:
    r"""Whether the straight joint-space segment from ``q_a`` to ``q_b`` is free.

    The segment is checked at :math:`n + 1` evenly spaced configurations,

    .. math:: q_a + \tfrac{i}{n} (q_b - q_a), \quad i = 0..n, \qquad
              n = \max\!\left(1, \left\lceil \|q_b - q_a\|_2 / \delta \right\rceil\right),

    the two ends first, then midpoints breadth first (1/2, 1/4, 3/4, ...), and
    stops at the first collision. With :math:`v_\max` from
    :meth:`CollisionChecker.max_point_speed <pandalab.collision.CollisionChecker.max_point_speed>`,
    no point of the robot moves more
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


def _extend(tree: _Tree, q_target: np.ndarray, edge_free: EdgeFree, step: float) -> int | None:
    """EXTEND: one step from the nearest node towards ``q_target``; the new node or None."""
    i, distance = tree.nearest(q_target)
    q_new = _steer(tree.nodes[i], q_target, distance, step)
    if not edge_free(tree.nodes[i], q_new):
        return None
    return tree.add(q_new, i)


def _connect(tree: _Tree, q_target: np.ndarray, edge_free: EdgeFree,
             step: float) -> tuple[int, bool]:
    """CONNECT: EXTEND repeatedly towards ``q_target`` until reached or trapped.

    After the first step the walk continues from the node just added (it is on
    the straight line to the target), saving a nearest-neighbour search per step.
    Returns the last node reached (the nearest one if none was added) and
    whether it is ``q_target``.
    """
    i, distance = tree.nearest(q_target)
    while True:
        q_new = _steer(tree.nodes[i], q_target, distance, step)
        if not edge_free(tree.nodes[i], q_new):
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
        time_budget_s: float = 30.0, resolution: float = DEFAULT_RESOLUTION,
        edge_free: EdgeFree | None = None) -> list[np.ndarray]:
    r"""Rapidly-exploring random tree from ``q_start`` with a goal bias (LaValle 1998).

    Each iteration draws :math:`q_\text{rand}` (the goal with probability
    ``goal_bias``, else uniform within the joint limits), steps from the nearest
    node :math:`q_\text{near}` towards it,

    .. math:: q_\text{new} = q_\text{near} + \min\!\left(1,
              \frac{\text{step}}{\|q_\text{rand} - q_\text{near}\|}\right)
              (q_\text{rand} - q_\text{near}),

    keeps :math:`q_\text{new}` if the edge is free (``edge_free``), and
    stops once a free edge joins :math:`q_\text{new}` to the goal within one step.

    Parameters
    ----------
    q_start, q_goal : array_like, shape (7,)
        Start and goal configurations [rad].
    is_free : callable
        ``is_free(q) -> bool``, e.g.
        :meth:`CollisionChecker.is_free <pandalab.collision.CollisionChecker.is_free>`.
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
    edge_free : callable, optional
        ``edge_free(q_a, q_b) -> bool`` for every edge, e.g.
        :meth:`CollisionChecker.edge_is_free <pandalab.collision.CollisionChecker.edge_is_free>`
        (then ``resolution`` is unused);
        default: :func:`edge_is_free` with ``is_free`` at ``resolution``.

    Returns
    -------
    list of numpy.ndarray, each shape (7,)
        Configurations from exactly ``q_start`` to exactly ``q_goal``; the
        straight segments between them passed ``edge_free`` (by default: free
        at ``resolution``).

    Raises
    ------
    ValueError
        Wrong shape or non-finite ``q_start``/``q_goal``, bad parameters.
    PlanningError
        ``reason`` is ``"start outside joint limits"``, ``"goal outside joint
        limits"``, ``"start in collision"``, ``"goal in collision"`` (at once),
        ``"iteration budget"`` or ``"time budget"``; ``closest`` is the smallest
        distance of the tree to the goal [rad] (None when refused at once).
    """
    step, resolution = _check_step(step, resolution)
    goal_bias = as_positive(goal_bias, "goal_bias", 1.0, allow_zero=True)
    q_start, q_goal = _check_query(q_start, q_goal, is_free)
    rng, budget = as_rng(rng), _Budget(max_iterations, time_budget_s)
    edge = _edge_test(is_free, resolution, edge_free, include_start=False)
    lim = robot.joint_limits()
    tree = _Tree(q_start)
    closest = float(np.linalg.norm(q_goal - q_start))
    iteration = 0
    while (reason := budget.exhausted(iteration)) is None:
        iteration += 1
        q_rand = q_goal if rng.random() < goal_bias else rng.uniform(lim.q_min, lim.q_max)
        i = _extend(tree, q_rand, edge, step)
        if i is None:
            continue
        to_goal = float(np.linalg.norm(q_goal - tree.nodes[i]))
        closest = min(closest, to_goal)
        if to_goal <= step and edge(tree.nodes[i], q_goal):
            path = tree.path_from_root(i)
            return path if to_goal == 0.0 else [*path, q_goal.copy()]
    raise PlanningError(reason=reason, iterations=iteration, closest=closest)


def rrt_connect(q_start, q_goal, is_free: IsFree, rng: np.random.Generator | int | None = None,
                *, step: float = 0.5, max_iterations: int = 20_000, time_budget_s: float = 30.0,
                resolution: float = DEFAULT_RESOLUTION, edge_free: EdgeFree | None = None
                ) -> list[np.ndarray]:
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
        ``is_free(q) -> bool``, e.g.
        :meth:`CollisionChecker.is_free <pandalab.collision.CollisionChecker.is_free>`.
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
    edge_free : callable, optional
        ``edge_free(q_a, q_b) -> bool`` for every edge, e.g.
        :meth:`CollisionChecker.edge_is_free <pandalab.collision.CollisionChecker.edge_is_free>`
        (then ``resolution`` is unused);
        default: :func:`edge_is_free` with ``is_free`` at ``resolution``.

    Returns
    -------
    list of numpy.ndarray, each shape (7,)
        Configurations from exactly ``q_start`` to exactly ``q_goal``; the
        straight segments between them passed ``edge_free`` (by default: free
        at ``resolution``).

    Raises
    ------
    ValueError
        Wrong shape or non-finite ``q_start``/``q_goal``, bad parameters.
    PlanningError
        ``reason`` is ``"start outside joint limits"``, ``"goal outside joint
        limits"``, ``"start in collision"``, ``"goal in collision"`` (at once),
        ``"iteration budget"`` or ``"time budget"``; ``closest`` is the smallest
        joint-space gap between the two trees seen [rad] (None when refused at once).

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
    edge = _edge_test(is_free, resolution, edge_free, include_start=False)
    lim = robot.joint_limits()
    tree_a, tree_b = _Tree(q_start), _Tree(q_goal)
    start_tree = tree_a
    closest = float(np.linalg.norm(q_goal - q_start))
    iteration = 0
    while (reason := budget.exhausted(iteration)) is None:
        iteration += 1
        i_a = _extend(tree_a, rng.uniform(lim.q_min, lim.q_max), edge, step)
        if i_a is not None:
            i_b, reached = _connect(tree_b, tree_a.nodes[i_a], edge, step)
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

    >>> a, b = np.zeros(7), np.r_[3.0, 4.0, np.zeros(5)]   # 5 rad apart
    >>> path_length([a, b, b + np.r_[0.0, 0.0, 1.0, np.zeros(4)]])
    6.0
    """
    Q = _as_path(path)
    with np.errstate(over="ignore"):      # an overflow is refused just below, by name
        length = float(np.sum(np.linalg.norm(np.diff(Q, axis=0), axis=1)))
    return float(check_finite_result(length, "the path length", "path entries"))


def _point_at(Q: np.ndarray, s_cum: np.ndarray, s: float) -> tuple[int, np.ndarray]:
    """Segment index ``k`` and the point at arc length ``s`` on segment Q[k] -> Q[k+1]."""
    k = int(np.clip(np.searchsorted(s_cum, s, side="right") - 1, 0, len(Q) - 2))
    span = s_cum[k + 1] - s_cum[k]
    t = 0.0 if span == 0.0 else (s - s_cum[k]) / span
    return k, Q[k] + t * (Q[k + 1] - Q[k])


def _drop_redundant(Q: np.ndarray, edge_free: EdgeFree) -> np.ndarray:
    """Greedily drop each waypoint whose neighbours see each other along a free edge."""
    keep = [Q[0]]
    for k in range(1, len(Q) - 1):
        if not edge_free(keep[-1], Q[k + 1]):
            keep.append(Q[k])
    keep.append(Q[-1])
    return np.array(keep)


def shortcut(path: Sequence, is_free: IsFree, rng: np.random.Generator | int | None = None,
             iterations: int = 100, resolution: float = DEFAULT_RESOLUTION, *,
             edge_free: EdgeFree | None = None) -> list[np.ndarray]:
    r"""Shorten a path by random shortcuts, then drop redundant waypoints.

    If the straight segment from the first configuration to the last is free,
    it is the result (no path is shorter), and ``rng`` advances as the
    iterations would have advanced it: a generator shared with later work
    draws the same numbers there. Otherwise each iteration picks two arc
    lengths :math:`s_1 < s_2` uniformly along the path, the points
    :math:`q(s_1)` and :math:`q(s_2)` on it, and replaces the section between
    them by the straight segment if that is free (``edge_free``, both ends
    included: the points lie between the checked samples of the old edges). A
    straight segment is never longer than the section it replaces, so the
    length never grows. A last pass drops every waypoint whose neighbours are
    joined by a free edge.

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
    edge_free : callable, optional
        ``edge_free(q_a, q_b) -> bool`` for every edge, e.g.
        :meth:`CollisionChecker.edge_is_free <pandalab.collision.CollisionChecker.edge_is_free>`
        (then ``resolution`` is unused);
        default: :func:`edge_is_free` with ``is_free`` at ``resolution``.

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
    shortcut_free = _edge_test(is_free, resolution, edge_free, include_start=True)
    vertex_free = _edge_test(is_free, resolution, edge_free, include_start=False)
    if len(Q) > 2 and vertex_free(Q[0], Q[-1]):   # no path is shorter
        rng.random((iterations, 2))                # the draws of the iterations
        return [Q[0].copy(), Q[-1].copy()]
    for _ in range(iterations):
        s_cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(Q, axis=0), axis=1))])
        s1, s2 = np.sort(rng.uniform(0.0, s_cum[-1], size=2))
        k1, q1 = _point_at(Q, s_cum, s1)
        k2, q2 = _point_at(Q, s_cum, s2)
        if k1 == k2:   # both on one straight segment: nothing to gain
            continue
        if shortcut_free(q1, q2):
            Q = np.vstack([Q[: k1 + 1], q1, q2, Q[k2 + 1:]])
    Q = _drop_redundant(Q, vertex_free)
    return [q.copy() for q in Q]
