r"""An extended Kalman filter of the arm's state and of the torque its model misses.

:class:`JointEKF` estimates :math:`x = [q, \dot q, d] \in \mathbb{R}^{21}` from noisy
encoder readings, where :math:`d` is a joint-torque disturbance: whatever the
robot's model does not explain (an unknown payload, friction, the learned
model's error). Optionally a 22nd state is the mass :math:`m` of a point mass at
the grasp point (a payload of unknown mass), which the prediction carries
through the arm's equations, :math:`(M + m M_1)\,a = \tau + d - c - G - m\,b_1`
(:class:`~pandalab.dynamics.PointMassPayload`); :math:`d` then holds only what
the model misses besides it. Its prediction is the simulator's own semi-implicit Euler step of
the model's forward dynamics under the commanded torque plus :math:`d`,

.. math:: \begin{gathered}
          a = f(q, \dot q, \tau + d; m), \quad \dot q^+ = \dot q + \Delta t\, a, \quad
          q^+ = q + \Delta t\, \dot q^+, \\
          d^+ = d + w, \quad w \sim N(0, \sigma_d^2 \Delta t\, I),
          \end{gathered}

and its covariance propagates with the Jacobian of that step at the estimate,

.. math:: \begin{gathered}
          F = \begin{bmatrix}
          I + \Delta t^2 A_q & \Delta t I + \Delta t^2 A_{\dot q} & \Delta t^2 M^{-1} \\
          \Delta t A_q & I + \Delta t A_{\dot q} & \Delta t M^{-1} \\
          0 & 0 & I \end{bmatrix}, \\
          A_q = \frac{\partial a}{\partial q}, \;
          A_{\dot q} = \frac{\partial a}{\partial \dot q}, \;
          M^{-1} = \frac{\partial a}{\partial \tau},
          \end{gathered}

:math:`P^- = F P F^\top + Q` (with the mass state, :math:`F` has one more row and
column: the mass is constant, and :math:`\partial a/\partial m = -(M + mM_1)^{-1}
(M_1 a + b_1)`; and, ``second_order``, the prediction keeps :math:`a`'s curvature in
:math:`m`, :math:`\tfrac12 a_{mm} P_{mm}` in the mean and :math:`\tfrac12 a_{mm}
a_{mm}^\top P_{mm}^2` in the covariance). The model supplies the derivatives
(``forward_dynamics_derivatives``: Pinocchio's analytical ones for
:class:`~pandalab.dynamics.PandaModel`, those of the cached learned terms for
:class:`~pandalab.control.CachedModel`). The readings are the first seven states,
:math:`H = [I \; 0 \; 0]`, so the update is filterpy's linear one
(:class:`~pandalab.estimation.ReadingsFirstKalmanFilter`).

Two options serve a learned model, whose error is a deterministic function of the
state rather than a random walk. ``mass_correction=k`` adds the :math:`k(k+1)/2`
entries of a constant symmetric correction :math:`\Delta M` to the model's leading
:math:`k \times k` block of :math:`M` as states (the prediction solves
:math:`(M + mM_1 + \Delta M)\,a = \dots`): the part of the error that follows the
acceleration. ``ensemble`` (a :class:`~pandalab.learning.ensemble.ModelEnsemble`)
sets the disturbance's walk, every few periods, from how fast bootstrap members of
the model disagree with it at the estimate: fast where the model is unsure, slow
where it is not.

:class:`pandalab.estimation.JointFilter` is the simpler filter the chapter starts
from: the model's acceleration as a known input and the constant kinematic
:math:`F` (the :math:`A` blocks dropped), no disturbance state.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from pandalab import robot
from pandalab._checks import as_float_in, as_int_in, as_positive, as_std, as_vector
from pandalab._linalg import spd_inverse
from pandalab.dynamics import PointMassPayload
from pandalab.estimation import (
    FRICTION_SMOOTHING_ESTIMATE,
    MAX_REJECTIONS,
    ReadingsFirstKalmanFilter,
    friction_estimate,
    gate_threshold,
)

N = robot.N_JOINTS

GATE_FALSE_ALARM = 1e-6
"""Probability that the default gate refuses a good reading. About one in a
thousand seconds of readings at 1 kHz."""


SETTINGS = {
    "true": {"sigma_disturbance": 0.0, "disturbance_std": 0.01, "sigma_payload": 0.0},
    "learned": {"sigma_disturbance": 0.02, "disturbance_std": 0.5, "sigma_payload": 0.3},
    "learned_ensemble": {"sigma_disturbance": 0.003, "disturbance_std": 0.5,
                         "sigma_payload": 0.3, "mass_correction": 4,
                         "mass_correction_std": 0.003, "ensemble_gain": 3.0},
}
"""Keyword arguments of :class:`JointEKF`'s disturbance and mass walk for each arm model
(``"true"``: :class:`~pandalab.dynamics.PandaModel`, ``"learned"``: the shipped
networks through ``CachedModel(..., first_order=True)``), chosen on the closed-loop
Monte Carlo of ``benchmarks/bench_estimation.py``. The true model misses almost
nothing: a constant disturbance with a tight prior, and a constant mass. The learned
one misses some 0.03 N m that change with the configuration, partly along the
payload's own direction, so both walk. ``"learned_ensemble"`` is the learned model
with its bootstrap members (pass ``ensemble=pretrained.load_ensemble()``): the
disturbance walks as fast as the members' disagreement moves (``ensemble_gain``
chosen on seeds 100-139, apart from the benchmark's 0-99), and the error of the
mass matrix's leading 4 x 4 block, which grows with the acceleration, is estimated
as a constant correction."""

UNKNOWN_PAYLOAD = {"payload_mean": robot.RATED_PAYLOAD_KG / 2,
                   "payload_std": robot.RATED_PAYLOAD_KG / 12**0.5}
"""Keyword arguments of :class:`JointEKF`'s prior on a payload of unknown mass. The
mean and standard deviation of a mass uniform on [0, the rated payload]. (A prior
centred on the bound 0 puts half its probability below it; to first order in the
mass, ``second_order=False``, the filter then lags the true mass with a covariance
that shrinks too fast.)"""

MAX_PAYLOAD = 10.0
"""Largest payload mass the filter's mass state may take [kg]."""


class JointEKF:
    r"""Extended Kalman filter of the joint positions and velocities and of a
    joint-torque disturbance.

    Parameters
    ----------
    dt : float
        Filter period [s], the control period, in (0, 1].
    sigma_q : float
        Standard deviation of the position readings [rad], in [1e-12, 1].
    model : object with ``forward_dynamics_derivatives(q, dq, tau)``
        The robot's model (:class:`~pandalab.dynamics.PandaModel`, or a learned one
        through :class:`~pandalab.control.CachedModel`).
    sigma_acc : float
        White acceleration noise [rad/s^2] on every joint: what the model misses
        that is not a slowly varying torque.
    sigma_disturbance : float
        Random-walk intensity of the disturbance [N m/sqrt(s)]: how fast what the
        model misses may change. 0 keeps the disturbance at its prior (a constant).
    disturbance_std : float or array_like, shape (7,)
        Prior standard deviation of the disturbance [N m] (its prior mean is 0).
    disturbance : bool
        Whether the filter has the disturbance state (21 states) or not (14).
    payload_std : float, optional
        When given, the filter has a payload-mass state (one more), with prior
        mean ``payload_mean`` and this standard deviation [kg], in (0, 10]. After each update
        the mass estimate is projected on [0, :data:`MAX_PAYLOAD`] (a negative
        mass would make :math:`M + mM_1` indefinite).
    payload_mean : float
        Prior mean of the payload mass [kg], in [0, 10].
    sigma_payload : float
        Random-walk intensity of the mass [kg/sqrt(s)]: lets the mass state absorb
        what the arm model misses along the payload's direction (0 for the true
        model, whose payload is a constant). Needs the mass state (``payload_std``).
    q0, dq0 : ndarray, shape (7,), optional
        Initial estimate (default: the ready pose at rest), with standard
        deviations ``sigma_q`` and ``sigma_dq0``.
    sigma_dq0 : float
        Prior standard deviation of the velocities [rad/s].
    coulomb : array_like, shape (7,), optional
        Coulomb friction levels [N m] that the commanded torque compensates: the
        prediction takes :func:`~pandalab.estimation.friction_estimate` off it, and
        its derivative in :math:`\dot q` is part of :math:`A_{\dot q}`.
    mass_correction : int
        Size k of the leading block of the mass matrix whose error the filter
        estimates, in [0, 7]: k(k+1)/2 more states, the entries of a symmetric
        :math:`\Delta M` added to the model's (constant, prior mean 0), which explain
        a torque error :math:`\Delta M a` that follows the acceleration.
    mass_correction_std : float
        Prior standard deviation of those entries [kg m^2], in (0, 1].
    ensemble : ModelEnsemble, optional
        Bootstrap members of a learned model
        (:func:`pandalab.learning.pretrained.load_ensemble`). Every ``ensemble_every``
        periods the disturbance's walk is set from how fast the members' torques
        move away from the model's at the estimate: with :math:`r_k` the rate of
        member k's disagreement over the last ``ensemble_window`` seconds,
        :math:`\sigma_d^2 I + g\, T \sum_k r_k r_k^\top / K` (:math:`g` =
        ``ensemble_gain``, :math:`T` the window); ``sigma_disturbance`` is then the
        walk where they agree.
    ensemble_gain : float
        :math:`g`, in (0, 100]: the members' spread understates the error of the
        one model, which is not their mean.
    ensemble_window : float
        :math:`T` [s], in [10 dt, 1].
    ensemble_every : int
        Periods between two evaluations of the members, in [1, 1000].
    second_order : bool
        With the mass state, whether the prediction keeps the second-order term of
        :math:`a` in :math:`m` (a truncated second-order filter along the mass):
        :math:`\tfrac12 a_{mm} P_{mm}` added to the acceleration and
        :math:`\tfrac12 a_{mm} a_{mm}^\top P_{mm}^2` to its covariance, with
        :math:`a_{mm} = \partial^2 a / \partial m^2 = -2 (M + mM_1 + \Delta M)^{-1}
        M_1\, \partial a / \partial m`. A payload of 2 kg triples the inertia that
        joints 5 and 6 move, so :math:`a` is curved in :math:`m` while the mass is
        uncertain; without the term, an early wrong turn of the mass estimate can
        lock in an overconfident error.
    gate : float, optional
        Outlier gate on the squared Mahalanobis distance of a reading (the NIS):
        default the :math:`\chi^2(7)` quantile that a good reading exceeds with
        probability :data:`GATE_FALSE_ALARM`. After
        :data:`~pandalab.estimation.MAX_REJECTIONS` refusals in a row the next
        reading is taken anyway.

    Attributes
    ----------
    nis : float
        The NIS :math:`y^\top S^{-1} y` of the last reading (gated or not).
    rejected : int
        Readings the gate refused, in total.

    Examples
    --------
    >>> from pandalab.dynamics import PandaModel
    >>> with PandaModel() as model:
    ...     f = JointEKF(1e-3, 1e-3, model=model)
    ...     f.predict(model.gravity(robot.Q_READY))
    ...     f.update(robot.Q_READY + 1e-3)
    ...     f.P.shape, f.disturbance_estimate.shape
    True
    ((21, 21), (7,))
    """

    carry_payload = False
    """The payload's torque is in the disturbance state. :meth:`predict` takes no mass."""

    def __init__(self, dt: float, sigma_q: float, *, model, sigma_acc: float = 1e-4,
                 sigma_disturbance: float = 1.0, disturbance_std=1.0, disturbance: bool = True,
                 q0: np.ndarray | None = None, dq0: np.ndarray | None = None,
                 sigma_dq0: float = 0.01, coulomb=None, gate: float | None = None,
                 payload_std: float | None = None, payload_mean: float = 0.0,
                 sigma_payload: float = 0.0, mass_correction: int = 0,
                 mass_correction_std: float = 0.003, ensemble=None,
                 ensemble_gain: float = 3.0, ensemble_window: float = 0.05,
                 ensemble_every: int = 10, second_order: bool = True):
        if not hasattr(model, "forward_dynamics_derivatives"):
            raise ValueError(f"model must offer forward_dynamics_derivatives(q, dq, tau); a "
                             f"{type(model).__name__} does not (wrap it in "
                             "pandalab.control.CachedModel)")
        if getattr(model, "first_order", True) is False:
            raise ValueError("model must be continuous in q: a CachedModel's terms step by "
                             "O(tolerance) at each refresh, torque jumps the filter cannot "
                             "explain; build it with first_order=True")
        self.dt = as_positive(dt, "dt", 1.0)
        # one period's [q, dq] per unit of acceleration: B = [dt^2 I; dt I]
        self._B = np.vstack([self.dt**2 * np.eye(N), self.dt * np.eye(N)])
        self.sigma_q = as_std(sigma_q, "sigma_q", 1.0)
        self.model = model
        self.sigma_acc = as_positive(sigma_acc, "sigma_acc", 1e4, allow_zero=True)
        self.sigma_disturbance = as_positive(sigma_disturbance, "sigma_disturbance", 1e3,
                                             allow_zero=True)
        self.sigma_payload = as_positive(sigma_payload, "sigma_payload", MAX_PAYLOAD,
                                         allow_zero=True)
        self._d = slice(2 * N, 3 * N) if disturbance else slice(2 * N, 2 * N)
        self._m = None if payload_std is None else self._d.stop      # index of the mass
        k = as_int_in(mass_correction, "mass_correction", 0, N)
        self._correction_entries = [(i, j) for i in range(k) for j in range(i, k)]
        start = self._d.stop + (payload_std is not None)
        self._c = slice(start, start + len(self._correction_entries))
        self.n = self._c.stop
        self.second_order = bool(second_order)
        self.coulomb = None if coulomb is None else as_vector(coulomb, "coulomb", N)
        self.gate = gate_threshold(N, GATE_FALSE_ALARM) if gate is None else as_positive(
            gate, "gate", 1e6)
        self.limits = robot.joint_limits()
        q0 = robot.Q_READY if q0 is None else as_vector(q0, "q0", N)
        dq0 = np.zeros(N) if dq0 is None else as_vector(dq0, "dq0", N)
        prior = [np.full(N, self.sigma_q), np.full(N, as_std(sigma_dq0, "sigma_dq0", 10.0))]
        if disturbance:
            prior.append(np.broadcast_to(np.asarray(disturbance_std, dtype=float), (N,)))
            as_vector(prior[-1], "disturbance_std", N)
            if np.any(prior[-1] <= 0):
                raise ValueError(f"disturbance_std must be > 0, got {disturbance_std}")
        if payload_std is not None:
            prior.append([as_float_in(payload_std, "payload_std", 0.0, MAX_PAYLOAD, "kg",
                                      open_lower=True)])
        if payload_std is not None or self._correction_entries:
            self._payload = PointMassPayload()
        prior.append(np.full(len(self._correction_entries), as_float_in(
            mass_correction_std, "mass_correction_std", 0.0, 1.0, "kg m^2", open_lower=True)))
        self._set_ensemble(ensemble, ensemble_gain, ensemble_window, ensemble_every)
        self.kf = ReadingsFirstKalmanFilter(dim_x=self.n, dim_z=N)
        self.kf.x = np.r_[q0, dq0, np.zeros(self.n - 2 * N)].reshape(-1, 1)
        if payload_std is not None:
            self.kf.x[self._m, 0] = as_float_in(payload_mean, "payload_mean", 0.0,
                                                MAX_PAYLOAD, "kg")
        elif payload_mean != 0.0 or self.sigma_payload > 0.0:
            name, value = (("payload_mean", payload_mean) if payload_mean != 0.0
                           else ("sigma_payload", sigma_payload))
            raise ValueError(f"{name} = {value} needs a mass state: give payload_std too")
        self.kf.P = np.diag(np.concatenate(prior) ** 2)
        self.kf.R = np.eye(N) * self.sigma_q**2
        self.kf.Q = self._process_noise()
        self.nis = 0.0
        self.rejected = 0
        self._rejected_in_row = 0

    def _set_ensemble(self, ensemble, gain: float, window: float, every: int) -> None:
        self.ensemble = ensemble
        if ensemble is None:
            return
        if not hasattr(ensemble, "disagreement"):
            raise ValueError("ensemble must be a pandalab.learning.ensemble.ModelEnsemble, "
                             f"got a {type(ensemble).__name__}")
        if self._d.stop == 2 * N:
            raise ValueError("ensemble sets the disturbance's walk: it needs the disturbance "
                             "state (disturbance=True)")
        self.ensemble_gain = as_float_in(gain, "ensemble_gain", 0.0, 100.0, "",
                                         open_lower=True)
        self.ensemble_window = as_float_in(window, "ensemble_window", 10 * self.dt, 1.0, "s")
        self.ensemble_every = as_int_in(every, "ensemble_every", 1, 1000)
        samples = max(1, int(round(self.ensemble_window / (self.ensemble_every * self.dt))))
        self._disagreements = deque(maxlen=samples + 1)
        self._walk_span = samples * self.ensemble_every * self.dt     # [s], first to last
        self._periods = 0
        self._acceleration = np.zeros(N)

    def _update_disturbance_walk(self) -> None:
        """The disturbance's Q from the ensemble's disagreement rate at the estimate."""
        if self._periods % self.ensemble_every == 0:
            self._disagreements.append(self.ensemble.disagreement(self.q, self.dq,
                                                                  self._acceleration))
            if len(self._disagreements) == self._disagreements.maxlen:
                span = self._walk_span
                rate = (self._disagreements[-1] - self._disagreements[0]) / span
                walk = (self.ensemble_gain * span * rate.T @ rate / len(rate)
                        + self.sigma_disturbance**2 * np.eye(N))
                self.kf.Q[self._d, self._d] = walk * self.dt
        self._periods += 1

    def _process_noise(self) -> np.ndarray:
        dt, Q = self.dt, np.zeros((self.n, self.n))
        Q[:2 * N, :2 * N] = self._B @ self._B.T * self.sigma_acc**2
        size = self._d.stop - self._d.start
        Q[self._d, self._d] = np.eye(size) * self.sigma_disturbance**2 * dt
        if self._m is not None:
            Q[self._m, self._m] = self.sigma_payload**2 * dt
        return Q

    @property
    def q(self) -> np.ndarray:
        """Estimated joint angles [rad], shape (7,)."""
        return self.kf.x[:N, 0].copy()

    @property
    def dq(self) -> np.ndarray:
        """Estimated joint velocities [rad/s], shape (7,)."""
        return self.kf.x[N:2 * N, 0].copy()

    @property
    def disturbance_estimate(self) -> np.ndarray:
        """Estimated joint-torque disturbance [N m], shape (7,) (zeros without the state)."""
        return self.kf.x[self._d, 0] + 0.0 if self._d.stop > 2 * N else np.zeros(N)

    @property
    def has_payload_state(self) -> bool:
        """Whether the filter estimates a payload mass (built with ``payload_std``)."""
        return self._m is not None

    @property
    def payload_estimate(self) -> float:
        """Estimated payload mass [kg] (0 without the mass state)."""
        return 0.0 if self._m is None else float(self.kf.x[self._m, 0])

    @property
    def payload_std(self) -> float:
        """Standard deviation of the mass estimate [kg] (0 without the mass state)."""
        return 0.0 if self._m is None else float(np.sqrt(self.kf.P[self._m, self._m]))

    @property
    def P(self) -> np.ndarray:
        """Covariance of the state ``[q, dq, d, m, dM]`` (without the states the filter
        was built without), shape (n, n): the leading (14, 14) block is ``[q, dq]``'s."""
        return self.kf.P.copy()

    def reset_payload(self, mass: float, std: float) -> None:
        """Restart the mass state at ``mass`` [kg] with standard deviation ``std`` [kg],
        uncorrelated with the rest: when the hand grasps or lets go of an object.

        Raises
        ------
        ValueError
            Without the mass state, or for a mass outside [0, :data:`MAX_PAYLOAD`] or a
            std outside (0, :data:`MAX_PAYLOAD`].
        """
        if not self.has_payload_state:
            raise ValueError("this JointEKF has no payload-mass state (build it with "
                             "payload_std=...)")
        self.kf.x[self._m, 0] = as_float_in(mass, "mass", 0.0, MAX_PAYLOAD, "kg")
        std = as_float_in(std, "std", 0.0, MAX_PAYLOAD, "kg", open_lower=True)
        self.kf.P[self._m, :] = self.kf.P[:, self._m] = 0.0
        self.kf.P[self._m, self._m] = std**2

    def predict(self, tau: np.ndarray) -> None:
        """Propagate one period under the commanded torque ``tau`` [N m], shape (7,)."""
        tau = as_vector(tau, "tau", N)
        if self.ensemble is not None:
            self._update_disturbance_walk()
        x, dt = self.kf.x[:, 0], self.dt
        # The estimate may overshoot a limit by noise; the model is queried inside them.
        q = np.minimum(np.maximum(x[:N], self.limits.q_min), self.limits.q_max)
        dq = x[N:2 * N]
        if self._d.stop > 2 * N:
            tau = tau + x[self._d]
        if self.coulomb is not None:
            tau = tau - friction_estimate(self.coulomb, dq)
        a, columns, a_mm = self._acceleration_and_derivatives(q, dq, tau)
        Q = self.kf.Q
        if a_mm is not None and self.second_order:
            var = self.kf.P[self._m, self._m]
            a = a + 0.5 * var * a_mm
            g = self._B @ a_mm          # B (var^2 a_mm a_mm' / 2) B', of rank one
            Q = Q.copy()
            Q[:2 * N, :2 * N] += 0.5 * var**2 * np.outer(g, g)
        self._acceleration = a
        dq_next = dq + dt * a
        self.kf.x = np.r_[x[:N] + dt * dq_next, dq_next, x[2 * N:]].reshape(-1, 1)
        F = self._jacobian(columns)
        self.kf.F = F
        self.kf.P = F @ self.kf.P @ F.T + Q
        self.kf.x_prior, self.kf.P_prior = self.kf.x.copy(), self.kf.P.copy()

    def _acceleration_and_derivatives(self, q, dq, tau) -> tuple[np.ndarray, list,
                                                                 np.ndarray | None]:
        r""":math:`a`, its derivatives in the states, ``[A_q, A_dq, (A_d), (A_m), (A_c)]``,
        and with the mass state :math:`\partial^2 a / \partial m^2` (else None)."""
        if self._m is None and not self._correction_entries:
            a, A_q, A_dq, M_inv = self.model.forward_dynamics_derivatives(q, dq, tau)
            columns = [A_q, A_dq + self._friction_slope(dq, M_inv)]
            return a, columns + [M_inv] * (self._d.stop > 2 * N), None
        # With a mass m at the grasp point, u = M_1 a + b_1 per kilogram, and a
        # correction dM to M: (M + dM) a + c + G = tau - m u, so a is the arm's forward
        # dynamics at tau - m u - dM a, and implicitly
        # (M + m M_1 + dM) da = M (arm's da at fixed torque) - m du - (d dM) a.
        m = 0.0 if self._m is None else float(self.kf.x[self._m, 0])
        M, E = self.model.mass_matrix(q), self._mass_correction_matrix()
        M_1, b_1 = self._payload._dynamics(q, dq)
        L = self._inverse_of_corrected(M + m * M_1 + E)
        a = L @ (tau - self.model.inverse_dynamics(q, dq, np.zeros(N)) - m * b_1)
        u, u_q, u_dq, _ = self._payload._inverse_dynamics_derivatives(q, dq, a)
        _, A_q, A_dq, _ = self.model.forward_dynamics_derivatives(q, dq, tau - m * u - E @ a)
        columns = [L @ (M @ A_q - m * u_q),
                   L @ (M @ A_dq - m * u_dq) + self._friction_slope(dq, L)]
        a_m = -L @ u                     # (M + m M_1 + dM) a_m = -(M_1 a + b_1)
        columns += [L] * (self._d.stop > 2 * N) + [a_m[:, None]] * (self._m is not None)
        if self._correction_entries:
            A_c = np.zeros((N, len(self._correction_entries)))
            for column, (i, j) in enumerate(self._correction_entries):
                A_c[i, column] -= a[j]
                if i != j:
                    A_c[j, column] -= a[i]
            columns.append(L @ A_c)
        # differentiating once more in m: 2 M_1 a_m + (M + m M_1 + dM) a_mm = 0
        return a, columns, None if self._m is None else -2.0 * L @ (M_1 @ a_m)

    def _inverse_of_corrected(self, A: np.ndarray) -> np.ndarray:
        r""":math:`(M + mM_1 + \Delta M)^{-1}`, saying which options to change when the
        correction made it indefinite."""
        try:
            return spd_inverse(A)
        except np.linalg.LinAlgError as e:
            if not self._correction_entries:
                raise
            raise np.linalg.LinAlgError(
                "the mass-matrix correction made M + dM indefinite: estimate a smaller "
                "block (mass_correction) or give it a tighter prior (mass_correction_std)"
            ) from e

    def _mass_correction_matrix(self) -> np.ndarray:
        r""":math:`\Delta M` from its states, shape (7, 7)."""
        E = np.zeros((N, N))
        for value, (i, j) in zip(self.kf.x[self._c, 0], self._correction_entries, strict=True):
            E[i, j] = E[j, i] = value
        return E

    @property
    def mass_correction_estimate(self) -> np.ndarray:
        r"""Estimated correction :math:`\Delta M` to the model's mass matrix [kg m^2],
        shape (7, 7) (zeros without the correction states)."""
        return self._mass_correction_matrix()

    def _friction_slope(self, dq: np.ndarray, M_inv: np.ndarray) -> np.ndarray | float:
        r"""The compensated friction's part of :math:`A_{\dot q}`."""
        if self.coulomb is None:
            return 0.0
        smoothing = FRICTION_SMOOTHING_ESTIMATE
        # d/dx tanh = 1 - tanh^2 (= sech^2, without cosh's overflow at high speed)
        return -M_inv * (self.coulomb / smoothing * (1.0 - np.tanh(dq / smoothing) ** 2))

    def _jacobian(self, columns: list[np.ndarray]) -> np.ndarray:
        """:math:`F`, the Jacobian of one semi-implicit Euler step, from the
        acceleration's derivatives in the states (``columns``)."""
        dt, F = self.dt, np.eye(self.n)
        velocity = dt * np.hstack(columns)
        velocity[:, N:2 * N] += np.eye(N)
        F[N:2 * N] = velocity
        F[:N, :N] += dt * velocity[:, :N]          # q+ = q + dt dq+
        F[:N, N:] = dt * velocity[:, N:]
        return F

    def update(self, q_measured: np.ndarray) -> bool:
        """Correct with one reading of the encoders.

        Returns
        -------
        bool
            False when the gate refused the reading (the estimate is unchanged).
        """
        z = as_vector(q_measured, "q_measured", N)
        y, S, S_inv = self.kf.innovation(z)
        self.nis = float(y @ S_inv @ y)
        if self.nis > self.gate and self._rejected_in_row < MAX_REJECTIONS:
            self.rejected += 1
            self._rejected_in_row += 1
            return False
        self._rejected_in_row = 0
        self.kf.correct(z, y, S, S_inv)
        if self._m is not None:
            self.kf.x[self._m, 0] = min(max(self.kf.x[self._m, 0], 0.0), MAX_PAYLOAD)
        return True

    def mahalanobis2(self, q_measured: np.ndarray) -> float:
        r"""The NIS a reading would have, :math:`y^\top S^{-1} y` (the filter is unchanged)."""
        y, _, S_inv = self.kf.innovation(as_vector(q_measured, "q_measured", N))
        return float(y @ S_inv @ y)
