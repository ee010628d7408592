r"""Bringing the arm to rest under PD control, where every learning experiment starts.

The experiments (:mod:`~pandalab.learning.gravity_experiment`,
:mod:`~pandalab.learning.mass_experiment`,
:mod:`~pandalab.learning.friction_experiment`) share what is here: targets spread
over the joint space (:func:`sample_targets`), a PD controller without gravity
compensation that brings the arm to rest near each (:func:`settle`, or from both
sides of the friction band, :func:`settle_two_sided`), and one simulator that runs
every target in order, each with its own seeded sensor noise.

**Simulation shortcut**, which changes no label: the simulated arm stands without
its table (``table=False``): no contact can corrupt a label. Targets that would put
a link into the table are rejected (:func:`sample_targets`), so the data stay in the
workspace a real arm can visit.

**Dry friction** (``friction="dry"``) lets the arm rest anywhere in the band
:math:`|\tau - G(q)| \le \mu`, so a gravity label is off by up to :math:`\mu`, and a
probe feels :math:`-\mu\,\mathrm{sign}(\dot q)`. The static level :math:`\mu` the
compensations use is the identified one, :func:`pandalab.robot.coulomb_friction_levels`
(a prior "known from identification"), unless ``mu`` is given, e.g. from the
breakaway experiment
:func:`~pandalab.learning.friction_experiment.estimate_static_friction`.

**Cost** (``benchmarks/bench_experiments.py`` times it). A rest takes a few hundred
control steps (the slowest closed-loop mode decays at about 20/s), two-sided
compensation and Coulomb compensation more: the cost is counted in simulator
steps. The experiments run in one process: a second one gained little in that
benchmark.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from scipy.stats import qmc
from tqdm import tqdm  # text bars: tqdm.auto warns in a kernel without ipywidgets

from pandalab import kinematics, robot
from pandalab._checks import as_count, as_positive, as_rng, as_seed, as_vector
from pandalab.friction import as_friction
from pandalab.sim import PandaSim

N = robot.N_JOINTS
_LIMITS = robot.joint_limits()


@dataclass(frozen=True)
class PDGains:
    r"""Joint-space PD gains, :math:`\tau = K_p (q_d - q) - K_d \dot q`, each (7,).

    Attributes
    ----------
    kp : ndarray, shape (7,)
        Stiffness [N m/rad].
    kd : ndarray, shape (7,)
        Damping [N m s/rad].
    """

    kp: np.ndarray
    kd: np.ndarray

    def __post_init__(self):
        for name in ("kp", "kd"):
            value = as_vector(getattr(self, name), name, N)
            if np.any(value < 0):
                raise ValueError(f"{name} must be >= 0, got {value}")
            object.__setattr__(self, name, value)


DEFAULT_GAINS = PDGains(kp=np.array([0.0, 4000.0, 6000.0, 5000.0, 100.0, 80.0, 60.0]),
                        kd=np.array([0.0, 210.0, 31.0, 90.0, 2.7, 4.5, 1.0]))
r"""Gains of the rest experiments.

Joint 1 is left free (:math:`K_{p,1} = K_{d,1} = 0`): its axis is vertical, so
:math:`G_1 \equiv 0`, and with no torque on it the arm's angular momentum about that
axis stays zero from rest: joint 1 stops when the others stop, while any damping on
it would be the slowest mode of all (its inertia changes 30x between a folded and a
stretched arm, and an explicit 1 kHz loop bounds :math:`K_d` by the smallest).
The others were tuned once, offline, on a linearised model of the 1 kHz loop (as a
control engineer tunes on a nominal model; no label depends on it) for the fastest
worst-case decay over random table-free configurations: about 15/s at worst and
20/s typically, set by the joints whose inertia varies most. The stiff shoulder
and elbow keep the sag :math:`K_p^{-1} G` to millimetres."""


@dataclass(frozen=True)
class Rest:
    """One rest of the arm: what the robot measured over the hold window.

    Attributes
    ----------
    q : ndarray, shape (7,)
        Mean measured joint angles over the hold window [rad].
    tau : ndarray, shape (7,)
        Mean commanded torque over it [N m]: the gravity label.
    steps : int
        Control steps from the start of the settle to the end of the hold.
    """

    q: np.ndarray
    tau: np.ndarray
    steps: int


# -- input checks ----------------------------------------------------------------
# Upper ends of the counts of simulated steps: beyond them a run would take hours,
# which is never what the caller meant.
MAX_STEPS = 1_000_000
"""Largest ``max_steps``, ``hold`` and probe ``window`` [steps] (1000 s simulated)."""


def _as_gains(gains) -> PDGains:
    if not isinstance(gains, PDGains):
        raise ValueError(f"gains must be a PDGains, got {type(gains).__name__}")
    return gains


def _friction_levels(mu) -> np.ndarray:
    """The static levels the robot believes in [N m]: given, or the identified prior."""
    if mu is None:
        return robot.coulomb_friction_levels()
    mu = as_vector(mu, "mu", N)
    if np.any(mu < 0):
        raise ValueError(f"mu must be >= 0, got {mu}")
    return mu


# -- targets -----------------------------------------------------------------------
def above_table(q: np.ndarray, min_height: float = 0.05) -> bool:
    """Whether every link frame from link 2 to the grasp point is ``min_height`` above the table.

    The table top is the plane z = 0 (the robot's base stands on it); link 1's
    origin is fixed 0.333 m up. Link *origins* ignore the links' girth, which the
    5 cm default covers for the Panda's 6-12 cm thick links only roughly: a
    screening test, not a collision check.
    """
    z = kinematics.link_poses(q)[1:, 2, 3]
    return bool(z.min() >= min_height)


def sample_targets(n: int, rng: np.random.Generator, margin: float = 0.1,
                   min_height: float = 0.05) -> np.ndarray:
    r"""Targets spread over the joint space: a scrambled Halton sequence, table-free.

    A low-discrepancy sequence covers the 7-D box more evenly than independent
    uniform draws, which matters with a few hundred samples; scrambling (seeded by
    ``rng``) removes the lattice artefacts of the plain sequence. Each point maps to
    the joint limits shrunk by ``margin``,

    .. math:: q = q_{\min} + m + u \odot (q_{\max} - q_{\min} - 2m), \quad u \in [0, 1)^7,

    and points with a link below ``min_height`` are skipped (:func:`above_table`,
    about 8 % of them), keeping the sequence's order.

    Parameters
    ----------
    n : int
        Number of targets, >= 1.
    rng : numpy.random.Generator
        Seeds the scrambling.
    margin : float
        Distance kept from each joint limit [rad], in [0, 0.5]: room for the PD's
        sag and the friction band.
    min_height : float
        Lowest allowed link-frame height above the table [m], in [0, 0.3].

    Returns
    -------
    ndarray, shape (n, 7)
        Joint angles [rad].

    Examples
    --------
    >>> q = sample_targets(5, np.random.default_rng(0))
    >>> q.shape, all(above_table(qi) for qi in q)
    ((5, 7), True)
    """
    n = as_count(n, "n", 1)
    margin = as_positive(margin, "margin", 0.5, allow_zero=True)
    min_height = as_positive(min_height, "min_height", 0.3, allow_zero=True)
    lo, span = _LIMITS.q_min + margin, _LIMITS.q_max - _LIMITS.q_min - 2 * margin
    sampler = qmc.Halton(d=N, scramble=True, rng=as_rng(rng))
    targets: list[np.ndarray] = []
    while len(targets) < n:
        for q in lo + sampler.random(n) * span:
            if len(targets) < n and above_table(q, min_height):
                targets.append(q)
    return np.array(targets)


# -- coming to rest ------------------------------------------------------------------
def jitter_allowance(joint_noise_std: float = 0.0, velocity_noise_std: float = 0.0) -> float:
    r"""How much the readings of an arm at rest may shake under sensor noise [rad/s].

    .. math:: J = 3000\,\sigma_q + 5\,\sigma_{\dot q}

    The PD turns encoder noise :math:`\sigma_q` into torque noise
    :math:`K_p\sigma_q`: with the default gains a resting arm's joints shake by a
    few hundred :math:`\sigma_q` rad/s, and by up to about :math:`2200\,\sigma_q` in
    the configurations where joint 3 or 5 is lightest (measured over 130 random
    configurations); velocity-reading noise adds its own 5 std.
    """
    return 3000.0 * joint_noise_std + 5.0 * velocity_noise_std


def default_rest_tol(joint_noise_std: float = 0.0, velocity_noise_std: float = 0.0,
                     hold: int = 50) -> float:
    r"""Threshold of the mean velocity at rest [rad/s] for the default gains.

    .. math:: \epsilon = 10^{-3} + \frac{6000\,\sigma_q}{\text{hold}}
              + \frac{5\,\sigma_{\dot q}}{\sqrt{\text{hold}}}

    The constant sets the label error without noise: :math:`\tau - G = M\ddot q`
    of the last decaying mode, about 3e-3 N m (median; 0.04 at worst) at 1e-3 rad/s,
    far below what a learned G reaches. The jitter of a resting arm moves its mean
    velocity over a 50-step window by up to about :math:`43\,\sigma_q` (measured,
    falling as 1/hold): the second term sits about 3x above it, the third 5 std
    above the mean of the velocity-reading noise.
    """
    return 1e-3 + 6000.0 * joint_noise_std / hold + 5.0 * velocity_noise_std / np.sqrt(hold)


def settle(sim: PandaSim, q_target: np.ndarray, gains: PDGains = DEFAULT_GAINS, *,
           rest_tol: float = 1e-3, jitter: float = 0.0, hold: int = 50,
           max_steps: int = 3000) -> Rest | None:
    r"""Run the PD from the simulator's current state until the arm is at rest.

    .. math:: \tau_k = K_p (q_d - \tilde q_k) - K_d \tilde{\dot q}_k

    with :math:`\tilde q, \tilde{\dot q}` the (noisy) readings. **Rest**: over the
    last ``hold`` readings, for every joint,

    .. math:: \Bigl|\overline{\tilde{\dot q}_j}\Bigr| \le \epsilon
              \quad\text{and}\quad \max_k |\tilde{\dot q}_{j,k}| \le \epsilon + J,

    :math:`\epsilon` = ``rest_tol``, :math:`J` = ``jitter``, over the joints that
    have gains (joint 1 has none by default: see :data:`DEFAULT_GAINS`). Without noise
    (:math:`J = 0`) this is every reading within :math:`\epsilon`. With noise, a
    stiff loop jitters by far more than a useful threshold: the readings may shake
    by :math:`J` (:func:`jitter_allowance`) but their mean must not drift, which a
    decaying transient does. The result averages the readings and the commanded
    (clipped) torques over the window (Eq. 2-4 of the proposal): it cuts the encoder
    noise by :math:`\sqrt{\text{hold}}` and leaves :math:`\overline\tau - G(\bar q)
    \approx M(\dot q_{\text{end}} - \dot q_{\text{start}}) / (\text{hold}\,\Delta t)`,
    which falls as 1/hold.

    Parameters
    ----------
    sim : PandaSim
        The simulator, in the state to start from.
    q_target : ndarray, shape (7,)
        PD set point :math:`q_d` [rad].
    gains : PDGains
        The PD gains.
    rest_tol : float
        :math:`\epsilon` [rad/s]; see :func:`default_rest_tol`.
    jitter : float
        :math:`J` [rad/s]; see :func:`jitter_allowance`.
    hold : int
        Readings in the hold window, >= 1.
    max_steps : int
        Time-out [steps]: None is returned if the arm is not at rest by then.

    Returns
    -------
    Rest or None
    """
    q_target = as_vector(q_target, "q_target", N)
    rest_tol = as_positive(rest_tol, "rest_tol", 1.0)
    jitter = as_positive(jitter, "jitter", 10.0, allow_zero=True)
    hold = as_count(hold, "hold", 1, MAX_STEPS)
    max_steps = as_count(max_steps, "max_steps", 1, MAX_STEPS)
    kp, kd = _as_gains(gains).kp, gains.kd
    # A joint without gains is not watched: its velocity follows from the others' by
    # the conservation of angular momentum about its axis (and its drift at the
    # integrator's 1e-7 rad/s changes no label).
    watched = (kp > 0) | (kd > 0)
    # Ring buffers of the last `hold` readings and commands, a running velocity sum,
    # and the number of consecutive readings within the jitter bound.
    buf_q, buf_dq, buf_tau = np.zeros((hold, N)), np.zeros((hold, N)), np.zeros((hold, N))
    sum_dq, calm, bound = np.zeros(N), 0, rest_tol + jitter
    for step in range(max_steps):
        reading = sim.read_joints()
        sim.step(kp * (q_target - reading.q) - kd * reading.dq)
        i = step % hold
        sum_dq += reading.dq - buf_dq[i]
        buf_q[i], buf_dq[i], buf_tau[i] = reading.q, reading.dq, sim.tau_commanded
        calm = calm + 1 if np.abs(reading.dq[watched]).max() <= bound else 0
        if calm >= hold and np.abs(sum_dq[watched]).max() <= rest_tol * hold:
            return Rest(buf_q.mean(axis=0), buf_tau.mean(axis=0), step + 1)
    return None


def settle_two_sided(sim: PandaSim, q_target: np.ndarray, mu: np.ndarray,
                     gains: PDGains = DEFAULT_GAINS, **rest) -> Rest | None:
    r"""Approach a rest from above and from below every joint and average the two.

    Under dry friction the arm stops at the edge of the band it enters: a joint
    coming down from above rests where :math:`\tau_j - G_j = -\mu_j`, one coming up
    where it is :math:`+\mu_j`, so the mean of the two rests,

    .. math:: \bar\tau = \tfrac12(\tau_+ + \tau_-) = G(\bar q) + O(\Delta q^2),
              \quad \bar q = \tfrac12 (q_+ + q_-),

    cancels the friction to first order (exactly for a quasi-static approach; an
    overshoot that sticks inside the band leaves part of it). The arm first settles
    from where it is to find the band, then starts from :math:`q_0 \pm \delta`,
    :math:`\delta = 4\mu / K_p` (twice the band's width in angle; joint 1,
    unactuated and gravity-free, is not moved). The simulator is left at the
    second (lower) rest.

    Parameters
    ----------
    sim, q_target, gains
        As for :func:`settle`.
    mu : ndarray, shape (7,)
        Static friction levels the robot assumes [N m].
    **rest
        ``rest_tol``, ``jitter``, ``hold``, ``max_steps`` of :func:`settle`.

    Returns
    -------
    Rest or None
        ``steps`` counts all three settles; None if any timed out.
    """
    rests = _three_rests(sim, q_target, mu, gains, **rest)
    if rests is None:
        return None
    _, above, below = rests
    return Rest((above.q + below.q) / 2, (above.tau + below.tau) / 2,
                sum(r.steps for r in rests))


def _three_rests(sim, q_target, mu, gains, **rest) -> list[Rest] | None:
    """The rests of :func:`settle_two_sided`: first, from above, from below."""
    first = settle(sim, q_target, gains, **rest)
    if first is None:
        return None
    delta = np.divide(4.0 * mu, gains.kp, out=np.zeros(N), where=gains.kp > 0)
    rests = [first]
    for side in (1.0, -1.0):
        sim.reset(_inside_limits(first.q + side * delta))
        rests.append(settle(sim, q_target, gains, **rest))
        if rests[-1] is None:
            return None
    return rests


def _inside_limits(q: np.ndarray) -> np.ndarray:
    """A measured angle can overshoot a limit by noise: clip it before a reset."""
    return np.clip(q, _LIMITS.q_min, _LIMITS.q_max)


def _seeds(seed: int) -> tuple[np.random.Generator, int]:
    """One generator for the targets and an independent seed for the sensor noise."""
    targets, noise = np.random.SeedSequence(as_seed(seed)).spawn(2)
    return np.random.default_rng(targets), int(noise.generate_state(1)[0])


def _rest_options(rest_tol, hold, max_steps, joint_noise_std, velocity_noise_std) -> dict:
    hold = as_count(hold, "hold", 1, MAX_STEPS)
    if rest_tol is None:
        rest_tol = default_rest_tol(joint_noise_std, velocity_noise_std, hold)
    return dict(rest_tol=as_positive(rest_tol, "rest_tol", 1.0),
                jitter=jitter_allowance(joint_noise_std, velocity_noise_std), hold=hold,
                max_steps=as_count(max_steps, "max_steps", 1, MAX_STEPS))


def _warn_dropped(dropped: int, n: int) -> None:
    if dropped:
        warnings.warn(f"{dropped} of {n} targets did not come to rest in time and were "
                      f"dropped", RuntimeWarning, stacklevel=3)


# -- running experiments ----------------------------------------------------------------
def _run_all(task, targets: np.ndarray, seed: int, sim_options: dict, options: dict,
             progress: bool, desc: str) -> list:
    """``task(sim, q_d, **options)`` for every target, in order, in one simulator.

    Each target draws its sensor noise from its own stream, so the first k samples
    of a run are those of a run of k (the targets are a prefix too).
    """
    noise_seeds = np.random.SeedSequence(seed).spawn(len(targets))
    results = []
    with PandaSim(**sim_options) as sim:
        for q_d, noise_seed in tqdm(zip(targets, noise_seeds, strict=True), total=len(targets),
                                    desc=desc, disable=not progress):
            sim.rng = np.random.default_rng(noise_seed)
            results.append(task(sim, q_d, **options))
    return results


def _sim_options(friction, joint_noise_std, velocity_noise_std) -> dict:
    return dict(table=False, friction=as_friction(friction),
                joint_noise_std=as_positive(joint_noise_std, "joint_noise_std", 1.0, True),
                velocity_noise_std=as_positive(velocity_noise_std, "velocity_noise_std", 10.0,
                                               True))
