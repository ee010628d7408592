r"""Weighing a payload with the joint torque sensors: a tare at one configuration.

An arm held still at :math:`q` with a payload of mass :math:`m` hanging from its
grasp point reads on its joint torque sensors

.. math::

    \tau_J(q) = G(q) + A(q)\,(m, n)^\top, \qquad
    A(q) = -\bigl[J_v(q)^\top g,\; J_\omega(q)^\top\bigr] \quad (7 \times 4),

with :math:`J` the grasp point's world Jacobian and :math:`n` the moment the
payload puts on the grasp point: :math:`h \times m\,g` from a centre of mass
:math:`h` off it, and whatever the grip itself leaves in the wrist (this
simulated hand: a few hundredths of a newton metre about the vertical, which no
payload model of the adaptive law explains). Four unknowns, seven equations.

:math:`G(q)` is what a model gets wrong (the learned :math:`\hat G` by a few
grams' worth at the wrist) and what dry friction hides from the motors at rest.
A *tare* removes both. The sensors sit behind the gears, so friction is not in
:math:`\tau_J`; and the readings with and without the payload at the same
configuration differ by :math:`A(q)(m, n)^\top` alone, solved by least squares.
The configurations differ a little in practice (the static tracking error
changes with the load), and the model corrects that difference,
:math:`\hat G(\bar q^{\,\mathrm{loaded}}) - \hat G(\bar q^{\,\mathrm{empty}})`.
A network's gradient is far worse than its values (the learned :math:`\hat G`
misjudges a random 5 mrad step by up to 0.14 N m, 0.17 kg's worth at the
hand), so the difference has to be small: :meth:`pandalab.skills.Skills.weigh`
brings the arm back to within a few tenths of a milliradian of the empty
reading's configuration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pandalab import kinematics, robot
from pandalab._checks import as_count, as_vector

N = robot.N_JOINTS


@dataclass(frozen=True)
class StaticLoad:
    """The arm held still: its mean configuration and torque-sensor reading.

    Attributes
    ----------
    q : ndarray, shape (7,)
        Mean joint angles [rad].
    tau_J : ndarray, shape (7,)
        Mean joint torque sensor reading [N m].
    samples : int
        Readings averaged.
    """

    q: np.ndarray
    tau_J: np.ndarray
    samples: int


@dataclass(frozen=True)
class Weighing:
    """What a tare measured.

    Attributes
    ----------
    mass : float
        The payload's mass [kg]; not clamped, so a negative one says the two
        readings were not of the same load.
    moment : ndarray, shape (3,)
        The moment the payload puts on the grasp point, world frame [N m].
    residual : float
        RMS misfit of the seven equations [N m]: what a static wrench does not
        explain (the arm not at rest, a contact) and the sensors' noise left
        after averaging.
    q_offset : ndarray, shape (7,)
        The loaded reading's configuration minus the empty one's [rad]: the
        difference the arm model had to correct.
    """

    mass: float
    moment: np.ndarray
    residual: float
    q_offset: np.ndarray


def static_load(q: np.ndarray, tau_J: np.ndarray) -> StaticLoad:
    r"""The Hann-weighted means of ``(K, 7)`` joint readings ``q`` and torque
    readings ``tau_J``.

    An arm "at rest" still trembles with its sensors' noise, and the torque it
    reads includes :math:`M\ddot q`. A plain mean over a window :math:`T` keeps
    :math:`M(\dot q_{\mathrm{end}} - \dot q_{\mathrm{start}})/T` of it; a window
    :math:`w` that is zero at both ends keeps only
    :math:`-\int M\dot q\,\dot w\,dt`, an average of the velocity's noise.
    """
    q, tau_J = np.asarray(q, dtype=float), np.asarray(tau_J, dtype=float)
    if q.ndim != 2 or q.shape[1] != N or tau_J.shape != q.shape:
        raise ValueError(f"q and tau_J must both have shape (K, {N}), got {q.shape} and "
                         f"{tau_J.shape}")
    samples = as_count(len(q), "the number of readings", 3)
    w = np.hanning(samples + 2)[1:-1]
    w /= w.sum()
    return StaticLoad(w @ q, w @ tau_J, samples)


def tare(loaded: StaticLoad, empty: StaticLoad, model) -> Weighing:
    """The payload from the torque readings with it and without it, held still.

    Parameters
    ----------
    loaded, empty : StaticLoad
        The arm holding the payload, and without it, at nearly the same
        configuration.
    model
        Any arm model with ``gravity(q)``; it only corrects the difference of
        the two configurations.

    Returns
    -------
    Weighing
    """
    delta = (loaded.tau_J - empty.tau_J
             - (np.asarray(model.gravity(loaded.q)) - np.asarray(model.gravity(empty.q))))
    A = wrench_regressor(as_vector(loaded.q, "loaded.q", N))
    theta, *_ = np.linalg.lstsq(A, delta, rcond=None)
    residual = float(np.sqrt(np.mean((A @ theta - delta) ** 2)))
    return Weighing(float(theta[0]), theta[1:], residual, loaded.q - empty.q)


def wrench_regressor(q: np.ndarray) -> np.ndarray:
    r""":math:`A(q)`, shape (7, 4): the joint torques that hold a unit mass at the
    grasp point and a unit moment about each world axis there."""
    J = kinematics.jacobian(q, "grasp")
    return -np.column_stack([J[:3].T @ robot.GRAVITY, J[3:].T])
