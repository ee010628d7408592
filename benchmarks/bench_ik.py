"""Inverse kinematics of the Panda: ``kinematics.ik`` beside PyBullet, the Robotics Toolbox
and frankik.

Every solver gets the same targets: the grasp-frame poses of ``--n`` configurations
drawn uniformly inside the joint limits (so every target is reachable), with the
middle of the joint ranges as first guess or posture.  ``kinematics.ik`` runs in two
set-ups: without ``q0`` (the closed form of ``analytic_ik``, descents only where it
finds nothing) and with ``q0`` = the middle of the ranges (a descent from it first, as
a caller tracking a configuration gets).  A solve succeeds when the returned
configuration is within the joint limits and puts the grasp frame within 0.1 mm and
1 mrad of the target, measured with pandalab's forward kinematics (the modified-DH
chain, which a test matches to PyBullet's link frames).  Failed solves count as an
infinite error in the percentiles.  Solvers run in turn on each target, so that the
load of a shared machine falls on all of them alike; compare ratios.

Peers (``benchmarks/requirements-peers.txt``):

* PyBullet ``calculateInverseKinematics`` on the generated URDF (link 11 =
  ``panda_grasptarget``), in two set-ups:
  "limits + null space": target quaternion, lower/upper limits, joint ranges and rest
  pose (the middle of the ranges), 1000 iterations, residual threshold 1e-8 (the
  set-up of its documentation, the only one that knows the limits);
  "iterated + restarts": no null space (which, as measured, pulls millimetres off
  the target), joint damping 1e-3, re-called from its own answer up to 5 times until
  its link state is within 1e-5 m / 1e-4 rad, restarted from random configurations
  (up to 50 times, as ``ik``) while the answer is off target or outside the limits.
* Robotics Toolbox for Python, ``rtb.models.Panda().ik_LM`` (C++ Levenberg-Marquardt,
  Chan's damping, its defaults of 30 iterations x 100 searches, limits enforced) on the
  ``panda_hand`` frame: its Panda has no grasp frame, so it is given our hand pose
  of the target configuration (frames checked to agree first), in three set-ups of the
  tolerance on its E = e^T e / 2: 5e-9, which is what our tolerances 1e-5 m and
  1e-4 rad give; 1e-12; and its default (1e-6), which leaves many solves outside
  0.1 mm.
* frankik 1.0.1, ``FrankaKinematics(RobotType.PANDA).inverse`` (C++, the analytical
  solver of He and Liu with q7 sampled): ``global_solution=True`` (all branches at each
  sample, the one nearest q0 kept), ``q7_sample_interval=360`` (degrees) and
  ``q7_sample_size=60``, so that the samples cover joint 7's whole range; the second
  set-up keeps its default sampling (an interval of 40 degrees), which finds about
  half the targets.  Its ``ik`` takes the flange pose (checked first), so it is given
  our grasp pose with the flange-to-grasp transform as ``tcp_offset``.

    python benchmarks/bench_ik.py [--n 1000] [--seed 0] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

import numpy as np
import pybullet as p
from _record import add_record_option, record
from scipy.spatial.transform import Rotation

from pandalab import kinematics, robot
from pandalab.errors import IKError

LIMITS = robot.joint_limits()
GRASP_LINK = 11                       # panda_grasptarget in the URDF
TOL_POSITION, TOL_ORIENTATION = 1e-4, 1e-3     # success: 0.1 mm and 1 mrad
LIMIT_ROUNDING = 1e-9                 # what kinematics accepts at the limits [rad]

Solver = Callable[[int], "np.ndarray | None"]     # target index -> q (7,) or None


def fk_any(q: np.ndarray) -> np.ndarray:
    """Grasp pose of any q, also outside the limits (the peers may return such q)."""
    T = np.eye(4)
    theta = kinematics.MDH_TABLE[:, 3] + np.r_[q, np.zeros(3)]
    for (a, d, alpha, _), th in zip(kinematics.MDH_TABLE, theta, strict=True):
        T = T @ kinematics.mdh_transform(a, alpha, d, th)
    return T


def within_limits(q: np.ndarray) -> bool:
    return bool(np.all(q >= LIMITS.q_min - LIMIT_ROUNDING)
                and np.all(q <= LIMITS.q_max + LIMIT_ROUNDING))


class Targets:
    """Reachable grasp poses T (n, 4, 4), with the hand poses of the same configurations."""

    def __init__(self, n: int, seed: int):
        self.q_true = np.random.default_rng(seed).uniform(LIMITS.q_min, LIMITS.q_max, (n, 7))
        self.T = np.array([kinematics.fk(q) for q in self.q_true])
        self.T_hand = np.array([kinematics.fk(q, "hand") for q in self.q_true])
        self.quat = Rotation.from_matrix(self.T[:, :3, :3]).as_quat()   # PyBullet: x, y, z, w


def pandalab_solver(targets: Targets, q0: np.ndarray | None = None) -> Solver:
    def solve(i: int):
        try:
            return kinematics.ik(targets.T[i], q0)
        except IKError:
            return None
    return solve


class PyBulletIK:
    """The two PyBullet set-ups of the module docstring, in one DIRECT client."""

    def __init__(self, targets: Targets, seed: int):
        self.targets, self.rng = targets, np.random.default_rng(seed)
        self.client = p.connect(p.DIRECT)
        self.body = p.loadURDF(str(robot.urdf_path()), useFixedBase=True,
                               physicsClientId=self.client)
        # Its IK works on all 9 movable joints: the arm and the two fingers.
        self.lower = [*LIMITS.q_min, 0.0, 0.0]
        self.upper = [*LIMITS.q_max, robot.FINGER_OPENING_MAX, robot.FINGER_OPENING_MAX]
        self.ranges = [u - lo for lo, u in zip(self.lower, self.upper, strict=True)]
        self.rest = [*kinematics.Q_MIDDLE, 0.02, 0.02]

    def close(self):
        p.disconnect(physicsClientId=self.client)

    def _set(self, q) -> None:
        for j, qj in enumerate(q[:7]):
            p.resetJointState(self.body, j, float(qj), physicsClientId=self.client)

    def _call(self, i: int, **options) -> np.ndarray:
        # Lists, not arrays: numpy arguments can crash pybullet (FIELD-NOTES).
        q = p.calculateInverseKinematics(
            self.body, GRASP_LINK, self.targets.T[i, :3, 3].tolist(),
            self.targets.quat[i].tolist(), physicsClientId=self.client, **options)
        return np.array(q[:7])            # it returns 9 values: the fingers last

    def limits_null_space(self, i: int) -> np.ndarray:
        self._set(kinematics.Q_MIDDLE)
        return self._call(i, lowerLimits=self.lower, upperLimits=self.upper,
                          jointRanges=self.ranges, restPoses=self.rest,
                          maxNumIterations=1000, residualThreshold=1e-8)

    def _on_target(self, i: int) -> bool:
        """Its own check, on its link state (single precision, ~3e-8 m)."""
        pos, quat = p.getLinkState(self.body, GRASP_LINK, computeForwardKinematics=True,
                                   physicsClientId=self.client)[4:6]
        R = np.reshape(p.getMatrixFromQuaternion(quat), (3, 3))
        T = self.targets.T[i]
        return bool(np.linalg.norm(np.array(pos) - T[:3, 3]) < 1e-5
                    and np.linalg.norm(kinematics.rotation_vector(R @ T[:3, :3].T)) < 1e-4)

    def iterated_restarts(self, i: int, max_restarts: int = 50, calls: int = 5) -> np.ndarray:
        q = np.array(kinematics.Q_MIDDLE)
        for attempt in range(max_restarts + 1):
            if attempt > 0:
                q = self.rng.uniform(LIMITS.q_min, LIMITS.q_max)
            self._set(q)
            for _ in range(calls):
                q = self._call(i, jointDamping=[1e-3] * 9, maxNumIterations=100,
                               residualThreshold=1e-8)
                self._set(q)
                if self._on_target(i):
                    break
            if self._on_target(i) and within_limits(q):
                return q
        return q


def rtb_solvers(targets: Targets) -> dict[str, Solver] | str:
    """``ik_LM`` of rtb's Panda on the hand frame in three set-ups, or why unavailable."""
    try:
        import roboticstoolbox as rtb
    except ImportError as exc:
        return f"roboticstoolbox not importable ({exc})"
    panda = rtb.models.Panda()
    check = targets.q_true[:5]
    mismatch = max(np.abs(panda.fkine(q, end="panda_hand").A - kinematics.fk(q, "hand")).max()
                   for q in check)
    print(f"rtb panda_hand vs pandalab hand frame at {len(check)} configurations: "
          f"max |dT| = {mismatch:.1e}")
    if mismatch > 1e-9:
        return f"rtb's panda_hand frame differs from ours by {mismatch:.2e}"
    q0 = np.array(kinematics.Q_MIDDLE)       # writable: rtb's bindings refuse read-only

    def solver(**tolerance) -> Solver:
        def solve(i: int):
            return np.array(panda.ik_LM(targets.T_hand[i], end="panda_hand", q0=q0,
                                        joint_limits=True, **tolerance).q)
        return solve
    return {"rtb Panda.ik_LM (C++), tol 5e-9": solver(tol=5e-9),
            "rtb Panda.ik_LM (C++), tol 1e-12": solver(tol=1e-12),
            "rtb Panda.ik_LM (C++), default tol": solver()}


def frankik_solvers(targets: Targets) -> dict[str, Solver] | str:
    """frankik's ``inverse`` on the flange pose, in two set-ups, or why unavailable."""
    try:
        import frankik
    except ImportError as exc:
        return f"frankik not importable ({exc})"
    check = targets.q_true[:5]
    # frankik.ik takes the flange pose (its fk returns a frame 0.1034 m beyond the hand).
    miss = max(np.nanmin(np.abs(frankik.ik_full(kinematics.fk(q, "flange"), q, q[6]) - q)
                         .max(axis=1)) for q in check)
    print(f"frankik ik_full of our flange pose at {len(check)} configurations: "
          f"max |q - q_true| = {miss:.1e}")
    if not miss < 1e-9:
        return f"frankik's ik does not invert our flange frame ({miss:.2e})"
    T_flange_grasp = np.linalg.inv(kinematics.fk(check[0], "flange")) @ kinematics.fk(check[0])
    panda = frankik.FrankaKinematics(robot_type=frankik.RobotType.PANDA)
    q0 = np.array(kinematics.Q_MIDDLE)

    def solver(**sampling) -> Solver:
        def solve(i: int):
            return panda.inverse(targets.T[i], q0=q0, tcp_offset=T_flange_grasp,
                                 global_solution=True, **sampling)
        return solve
    return {"frankik (C++), q7 over 360 deg": solver(q7_sample_interval=360,
                                                     q7_sample_size=60),
            "frankik (C++), its q7 defaults": solver()}


def pose_errors(q: np.ndarray | None, T: np.ndarray) -> tuple[float, float]:
    """Position [m] and orientation [rad] error; infinite for a failed solve."""
    if q is None:
        return np.inf, np.inf
    e = kinematics.pose_error(fk_any(q), T)
    return float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))


def percentile(x: np.ndarray, q: float) -> float:
    """``np.percentile``, inf where it falls between two failed (infinite) solves."""
    with np.errstate(invalid="ignore"):          # inf - inf in the interpolation
        value = float(np.percentile(x, q))
    return np.inf if np.isnan(value) else value


def summarize(qs: list, times: list[float], targets: Targets) -> dict:
    errors = np.array([pose_errors(q, T) for q, T in zip(qs, targets.T, strict=True)])
    inside = np.array([q is not None and within_limits(q) for q in qs])
    success = inside & (errors[:, 0] <= TOL_POSITION) & (errors[:, 1] <= TOL_ORIENTATION)
    position, orientation = errors.T * 1e3                  # [mm], [mrad]
    return {"success": float(success.mean()), "within_limits": float(inside.mean()),
            "position_mm": [float(np.median(position)), percentile(position, 95)],
            "orientation_mrad": [float(np.median(orientation)),
                                 percentile(orientation, 95)],
            "time_ms": [float(np.median(times) * 1e3), float(np.percentile(times, 95) * 1e3)]}


def print_table(results: dict[str, dict], n: int) -> None:
    print(f"\n{n} reachable poses; success = within limits, <= 0.1 mm and <= 1 mrad")
    header = (f"{'solver':38s} {'success':>8s} {'in lim.':>8s} {'pos. err [mm]':>18s} "
              f"{'orient. err [mrad]':>19s} {'time [ms]':>16s}")
    print(header)
    print(f"{'':38s} {'':8s} {'':8s} {'median':>9s}{'95th':>9s} {'median':>10s}{'95th':>9s} "
          f"{'median':>8s}{'95th':>8s}")
    print("-" * len(header))
    for name, r in results.items():
        print(f"{name:38s} {r['success']:8.1%} {r['within_limits']:8.1%} "
              f"{r['position_mm'][0]:9.2e}{r['position_mm'][1]:9.2e} "
              f"{r['orientation_mrad'][0]:10.2e}{r['orientation_mrad'][1]:9.2e} "
              f"{r['time_ms'][0]:8.3f}{r['time_ms'][1]:8.2f}")


def run(solvers: dict[str, Solver], n: int, targets: Targets) -> dict[str, dict]:
    qs = {name: [] for name in solvers}
    times = {name: [] for name in solvers}
    for i in range(n):
        for name, solve in solvers.items():
            start = time.perf_counter()
            q = solve(i)
            times[name].append(time.perf_counter() - start)
            qs[name].append(q)
    return {name: summarize(qs[name], times[name], targets) for name in solvers}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1000, help="number of target poses")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", help="also write the results to this file")
    add_record_option(parser)
    args = parser.parse_args()

    targets = Targets(args.n, args.seed)
    bullet = PyBulletIK(targets, args.seed + 1)
    solvers: dict[str, Solver] = {
        "pandalab kinematics.ik": pandalab_solver(targets),
        "pandalab kinematics.ik, q0 = middle": pandalab_solver(
            targets, np.array(kinematics.Q_MIDDLE)),
        "pybullet, limits + null space": bullet.limits_null_space,
        "pybullet, iterated + restarts": bullet.iterated_restarts,
    }
    for peer, found in (("the Robotics Toolbox", rtb_solvers(targets)),
                        ("frankik", frankik_solvers(targets))):
        if isinstance(found, str):
            print(f"skipping {peer}: {found}")
        else:
            solvers |= found
    try:
        results = run(solvers, args.n, targets)
    finally:
        bullet.close()
    print_table(results, args.n)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"n": args.n, "seed": args.seed, "results": results}, f, indent=2)
    if args.record:
        record("bench_ik", {"results": results}, options=vars(args), peers={
            "pybullet calculateInverseKinematics": "two set-ups (see the script)",
            "Robotics Toolbox Panda.ik_LM": "C++ Levenberg-Marquardt, three tolerances, "
                                            "when installed",
            "frankik FrankaKinematics.inverse": "C++ analytical (He and Liu), q7 sampled, "
                                                "two samplings, when installed"})


if __name__ == "__main__":
    main()
