r"""Joint-space control laws on the robot's model, and the payload's regressor.

Four laws, each taking the robot's model as a parameter (the true arm,
:class:`~pandalab.dynamics.PandaModel`, or the learned
:class:`~pandalab.learning.networks.LearnedModel`), with the tracking errors
:math:`\tilde q = q - q_d`, :math:`\dot{\tilde q} = \dot q - \dot q_d`:

* :class:`PD`: :math:`\tau = -K_P\tilde q - K_D\dot{\tilde q}`, no model;
* :class:`PDGravity`: the same plus :math:`\hat G(q)`;
* :class:`ComputedTorque`: :math:`\tau = \hat M(q)(\ddot q_d - K_D\dot{\tilde q}
  - K_P\tilde q) + \hat C(q, \dot q)\dot q + \hat G(q)`, gains in 1/s^2 and 1/s;
* :class:`AdaptiveController`: Slotine and Li's adaptive law for an unknown
  payload. With the sliding variable :math:`s = \dot{\tilde q} + \Lambda\tilde q`
  and the reference motion :math:`\dot q_r = \dot q_d - \Lambda\tilde q`,
  :math:`\ddot q_r = \ddot q_d - \Lambda\dot{\tilde q}`,

  .. math::

      \tau = \hat M\ddot q_r + \hat C\dot q_r + \hat G
             + Y_m(q, \dot q, \dot q_r, \ddot q_r)\,\hat m - K_D s, \qquad
      \dot{\hat m} = -\gamma\, Y_m^\top s,

  with :math:`\hat m` projected on :math:`[0, m_{\max}]`. For an exact arm model
  and a point-mass payload, :math:`V = \tfrac12 s^\top M s + \tfrac1{2\gamma}
  (\hat m - m)^2` has :math:`\dot V = -s^\top K_D s` (derived and checked with
  sympy in the chapter "Designing the adaptive law with Lyapunov").

The payload regressor (:func:`point_mass_regressor`) is pure kinematics: a point
mass :math:`m` at the grasp point :math:`p(q)` adds
:math:`m J_p^\top J_p` to :math:`M`, :math:`m J_p^\top \dot J_p` to :math:`C`
(the choice that keeps :math:`\dot M - 2C` skew) and :math:`-m J_p^\top g` to
:math:`G`, so its torque is :math:`Y_m m` with
:math:`Y_m = J_p^\top(J_p\ddot q_r + \dot J_p\dot q_r - g)`.

Controllers see what the robot's software sees: joint readings (raw or
filtered) and the reference; :class:`pandalab.loop.RobotSoftware` feeds them each
period, and :func:`pandalab.loop.run` runs it on the simulator and records what
happened (``control.run`` and ``control.RunLog`` are its old names).
Every command is clipped to the Panda's torque limits, as the robot would.
"""

from __future__ import annotations

import operator
from typing import Protocol

import numpy as np

from pandalab import robot
from pandalab._checks import RATE_BOUND, as_bounded_vector, as_positive, as_spd_matrix, as_vector
from pandalab._linalg import spd_inverse, spd_solve
from pandalab.dynamics import (
    RIGID_PAYLOAD_PARAMETERS,
    PointMassPayload,
    RigidPayload,
    loaded_forward_dynamics,
)
from pandalab.estimation import friction_estimate

N = robot.N_JOINTS
_TAU_MAX = robot.joint_limits().tau_max
_PAYLOAD = PointMassPayload()      # the payload's kinematics, for any arm model


class DynamicsModel(Protocol):
    """What a controller needs of a model: :class:`~pandalab.dynamics.PandaModel` or
    :class:`~pandalab.learning.networks.LearnedModel`."""

    def gravity(self, q: np.ndarray) -> np.ndarray: ...

    def inverse_dynamics(self, q: np.ndarray, dq: np.ndarray,
                         ddq: np.ndarray) -> np.ndarray: ...

    def reference_torque(self, q: np.ndarray, dq: np.ndarray, dq_r: np.ndarray,
                         ddq_r: np.ndarray) -> np.ndarray: ...


# --------------------------------------------------------------------------- #
# Input checks
# --------------------------------------------------------------------------- #

def as_gain(K, name: str, n: int = N) -> np.ndarray:
    """A gain as an (n, n) symmetric positive definite matrix, or ValueError.

    Parameters
    ----------
    K : float, array_like of shape (n,) or (n, n)
        A scalar (times the identity), a diagonal, or a full matrix.
    name : str
        Named in the error message.

    Examples
    --------
    >>> as_gain([1.0, 2.0], "K_D", n=2)
    array([[1., 0.],
           [0., 2.]])

    Every entry is at most :data:`GAIN_BOUND` in magnitude.
    """
    gain = as_spd_matrix(K, name, n)
    largest = float(np.abs(gain).max())
    if largest > GAIN_BOUND:
        raise ValueError(f"{name} has an entry of magnitude {largest:.3g}, above the "
                         f"bound {GAIN_BOUND:.0e}")
    return gain


GAIN_BOUND = 1e6
"""Largest magnitude of a gain's entry accepted by :func:`as_gain`. A thousand times
the stiffest joint servo (600 N m/rad), small enough that a gain times any accepted
state (every entry within 1e6) stays finite."""


PD_STIFFNESS = (600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0)
"""Default joint stiffness of :class:`PD` and :class:`PDGravity` [N m/rad]."""

PD_DAMPING = (50.0, 50.0, 50.0, 50.0, 15.0, 10.0, 2.0)
r"""Default joint damping [N m s/rad]. A damping torque acting on the last reading
is stable in discrete time only while :math:`K_{D,j}\,\Delta t / M_{jj} < 2`;
the wrist's :math:`M_{77}` is 0.007 kg m^2, so at 1 kHz joint 7 takes at most
about 10 (this default keeps a factor of five)."""


MAX_MASS_ESTIMATE = 10.0
"""Largest upper bound of the mass projection [kg]."""

FRICTION_SMOOTHING = 0.002
"""Desired velocity [rad/s] over which the Coulomb compensation changes sign (tanh).

Small, because the reference is free of noise, and a joint whose reference only
creeps (a few mrad/s, common on a planned path) needs the whole level or it
sticks: with 0.01, a joint creeping at 5 mrad/s got 46 % of it and stuck, and
the error it built up was learned as payload (+25 % for a 0.1 kg box)."""

def _state(q, dq) -> tuple[np.ndarray, np.ndarray]:
    return as_vector(q, "q", N), as_vector(dq, "dq", N)


_REFERENCE = ("dq", "dq_r", "ddq_r")


def _trusted(model, name: str, default=None):
    """``model``'s method ``name`` for inputs already checked: the private twin ``_name``
    of this package's models (no second check inside the loop), else ``name`` itself
    (or ``default`` where the model has neither)."""
    return getattr(model, "_" + name, None) or getattr(model, name, default)


def _rates(names: tuple[str, ...], *rates) -> tuple[np.ndarray, ...]:
    return tuple(as_bounded_vector(x, name, N, RATE_BOUND)
                 for x, name in zip(rates, names, strict=True))


def _reference(q_d, dq_d, ddq_d) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return as_vector(q_d, "q_d", N), as_vector(dq_d, "dq_d", N), as_vector(ddq_d, "ddq_d", N)


_TAU_MIN = -_TAU_MAX


def _clip(tau: np.ndarray) -> np.ndarray:
    # The two ufuncs: np.clip's wrapper costs more than the clipping at n = 7.
    return np.minimum(np.maximum(tau, _TAU_MIN), _TAU_MAX)


def saturated_periods(tau: np.ndarray, tau_max: np.ndarray = _TAU_MAX) -> int:
    """How many rows of ``tau`` (one per control period, shape (K, 7), [N m]) have
    some joint's command at its limit ``tau_max`` [N m]: the periods the clip acted."""
    return int(np.sum(np.any(np.abs(tau) >= tau_max - 1e-9, axis=1)))


# --------------------------------------------------------------------------- #
# Payload regressor
# --------------------------------------------------------------------------- #

def point_mass_regressor(q, dq, dq_r, ddq_r) -> np.ndarray:
    r"""Torque per kilogram of a point mass at the grasp point, :math:`Y_m` [N m/kg].

    .. math:: Y_m = J_p^\top \left(J_p\ddot q_r + \dot J_p(q, \dot q)\,\dot q_r - g\right)

    With :math:`\dot q_r = \dot q`, :math:`\ddot q_r = \ddot q` this is the
    payload's share of the inverse dynamics, per unit mass, and that is how it is
    evaluated: the inverse dynamics of one kilogram alone at the grasp point
    (:class:`pandalab.dynamics.PointMassPayload`); ``tests/test_rigid_body.py``
    checks it against the formula with :math:`J_p` and :math:`\dot J_p`.

    Parameters
    ----------
    q, dq : array_like, shape (7,)
        Joint angles [rad] and velocities [rad/s].
    dq_r, ddq_r : array_like, shape (7,)
        Reference velocity [rad/s] and acceleration [rad/s^2].

    Returns
    -------
    numpy.ndarray, shape (7,)

    Examples
    --------
    At rest only gravity remains: 1 kg in the ready pose loads the shoulder and
    elbow pitch joints (2, 4, 6) and nothing else.

    >>> Y = point_mass_regressor(robot.Q_READY, np.zeros(7), np.zeros(7), np.zeros(7))
    >>> print(np.round(Y, 2) + 0.0)   # + 0.0: no negative zeros
    [ 0.   -3.01  0.    4.63  0.    0.86  0.  ]
    """
    return _PAYLOAD.regressor(q, dq, dq_r, ddq_r)


def point_mass_dynamics(q, dq) -> tuple[np.ndarray, np.ndarray]:
    r"""What a kilogram at the grasp point adds to :math:`M` and to :math:`c + G`.

    .. math:: M_1 = J_p^\top J_p, \qquad b_1 = J_p^\top(\dot J_p \dot q - g)

    Returns
    -------
    M_1 : numpy.ndarray, shape (7, 7)
    b_1 : numpy.ndarray, shape (7,)
    """
    return _PAYLOAD.dynamics(q, dq)


# --------------------------------------------------------------------------- #
# Controllers
# --------------------------------------------------------------------------- #

class PD:
    r"""Joint PD control, :math:`\tau = -K_P\tilde q - K_D\dot{\tilde q}` (no model).

    Parameters
    ----------
    K_P : float or array_like
        Stiffness [N m/rad]: scalar, diagonal (7,) or SPD (7, 7) (:func:`as_gain`).
    K_D : float or array_like
        Damping [N m s/rad], likewise.
    """

    def __init__(self, K_P=PD_STIFFNESS, K_D=PD_DAMPING):
        self.K_P, self.K_D = as_gain(K_P, "K_P"), as_gain(K_D, "K_D")

    def _pd(self, q, dq, q_d, dq_d) -> np.ndarray:
        return -self.K_P @ (q - q_d) - self.K_D @ (dq - dq_d)

    def command(self, q, dq, q_d, dq_d, ddq_d) -> np.ndarray:
        """Torque [N m], shape (7,), clipped to the torque limits, for one control period.

        Parameters
        ----------
        q, dq : array_like, shape (7,)
            The robot's (measured or estimated) joint angles and velocities.
        q_d, dq_d, ddq_d : array_like, shape (7,)
            The reference at this instant.
        """
        return self._command(*_state(q, dq), *_reference(q_d, dq_d, ddq_d))

    def _command(self, q, dq, q_d, dq_d, ddq_d) -> np.ndarray:
        return _clip(self._pd(q, dq, q_d, dq_d))


class PDGravity(PD):
    r"""PD plus the model's gravity, :math:`\tau = -K_P\tilde q - K_D\dot{\tilde q} + \hat G(q)`.

    Parameters
    ----------
    model : DynamicsModel
        Supplies :math:`\hat G`.
    K_P, K_D
        As for :class:`PD`.
    """

    def __init__(self, model: DynamicsModel, K_P=PD_STIFFNESS, K_D=PD_DAMPING):
        super().__init__(K_P, K_D)
        self.model = model

    def _command(self, q, dq, q_d, dq_d, ddq_d) -> np.ndarray:
        return _clip(self._pd(q, dq, q_d, dq_d) + self.model.gravity(q))


class ComputedTorque(PD):
    r"""Computed torque (inverse dynamics) control.

    .. math:: \tau = \hat M(q)\,(\ddot q_d - K_D\dot{\tilde q} - K_P\tilde q)
              + \hat C(q, \dot q)\dot q + \hat G(q)

    With an exact model the error obeys :math:`\ddot{\tilde q} + K_D\dot{\tilde q}
    + K_P\tilde q = 0`; a wrong model (a payload it does not know) leaves a
    disturbance :math:`\hat M^{-1}` times the torque it misses.

    Parameters
    ----------
    model : DynamicsModel
        Supplies the inverse dynamics.
    K_P : float or array_like
        [1/s^2] (e.g. :math:`\omega^2`).
    K_D : float or array_like
        [1/s] (e.g. :math:`2\zeta\omega`).
    """

    def __init__(self, model: DynamicsModel, K_P=400.0, K_D=40.0):
        super().__init__(K_P, K_D)
        self.model = model

    def _command(self, q, dq, q_d, dq_d, ddq_d) -> np.ndarray:
        v = ddq_d + self._pd(q, dq, q_d, dq_d)
        return _clip(self.model.inverse_dynamics(q, dq, v))


class AdaptiveController:
    r"""Slotine-Li adaptive tracking control with an unknown point-mass payload.

    See the module docstring for the law and its Lyapunov function.

    Parameters
    ----------
    model : DynamicsModel
        The arm without the payload (true or learned).
    dt : float
        Control period [s]: the adaptation integrates over it.
    Lambda : float or array_like
        Error-to-velocity gain [1/s], SPD.
    K_D : float or array_like, optional
        A constant damping of the sliding variable [N m s/rad], SPD. The default
        None scales it with the model's inertia, :math:`K_D(q) = \kappa \hat M(q)`
        (SPD whenever :math:`\hat M` is; :math:`\dot V = -s^\top K_D(q) s` still
        holds): every mode of the arm is then damped at the rate :math:`\kappa`.
        A constant diagonal gain is not safe at 1 kHz: the light wrist modes make
        :math:`\Delta t\,\lambda_{\max}(M^{-1}K_D)` exceed 2, the stability limit of
        a damping that acts on the last reading, in parts of the workspace (4.4 for
        diag(60, 60, 60, 60, 15, 15, 5) over 1000 random configurations).
    damping : float
        :math:`\kappa` [1/s], when ``K_D`` is None.
    gamma : float
        Adaptation gain, > 0 [kg^2/(N m)]: :math:`Y_m^\top s` is a power per kilogram.
    m_hat : float
        Initial mass estimate [kg], in ``[0, m_max]``.
    m_max : float
        Upper bound of the projection [kg], in (0, 10]; the default is the rated
        payload (3 kg); a task that must notice a heavier object sets it higher.
    adapt : bool
        False freezes :math:`\hat m` (a fixed-model controller with the same gains).
    coulomb : array_like, shape (7,), optional
        Coulomb friction levels [N m] to compensate, as
        :math:`\mu \odot \tanh(\dot q_d / v_\epsilon)` on the desired velocity
        (:data:`FRICTION_SMOOTHING`); the law itself does not model friction, which
        otherwise enters the adaptation as a disturbance.
    rest_speed : float
        Adaptation pauses while :math:`\|\dot q_d\| \le` ``rest_speed`` [rad/s]:
        an arm held still by static friction rests anywhere in the friction band,
        and the error it leaves would be integrated into :math:`\hat m` as if it
        were payload (0: always adapt).
    average_tolerance : float
        An estimate farther than this from the running mean :attr:`m_average`
        [kg] restarts the mean from it: a gap that wide is a change of mass, not
        the wander (a few hundredths of a kilogram with 1 mrad encoder noise).

    Attributes
    ----------
    m_hat : float
        The current estimate [kg], the one the law uses.
    m_average : float
        The mean of :math:`\hat m` over the adapting periods since
        :meth:`restart_average` [kg], the better figure to report (see there).

    Examples
    --------
    >>> from pandalab.dynamics import PandaModel
    >>> with PandaModel() as model:
    ...     ctrl = AdaptiveController(model, dt=1e-3)
    ...     tau = ctrl.command(robot.Q_READY, np.zeros(7), robot.Q_READY, np.zeros(7),
    ...                        np.zeros(7))
    ...     bool(np.allclose(tau, model.gravity(robot.Q_READY)))
    True
    """

    def __init__(self, model: DynamicsModel, dt: float, *, Lambda=10.0,
                 K_D=None, damping: float = 30.0, gamma: float = 5.0,
                 m_hat: float = 0.0, m_max: float = robot.RATED_PAYLOAD_KG, adapt: bool = True,
                 coulomb=None, rest_speed: float = 0.0, average_tolerance: float = 0.1):
        self.model = model
        self.dt = as_positive(dt, "dt", 0.1)
        self.Lambda = as_gain(Lambda, "Lambda")
        self.K_D = None if K_D is None else as_gain(K_D, "K_D")
        self.damping = as_positive(damping, "damping", 1.0 / self.dt)
        self.gamma = as_positive(gamma, "gamma", 1e6)
        self.m_max = as_positive(m_max, "m_max", MAX_MASS_ESTIMATE)
        self.m_hat = as_positive(m_hat, "m_hat", self.m_max, allow_zero=True)
        self.adapt = bool(adapt)
        self.rest_speed = as_positive(rest_speed, "rest_speed", 1.0, allow_zero=True)
        self.average_tolerance = as_positive(average_tolerance, "average_tolerance",
                                             self.m_max)
        self.coulomb = None if coulomb is None else as_vector(coulomb, "coulomb", N)
        if self.coulomb is not None and np.any(self.coulomb < 0):
            raise ValueError(f"coulomb must be >= 0, got {self.coulomb}")
        # A model that computes both terms itself does it faster (PandaModel: in C++).
        self._terms = _trusted(model, "adaptive_terms", self._model_and_kinematic_terms)
        self._mass_matrix = _trusted(model, "mass_matrix")
        self.restart_average()

    def restart_average(self) -> None:
        r"""Start a new mean of :math:`\hat m`, over the adapting periods from now on.

        With a constant gain, :math:`\hat m` does not settle: noise and the
        model's small errors keep it wandering about the value it converged to
        (by a few hundredths of a kilogram, a fifth of a 0.1 kg box, with 1 mrad
        encoder noise and friction). The mean of those iterates is the estimate
        with far less spread: Polyak and Juditsky's averaging of a stochastic
        approximation (SIAM J. Control Optim. 30(4), 1992). The law itself keeps
        using :math:`\hat m`, which follows a change of mass; the mean starts
        again from :math:`\hat m` whenever the two are more than
        ``average_tolerance`` apart, so that it follows the change too.
        """
        self._sum, self._periods = 0.0, 0

    @property
    def m_average(self) -> float:
        """Mean of ``m_hat`` over the adapting periods since :meth:`restart_average` [kg]
        (``m_hat`` itself before the first)."""
        return self._sum / self._periods if self._periods else self.m_hat

    def _add_to_average(self, m_hat: float) -> None:
        if self._periods and abs(m_hat - self.m_average) > self.average_tolerance:
            self.restart_average()
        self._sum += m_hat
        self._periods += 1

    def sliding(self, q, dq, q_d, dq_d) -> np.ndarray:
        r""":math:`s = \dot{\tilde q} + \Lambda\tilde q` [rad/s], shape (7,)."""
        return (dq - dq_d) + self.Lambda @ (q - q_d)

    def _model_and_kinematic_terms(self, q, dq, dq_r, ddq_r) -> tuple[np.ndarray, np.ndarray]:
        return (self.model.reference_torque(q, dq, dq_r, ddq_r),
                point_mass_regressor(q, dq, dq_r, ddq_r))

    def damping_gain(self, q: np.ndarray) -> np.ndarray:
        r""":math:`K_D` at ``q`` [N m s/rad], shape (7, 7): constant or :math:`\kappa\hat M(q)`."""
        return self._damping_gain(as_vector(q, "q", N))

    def _damping_gain(self, q: np.ndarray) -> np.ndarray:
        if self.K_D is not None:
            return self.K_D
        return self.damping * self._mass_matrix(q)

    def command(self, q, dq, q_d, dq_d, ddq_d) -> np.ndarray:
        """Torque [N m] for this period; then :math:`\\hat m` advances by ``dt``.

        Parameters are as for :meth:`PD.command`.
        """
        return self._command(*_state(q, dq), *_reference(q_d, dq_d, ddq_d))

    def _command(self, q, dq, q_d, dq_d, ddq_d) -> np.ndarray:
        dq_r, ddq_r, s = self._reference_motion(q, dq, q_d, dq_d, ddq_d)
        reference, Y = self._terms(q, dq, dq_r, ddq_r)
        tau = self._with_friction(reference + Y * self.m_hat - self._damping_gain(q) @ s,
                                  dq_d)
        if self._adapting(dq_d):
            # Projection on [0, m_max]: clamping a scalar is the projection, and it
            # only ever moves m_hat towards a true mass inside the interval.
            step = self.m_hat - self.dt * self.gamma * float(Y @ s)
            self.m_hat = min(max(step, 0.0), self.m_max)
            self._add_to_average(self.m_hat)
        return _clip(tau)

    def _reference_motion(self, q, dq, q_d, dq_d, ddq_d
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        r""":math:`\dot q_r`, :math:`\ddot q_r` and :math:`s = \dot q - \dot q_r`."""
        dq_r = dq_d - self.Lambda @ (q - q_d)
        return dq_r, ddq_d - self.Lambda @ (dq - dq_d), dq - dq_r

    def _with_friction(self, tau: np.ndarray, dq_d: np.ndarray) -> np.ndarray:
        """``tau`` plus the Coulomb feed-forward on the desired velocity, if any."""
        if self.coulomb is not None:
            tau += self.coulomb * np.tanh(dq_d / FRICTION_SMOOTHING)
        return tau

    def _adapting(self, dq_d: np.ndarray) -> bool:
        """Whether the estimate advances this period (``adapt``, and the reference
        faster than ``rest_speed``)."""
        return self.adapt and (self.rest_speed == 0.0
                               or dq_d @ dq_d > self.rest_speed * self.rest_speed)

    def lyapunov(self, M, m_true: float, q, dq, q_d, dq_d) -> float:
        r""":math:`V = \tfrac12 s^\top M s + \tfrac1{2\gamma}(\hat m - m)^2` (evaluation only).

        Parameters
        ----------
        M : array_like, shape (7, 7)
            The true mass matrix (with the payload) at ``q``.
        m_true : float
            The true payload [kg].
        """
        s = self.sliding(*_state(q, dq), *_reference(q_d, dq_d, np.zeros(N))[:2])
        return float(0.5 * s @ np.asarray(M) @ s + 0.5 * (self.m_hat - m_true) ** 2 / self.gamma)


RIGID_PAYLOAD_GAINS = {"m": 5.0, "h": 0.3, "I": 1.0}
r"""Default adaptation gains of :class:`RigidPayloadController` by the parameter's
first letter: the mass [kg^2/(N m)] as :class:`AdaptiveController`'s, the first
moment and the inertia below their limits at 1 kHz with :math:`K_D = 30\hat M`."""


class RigidPayloadController(AdaptiveController):
    r"""Slotine-Li adaptive control of a rigid payload: its mass, centre of mass and,
    if asked, its inertia.

    .. math::

        \tau = \hat M\ddot q_r + \hat C\dot q_r + \hat G
               + Y_\theta(q, \dot q, \dot q_r, \ddot q_r)\,\hat\theta - K_D s, \qquad
        \dot{\hat\theta} = -\Gamma\, Y_\theta^\top s,

    over the chosen columns of :class:`~pandalab.dynamics.RigidPayload`'s regressor.
    With :math:`V = \tfrac12 s^\top M s + \tfrac12\tilde\theta^\top\Gamma^{-1}\tilde\theta`,
    :math:`\dot V = -s^\top K_D s` for an exact arm model: the proof of the point mass
    with a vector of parameters (:func:`pandalab.lyapunov.slotine_li_lyapunov` is that
    vector case). The mass is projected on :math:`[0, m_{\max}]`; with a diagonal
    :math:`\Gamma`, clamping one component is the projection in the metric of
    :math:`\Gamma^{-1}`, so the projection lemma holds as for the point mass.

    Parameters
    ----------
    model, dt
        As for :class:`AdaptiveController`, and so are the keywords not listed here.
    parameters : tuple of str
        The adapted parameters, in the order of
        :data:`~pandalab.dynamics.RIGID_PAYLOAD_PARAMETERS`, starting with ``"m"``;
        the default is the mass and its first moment (the centre of mass). The
        others are held at zero.
    gamma : float or array_like, optional
        :math:`\Gamma`'s diagonal, one entry per parameter (a float: all alike); by
        default :data:`RIGID_PAYLOAD_GAINS` by the parameter's kind. A gain is stable
        at the period :math:`\Delta t` only while
        :math:`\Delta t\,\lambda_{\max}(\Gamma Y_\theta^\top K_D^{-1} Y_\theta) < 2`:
        the first moment acts on the light wrist, so its gain is far below the mass's.

    Attributes
    ----------
    theta_hat : ndarray, shape (len(parameters),)
        The current estimate; ``m_hat`` is its mass.
    """

    def __init__(self, model: DynamicsModel, dt: float, *,
                 parameters: tuple[str, ...] = ("m", "h_x", "h_y", "h_z"), gamma=None,
                 **keywords):
        self._columns = _parameter_columns(parameters)
        self.parameters = tuple(parameters)
        self.theta_hat = np.zeros(len(self.parameters))
        if gamma is None:
            gamma = [RIGID_PAYLOAD_GAINS[name[0]] for name in self.parameters]
        gains = np.asarray(gamma, dtype=float)
        if gains.shape not in ((), self.theta_hat.shape):
            raise ValueError(f"gamma must be a float or have one entry per parameter "
                             f"({len(self.parameters)}), got shape {gains.shape}")
        gains = np.broadcast_to(gains, self.theta_hat.shape)
        for name, value in zip(self.parameters, gains, strict=True):
            as_positive(value, f"gamma for {name}", 1e6)
        super().__init__(model, dt, gamma=float(gains[0]), **keywords)
        self.Gamma = gains.copy()
        self._reference_torque = _trusted(model, "reference_torque")

    @property
    def m_hat(self) -> float:
        """The estimated mass [kg]."""
        return float(self.theta_hat[0])

    @m_hat.setter
    def m_hat(self, value: float) -> None:
        self.theta_hat[0] = value

    def restart_average(self) -> None:
        """A new mean of ``theta_hat``, as :meth:`AdaptiveController.restart_average`."""
        super().restart_average()
        self._theta_sum = np.zeros_like(self.theta_hat)

    @property
    def theta_average(self) -> np.ndarray:
        """Mean of ``theta_hat`` over the adapting periods since :meth:`restart_average`."""
        return self._theta_sum / self._periods if self._periods else self.theta_hat.copy()

    @property
    def centre_estimate(self) -> np.ndarray:
        r"""The centre of mass in the grasp frame, :math:`\hat h / \hat m` [m], shape (3,),
        from the averaged estimate (zero while the mass estimate is)."""
        theta = dict(zip(self.parameters, self.theta_average, strict=True))
        h = np.array([theta.get(name, 0.0) for name in ("h_x", "h_y", "h_z")])
        m = theta["m"]
        return h / m if m > 0 else np.zeros(3)

    def _add_to_average(self, m_hat: float) -> None:
        super()._add_to_average(m_hat)      # may restart the mean, and with it this sum
        self._theta_sum += self.theta_hat

    def _command(self, q, dq, q_d, dq_d, ddq_d) -> np.ndarray:
        dq_r, ddq_r, s = self._reference_motion(q, dq, q_d, dq_d, ddq_d)
        Y = _RIGID_PAYLOAD._regressor(q, dq, dq_r, ddq_r)[:, self._columns]
        tau = self._with_friction(self._reference_torque(q, dq, dq_r, ddq_r)
                                  + Y @ self.theta_hat - self._damping_gain(q) @ s, dq_d)
        if self._adapting(dq_d):
            theta = self.theta_hat - self.dt * self.Gamma * (Y.T @ s)
            theta[0] = min(max(theta[0], 0.0), self.m_max)
            self.theta_hat = theta
            self._add_to_average(self.m_hat)
        return _clip(tau)

    def lyapunov(self, M, theta_true, q, dq, q_d, dq_d) -> float:
        r""":math:`V = \tfrac12 s^\top M s + \tfrac12\tilde\theta^\top\Gamma^{-1}\tilde\theta`
        (evaluation only); ``theta_true`` the true parameters of ``parameters``,
        or a float: a point mass of that many kilograms at the grasp point."""
        truth = np.zeros_like(self.theta_hat)
        if np.ndim(theta_true) == 0:
            truth[0] = float(theta_true)
        else:
            truth = as_vector(theta_true, "theta_true", len(self.parameters))
        s = self.sliding(*_state(q, dq), *_reference(q_d, dq_d, np.zeros(N))[:2])
        error = self.theta_hat - truth
        return float(0.5 * s @ np.asarray(M) @ s + 0.5 * error @ (error / self.Gamma))


_RIGID_PAYLOAD = RigidPayload()


def _parameter_columns(parameters) -> np.ndarray:
    """The columns of :data:`~pandalab.dynamics.RIGID_PAYLOAD_PARAMETERS` named, or
    ValueError unless they start with the mass and keep that order."""
    names = tuple(parameters)
    unknown = [name for name in names if name not in RIGID_PAYLOAD_PARAMETERS]
    if unknown:
        raise ValueError(f"parameters {unknown} are not among {RIGID_PAYLOAD_PARAMETERS}")
    columns = np.array([RIGID_PAYLOAD_PARAMETERS.index(name) for name in names])
    if not names or names[0] != "m" or np.any(np.diff(columns) <= 0):
        raise ValueError(f"parameters = {names} must start with 'm' and follow the order "
                         f"of {RIGID_PAYLOAD_PARAMETERS}, each once")
    return columns


DERIVATIVE_STEP = 1e-5
"""Step [rad] of :meth:`CachedModel.forward_dynamics_derivatives`' central differences.
Their truncation error (step squared) and rounding error (1e-16 over the step) are
both near 1e-10 of the terms."""


class CachedModel:
    r"""A slow model evaluated only when the arm has moved: the learned networks in a 1 kHz loop.

    Without it the loop would query the learned networks (:math:`\hat M`, its
    derivative and :math:`\hat G`) every period (``benchmarks/bench_control.py``
    times a query). The arm moves at most about 2 mrad in a period, so :math:`\hat M(q)`, the
    Christoffel symbols :math:`\hat\Gamma(q)` and :math:`\hat G(q)` are recomputed
    only when ``q`` is more than ``tolerance`` from where they were last
    evaluated (without ``first_order``, :math:`\hat G` at that point follows at the
    next query at another ``q``, so that no control period evaluates both networks);
    in between, the velocity terms are formed from the cached symbols,
    :math:`(C(q, \dot q)\,v)_i = \sum_{jk} \Gamma_{ijk}\, v_j \dot q_k`, exact in
    :math:`\dot q`. Offers the methods the controllers and filters use.

    Parameters
    ----------
    model : object with ``mass_matrix``, ``christoffel`` and ``gravity``
        E.g. :class:`~pandalab.learning.networks.LearnedModel` (whose
        ``mass_and_christoffel`` gives the first two from one network pass).
    tolerance : float
        Largest joint displacement [rad] before the terms are recomputed.
    first_order : bool
        Extrapolate the cached terms to first order in :math:`q`, :math:`\hat M(q)
        \approx \hat M(q_0) + \sum_k \partial_k \hat M(q_0)\,(q - q_0)_k` and so for
        :math:`\hat\Gamma` and :math:`\hat G`, with the derivatives
        :meth:`forward_dynamics_derivatives` uses (computed at each refresh). The
        terms are then continuous in :math:`q`, off by :math:`O(\text{tolerance}^2)`
        instead of steps of :math:`O(\text{tolerance})`: what a filter that
        predicts with them needs (:class:`~pandalab.joint_ekf.JointEKF`). Each
        refresh then also evaluates the model at 14 more configurations (the
        central differences), and the extrapolated :math:`\hat\Gamma` is the
        Christoffel array of the extrapolated :math:`\hat M` only to first order.

    Attributes
    ----------
    refreshes : int
        How many times the terms were computed.
    """

    def __init__(self, model, tolerance: float = 0.005, first_order: bool = False):
        self.model = model
        self.tolerance = as_positive(tolerance, "tolerance", 0.1)
        self.first_order = bool(first_order)
        self.refreshes = 0
        self._q: np.ndarray | None = None
        self._derivatives_at: np.ndarray | None = None
        self._asked: list[float] | None = None     # the last q asked for, and its terms
        self._gravity_owed = False
        self._answer: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        # One pass for both where the model offers it (LearnedModel: one network pass).
        self._mass_and_christoffel = getattr(
            model, "mass_and_christoffel", lambda q: (model.mass_matrix(q), model.christoffel(q)))

    def _terms(self, q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        asked = q.tolist()
        if asked == self._asked:     # a period asks several times at one q
            return self._answer
        if self._q is None or max(map(abs, map(operator.sub, asked, self._q_list))
                                  ) > self.tolerance:
            # One network per period: G-hat at the new point follows in the next
            # period, unless it is still owed, or the cache is new or extrapolates.
            gravity_now = self._q is None or self.first_order or self._gravity_owed
            self._M, self._Gamma = self._mass_and_christoffel(q)
            self._q, self._q_list = q.copy(), asked
            self.refreshes += 1
            if gravity_now:
                self._G = self.model.gravity(q)
            self._gravity_owed = not gravity_now
        elif self._gravity_owed:
            self._G, self._gravity_owed = self.model.gravity(self._q), False
        if self.first_order:
            dM, dGamma, dG = self._derivative_terms()
            step = q - self._q
            answer = self._M + dM @ step, self._Gamma + dGamma @ step, self._G + dG @ step
        else:
            answer = self._M, self._Gamma, self._G
        self._asked, self._answer = asked, answer
        return answer

    def mass_matrix(self, q) -> np.ndarray:
        r""":math:`\hat M` [kg m^2], shape (7, 7)."""
        return self._mass_matrix(as_vector(q, "q", N))

    def _mass_matrix(self, q) -> np.ndarray:
        return self._terms(q)[0]

    def gravity(self, q) -> np.ndarray:
        r""":math:`\hat G` [N m], shape (7,)."""
        return self._terms(as_vector(q, "q", N))[2]

    def coriolis_vector(self, q, dq) -> np.ndarray:
        r""":math:`\hat C(q, \dot q)\dot q` [N m], shape (7,)."""
        dq = as_vector(dq, "dq", N)
        return (self._terms(as_vector(q, "q", N))[1] @ dq) @ dq

    def _bias(self, q, dq) -> np.ndarray:
        r""":math:`\hat C\dot q + \hat G`, the inverse dynamics at rest in acceleration."""
        _, Gamma, G = self._terms(q)
        return (Gamma @ dq) @ dq + G

    def reference_torque(self, q, dq, dq_r, ddq_r) -> np.ndarray:
        r""":math:`\hat M\ddot q_r + \hat C(q, \dot q)\dot q_r + \hat G` [N m], shape (7,)."""
        return self._reference_torque(as_vector(q, "q", N), *_rates(_REFERENCE, dq, dq_r, ddq_r))

    def _reference_torque(self, q, dq, dq_r, ddq_r) -> np.ndarray:
        M, Gamma, G = self._terms(q)
        return M @ ddq_r + (Gamma @ dq) @ dq_r + G

    def adaptive_terms(self, q, dq, dq_r, ddq_r) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`reference_torque` and the payload regressor :math:`Y_m`
        (:func:`point_mass_regressor`) together, the inputs checked once."""
        return self._adaptive_terms(as_vector(q, "q", N), *_rates(_REFERENCE, dq, dq_r, ddq_r))

    def _adaptive_terms(self, q, dq, dq_r, ddq_r) -> tuple[np.ndarray, np.ndarray]:
        return self._reference_torque(q, dq, dq_r, ddq_r), _PAYLOAD._regressor(q, dq, dq_r, ddq_r)

    def inverse_dynamics(self, q, dq, ddq) -> np.ndarray:
        r""":math:`\hat M\ddot q + \hat C\dot q + \hat G` [N m], shape (7,)."""
        q = as_vector(q, "q", N)
        dq, ddq = _rates(("dq", "ddq"), dq, ddq)
        return self._terms(q)[0] @ ddq + self._bias(q, dq)

    def forward_dynamics(self, q, dq, tau) -> np.ndarray:
        r""":math:`\hat M^{-1}(\tau - \hat C\dot q - \hat G)` [rad/s^2], shape (7,)."""
        return self._forward_dynamics(as_vector(q, "q", N), *_rates(("dq", "tau"), dq, tau))

    def _forward_dynamics(self, q, dq, tau) -> np.ndarray:
        return spd_solve(self._terms(q)[0], tau - self._bias(q, dq))

    def forward_dynamics_derivatives(self, q, dq, tau
                                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        r"""The forward dynamics and its first derivatives, as
        :meth:`pandalab.dynamics.PandaModel.forward_dynamics_derivatives`.

        With :math:`\ddot q = \hat M^{-1}(\tau - c - \hat G)`, :math:`c_i =
        \hat\Gamma_{ijk}\dot q_j \dot q_k`:

        .. math:: \frac{\partial \ddot q}{\partial \dot q} = -2\hat M^{-1}\hat C, \qquad
                  \frac{\partial \ddot q}{\partial q_k} = -\hat M^{-1}\Big(
                  \frac{\partial \hat M}{\partial q_k}\ddot q
                  + \frac{\partial \hat\Gamma}{\partial q_k}(\dot q, \dot q)
                  + \frac{\partial \hat G}{\partial q_k}\Big)

        (:math:`\hat\Gamma` symmetric in its last two indices). The derivatives of
        :math:`\hat M`, :math:`\hat\Gamma` and :math:`\hat G` in :math:`q` are central
        differences of the model's own terms (step :data:`DERIVATIVE_STEP`), taken
        where the terms were last computed and kept with them.
        """
        q, dq, tau = (as_vector(x, name, N) for x, name in ((q, "q"), (dq, "dq"), (tau, "tau")))
        M, Gamma, G = self._terms(q)
        dM, dGamma, dG = self._derivative_terms()
        C = Gamma @ dq
        M_inv = spd_inverse(M)
        ddq = M_inv @ (tau - C @ dq - G)
        # Column k: dM/dq_k ddq + dGamma/dq_k (dq, dq) + dG/dq_k.
        torque_dq = np.einsum("ijk,j->ik", dM, ddq) + np.einsum("ijlk,j,l->ik", dGamma, dq, dq) + dG
        return ddq, -M_inv @ torque_dq, -2.0 * M_inv @ C, M_inv

    def _all_terms(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        r""":math:`\hat M`, :math:`\hat\Gamma` and :math:`\hat G` at ``q``, not cached."""
        return (*self._mass_and_christoffel(q), self.model.gravity(q))

    def _derivative_terms(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        r""":math:`\partial_k \hat M`, :math:`\partial_k \hat\Gamma`, :math:`\partial_k
        \hat G` at the cached configuration, the last axis ``k``."""
        if self._derivatives_at is not self._q:
            h = DERIVATIVE_STEP
            columns = [[(plus - minus) / (2 * h) for plus, minus in
                        zip(self._all_terms(self._q + e), self._all_terms(self._q - e),
                            strict=True)]
                       for e in np.eye(N) * h]
            self._derivatives = tuple(np.stack(part, axis=-1)
                                      for part in zip(*columns, strict=True))
            self._derivatives_at = self._q
        return self._derivatives


class EstimatedPayloadModel:
    r"""The arm's model plus the payload an adaptive controller currently estimates.

    Kept for code written before the joint filter took the payload as an input:
    ``JointFilter(..., model=model, coulomb=controller.coulomb)`` with
    ``predict(tau, payload_mass=controller.m_hat)`` (what
    :class:`pandalab.loop.RobotSoftware` does each period) predicts the same
    without the filter holding the controller. With :math:`\hat m` from
    ``controller``,

    .. math:: \ddot q = (M + \hat m J_p^\top J_p)^{-1}
              \left(\tau - c - G - \hat m J_p^\top(\dot J_p\dot q - g)\right)

    (:func:`pandalab.dynamics.loaded_forward_dynamics`), with the Coulomb friction
    the controller compensates taken off the torque at the estimated velocity
    (:func:`pandalab.estimation.friction_estimate`).

    Parameters
    ----------
    model : DynamicsModel
        The arm without the payload (needs ``mass_matrix`` and ``inverse_dynamics``).
    controller : AdaptiveController
        Supplies ``m_hat`` and ``coulomb`` at each call.
    """

    def __init__(self, model: DynamicsModel, controller: AdaptiveController):
        self.model, self.controller = model, controller

    def forward_dynamics(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Acceleration [rad/s^2] under ``tau`` [N m] with the estimated payload, shape (7,)."""
        q, dq = _state(q, dq)
        tau = as_vector(tau, "tau", N)
        if self.controller.coulomb is not None:
            tau = tau - friction_estimate(self.controller.coulomb, dq)
        return loaded_forward_dynamics(self.model, _PAYLOAD, q, dq, tau, self.controller.m_hat)


def __getattr__(name: str):
    """The loop moved to :mod:`pandalab.loop`; its old names here still import."""
    if name in ("run", "RunLog", "first_reading"):
        from pandalab import loop

        return getattr(loop, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
