"""Exceptions raised by pandalab; each carries its data as attributes."""

from __future__ import annotations

import math
import os
from pathlib import Path


class PandalabError(Exception):
    """Base class of every pandalab error."""


class SimulationClosedError(PandalabError, RuntimeError):
    """A :class:`~pandalab.sim.PandaSim` was used after its ``close()``."""


class IKError(PandalabError):
    """Inverse kinematics found no configuration reaching the pose.

    Attributes
    ----------
    residual : float
        Norm of the best pose error reached [m and rad combined].
    """

    def __init__(self, message: str, residual: float = float("nan")):
        super().__init__(message)
        self.residual = residual


class PlanningError(PandalabError):
    """A planner gave up; ``reason`` says why (e.g. ``"time budget"``).

    ``iterations`` is how many it ran and ``closest`` the smallest distance its search
    reached [rad]: None for a query refused before any search (``"goal in
    collision"``).

    >>> print(PlanningError("goal in collision"))
    planning failed: goal in collision
    >>> print(PlanningError("iteration budget", 5, 1.19))
    planning failed: iteration budget after 5 iterations (closest distance 1.19 rad)
    """

    def __init__(self, reason: str, iterations: int = 0, closest: float | None = None):
        searched = "" if closest is None else (
            f" after {iterations} iterations (closest distance {closest:.3g} rad)")
        super().__init__(f"planning failed: {reason}{searched}")
        self.reason = reason
        self.iterations = iterations
        self.closest = closest


class TaskAbortedError(PandalabError):
    """A motion skill or a phase of the task could not go on; ``reason`` says why
    (e.g. "grasp failed: the fingers closed to 2 mm, narrower than the 40 mm object")."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


class CheckpointError(PandalabError, ValueError):
    """A checkpoint file could not be used; says which file, what was expected and found.

    Attributes
    ----------
    path : pathlib.Path
    expected : str
    found : str
    """

    def __init__(self, path: os.PathLike | str, expected: str, found: str):
        super().__init__(f"checkpoint {os.fspath(path)!r}: expected {expected}, found {found}")
        self.path = Path(path)
        self.expected = expected
        self.found = found


class FrankaControlError(PandalabError, RuntimeError):
    """libfranka stopped a motion on the arm (a reflex, a lost connection, a refusal).

    Attributes
    ----------
    reflexes : tuple of str
        The robot's error flags that were set, in libfranka's names (e.g.
        ``"communication_constraints_violation"``, ``"controller_torque_discontinuity"``);
        empty when libfranka named none (a lost connection).
    t : float
        Time into the motion when it stopped [s]; NaN when it failed before the motion
        (connecting, setting up).
    kind : str
        The libfranka exception's class (``ControlException``, ``NetworkException``, ...).
    """

    def __init__(self, message: str, reflexes: tuple[str, ...] = (), t: float = float("nan"),
                 kind: str = ""):
        named = f" (reflex: {', '.join(reflexes)})" if reflexes else ""
        when = f"the arm stopped at t = {t:.3f} s" if not math.isnan(t) else "before the motion"
        super().__init__(f"{when}{named}: {message}")
        self.reflexes = tuple(reflexes)
        self.t = t
        self.kind = kind
