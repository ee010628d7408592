"""End to end under dry friction: how much each compensation cuts the learned G-hat error.

With the simulator's dry friction at the Gaz 2019 levels, gravity labels are
collected three ways and a GravityNet (seeded, same targets, same sample count,
one torch thread) is trained on each; least squares (``fit_gravity``) is fitted to
the same labels beside it:

* (a) uncompensated: one PD rest per target, MSE loss;
* (b) two-sided: the mean of rests approached from above and below, MSE loss;
* (c) interval: the labels of (a), with the interval loss that penalises G-hat
  only outside ``tau +- mu`` (the band ``collect_gravity`` attaches).

A friction-free run at the same count gives the floor. Errors are on held-out
configurations against the true G: RMS(G-hat - G) over all joints and samples
over RMS(G) ("pooled", :func:`bench_learning.gravity_errors`), and the ratio
uncompensated / compensated is the issue's target (>= 5x). The mass-matrix side
reports the probes' label error (median relative Frobenius) without friction,
with dry friction, and with Coulomb compensation.

    python benchmarks/bench_friction.py [--n-gravity 1000] [--n-test 1000] [--n-mass 100]
                                        [--joint-noise 0] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time
import warnings

import numpy as np
import torch
from _record import add_record_option, record
from bench_learning import gravity_errors

from pandalab import robot
from pandalab.dynamics import PandaModel
from pandalab.learning import experiments as ex
from pandalab.learning import least_squares as ls
from pandalab.learning import networks as nw

SEED = 0            # targets and noise of the training data; 1 seeds the held-out set
# GravityNet structures: the kinematic chain (default) and the MLP potential, whose
# own fitting error (0.6 % at 1000 samples) hides most of what compensation buys.
STRUCTURES = ("kinematic", "potential")


def timed(fn):
    start = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - start


def held_out(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Configurations no experiment visited (another Halton scramble) and their true G."""
    q = ex.sample_targets(n, np.random.default_rng(1))
    with PandaModel() as model:
        return q, np.array([model.gravity(qi) for qi in q])


def collect(n: int, noise: float, **kwargs):
    """Gravity labels; a longer hold under encoder noise, as bench_experiments does."""
    hold = 200 if noise > 0 else 50
    return timed(lambda: ex.collect_gravity(n, seed=SEED, joint_noise_std=noise, hold=hold,
                                            progress=False, **kwargs))


def net_row(ds, loss: str, q_test, G_test, structure: str) -> dict:
    (net, report), seconds = timed(lambda: nw.train_gravity(ds, seed=SEED, loss=loss,
                                                            structure=structure, progress=False))
    with torch.no_grad():
        G_hat = net(torch.as_tensor(q_test, dtype=nw.DTYPE)).numpy()
    return {"train_s": seconds, "stop": report.stop_reason, **gravity_errors(G_hat, G_test)}


def ls_row(ds, q_test, G_test) -> dict:
    fit = ls.fit_gravity(ds)
    return gravity_errors(ls.gravity_regressor(q_test) @ fit.theta, G_test)


def gravity_cases(n: int, noise: float, q_test, G_test) -> list[dict]:
    free, free_s = collect(n, noise)
    raw, raw_s = collect(n, noise, friction="dry")
    two, two_s = collect(n, noise, friction="dry", compensation="two_sided")
    cases = [("no friction (floor)", free, free_s, "mse"),
             ("(a) dry, uncompensated", raw, raw_s, "mse"),
             ("(b) dry, two-sided rests", two, two_s, "mse"),
             ("(c) dry, interval loss", raw, 0.0, "interval")]
    rows = []
    for name, ds, collect_s, loss in cases:
        row = {"case": name, "kept": len(ds), "collect_s": collect_s,
               "label_overall": ex.gravity_label_error(ds).overall,
               "nets": {s: net_row(ds, loss, q_test, G_test, s) for s in STRUCTURES},
               # Least squares has no interval variant: (c) shares (a)'s fit.
               "ls": ls_row(ds, q_test, G_test) if loss == "mse" else None}
        rows.append(row)
    return rows


def mass_cases(n: int, noise: float) -> list[dict]:
    cases = [("no friction", {}), ("dry, uncompensated", {"friction": "dry"}),
             ("dry, coulomb", {"friction": "dry", "compensation": "coulomb"})]
    rows = []
    for name, kwargs in cases:
        ds, seconds = timed(lambda kwargs=kwargs: ex.collect_mass(
            n, seed=SEED, joint_noise_std=noise, progress=False, **kwargs))
        errors = ex.mass_errors(ds)
        rows.append({"case": name, "kept": len(ds), "collect_s": seconds,
                     "median": float(np.median(errors)),
                     "p90": float(np.percentile(errors, 90))})
    return rows


def print_gravity(rows: list[dict], n: int, n_test: int, noise: float) -> dict:
    print(f"G-hat under dry friction (mu = Gaz 2019 phi1/2 = "
          f"{np.round(robot.coulomb_friction_levels(), 3).tolist()} N m): {n} targets, "
          f"encoder noise {noise:g} rad; pooled relative RMS error on {n_test} held-out "
          f"configurations")
    nets = "".join(f" {s[:9] + ' %':>11s} {'train s':>7s}" for s in STRUCTURES)
    print(f"  {'case':26s} {'kept':>5s} {'collect s':>9s} {'labels %':>8s}{nets} {'LS %':>7s}")
    for r in rows:
        ls_pct = f"{r['ls']['pooled_pct']:7.3f}" if r["ls"] else f"{'(= a)':>7s}"
        nets = "".join(f" {r['nets'][s]['pooled_pct']:11.3f} {r['nets'][s]['train_s']:7.1f}"
                       for s in STRUCTURES)
        print(f"  {r['case']:26s} {r['kept']:5d} {r['collect_s']:9.1f} "
              f"{100 * r['label_overall']:8.3f}{nets} {ls_pct}")
    free, raw, two, interval = rows
    ratios = {"labels_two_sided": raw["label_overall"] / two["label_overall"],
              "ls_two_sided": raw["ls"]["pooled_pct"] / two["ls"]["pooled_pct"]}
    print("  uncompensated / compensated G-hat error (target >= 5x):")
    for s in STRUCTURES:
        for name, row in (("two_sided", two), ("interval", interval)):
            ratios[f"{s}_{name}"] = raw["nets"][s]["pooled_pct"] / row["nets"][s]["pooled_pct"]
            print(f"    GravityNet {s:9s}, {name:9s}  {ratios[f'{s}_{name}']:6.1f}x")
    print(f"    least squares, two_sided          {ratios['ls_two_sided']:6.1f}x")
    print(f"    (the labels themselves, two-sided: {ratios['labels_two_sided']:.1f}x)")
    floor = {s: two["nets"][s]["pooled_pct"] / free["nets"][s]["pooled_pct"] for s in STRUCTURES}
    floors = ", ".join(f"GravityNet {s} {floor[s]:.2f}x" for s in STRUCTURES)
    print(f"  two-sided against the friction-free floor: {floors}, least squares "
          f"{two['ls']['pooled_pct'] / free['ls']['pooled_pct']:.2f}x")
    return ratios


def print_mass(rows: list[dict], n: int, noise: float) -> None:
    print(f"\nM probes ({n} configurations, symmetric probes, default window, encoder "
          f"noise {noise:g} rad): ||M - M_true||_F / ||M_true||_F")
    print(f"  {'case':20s} {'kept':>5s} {'collect s':>9s} {'median':>9s} {'p90':>9s}")
    for r in rows:
        print(f"  {r['case']:20s} {r['kept']:5d} {r['collect_s']:9.1f} {r['median']:9.2e} "
              f"{r['p90']:9.2e}")
    print(f"  coulomb compensation cuts the median M error "
          f"{rows[1]['median'] / rows[2]['median']:.1f}x")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-gravity", type=int, default=1000, help="targets per method")
    parser.add_argument("--n-test", type=int, default=1000, help="held-out configurations")
    parser.add_argument("--n-mass", type=int, default=100, help="mass configurations per case")
    parser.add_argument("--joint-noise", type=float, default=0.0, help="encoder noise [rad]")
    parser.add_argument("--json", help="also write the figures to this file")
    add_record_option(parser)
    args = parser.parse_args()
    torch.set_num_threads(1)   # small networks, shared 2-core machine (see bench_learning)
    warnings.simplefilter("always", RuntimeWarning)  # report dropped targets

    start = time.perf_counter()
    q_test, G_test = held_out(args.n_test)
    gravity = gravity_cases(args.n_gravity, args.joint_noise, q_test, G_test)
    ratios = print_gravity(gravity, args.n_gravity, args.n_test, args.joint_noise)
    mass = mass_cases(args.n_mass, args.joint_noise)
    print_mass(mass, args.n_mass, args.joint_noise)
    print(f"\ntotal {time.perf_counter() - start:.0f} s")

    if args.json:
        with open(args.json, "w") as f:
            json.dump({"gravity": gravity, "ratios": ratios, "mass": mass}, f, indent=2)
    if args.record:
        table = [{"case": r["case"], "labels_pct": 100 * r["label_overall"],
                  **{f"{s}_pct": r["nets"][s]["pooled_pct"] for s in STRUCTURES},
                  "least_squares_pct": r["ls"]["pooled_pct"] if r["ls"] else None}
                 for r in gravity]
        record("bench_friction", {"gravity": table, "ratios": ratios,
                                  "mass": [{k: r[k] for k in ("case", "median", "p90")}
                                           for r in mass]},
               options=vars(args), peers={"least squares": "fit_gravity on the same labels"})


if __name__ == "__main__":
    main()
