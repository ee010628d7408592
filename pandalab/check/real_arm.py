"""Checkers for the exercises of the chapter "From simulation to a real arm"
(``book/integration/real-arm.ipynb``): :func:`largest_torque_rate` and
:func:`gravity_sent_twice`."""

from __future__ import annotations

import numpy as np

from pandalab.check._results import CheckResult, choice, compare, exercise

__all__ = ["gravity_sent_twice", "largest_torque_rate"]

_PERIOD = 1e-3   # the robot's control period [s]


@exercise("compute")
def largest_torque_rate(answer, tau_command, tau=None) -> CheckResult:
    r"""Exercise: the largest rate of change of the command that went to the robot,
    :math:`\max_{k,j} |\tau_{cmd,j}[k+1] - \tau_{cmd,j}[k]| / \Delta t` [N m/s], with
    :math:`\Delta t` = 1 ms.

    Parameters
    ----------
    answer : float or None
        The reader's rate [N m/s].
    tau_command : array_like, shape (K, 7)
        ``FrankaRun.tau_command`` [N m].
    tau : array_like, shape (K, 7), optional
        ``FrankaRun.log.tau``, the law's torque with gravity: an answer computed
        from it is named.
    """
    step = np.abs(np.diff(np.asarray(tau_command, dtype=float), axis=0)).max()
    result = compare(answer, step / _PERIOD, "largest torque rate [N m/s]", rtol=1e-6)
    if result or answer is None:
        return result
    try:
        value = float(answer)
    except (TypeError, ValueError):
        return result
    if np.isclose(value, step, rtol=1e-6):
        return CheckResult(False, "largest torque rate: that is the largest change in one "
                                  "period, in N m; divide by the 1 ms period for N m/s")
    if tau is not None:
        law = np.abs(np.diff(np.asarray(tau, dtype=float), axis=0)).max()
        if np.isclose(value, law / _PERIOD, rtol=1e-6) or np.isclose(value, law, rtol=1e-6):
            return CheckResult(False, "largest torque rate: that is the law's torque, with "
                                      "gravity; the robot was sent tau_command")
    return result


_GRAVITY_TWICE = {
    "a": "No: libfranka sends what it is given; it does not know which part of a torque "
         "is gravity, and nothing on the client side takes it out.",
    "b": "No: the arm does not fall. The robot's own compensation holds it up, and the "
         "command adds a second G(q) on top, which pushes it up, not down.",
    "c": "Yes: the robot adds G(q) to every command, so the arm gets 2 G(q), an upward "
         "push as large as its weight. The law's feedback fights the error that push "
         "makes, while the robot's estimate of the external torque, which is the "
         "unexplained torque, grows towards the collision threshold and stops the "
         "motion with a reflex. In PyBullet the same command is right: there nothing "
         "else adds gravity.",
    "d": "No: the torque-rate limit bounds how fast the command changes, not its size; "
         "the extra G(q) is present from the first command on (at the start it is the "
         "whole command, and the rate limit only spreads its arrival over a few periods).",
}


@exercise("why")
def gravity_sent_twice(answer) -> CheckResult:
    r"""Exercise: what happens on the robot when the law's full torque, gravity
    :math:`\hat G(q)` included, is sent as the command?

    The options: (a) nothing: libfranka takes gravity out; (b) the arm falls; (c) the
    arm is pushed up by a second :math:`G(q)` and a collision reflex stops it; (d) the
    torque-rate limit removes the extra torque. The right one is (c).

    Parameters
    ----------
    answer : str or None
        One of ``"a"``, ``"b"``, ``"c"``, ``"d"``.
    """
    return choice(answer, "c", _GRAVITY_TWICE, "what a command with gravity does")
