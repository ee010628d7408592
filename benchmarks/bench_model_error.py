"""Which of the learned model's terms keeps the joint EKF from consistency.

The JointEKF on the learned model, with an unknown 2 kg payload in the hand, has
its NEES inside the 95 % band in fewer 0.1 s windows than the same filter on the
true model (bench_estimation). Here the learned model's terms are swapped for the
true ones one at a time (the mass matrix M, the Coriolis terms through the
Christoffel symbols, the gravity vector G), all through the same
``CachedModel(first_order=True)`` the loop uses, and the closed-loop Monte Carlo of
bench_estimation is run again: the peer is the filter on the whole learned model.
The last rows run the true model with a disturbance random walk that has nothing to
track, to show what a walk costs where the model is right.

    python benchmarks/bench_model_error.py [--runs 20] [--seconds 2] [--record]
"""

from __future__ import annotations

import argparse

import numpy as np
from _record import add_record_option, record
from bench_estimation import EKF_SETTINGS, make_filter

from pandalab import consistency, control, filter_trials
from pandalab.dynamics import PandaModel
from pandalab.joint_ekf import SETTINGS, UNKNOWN_PAYLOAD
from pandalab.learning import pretrained

LEARNED = EKF_SETTINGS["learned model, unknown 2 kg payload"]

CASES = (  # (the terms taken from the true model, the filter's settings)
    ("", LEARNED),
    ("M", LEARNED),
    ("C", LEARNED),
    ("G", LEARNED),
    ("MC", LEARNED),
    ("MC", {**LEARNED, "sigma_disturbance": 0.005}),
    ("MCG", LEARNED),
    ("MCG", {**LEARNED, "sigma_disturbance": 0.005}),
    ("MCG", {**SETTINGS["true"], **UNKNOWN_PAYLOAD}),
)


class MixedModel:
    """The learned model with some of its terms from the true model.

    ``true_terms`` holds the letters of the terms taken from ``true``: "M" (the mass
    matrix), "C" (the Christoffel symbols) and "G" (the gravity vector).
    """

    def __init__(self, learned, true: PandaModel, true_terms: str):
        self.learned, self.true, self.true_terms = learned, true, true_terms

    def mass_and_christoffel(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        M, Gamma = self.learned.mass_and_christoffel(q)
        return (self.true.mass_matrix(q) if "M" in self.true_terms else M,
                self.true.christoffel(q) if "C" in self.true_terms else Gamma)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        return (self.true if "G" in self.true_terms else self.learned).gravity(q)


def case_name(true_terms: str, settings: dict) -> str:
    learned = [t for t in "MCG" if t not in true_terms]
    terms = ("learned " + ", ".join(learned)) if learned else "all true"
    walk = settings["sigma_disturbance"]
    return f"{terms}; sigma_d {walk:g}, sigma_m {settings['sigma_payload']:g}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--seconds", type=float, default=2.0)
    add_record_option(parser)
    args = parser.parse_args()
    learned = pretrained.load()
    figures = {}
    print(f"NEES of the JointEKF's (q, dq), {args.runs} seeded closed-loop runs of "
          f"{args.seconds} s with an unknown 2 kg payload, per 0.1 s window")
    with PandaModel() as true:
        for true_terms, settings in CASES:
            model = control.CachedModel(MixedModel(learned, true, true_terms), first_order=True)
            trials = [filter_trials.run(make_filter("JointEKF", model, settings), model, seed,
                                        seconds=args.seconds, payload=2.0)
                      for seed in range(args.runs)]
            result = filter_trials.summary(trials)
            windows = consistency.window_means(np.mean([t.nees for t in trials], axis=0), 100)
            name = case_name(true_terms, settings)
            figures[name] = {"fraction_of_windows_inside": result["fraction_of_windows_inside"],
                             "lowest_window": windows.min(), "highest_window": windows.max(),
                             "median_window": result["median_window_nees"],
                             "joint_nees": result["joint_nees"]}
            print(f"  {name:44s} inside {100 * result['fraction_of_windows_inside']:3.0f} % "
                  f"of windows (band [{result['band_low']:.1f}, {result['band_high']:.1f}]), "
                  f"windows {windows.min():.1f} to {windows.max():.1f}; each joint: "
                  + " ".join(f"{x:.2f}" for x in result["joint_nees"]))
    if args.record:
        record("bench_model_error", {"joint_ekf_nees": figures}, options=vars(args), peers={
            "learned M, C, G": "the JointEKF on the whole learned model"})


if __name__ == "__main__":
    main()
