"""Offline self-checks for the exercises: each says whether an answer is right, and if
not, what is wrong with it.

Every check computes the reference answer itself from the library (no network, no
stored solutions) and returns a :class:`CheckResult`, which shows as one line in a
notebook and is truthy when the answer is right, so a solution cell can
``assert`` it.


>>> result = kinetic_energy(0.0, robot.Q_READY, np.zeros(7))
>>> bool(result)
True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pandalab import robot
from pandalab.dynamics import PandaModel


@dataclass(frozen=True)
class CheckResult:
    """Outcome of a self-check: ``passed`` and a message that explains it."""

    passed: bool
    message: str

    def __bool__(self) -> bool:
        return self.passed

    def __str__(self) -> str:
        return ("Correct: " if self.passed else "Not yet: ") + self.message

    def _repr_markdown_(self) -> str:
        return ("✅ **Correct.** " if self.passed else "❌ **Not yet.** ") + self.message

    __repr__ = __str__


def _diagnose(answer: np.ndarray, expected: np.ndarray, rtol: float, atol: float) -> str | None:
    """Name a common slip (sign, factor 2, transpose) when the answer shows one."""
    def close(a):
        return a.shape == expected.shape and np.allclose(a, expected, rtol=rtol, atol=atol)

    if close(-answer):
        return "it has the opposite sign: check the direction of gravity or of the force"
    if close(answer / 2):
        return "it is twice the right value: is a factor 1/2 missing?"
    if close(answer * 2):
        return "it is half the right value"
    if answer.ndim == 2 and close(answer.T):
        return "it is the transpose of the right matrix"
    return None


def compare(answer, expected, name: str, rtol: float = 1e-6, atol: float = 1e-9) -> CheckResult:
    """Compare an array or number with the reference and explain any difference.

    >>> compare([1.0, 2.0], np.array([1.0, 2.0]), "x").passed
    True
    >>> print(compare([1.0], np.array([1.0, 2.0]), "x"))
    Not yet: x should have shape (2,), got (1,)
    """
    expected = np.asarray(expected, dtype=float)
    if answer is None:
        return CheckResult(False, f"no answer yet: replace None with your {name}")
    try:
        arr = np.asarray(answer, dtype=float)
    except (TypeError, ValueError):
        kind = type(answer).__name__
        return CheckResult(False, f"{name} should be a number or array, got {kind}")
    if arr.shape != expected.shape:
        return CheckResult(False, f"{name} should have shape {expected.shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        return CheckResult(False, f"{name} contains NaN or inf")
    if np.allclose(arr, expected, rtol=rtol, atol=atol):
        return CheckResult(True, f"{name} matches the reference (rtol {rtol:g})")
    slip = _diagnose(arr, expected, rtol, atol)
    err = np.abs(arr - expected)
    worst = np.unravel_index(int(np.argmax(err)), err.shape) if err.ndim else ()
    where = f" at index {tuple(int(i) for i in worst)}" if worst else ""
    detail = (f"largest difference {err.max():.3g}{where} "
              f"(yours {arr[worst]:.6g}, reference {expected[worst]:.6g})")
    return CheckResult(False, f"{name}: {slip}; {detail}" if slip else f"{name}: {detail}")


def _model(payload_mass: float = 0.0) -> PandaModel:
    return PandaModel(payload_mass=payload_mass)


def kinetic_energy(answer, q, dq) -> CheckResult:
    r"""Exercise: the arm's kinetic energy :math:`T = \tfrac12 \dot q^\top M(q) \dot q` [J]."""
    with _model() as model:
        expected = 0.5 * dq @ model.mass_matrix(q) @ dq
    return compare(answer, expected, "kinetic energy", rtol=1e-6, atol=1e-9)


def heaviest_gravity_joint(answer) -> CheckResult:
    """Exercise: which joint (1 to 7) carries the largest gravity torque at the ready pose."""
    with _model() as model:
        G = model.gravity(robot.Q_READY)
    expected = int(np.argmax(np.abs(G))) + 1
    if answer == expected:
        return CheckResult(True, f"joint {expected} holds {abs(G[expected - 1]):.1f} N m")
    if answer == expected - 1:
        return CheckResult(False, "joints are numbered from 1 here; your answer looks 0-based")
    if answer is None:
        return CheckResult(False, "no answer yet: replace None with a joint number")
    if not isinstance(answer, int | np.integer) or not 1 <= answer <= 7:
        return CheckResult(False, f"answer with a joint number from 1 to 7, got {answer!r}")
    return CheckResult(False, f"joint {answer} holds {abs(G[answer - 1]):.1f} N m; "
                              "look for the joint with the largest |G_i|")


def payload_gravity(answer, q, mass: float) -> CheckResult:
    r"""Exercise: the extra gravity torque of a point mass at the grasp point,
    :math:`\Delta G = -m J_p(q)^\top g` [N m], shape (7,)."""
    q = np.asarray(q, dtype=float)
    with _model() as bare, _model(mass) as loaded:
        expected = loaded.gravity(q) - bare.gravity(q)
    return compare(answer, expected, "payload gravity torque", rtol=1e-6, atol=1e-8)
