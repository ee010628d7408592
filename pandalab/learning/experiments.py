r"""Experiments a real Panda could run to learn its own dynamics, run in :class:`PandaSim`.

Two experiments turn the equation of motion into labels (proposal, Sec. 3.1):

* **Gravity** (Eq. 2-4). A PD controller without gravity compensation brings the
  arm to rest near a target; at rest :math:`\dot q = \ddot q = 0`, so

  .. math:: M(q)\,0 + C(q, 0)\,0 + G(q) = \tau \quad\Rightarrow\quad G(q) = \tau,

  and the label is the *commanded* torque that holds the arm, paired with the
  *measured* joint angles.
* **Mass matrix** (Eq. 5-7). From rest, :math:`n = 7` probing torques
  :math:`T = G\,\mathbf 1^\top + \Delta` give accelerations
  :math:`\ddot Q = [\ddot q_1 \dots \ddot q_7]`; while :math:`\dot q \approx 0`
  the velocity terms vanish and :math:`M \ddot Q = T - G \mathbf 1^\top = \Delta`,

  .. math:: M = (T - G\,\mathbf 1^\top)\,\ddot Q^{-1} = \Delta\,\ddot Q^{-1}

  (the inverse sits on the right; the proposal's Eq. 7 puts it on the left). By
  default each probe is paired with its negative, :math:`T_\pm = \tau_{\text{rest}}
  \mathbf 1^\top \pm \Delta`, and Eq. 7 is applied to the differences,
  :math:`M = 2\Delta\,(\ddot Q_+ - \ddot Q_-)^{-1}`: the error of the measured
  rest torque cancels, and so do the velocity terms (even in :math:`\dot q`),
  which allows windows long enough to average the encoder noise down.

**The golden rule.** Labels come only from what the robot measures: the torques it
commanded (``sim.tau_commanded``) and its encoder readings (``sim.read_joints()``,
noisy when asked). Neither the controllers nor the estimators use the true model;
:func:`attach_truth` adds the true :math:`G(q)` and :math:`M(q)` afterwards, for
evaluation only, and ``with_truth=False`` never builds a :class:`PandaModel`.

**Simulation shortcuts**, none of which changes a label:

* Each gravity experiment starts with the arm *reset* at its target at rest, instead
  of driving there from the previous one: the label is still the torque measured
  once the arm has come to rest by itself under PD control.
* Each mass probe starts from the rest state restored by ``sim.reset(sim.q)`` (the
  simulator's own state), where a real robot would drive back and settle again.
* The simulated arm stands without its table (``table=False``): no contact can
  corrupt a label. Targets that would put a link into the table are rejected
  (:func:`sample_targets`), so the data stay in the workspace a real arm can visit.

**Dry friction** (``friction="dry"``) lets the arm rest anywhere in the band
:math:`|\tau - G(q)| \le \mu`, so a gravity label is off by up to :math:`\mu`, and a
probe feels :math:`-\mu\,\mathrm{sign}(\dot q)`. The static level :math:`\mu` the
compensations use is the identified one, :func:`pandalab.robot.coulomb_friction_levels`
(a prior "known from identification"), unless ``mu`` is given, e.g. from the
breakaway experiment :func:`estimate_static_friction`.

**Cost** (``benchmarks/bench_experiments.py`` times it). A rest takes a few hundred
control steps (the slowest closed-loop mode decays at about 20/s), two-sided
compensation and Coulomb compensation more: the cost is counted in simulator
steps. The experiments run in one process: a second one gained little in that
benchmark.

**Beyond a real Panda.** The probes accelerate light configurations by up to a few
hundred rad/s^2 and a few rad/s within the window, past libfranka's limits (7.5-20
rad/s^2, 2.2-2.6 rad/s), which the torque-mode simulator does not enforce: weaker
probes would drown in the encoder noise at the default window.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg
from scipy.stats import qmc
from tqdm import tqdm  # text bars: tqdm.auto warns in a kernel without ipywidgets

from pandalab import kinematics, robot
from pandalab._checks import (
    as_choice,
    as_count,
    as_positive,
    as_rng,
    as_seed,
    as_vector,
    check_finite_result,
)
from pandalab.dynamics import PandaModel
from pandalab.friction import JointFriction, as_friction
from pandalab.learning.data import GravityDataset, MassDataset
from pandalab.sim import PandaSim

N = robot.N_JOINTS
_LIMITS = robot.joint_limits()

GRAVITY_COMPENSATIONS = ("none", "two_sided")
"""Options of :func:`collect_gravity`: one rest per target, or the mean of two rests
approached from either side of the friction band."""
MASS_COMPENSATIONS = ("none", "coulomb")
"""Options of :func:`collect_mass`: raw probes, or the two-sided gravity estimate and
the Coulomb torque :math:`\\mu\\,\\mathrm{sign}(\\dot q)` subtracted from each probe."""
PROBE_DESIGNS = ("symmetric", "one_sided")
"""Probe sets of :func:`collect_mass`: each probe and its negative, or the probes alone
(Eq. 7 as written)."""
ACCELERATION_METHODS = ("fit", "velocity")
"""Acceleration estimators of :func:`collect_mass`: a quadratic fit to the measured
angles, or the one-step difference of the measured velocities."""

ENCODER_NOISE_STD = 3e-5
"""The encoder noise [rad] the defaults are chosen for: the geometric middle of the
1e-5..1e-4 rad a Panda's joint readings scatter by."""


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


@dataclass(frozen=True)
class LabelError:
    """Error of gravity labels against the truth (:func:`gravity_label_error`).

    Attributes
    ----------
    rms : ndarray, shape (7,)
        Per-joint RMS of ``tau - G_true`` [N m].
    relative : ndarray, shape (7,)
        ``rms`` over the per-joint RMS of ``G_true``; NaN for joint 1, whose G is
        identically 0 (vertical axis). Joint 7 carries almost no gravity
        (RMS about 0.02 N m), so its relative error is large for any absolute error.
    overall : float
        RMS of ``tau - G_true`` over all samples and joints over the RMS of
        ``G_true`` over all samples and joints: the one scale-free summary.
    """

    rms: np.ndarray
    relative: np.ndarray
    overall: float


@dataclass(frozen=True)
class WindowStudy:
    r"""How the fitting window trades noise against bias (:func:`window_tradeoff`).

    Attributes
    ----------
    window : ndarray of int, shape (K,)
        Number of readings in the fit.
    accel_noise_std : ndarray, shape (K,)
        Analytic std of the fitted acceleration [rad/s^2] (:func:`acceleration_noise_std`).
    bias : ndarray, shape (K,)
        Median relative Frobenius error of M without noise: the velocity and
        gravity terms that grow during the window.
    error : ndarray, shape (K,)
        Median relative Frobenius error of M with the encoder noise.
    """

    window: np.ndarray
    accel_noise_std: np.ndarray
    bias: np.ndarray
    error: np.ndarray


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

    For each target of :func:`sample_targets` the arm is reset there at rest and
    the PD of :func:`settle` (no gravity compensation) lets it sag to its rest
    :math:`q^* \approx q_d - K_p^{-1} G`; the label is the mean commanded torque
    over the hold window, paired with the mean measured angle.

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
        friction band (:func:`settle_two_sided`; three settles per sample).
    mu : ndarray, shape (7,), optional
        Static friction levels the robot assumes [N m]; default the identified
        :func:`pandalab.robot.coulomb_friction_levels`.
    gains : PDGains
        PD gains.
    rest_tol : float, optional
        Velocity threshold of rest [rad/s]; default :func:`default_rest_tol` of the
        noise levels.
    hold, max_steps : int
        Hold window [readings] and time-out per settle [steps] (:func:`settle`).
    margin : float
        Distance of the targets from the joint limits [rad].
    with_truth : bool
        Attach ``G_true`` (:func:`attach_truth`); False builds no model at all.
    progress : bool
        Show a progress bar.

    Returns
    -------
    GravityDataset
        ``band`` is ``mu`` on every row for dry friction without compensation (the
        true G lies within :math:`\pm\mu` of the label), None otherwise.

    Examples
    --------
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


# -- accelerations -----------------------------------------------------------------
def _fit_design(w: int) -> np.ndarray:
    """Columns 1, i, i^2/2 at the reading indices i = 0..w-1.

    The fit is done in steps, not seconds, and its acceleration divided by dt^2
    afterwards: with t_i = i dt a tiny dt would underflow t^2 and make the design
    singular, while this one is the same well-conditioned matrix for every dt.
    """
    i = np.arange(w, dtype=float)
    return np.column_stack([np.ones(w), i, i**2 / 2])


def estimate_acceleration(q_window: np.ndarray, dt: float) -> np.ndarray:
    r"""Acceleration from a window of angle readings: a least-squares quadratic.

    .. math:: q(t_i) = q_0 + v\,t_i + \tfrac12 a\,t_i^2 + \varepsilon_i,
              \quad t_i = i\,\Delta t,\; i = 0 \dots w-1

    The velocity term is kept free: Bullet's semi-implicit Euler step moves a
    constantly accelerated joint by :math:`q_i = q_0 + a\Delta t^2 i(i+1)/2`, a
    quadratic whose linear term :math:`a\Delta t/2` a fit with :math:`v = 0` would
    mistake for acceleration. With it, a constant acceleration is recovered exactly.

    Parameters
    ----------
    q_window : ndarray, shape (w, n)
        Readings at :math:`t_i`, time on axis 0, w >= 3 [rad].
    dt : float
        Time between readings [s].

    Returns
    -------
    ndarray, shape (n,)
        Fitted :math:`a` [rad/s^2].

    Examples
    --------
    >>> t = np.arange(5)[:, None] * 1e-3
    >>> estimate_acceleration(0.1 + 0.2 * t + 3.0 * t**2 / 2, 1e-3).round(6)
    array([3.])
    """
    q_window = np.asarray(q_window, dtype=float)
    if q_window.ndim != 2 or q_window.shape[0] < 3:
        raise ValueError(f"q_window must have shape (w, n) with w >= 3, got {q_window.shape}")
    if not np.isfinite(q_window).all():
        raise ValueError("q_window has entries that are not finite")
    dt = as_positive(dt, "dt", 1.0)
    coef, *_ = np.linalg.lstsq(_fit_design(len(q_window)), q_window, rcond=None)
    with np.errstate(over="ignore"):     # an overflow is reported just below
        a = coef[2] / dt / dt
    return check_finite_result(a, "the fitted acceleration", "q_window or 1/dt")


def acceleration_noise_std(window: int, dt: float, sigma: float) -> float:
    r"""Std of the fitted acceleration for white encoder noise, from the LS covariance.

    .. math:: \operatorname{std}(\hat a) = \sigma \sqrt{[(A^\top A)^{-1}]_{aa}}
              = \frac{\sigma}{\Delta t^2}\sqrt{\frac{720}{w(w^2-1)(w^2-4)}}

    with :math:`A` the design matrix of :func:`estimate_acceleration`: it falls as
    :math:`w^{-5/2}`, while the bias of the velocity terms grows as :math:`w^2`.
    At w = 3 it is the second difference's :math:`\sqrt 6\,\sigma/\Delta t^2`.

    Parameters
    ----------
    window : int
        Readings in the fit, >= 3.
    dt : float
        Time between readings [s].
    sigma : float
        Encoder noise std [rad], >= 0.

    Returns
    -------
    float
        [rad/s^2].

    Examples
    --------
    >>> round(acceleration_noise_std(3, 1e-3, 1e-5), 3)  # sqrt(6) * 1e-5 / 1e-6
    24.495
    """
    window = as_count(window, "window", 3, MAX_STEPS)
    dt = as_positive(dt, "dt", 1.0)
    sigma = as_positive(sigma, "sigma", 1.0, allow_zero=True)
    A = _fit_design(window)
    with np.errstate(over="ignore"):     # an overflow is reported just below
        std = sigma * np.sqrt(np.linalg.inv(A.T @ A)[2, 2]) / dt / dt
    return float(check_finite_result(std, "the acceleration noise std", "sigma or 1/dt"))


# -- mass matrix ---------------------------------------------------------------------
HADAMARD_CORE = scipy.linalg.hadamard(8)[1:, 1:].astype(float)
r"""The 7x7 ±1 probe pattern: Sylvester's Hadamard matrix of order 8 without its
all-ones row and column. :math:`SS^\top = 8I - \mathbf 1\mathbf 1^\top`, so its
singular values are :math:`\sqrt 8` (six times) and 1: condition number
:math:`2\sqrt 2`. Every probe pushes every joint by its full amplitude, so under
friction every joint breaks away and the sign of its motion is known."""

PROBE_TORQUE = np.array([10.0, 10.0, 5.0, 5.0, 2.0, 2.0, 1.0])
"""Probe amplitude per joint at ``probe_scale = 1`` [N m]: at least 3x the identified
static levels (so that every joint breaks away) and scaled to the rough inertia
seen by each joint, so that the accelerations are tens of rad/s^2."""

DEFAULT_WINDOW = 30
"""Readings in the acceleration fit (29 steps, 29 ms), from :func:`window_tradeoff` at
:data:`ENCODER_NOISE_STD` (40 configurations, median relative error of M): 6 % at
20 readings, 2.2 % at 30, 1.9 % at 35 (the optimum), 2.1 % at 40, 4.7 % at 50. The
noise-free bias is 0.6 % at 30 and twice that at 35: 30 is within the spread of the
optimum with half its bias and a shorter excursion of the arm."""


def probe_torques(tau_rest: np.ndarray, probe_scale: float = 1.0) -> np.ndarray:
    r"""Probe set :math:`\Delta = D\,S` (columns are probes), within the torque limits.

    :math:`S` is :data:`HADAMARD_CORE`, :math:`D = \mathrm{diag}(d)` with
    :math:`d = s\,` :data:`PROBE_TORQUE`, each capped at 90 % of the headroom
    :math:`\tau_{\max} - |\tau_{\text{rest}}|` so that :math:`T = \tau_{\text{rest}}
    \mathbf 1^\top + \Delta` is never clipped.

    Parameters
    ----------
    tau_rest : ndarray, shape (7,)
        Measured rest torque [N m].
    probe_scale : float
        :math:`s`, in (0, 5].

    Returns
    -------
    ndarray, shape (7, 7)
        [N m].
    """
    tau_rest = as_vector(tau_rest, "tau_rest", N)
    probe_scale = as_positive(probe_scale, "probe_scale", 5.0)
    headroom = 0.9 * (_LIMITS.tau_max - np.abs(tau_rest))
    d = np.minimum(probe_scale * PROBE_TORQUE, np.maximum(headroom, 0.0))
    return d[:, None] * HADAMARD_CORE


def mass_from_probes(Delta: np.ndarray, Qdd: np.ndarray) -> np.ndarray:
    r"""Mass matrix from probe torques and the accelerations they caused (Eq. 7, corrected).

    .. math:: M \ddot Q = \Delta \;\Rightarrow\; M = \Delta \ddot Q^{-1},
              \qquad \hat M = \tfrac12 (M + M^\top)

    Symmetrising is the orthogonal projection onto symmetric matrices, so it can
    only shrink the Frobenius distance to the (symmetric) true :math:`M`.

    Parameters
    ----------
    Delta : ndarray, shape (7, 7)
        Net probe torques, one probe per column [N m].
    Qdd : ndarray, shape (7, 7)
        Measured accelerations, one probe per column [rad/s^2].

    Returns
    -------
    ndarray, shape (7, 7)
        [kg m^2].

    Examples
    --------
    >>> M = np.diag([2.0, 1.0]) + 0.1
    >>> Qdd = np.linalg.solve(M, np.eye(2))
    >>> bool(np.allclose(mass_from_probes(np.eye(2), Qdd), M))
    True
    """
    Delta, Qdd = np.asarray(Delta, dtype=float), np.asarray(Qdd, dtype=float)
    n = len(Delta)
    for name, A in (("Delta", Delta), ("Qdd", Qdd)):
        if A.shape != (n, n) or n == 0:
            raise ValueError(f"Delta and Qdd must be square of one size, got {name} of shape "
                             f"{A.shape} (Delta {Delta.shape})")
        if not np.isfinite(A).all():
            raise ValueError(f"{name} has entries that are not finite")
    try:
        M = np.linalg.solve(Qdd.T, Delta.T).T
    except np.linalg.LinAlgError:
        raise ValueError("Qdd is singular: the probes' accelerations are not independent"
                         ) from None
    M = check_finite_result(M, "M = Delta Qdd^-1", "Delta or 1/Qdd")
    return (M + M.T) / 2


def _accelerations(sim: PandaSim, q_rest: np.ndarray, T: np.ndarray, windows: list[int],
                   method: str) -> tuple[np.ndarray, list[np.ndarray]]:
    """Apply each probe (column of T) from the rest state.

    Returns the measured configuration the probes started from (the mean of their
    first readings) and Qdd for each window.
    """
    steps = max(windows) - 1 if method == "fit" else 1
    qdd = [np.empty(T.shape) for _ in windows]
    starts = []
    for k in range(T.shape[1]):
        sim.reset(q_rest)  # shortcut: back to the rest state (see the module doc)
        readings = [sim.read_joints()]
        for _ in range(steps):
            sim.step(T[:, k])
            readings.append(sim.read_joints())
        q = np.array([r.q for r in readings])
        starts.append(q[0])
        for Q, w in zip(qdd, windows, strict=True):
            if method == "fit":
                Q[:, k] = estimate_acceleration(q[:w], sim.dt)
            else:
                Q[:, k] = (readings[1].dq - readings[0].dq) / sim.dt
    return np.mean(starts, axis=0), qdd


def mass_least_squares(net: np.ndarray, Qdd: np.ndarray, valid: np.ndarray) -> np.ndarray:
    r"""Symmetric mass matrix from the probe equations that hold, by least squares.

    Probe p gives one equation per joint i,

    .. math:: \sum_j M_{ij}\,\ddot q_j^{(p)} = y_i^{(p)}

    (:math:`y` the net torque, e.g. :math:`\Delta - \mu\odot\mathrm{sign}(\ddot q)`
    under dry friction), which holds only if joint i slid: a stuck joint's friction
    was static, of unknown size, so its equation is left out. The 28 entries of a
    symmetric :math:`M` are solved for from the rest: a joint stuck in a probe
    leaves its row short of one direction, which symmetry fills in from its column.

    Parameters
    ----------
    net : ndarray, shape (n, P)
        :math:`y`, one probe per column [N m].
    Qdd : ndarray, shape (n, P)
        Measured accelerations [rad/s^2].
    valid : ndarray of bool, shape (n, P)
        Whether equation (i, p) holds. A joint with no valid equation (noise larger
        than its accelerations) keeps them all: there is nothing better.

    Returns
    -------
    ndarray, shape (n, n)
        [kg m^2].

    Examples
    --------
    >>> M = np.diag([2.0, 1.0, 0.5]) + 0.1
    >>> Qdd = np.linalg.solve(M, np.eye(3))
    >>> valid = np.ones((3, 3), bool)
    >>> valid[2, 0] = False  # joint 3 stuck in probe 1
    >>> bool(np.allclose(mass_least_squares(np.eye(3), Qdd, valid), M))
    True
    """
    n, P = Qdd.shape
    iu, ju = np.triu_indices(n)
    # Column of the symmetric unknown M_ij = M_ji in the parameter vector.
    index = np.empty((n, n), int)
    index[iu, ju] = index[ju, iu] = np.arange(len(iu))
    valid = valid | ~valid.any(axis=1, keepdims=True)
    A = np.zeros((int(valid.sum()), len(iu)))
    rows, probes = np.nonzero(valid)
    for r, (i, p) in enumerate(zip(rows, probes, strict=True)):
        A[r, index[i]] = Qdd[:, p]
    theta, *_ = np.linalg.lstsq(A, net[rows, probes], rcond=None)
    return theta[index]


def _stuck_threshold(method: str, window: int, dt: float, noise: tuple[float, float]) -> float:
    """Below this |acceleration| [rad/s^2] a joint counts as stuck: 5 std of the estimate."""
    joint_noise_std, velocity_noise_std = noise
    if method == "fit":
        std = acceleration_noise_std(window, dt, joint_noise_std)
    else:
        std = np.sqrt(2) * velocity_noise_std / dt
    return 0.1 + 5.0 * std


def _mass_at(sim: PandaSim, q_d: np.ndarray, *, windows: list[int], method: str,
             probes: str, probe_scale: float, compensation: str, mu: np.ndarray,
             gains: PDGains, rest: dict,
             noise: tuple[float, float]) -> tuple[np.ndarray, list[np.ndarray]] | None:
    """Settle at a target, probe it, and return (measured q probed at, M-hat per window)."""
    sim.reset(q_d)
    if compensation == "coulomb":
        rests = _three_rests(sim, q_d, mu, gains, **rest)
        if rests is None:
            return None
        # The sim rests at the last rest; the two-sided mean cancels its stiction.
        at, G_hat = rests[-1], (rests[1].tau + rests[2].tau) / 2
    else:
        at = settle(sim, q_d, gains, **rest)
        if at is None:
            return None
        G_hat = at.tau
    q_rest = _inside_limits(sim.q)
    Delta = probe_torques(at.tau, probe_scale)
    if probes == "symmetric":
        Delta = np.hstack([Delta, -Delta])
    # Centred on the best gravity estimate, +-Delta accelerate the arm symmetrically.
    T = G_hat[:, None] + Delta
    q_probed, accelerations = _accelerations(sim, q_rest, T, windows, method)
    estimates = []
    for w, Qdd in zip(windows, accelerations, strict=True):
        if compensation == "none":
            if probes == "symmetric":
                # M (Qdd+ - Qdd-) = 2 Delta: Eq. 7 on the differences, where the rest
                # torque's error and the velocity terms (even in dq) cancel.
                estimates.append(mass_from_probes(2 * Delta[:, :N], Qdd[:, :N] - Qdd[:, N:]))
            else:
                estimates.append(mass_from_probes(Delta, Qdd))
            continue
        # From rest the velocity has the sign of the acceleration: a sliding joint
        # felt -mu sign(dq); a stuck one (no measurable acceleration) an unknown torque.
        net = Delta - mu[:, None] * np.sign(Qdd)
        slid = np.abs(Qdd) > _stuck_threshold(method, w, sim.dt, noise)
        if probes == "symmetric":
            # Differences of each +- pair, where the velocity terms still cancel.
            net, Qdd = (net[:, :N] - net[:, N:]) / 2, (Qdd[:, :N] - Qdd[:, N:]) / 2
            slid = slid[:, :N] & slid[:, N:]
        estimates.append(mass_least_squares(net, Qdd, slid))
    return q_probed, estimates


def collect_mass(n_configs: int, *, seed: int = 0, friction: str | JointFriction | None = None,
                 joint_noise_std: float = 0.0, velocity_noise_std: float = 0.0,
                 window: int = DEFAULT_WINDOW, probes: str = "symmetric",
                 probe_scale: float = 1.0, method: str = "fit", compensation: str = "none",
                 mu: np.ndarray | None = None, gains: PDGains = DEFAULT_GAINS,
                 rest_tol: float | None = None, hold: int = 50,
                 max_steps: int = 3000, margin: float = 0.1, with_truth: bool = True,
                 progress: bool = True) -> MassDataset:
    r"""Mass matrices from probing torques at rest (Eq. 5-7, inverse on the right).

    At each rest (reached as in :func:`collect_gravity`) the probes
    :math:`T = \hat G\mathbf 1^\top + \Delta` (:func:`probe_torques`, one per column)
    are applied open loop, each from the rest state, and the accelerations they
    cause are fitted over ``window`` readings while :math:`\dot q` is still small:

    * ``probes="one_sided"``: Eq. 7 as written, :math:`\hat M = (T - \hat G
      \mathbf 1^\top)\,\ddot Q^{-1} = \Delta\ddot Q^{-1}`, with :math:`\hat G =
      \tau_{\text{rest}}` the measured rest torque: its error enters every probe,
      and the velocity terms bias long windows.
    * ``probes="symmetric"`` (default): each probe and its negative,
      :math:`\hat M = 2\Delta\,(\ddot Q_+ - \ddot Q_-)^{-1}`: the rest torque's
      error and the velocity terms (even in :math:`\dot q`) cancel.

    ``compensation="coulomb"`` (for dry friction): :math:`\hat G` is the two-sided
    rest torque (:func:`settle_two_sided`), the kinetic friction is taken off every
    probe, :math:`\Delta_{\text{eff}} = \Delta - \mu\odot\mathrm{sign}(\ddot Q)`,
    the equations of joints that stuck (no acceleration above 5 std of its
    estimate) are left out, and the symmetric :math:`\hat M` is solved for by least
    squares (:func:`mass_least_squares`; for symmetric probes on the pair
    differences).

    Parameters
    ----------
    n_configs : int
        Number of configurations, >= 1 (time-outs are dropped, with a warning).
    window : int
        Readings in the acceleration fit, >= 3 (``method="fit"``); see
        :data:`DEFAULT_WINDOW`.
    probes : {"symmetric", "one_sided"}
        Probe design, above.
    probe_scale : float
        Scale of :data:`PROBE_TORQUE`, in (0, 5].
    method : {"fit", "velocity"}
        ``"fit"``: :func:`estimate_acceleration` on the angle readings;
        ``"velocity"``: :math:`(\dot q_1 - \dot q_0)/\Delta t` from the velocity
        readings (exact without noise, ``window`` unused).
    compensation : {"none", "coulomb"}
        Friction compensation, above.
    seed, friction, joint_noise_std, velocity_noise_std, mu, gains, rest_tol, hold
        As for :func:`collect_gravity`.
    max_steps, margin, with_truth, progress
        As for :func:`collect_gravity`.

    Returns
    -------
    MassDataset
        ``q`` is the measured configuration each probe set started from: the mean
        of the probes' first readings.

    Examples
    --------
    >>> ds = collect_mass(1, window=3, progress=False)
    >>> float(mass_error(ds)) < 1e-4
    True
    """
    n_configs = as_count(n_configs, "n_configs", 1)
    window = as_count(window, "window", 3, MAX_STEPS)
    sim_options = _sim_options(friction, joint_noise_std, velocity_noise_std)
    options = _mass_options(method, probes, probe_scale, compensation, mu, gains, rest_tol,
                            hold, max_steps, joint_noise_std, velocity_noise_std)
    targets_rng, noise_seed = _seeds(seed)
    targets = sample_targets(n_configs, targets_rng, margin)
    results = _run_all(_mass_at, targets, noise_seed, sim_options, dict(options, windows=[window]),
                       progress, "mass probes")
    results = [r for r in results if r is not None]
    qs, Ms = [r[0] for r in results], [r[1][0] for r in results]
    _warn_dropped(n_configs - len(qs), n_configs)
    ds = MassDataset(np.array(qs).reshape(-1, N), np.array(Ms).reshape(-1, N, N))
    return attach_truth(ds) if with_truth else ds


def _mass_options(method, probes, probe_scale, compensation, mu, gains, rest_tol, hold,
                  max_steps, joint_noise_std, velocity_noise_std) -> dict:
    return dict(method=as_choice(method, "method", ACCELERATION_METHODS),
                probes=as_choice(probes, "probes", PROBE_DESIGNS),
                probe_scale=as_positive(probe_scale, "probe_scale", 5.0),
                compensation=as_choice(compensation, "compensation", MASS_COMPENSATIONS),
                mu=_friction_levels(mu), gains=_as_gains(gains),
                rest=_rest_options(rest_tol, hold, max_steps, joint_noise_std,
                                   velocity_noise_std),
                noise=(joint_noise_std, velocity_noise_std))


def window_tradeoff(windows: list[int], *, sigma: float = ENCODER_NOISE_STD, n_configs: int = 20,
                    seed: int = 0, probes: str = "symmetric", probe_scale: float = 1.0,
                    progress: bool = True) -> WindowStudy:
    r"""Relative error of :math:`\hat M` against the fitting window: noise versus bias.

    The noise of the fitted acceleration falls as :math:`w^{-5/2}`
    (:func:`acceleration_noise_std`); its bias grows as :math:`w^2` because during
    the window :math:`\dot q` grows (:math:`C(q,\dot q)\dot q \propto t^2`) and
    :math:`q` moves (:math:`\partial G/\partial q\,\Delta q \propto t^2`). The bias
    is measured on noiseless runs and the total error on runs with encoder noise
    ``sigma``, at the same configurations; both against the true model (evaluation).

    Parameters
    ----------
    windows : list of int
        Window lengths to compare, each >= 3.
    sigma : float
        Encoder noise std [rad].
    n_configs : int
        Configurations per run, >= 1.
    seed, probes, probe_scale, progress
        As for :func:`collect_mass`.

    Returns
    -------
    WindowStudy
    """
    if isinstance(windows, str) or not hasattr(windows, "__iter__"):
        raise ValueError(f"windows must be a list of window lengths, got {windows!r}")
    windows = [as_count(w, "window", 3, MAX_STEPS) for w in windows]
    if not windows:
        raise ValueError("windows must hold at least one window length, got []")
    n_configs = as_count(n_configs, "n_configs", 1)
    sigma = as_positive(sigma, "sigma", 1.0, allow_zero=True)
    medians = []
    for noise in (0.0, sigma):
        options = _mass_options("fit", probes, probe_scale, "none", None, DEFAULT_GAINS, None,
                                50, 3000, noise, 0.0)
        targets_rng, noise_seed = _seeds(seed)
        results = _run_all(_mass_at, sample_targets(n_configs, targets_rng), noise_seed,
                           _sim_options(None, noise, 0.0), dict(options, windows=windows),
                           progress, f"windows, noise {noise:g}")
        with PandaModel() as model:
            errors = [[_relative_frobenius(M, model.mass_matrix(q)) for M in Ms]
                      for q, Ms in filter(None, results)]
        medians.append(np.median(errors, axis=0))
    noise_std = [acceleration_noise_std(w, 1e-3, sigma) for w in windows]
    return WindowStudy(np.array(windows), np.array(noise_std), medians[0], medians[1])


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
        As for :func:`collect_gravity`.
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


# -- evaluation (truth enters here only) -----------------------------------------------
def attach_truth(ds: GravityDataset | MassDataset) -> GravityDataset | MassDataset:
    """A copy of ``ds`` with the true G(q) or M(q) at its measured ``q``, for evaluation."""
    with PandaModel() as model:
        if isinstance(ds, GravityDataset):
            G = np.array([model.gravity(q) for q in ds.q]).reshape(-1, N)
            return replace(ds, G_true=G)
        M = np.array([model.mass_matrix(q) for q in ds.q]).reshape(-1, N, N)
        return replace(ds, M_true=M)


def _require(ds, name: str) -> np.ndarray:
    value = getattr(ds, name)
    if value is None:
        raise ValueError(f"the dataset has no {name}: collect it with with_truth=True or "
                         f"call attach_truth")
    return value


def gravity_label_error(ds: GravityDataset) -> LabelError:
    r"""How far the labels are from the truth: :math:`\tau - G(q)` per joint.

    .. math:: e_j = \sqrt{\operatorname{mean}_i (\tau_{ij} - G_j(q_i))^2}, \qquad
              r_j = e_j / \sqrt{\operatorname{mean}_i G_j(q_i)^2}

    See :class:`LabelError` for the denominators (joint 1 has no gravity).
    """
    G = _require(ds, "G_true")
    err = ds.tau - G
    rms = np.sqrt(np.mean(err**2, axis=0))
    scale = np.sqrt(np.mean(G**2, axis=0))
    relative = np.divide(rms, scale, out=np.full(N, np.nan), where=scale > 1e-9)
    overall = float(np.sqrt(np.mean(err**2)) / np.sqrt(np.mean(G**2)))
    return LabelError(rms, relative, overall)


def _relative_frobenius(M: np.ndarray, M_true: np.ndarray) -> float:
    return float(np.linalg.norm(M - M_true) / np.linalg.norm(M_true))


def mass_errors(ds: MassDataset) -> np.ndarray:
    r"""Relative Frobenius error of each estimate, :math:`\|\hat M - M\|_F / \|M\|_F`, (N,)."""
    M_true = _require(ds, "M_true")
    return np.array([_relative_frobenius(M, T) for M, T in zip(ds.M, M_true, strict=True)])


def mass_error(ds: MassDataset) -> float:
    r"""Median over the dataset of :math:`\|\hat M - M\|_F / \|M\|_F`."""
    return float(np.median(mass_errors(ds)))
