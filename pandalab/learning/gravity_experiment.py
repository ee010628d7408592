r"""The gravity experiment: labels :math:`G(q) = \tau` from PD rests (proposal, Sec. 3.1).

A PD controller without gravity compensation brings the arm to rest near a target
(:mod:`pandalab.learning.rest`); at rest :math:`\dot q = \ddot q = 0`, so (Eq. 2-4)

.. math:: M(q)\,0 + C(q, 0)\,0 + G(q) = \tau \quad\Rightarrow\quad G(q) = \tau,

and the label is the *commanded* torque that holds the arm, paired with the
*measured* joint angles.

**Simulation shortcut**, which changes no label: each gravity experiment starts with
the arm *reset* at its target at rest, instead of driving there from the previous
one: the label is still the torque measured once the arm has come to rest by itself
under PD control.
"""

from __future__ import annotations

import numpy as np

from pandalab import robot
from pandalab._checks import as_choice, as_count
from pandalab.friction import JointFriction
from pandalab.learning.data import GravityDataset
from pandalab.learning.rest import (
    DEFAULT_GAINS,
    PDGains,
    Rest,
    _as_gains,
    _friction_levels,
    _rest_options,
    _run_all,
    _seeds,
    _sim_options,
    _warn_dropped,
    sample_targets,
    settle,
    settle_two_sided,
)
from pandalab.learning.truth import attach_truth
from pandalab.sim import PandaSim

N = robot.N_JOINTS

GRAVITY_COMPENSATIONS = ("none", "two_sided")
"""Options of :func:`collect_gravity`. One rest per target, or the mean of two rests
approached from either side of the friction band."""


def _gravity_rest(sim: PandaSim, q_d: np.ndarray, *, compensation: str, mu: np.ndarray,
                  gains: PDGains, rest: dict) -> Rest | None:
    """One gravity sample: reset at the target, then settle (from one or both sides)."""
    sim.reset(q_d)
    if compensation == "two_sided":
        return settle_two_sided(sim, q_d, mu, gains, **rest)
    return settle(sim, q_d, gains, **rest)


# -- gravity -----------------------------------------------------------------------
def collect_gravity(n: int, *, seed: int = 0, friction: str | JointFriction | None = None,
                    joint_noise_std: float = 0.0, velocity_noise_std: float = 0.0,
                    compensation: str = "none", mu: np.ndarray | None = None,
                    gains: PDGains = DEFAULT_GAINS, rest_tol: float | None = None,
                    hold: int = 50, max_steps: int = 3000, margin: float = 0.1,
                    with_truth: bool = True, progress: bool = True) -> GravityDataset:
    r"""Gravity labels from PD rests (Eq. 2-4): :math:`G(q) = \tau` at rest.

    For each target of :func:`~pandalab.learning.rest.sample_targets` the arm is
    reset there at rest and the PD of :func:`~pandalab.learning.rest.settle` (no
    gravity compensation) lets it sag to its rest :math:`q^* \approx q_d - K_p^{-1} G`;
    the label is the mean commanded torque over the hold window, paired with the
    mean measured angle.

    Parameters
    ----------
    n : int
        Number of targets, >= 1. Targets that time out are dropped (with a
        RuntimeWarning), so the dataset can be shorter.
    seed : int
        Seeds the targets and, independently, the sensor noise.
    friction : {None, "none", "viscous", "dry"} or JointFriction
        Joint friction of the simulated arm.
    joint_noise_std, velocity_noise_std : float
        Encoder noise [rad] and velocity-reading noise [rad/s].
    compensation : {"none", "two_sided"}
        ``"two_sided"``: the mean of rests approached from both sides of the
        friction band (:func:`~pandalab.learning.rest.settle_two_sided`; three settles per sample).
    mu : ndarray, shape (7,), optional
        Static friction levels the robot assumes [N m]; default the identified
        :func:`pandalab.robot.coulomb_friction_levels`.
    gains : PDGains
        PD gains.
    rest_tol : float, optional
        Velocity threshold of rest [rad/s]; default
        :func:`~pandalab.learning.rest.default_rest_tol` of the noise levels.
    hold, max_steps : int
        Hold window [readings] and time-out per settle [steps]
        (:func:`~pandalab.learning.rest.settle`).
    margin : float
        Distance of the targets from the joint limits [rad].
    with_truth : bool
        Attach ``G_true`` (:func:`~pandalab.learning.truth.attach_truth`); False
        builds no model at all.
    progress : bool
        Show a progress bar.

    Returns
    -------
    GravityDataset
        ``band`` is ``mu`` on every row for dry friction without compensation (the
        true G lies within :math:`\pm\mu` of the label), None otherwise.

    Examples
    --------
    >>> from pandalab.learning.truth import gravity_label_error
    >>> ds = collect_gravity(3, progress=False)
    >>> ds.q.shape, ds.band is None
    ((3, 7), True)
    >>> bool(gravity_label_error(ds).overall < 1e-2)  # relative to the RMS of G
    True
    """
    n = as_count(n, "n", 1)
    sim_options = _sim_options(friction, joint_noise_std, velocity_noise_std)
    options = dict(compensation=as_choice(compensation, "compensation", GRAVITY_COMPENSATIONS),
                   mu=_friction_levels(mu), gains=_as_gains(gains),
                   rest=_rest_options(rest_tol, hold, max_steps, joint_noise_std,
                                      velocity_noise_std))
    targets_rng, noise_seed = _seeds(seed)
    targets = sample_targets(n, targets_rng, margin)
    rests = _run_all(_gravity_rest, targets, noise_seed, sim_options, options, progress,
                     "gravity rests")
    rests = [r for r in rests if r is not None]
    _warn_dropped(n - len(rests), n)
    band = None
    if sim_options["friction"].kind == "dry" and compensation == "none":
        band = np.tile(options["mu"], (len(rests), 1))
    ds = GravityDataset(np.array([r.q for r in rests]).reshape(-1, N),
                        np.array([r.tau for r in rests]).reshape(-1, N), band)
    return attach_truth(ds) if with_truth else ds
