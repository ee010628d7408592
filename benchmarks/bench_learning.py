"""Learned gravity and mass matrix against the true model and the least-squares baseline.

Synthetic labels: configurations uniform in the joint limits, labels from
:class:`~pandalab.dynamics.PandaModel` plus noise (0.01 N m on torques; 1 % of
sqrt(D_i D_j), D_j^2 the mean M_jj, on each mass-matrix entry). Network and least
squares see the SAME samples; errors are on 1000 held-out configurations. The mass
matrix is also learned from real probe labels, :func:`~pandalab.learning.experiments.
collect_mass` with encoder noise (the amount a notebook can afford to collect),
and evaluated on the same held-out configurations.

Gravity error measures: "pooled" is RMS(G-hat - G) over all joints and samples
divided by RMS(G) over the same (the target: <= 1 %); "per joint" is the same
ratio per joint for joints 2..7 (joint 7's G has an RMS of 0.02 N m, twice the
label noise); joint 1 carries no gravity (vertical axis) and is given in N m.

Mass-matrix figures: median and 90th percentile of ||M-hat - M||_F / ||M||_F, the
share of held-out configurations where M-hat is positive definite, and the relative
error of C-hat dq against the true C dq at 200 configurations with random
velocities up to the joint limits.

Threads: one by default. These networks are small (a 1600 x 64 matmul per
layer): with two torch threads a training step was no faster on an idle machine
and 2 to 8 times slower while another process kept the second core busy, which
left the same 55 s budget with a gravity error of 2.3 % instead of 0.5 % (for the
MLP potential).

    python benchmarks/bench_learning.py [--budget 55] [--mass-budget 40] [--threads 1]
                                        [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
from _record import add_record_option, record

from pandalab import robot
from pandalab.dynamics import PandaModel
from pandalab.learning import experiments as ex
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
                 structures=("kinematic",)):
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


def mass_labels(M: np.ndarray, seed: int = 2) -> np.ndarray:
    """M plus 1 % of D_i D_j Gaussian noise on each entry (symmetric noise is not assumed)."""
    D = np.sqrt(np.mean(np.diagonal(M, axis1=1, axis2=2), axis=0))
    rng = np.random.default_rng(seed)
    return M + MASS_NOISE * D[:, None] * D[None, :] * rng.standard_normal(M.shape)


def coriolis_set(model: PandaModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    q = configurations(np.random.default_rng(4), 200)
    dq = np.random.default_rng(5).uniform(-1, 1, size=q.shape) * robot.joint_limits().dq_max
    return q, dq, np.array([model.coriolis_vector(a, b) for a, b in zip(q, dq, strict=True)])


def mass_errors(M_hat, M_test, c_hat, c_true) -> dict:
    rel = np.linalg.norm(M_hat - M_test, axis=(1, 2)) / np.linalg.norm(M_test, axis=(1, 2))
    diag = np.abs(np.diagonal(M_hat - M_test, axis1=1, axis2=2)) / np.diagonal(
        M_test, axis1=1, axis2=2)
    eig = np.linalg.eigvalsh(M_hat)
    c_rel = np.linalg.norm(c_hat - c_true, axis=1) / np.linalg.norm(c_true, axis=1)
    return {"median_rel_frobenius_pct": 100 * float(np.median(rel)),
            "p90_rel_frobenius_pct": 100 * float(np.percentile(rel, 90)),
            "diag_median_rel_pct": (100 * np.median(diag, axis=0)).round(2).tolist(),
            "positive_definite_pct": 100 * float(np.mean(eig.min(axis=1) > 0)),
            "min_eigenvalue": float(eig.min()),
            "coriolis_vector_median_rel_pct": 100 * float(np.median(c_rel)),
            "coriolis_vector_p90_rel_pct": 100 * float(np.percentile(c_rel, 90))}


def ls_coriolis_vector(fit: ls.MassLS, q: np.ndarray, dq: np.ndarray, h: float = 1e-6):
    """C dq of the least-squares M from central differences: Gamma_ijk dq_j dq_k."""
    dM = np.empty((len(q), 7, 7, 7))
    for k in range(7):
        e = np.zeros(7)
        e[k] = h
        dM[..., k] = (fit.mass_matrices(q + e) - fit.mass_matrices(q - e)) / (2 * h)
    gamma = 0.5 * (dM + dM.transpose(0, 1, 3, 2) - dM.transpose(0, 3, 1, 2))
    return np.einsum("nijk,nj,nk->ni", gamma, dq, dq)


def mass_rows(case: str, ds: MassDataset, q_test, M_test, coriolis, budget,
              structures=("kinematic",)) -> list[dict]:
    """One least-squares row and one row per MassNet structure, on the same labels."""
    q_c, dq_c, c_true = coriolis
    fit, wall, cpu = timed(lambda: ls.fit_mass(ds))
    rows = [{"case": case, "n": len(ds), "model": f"least squares (rank {fit.rank})",
             "wall_s": wall, "cpu_s": cpu, "stop": "-",
             **mass_errors(fit.mass_matrices(q_test), M_test,
                           ls_coriolis_vector(fit, q_c, dq_c), c_true)}]
    for structure in structures:
        (net, report), wall, cpu = timed(lambda s=structure: nw.train_mass(
            ds, structure=s, time_budget_s=budget, progress=False))
        with torch.no_grad():
            M_hat = net(torch.as_tensor(q_test, dtype=nw.DTYPE)).numpy()
            c_hat = nw.coriolis_vector(net, torch.as_tensor(q_c, dtype=nw.DTYPE),
                                       torch.as_tensor(dq_c, dtype=nw.DTYPE)).numpy()
        rows.append({"case": case, "n": len(ds), "model": f"MassNet {structure}",
                     "wall_s": wall, "cpu_s": cpu,
                     "stop": f"{report.stop_reason} @ {len(report.val_loss)}",
                     **mass_errors(M_hat, M_test, c_hat, c_true), "net": net})
    return rows


def print_mass(rows):
    print(f"  {'case':24s} {'n':>5s} {'model':26s} {'wall s':>6s} {'cpu s':>6s} "
          f"{'stop @ epochs':>18s} {'median %':>8s} {'p90 %':>6s} {'PD %':>5s} "
          f"{'C dq med %':>10s} {'p90 %':>6s}")
    for r in rows:
        print(f"  {r['case']:24s} {r['n']:5d} {r['model']:26s} {r['wall_s']:6.1f} "
              f"{r['cpu_s']:6.1f} {r['stop']:>18s} {r['median_rel_frobenius_pct']:8.2f} "
              f"{r['p90_rel_frobenius_pct']:6.2f} {r['positive_definite_pct']:5.0f} "
              f"{r['coriolis_vector_median_rel_pct']:10.1f} "
              f"{r['coriolis_vector_p90_rel_pct']:6.1f}")
    print("  diagonal entries, median relative error per joint [%]:")
    for r in rows:
        print(f"  {r['case']:24s} {r['n']:5d} {r['model']:26s} {r['diag_median_rel_pct']}")


def real_mass_labels(n: int) -> tuple[MassDataset, float, float]:
    """collect_mass with encoder noise; (dataset, wall [s], configurations per second)."""
    ds, wall, _ = timed(lambda: ex.collect_mass(n, seed=0, joint_noise_std=ex.ENCODER_NOISE_STD,
                                                progress=False))
    return ds, wall, len(ds) / wall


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


def mass_study(q_all, M_all, q_test, M_test, model, args) -> list[dict]:
    """Mass-matrix rows: synthetic labels at three data sizes, then real probe labels."""
    coriolis = coriolis_set(model)
    print(f"\nMass matrix: held-out errors ({len(q_test)} configurations), budget "
          f"{args.mass_budget:.0f} s per network")
    rows = []
    for n in (100, 300, 1000):
        structures = ("kinematic", "chain", "dense") if n == 1000 else ("kinematic",)
        ds = MassDataset(q_all[:n], mass_labels(M_all[:n]), M_true=M_all[:n])
        rows += mass_rows(f"noise {MASS_NOISE:.0%} of D_i D_j", ds, q_test, M_test, coriolis,
                          args.mass_budget, structures)
    real, wall, rate = real_mass_labels(args.n_real)
    label = ex.mass_errors(real)
    print(f"  collect_mass: {len(real)} configurations in {wall:.1f} s ({rate:.1f} per s), "
          f"encoder noise {ex.ENCODER_NOISE_STD:g} rad; label error median "
          f"{100 * np.median(label):.2f} % p90 {100 * np.percentile(label, 90):.2f} %")
    rows += mass_rows("probe labels (collect_mass)", real, q_test, M_test, coriolis,
                      args.mass_budget, ("kinematic", "chain"))
    print_mass(rows)
    at_1000 = {r["model"].split(" (")[0]: r for r in rows
               if r["n"] == 1000 and r["case"].startswith("noise")}
    kin, chain = at_1000["MassNet kinematic"], at_1000["MassNet chain"]
    ratio = {k: chain[k] / kin[k] for k in ("median_rel_frobenius_pct",
                                            "coriolis_vector_median_rel_pct", "cpu_s")}
    print(f"  n = 1000, chain / kinematic: M error {ratio['median_rel_frobenius_pct']:.1f}x, "
          f"C dq error {ratio['coriolis_vector_median_rel_pct']:.1f}x, "
          f"CPU time {ratio['cpu_s']:.1f}x")
    return rows


def gravity_study(q_all, G_all, q_test, G_test, args) -> list[dict]:
    """Gravity rows: three data sizes, then an effect the regressor cannot express."""
    print(f"Gravity: held-out RMS error ({len(q_test)} configurations), "
          f"label noise {TORQUE_NOISE} N m, budget {args.budget:.0f} s, "
          f"{args.threads} threads")
    gravity = []
    for n in (100, 500, 2000):
        structures = nw.GRAVITY_STRUCTURES if n == 2000 else ("kinematic",)
        gravity += gravity_rows(q_all[:n], G_all[:n], q_test, G_test, args.budget,
                                "rigid body", structures=structures)
    # Springs are a potential that no rigid chain has: the kinematic structure cannot
    # express them any more than the regressor can; the MLP potential can.
    gravity += gravity_rows(q_all, G_all, q_test, G_test, args.budget,
                            "+ unmodelled springs", spring_torque(q_all),
                            spring_torque(q_test), structures=("kinematic", "potential"))
    print_gravity(gravity)
    return gravity


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=float, default=55.0,
                        help="wall-clock training budget per gravity network [s]")
    parser.add_argument("--mass-budget", type=float, default=40.0,
                        help="wall-clock training budget per mass network [s]")
    parser.add_argument("--n-real", type=int, default=450,
                        help="configurations probed by collect_mass for the real-label rows")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch intra-op threads (2 was no faster here, see above)")
    parser.add_argument("--part", choices=("all", "gravity", "mass"), default="all",
                        help="run only the gravity or only the mass-matrix rows")
    parser.add_argument("--json", help="also write the figures to this file")
    add_record_option(parser)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    rng = np.random.default_rng(0)
    q_all = configurations(rng, 2000)
    q_test = configurations(rng, 1000)
    with PandaModel() as model:
        G_all, M_all = true_values(model, q_all)
        G_test, M_test = true_values(model, q_test)
        gravity, mass = [], []
        if args.part != "mass":
            gravity = gravity_study(q_all, G_all, q_test, G_test, args)
        if args.part != "gravity":
            mass = mass_study(q_all, M_all, q_test, M_test, model, args)
        mass_net = mass[1]["net"] if mass else nw.MassNet()
        costs = query_costs(nw.GravityNet(), mass_net, model)   # cost is weight-free
    print("\nCost per single query [ms]")
    for name, ms in costs.items():
        print(f"  {name:30s} {ms:7.3f}")

    for r in mass:
        r.pop("net", None)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"gravity": gravity, "mass": mass, "query_ms": costs}, f, indent=2)
    if args.record:
        keep = ("case", "n", "model", "cpu_s", "pooled_pct", "median_rel_frobenius_pct",
                "positive_definite_pct", "coriolis_vector_median_rel_pct")
        record(f"bench_learning_{args.part}" if args.part != "all" else "bench_learning",
               {"gravity": [{k: r[k] for k in keep if k in r} for r in gravity],
                "mass": [{k: r[k] for k in keep if k in r} for r in mass], "query_ms": costs},
               options=vars(args), peers={"least squares": "fit_gravity / fit_mass on the "
                                          "same labels and the known kinematics"})


if __name__ == "__main__":
    main()
