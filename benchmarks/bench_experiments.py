"""Cost and accuracy of the learning experiments: gravity rests and mass probes.

Measures, on this machine: control steps per rest and steps per second of the rest
loop; seconds per gravity sample and per mass configuration (no friction, dry
friction, with and without compensation); the
labels' error against the true model (RMS per joint, relative); and the relative
error of the mass matrix against the fitting window at the chosen encoder noise.

    python benchmarks/bench_experiments.py [--n-gravity 200] [--n-mass 40] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time
import warnings

import numpy as np
from _record import add_record_option, record

from pandalab.learning import experiments as ex
from pandalab.sim import PandaSim

SIGMA = ex.ENCODER_NOISE_STD


def timed(fn):
    start = time.perf_counter()
    result = fn()
    return result, time.perf_counter() - start


def rest_loop_speed(n: int) -> dict:
    """Steps per rest and steps per second of :func:`settle`, without friction."""
    targets = ex.sample_targets(n, np.random.default_rng(0))
    steps, seconds = [], 0.0
    with PandaSim(table=False) as sim:
        for q_d in targets:
            sim.reset(q_d)
            rest, dt = timed(lambda q_d=q_d: ex.settle(sim, q_d))
            seconds += dt
            steps.append(rest.steps)
    return {"steps_median": float(np.median(steps)), "steps_max": int(np.max(steps)),
            "steps_per_s": float(np.sum(steps) / seconds)}


def gravity_rows(n: int) -> list[dict]:
    cases = [
        ("no friction", {}),
        (f"no friction, noise {SIGMA:g}, hold 50", {"joint_noise_std": SIGMA}),
        (f"no friction, noise {SIGMA:g}, hold 200", {"joint_noise_std": SIGMA, "hold": 200}),
        ("dry, uncompensated", {"friction": "dry"}),
        ("dry, two-sided", {"friction": "dry", "compensation": "two_sided"}),
        (f"dry, two-sided, noise {SIGMA:g}, hold 200",
         {"friction": "dry", "compensation": "two_sided", "joint_noise_std": SIGMA,
          "hold": 200}),
    ]
    rows = []
    for name, kwargs in cases:
        ds, seconds = timed(lambda kwargs=kwargs: ex.collect_gravity(
            n, progress=False, with_truth=False, **kwargs))
        error = ex.gravity_label_error(ex.attach_truth(ds))
        rows.append({"case": name, "s_per_sample": seconds / n, "kept": len(ds),
                     "rms": error.rms.tolist(), "relative": error.relative.tolist(),
                     "overall": error.overall})
    return rows


def mass_rows(n: int) -> list[dict]:
    noisy = {"joint_noise_std": SIGMA}
    cases = [
        ("no friction, one step (velocity)", {"method": "velocity"}),
        ("no friction, window 30", {}),
        (f"no friction, window 30, noise {SIGMA:g}", noisy),
        ("no friction, one-sided probes, window 30", {"probes": "one_sided"}),
        ("dry, uncompensated, window 30", {"friction": "dry"}),
        ("dry, coulomb, window 30", {"friction": "dry", "compensation": "coulomb"}),
        (f"dry, uncompensated, window 30, noise {SIGMA:g}", {"friction": "dry", **noisy}),
        (f"dry, coulomb, window 30, noise {SIGMA:g}",
         {"friction": "dry", "compensation": "coulomb", **noisy}),
    ]
    rows = []
    for name, kwargs in cases:
        ds, seconds = timed(lambda kwargs=kwargs: ex.collect_mass(
            n, progress=False, with_truth=False, **kwargs))
        errors = ex.mass_errors(ex.attach_truth(ds))
        rows.append({"case": name, "s_per_config": seconds / n, "kept": len(ds),
                     "median": float(np.median(errors)), "p90": float(np.percentile(errors, 90))})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-gravity", type=int, default=200)
    parser.add_argument("--n-mass", type=int, default=40)
    parser.add_argument("--json", help="also write the figures to this file")
    add_record_option(parser)
    args = parser.parse_args()
    warnings.simplefilter("always", RuntimeWarning)  # report dropped targets

    loop = rest_loop_speed(min(args.n_gravity, 100))
    print(f"Rest loop (no friction, default gains, rest_tol 1e-3 rad/s, hold 50): "
          f"{loop['steps_median']:.0f} steps per rest (median; max {loop['steps_max']}), "
          f"{loop['steps_per_s']:.0f} steps/s")

    gravity = gravity_rows(args.n_gravity)
    print(f"\nGravity labels ({args.n_gravity} targets): error of tau against the true G")
    print(f"  {'case':44s} {'s/sample':>8s} {'kept':>5s} {'overall':>8s}  "
          f"RMS per joint 2..7 [N m]")
    for r in gravity:
        rms = " ".join(f"{v:6.4f}" for v in r["rms"][1:])
        print(f"  {r['case']:44s} {r['s_per_sample']:8.4f} {r['kept']:5d} "
              f"{r['overall']:8.2e}  {rms}")
    raw, two = gravity[3]["overall"], gravity[4]["overall"]
    print(f"  two-sided compensation cuts the dry-friction label error {raw / two:.1f}x")

    mass = mass_rows(args.n_mass)
    print(f"\nMass matrices ({args.n_mass} configurations): ||M - M_true||_F / ||M_true||_F")
    print(f"  {'case':48s} {'s/config':>8s} {'kept':>5s} {'median':>9s} {'p90':>9s}")
    for r in mass:
        print(f"  {r['case']:48s} {r['s_per_config']:8.4f} {r['kept']:5d} "
              f"{r['median']:9.2e} {r['p90']:9.2e}")
    print(f"  coulomb compensation cuts the dry-friction M error "
          f"{mass[4]['median'] / mass[5]['median']:.1f}x without noise, "
          f"{mass[6]['median'] / mass[7]['median']:.1f}x with noise {SIGMA:g}")

    windows = [5, 10, 15, 20, 25, 30, 35, 40, 50]
    study = ex.window_tradeoff(windows, sigma=SIGMA, n_configs=args.n_mass, progress=False)
    print(f"\nM error against the fitting window (symmetric probes, noise {SIGMA:g} rad, "
          f"{args.n_mass} configurations, median)")
    print(f"  {'window':>6s} {'std(a) [rad/s^2]':>17s} {'bias (no noise)':>16s} "
          f"{'with noise':>11s}")
    for w, s, b, e in zip(study.window, study.accel_noise_std, study.bias, study.error,
                          strict=True):
        mark = "  <- default" if w == ex.DEFAULT_WINDOW else ""
        print(f"  {w:6d} {s:17.3g} {b:16.2e} {e:11.2e}{mark}")

    figures = {"rest_loop": loop, "gravity": gravity, "mass": mass,
               "windows": {"window": study.window.tolist(),
                           "accel_noise_std": study.accel_noise_std.tolist(),
                           "bias": study.bias.tolist(), "error": study.error.tolist()}}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(figures, f, indent=2)
    if args.record:
        record("bench_experiments", figures, options=vars(args),
               peers={"true model": "labels graded against PandaModel's exact G and M"})


if __name__ == "__main__":
    main()
