"""The adaptive law through the real-arm backend, on a protocol simulator, beside PyBullet.

One run of ``pandalab.franka.run`` against franka-sim 1.1.7 (libfranka's protocol,
version 10, over a MuJoCo FR3), started by ``pandalab.protocol_sim`` on a
loopback address with its strict checks on (twenty lost cycles in a row, or a
torque out of range or changing faster than 1000 N m/s, abort the motion), and
the same trajectory in PyBullet (``PandaSim`` + ``loop.run``):

(a) the loop in strict mode: its rate (cycles per wall-clock second), the time
    between states and the software's share of each cycle (state in to command
    out) as median, 99th percentile and maximum, with histograms of both; the
    command success rate (answered cycles / robot cycles, and the lowest of the
    robot's own ``control_command_success_rate``); lost cycles; any reflex.
(b) tracking: RMS and largest error over the tour (``franka.tour``, about 11 s
    from franka-sim's start pose), the final payload estimate (no payload: 0),
    for the adaptive law with a constant damping (``franka.FR3_DAMPING``) and
    with its default inertia-scaled one, on the FR3 and in PyBullet with no
    friction and with dry friction (``PandaSim(friction="dry")``); the ratio
    FR3 / PyBullet for each.

The machine's load average is printed and recorded with the figures: on two
shared cores the loop's timing is the machine's as much as the code's.

Needs ``make franka-sim`` (the simulator's venv) and pylibfranka in .venv.

    python benchmarks/bench_franka.py [--host 127.0.19.1] [--lenient] [--record]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from _record import add_record_option, record

from pandalab import control, franka, loop
from pandalab.dynamics import PandaModel
from pandalab.protocol_sim import ProtocolSimulator, find_python
from pandalab.sim import PandaSim

GAINS = {"constant K_D (franka.FR3_DAMPING)": {"K_D": franka.FR3_DAMPING},
         "inertia-scaled K_D (the default)": {}}
BINS_US = np.arange(0.0, 2050.0, 50.0)      # histogram bins [us]


def _percentiles(x: np.ndarray) -> dict[str, float]:
    x = x[np.isfinite(x)] * 1e6
    return {"median_us": float(np.median(x)), "p99_us": float(np.percentile(x, 99)),
            "max_us": float(x.max())}


def _histogram(x: np.ndarray) -> list[int]:
    x = x[np.isfinite(x)] * 1e6
    counts, _ = np.histogram(np.clip(x, BINS_US[0], BINS_US[-1] - 1e-9), bins=BINS_US)
    return counts.tolist()


def on_fr3(host: str, strict: bool) -> tuple[dict, dict]:
    python = find_python()
    if python is None:
        raise SystemExit("no simulator venv: run 'make franka-sim'")
    timing, tracking = {}, {}
    with ProtocolSimulator(python, host, strict=strict, lifetime=600.0) as sim:
        q0 = franka.read_state(host).q
        tour = franka.tour(q0)
        for name, gains in GAINS.items():
            with PandaModel() as model:
                law = control.AdaptiveController(model, franka.CONTROL_PERIOD, **gains)
                load = os.getloadavg()[0]
                run = franka.run(host, law, tour, config=franka.FrankaConfig(max_error=None))
            log = run.log
            tracking[name] = {"rms_rad": log.tracking_rms(), "max_rad": log.max_error(),
                              "m_hat_kg": float(log.m_hat[-1]),
                              "max_error_per_joint_rad": np.abs(log.q - log.q_d).max(0).tolist()}
            timing[name] = {
                "load_average_1min": load, "duration_s": float(log.t[-1]),
                "loop_rate_hz": run.loop_rate(),
                "interval": _percentiles(run.interval), "cycle": _percentiles(run.cycle_time),
                "command_success_rate": run.command_success_rate(),
                "lowest_robot_success_rate": float(np.nanmin(run.success_rate[10:])),
                "lost_cycles": run.lost_cycles(), "reflexes": list(run.reflexes),
                "histogram_interval": _histogram(run.interval),
                "histogram_cycle": _histogram(run.cycle_time)}
        if sim.process.poll() is not None:
            raise SystemExit(f"the simulator died: {sim.log()[-2000:]}")
    return timing, {"tour_s": tour.duration, "q0": q0.tolist(), **tracking}


def on_pybullet(q0: np.ndarray) -> dict:
    tour = franka.tour(q0)
    out = {}
    for friction in (None, "dry"):
        for name, gains in GAINS.items():
            with PandaSim(seed=0, friction=friction) as sim, PandaModel() as model:
                sim.reset(q0)
                law = control.AdaptiveController(model, sim.dt, **gains)
                log = loop.run(sim, law, tour)
            out[f"{friction or 'no'} friction, {name}"] = {
                "rms_rad": log.tracking_rms(), "max_rad": log.max_error(),
                "m_hat_kg": float(log.m_hat[-1])}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.19.1", help="loopback address to serve on")
    parser.add_argument("--lenient", action="store_true",
                        help="franka-sim's checks off (the default is strict)")
    add_record_option(parser)
    args = parser.parse_args()
    start = time.perf_counter()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    timing, fr3 = on_fr3(args.host, not args.lenient)
    mode = "lenient" if args.lenient else "strict"
    print(f"\n(a) the loop on franka-sim, {mode} mode ({fr3['tour_s']:.1f} s tour)")
    for name, t in timing.items():
        print(f"  {name}: {t['loop_rate_hz']:.0f} Hz (load {t['load_average_1min']:.2f}); "
              f"between states median {t['interval']['median_us']:.0f} us, p99 "
              f"{t['interval']['p99_us']:.0f} us, max {t['interval']['max_us']:.0f} us; "
              f"software's share median {t['cycle']['median_us']:.0f} us, p99 "
              f"{t['cycle']['p99_us']:.0f} us, max {t['cycle']['max_us']:.0f} us")
        print(f"    command success rate {t['command_success_rate']:.4f} (robot's lowest "
              f"{t['lowest_robot_success_rate']:.3f}), {t['lost_cycles']} lost cycles, "
              f"reflexes {t['reflexes'] or 'none'}")
    pybullet = on_pybullet(np.array(fr3["q0"]))
    print("\n(b) tracking the tour: RMS and largest error [mrad], final m-hat [kg]")
    rows = []
    for name in GAINS:
        rows.append({"backend": "franka-sim FR3", "gains": name, **fr3[name]})
        for friction in ("no", "dry"):
            rows.append({"backend": f"PyBullet Panda, {friction} friction", "gains": name,
                         **pybullet[f"{friction} friction, {name}"]})
    for r in rows:
        print(f"  {r['backend']:32s} {r['gains']:34s} {1e3 * r['rms_rad']:8.2f} "
              f"{1e3 * r['max_rad']:8.2f} {r['m_hat_kg']:6.3f}")
    ratios = {}
    for name in GAINS:
        for friction in ("no", "dry"):
            ratio = fr3[name]["rms_rad"] / pybullet[f"{friction} friction, {name}"]["rms_rad"]
            ratios[f"{name}, vs PyBullet {friction} friction"] = ratio
            print(f"  FR3 / PyBullet ({friction} friction), {name}: {ratio:.2f}")
    worst = {name: [round(1e3 * e, 2) for e in fr3[name]["max_error_per_joint_rad"]]
             for name in GAINS}
    print(f"  FR3 largest error per joint [mrad]: {worst}")
    figures = {"mode": mode, "timing": timing, "tracking": rows, "rms_ratio_fr3_pybullet": ratios,
               "histogram_bins_us": BINS_US.tolist(), "tour_s": fr3["tour_s"]}
    print(f"\nbenchmark ran in {time.perf_counter() - start:.0f} s")
    if args.record:
        record("bench_franka", figures, options=vars(args), peers={
            "franka-sim 1.1.7": "libfranka's protocol over a MuJoCo FR3 (franky-sim 1.0.4's "
                                "model), strict checks, loopback",
            "pylibfranka 0.21.3": "the client (kIgnore: no real-time kernel)",
            "PyBullet": "PandaSim with the same law and tour"})


if __name__ == "__main__":
    main()
