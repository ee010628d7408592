"""Pick and place over a seeded sweep of masses and positions: the integration targets.

Targets (issue "Integration chapter and demo"): success >= 95 % over >= 20 runs
across the mass range and the region; median placement error <= 5 mm; mass
estimate within 5 % of the truth at the goal; one pick and place (~15 s
simulated) in <= 10 s of wall time, camera included.

Each configuration runs the same seeded runs, so the columns compare like with
like: the default pipeline (the adaptive law of a rigid payload, its mass and
centre of mass, on the learned arm model) beside the true arm model, the
point-mass law (the mass alone) and, as the peer a roboticist would start from,
the same pipeline without adaptation (the payload-free model throughout).

Targets (issue "The proofs cover the loop that runs ..."): with the learned
model, the mass estimate within 2 % in every run over 0.1-3 kg, and within 5 % in
>= 19 of 20 runs at 0.1 kg. Two estimates are printed: the adaptive law's (its
mean over the carry, ``mass_estimate_kg``) and the tare of the joint torque
sensors after the lift (``weighed_mass_kg``, :mod:`pandalab.weighing`). And no
executed planned motion (search, approach, transfer) within 1 mm of a collision
(:func:`pandalab.task.executed_clearance`, the simulator's motion against the
truth); they run under a :class:`pandalab.collision.ClearanceGuard`, whose stops
are counted.

    python benchmarks/bench_task.py [--runs 20] [--configs learned true point fixed] [--mass KG]

``--mass`` puts every run's box at one mass (the positions and seeds stay): at
0.1 kg the estimate's few grams of error weigh most.

Speed (issue "The robot's software as one object ..."), first, over ``--speed-runs``
warm runs of the default pick and place (learned model, camera, friction, noise)
in this process:

* wall time / simulated time, median (target <= 0.5), beside the share of PyBullet's
  own ``stepSimulation`` in the same runs: the floor no software of ours goes below;
* one control period, the robot's software between a reading and a torque
  (``RobotSoftware.estimate`` and ``command``: filter update and predict, the
  controller, the learned model through its cache), in the thread's CPU time over
  every period of the runs: median (target <= 100 us) and 99th percentile (target
  <= 300 us), beside the raw ``stepSimulation`` call;
* the clearance guard's CPU time in each period of the planned motions, on top of
  the period's.

``--configs`` with no names skips the sweep (``--record`` then writes
``bench_task_speed.json``).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import pybullet
from _record import add_record_option, record

from pandalab import collision, loop, task

CONFIGS = {
    "learned": {},                                   # the demonstration's defaults
    "true": {"model": "true"},
    "point": {"payload_law": "point mass"},          # the mass alone
    "fixed": {"adaptive": False},
}


def sweep(n: int, seed: int = 0, mass: float | None = None) -> list[tuple[np.ndarray, float, int]]:
    """``n`` (object_xy, mass, seed) spread over the region and 0.1-3 kg (seeded), or
    all at ``mass``."""
    rng = np.random.default_rng(seed)
    xy = np.column_stack([rng.uniform(*task.OBJECT_REGION_X, n),
                          rng.uniform(*task.OBJECT_REGION_Y, n)])
    masses = np.linspace(0.1, 3.0, n)[rng.permutation(n)]
    if mass is not None:
        masses[:] = mass
    return [(xy[i], float(masses[i]), i) for i in range(n)]


def run_config(name: str, runs) -> list[dict]:
    rows = []
    for xy, mass, seed in runs:
        start = time.perf_counter()
        result = task.pick_and_place(xy, mass, seed=seed, **CONFIGS[name])
        wall = time.perf_counter() - start
        clearance = task.executed_clearance(result)
        log = result.log
        carried = np.flatnonzero(log.phase == task.PHASES.index("transfer"))
        # The task restarts the law from the weighed mass if they disagree (a load
        # change in the hand): never, in a sweep without faults.
        restarted = bool(len(carried)) and bool(
            abs(log.m_hat[carried[0]] - log.m_hat[carried[0] - 1]) > 1e-3)
        rows.append({"config": name, "seed": seed, "x": float(xy[0]), "y": float(xy[1]),
                     "mass": mass, "success": result.success, "reason": result.reason,
                     "placement_mm": 1e3 * result.placement_error_m,
                     "mass_estimate": result.mass_estimate_kg,
                     "mass_error_pct": 100 * (result.mass_estimate_kg - mass) / mass,
                     "weighed_error_pct": (float("nan") if result.weighed_mass_kg is None
                                           else 100 * (result.weighed_mass_kg - mass) / mass),
                     "sim_s": result.sim_time_s, "wall_s": wall,
                     "transfer_clearance_mm": 1e3 * clearance.get("transfer", float("nan")),
                     "clearance_mm": 1e3 * min(clearance.values(), default=float("nan")),
                     "restarted_from_weighed": restarted})
        r = rows[-1]
        print(f"  {name:8s} seed {seed:2d} m {mass:4.2f} kg: "
              f"{'ok  ' if r['success'] else 'FAIL'} {r['placement_mm']:6.1f} mm, "
              f"mass {r['mass_error_pct']:+6.1f} % (weighed {r['weighed_error_pct']:+5.1f} %), "
              f"clearance {r['clearance_mm']:4.1f} mm (transfer "
              f"{r['transfer_clearance_mm']:4.1f}), "
              f"{r['sim_s']:4.1f} s sim in {r['wall_s']:4.1f} s"
              + ("" if r["success"] else f"  ({r['reason']})"), flush=True)
    return rows


def summarise(rows: list[dict]) -> dict:
    ok = [r for r in rows if r["success"]]
    err = np.abs([r["mass_error_pct"] for r in ok]) if ok else np.array([np.inf])
    weighed = np.abs([r["weighed_error_pct"] for r in ok]) if ok else np.array([np.inf])
    return {"runs": len(rows), "success_pct": 100 * len(ok) / len(rows),
            "placement_median_mm": float(np.median([r["placement_mm"] for r in ok]))
            if ok else float("inf"),
            "placement_max_mm": float(max(r["placement_mm"] for r in ok)) if ok else float("inf"),
            "mass_error_median_pct": float(np.median(err)),
            "mass_within_5pct": float(np.mean(err <= 5.0) * 100),
            "mass_error_max_pct": float(err.max()),
            "weighed_error_median_pct": float(np.median(weighed)),
            "weighed_within_5pct": float(np.mean(weighed <= 5.0) * 100),
            "weighed_within_2pct": float(np.mean(weighed <= 2.0) * 100),
            "weighed_error_max_pct": float(weighed.max()),
            "transfer_clearance_min_mm": float(np.nanmin([r["transfer_clearance_mm"]
                                                          for r in rows])),
            "transfers": int(np.sum(np.isfinite([r["transfer_clearance_mm"] for r in rows]))),
            "clearance_min_mm": float(np.nanmin([r["clearance_mm"] for r in rows])),
            "guard_stops": sum("clearance guard" in (r["reason"] or "") for r in rows),
            "restarts_from_weighed": sum(r["restarted_from_weighed"] for r in rows),
            "wall_median_s": float(np.median([r["wall_s"] for r in rows])),
            "sim_median_s": float(np.median([r["sim_s"] for r in rows]))}


class _Timed:
    """Thread-CPU and wall time of every call of a function, while installed."""

    def __init__(self, owner, name: str):
        self.owner, self.name, self.raw = owner, name, getattr(owner, name)
        self.cpu_ns: list[int] = []
        self.wall_ns: list[int] = []

    def __enter__(self):
        raw, cpu, wall = self.raw, self.cpu_ns, self.wall_ns

        def timed(*args, **kwargs):
            c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
            out = raw(*args, **kwargs)
            cpu.append(time.thread_time_ns() - c0)
            wall.append(time.perf_counter_ns() - w0)
            return out
        setattr(self.owner, self.name, timed)
        return self

    def __exit__(self, *exc):
        setattr(self.owner, self.name, self.raw)


def speed(runs: int) -> dict:
    """Wall / simulated time and the control period's cost over ``runs`` warm runs."""
    task.pick_and_place((0.5, -0.2), 1.0, seed=100)            # warm: checkpoints, caches
    ratios, floors, periods, steps, guarded = [], [], [], [], []
    for seed in range(runs):
        with (_Timed(pybullet, "stepSimulation") as step,
              _Timed(loop.RobotSoftware, "estimate") as estimate,
              _Timed(loop.RobotSoftware, "command") as command,
              _Timed(collision.ClearanceGuard, "__call__") as guard):
            start = time.perf_counter()
            result = task.pick_and_place((0.5, -0.2), 1.0, seed=seed)
            wall = time.perf_counter() - start
        ratios.append(wall / result.sim_time_s)
        floors.append(sum(step.wall_ns) * 1e-9 / result.sim_time_s)
        periods += [a + b for a, b in zip(estimate.cpu_ns, command.cpu_ns, strict=True)]
        steps += step.cpu_ns
        guarded += guard.cpu_ns
    periods_us, steps_us = np.array(periods) * 1e-3, np.array(steps) * 1e-3
    guarded_us = np.array(guarded) * 1e-3
    figures = {"runs": runs, "wall_over_sim_median": float(np.median(ratios)),
               "step_simulation_over_sim_median": float(np.median(floors)),
               "period_cpu_us_median": float(np.median(periods_us)),
               "period_cpu_us_p99": float(np.percentile(periods_us, 99)),
               "step_simulation_cpu_us_median": float(np.median(steps_us)),
               "periods": len(periods),
               "guard_cpu_us_median": float(np.median(guarded_us)),
               "guard_cpu_us_p99": float(np.percentile(guarded_us, 99)),
               "guarded_periods": len(guarded)}
    print(f"speed: {runs} warm runs of the default pick and place")
    print(f"  wall / simulated time, median   {figures['wall_over_sim_median']:6.2f}  "
          f"(target <= 0.5; PyBullet's stepSimulation alone: "
          f"{figures['step_simulation_over_sim_median']:.2f})")
    print(f"  one control period, CPU [us]    median {figures['period_cpu_us_median']:6.0f} "
          f"(target <= 100), 99th percentile {figures['period_cpu_us_p99']:6.0f} "
          f"(target <= 300) over {len(periods)} periods; raw stepSimulation median "
          f"{figures['step_simulation_cpu_us_median']:.0f}")
    print(f"  the clearance guard, CPU [us]   median {figures['guard_cpu_us_median']:6.0f}, "
          f"99th percentile {figures['guard_cpu_us_p99']:6.0f}, in the "
          f"{len(guarded)} periods of the planned motions (on top of the period's)\n")
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--configs", nargs="*", default=list(CONFIGS), choices=list(CONFIGS))
    parser.add_argument("--speed-runs", type=int, default=5,
                        help="warm runs of the speed section (0: skip it)")
    parser.add_argument("--mass", type=float, help="every box at this mass [kg]")
    parser.add_argument("--json", help="write all rows and the summary here")
    add_record_option(parser)
    args = parser.parse_args()
    import torch

    # One thread for the learned model's small networks: the same wall time at half
    # the CPU, and two benchmarks side by side on two cores do not thrash.
    torch.set_num_threads(1)
    figures = {"speed": speed(args.speed_runs)} if args.speed_runs > 0 else {}
    runs = sweep(args.runs, mass=args.mass)
    rows, summary = [], {}
    for name in args.configs:
        print(f"{name}:")
        config_rows = run_config(name, runs)
        rows += config_rows
        summary[name] = summarise(config_rows)
    print(f"\n{'config':8s} {'success':>8s} {'place med':>10s} {'max':>7s} {'|dm| med':>9s} "
          f"{'<=5%':>6s} {'|dm| max':>9s} {'weighed:':>9s} {'<=5%':>5s} {'<=2%':>5s} "
          f"{'max':>6s} {'clear min':>10s} {'transfer':>9s} {'guard':>6s} {'wall med':>9s} "
          f"{'sim med':>8s}")
    for name, s in summary.items():
        print(f"{name:8s} {s['success_pct']:7.0f}% {s['placement_median_mm']:8.1f}mm "
              f"{s['placement_max_mm']:5.1f}mm {s['mass_error_median_pct']:8.1f}% "
              f"{s['mass_within_5pct']:5.0f}% {s['mass_error_max_pct']:8.1f}% "
              f"{'':9s} {s['weighed_within_5pct']:4.0f}% {s['weighed_within_2pct']:4.0f}% "
              f"{s['weighed_error_max_pct']:5.1f}% "
              f"{s['clearance_min_mm']:8.1f}mm {s['transfer_clearance_min_mm']:7.1f}mm "
              f"{s['guard_stops']:6d} "
              f"{s['wall_median_s']:8.1f}s {s['sim_median_s']:7.1f}s")
    print("targets: success >= 95 %, placement median <= 5 mm, mass within 5 %, wall <= 10 s, "
          "the executed planned motions (search, approach, transfer) >= 1 mm from any "
          f"collision (the planner's margin: {1e3 * collision.DEFAULT_MARGIN:.0f} mm, around "
          "the reference; 'guard': runs the clearance guard stopped)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows, "summary": summary}, f, indent=2)
    if args.record:
        name = "bench_task" + ("" if args.mass is None else f"_{args.mass:g}kg".replace(".", "_"))
        if summary:
            figures["summary"] = [{"config": k, **v} for k, v in summary.items()]
        else:                         # --configs with no names: the speed section alone
            name += "_speed"
        record(name, figures,
               options=vars(args), peers={
                   "true": "the same pipeline on the true arm model",
                   "point": "the same pipeline adapting a point mass at the grasp point",
                   "fixed": "the same pipeline without adaptation (payload-free model)"})


if __name__ == "__main__":
    main()
