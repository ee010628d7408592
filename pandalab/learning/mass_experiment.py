r"""The mass experiment: mass matrices from probing torques at rest (proposal, Sec. 3.1).

From rest (:mod:`pandalab.learning.rest`), :math:`n = 7` probing torques
:math:`T = G\,\mathbf 1^\top + \Delta` give accelerations
:math:`\ddot Q = [\ddot q_1 \dots \ddot q_7]`; while :math:`\dot q \approx 0`
the velocity terms vanish and :math:`M \ddot Q = T - G \mathbf 1^\top = \Delta`
(Eq. 5-7),

.. math:: M = (T - G\,\mathbf 1^\top)\,\ddot Q^{-1} = \Delta\,\ddot Q^{-1}

(the inverse sits on the right; the proposal's Eq. 7 puts it on the left). By
default each probe is paired with its negative, :math:`T_\pm = \tau_{\text{rest}}
\mathbf 1^\top \pm \Delta`, and Eq. 7 is applied to the differences,
:math:`M = 2\Delta\,(\ddot Q_+ - \ddot Q_-)^{-1}`: the error of the measured
rest torque cancels, and so do the velocity terms (even in :math:`\dot q`),
which allows windows long enough to average the encoder noise down. The
accelerations are fitted to the angle readings
(:func:`~pandalab.learning.acceleration.estimate_acceleration`).

**Simulation shortcut**, which changes no label: each mass probe starts from the
rest state restored by ``sim.reset(sim.q)`` (the simulator's own state), where a
real robot would drive back and settle again.

**Beyond a real Panda.** The probes accelerate light configurations by up to a few
hundred rad/s^2 and a few rad/s within the window, past libfranka's limits (7.5-20
rad/s^2, 2.2-2.6 rad/s), which the torque-mode simulator does not enforce: weaker
probes would drown in the encoder noise at the default window.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from pandalab import robot
from pandalab._checks import as_choice, as_count, as_positive, as_vector, check_finite_result
from pandalab.dynamics import PandaModel
from pandalab.friction import JointFriction
from pandalab.learning.acceleration import acceleration_noise_std, estimate_acceleration
from pandalab.learning.data import MassDataset
from pandalab.learning.rest import (
    DEFAULT_GAINS,
    MAX_STEPS,
    PDGains,
    _as_gains,
    _friction_levels,
    _inside_limits,
    _rest_options,
    _run_all,
    _seeds,
    _sim_options,
    _three_rests,
    _warn_dropped,
    sample_targets,
    settle,
)
from pandalab.learning.truth import _relative_frobenius, attach_truth
from pandalab.sim import PandaSim

N = robot.N_JOINTS
_LIMITS = robot.joint_limits()

MASS_COMPENSATIONS = ("none", "coulomb")
"""Options of :func:`collect_mass`. Raw probes, or the two-sided gravity estimate and
the Coulomb torque :math:`\\mu\\,\\mathrm{sign}(\\dot q)` subtracted from each probe."""
PROBE_DESIGNS = ("symmetric", "one_sided")
"""Probe sets of :func:`collect_mass`. Each probe and its negative, or the probes alone
(Eq. 7 as written)."""
ACCELERATION_METHODS = ("fit", "velocity")
"""Acceleration estimators of :func:`collect_mass`. A quadratic fit to the measured
angles, or the one-step difference of the measured velocities."""

ENCODER_NOISE_STD = 3e-5
"""The encoder noise [rad] the defaults are chosen for. The geometric middle of the
1e-5..1e-4 rad a Panda's joint readings scatter by."""


@dataclass(frozen=True)
class WindowStudy:
    r"""How the fitting window trades noise against bias (:func:`window_tradeoff`).

    Attributes
    ----------
    window : ndarray of int, shape (K,)
        Number of readings in the fit.
    accel_noise_std : ndarray, shape (K,)
        Analytic std of the fitted acceleration [rad/s^2]
        (:func:`~pandalab.learning.acceleration.acceleration_noise_std`).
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


# -- mass matrix ---------------------------------------------------------------------
HADAMARD_CORE = scipy.linalg.hadamard(8)[1:, 1:].astype(float)
r"""The 7x7 ±1 probe pattern. Sylvester's Hadamard matrix of order 8 without its
all-ones row and column. :math:`SS^\top = 8I - \mathbf 1\mathbf 1^\top`, so its
singular values are :math:`\sqrt 8` (six times) and 1: condition number
:math:`2\sqrt 2`. Every probe pushes every joint by its full amplitude, so under
friction every joint breaks away and the sign of its motion is known."""

PROBE_TORQUE = np.array([10.0, 10.0, 5.0, 5.0, 2.0, 2.0, 1.0])
"""Probe amplitude per joint at ``probe_scale = 1`` [N m]. At least 3x the identified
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

    At each rest (reached as in
    :func:`~pandalab.learning.gravity_experiment.collect_gravity`) the probes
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
    rest torque (:func:`~pandalab.learning.rest.settle_two_sided`), the kinetic
    friction is taken off every probe,
    :math:`\Delta_{\text{eff}} = \Delta - \mu\odot\mathrm{sign}(\ddot Q)`, the
    equations of joints that stuck (no acceleration above 5 std of its estimate)
    are left out, and the symmetric :math:`\hat M` is solved for by least squares
    (:func:`mass_least_squares`; for symmetric probes on the pair differences).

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
        ``"fit"``: :func:`~pandalab.learning.acceleration.estimate_acceleration` on
        the angle readings;
        ``"velocity"``: :math:`(\dot q_1 - \dot q_0)/\Delta t` from the velocity
        readings (exact without noise, ``window`` unused).
    compensation : {"none", "coulomb"}
        Friction compensation, above.
    seed, friction, joint_noise_std, velocity_noise_std, mu, gains, rest_tol, hold
        As for :func:`~pandalab.learning.gravity_experiment.collect_gravity`.
    max_steps, margin, with_truth, progress
        As for :func:`~pandalab.learning.gravity_experiment.collect_gravity`.

    Returns
    -------
    MassDataset
        ``q`` is the measured configuration each probe set started from: the mean
        of the probes' first readings.

    Examples
    --------
    >>> from pandalab.learning.truth import mass_error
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
    (:func:`~pandalab.learning.acceleration.acceleration_noise_std`); its bias grows
    as :math:`w^2` because during the window :math:`\dot q` grows
    (:math:`C(q,\dot q)\dot q \propto t^2`) and :math:`q` moves
    (:math:`\partial G/\partial q\,\Delta q \propto t^2`). The bias is measured on
    noiseless runs and the total error on runs with encoder noise ``sigma``, at the
    same configurations; both against the true model (evaluation).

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
