r"""Joint friction: the models the simulator applies and the robot may compensate.

Three kinds, per joint :math:`j`:

* ``"none"``: no friction.
* ``"viscous"``: :math:`\tau_{f,j} = -b_j \dot q_j`.
* ``"dry"``: Coulomb friction with true stiction: a joint at rest stays at rest
  while :math:`|\tau_j| \le \mu_j`; a moving joint feels
  :math:`-\mu_j\,\mathrm{sign}(\dot q_j)`.

The default levels come from the friction identified by Gaz et al. (2019): the
dry level is half the span of their sigmoid, :math:`\mu_j = \phi_{1,j}/2`
(:func:`pandalab.robot.coulomb_friction_levels`), and the default viscous
coefficient makes the viscous torque equal that level at 1 rad/s.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from pandalab import robot
from pandalab._checks import as_vector

FrictionKind = Literal["none", "viscous", "dry"]
KINDS: tuple[str, ...] = ("none", "viscous", "dry")
"""The friction models, by name."""


@dataclass(frozen=True)
class JointFriction:
    """Friction of the seven arm joints.

    Attributes
    ----------
    kind : {"none", "viscous", "dry"}
        Friction model.
    levels : ndarray, shape (7,)
        ``"dry"``: Coulomb and stiction level [N m]; ``"viscous"``: coefficient
        [N m s/rad]; ignored for ``"none"``.
    """

    kind: FrictionKind = "none"
    levels: np.ndarray = field(default_factory=lambda: np.zeros(robot.N_JOINTS))

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"friction kind must be one of {KINDS}, got {self.kind!r}")
        levels = as_vector(self.levels, "friction levels", robot.N_JOINTS)
        if np.any(levels < 0):
            raise ValueError(f"friction levels must be >= 0, got {levels}")
        object.__setattr__(self, "levels", levels)

    @classmethod
    def from_name(cls, kind: str | None) -> JointFriction:
        """The friction ``kind`` at the default (Gaz 2019) levels; None means none."""
        if kind is None or kind == "none":
            return cls()
        if kind not in KINDS:
            raise ValueError(f"friction must be one of {KINDS} or None, got {kind!r}")
        # Both defaults take the identified dry level; viscous reaches it at 1 rad/s.
        return cls(kind, robot.coulomb_friction_levels())


def as_friction(friction: str | JointFriction | None) -> JointFriction:
    """A :class:`JointFriction` as it is, or the one named (``None``: none), or ValueError."""
    if isinstance(friction, JointFriction):
        return friction
    return JointFriction.from_name(friction)


def friction_torque(friction: JointFriction, dq: np.ndarray) -> np.ndarray:
    r"""Friction torque on a *moving* arm, :math:`\tau_f(\dot q)` [N m], shape (7,).

    For dry friction this is the kinetic part, :math:`-\mu\,\mathrm{sign}(\dot q)`;
    stiction at :math:`\dot q = 0` is a constraint, not a function of
    :math:`\dot q`, and is what the simulator adds on top.

    >>> f = JointFriction("viscous", np.full(7, 0.5))
    >>> friction_torque(f, np.ones(7))[0]
    np.float64(-0.5)
    """
    dq = as_vector(dq, "dq", robot.N_JOINTS)
    if friction.kind == "viscous":
        return -friction.levels * dq
    if friction.kind == "dry":
        return -friction.levels * np.sign(dq)
    return np.zeros(robot.N_JOINTS)
