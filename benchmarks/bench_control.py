"""The adaptive payload controller against the control chapter's targets (issue 5).

All runs track one trajectory from the planning chapter's scene: the arm lifts
the box it grasped at (0.5, 0.3, 0.05) straight up 10 cm (the chapter's approach
segment, reversed) and carries it back over the wall to the start above
(0.5, -0.2), planned with RRT-Connect and shortcut (seed 0) and timed by
``trajectory.time_parameterize``; then it holds the end. The payload is
``PandaSim.set_payload``, the point mass the regressor assumes.

(a) m-hat within 5 % of the truth: the time it enters the band and stays in it,
    and the final error, for 0.5, 1, 2, 3 kg; with the true state, and with
    1 mrad encoder noise and a JointFilter that predicts with the estimated
    payload (``JointFilter.predict(tau, m_hat)``), at gamma = 5 and sigma_acc = 2
    (and, to show why, at the noise-free gamma = 20).
(b) RMS tracking error at 2 kg: computed torque with the nominal model and with
    the true payload, and the adaptive law; the ratio nominal / adaptive.
(c) V(t) = 1/2 s'Ms + (m-hat - m)^2 / (2 gamma): its largest increase in one step
    relative to V(0), at dt = 1 ms and 0.5 ms. In continuous time dV/dt = -s'K_D s;
    the law holds its torque over a step, which adds O(dt^2) per step.
(d) Cost of one controller step (median over many timed calls, in the thread's CPU
    time and in wall-clock time) beside the model's share done bare: the six
    Pinocchio inverse-dynamics calls an adaptive step makes, without input checks.
    On two shared cores the wall clock also counts the time spent waiting for a core.
    Then the learned model's refresh in ``control.CachedModel`` (M-hat, Gamma-hat and
    G-hat at a new configuration): LearnedModel's numpy evaluation against the same
    terms through the networks' torch methods.

Gains: the adaptive law runs with the inertia-scaled damping K_D(q) = 30/s * M-hat(q)
(the class default since 93fbc75; passed explicitly here, as is gamma, so the
figures do not move with the defaults). A constant diagonal K_D = (60, 60, 60, 60,
15, 15, 5), the earlier default, is unstable on this path: near q2 = 0.24 rad the
axes of joints 1 and 3 nearly line up, their counter-rotation has little inertia,
and dt * max eig(M^-1 K_D) reaches 2.2 (a damping torque held over a step is
unstable above 2); the script prints that figure.

Threads: torch runs on one (two shared cores).

    python benchmarks/bench_control.py [--number 20] [--repeat 200] [--learned DIR]
                                       [--json out.json]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import time

import numpy as np
import pinocchio as pin
import torch
from _record import add_record_option, record

from pandalab import control, kinematics, planning, rigid_body, robot, trajectory
from pandalab.collision import CollisionChecker
from pandalab.dynamics import PandaModel
from pandalab.errors import CheckpointError
from pandalab.estimation import JointFilter
from pandalab.learning import networks
from pandalab.sim import PandaSim
from pandalab.task import hand_down

WALL_CENTRE, WALL_SIZE = (0.5, 0.05, 0.15), (0.3, 0.04, 0.3)     # the planning chapter's [m]
DAMPING = 30.0                              # kappa of K_D(q) = kappa M-hat(q) [1/s]
K_D_CONSTANT = (60.0, 60.0, 60.0, 60.0, 15.0, 15.0, 5.0)         # [N m s/rad], for its margin
GAMMA = 20.0                                                     # adaptation gain, true state
SIGMA_Q = 1e-3                                                   # encoder noise [rad]
GAMMA_NOISY, SIGMA_ACC = 5.0, 2.0       # with noise: slower adaptation averages it [rad/s^2]
HOLD = 1.0                                                       # held after the motion [s]
MASSES = (0.5, 1.0, 2.0, 3.0)


def carry_trajectory() -> trajectory.JointTrajectory:
    """Lift from the grasp and carry back over the wall (see the module docstring)."""
    with CollisionChecker(margin=0.01) as checker:
        checker.add_box(WALL_CENTRE, WALL_SIZE)
        q_start = kinematics.ik(hand_down([0.5, -0.2, 0.15]), robot.Q_READY)
        q_above = kinematics.ik(hand_down([0.5, 0.3, 0.15]), robot.Q_READY)
        lift = trajectory.cartesian_segment(q_above, hand_down([0.5, 0.3, 0.05]))[::-1]
        back = planning.shortcut(planning.rrt_connect(q_above, q_start, checker.is_free, rng=0),
                                 checker.is_free, rng=0)
    return trajectory.time_parameterize(np.vstack([lift, back[1:]]))


def adaptive(model, dt: float = 1e-3, **kw) -> control.AdaptiveController:
    return control.AdaptiveController(model, dt, damping=kw.pop("damping", DAMPING),
                                      gamma=kw.pop("gamma", GAMMA), **kw)


def track(traj, controller, mass: float, *, dt: float = 1e-3, truth=None, filtered=False,
          sigma_acc: float = SIGMA_ACC, seed: int = 1, model=None) -> control.RunLog:
    """One run from the trajectory's start, the point mass ``mass`` in the hand."""
    noise = SIGMA_Q if filtered else 0.0
    with PandaSim(table=False, dt=dt, joint_noise_std=noise, seed=seed) as sim:
        sim.set_payload(mass)
        sim.reset(traj.waypoints[0])
        jf = None
        if filtered:
            jf = JointFilter(dt, SIGMA_Q, model=model, sigma_acc=sigma_acc,
                             q0=traj.waypoints[0])   # run() gives it the payload estimate
        return control.run(sim, controller, traj, duration=traj.duration + HOLD,
                           joint_filter=jf, truth=truth, true_mass=mass)


def time_in_band(t: np.ndarray, m_hat: np.ndarray, mass: float, band: float = 0.05) -> float:
    """First time after which |m_hat - m| <= band * m for the rest of the run (inf: never)."""
    outside = np.flatnonzero(np.abs(m_hat - mass) > band * mass)
    if len(outside) == 0:
        return float(t[0])
    return float(t[outside[-1] + 1]) if outside[-1] + 1 < len(t) else float("inf")


def damping_margin(traj, K) -> float:
    """Largest dt * eig(M^-1 K) along the path (dt = 1 ms): above 2 the damping is unstable."""
    qs = traj.sample_many(np.linspace(0.0, traj.duration, 200))[0]
    K = control.as_gain(K, "K_D")
    with PandaModel() as model:
        return max(1e-3 * np.linalg.eigvals(np.linalg.solve(model.mass_matrix(q), K)).real.max()
                   for q in qs)


# --------------------------------------------------------------------------- (a)
def convergence(traj, model) -> list[dict]:
    cases = {f"true state, gamma {GAMMA:g}": (GAMMA, {}),
             f"filter, gamma {GAMMA_NOISY:g}, s_a {SIGMA_ACC:g}": (
                 GAMMA_NOISY, dict(filtered=True, sigma_acc=SIGMA_ACC)),
             f"filter, gamma {GAMMA:g}, s_a {SIGMA_ACC:g}": (
                 GAMMA, dict(filtered=True, sigma_acc=SIGMA_ACC))}
    rows = []
    for mass in MASSES:
        row = {"mass": mass}
        for key, (gamma, options) in cases.items():
            log = track(traj, adaptive(model, gamma=gamma), mass, model=model, **options)
            row[key] = {"t_in_5pct": time_in_band(log.t, log.m_hat, mass),
                        "final_err_pct": 100 * abs(log.m_hat[-1] - mass) / mass,
                        "rms_mrad": 1e3 * log.tracking_rms()}
        rows.append(row)
    return rows


# --------------------------------------------------------------------------- (b)
def tracking(traj, model, mass: float = 2.0) -> dict:
    with PandaModel(payload_mass=mass) as truth:
        return {"computed torque, nominal model": track(traj, control.ComputedTorque(model),
                                                        mass).tracking_rms(),
                "computed torque, true payload": track(traj, control.ComputedTorque(truth),
                                                       mass).tracking_rms(),
                "adaptive": track(traj, adaptive(model), mass).tracking_rms()}


# --------------------------------------------------------------------------- (c)
def lyapunov(traj, model, mass: float = 2.0) -> dict:
    out = {}
    with PandaModel(payload_mass=mass) as truth:
        for dt in (1e-3, 5e-4):
            log = track(traj, adaptive(model, dt), mass, dt=dt, truth=truth)
            dV = np.diff(log.V)
            out[dt] = {"max_increase_rel": float(dV.max() / log.V[0]),
                       "steps_increasing": int((dV > 0).sum()), "steps": len(dV),
                       "V_end_rel": float(log.V[-1] / log.V[0])}
    return out


# --------------------------------------------------------------------------- (d)
def interleaved_us(fns: list, number: int, repeat: int) -> tuple[np.ndarray, np.ndarray]:
    """Time per call [us] of each fn, CPU time of this thread and wall clock, each of
    shape (repeat, len(fns)). The candidates take turns, so a busy neighbour on the
    shared cores slows them alike; the thread's CPU time leaves out the time spent
    waiting for a core, which the wall clock counts."""
    cpu, wall = np.empty((repeat, len(fns))), np.empty((repeat, len(fns)))
    for r in range(repeat):
        for i, fn in enumerate(fns):
            w0, c0 = time.perf_counter(), time.thread_time()
            for _ in range(number):
                fn()
            cpu[r, i] = 1e6 * (time.thread_time() - c0) / number
            wall[r, i] = 1e6 * (time.perf_counter() - w0) / number
    return cpu, wall


def learned_model(directory: str | None) -> tuple[networks.LearnedModel, str]:
    """The shipped networks, or untrained ones of the default size (the cost per call
    does not depend on the weights) when there are no checkpoints."""
    from pandalab.learning import pretrained

    try:
        return pretrained.load(directory or pretrained.DATA_DIR), "pretrained.load()"
    except CheckpointError:
        torch.manual_seed(0)
        return (networks.LearnedModel(networks.GravityNet(), networks.MassNet()),
                "untrained, default size (no checkpoints)")


def refresh_costs(traj, learned, number: int, repeat: int) -> dict[str, float]:
    """Median CPU time [us] of one CachedModel refresh, numpy and torch, along the path."""
    qs = traj.sample_many(np.linspace(0.2, traj.duration - 0.2, 64))[0]
    arrays = itertools.cycle(list(qs))
    tensors = itertools.cycle([torch.as_tensor(q, dtype=networks.DTYPE)[None] for q in qs])

    def numpy_refresh():
        q = next(arrays)
        return learned.mass_and_christoffel(q), learned.gravity(q)

    def torch_refresh():   # what LearnedModel ran before its numpy path
        q = next(tensors)
        with torch.no_grad():
            M, dM = learned.mass_net.mass_and_jacobian(q)
            return (M[0].numpy(), networks._christoffel(dM)[0].numpy(),
                    learned.gravity_net(q)[0].numpy())
    numpy_refresh(), torch_refresh()   # warm up
    cpu, _ = interleaved_us([numpy_refresh, torch_refresh], number, repeat)
    return {"numpy": float(np.median(cpu[:, 0])), "torch": float(np.median(cpu[:, 1]))}


def step_costs(traj, model, number: int, repeat: int,
               learned_dir: str | None = None) -> list[tuple[str, float, float, float]]:
    t = np.linspace(0.2, traj.duration - 0.2, 64)
    q_d, dq_d, ddq_d = traj.sample_many(t)
    q = q_d + 1e-3
    dq = dq_d + 1e-2
    states = [(q[k], dq[k], q_d[k], dq_d[k], ddq_d[k]) for k in range(len(t))]

    def stepper(ctrl):
        it = iter(range(10**9))

        def call():
            ctrl.command(*states[next(it) % len(states)])
        return call

    kinematic = adaptive(model)
    kinematic._terms = kinematic._model_and_kinematic_terms   # two calls, inputs checked twice
    learned, learned_name = learned_model(learned_dir)
    arm = rigid_body.arm_model()
    peer_models = [(m, m.createData()) for m in (
        arm, rigid_body.without_gravity(arm), rigid_body.point_mass_only(arm),
        rigid_body.without_gravity(rigid_body.point_mass_only(arm)))]
    zero = np.zeros(7)

    def raw_calls():   # what the adaptive step asks of Pinocchio: 6 bare RNEA calls
        for m, d in peer_models[:2] * 2 + peer_models[2:]:
            pin.rnea(m, d, q[0], dq[0], zero)
    rows = [
        ("AdaptiveController, PandaModel.adaptive_terms", stepper(adaptive(model))),
        ("AdaptiveController, reference_torque + point_mass_regressor", stepper(kinematic)),
        ("ComputedTorque, PandaModel", stepper(control.ComputedTorque(model))),
        (f"AdaptiveController, LearnedModel: {learned_name}", stepper(adaptive(learned))),
        ("peer: 6 bare Pinocchio RNEA calls (the model's share)", raw_calls),
    ]
    for _, fn in rows:   # warm up
        fn()
    cpu, wall = interleaved_us([fn for _, fn in rows], number, repeat)
    return [(name, float(np.median(cpu[:, i])), float(np.percentile(cpu[:, i], 10)),
             float(np.median(wall[:, i]))) for i, (name, _) in enumerate(rows)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--number", type=int, default=20, help="calls per timing")
    parser.add_argument("--repeat", type=int, default=200, help="timings per cost")
    parser.add_argument("--learned", help="checkpoint folder (default: the shipped one)")
    parser.add_argument("--json", help="also write the figures to this file")
    add_record_option(parser)
    args = parser.parse_args()
    torch.set_num_threads(1)
    start = time.perf_counter()

    traj = carry_trajectory()
    print(f"trajectory: lift + planned carry, {traj.duration:.2f} s, then {HOLD:.1f} s held")
    print(f"dt * max eig(M^-1 K_D) on the path for K_D = diag{K_D_CONSTANT}: "
          f"{damping_margin(traj, K_D_CONSTANT):.2f} (unstable above 2); for "
          f"K_D = {DAMPING:g} M-hat(q): {1e-3 * DAMPING:.2f}\n")
    figures: dict = {"duration_s": traj.duration}
    with PandaModel() as model:
        rows = convergence(traj, model)
        print("(a) m-hat within 5 % (target: within 2 s, 0.5 to 3 kg), from m-hat = 0: "
              "the time it enters the band for good, and the final error")
        cases = [k for k in rows[0] if k != "mass"]
        print(f"  {'mass':>5s}" + "".join(f"  {c:>26s}" for c in cases))
        for r in rows:
            print(f"  {r['mass']:5.1f}" + "".join(
                f"  {r[c]['t_in_5pct']:13.3f} s {r[c]['final_err_pct']:8.2f} %" for c in cases))
        print(f"  (filters: {1e3 * SIGMA_Q:.0f} mrad encoder noise, JointFilter predicting with "
              "the payload estimate)")
        figures["convergence"] = rows

        rms = tracking(traj, model)
        nominal, ours = rms["computed torque, nominal model"], rms["adaptive"]
        print("\n(b) RMS tracking error at 2 kg (target: nominal / adaptive >= 5)")
        for name, value in rms.items():
            print(f"  {name:32s} {1e3 * value:8.3f} mrad")
        print(f"  ratio nominal / adaptive: {nominal / ours:.1f}x; adaptive / true-payload "
              f"computed torque: {ours / rms['computed torque, true payload']:.2f}")
        figures["tracking_rms_rad"] = rms

        lyap = lyapunov(traj, model)
        print("\n(c) V(t): largest one-step increase relative to V(0) (target: "
              "non-increasing within the discretisation)")
        for dt, r in lyap.items():
            print(f"  dt = {1e3 * dt:.1f} ms: {r['max_increase_rel']:.2e} "
                  f"({r['steps_increasing']} of {r['steps']} steps increase; "
                  f"V(end)/V(0) = {r['V_end_rel']:.1e})")
        ratio = lyap[1e-3]["max_increase_rel"] / lyap[5e-4]["max_increase_rel"]
        print(f"  halving dt divides it by {ratio:.1f} (O(dt^2): 4)")
        figures["lyapunov"] = {str(k): v for k, v in lyap.items()}

        costs = step_costs(traj, model, args.number, args.repeat, args.learned)
        peer = costs[-1][1]
        print(f"\n(d) one controller step [us] (target: <= 100 us with PandaModel): the "
              f"thread's CPU time, median and 10th percentile of {args.repeat} timings of "
              f"{args.number} calls, and the wall-clock median; load average "
              f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
        print(f"  {'':72s} {'CPU':>8s} {'(p10)':>9s} {'wall':>8s} {'CPU / peer':>11s}")
        for name, med, p10, wall in costs:
            print(f"  {name:72s} {med:8.1f} ({p10:7.1f}) {wall:8.1f} {med / peer:10.2f}x")
        figures["step_us"] = {name: {"cpu_median": med, "cpu_p10": p10, "wall_median": wall}
                              for name, med, p10, wall in costs}
        learned, learned_name = learned_model(args.learned)
        refresh = refresh_costs(traj, learned, args.number, args.repeat)
        print(f"  CachedModel refresh, LearnedModel ({learned_name}), CPU median: numpy "
              f"{refresh['numpy']:.1f} us, torch {refresh['torch']:.1f} us; torch / numpy: "
              f"{refresh['torch'] / refresh['numpy']:.1f}x")
        figures["refresh_us"] = refresh
    print(f"\nbenchmark ran in {time.perf_counter() - start:.0f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(figures, f, indent=2)
    if args.record:
        record("bench_control", figures, options=vars(args), peers={
            "computed torque": "the same carry with the nominal and the true-payload model",
            "raw inverse dynamics": "the step cost beside the bare PyBullet calls it makes"})


if __name__ == "__main__":
    main()
