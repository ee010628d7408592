"""Speed of PandaSim stepping and of PandaModel queries, beside bare Pinocchio and PyBullet.

The peers do the same work in the same run (compare the ratios, machines here
are noisy): stepping, bare PyBullet calls on the stock ``pybullet_data`` Panda
(no input checks, no friction motors, default solver settings); the model's
queries, bare Pinocchio calls on the same model (no input checks) and PyBullet's
own queries.

    python benchmarks/bench_foundation.py [--steps 5000] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

import numpy as np
import pinocchio as pin
import pybullet as p
import pybullet_data
from _record import add_record_option, record

from pandalab import kinematics, rigid_body, robot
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


def query_costs(repeat: int) -> list[tuple[str, float, float, float | None]]:
    """(query, pandalab us, bare Pinocchio us, raw PyBullet us or None).

    Pinocchio's column is the same answer from bare calls on the same model (no
    input checks): the array pandalab returns, e.g. the 4x4 pose for ``fk``.
    """
    rng = np.random.default_rng(0)
    lim = robot.joint_limits()
    q = rng.uniform(lim.q_min + 0.1, lim.q_max - 0.1)
    dq = rng.uniform(-1, 1, 7)
    q9, dq9, zero9 = [*q.tolist(), 0.04, 0.04], [*dq.tolist(), 0, 0], [0.0] * 9
    m = rigid_body.arm_model()
    d = m.createData()
    free = rigid_body.without_gravity(m)
    free_d, zero = free.createData(), np.zeros(7)
    grasp = rigid_body.frame_id(m, "grasp")
    world = pin.LOCAL_WORLD_ALIGNED

    def pin_fk():
        pin.forwardKinematics(m, d, q)
        return pin.updateFramePlacement(m, d, grasp).homogeneous

    def raw_link_state():
        for j, qj in enumerate(q):
            p.resetJointState(body, j, qj, physicsClientId=c)
        return p.getLinkState(body, GRASP_LINK, computeForwardKinematics=True,
                              physicsClientId=c)

    c = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(robot.urdf_path()), useFixedBase=True,
                          flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c)
        with PandaModel() as model:
            calls = [
                ("mass_matrix", lambda: model.mass_matrix(q), lambda: pin.crba(m, d, q),
                 lambda: p.calculateMassMatrix(body, q9, physicsClientId=c)),
                ("gravity", lambda: model.gravity(q),
                 lambda: pin.computeGeneralizedGravity(m, d, q),
                 lambda: p.calculateInverseDynamics(body, q9, zero9, zero9, physicsClientId=c)),
                ("inverse_dynamics", lambda: model.inverse_dynamics(q, dq, dq),
                 lambda: pin.rnea(m, d, q, dq, dq),
                 lambda: p.calculateInverseDynamics(body, q9, dq9, dq9, physicsClientId=c)),
                ("coriolis_vector", lambda: model.coriolis_vector(q, dq),
                 lambda: pin.rnea(free, free_d, q, dq, zero), None),
                ("coriolis (7x7 matrix)", lambda: model.coriolis(q, dq),
                 lambda: pin.computeCoriolisMatrix(m, d, q, dq), None),
                ("forward_dynamics", lambda: model.forward_dynamics(q, dq, dq),
                 lambda: pin.aba(m, d, q, dq, dq), None),
                ("kinematics.fk", lambda: kinematics.fk(q), pin_fk, raw_link_state),
                ("kinematics.jacobian", lambda: kinematics.jacobian(q),
                 lambda: pin.computeFrameJacobian(m, d, q, grasp, world),
                 lambda: p.calculateJacobian(body, GRASP_LINK, [0, 0, 0], q9, zero9, zero9,
                                             physicsClientId=c)),
            ]
            return [(name, per_call_us(ours, repeat), per_call_us(peer, repeat),
                     per_call_us(raw, repeat) if raw else None)
                    for name, ours, peer, raw in calls]
    finally:
        p.disconnect(physicsClientId=c)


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
    print("\nCost per query [us] (median of 5 batches); target: pandalab within 3x Pinocchio")
    print(f"  {'query':24s} {'pandalab':>9s} {'Pinocchio':>10s} {'ratio':>6s} "
          f"{'raw PyBullet':>13s}")
    for name, ours, peer, raw in rows:
        raw_s = f"{raw:13.1f}" if raw else f"{'-':>13s}"
        print(f"  {name:24s} {ours:9.2f} {peer:10.2f} {ours / peer:6.2f} {raw_s}")

    figures = {"raw_steps_per_s": raw, "sim_steps_per_s": sims,
               "query_us": {n: {"pandalab": o, "pinocchio": pe, "pybullet": r}
                            for n, o, pe, r in rows}}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(figures, f, indent=2)
    if args.record:
        record("bench_foundation", figures, options=vars(args),
               peers={"raw PyBullet": f"pybullet {p.getAPIVersion()}, stock pybullet_data Panda",
                      "Pinocchio": f"pin {pin.__version__}, bare calls on the same model"})


if __name__ == "__main__":
    main()
