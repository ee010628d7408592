"""What every checker shares: the result, the comparison that explains a difference,
multiple choice with explanations, and the registry of exercises."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

# Cell tags of the notebooks: the cell the reader edits, and its solution (folded,
# labelled "Solution"). tests/test_book.py and tests/test_browser.py check both.
EXERCISE_TAG = "exercise"
SOLUTION_TAG = "solution"

EXERCISES: dict[str, str] = {}
"""Every checker by name, with its kind (``"compute"`` or ``"why"``)."""

KINDS = ("compute", "why")
F = TypeVar("F", bound=Callable[..., "CheckResult"])


def exercise(kind: str) -> Callable[[F], F]:
    """Register a checker in ``check.EXERCISES`` as an exercise of ``kind``."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")

    def register(checker: F) -> F:
        EXERCISES[checker.__name__] = kind
        return checker

    return register


NO_ANSWER = "no answer yet: "


@dataclass(frozen=True)
class CheckResult:
    """Outcome of a self-check: ``passed`` and a message that explains it.

    >>> print(CheckResult.no_answer("replace None with your gain K"))
    Not yet: no answer yet: replace None with your gain K
    """

    #: Whether the answer is right.
    passed: bool
    #: What the check found, as the reader sees it.
    message: str

    @classmethod
    def no_answer(cls, hint: str) -> CheckResult:
        """The result while ``answer`` is still None; ``hint`` says what to put there."""
        return cls(False, NO_ANSWER + hint)

    def __bool__(self) -> bool:
        return self.passed

    def __str__(self) -> str:
        return ("Correct: " if self.passed else "Not yet: ") + self.message

    def _repr_markdown_(self) -> str:
        # In a notebook: a missing answer is the reader's turn, not a wrong answer.
        if not self.passed and self.message.startswith(NO_ANSWER):
            return "**Your turn:** " + self.message.removeprefix(NO_ANSWER)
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
    >>> print(compare(1e-12, 0.0, "residual", rtol=0.0, atol=1e-8))
    Correct: residual matches the reference (atol 1e-08)
    >>> print(compare([1.0], np.array([1.0, 2.0]), "x"))
    Not yet: x should have shape (2,), got (1,)
    """
    expected = np.asarray(expected, dtype=float)
    if answer is None:
        return CheckResult.no_answer(f"replace None with your {name}")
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
        tolerance = f"rtol {rtol:g}" if rtol else f"atol {atol:g}"   # the one that binds
        return CheckResult(True, f"{name} matches the reference ({tolerance})")
    slip = _diagnose(arr, expected, rtol, atol)
    err = np.abs(arr - expected)
    worst = np.unravel_index(int(np.argmax(err)), err.shape) if err.ndim else ()
    where = f" at index {tuple(int(i) for i in worst)}" if worst else ""
    detail = (f"largest difference {err.max():.3g}{where} "
              f"(yours {arr[worst]:.6g}, reference {expected[worst]:.6g})")
    return CheckResult(False, f"{name}: {slip}; {detail}" if slip else f"{name}: {detail}")




def choice(answer, correct: str, options: Mapping[str, str], name: str) -> CheckResult:
    """Check a multiple-choice answer and explain the option that was picked.

    Parameters
    ----------
    answer : str or None
        The reader's choice, one key of ``options`` (case and spaces ignored).
    correct : str
        The right key.
    options : mapping of str to str
        Every key with the explanation shown when it is picked: why it is right,
        or what it gets wrong.
    name : str
        What is being chosen, for the messages.

    Examples
    --------
    >>> opts = {"a": "the inverse must stand right of M", "b": "M times Q-dd, solved"}
    >>> print(choice("B", "b", opts, "the formula"))
    Correct: M times Q-dd, solved
    >>> print(choice("a", "b", opts, "the formula"))
    Not yet: the inverse must stand right of M
    """
    if answer is None:
        keys = ", ".join(repr(k) for k in options)
        return CheckResult.no_answer(f"set answer to one of {keys} ({name})")
    key = str(answer).strip().lower()
    if key not in options:
        keys = ", ".join(repr(k) for k in options)
        return CheckResult(False, f"{name}: answer with one of {keys}, got {answer!r}")
    return CheckResult(key == correct, options[key])
