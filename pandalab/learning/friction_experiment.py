r"""The friction experiment: static friction per joint from breakaway torques.

At a PD rest (:mod:`pandalab.learning.rest`) a torque step on one joint, bisected
from both sides, finds where the joint breaks away
(:func:`estimate_static_friction`): the static levels :math:`\mu` the compensations
of the gravity and mass experiments may use instead of the identified prior.
"""

from __future__ import annotations

import numpy as np

from pandalab import robot
from pandalab._checks import as_count, as_positive
from pandalab.friction import JointFriction
from pandalab.learning.rest import (
    MAX_STEPS,
    _inside_limits,
    _rest_options,
    _run_all,
    _seeds,
    _sim_options,
    _warn_dropped,
    sample_targets,
    settle,
)
from pandalab.sim import PandaSim

N = robot.N_JOINTS


# -- friction ------------------------------------------------------------------------
def estimate_static_friction(n_configs: int = 2, *, seed: int = 0,
                             friction: str | JointFriction | None = "dry",
                             joint_noise_std: float = 0.0, torque_max: float = 3.0,
                             iterations: int = 10, steps: int = 100,
                             progress: bool = True) -> np.ndarray:
    r"""Static friction per joint from breakaway torques, found by bisection.

    At a PD rest the arm is held open-loop by its rest torque
    :math:`\tau_{\text{rest}}`, which the unknown static friction :math:`f_s`
    balances: :math:`\tau_{\text{rest}} - G = -f_s`. A step :math:`\pm\Delta` on
    joint j starts it moving once :math:`\Delta_\pm = \mu_j \pm f_{s,j}`, so

    .. math:: \hat\mu_j = \tfrac12 (\Delta_+ + \Delta_-)

    whatever :math:`f_s`. Each :math:`\Delta_\pm` is bisected on
    ``[0, torque_max]``: a step "moves" the joint if, after ``steps`` steps, its
    reading is more than :math:`\max(10^{-5}, 6\sigma)` rad from where it started
    (above the solver's creep under stiction). The resolution is about
    :math:`2 M_{jj}\,\epsilon / (\text{steps}\,\Delta t)^2` N m, a few percent of
    :math:`\mu` for the shoulder.

    Parameters
    ----------
    n_configs : int
        Rest configurations to average over, >= 1.
    seed, friction, joint_noise_std, progress
        As for :func:`~pandalab.learning.gravity_experiment.collect_gravity`.
    torque_max : float
        Upper end of the bisection [N m], in (0, 12].
    iterations : int
        Bisection steps, >= 1.
    steps : int
        Duration of each torque step [steps], >= 2.

    Returns
    -------
    ndarray, shape (7,)
        Estimated static levels [N m].
    """
    n_configs = as_count(n_configs, "n_configs", 1)
    sim_options = _sim_options(friction, joint_noise_std, 0.0)
    options = dict(torque_max=as_positive(torque_max, "torque_max", 12.0),
                   iterations=as_count(iterations, "iterations", 1, 100),
                   steps=as_count(steps, "steps", 2, MAX_STEPS),
                   threshold=max(1e-5, 6.0 * joint_noise_std),
                   rest=_rest_options(None, 50, 3000, joint_noise_std, 0.0))
    targets_rng, noise_seed = _seeds(seed)
    levels = _run_all(_breakaway_levels, sample_targets(n_configs, targets_rng), noise_seed,
                      sim_options, options, progress, "breakaway")
    levels = [mu for mu in levels if mu is not None]
    _warn_dropped(n_configs - len(levels), n_configs)
    if not levels:
        raise RuntimeError("no configuration came to rest: no friction estimate")
    return np.mean(levels, axis=0)


def _breakaway_levels(sim: PandaSim, q_d: np.ndarray, *, rest: dict,
                      **bisection) -> np.ndarray | None:
    """Mean of the upward and downward breakaway steps of every joint at one rest [N m]."""
    sim.reset(q_d)
    at = settle(sim, q_d, **rest)
    if at is None:
        return None
    q_rest = _inside_limits(sim.q)
    return np.array([np.mean([_breakaway(sim, q_rest, at.tau, j, side, **bisection)
                              for side in (1.0, -1.0)]) for j in range(N)])


def _breakaway(sim: PandaSim, q_rest: np.ndarray, tau_rest: np.ndarray, joint: int,
               side: float, *, torque_max: float, iterations: int, steps: int,
               threshold: float) -> float:
    """Bisect the smallest step on ``joint`` (sign ``side``) that sets it moving [N m]."""
    lo, hi = 0.0, torque_max
    for _ in range(iterations):
        mid = (lo + hi) / 2
        tau = tau_rest.copy()
        tau[joint] += side * mid
        sim.reset(q_rest)
        start = sim.read_joints().q[joint]
        for _ in range(steps):
            sim.step(tau)
        if abs(sim.read_joints().q[joint] - start) > threshold:
            hi = mid
        else:
            lo = mid
    return (lo + hi) / 2
