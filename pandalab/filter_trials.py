r"""Closed-loop trials of a joint filter against the simulator's truth.

A filter's covariance can only be checked where the true state is known: in
simulation. :func:`run` does what a consistency test of a joint filter needs,
in the loop where the filter is used: PD control with gravity compensation acts
on the filter's own estimate, tracking :math:`q_\text{ready} + 0.3\sin(\pi t)` on
every joint, with Gaussian encoder noise, and a payload in the hand that the
filter is not told about. At every period it records the NEES of the
:math:`(q, \dot q)` estimate (:mod:`pandalab.consistency`), the NIS of the
reading, the estimate's error and the reading's. :func:`summary` turns seeded
trials into the figures of a Monte Carlo consistency test.

Examples
--------
>>> from pandalab.dynamics import PandaModel
>>> from pandalab.estimation import JointFilter
>>> with PandaModel() as model:
...     def build(q, rng):
...         return JointFilter(1e-3, 1e-3, model=model, q0=q)
...     trial = run(build, model, seed=0, seconds=0.05)
>>> trial.nees.shape, trial.error.shape
((50,), (50, 14))
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pandalab import consistency, robot
from pandalab._checks import as_float_in, as_positive
from pandalab.sim import PandaSim

N = robot.N_JOINTS

GAINS_P = np.array([300, 300, 300, 300, 60, 60, 20.0])
"""Proportional gains of the trial's controller [N m/rad]."""

GAINS_D = np.array([30, 30, 30, 30, 6, 6, 2.0])
"""Derivative gains of the trial's controller [N m s/rad]."""


@dataclass(frozen=True)
class FilterTrial:
    """What one trial recorded, one row per control period.

    Attributes
    ----------
    nees : ndarray, shape (K,)
        :math:`e^\\top P^{-1} e` of the estimate after the update, :math:`e = [q -
        \\hat q, \\dot q - \\hat{\\dot q}]`, with :math:`P`'s leading (14, 14) block.
    nis : ndarray, shape (K,)
        The reading's NIS before the update (``mahalanobis2``).
    joint_nees : ndarray, shape (K, 7)
        Each joint's own NEES, that of :math:`(q_i - \\hat q_i, \\dot q_i - \\hat{\\dot
        q}_i)` with its (2, 2) block of :math:`P`: 2 on average for a consistent
        filter; it says which joints a wrong :math:`Q` misjudges.
    error : ndarray, shape (K, 14)
        :math:`e` [rad, rad/s].
    reading_error : ndarray, shape (K, 7)
        The reading's error [rad].
    finite_difference_error : ndarray, shape (K, 7)
        The error of the reading's one-step finite difference [rad/s] (the first
        row: the reading over one period from rest).
    payload_estimate : ndarray, shape (K,) or None
        The filter's mass estimate [kg], for a filter with a mass state
        (``has_payload_state``).
    payload_std : ndarray, shape (K,) or None
        Its standard deviation [kg].
    rejected : int
        Readings the filter's gate refused.
    """

    nees: np.ndarray
    nis: np.ndarray
    joint_nees: np.ndarray
    error: np.ndarray
    reading_error: np.ndarray
    finite_difference_error: np.ndarray
    payload_estimate: np.ndarray | None
    payload_std: np.ndarray | None
    rejected: int


def run(make_filter: Callable[[np.ndarray, np.random.Generator], object], model, seed: int,
        *, seconds: float = 2.0, payload: float = 0.0, sigma_q: float = 1e-3) -> FilterTrial:
    """One closed-loop trial.

    Parameters
    ----------
    make_filter : callable
        ``make_filter(q, rng)`` returns the filter for an arm at rest at ``q``, its
        initial estimate drawn (with ``rng``) from its own prior: a
        :class:`~pandalab.estimation.JointFilter` or a
        :class:`~pandalab.joint_ekf.JointEKF`.
    model : object with ``gravity(q)``
        The controller's arm model (the filter's, as a rule).
    seed : int
        Seeds the simulator's noise and ``rng`` (``10_000 + seed``).
    seconds : float
        Simulated time [s], in (0, 60].
    payload : float
        Point mass in the hand [kg], in [0, 3], unknown to the filter.
    sigma_q : float
        Encoder noise [rad], in (0, 0.01].
    """
    seconds = as_float_in(seconds, "seconds", 0.0, 60.0, "s", open_lower=True)
    sigma_q = as_float_in(sigma_q, "sigma_q", 0.0, 0.01, "rad", open_lower=True)
    as_positive(payload, "payload", robot.RATED_PAYLOAD_KG, allow_zero=True)
    rng = np.random.default_rng(10_000 + seed)
    rows: dict[str, list] = {k: [] for k in ("nees", "nis", "joint_nees", "error", "z", "q",
                                             "dq", "mass")}
    with PandaSim(seed=seed, joint_noise_std=sigma_q) as sim:
        if payload > 0:      # (an empty hand as the simulator builds it)
            sim.set_payload(payload)
        joint_filter = make_filter(sim.q, rng)
        with_mass = getattr(joint_filter, "has_payload_state", False)
        for _ in range(int(round(seconds / sim.dt))):
            z = sim.read_joints().q
            rows["nis"].append(joint_filter.mahalanobis2(z))
            joint_filter.update(z)
            q_hat, dq_hat = joint_filter.q, joint_filter.dq
            error = np.r_[sim.q - q_hat, sim.dq - dq_hat]
            P = joint_filter.P
            rows["nees"].append(consistency.normalised_error(error, P[:14, :14]))
            rows["joint_nees"].append(_joint_nees(error, P))
            for key, value in (("error", error), ("z", z), ("q", sim.q), ("dq", sim.dq)):
                rows[key].append(value)
            if with_mass:
                rows["mass"].append((joint_filter.payload_estimate, joint_filter.payload_std))
            target = robot.Q_READY + 0.3 * np.sin(np.pi * sim.t)
            sim.step(model.gravity(q_hat) + GAINS_P * (target - q_hat) - GAINS_D * dq_hat)
            joint_filter.predict(sim.tau_commanded)
    z, q = np.array(rows["z"]), np.array(rows["q"])
    finite_difference = np.diff(np.vstack([q[:1], z]), axis=0) / sim.dt
    mass = np.array(rows["mass"]) if with_mass else None
    return FilterTrial(np.array(rows["nees"]), np.array(rows["nis"]),
                       np.array(rows["joint_nees"]), np.array(rows["error"]),
                       z - q, finite_difference - np.array(rows["dq"]),
                       None if mass is None else mass[:, 0],
                       None if mass is None else mass[:, 1], joint_filter.rejected)


def _joint_nees(error: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Each joint's NEES with the inverse of its (2, 2) block, in closed form."""
    e_q, e_dq, idx = error[:N], error[N:], np.arange(N)
    a, b, c = P[idx, idx], P[idx, idx + N], P[idx + N, idx + N]
    return (c * e_q**2 - 2 * b * e_q * e_dq + a * e_dq**2) / (a * c - b**2)


def hold(sim: PandaSim, joint_filter, model, q_d: np.ndarray, steps: int) -> None:
    """Drive ``sim`` towards ``q_d`` for ``steps`` periods with the trial's controller
    (PD + gravity on ``joint_filter``'s estimate), the filter reading and predicting."""
    for _ in range(steps):
        joint_filter.update(sim.read_joints().q)
        q_hat, dq_hat = joint_filter.q, joint_filter.dq
        sim.step(model.gravity(q_hat) + GAINS_P * (q_d - q_hat) - GAINS_D * dq_hat)
        joint_filter.predict(sim.tau_commanded)


def summary(trials: list[FilterTrial], window: int = 100, skip: int = 500) -> dict:
    """The Monte Carlo figures of seeded trials of one filter.

    Returns a dict: the run-averaged NEES per ``window`` periods, its median, its
    smallest and largest windows (``window_nees_range``) and the fraction of windows
    inside the two-sided 95 % band of ``len(trials)`` runs (``band_low``,
    ``band_high``); the same fraction for the NIS; the readings the
    gate refused; and, after the first ``skip`` periods, how many times lower the
    estimate's RMS errors are than the readings' (``q_below_raw``) and than their
    finite differences' (``dq_below_finite_differences``); and each joint's NEES
    averaged over the runs and those periods (``joint_nees``, a list of 7; 2 each for a
    consistent filter).
    """
    runs = len(trials)
    nees, nis = (consistency.window_means(np.mean([getattr(t, k) for t in trials], axis=0),
                                          window) for k in ("nees", "nis"))
    low, high = consistency.chi2_band(2 * N, runs)
    error = np.concatenate([t.error[skip:] for t in trials])
    reading = np.concatenate([t.reading_error[skip:] for t in trials])
    finite_difference = np.concatenate([t.finite_difference_error[skip:] for t in trials])
    return {"median_window_nees": float(np.median(nees)),
            "window_nees_range": [float(nees.min()), float(nees.max())],
            "fraction_of_windows_inside": consistency.fraction_inside(nees, (low, high)),
            "band_low": low, "band_high": high,
            "nis_fraction_inside": consistency.fraction_inside(
                nis, consistency.chi2_band(N, runs)),
            "readings_refused": int(sum(t.rejected for t in trials)),
            "q_below_raw": _rms(reading) / _rms(error[:, :N]),
            "dq_below_finite_differences": _rms(finite_difference) / _rms(error[:, N:]),
            "joint_nees": np.mean([t.joint_nees[skip:] for t in trials], axis=(0, 1)).tolist()}


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2)))
