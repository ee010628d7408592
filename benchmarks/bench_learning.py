"""Learned gravity and mass matrix against the true model and the least-squares baseline.

Stand-in data until ``pandalab.learning.experiments`` lands: configurations uniform
in the joint limits, labels from :class:`~pandalab.dynamics.PandaModel` plus noise
(0.01 N m on torques; 1 % of sqrt(M_ii M_jj) on each mass-matrix entry). Network
and least squares see the SAME samples; errors are on 1000 held-out configurations.

Gravity error measures: "pooled" is RMS(G-hat - G) over all joints and samples
divided by RMS(G) over the same (the target: <= 1 %); "per joint" is the same
ratio per joint for joints 2..7 (joint 7's G has an RMS of 0.02 N m, twice the
label noise); joint 1 carries no gravity (vertical axis) and is given in N m.

Threads: one by default. These networks are small (a 1600 x 64 matmul per
layer): with two torch threads a training step was no faster on an idle machine
and 2 to 8 times slower while another process kept the second core busy, which
left the same 55 s budget with a gravity error of 2.3 % instead of 0.5 %.

    python benchmarks/bench_learning.py [--budget 55] [--threads 1] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from pandalab import robot
from pandalab.dynamics import PandaModel
from pandalab.learning import least_squares as ls
from pandalab.learning import networks as nw
from pandalab.learning.data import GravityDataset, MassDataset

TORQUE_NOISE = 0.01      # [N m]
MASS_NOISE = 0.01        # relative to sqrt(M_ii M_jj)
SPRING = np.array([0.0, 3.0, 0.0, 2.0, 0.0, 0.0, 0.0])   # unmodelled springs [N m/rad]
SPRING_REST = np.array([0.0, 0.0, 0.0, -1.5, 0.0, 0.0, 0.0])  # their rest angles [rad]


def configurations(rng: np.random.Generator, n: int) -> np.ndarray:
    lim = robot.joint_limits()
    return rng.uniform(lim.q_min, lim.q_max, size=(n, robot.N_JOINTS))


def true_values(model: PandaModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return (np.array([model.gravity(qi) for qi in q]),
            np.array([model.mass_matrix(qi) for qi in q]))


def gravity_errors(G_hat: np.ndarray, G: np.ndarray) -> dict:
    err = G_hat - G
    per_joint = np.sqrt(np.mean(err**2, axis=0)) / np.sqrt(np.mean(G**2, axis=0)).clip(1e-12)
    return {"pooled_pct": 100 * float(np.sqrt(np.mean(err**2) / np.mean(G**2))),
            "per_joint_pct": (100 * per_joint[1:]).round(2).tolist(),
            "joint1_abs_Nm": float(np.sqrt(np.mean(err[:, 0] ** 2)))}


def net_gravity(net: nw.GravityNet, q: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return net(torch.as_tensor(q, dtype=nw.DTYPE)).numpy()


def timed(fn):
    """(result, wall [s], process CPU [s])."""
    wall, cpu = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - wall, time.process_time() - cpu


def gravity_rows(q, G, q_test, G_test, budget, label="", extra=None, extra_test=None,
                 structures=("potential",)):
    """One LS row and one row per network structure on the same samples."""
    rng = np.random.default_rng(1)
    tau = G + TORQUE_NOISE * rng.standard_normal(G.shape)
    target = G_test
    if extra is not None:                       # an effect the regressor cannot express
        tau, target = tau + extra, G_test + extra_test
    ds = GravityDataset(q, tau, G_true=G)
    fit, wall, cpu = timed(lambda: ls.fit_gravity(ds))
    rows = [{"case": label, "n": len(q), "model": f"least squares (rank {fit.rank})",
             "wall_s": wall, "cpu_s": cpu,
             **gravity_errors(ls.gravity_regressor(q_test) @ fit.theta, target)}]
    for structure in structures:
        (net, report), wall, cpu = timed(lambda s=structure: nw.train_gravity(
            ds, structure=s, time_budget_s=budget, progress=False))
        rows.append({"case": label, "n": len(q), "model": f"GravityNet {structure}",
                     "wall_s": wall, "cpu_s": cpu, "stop": report.stop_reason,
                     **gravity_errors(net_gravity(net, q_test), target)})
    return rows


def spring_torque(q: np.ndarray) -> np.ndarray:
    return -SPRING * (q - SPRING_REST)


def mass_rows(q, M, q_test, M_test, model, budget):
    rng = np.random.default_rng(2)
    D = np.sqrt(np.mean(np.diagonal(M, axis1=1, axis2=2), axis=0))
    noisy = M + MASS_NOISE * D[:, None] * D[None, :] * rng.standard_normal(M.shape)
    ds = MassDataset(q, noisy, M_true=M)
    q_pd = configurations(np.random.default_rng(3), 1000)
    q_c = configurations(np.random.default_rng(4), 200)
    dq_c = np.random.default_rng(5).uniform(-1, 1, size=q_c.shape) * robot.joint_limits().dq_max
    c_true = np.array([model.coriolis_vector(a, b) for a, b in zip(q_c, dq_c, strict=True)])
    rows = []
    for structure in ("chain", "dense"):
        (net, report), wall, cpu = timed(lambda s=structure: nw.train_mass(
            ds, structure=s, time_budget_s=budget, progress=False))
        with torch.no_grad():
            M_hat = net(torch.as_tensor(q_test, dtype=nw.DTYPE)).numpy()
            eig = torch.linalg.eigvalsh(net(torch.as_tensor(q_pd, dtype=nw.DTYPE))).numpy()
            c_hat = nw.coriolis_vector(net, torch.as_tensor(q_c, dtype=nw.DTYPE),
                                       torch.as_tensor(dq_c, dtype=nw.DTYPE)).numpy()
        rel = np.linalg.norm(M_hat - M_test, axis=(1, 2)) / np.linalg.norm(M_test, axis=(1, 2))
        diag = np.abs(np.diagonal(M_hat - M_test, axis1=1, axis2=2)) / np.diagonal(
            M_test, axis1=1, axis2=2)
        c_rel = np.linalg.norm(c_hat - c_true, axis=1) / np.linalg.norm(c_true, axis=1)
        rows.append({"model": f"MassNet {structure}", "n": len(q), "wall_s": wall, "cpu_s": cpu,
                     "stop": report.stop_reason,
                     "median_rel_frobenius_pct": 100 * float(np.median(rel)),
                     "p90_rel_frobenius_pct": 100 * float(np.percentile(rel, 90)),
                     "diag_median_rel_pct": (100 * np.median(diag, axis=0)).round(2).tolist(),
                     "positive_definite_pct": 100 * float(np.mean(eig.min(axis=1) > 0)),
                     "min_eigenvalue": float(eig.min()),
                     "coriolis_vector_median_rel_pct": 100 * float(np.median(c_rel)),
                     "coriolis_vector_p90_rel_pct": 100 * float(np.percentile(c_rel, 90)),
                     "net": net})
    return rows


def query_costs(gravity_net, mass_net, model, repeat=300) -> dict:
    learned = nw.LearnedModel(gravity_net, mass_net)
    q, dq = robot.Q_READY, np.full(7, 0.3)
    out = {}
    for name, args in (("gravity", (q,)), ("mass_matrix", (q,)), ("coriolis", (q, dq)),
                       ("inverse_dynamics", (q, dq, dq))):
        for who, m in (("learned", learned), ("PandaModel", model)):
            fn = getattr(m, name)
            start = time.perf_counter()
            for _ in range(repeat):
                fn(*args)
            out[f"{name} {who}"] = (time.perf_counter() - start) / repeat * 1e3
    return out


def print_gravity(rows):
    print(f"  {'case':22s} {'n':>5s} {'model':26s} {'wall s':>7s} {'cpu s':>6s} "
          f"{'pooled %':>8s} {'joint 1 N m':>11s}  per joint 2..7 [%]")
    for r in rows:
        print(f"  {r['case']:22s} {r['n']:5d} {r['model']:26s} {r['wall_s']:7.1f} "
              f"{r['cpu_s']:6.1f} {r['pooled_pct']:8.3f} {r['joint1_abs_Nm']:11.4f}  "
              f"{r['per_joint_pct']}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=float, default=55.0,
                        help="wall-clock training budget per network [s]")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch intra-op threads (2 was no faster here, see above)")
    parser.add_argument("--json", help="also write the figures to this file")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    rng = np.random.default_rng(0)
    q_all = configurations(rng, 2000)
    q_test = configurations(rng, 1000)
    with PandaModel() as model:
        G_all, M_all = true_values(model, q_all)
        G_test, M_test = true_values(model, q_test)

        print(f"Gravity: held-out RMS error ({len(q_test)} configurations), "
              f"label noise {TORQUE_NOISE} N m, budget {args.budget:.0f} s, "
              f"{args.threads} threads")
        gravity = []
        for n in (100, 500, 2000):
            structures = ("potential", "direct") if n == 2000 else ("potential",)
            gravity += gravity_rows(q_all[:n], G_all[:n], q_test, G_test, args.budget,
                                    "rigid body", structures=structures)
        gravity += gravity_rows(q_all, G_all, q_test, G_test, args.budget,
                                "+ unmodelled springs", spring_torque(q_all),
                                spring_torque(q_test))
        print_gravity(gravity)

        n_mass = 1000
        print(f"\nMass matrix from {n_mass} configurations, noise {MASS_NOISE:.0%} "
              f"of sqrt(M_ii M_jj), budget {args.budget:.0f} s")
        mass = mass_rows(q_all[:n_mass], M_all[:n_mass], q_test, M_test, model, args.budget)
        for r in mass:
            print(f"  {r['model']:15s} wall {r['wall_s']:5.1f} s cpu {r['cpu_s']:5.1f} s "
                  f"({r['stop']}): rel. Frobenius median {r['median_rel_frobenius_pct']:.2f} % "
                  f"p90 {r['p90_rel_frobenius_pct']:.2f} %; PD {r['positive_definite_pct']:.0f} %"
                  f" (min eig {r['min_eigenvalue']:.2e}); C dq rel. median "
                  f"{r['coriolis_vector_median_rel_pct']:.1f} % p90 "
                  f"{r['coriolis_vector_p90_rel_pct']:.1f} %")
            print(f"  {'':15s} diagonal median rel. error per joint [%]: "
                  f"{r['diag_median_rel_pct']}")

        costs = query_costs(nw.GravityNet(), mass[0]["net"], model)   # cost is weight-free
    print("\nCost per single query [ms]")
    for name, ms in costs.items():
        print(f"  {name:30s} {ms:7.3f}")

    if args.json:
        for r in mass:
            r.pop("net")
        with open(args.json, "w") as f:
            json.dump({"gravity": gravity, "mass": mass, "query_ms": costs}, f, indent=2)


if __name__ == "__main__":
    main()
