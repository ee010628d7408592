"""The real-arm chapter's checkers: the right answer passes, a typical slip is named,
and ``None`` says there is no answer yet (synthetic torques, no robot)."""

import numpy as np

from pandalab import check

CHECKERS = ["largest_torque_rate", "gravity_sent_twice"]


def test_the_checkers_are_registered_with_their_kinds():
    assert {name: check.EXERCISES[name] for name in CHECKERS} == {
        "largest_torque_rate": "compute", "gravity_sent_twice": "why"}
    assert set(CHECKERS) == set(check.real_arm.__all__)


def _torques():
    rng = np.random.default_rng(0)
    command = np.cumsum(rng.uniform(-0.5, 0.5, (200, 7)), axis=0)
    gravity = np.linspace(0.0, 30.0, 200)[:, None] * np.ones(7)
    return command, command + gravity + 3.0 * np.sin(np.arange(200))[:, None]


def test_largest_torque_rate_passes_the_rate_and_names_two_slips():
    command, tau = _torques()
    step = np.abs(np.diff(command, axis=0)).max()
    assert check.largest_torque_rate(step / 1e-3, command, tau)
    per_period = check.largest_torque_rate(step, command, tau)
    assert not per_period and "divide by the 1 ms period" in per_period.message
    law = np.abs(np.diff(tau, axis=0)).max() / 1e-3
    from_law = check.largest_torque_rate(law, command, tau)
    assert not from_law and "tau_command" in from_law.message
    assert "no answer yet" in check.largest_torque_rate(None, command).message
    assert not check.largest_torque_rate("fast", command)


def test_gravity_sent_twice_is_c_and_explains_the_others():
    assert check.gravity_sent_twice("c")
    assert check.gravity_sent_twice(" C ")
    for wrong in "abd":
        result = check.gravity_sent_twice(wrong)
        assert not result and result.message.startswith("No")
    assert "no answer yet" in check.gravity_sent_twice(None).message
