"""Accuracy of the joint filter and of the object's localisation, beside their baselines.

Joint filter, at sigma = 1 mrad, on one closed-loop tracking run: RMS errors of
the model-based Kalman filter against the raw readings, one-step finite
differences and a constant-velocity Kalman filter run on the same readings.
Object: the landmark EKF's error after each of 20 detections with 1 cm depth
noise, against a single back-projected detection.

Consistency of the joint filters that run in the loop, against the simulator's
truth: the NEES of the (q, dq) estimate averaged over --nees-runs seeded closed-loop
runs, per 0.1 s window, against the two-sided 95 % chi-square band of that average,
and the NIS of the readings against its band; for the baseline JointFilter and for
JointEKF, with the true model, and with the learned model while an unknown 2 kg
payload is in the hand; then for JointEKF with the learned model and its bootstrap
ensemble (joint_ekf.SETTINGS["learned_ensemble"]). Each filter's initial estimate is
drawn from its own prior. The JointEKF's test is then repeated on --seed-sets
disjoint sets of --nees-runs seeds: the windows of one run are correlated (its
estimate error persists for longer than a window), so the fraction of windows inside
the band scatters from one set of runs to the next, for a consistent filter too. All
the sets' runs are then taken as one Monte Carlo: its band is narrower, so it tells
a filter's bias from the scatter of its sets.

Rare starts: with the true model and the unknown 2 kg payload, the JointEKF to first
order in the payload mass (second_order=False) beside the default, on --rare-sets
more sets of --nees-runs seeds from 200: how many sets each keeps at or above 90 %
of windows inside the band.

    python benchmarks/bench_estimation.py [--seconds 2] [--seeds 3] [--nees-runs 20]
                                          [--seed-sets 5] [--rare-sets 10]
"""

from __future__ import annotations

import argparse

import numpy as np
from _record import add_record_option, record

from pandalab import control, filter_trials, kinematics, perception, robot, task
from pandalab.dynamics import PandaModel
from pandalab.estimation import JointFilter
from pandalab.joint_ekf import SETTINGS, UNKNOWN_PAYLOAD, JointEKF
from pandalab.landmark import LandmarkFilter
from pandalab.learning import pretrained
from pandalab.sim import CameraConfig, PandaSim

SIGMA_Q = 1e-3
KP, KD = filter_trials.GAINS_P, filter_trials.GAINS_D
RED = (0.85, 0.1, 0.1, 1.0)


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2)))


def move(sim: PandaSim, joint_filter: JointFilter, model: PandaModel, q_d_of_t, steps: int,
         log: dict | None = None) -> None:
    """PD + gravity on the filter's estimate; optionally log truth, readings and torques."""
    for _ in range(steps):
        z = sim.read_joints().q
        joint_filter.update(z)
        q_hat, dq_hat = joint_filter.q, joint_filter.dq
        sim.step(model.gravity(q_hat) + KP * (q_d_of_t(sim.t) - q_hat) - KD * dq_hat)
        if log is not None:
            for key, value in (("q", sim.q), ("dq", sim.dq), ("z", z), ("tau", sim.tau_commanded),
                               ("q_hat", q_hat), ("dq_hat", dq_hat)):
                log[key].append(value)
        joint_filter.predict(sim.tau_commanded)


def joint_filter_errors(model: PandaModel, seconds: float, seed: int) -> dict[str, tuple]:
    log = {k: [] for k in ("q", "dq", "z", "tau", "q_hat", "dq_hat")}
    with PandaSim(seed=seed, joint_noise_std=SIGMA_Q) as sim:
        move(sim, JointFilter(sim.dt, SIGMA_Q, model=model), model,
             lambda t: robot.Q_READY + 0.3 * np.sin(np.pi * t), int(seconds / sim.dt), log)
    log = {k: np.array(v) for k, v in log.items()}
    # The truth logged with a step is the state after it; the estimate was before it.
    q_true, dq_true = log["q"][:-1], log["dq"][:-1]
    q_hat, dq_hat, z = log["q_hat"][1:], log["dq_hat"][1:], log["z"][1:]
    cv = JointFilter(1e-3, SIGMA_Q, sigma_acc=20.0)
    cv_q, cv_dq = [], []
    for z_k, tau_k in zip(log["z"], log["tau"], strict=True):
        cv.update(z_k)
        cv_q.append(cv.q)
        cv_dq.append(cv.dq)
        cv.predict(tau_k)
    skip = 500  # 0.5 s for the filters to converge
    fd = np.diff(log["z"], axis=0) / 1e-3
    return {
        "raw readings / finite differences": (rms(z[skip:] - q_true[skip:]),
                                              rms(fd[skip:] - dq_true[skip:])),
        "constant-velocity KF": (rms(np.array(cv_q)[1:][skip:] - q_true[skip:]),
                                 rms(np.array(cv_dq)[1:][skip:] - dq_true[skip:])),
        "model-based KF (pandalab)": (rms(q_hat[skip:] - q_true[skip:]),
                                      rms(dq_hat[skip:] - dq_true[skip:])),
    }


def object_errors(model: PandaModel, seed: int, n_detections: int = 20) -> tuple[float, list]:
    """Error of one back-projected detection and of the EKF after each detection [m]."""
    camera = CameraConfig(depth_noise_std=0.01, rgb_noise_std=5.0)
    views = [(0, 0), (0.1, 0), (-0.1, 0), (0, 0.08), (0, -0.08)]
    with PandaSim(seed=seed, joint_noise_std=SIGMA_Q, camera=camera) as sim:
        box = sim.add_object([0.42, 0.06, 0.02], 0.3, colour=RED)
        joint_filter = JointFilter(sim.dt, SIGMA_Q, model=model)
        landmark, single, errors = None, None, []
        for i in range(n_detections):
            q_view = robot.Q_READY + np.r_[views[i % len(views)], np.zeros(5)]
            move(sim, joint_filter, model, lambda t, q=q_view: q, 150)
            image = sim.camera_image()
            T = kinematics.fk(joint_filter.q, "camera")
            det = perception.detect(image, RED)
            top = sim.object_pose(box)[0] + [0, 0, 0.02]
            if landmark is None:
                p0 = perception.back_project(det.u, det.v, det.depth, image.K, T)
                single = float(np.linalg.norm(p0 - top))
                landmark = LandmarkFilter(p0)
            else:
                landmark.update(det, image.K, T)
            errors.append(float(np.linalg.norm(landmark.p - top)))
    return single, errors


EKF_SETTINGS = {  # the hand empty (the software knows it), or holding an unknown mass
    "true model": SETTINGS["true"],
    "true model, unknown 2 kg payload": {**SETTINGS["true"], **UNKNOWN_PAYLOAD},
    "learned model, unknown 2 kg payload": {**SETTINGS["learned"], **UNKNOWN_PAYLOAD},
    "learned model + ensemble, unknown 2 kg payload": {**SETTINGS["learned_ensemble"],
                                                             **UNKNOWN_PAYLOAD},
}


def make_filter(kind: str, model, ekf_settings: dict):
    """The factory of the filter ``kind`` ("JointFilter" or "JointEKF") for
    :func:`pandalab.filter_trials.run`: its initial estimate drawn from its own prior
    about the true state ``q`` at rest."""
    def build(q: np.ndarray, rng: np.random.Generator):
        q0 = q + rng.normal(0.0, SIGMA_Q, robot.N_JOINTS)
        if kind == "JointFilter":       # prior velocity std 0.1 rad/s
            return JointFilter(1e-3, SIGMA_Q, model=model, q0=q0,
                               dq0=rng.normal(0.0, 0.1, robot.N_JOINTS))
        return JointEKF(1e-3, SIGMA_Q, model=model, q0=q0,
                        dq0=rng.normal(0.0, 0.01, robot.N_JOINTS), **ekf_settings)
    return build


def closed_loop_trials(kind: str, model, seconds: float, runs: int, payload: float,
                       ekf_settings: dict, first_seed: int = 0) -> list:
    """``runs`` trials of :func:`pandalab.filter_trials.run`, seeds from ``first_seed``."""
    build = make_filter(kind, model, ekf_settings)
    return [filter_trials.run(build, model, seed, seconds=seconds, payload=payload,
                              sigma_q=SIGMA_Q)
            for seed in range(first_seed, first_seed + runs)]


def pick_and_place_errors(joint_filter: str, seeds: int) -> dict:
    """Estimation errors of the joint filter along default pick and places, and what
    the task made of them (medians over ``seeds`` runs)."""
    rows = []
    for seed in range(seeds):
        result = task.pick_and_place([0.45, -0.2], 0.8, seed=seed, joint_filter=joint_filter)
        log = result.log
        rows.append((1e3 * rms(log.q_est - log.q), rms(log.dq_est - log.dq), result.success,
                     1e3 * result.placement_error_m, result.mass_estimate_kg,
                     result.wall_time_s / result.sim_time_s))
    q, dq, success, placement, mass, wall = zip(*rows, strict=True)
    return {"q_rms_mrad": float(np.median(q)), "dq_rms_rad_s": float(np.median(dq)),
            "successes": int(sum(success)), "placement_error_mm": float(np.median(placement)),
            "mass_estimate_kg": float(np.median(mass)), "wall_over_sim": float(np.median(wall))}


RARE_FIRST_SEED = 200
"""First seed of the rare-starts test, past the seed sets (0-99) and the seeds the
ensemble's gain was chosen on (100-139)."""


def rare_starts(model: PandaModel, args: argparse.Namespace) -> dict:
    """The true model's JointEKF with an unknown 2 kg payload, to first and to second
    order in the mass, on ``args.rare_sets`` sets of ``args.nees_runs`` seeds."""
    case = "true model, unknown 2 kg payload"
    print(f"\nRare starts: {case}, {args.rare_sets} sets of {args.nees_runs} runs from "
          f"seed {RARE_FIRST_SEED}; windows inside the band, per set")
    figures = {}
    for name, second_order in (("first order in the mass", False),
                               ("second order (default)", True)):
        fractions = [filter_trials.summary(closed_loop_trials(
            "JointEKF", model, args.seconds, args.nees_runs, 2.0,
            {**EKF_SETTINGS[case], "second_order": second_order},
            first_seed=RARE_FIRST_SEED + k * args.nees_runs))["fraction_of_windows_inside"]
            for k in range(args.rare_sets)]
        at_target = sum(f >= 0.9 - 1e-9 for f in fractions)
        figures[name] = {"fractions_inside": fractions, "mean": float(np.mean(fractions)),
                         "sets_at_or_above_90_percent": at_target}
        print(f"  {name:26s} " + " ".join(f"{100 * f:3.0f} %" for f in fractions)
              + f"; {at_target} of {args.rare_sets} sets at >= 90 %")
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--nees-runs", type=int, default=20)
    parser.add_argument("--seed-sets", type=int, default=5)
    parser.add_argument("--rare-sets", type=int, default=10)
    parser.add_argument("--pick-and-place-seeds", type=int, default=3)
    add_record_option(parser)
    args = parser.parse_args()
    with PandaModel() as model:
        runs = [joint_filter_errors(model, args.seconds, seed) for seed in range(args.seeds)]
        print(f"Joint state at sigma = {SIGMA_Q * 1e3:.0f} mrad, {args.seeds} seeded runs "
              f"of {args.seconds} s (median over runs)")
        print(f"  {'estimator':36s} {'q RMS [mrad]':>13s} {'dq RMS [rad/s]':>15s}")
        medians = {name: np.median([r[name] for r in runs], axis=0) for name in runs[0]}
        for name, (e_q, e_dq) in medians.items():
            print(f"  {name:36s} {1e3 * e_q:13.3f} {e_dq:15.4f}")
        raw_q, raw_dq = medians["raw readings / finite differences"]
        ours_q, ours_dq = medians["model-based KF (pandalab)"]
        print(f"  improvement over raw: q {raw_q / ours_q:.1f}x (target >= 5), "
              f"dq {raw_dq / ours_dq:.0f}x (target >= 10)")

        figures: dict = {"joint_state_rms": {
            name: {"q_mrad": 1e3 * e_q, "dq_rad_s": e_dq} for name, (e_q, e_dq) in medians.items()},
            "improvement_over_raw": {"q": raw_q / ours_q, "dq": raw_dq / ours_dq},
            "object_mm": []}

        print("\nObject position with 1 cm depth noise and 1 mrad joint noise [mm]")
        print(f"  {'seed':>4s} {'1 detection':>12s} {'EKF after 5':>12s} {'after 20':>9s}")
        for seed in range(args.seeds):
            single, errors = object_errors(model, seed)
            print(f"  {seed:4d} {1e3 * single:12.2f} {1e3 * errors[4]:12.2f} "
                  f"{1e3 * errors[-1]:9.2f}")
            figures["object_mm"].append({"seed": seed, "one_detection": 1e3 * single,
                                         "ekf_after_5": 1e3 * errors[4],
                                         "ekf_after_20": 1e3 * errors[-1]})
        print("  target: <= 5 mm after <= 20 detections")

        print(f"\nJoint filter consistency in the loop: NEES of (q, dq) averaged over "
              f"{args.nees_runs} seeded runs of {args.seconds} s, per 0.1 s window "
              "(target: inside the 95 % band in >= 90 % of windows)")
        figures["joint_filter_nees"] = {}
        ensemble = pretrained.load_ensemble()
        learned = control.CachedModel(ensemble.model, first_order=True)
        cases = (("true model", model, 0.0, EKF_SETTINGS["true model"]),
                 ("true model, unknown 2 kg payload", model, 2.0,
                  EKF_SETTINGS["true model, unknown 2 kg payload"]),
                 ("learned model, unknown 2 kg payload", learned, 2.0,
                  EKF_SETTINGS["learned model, unknown 2 kg payload"]),
                 ("learned model + ensemble, unknown 2 kg payload", learned, 2.0,
                  {**EKF_SETTINGS["learned model + ensemble, unknown 2 kg payload"],
                   "ensemble": ensemble}))
        first_set = {}       # the JointEKF's trials on seeds 0 to nees_runs - 1
        for case, arm, payload, settings in cases:
            # (the ensemble is an option of JointEKF's only)
            for kind in ("JointEKF",) if "ensemble" in case else ("JointFilter", "JointEKF"):
                trials = closed_loop_trials(kind, arm, args.seconds, args.nees_runs, payload,
                                            settings)
                result = filter_trials.summary(trials)
                figures["joint_filter_nees"][f"{case}: {kind}"] = result
                if kind == "JointEKF":
                    first_set[case] = trials
                print(f"  {case + ': ' + kind:48s} median {result['median_window_nees']:9.1f}, "
                      f"band [{result['band_low']:.1f}, {result['band_high']:.1f}], inside "
                      f"{100 * result['fraction_of_windows_inside']:3.0f} % of windows; NIS "
                      f"inside {100 * result['nis_fraction_inside']:3.0f} %; gate refused "
                      f"{result['readings_refused']} readings; q {result['q_below_raw']:.1f}x "
                      f"below raw, dq {result['dq_below_finite_differences']:.0f}x below "
                      "finite differences")
                print(f"  {'':48s} each joint's NEES of (q_i, dq_i), 2 if consistent: "
                      + " ".join(f"{x:.2f}" for x in result["joint_nees"]))
        runs = args.seed_sets * args.nees_runs
        print(f"\nThe JointEKF's test on {args.seed_sets} disjoint sets of {args.nees_runs} "
              "seeds (the first set is the one above): windows inside the band; then on "
              f"all {runs} runs as one Monte Carlo, whose narrower band tells a filter's "
              "bias from the scatter of its sets")
        figures["joint_ekf_seed_sets"] = {}
        for case, arm, payload, settings in cases:
            sets = [first_set[case]] + [
                closed_loop_trials("JointEKF", arm, args.seconds, args.nees_runs, payload,
                                   settings, first_seed=k * args.nees_runs)
                for k in range(1, args.seed_sets)]
            fractions = [filter_trials.summary(trials)["fraction_of_windows_inside"]
                         for trials in sets]
            pooled = filter_trials.summary([trial for trials in sets for trial in trials])
            low, high = pooled["window_nees_range"]
            figures["joint_ekf_seed_sets"][case] = {
                "fractions_inside": fractions, "mean": float(np.mean(fractions)),
                "sets_at_or_above_90_percent": sum(f >= 0.9 - 1e-9 for f in fractions),
                f"all {runs} runs": {
                    "band": [pooled["band_low"], pooled["band_high"]],
                    "window_nees_range": pooled["window_nees_range"],
                    "fraction_inside": pooled["fraction_of_windows_inside"]}}
            print(f"  {case:48s} " + " ".join(f"{100 * f:3.0f} %" for f in fractions)
                  + f"; mean {100 * np.mean(fractions):.0f} %")
            print(f"  {'':48s} all {runs} runs: band [{pooled['band_low']:.1f}, "
                  f"{pooled['band_high']:.1f}], windows {low:.1f}-{high:.1f}, "
                  f"inside {100 * pooled['fraction_of_windows_inside']:3.0f} %")
        figures["rare_starts"] = rare_starts(model, args)
        print(f"\nAlong a pick and place (default options, 0.8 kg object, median of "
              f"{args.pick_and_place_seeds} seeds): what the baseline's dropped terms and "
              "missing disturbance state cost")
        print(f"  {'joint filter':14s} {'q RMS [mrad]':>13s} {'dq RMS [rad/s]':>15s} "
              f"{'placed':>7s} {'placement [mm]':>15s} {'m-hat [kg]':>11s} {'wall/sim':>9s}")
        figures["pick_and_place"] = {}
        for name in ("kalman", "ekf"):
            row = pick_and_place_errors(name, args.pick_and_place_seeds)
            figures["pick_and_place"][name] = row
            print(f"  {name:14s} {row['q_rms_mrad']:13.3f} {row['dq_rms_rad_s']:15.4f} "
                  f"{row['successes']:4d}/{args.pick_and_place_seeds:<2d} "
                  f"{row['placement_error_mm']:15.1f} {row['mass_estimate_kg']:11.3f} "
                  f"{row['wall_over_sim']:9.2f}")
    if args.record:
        record("bench_estimation", figures, options=vars(args), peers={
            "raw readings / finite differences, constant-velocity KF": "joint state baselines",
            "one back-projected detection": "the object's baseline"})


if __name__ == "__main__":
    main()
