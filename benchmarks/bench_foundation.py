"""Speed of PandaSim stepping and of PandaModel queries, beside raw PyBullet.

The peer is the same work done with bare PyBullet calls on the stock
``pybullet_data`` Panda (no input checks, no friction motors, default solver
settings), measured in the same run: compare the ratios, machines here are noisy.

    python benchmarks/bench_foundation.py [--steps 5000] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

import numpy as np
import pybullet as p
import pybullet_data
from _record import add_record_option, record

from pandalab import kinematics, robot
from pandalab.dynamics import PandaModel
from pandalab.sim import GRASP_LINK, PandaSim


def per_call_us(fn: Callable[[], object], repeat: int) -> float:
    """Median over 5 batches of the time per call [us]."""
    batches = []
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(repeat):
            fn()
        batches.append((time.perf_counter() - start) / repeat * 1e6)
    return float(np.median(batches))


def sim_steps_per_second(steps: int, friction: str | None, holding: bool) -> float:
    with PandaSim(friction=friction) as sim, PandaModel() as model:
        if holding:
            sim.reset(robot.Q_READY, fingers=0.02)
            sim.add_object(sim.link_pose(GRASP_LINK)[:3, 3], 1.0)
            sim.close_gripper()
        start = time.perf_counter()
        for _ in range(steps):
            # A PD + gravity loop: what a torque-controlled experiment does every step.
            q, dq = sim.q, sim.dq
            sim.step(model.gravity(q) + 100.0 * (robot.Q_READY - q) - 10.0 * dq)
        return steps / (time.perf_counter() - start)


def raw_steps_per_second(steps: int) -> float:
    c = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setTimeStep(1e-3, physicsClientId=c)
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
        body = p.loadURDF("franka_panda/panda.urdf", useFixedBase=True, physicsClientId=c)
        arm = list(range(7))
        for j, qj in enumerate(robot.Q_READY):
            p.resetJointState(body, j, qj, physicsClientId=c)
        p.setJointMotorControlArray(body, arm, p.VELOCITY_CONTROL, forces=[0] * 7,
                                    physicsClientId=c)
        q_ready = robot.Q_READY
        start = time.perf_counter()
        for _ in range(steps):
            states = p.getJointStates(body, arm, physicsClientId=c)
            q = np.array([s[0] for s in states])
            dq = np.array([s[1] for s in states])
            g = p.calculateInverseDynamics(body, [*q.tolist(), 0.04, 0.04], [0.0] * 9,
                                           [0.0] * 9, physicsClientId=c)[:7]
            tau = np.array(g) + 100.0 * (q_ready - q) - 10.0 * dq
            p.setJointMotorControlArray(body, arm, p.TORQUE_CONTROL, forces=tau.tolist(),
                                        physicsClientId=c)
            p.stepSimulation(physicsClientId=c)
        return steps / (time.perf_counter() - start)
    finally:
        p.disconnect(physicsClientId=c)


def query_costs(repeat: int) -> list[tuple[str, float, float | None]]:
    """(query, pandalab us, raw PyBullet us or None)."""
    rng = np.random.default_rng(0)
    lim = robot.joint_limits()
    q = rng.uniform(lim.q_min + 0.1, lim.q_max - 0.1)
    dq = rng.uniform(-1, 1, 7)
    q9, dq9, zero9 = [*q.tolist(), 0.04, 0.04], [*dq.tolist(), 0, 0], [0.0] * 9
    with PandaModel() as model:
        body, c = model._body, model._client  # the same client, for a like-for-like peer
        rows = [
            ("mass_matrix", per_call_us(lambda: model.mass_matrix(q), repeat),
             per_call_us(lambda: p.calculateMassMatrix(body, q9, physicsClientId=c), repeat)),
            ("gravity", per_call_us(lambda: model.gravity(q), repeat),
             per_call_us(lambda: p.calculateInverseDynamics(body, q9, zero9, zero9,
                                                            physicsClientId=c), repeat)),
            ("inverse_dynamics", per_call_us(lambda: model.inverse_dynamics(q, dq, dq), repeat),
             per_call_us(lambda: p.calculateInverseDynamics(body, q9, dq9, dq9,
                                                            physicsClientId=c), repeat)),
            ("coriolis_vector", per_call_us(lambda: model.coriolis_vector(q, dq), repeat), None),
            ("coriolis (7x7 matrix)", per_call_us(lambda: model.coriolis(q, dq), repeat // 10),
             None),
            ("forward_dynamics", per_call_us(lambda: model.forward_dynamics(q, dq, dq), repeat),
             None),
        ]

    def raw_link_state():
        for j, qj in enumerate(q):
            p.resetJointState(body, j, qj, physicsClientId=c)
        return p.getLinkState(body, GRASP_LINK, computeForwardKinematics=True,
                              physicsClientId=c)

    c = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(robot.urdf_path()), useFixedBase=True, physicsClientId=c)
        rows += [
            ("kinematics.fk", per_call_us(lambda: kinematics.fk(q), repeat),
             per_call_us(raw_link_state, repeat)),
            ("kinematics.jacobian", per_call_us(lambda: kinematics.jacobian(q), repeat),
             per_call_us(lambda: p.calculateJacobian(body, GRASP_LINK, [0, 0, 0], q9, zero9,
                                                     zero9, physicsClientId=c), repeat)),
        ]
    finally:
        p.disconnect(physicsClientId=c)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--repeat", type=int, default=2000)
    parser.add_argument("--json", help="also write the figures to this file")
    add_record_option(parser)
    args = parser.parse_args()

    raw = raw_steps_per_second(args.steps)
    sims = {
        "no friction": sim_steps_per_second(args.steps, None, False),
        "dry friction": sim_steps_per_second(args.steps, "dry", False),
        "dry friction, holding a box": sim_steps_per_second(args.steps, "dry", True),
    }
    print(f"PandaSim steps per second under a PD + gravity loop ({args.steps} steps, dt 1 ms)")
    print(f"  {'case':32s} {'steps/s':>9s} {'x real time':>12s} {'/ raw PyBullet':>15s}")
    print(f"  {'raw PyBullet (peer)':32s} {raw:9.0f} {raw / 1000:12.1f} {1.0:15.2f}")
    for name, rate in sims.items():
        print(f"  {name:32s} {rate:9.0f} {rate / 1000:12.1f} {rate / raw:15.2f}")

    rows = query_costs(args.repeat)
    print("\nCost per query [us] (median of 5 batches)")
    print(f"  {'query':24s} {'pandalab':>9s} {'raw PyBullet':>13s} {'ratio':>7s}")
    for name, ours, peer in rows:
        peer_s = f"{peer:13.1f}" if peer else f"{'-':>13s}"
        ratio = f"{ours / peer:7.2f}" if peer else f"{'-':>7s}"
        print(f"  {name:24s} {ours:9.1f} {peer_s} {ratio}")

    figures = {"raw_steps_per_s": raw, "sim_steps_per_s": sims,
               "query_us": {n: {"pandalab": o, "pybullet": r} for n, o, r in rows}}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(figures, f, indent=2)
    if args.record:
        record("bench_foundation", figures, options=vars(args),
               peers={"raw PyBullet": f"pybullet {p.getAPIVersion()}, stock pybullet_data Panda"})


if __name__ == "__main__":
    main()
