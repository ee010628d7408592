import numpy as np
import pytest

from pandalab import check, robot
from pandalab.dynamics import PandaModel


@pytest.fixture(scope="module")
def model():
    with PandaModel() as m:
        yield m


def test_right_kinetic_energy_passes_and_a_missing_half_is_named(model):
    dq = np.linspace(-0.5, 0.5, 7)
    energy = 0.5 * dq @ model.mass_matrix(robot.Q_READY) @ dq
    assert check.kinetic_energy(energy, robot.Q_READY, dq)
    wrong = check.kinetic_energy(2 * energy, robot.Q_READY, dq)
    assert not wrong
    assert "factor 1/2" in wrong.message


def test_heaviest_gravity_joint_explains_zero_based_answers(model):
    right = int(np.argmax(np.abs(model.gravity(robot.Q_READY)))) + 1
    assert check.heaviest_gravity_joint(right)
    assert "0-based" in check.heaviest_gravity_joint(right - 1).message
    assert "from 1 to 7" in check.heaviest_gravity_joint(9).message


def test_payload_gravity_names_a_sign_error(model):
    with PandaModel(payload_mass=1.5) as loaded:
        expected = loaded.gravity(robot.Q_READY) - model.gravity(robot.Q_READY)
    assert check.payload_gravity(expected, robot.Q_READY, 1.5)
    assert "opposite sign" in check.payload_gravity(-expected, robot.Q_READY, 1.5).message


def test_compare_reports_shape_nan_and_the_worst_element():
    assert "no answer yet" in check.compare(None, np.zeros(3), "x").message
    assert "shape (3,)" in check.compare(np.zeros(2), np.zeros(3), "x").message
    assert "NaN" in check.compare([np.nan], [1.0], "x").message
    msg = check.compare([1.0, 5.0], [1.0, 2.0], "x").message
    assert "index (1,)" in msg and "yours 5" in msg and "reference 2" in msg
    assert "transpose" in check.compare(np.array([[1, 2], [3, 4.0]]),
                                        np.array([[1, 3], [2, 4.0]]), "A").message


def test_results_render_in_notebooks():
    ok = check.CheckResult(True, "fine")
    assert str(ok).startswith("Correct")
    assert "Not yet" in check.CheckResult(False, "no")._repr_markdown_()
    waiting = check.compare(None, np.zeros(3), "gain K")
    assert not waiting and str(waiting).startswith("Not yet: no answer yet")
    assert waiting._repr_markdown_() == "**Your turn:** replace None with your gain K"


def test_choice_explains_the_option_picked_and_refuses_others():
    options = {"a": "right, because", "b": "wrong, because"}
    assert check.choice(" A ", "a", options, "x")
    assert check.choice("b", "a", options, "x").message == "wrong, because"
    assert not check.choice("b", "a", options, "x")
    assert "one of 'a', 'b'" in check.choice("c", "a", options, "x").message
    assert "no answer yet" in check.choice(None, "a", options, "x").message


def test_every_checker_is_registered_with_its_kind_and_importable_from_check():
    assert check.EXERCISES, "no exercise registered"
    for name, kind in check.EXERCISES.items():
        assert kind in ("compute", "why"), (name, kind)
        assert callable(getattr(check, name)), f"check.{name} is not importable"
        assert name in check.__all__
    with pytest.raises(ValueError, match="kind must be one of"):
        check.exercise("guess")
