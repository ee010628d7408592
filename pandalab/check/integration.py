"""Checkers for the exercises of the Integration part.

Pick and place (``book/integration/pick-and-place.ipynb``): :func:`placement_error`,
:func:`mass_band_time`, :func:`first_colliding_s` and :func:`why_mean_mass`.
Experiments (``book/integration/experiments.ipynb``): :func:`adaptation_times`,
:func:`held_error_ratio` and :func:`lightest_box_error` (and
:func:`~pandalab.check.modeling.payload_gravity` of the Modeling part). Faults
(``book/integration/faults.ipynb``): :func:`mahalanobis_distance`,
:func:`slip_detection_delay` and :func:`diagnose_fault`.

The logs these checkers read are :class:`pandalab.task.TaskLog` objects, or anything
with the same attributes (``t``, ``q``, ``q_d``, ``m_hat``, ``phase``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pandalab import collision, task
from pandalab.check._results import CheckResult, choice, compare, exercise

__all__ = ["adaptation_times", "diagnose_fault", "first_colliding_s", "held_error_ratio",
           "lightest_box_error", "mahalanobis_distance", "mass_band_time",
           "placement_error", "slip_detection_delay", "why_mean_mass"]

_GRASP = task.PHASES.index("grasp")
_HELD = (task.PHASES.index("lift"), task.PHASES.index("transfer"))


def _as_array(answer) -> np.ndarray | None:
    """The answer as a float array, or None when it is not numeric."""
    try:
        return np.asarray(answer, dtype=float)
    except (TypeError, ValueError):
        return None


def _with_hints(answer, expected, name: str, hints, rtol: float = 1e-9,
                atol: float = 0.0) -> CheckResult:
    """:func:`compare`; a wrong answer that matches the value of a ``(value, hint)``
    pair of ``hints`` is explained by that hint."""
    result = compare(answer, expected, name, rtol=rtol, atol=atol)
    arr = _as_array(answer)
    if result or answer is None or arr is None:
        return result
    for value, hint in hints:
        value = np.asarray(value, dtype=float)
        if arr.shape == value.shape and np.allclose(arr, value, rtol=rtol, atol=atol):
            return CheckResult(False, f"{name}: {hint}")
    return result


# ------------------------------------------------------------------ pick and place

@exercise("compute")
def placement_error(answer, final_position) -> CheckResult:
    r"""Exercise: the placement error, the distance in the table plane from the box's
    final position to the goal :data:`pandalab.task.GOAL_XY` [m].

    .. math:: e = \lVert p_{xy} - g_{xy} \rVert

    Parameters
    ----------
    answer : float or None
        The reader's :math:`e` [m].
    final_position : array_like, shape (3,)
        The box's last position in the log, ``log.object_position[-1]`` [m].
    """
    p = np.asarray(final_position, dtype=float)
    if p.shape != (3,):
        raise ValueError(f"final_position must have shape (3,), got {p.shape}")
    expected = np.linalg.norm(p[:2] - task.GOAL_XY)
    goal_3d = np.array([*task.GOAL_XY, 0.0])
    return _with_hints(answer, expected, "placement error [m]", [
        (np.linalg.norm(p - goal_3d), "that distance includes the height: the placement "
                                      "error is measured in the table plane, x and y only"),
        (1e3 * expected, "that is the right distance in millimetres; answer in metres"),
        (p[:2] - task.GOAL_XY, "that is the offset vector; the error is its length"),
    ], rtol=1e-6, atol=1e-12)


@exercise("compute")
def mass_band_time(answer, t, m_hat, mass: float, band: float = 0.05) -> CheckResult:
    r"""Exercise: the first time [s] at which the mass estimate came within ``band`` of
    the true mass, :math:`|\hat m(t) - m| \le \text{band}\cdot m`.

    Parameters
    ----------
    answer : float or None
        The reader's time [s].
    t, m_hat : array_like, shape (N,)
        The log's time [s] and mass estimate [kg].
    mass : float
        The true mass :math:`m` [kg].
    band : float
        The relative half width of the band (0.05: 5 %).
    """
    t, m_hat = np.asarray(t, dtype=float), np.asarray(m_hat, dtype=float)
    if t.ndim != 1 or m_hat.shape != t.shape:
        raise ValueError(f"t and m_hat must both have shape (N,), got {t.shape}, "
                         f"{m_hat.shape}")
    inside = np.abs(m_hat - mass) <= band * mass
    if not inside.any():
        raise ValueError(f"the estimate never comes within {band:g} of {mass:g} kg")
    first = int(np.argmax(inside))
    # The time after which the estimate stays in the band (when it does).
    outside = np.flatnonzero(~inside)
    for_good = int(outside[-1]) + 1 if outside.size else 0
    hints = [(first, "that is the index of the sample; the answer is its time, t[index]")]
    if for_good != first and for_good < len(t):
        hints.append((t[for_good], "that is when the estimate entered the band for good; "
                                   "the exercise asks for the first time it was inside"))
    return _with_hints(answer, t[first], "time of the first estimate within the band [s]",
                       hints)


@exercise("compute")
def first_colliding_s(answer, q_a, q_b, s) -> CheckResult:
    r"""Exercise: the smallest :math:`s` of the grid ``s`` for which
    :math:`q_a + s\,(q_b - q_a)` is not free in the scene of the task (the table and
    the wall, at the planner's margin).

    Parameters
    ----------
    answer : float or None
        The reader's :math:`s`, one of the values of ``s``.
    q_a, q_b : array_like, shape (7,)
        The two ends of the straight joint-space segment [rad].
    s : array_like, shape (K,)
        The increasing grid of fractions in [0, 1] to look along.
    """
    q_a, q_b = np.asarray(q_a, dtype=float), np.asarray(q_b, dtype=float)
    s = np.asarray(s, dtype=float)
    with collision.CollisionChecker() as checker:
        checker.add_box(task.WALL_CENTRE, task.WALL_SIZE)
        free = np.array([checker.is_free(q_a + s_k * (q_b - q_a)) for s_k in s])
    if free.all():
        raise ValueError("the segment is free at every s of the grid")
    k = int(np.argmax(~free))
    hints = [(k, "that is the index into s; the answer is the value s[index]")]
    if k > 0:
        hints.append((s[k - 1], "that is the last free s, one step before the first "
                                "configuration that collides"))
    last = len(s) - 1 - int(np.argmax(~free[::-1]))
    if last != k:
        hints.append((s[last], "that is the last colliding s; the exercise asks for the "
                               "first, the smallest"))
    return _with_hints(answer, s[k], "first colliding s", hints)


_WHY_MEAN_MASS = {
    "a": "No: the adaptation stops above the goal, before the box touches the table, so "
         "the last value above the goal and the mean over the transfer are both taken "
         "in the air; no contact force is in either.",
    "b": "Yes: while the reference moves, the adaptive law reads as payload every torque "
         "it cannot otherwise account for (the encoder noise that passes the filter, "
         "what the friction compensation and the learned model get wrong), and those "
         "change with the configuration and the motion. So the estimate wanders about "
         "the value it converged to, and the mean of its iterates has far less spread "
         "than any one of them (the averaging of stochastic approximation).",
    "c": "No: the estimate reached the 5 % band during the lift and then moved on both "
         "sides of its mean during the transfer (the transfer's smallest value is below "
         "the reported mean and its largest above). Averaging a value that is still "
         "climbing would pull it down, not up.",
    "d": "No: the learned model's error reads as a payload that is nearly the same all "
         "along the transfer (a few grams, which the chapter on experiments measures); a "
         "mean keeps a constant offset. Averaging removes the wander, not a bias.",
}


@exercise("why")
def why_mean_mass(answer) -> CheckResult:
    r"""Exercise: why the task reports the mean of :math:`\hat m` over the transfer
    rather than its last value above the goal.

    The options: (a) the last value already carries part of the table's reaction
    force; (b) :math:`\hat m` wanders about its converged value, because the law reads
    every torque it cannot explain as payload, and a mean of the iterates has far less
    spread; (c) :math:`\hat m` approaches from below and never reaches the mass, and
    the mean corrects that; (d) the mean removes the learned model's error. The right
    one is (b).

    Parameters
    ----------
    answer : str or None
        One of ``"a"``, ``"b"``, ``"c"``, ``"d"``.
    """
    return choice(answer, "b", _WHY_MEAN_MASS, "why the mean over the transfer")


# --------------------------------------------------------------------- experiments

def _grasp_end(log) -> float:
    """The time of the last sample of the grasp phase [s]: the fingers have closed."""
    phase = np.asarray(log.phase)
    if not np.any(phase == _GRASP):
        raise ValueError("a log has no sample in the grasp phase")
    return float(np.asarray(log.t, dtype=float)[phase == _GRASP][-1])


def _first_reach(log, level: float) -> float:
    """The time of the first sample with ``m_hat >= level`` [s]."""
    m_hat = np.asarray(log.m_hat, dtype=float)
    reached = np.flatnonzero(m_hat >= level)
    if reached.size == 0:
        raise ValueError(f"a log's estimate never reaches {level:.3g} kg")
    return float(np.asarray(log.t, dtype=float)[reached[0]])


@exercise("compute")
def adaptation_times(answer, logs: Sequence, estimates: Sequence[float],
                     fraction: float = 0.9) -> CheckResult:
    r"""Exercise: for each run, the time [s] from the end of the grasp phase (its last
    sample) to the first sample at which :math:`\hat m` reaches ``fraction`` of the
    run's reported estimate.

    Parameters
    ----------
    answer : array_like, shape (runs,), or None
        The reader's times [s], in the order of ``logs``.
    logs : sequence of TaskLog
        The runs' logs (``t``, ``m_hat``, ``phase``).
    estimates : sequence of float
        Each run's reported estimate, ``mass_estimate_kg`` [kg].
    fraction : float
        The level to reach, as a fraction of the estimate (0.9: 90 %).
    """
    if len(logs) != len(estimates):
        raise ValueError(f"logs and estimates must have the same length, got {len(logs)} "
                         f"and {len(estimates)}")
    reach = np.array([_first_reach(log, fraction * m)
                      for log, m in zip(logs, estimates, strict=True)])
    ends = np.array([_grasp_end(log) for log in logs])
    starts = np.array([np.asarray(log.t, dtype=float)[np.asarray(log.phase) == _GRASP][0]
                       for log in logs])
    return _with_hints(answer, reach - ends, "time to reach the level [s]", [
        (reach, "those are times on each run's clock; subtract the end of the grasp"),
        (reach - starts, "that is measured from the start of the grasp; measure from its "
                         "end (its last sample), when the fingers have closed"),
        (ends - reach, "it has the opposite sign: the level is reached after the grasp"),
    ])


def _rms_held(log) -> tuple[float, float, float]:
    """RMS of :math:`\\|q - q_d\\|` while held (lift and transfer), over the whole run,
    and its largest value while held [rad]."""
    error = np.linalg.norm(np.asarray(log.q, dtype=float) - np.asarray(log.q_d, dtype=float),
                           axis=1)
    held = np.isin(np.asarray(log.phase), _HELD)
    if not held.any():
        raise ValueError("a log has no sample in the lift or the transfer")
    return (float(np.sqrt(np.mean(error[held] ** 2))), float(np.sqrt(np.mean(error ** 2))),
            float(error[held].max()))


@exercise("compute")
def held_error_ratio(answer, log_fixed, log_adaptive) -> CheckResult:
    r"""Exercise: how many times larger the RMS tracking error :math:`\|q - q_d\|` is
    while the box is held (phases lift and transfer) without adaptation than with it.

    Parameters
    ----------
    answer : float or None
        The reader's ratio (fixed over adaptive).
    log_fixed, log_adaptive : TaskLog
        The logs of the same run without and with adaptation.
    """
    fixed, adaptive = _rms_held(log_fixed), _rms_held(log_adaptive)
    expected = fixed[0] / adaptive[0]
    return _with_hints(answer, expected, "ratio of the RMS errors while held", [
        (1 / expected, "that is the adaptive run's error over the fixed one's: the "
                       "other way round"),
        (fixed[1] / adaptive[1], "that is the RMS over the whole runs; take only the "
                                 "samples of the lift and the transfer"),
        (fixed[2] / adaptive[2], "that is the ratio of the largest errors; the exercise "
                                 "asks for the root mean square"),
    ], rtol=1e-6)


_LIGHTEST_BOX = {
    "a": "No: the adaptation has the same gain for every box, and the reported value is "
         "a mean over the whole transfer, long after the lift. The run with the true arm "
         "model adapted just as fast and came within the target.",
    "b": "Yes: the learned model's gravity error, along the direction in which a payload "
         "acts, reads as a few grams of payload. It has the same sign and size in every "
         "run, because every transfer crosses the same part of the workspace: a few "
         "percent of the lightest box, under one percent of the others. With the true "
         "model it is gone.",
    "c": "No: the camera and the landmark filter do not see the mass, so a light box is "
         "found as precisely as a heavy one (the placement errors are millimetres for "
         "every box).",
    "d": "No: the wander is random and the mean over the transfer removes most of it. "
         "The run with the true model wandered nearly as much, and its estimate still "
         "came within 5 %.",
}


@exercise("why")
def lightest_box_error(answer) -> CheckResult:
    r"""Exercise: why the lightest box's mass estimate is off, relative to its mass,
    by more than twice any other box's on the learned arm model.

    The options: (a) the adaptation is slower for a light box; (b) the learned model's
    gravity error reads as a few grams of payload, of the same sign in every run; (c) the
    camera locates a light box less precisely; (d) the encoder noise's wander stays in
    the mean. The right one is (b).

    Parameters
    ----------
    answer : str or None
        One of ``"a"``, ``"b"``, ``"c"``, ``"d"``.
    """
    return choice(answer, "b", _LIGHTEST_BOX, "why the lightest box is off")


# -------------------------------------------------------------------------- faults

@exercise("compute")
def mahalanobis_distance(answer, z, q_hat, P, sigma_q: float) -> CheckResult:
    r"""Exercise: the squared Mahalanobis distance of a joint reading from the filter's
    prediction,

    .. math:: d^2 = y^\top S^{-1} y, \quad y = z - H\hat x, \quad S = H P H^\top + R,

    with :math:`H` picking the seven angles out of the state :math:`[q, \dot q]` and
    :math:`R = \sigma_q^2 I`.

    Parameters
    ----------
    answer : float or None
        The reader's :math:`d^2`.
    z : array_like, shape (7,)
        The reading [rad].
    q_hat : array_like, shape (7,)
        The filter's estimate of the angles, :math:`H\hat x` [rad].
    P : array_like, shape (14, 14)
        The filter's covariance (angles first).
    sigma_q : float
        The encoder noise's standard deviation [rad].
    """
    z, q_hat, P = (np.asarray(a, dtype=float) for a in (z, q_hat, P))
    n = len(z)
    if q_hat.shape != (n,) or P.ndim != 2 or P.shape[0] < n or P.shape[0] != P.shape[1]:
        raise ValueError(f"z and q_hat must be (n,) and P square of at least n, got "
                         f"{z.shape}, {q_hat.shape}, {P.shape}")
    y = z - q_hat
    HPH = P[:n, :n]
    S = HPH + sigma_q**2 * np.eye(n)
    expected = y @ np.linalg.solve(S, y)
    return _with_hints(answer, expected, "squared Mahalanobis distance", [
        (y @ np.linalg.solve(HPH, y), "S is missing R = σ²I: S = H P H^T + R"),
        (y @ S @ y, "that multiplies by S; the distance divides by it: y^T S^-1 y"),
        (y @ y / sigma_q**2, "that measures y in the encoder noise alone; S also holds "
                             "the estimate's uncertainty H P H^T"),
        (np.sqrt(expected), "that is the distance d; the exercise asks for its square"),
    ], rtol=1e-6)


@exercise("compute")
def slip_detection_delay(answer, result) -> CheckResult:
    r"""Exercise: how long the grip had been failing when the task noticed [s]: the
    time of the grip check that ended the run minus ``faults.slipped_at``.

    The reason gives the time of the check rounded to 10 ms, so answers within 6 ms
    of the reference pass.

    Parameters
    ----------
    answer : float or None
        The reader's delay [s].
    result : PickPlaceResult
        The run whose grip failed (``sim_time_s``, ``faults.slipped_at``,
        ``faults.lift_off_time``).
    """
    noticed, slipped = float(result.sim_time_s), float(result.faults.slipped_at)
    expected = noticed - slipped
    return _with_hints(answer, expected, "detection delay [s]", [
        (noticed, "that is the time the check noticed, on the simulator's clock; "
                  "subtract the time the grip failed, faults.slipped_at"),
        (slipped - float(result.faults.lift_off_time),
         "that is the time from the lift-off to the slip; the delay runs from the slip "
         "to the check that noticed it"),
    ], rtol=0, atol=0.006)


_DIAGNOSE_FAULT = {
    "a": "No: faults.readings_spiked is zero, and a spike is refused by the gate one "
         "reading at a time; it never makes the arm fall behind its reference.",
    "b": "Yes: the commands hit their limits (saturated_steps), the arm fell behind "
         "until the tracking check stopped the motion, and the filter, which predicts "
         "with the torque commanded rather than the torque delivered, refused readings "
         "that had drifted from its prediction. Rejections without spikes point at a "
         "model that is wrong, not at the sensor.",
    "c": "No: the filter predicts through a gap at no measurable cost, and a missing "
         "reading cannot be refused: it is counted in faults.readings_dropped, not in "
         "readings_rejected.",
    "d": "No: the approach comes before the grasp, so the hand holds nothing yet; and "
         "the adaptive estimate follows a mass that changes in the hand (the run with "
         "five faults placed its box).",
}


@exercise("why")
def diagnose_fault(answer) -> CheckResult:
    r"""Exercise: diagnose a failed run from its record: ``tracking lost`` in the
    approach, ``saturated_steps`` far above zero, ``readings_rejected`` above zero
    while ``faults.readings_spiked`` is zero, every joint inside its limits.

    The options: (a) spiking joint readings; (b) weak motors; (c) dropped joint
    readings; (d) the mass changed in the hand. The right one is (b).

    Parameters
    ----------
    answer : str or None
        One of ``"a"``, ``"b"``, ``"c"``, ``"d"``.
    """
    return choice(answer, "b", _DIAGNOSE_FAULT, "the fault behind the record")
