"""The object's estimate: accuracy and consistency of the landmark filters, and their cost.

Each seeded run places the pick and place's box (``task.OBJECT_SIZE``) anywhere in the
object region, holds the camera at the first search view and takes 20 detections
from the ``task.LOOK_AROUND`` poses in turn (PD + gravity on the joint filter's
estimate, 1 mrad encoder noise, 1 cm depth noise, the top face as the task detects
it). The same detections then go through

* the old filter: the landmark EKF of the position alone, its default noise, the
  camera pose taken as exact;
* the EKF with the pose's uncertainty from the joint filter's covariance and the
  detection noise measured below, three ways: without the error that all detections
  share, with its variance added to every detection's R, and with it as a state;
* the UKF: the same model in filterpy's unscented filter.

For each: the error after 1/5/10/20 detections (median over runs; and the largest
after 20), the fraction of runs whose true position lies in the filter's 95 %
ellipsoid (error' P^-1 error <= chi2.ppf(0.95, 3)) with its binomial 95 % band, and
the CPU time per update. Then the same detections from a wide prior (the region's
centre, 10 cm), where the first update linearises far from the object. Last, the
detection error split into what all runs share, what one run shares and what is
independent, which the filter's defaults are measured from.

    python benchmarks/bench_landmark.py [--runs 50] [--seed0 1000] [--depth-noise 0.01]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _record import add_record_option, record
from scipy import stats

from pandalab import filter_trials, kinematics, perception, task
from pandalab.dynamics import PandaModel
from pandalab.estimation import JointFilter
from pandalab.landmark import (
    SHARED_BIAS_DEPTH,
    SHARED_BIAS_PIXEL,
    LandmarkFilter,
    UnscentedLandmarkFilter,
)
from pandalab.sim import CameraConfig, PandaSim

SIGMA_Q = 1e-3
SETTLE = 150            # control periods at each pose before its picture
CHECKPOINTS = (1, 5, 10, 20)
CHI2_95 = float(stats.chi2.ppf(0.95, 3))
NOISE = {"sigma_pixel": 0.25, "sigma_depth": 0.0013}   # one detection's own [px], [m]
NO_BIAS = {"sigma_bias_pixel": 0.0, "sigma_bias_depth": 0.0}
INFLATED = {"sigma_pixel": float(np.hypot(NOISE["sigma_pixel"], SHARED_BIAS_PIXEL)),
            "sigma_depth": float(np.hypot(NOISE["sigma_depth"], SHARED_BIAS_DEPTH)), **NO_BIAS}
FILTERS = {
    "old filter (p only, pose exact)": (LandmarkFilter, NO_BIAS, False),
    "EKF, pose, no bias": (LandmarkFilter, {**NOISE, **NO_BIAS}, True),
    "EKF, pose, bias added to R": (LandmarkFilter, INFLATED, True),
    "EKF (pose + shared bias)": (LandmarkFilter, NOISE, True),
    "UKF (pose + shared bias)": (UnscentedLandmarkFilter, NOISE, True),
}
CALIBRATED = ("EKF (pose + shared bias)", "UKF (pose + shared bias)")


def scan(model: PandaModel, seed: int, depth_noise: float, n: int = 20) -> dict:
    """One run's detections with what the robot knows at each (K, q-hat, P_qq), and the
    truth (top face's centre, true camera pose)."""
    rng = np.random.default_rng(seed)
    xy = [rng.uniform(*task.OBJECT_REGION_X), rng.uniform(*task.OBJECT_REGION_Y)]
    camera = CameraConfig(depth_noise_std=depth_noise, rgb_noise_std=5.0)
    q_view = kinematics.ik(task.hand_down(task.SEARCH_VIEWS[0]), frame="camera", rng=0)
    looks = []
    with PandaSim(seed=seed, joint_noise_std=SIGMA_Q, camera=camera) as sim:
        box = sim.add_object([*xy, task.OBJECT_SIZE[2] / 2], 0.3, size=task.OBJECT_SIZE,
                             colour=task.OBJECT_COLOUR)
        sim.reset(q_view)
        joint_filter = JointFilter(sim.dt, SIGMA_Q, model=model, q0=q_view)
        for i in range(n):
            q_d = q_view.copy()
            q_d[:2] += task.LOOK_AROUND[i % len(task.LOOK_AROUND)]
            filter_trials.hold(sim, joint_filter, model, q_d, SETTLE)
            image = sim.camera_image()
            detection = perception.detect(image, task.OBJECT_COLOUR,
                                          nearest_face=task.TOP_FACE_BAND)
            looks.append({"detection": detection, "K": image.K, "q": joint_filter.q,
                          "P_q": joint_filter.P[:7, :7], "T": sim.camera_pose()})
        top = sim.object_pose(box)[0] + [0.0, 0.0, task.OBJECT_SIZE[2] / 2]
    return {"top": top, "looks": [k for k in looks if k["detection"] is not None]}


def run_filter(run: dict, cls, noise: dict, pose: bool, prior=None) -> tuple:
    """Errors [m] and NEES after each detection, and the CPU time of the updates [s]."""
    errors, nees, cpu = [], [], 0.0
    landmark = None if prior is None else cls(prior[0], prior[1], **noise)
    for look in run["looks"]:
        T = kinematics.fk(look["q"], "camera")
        extra = {"q": look["q"], "P_q": look["P_q"]} if pose else {}
        start = time.process_time()
        if landmark is None:
            landmark = cls.from_detection(look["detection"], look["K"], T, **extra, **noise)
        else:
            landmark.update(look["detection"], look["K"], T, **extra)
        cpu += time.process_time() - start
        e = landmark.p - run["top"]
        errors.append(float(np.linalg.norm(e)))
        nees.append(float(e @ np.linalg.solve(landmark.P, e)))
    return np.array(errors), np.array(nees), cpu / len(run["looks"])


def error_split(runs: list[dict]) -> dict:
    """The detection error z - h(top; true pose) split into its parts, (u, v, depth)."""
    E = np.array([[k["detection"].z - perception.project(r["top"], k["K"], k["T"])
                   for k in r["looks"]] for r in runs if len(r["looks"]) == 20])
    views = np.arange(E.shape[1]) % len(task.LOOK_AROUND)
    per_run = E.mean(axis=1)
    per_view = np.stack([E[:, views == v].mean(axis=1) for v in range(len(task.LOOK_AROUND))], 1)
    repeats = np.mean(views == 0) * E.shape[1]
    return {"mean over all runs": E.mean(axis=(0, 1)),
            "std of each run's mean": per_run.std(axis=0),
            "std of each view's mean about its run's": (per_view - per_run[:, None]).std((0, 1)),
            "std about each view's mean": (E - per_view[:, views]).std((0, 1))
            * np.sqrt(repeats / (repeats - 1))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=50)
    parser.add_argument("--seed0", type=int, default=1000)
    parser.add_argument("--depth-noise", type=float, default=0.01)
    add_record_option(parser)
    args = parser.parse_args()
    with PandaModel() as model:
        runs = [scan(model, seed, args.depth_noise)
                for seed in range(args.seed0, args.seed0 + args.runs)]
    missing = sum(20 - len(r["looks"]) for r in runs)
    low, high = (stats.binom.ppf(p, args.runs, 0.95) / args.runs for p in (0.025, 0.975))
    print(f"Object over {args.runs} seeded runs across the region, {args.depth_noise * 1e3:.0f} "
          f"mm depth noise ({missing} of {20 * args.runs} looks without a detection)")
    print(f"  {'filter':34s} {'median error [mm] after 1/5/10/20':>34s} {'max@20':>7s} "
          f"{'in 95 % ellipsoid after 1/5/10/20':>34s} {'CPU/update':>11s}")
    figures: dict = {"filters": {}, "wide_prior": {}}
    centre = np.array([np.mean(task.OBJECT_REGION_X), np.mean(task.OBJECT_REGION_Y),
                       task.OBJECT_SIZE[2]])
    for name, (cls, noise, pose) in FILTERS.items():
        results = [run_filter(r, cls, noise, pose) for r in runs]
        E = np.array([r[0][:20] for r in results if len(r[0]) >= 20])
        N = np.array([r[1][:20] for r in results if len(r[1]) >= 20])
        cpu = float(np.mean([r[2] for r in results]))
        median = [1e3 * np.median(E[:, n - 1]) for n in CHECKPOINTS]
        inside = [float(np.mean(N[:, n - 1] <= CHI2_95)) for n in CHECKPOINTS]
        print(f"  {name:34s} {' '.join(f'{m:8.2f}' for m in median)} {1e3 * E[:, -1].max():7.2f} "
              f"{' '.join(f'{100 * c:7.0f} %' for c in inside)} {1e6 * cpu:8.0f} µs")
        figures["filters"][name] = {
            **{f"error_after_{n}_mm": m for n, m in zip(CHECKPOINTS, median, strict=True)},
            "max_error_after_20_mm": 1e3 * float(E[:, -1].max()),
            **{f"inside_after_{n}_pct": 100 * c for n, c in zip(CHECKPOINTS, inside, strict=True)},
            "update_us": 1e6 * cpu}
    print(f"  a consistent filter's fraction inside lies in [{100 * low:.0f} %, "
          f"{100 * high:.0f} %] in 95 % of sets of {args.runs} runs; target: 90-99 %, "
          "error <= 5 mm after <= 20 detections")
    figures["coverage_band_pct"] = [100 * low, 100 * high]

    print("\nFrom a wide prior: the region's centre, 10 cm (no first back-projection)")
    for name in CALIBRATED:
        cls, noise, pose = FILTERS[name]
        results = [run_filter(r, cls, noise, pose, prior=(centre, 0.1)) for r in runs]
        E = np.array([r[0][:5] for r in results])
        N = np.array([r[1][:5] for r in results])
        row = {"error_after_1_mm": 1e3 * float(np.median(E[:, 0])),
               "error_after_5_mm": 1e3 * float(np.median(E[:, 4])),
               "inside_after_1_pct": 100 * float(np.mean(N[:, 0] <= CHI2_95)),
               "inside_after_5_pct": 100 * float(np.mean(N[:, 4] <= CHI2_95))}
        figures["wide_prior"][name] = row
        print(f"  {name:34s} median error after 1: {row['error_after_1_mm']:6.2f} mm, after 5: "
              f"{row['error_after_5_mm']:5.2f} mm; inside after 1: "
              f"{row['inside_after_1_pct']:3.0f} %, after 5: {row['inside_after_5_pct']:3.0f} %")

    split = error_split(runs)
    print("\nDetection error z - h(true top; true pose), (u [px], v [px], depth [mm])")
    for name, value in split.items():
        print(f"  {name:42s} {value[0]:6.2f} {value[1]:6.2f} {1e3 * value[2]:6.2f}")
    figures["detection_error"] = {name: {"u_px": v[0], "v_px": v[1], "depth_mm": 1e3 * v[2]}
                                  for name, v in split.items()}
    if args.record:
        record("bench_landmark", figures, options=vars(args), peers={
            "old filter": "the landmark EKF of the position alone, pose taken as exact",
            "UKF": "filterpy's UnscentedKalmanFilter, MerweScaledSigmaPoints"})


if __name__ == "__main__":
    main()
