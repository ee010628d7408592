"""The validators at the public edge: their fast paths accept and refuse what the slow
paths do, and their messages name the argument, the value and the limit."""

import numpy as np
import pytest

from pandalab import robot
from pandalab._checks import Bounds, as_bounded_vector, as_choice, as_count, as_vector
from pandalab.friction import JointFriction, as_friction

LIMITS = robot.joint_limits()
BOUNDS = Bounds(LIMITS.q_min, LIMITS.q_max, "rad", tol=0.05)


def test_bounds_return_a_valid_array_itself_and_convert_anything_else():
    q = robot.Q_READY.copy()
    assert BOUNDS(q, "q") is q                                   # not copied
    np.testing.assert_array_equal(BOUNDS(q.tolist(), "q"), q)   # a list: converted
    np.testing.assert_array_equal(BOUNDS(q.astype(np.float32), "q"), q.astype(np.float32))
    edge = LIMITS.q_max + 0.05                                   # the tolerance is inclusive
    assert BOUNDS(edge, "q") is edge


@pytest.mark.parametrize("bad, match", [
    (np.r_[robot.Q_READY[:3], 0.5, robot.Q_READY[4:]], r"q\[3\] = 0.5000 rad is outside"),
    (np.r_[np.nan, robot.Q_READY[1:]], r"q\[0\] = nan is not finite"),
    (np.r_[robot.Q_READY[:6], np.inf], r"q\[6\] = inf is not finite"),
    (np.zeros(6), r"q must have shape \(7,\), got \(6,\)"),
])
def test_bounds_refuse_what_the_slow_path_refuses(bad, match):
    with pytest.raises(ValueError, match=match):
        BOUNDS(bad, "q")


def test_the_vector_fast_paths_refuse_nan_and_inf_and_accept_huge_finite_values():
    huge = np.full(7, 1e300)              # its sum overflows: the slow path accepts it
    assert as_vector(huge, "x", 7) is not None
    for bad in (np.r_[np.zeros(6), np.nan], np.r_[np.zeros(6), -np.inf]):
        with pytest.raises(ValueError, match=r"x\[6\] = .* is not finite"):
            as_vector(bad, "x", 7)
        with pytest.raises(ValueError, match=r"x\[6\] = .* is not finite"):
            as_bounded_vector(bad, "x", 7)
    with pytest.raises(ValueError, match=r"x\[2\] = 2.0000  is outside \[-1.0000, 1.0000\]"):
        as_bounded_vector(np.r_[0.0, 0.0, 2.0, np.zeros(4)], "x", 7, bound=1.0)
    with pytest.raises(ValueError, match=r"x\[0\] = 9e\+307  is outside \[-1.0000, 1.0000\]"):
        as_bounded_vector(np.r_[9e307, np.zeros(6)], "x", 7, bound=1.0)   # not 308 digits
    x = np.linspace(-1.0, 1.0, 7)
    assert as_bounded_vector(x, "x", 7, bound=1.0) is x          # the bound is inclusive


def test_one_validator_per_concept():
    assert as_choice("dry", "friction", ("dry", "none")) == "dry"
    with pytest.raises(ValueError, match="model = 'perfect' is not one of 'learned', 'true'"):
        as_choice("perfect", "model", ("learned", "true"))
    with pytest.raises(ValueError, match="model = 3 is not one of"):
        as_choice(3, "model", ("learned", "true"))
    with pytest.raises(ValueError, match=r"n must be an integer >= 1, got 3.0"):
        as_count(3.0, "n", 1)                                     # a float is not a count
    friction = JointFriction("viscous", np.full(7, 0.1))
    assert as_friction(friction) is friction
    assert as_friction(None).kind == as_friction("none").kind == "none"
    with pytest.raises(ValueError, match="friction must be one of"):
        as_friction("sticky")
