"""Exceptions raised by pandalab; each carries its data as attributes."""

from __future__ import annotations


class PandalabError(Exception):
    """Base class of every pandalab error."""


class SimulationClosedError(PandalabError, RuntimeError):
    """A :class:`~pandalab.sim.PandaSim` was used after :meth:`close`."""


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
    """A planner gave up; ``reason`` says why (e.g. ``"time budget"``)."""

    def __init__(self, reason: str, iterations: int = 0, closest: float = float("nan")):
        super().__init__(f"planning failed: {reason} after {iterations} iterations "
                         f"(closest distance {closest:.3g})")
        self.reason = reason
        self.iterations = iterations
        self.closest = closest
