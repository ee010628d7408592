"""The Integration part's checkers: the right answer passes, a typical slip is named,
and ``None`` says there is no answer yet. The logs are small synthetic ones (no pick
and place runs here), with the attributes of a ``task.TaskLog``."""

from types import SimpleNamespace

import numpy as np
import pytest

from pandalab import check, kinematics, planning, robot, task
from pandalab.estimation import JointFilter

CHECKERS = ["placement_error", "mass_band_time", "first_colliding_s", "why_mean_mass",
            "adaptation_times", "held_error_ratio", "lightest_box_error",
            "mahalanobis_distance", "slip_detection_delay", "diagnose_fault"]
WHY = {"why_mean_mass", "lightest_box_error", "diagnose_fault"}
PHASE = {name: i for i, name in enumerate(task.PHASES)}


def _log(m_final: float, seed: int = 0, lag: float = 0.01) -> SimpleNamespace:
    """A log of 4 s at 10 ms: search, grasp (1 to 1.5 s), lift, transfer, release; the
    estimate climbs from the end of the grasp towards ``m_final``; the error ``lag``
    [rad] on joint 1 while held, 1 mrad elsewhere."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 4.0, 0.01)
    phase = np.select([t < 1.0, t < 1.5, t < 2.0, t < 3.5],
                      [PHASE["search"], PHASE["grasp"], PHASE["lift"], PHASE["transfer"]],
                      PHASE["release"])
    t0 = t[phase == PHASE["grasp"]][-1]
    m_hat = np.where(t > t0, m_final * (1 - np.exp(-(t - t0) / 0.2)), 0.0)
    m_hat[phase == PHASE["release"]] = 0.0
    q_d = np.tile(robot.Q_READY, (len(t), 1))
    q = q_d + 1e-3 * rng.standard_normal(q_d.shape)
    held = np.isin(phase, (PHASE["lift"], PHASE["transfer"]))
    q[held, 0] += lag
    return SimpleNamespace(t=t, q=q, q_d=q_d, m_hat=m_hat, phase=phase)


@pytest.mark.parametrize("checker", CHECKERS)
def test_every_checker_is_registered_and_documented(checker):
    assert checker in check.integration.__all__ and checker in check.__all__
    assert check.EXERCISES[checker] == ("why" if checker in WHY else "compute")
    assert "Exercise" in getattr(check, checker).__doc__


# ------------------------------------------------------------------ pick and place

def test_placement_error_is_in_the_table_plane():
    final = np.array([0.503, 0.296, 0.04])
    right = np.hypot(0.003, -0.004)
    assert check.placement_error(right, final)
    assert "no answer yet" in check.placement_error(None, final).message
    assert "table plane" in check.placement_error(np.linalg.norm(final - [0.5, 0.3, 0]),
                                                  final).message
    assert "millimetres" in check.placement_error(1e3 * right, final).message
    assert "length" in check.placement_error(final[:2] - task.GOAL_XY, final).message


def test_mass_band_time_wants_the_first_time_inside():
    t = np.arange(10) * 0.1
    m_hat = np.array([0, 0.5, 0.97, 1.08, 0.99, 1.0, 1.01, 1.0, 1.0, 1.0])
    assert check.mass_band_time(0.2, t, m_hat, 1.0)
    assert "no answer yet" in check.mass_band_time(None, t, m_hat, 1.0).message
    assert "index" in check.mass_band_time(2, t, m_hat, 1.0).message
    assert "for good" in check.mass_band_time(0.4, t, m_hat, 1.0).message
    assert not check.mass_band_time(0.3, t, m_hat, 1.0)
    with pytest.raises(ValueError, match="never comes within"):
        check.mass_band_time(0.2, t, 0.5 * m_hat, 1.0)


def test_first_colliding_s_on_a_line_through_the_wall():
    q_a = kinematics.ik(task.hand_down([0.5, -0.2, 0.14]), robot.Q_READY)
    q_b = kinematics.ik(task.hand_down([0.5, 0.3, 0.14]), q_a)
    s = np.linspace(0.0, 1.0, 21)
    with planning.CollisionChecker() as checker:
        checker.add_box(task.WALL_CENTRE, task.WALL_SIZE)
        free = [checker.is_free(q_a + s_k * (q_b - q_a)) for s_k in s]
    assert free[0] and free[-1] and not all(free)
    k = free.index(False)
    assert 0 < k < len(s) - 1
    assert check.first_colliding_s(s[k], q_a, q_b, s)
    assert "no answer yet" in check.first_colliding_s(None, q_a, q_b, s).message
    assert "last free" in check.first_colliding_s(s[k - 1], q_a, q_b, s).message
    assert "index" in check.first_colliding_s(k, q_a, q_b, s).message


def test_why_mean_mass_explains_each_option():
    assert check.why_mean_mass("b") and check.why_mean_mass(" B ")
    assert "before the box touches the table" in check.why_mean_mass("a").message
    assert "both sides" in check.why_mean_mass("c").message
    assert "not a bias" in check.why_mean_mass("d").message
    assert "no answer yet" in check.why_mean_mass(None).message
    assert "one of 'a', 'b', 'c', 'd'" in check.why_mean_mass("e").message


# --------------------------------------------------------------------- experiments

def test_adaptation_times_from_the_end_of_the_grasp():
    logs = [_log(1.0), _log(2.5, seed=1)]
    estimates = [1.0, 2.5]
    t0 = logs[0].t[logs[0].phase == PHASE["grasp"]][-1]
    first = np.flatnonzero(logs[0].m_hat >= 0.9)[0]
    right = [logs[0].t[first] - t0] * 2          # the same shape of climb for both
    assert check.adaptation_times(right, logs, estimates)
    assert "no answer yet" in check.adaptation_times(None, logs, estimates).message
    absolute = [log.t[np.flatnonzero(log.m_hat >= 0.9 * m)[0]]
                for log, m in zip(logs, estimates, strict=True)]
    assert "subtract the end of the grasp" in check.adaptation_times(
        absolute, logs, estimates).message
    assert "start of the grasp" in check.adaptation_times(
        np.array(absolute) - 1.0, logs, estimates).message
    assert "shape (2,)" in check.adaptation_times(right[:1], logs, estimates).message


def test_held_error_ratio_is_rms_while_held():
    fixed, adaptive = _log(1.0, lag=0.05), _log(1.0, seed=1, lag=0.005)

    def rms(log, mask):
        e = np.linalg.norm(log.q - log.q_d, axis=1)[mask(log)]
        return np.sqrt(np.mean(e**2))

    def held(log):
        return np.isin(log.phase, (PHASE["lift"], PHASE["transfer"]))

    right = rms(fixed, held) / rms(adaptive, held)
    assert right > 5
    assert check.held_error_ratio(right, fixed, adaptive)
    assert "no answer yet" in check.held_error_ratio(None, fixed, adaptive).message
    assert "other way round" in check.held_error_ratio(1 / right, fixed, adaptive).message
    whole = rms(fixed, lambda log: log.t >= 0) / rms(adaptive, lambda log: log.t >= 0)
    assert "whole runs" in check.held_error_ratio(whole, fixed, adaptive).message


def test_lightest_box_error_explains_each_option():
    assert check.lightest_box_error("b")
    for key, words in (("a", "same gain"), ("c", "do not see the mass"),
                       ("d", "removes most of it")):
        result = check.lightest_box_error(key)
        assert not result and words in result.message


# -------------------------------------------------------------------------- faults

def test_mahalanobis_distance_matches_the_filter_and_names_slips():
    sigma_q = 1e-3
    f = JointFilter(1e-3, sigma_q)
    rng = np.random.default_rng(0)
    for _ in range(50):
        f.predict(np.zeros(7))
        f.update(robot.Q_READY + sigma_q * rng.standard_normal(7))
    z = f.q.copy()
    z[2] += 0.02
    right = f.mahalanobis2(z)
    assert check.mahalanobis_distance(right, z, f.q, f.P, sigma_q)
    assert "no answer yet" in check.mahalanobis_distance(None, z, f.q, f.P, sigma_q).message
    y = z - f.q
    S = f.P[:7, :7] + sigma_q**2 * np.eye(7)
    slips = {"missing R": y @ np.linalg.solve(f.P[:7, :7], y),
             "multiplies by S": y @ S @ y,
             "encoder noise alone": y @ y / sigma_q**2,
             "its square": np.sqrt(right)}
    for words, wrong in slips.items():
        assert words in check.mahalanobis_distance(wrong, z, f.q, f.P, sigma_q).message


def test_slip_detection_delay_allows_the_rounding_of_the_reason():
    result = SimpleNamespace(sim_time_s=7.4305,
                             faults=SimpleNamespace(slipped_at=7.3524, lift_off_time=6.3524))
    assert check.slip_detection_delay(7.43 - 7.3524, result)      # from the rounded reason
    assert "no answer yet" in check.slip_detection_delay(None, result).message
    assert "subtract" in check.slip_detection_delay(7.4305, result).message
    assert "lift-off" in check.slip_detection_delay(1.0, result).message
    assert not check.slip_detection_delay(0.2, result)


def test_diagnose_fault_explains_each_option():
    assert check.diagnose_fault("b")
    for key, words in (("a", "readings_spiked is zero"), ("c", "cannot be refused"),
                       ("d", "holds nothing yet")):
        result = check.diagnose_fault(key)
        assert not result and words in result.message
