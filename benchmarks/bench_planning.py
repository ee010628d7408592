"""RRT-Connect of pandalab beside OMPL's RRTConnect, on the same collision checker.

Scene: the table and a wall (a box 0.3 x 0.04 x 0.3 m centred at (0.5, 0.05,
0.15)) between a start with the grasp point at (0.5, -0.2, 0.15) and a goal at
(0.5, 0.3, 0.15), hand pointing down (configurations from ``kinematics.ik``).

Both planners get the SAME ``CollisionChecker.is_free`` (margin 0.01 m), the
same edge resolution (0.005 rad in joint space; OMPL's
``setStateValidityCheckingResolution`` takes it as a fraction of the space's
maximum extent) and the same step (OMPL's ``range``); OMPL also runs with its
default range (0.2 x the extent). Ours runs twice: with edges sampled at that
resolution (as before the certified edges; OMPL checks its edges so too), and
with the edges certified by ``CollisionChecker.edge_is_free`` (conservative
advancement, what ``Skills.plan`` uses), for RRT-Connect and its shortcuts
alike; "checks" counts every configuration checked (``is_free`` calls, and the
checks of the certified edges). Each planner solves the query ``--runs``
times (ours with seeds 0.., OMPL with its global seed set once, then one
stream), and every returned path is re-checked with a margin-0 checker at a
joint resolution that keeps every point's motion between checks under 1 mm
(``0.001 / max_point_speed()``). Times are wall-clock and noisy on shared
cores: compare the ratio of the medians, measured in one run.

    python benchmarks/bench_planning.py [--runs 20] [--step 0.5] [--no-recheck]

Needs the benchmark-only peer ``ompl`` (benchmarks/requirements-peers.txt). At
exit the ompl 2.0 bindings print "nanobind: leaked ... instances" to stderr (they
do so for any script that solves a problem); it is harmless.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from _record import add_record_option, record

from pandalab import kinematics, planning, robot
from pandalab.collision import CollisionChecker

WALL_CENTRE, WALL_SIZE = (0.5, 0.05, 0.15), (0.3, 0.04, 0.3)
START_POSITION, GOAL_POSITION = (0.5, -0.2, 0.15), (0.5, 0.3, 0.15)
RESOLUTION = planning.DEFAULT_RESOLUTION  # [rad]
TIME_BUDGET_S = 30.0


def hand_down_configuration(position, checker: CollisionChecker) -> np.ndarray:
    """Joint angles putting the grasp point at ``position`` [m], hand pointing down."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = position
    q = kinematics.ik(T, robot.Q_READY)
    if not checker.is_free(q):
        raise RuntimeError(f"the configuration for {position} is not collision-free")
    return q


@dataclass
class Runs:
    """Results of one planner over all runs."""

    name: str
    times: list[float] = field(default_factory=list)          # [s]
    checks: list[int] = field(default_factory=list)
    lengths: list[float] = field(default_factory=list)        # [rad]
    simplified: list[float] = field(default_factory=list)     # [rad]
    simplify_times: list[float] = field(default_factory=list)  # [s]
    failures: int = 0
    unsafe: int = 0        # paths that the 1 mm re-check found in collision
    paths: list[list[np.ndarray]] = field(default_factory=list)


class CountingChecker:
    """``is_free`` that counts its calls (the same wrapper for both planners)."""

    def __init__(self, is_free: Callable[[np.ndarray], bool]):
        self.is_free, self.calls = is_free, 0

    def __call__(self, q) -> bool:
        self.calls += 1
        return self.is_free(q)


class CountingEdges:
    """``checker.edge_is_free`` that counts the configurations it checks.

    Every check, ``is_free`` or one step of a certified edge, sets the checker's
    copy of the arm once (``_set_configuration``): that is what is counted.
    """

    def __init__(self, checker: CollisionChecker):
        self.checker, self.calls = checker, 0
        self._set = checker._set_configuration

    def __enter__(self) -> CountingEdges:
        def counted(q):
            self.calls += 1
            self._set(q)
        self.checker._set_configuration = counted
        return self

    def __exit__(self, *exc) -> None:
        del self.checker._set_configuration   # the class's method again


def run_ours(runs: int, q_start, q_goal, checker: CollisionChecker, step: float,
             certified: bool) -> Runs:
    edges = "certified edges" if certified else "sampled edges"
    out = Runs(f"pandalab rrt_connect (step {step:g}, {edges})")
    edge_free = checker.edge_is_free if certified else None
    for seed in range(runs):
        with CountingEdges(checker) as counter:
            t0 = time.perf_counter()
            try:
                path = planning.rrt_connect(q_start, q_goal, checker.is_free, rng=seed, step=step,
                                            time_budget_s=TIME_BUDGET_S, resolution=RESOLUTION,
                                            edge_free=edge_free)
            except planning.PlanningError:
                out.failures += 1
                continue
            out.times.append(time.perf_counter() - t0)
            out.checks.append(counter.calls)
        out.lengths.append(planning.path_length(path))
        t0 = time.perf_counter()
        short = planning.shortcut(path, checker.is_free, rng=seed, resolution=RESOLUTION,
                                  edge_free=edge_free)
        out.simplify_times.append(time.perf_counter() - t0)
        out.simplified.append(planning.path_length(short))
        out.paths += [path, short]
    return out


def run_ompl(runs: int, q_start, q_goal, is_free, step: float | None) -> Runs:
    from ompl import base as ob
    from ompl import geometric as og

    lim = robot.joint_limits()
    space = ob.RealVectorStateSpace(robot.N_JOINTS)
    bounds = ob.RealVectorBounds(robot.N_JOINTS)
    for i in range(robot.N_JOINTS):
        bounds.setLow(i, float(lim.q_min[i]))
        bounds.setHigh(i, float(lim.q_max[i]))
    space.setBounds(bounds)
    name = "OMPL RRTConnect " + (f"(range {step:g})" if step else "(default range)")
    out = Runs(name)
    for _ in range(runs):
        counter = CountingChecker(is_free)
        ss = og.SimpleSetup(space)
        ss.setStateValidityChecker(lambda s, f=counter: f(np.array([s[i] for i in range(7)])))
        si = ss.getSpaceInformation()
        si.setStateValidityCheckingResolution(RESOLUTION / space.getMaximumExtent())
        start, goal = space.allocState(), space.allocState()
        for i in range(robot.N_JOINTS):
            start[i], goal[i] = float(q_start[i]), float(q_goal[i])
        ss.setStartAndGoalStates(start, goal)
        planner = og.RRTConnect(si)
        if step:
            planner.setRange(step)
        ss.setPlanner(planner)
        t0 = time.perf_counter()
        solved = ss.solve(TIME_BUDGET_S)
        elapsed = time.perf_counter() - t0
        if solved != ob.PlannerStatus.EXACT_SOLUTION:
            out.failures += 1
            continue
        out.times.append(elapsed)
        out.checks.append(counter.calls)
        path = _ompl_path(ss.getSolutionPath())
        out.lengths.append(planning.path_length(path))
        t0 = time.perf_counter()
        ss.simplifySolution(10.0)
        out.simplify_times.append(time.perf_counter() - t0)
        simplified = _ompl_path(ss.getSolutionPath())
        out.simplified.append(planning.path_length(simplified))
        out.paths += [path, simplified]
    return out


def _ompl_path(path) -> list[np.ndarray]:
    return [np.array([path.getState(k)[i] for i in range(robot.N_JOINTS)])
            for k in range(path.getStateCount())]


def recheck(result: Runs, is_free_exact, resolution: float) -> None:
    """Count paths with an edge in collision when re-checked at ``resolution``."""
    for path in result.paths:
        if not all(planning.edge_is_free(a, b, is_free_exact, resolution)
                   for a, b in zip(path, path[1:], strict=False)):
            result.unsafe += 1


def _median(values, scale: float = 1.0) -> str:
    return f"{np.median(values) * scale:.3g}" if values else "-"


def print_table(results: list[Runs], runs: int, rechecked: bool) -> None:
    header = (f"{'planner':50s} {'solved':>7s} {'t med [ms]':>11s} {'checks':>8s} "
              f"{'len [rad]':>10s} {'simplified':>11s} {'simpl. [ms]':>12s} {'unsafe@1mm':>11s}")
    print(header)
    print("-" * len(header))
    for r in results:
        unsafe = f"{r.unsafe}/{len(r.paths)}" if rechecked else "-"
        print(f"{r.name:50s} {runs - r.failures:>3d}/{runs:<3d} {_median(r.times, 1e3):>11s} "
              f"{_median(r.checks):>8s} {_median(r.lengths):>10s} {_median(r.simplified):>11s} "
              f"{_median(r.simplify_times, 1e3):>12s} {unsafe:>11s}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--step", type=float, default=0.5, help="extension step [rad]")
    parser.add_argument("--no-recheck", action="store_true", help="skip the 1 mm re-check")
    add_record_option(parser)
    args = parser.parse_args()
    from ompl import util as ou

    ou.setLogLevel(ou.LOG_WARN)
    ou.RNG.setSeed(1)   # once, before OMPL draws anything: later calls are ignored

    with CollisionChecker() as checker, CollisionChecker(margin=0.0) as exact:
        for c in (checker, exact):
            c.add_box(WALL_CENTRE, WALL_SIZE)
        q_start = hand_down_configuration(START_POSITION, checker)
        q_goal = hand_down_configuration(GOAL_POSITION, checker)
        t0 = time.perf_counter()
        n = 2000
        for q in np.linspace(q_start, q_goal, n):
            checker.is_free(q)
        print(f"is_free: {(time.perf_counter() - t0) / n * 1e6:.0f} us per check "
              f"(along the straight start-goal line)")
        print(f"start {np.round(q_start, 3)}\ngoal  {np.round(q_goal, 3)}\n")
        results = [run_ours(args.runs, q_start, q_goal, checker, args.step, certified=False),
                   run_ours(args.runs, q_start, q_goal, checker, args.step, certified=True),
                   run_ompl(args.runs, q_start, q_goal, checker.is_free, args.step),
                   run_ompl(args.runs, q_start, q_goal, checker.is_free, None)]
        resolution_1mm = 0.001 / exact.max_point_speed()
        if not args.no_recheck:
            for r in results:
                recheck(r, exact.is_free, resolution_1mm)
    print(f"edge resolution {RESOLUTION} rad; re-check at {resolution_1mm:.2e} rad "
          f"(<= 1 mm of motion of any point), margin 0\n")
    print_table(results, args.runs, not args.no_recheck)
    print()
    ratios = time_ratios(results)
    for name, value in ratios.items():
        print(f"{name}: {value:.2f}")
    print("(simplified: pandalab shortcut(), 100 iterations; OMPL simplifySolution();\n"
          " planning = RRT-Connect and simplification)")
    if args.record:
        record("bench_planning", {"planners": [summary(r, args.runs, not args.no_recheck)
                                               for r in results], "ratios": ratios},
               options=vars(args), peers={"OMPL RRTConnect": "same is_free, step and resolution"})


def _planning_times(r: Runs) -> list[float]:
    """RRT-Connect plus simplification of each solved run [s]."""
    return [a + b for a, b in zip(r.times, r.simplify_times, strict=True)]


def time_ratios(results: list[Runs]) -> dict[str, float]:
    """Ratios of median times within this run: ours sampled, ours certified, OMPL (same step)."""
    sampled, certified, peer = results[0], results[1], results[2]
    if not (sampled.times and certified.times and peer.times):
        return {}
    med = np.median
    return {
        "RRT-Connect time, pandalab sampled / OMPL (same step; target <= 2)":
            float(med(sampled.times) / med(peer.times)),
        "RRT-Connect time, pandalab certified / OMPL (same step)":
            float(med(certified.times) / med(peer.times)),
        "planning time, pandalab sampled / certified (the speed-up)":
            float(med(_planning_times(sampled)) / med(_planning_times(certified))),
        "planning time, pandalab certified / OMPL (same step)":
            float(med(_planning_times(certified)) / med(_planning_times(peer))),
    }


def summary(r: Runs, runs: int, rechecked: bool) -> dict:
    """The row of print_table as figures (medians; None where there is no value)."""
    def med(values, scale=1.0):
        return float(np.median(values) * scale) if values else None

    return {"planner": r.name, "solved": f"{runs - r.failures}/{runs}",
            "time_ms": med(r.times, 1e3), "checks": med(r.checks), "length_rad": med(r.lengths),
            "simplified_rad": med(r.simplified), "simplify_ms": med(r.simplify_times, 1e3),
            "unsafe_at_1mm": f"{r.unsafe}/{len(r.paths)}" if rechecked else None}


if __name__ == "__main__":
    main()
