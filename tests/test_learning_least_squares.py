import numpy as np
import pytest
from conftest import random_configurations

from pandalab import kinematics, robot
from pandalab.dynamics import PandaModel
from pandalab.learning import least_squares as ls
from pandalab.learning.data import GravityDataset


@pytest.fixture(scope="module")
def gravity_samples():
    rng = np.random.default_rng(11)
    q = random_configurations(rng, 700, margin=0.0)
    with PandaModel() as model:
        G = np.array([model.gravity(qi) for qi in q])
    return q, G


def test_batched_frames_match_kinematics(rng):
    q = random_configurations(rng, 20)
    R, p = ls._link_frames(q)
    for n in range(20):
        poses = kinematics.link_poses(q[n])[:7]
        np.testing.assert_allclose(R[n], poses[:, :3, :3], atol=1e-14)
        np.testing.assert_allclose(p[n], poses[:, :3, 3], atol=1e-14)


def test_regressor_with_true_parameters_reproduces_the_model(gravity_samples):
    q, G = gravity_samples
    theta = ls.true_gravity_parameters()
    assert np.max(np.abs(ls.gravity_regressor(q) @ theta - G)) < 1e-9
    assert np.max(np.abs(G)) > 10                      # a non-trivial check


def test_folded_hand_does_not_depend_on_the_finger_opening(rng):
    q = random_configurations(rng, 30)
    theta = ls.true_gravity_parameters()
    with PandaModel(finger_opening=0.0) as closed:
        G = np.array([closed.gravity(qi) for qi in q])
    assert np.max(np.abs(ls.gravity_regressor(q) @ theta - G)) < 1e-9


def test_link7_parameters_include_the_hand_and_fingers():
    links = robot.inertials()
    theta = ls.true_gravity_parameters().reshape(7, 4)
    expected = sum(links[k].mass for k in ("panda_link7", "panda_hand", "panda_leftfinger",
                                           "panda_rightfinger"))
    assert theta[6, 0] == pytest.approx(expected)
    assert theta[0, 0] == links["panda_link1"].mass


def test_regressor_shapes_and_structure(rng):
    q = random_configurations(rng, 5)
    Y = ls.gravity_regressor(q)
    assert Y.shape == (5, 7, ls.N_PARAMS)
    np.testing.assert_array_equal(ls.gravity_regressor(q[2]), Y[2])
    # Joint 1 is vertical: no parameter moves it; link 1's columns are zero.
    assert np.all(Y[:, 0] == 0) and np.all(Y[..., :4] == 0)
    # Joint i only carries links i..7 (lower block-triangular structure).
    for i in range(1, 7):
        assert np.all(Y[:, i, : 4 * i] == 0)


@pytest.mark.parametrize(("q", "match"), [
    (np.zeros(6), r"q must have shape \(7,\) or \(N, 7\), got \(6,\)"),
    (np.zeros((2, 3, 7)), r"got \(2, 3, 7\)"),
    ([0, 0, np.nan, 0, 0, 0, 0], "NaN or inf"),
])
def test_regressor_rejects_bad_input(q, match):
    with pytest.raises(ValueError, match=match):
        ls.gravity_regressor(q)


def test_twelve_parameter_combinations_are_identifiable(gravity_samples):
    q, G = gravity_samples
    fit = ls.fit_gravity(GravityDataset(q[:200], G[:200]))
    assert fit.rank == 12
    assert fit.singular_values[11] > 0.1 * fit.singular_values[0]      # well separated
    assert fit.singular_values[12] < 1e-12 * fit.singular_values[0]


def test_fit_on_noisy_samples_recovers_held_out_gravity(gravity_samples):
    q, G = gravity_samples
    rng = np.random.default_rng(3)
    noise = 0.01
    ds = GravityDataset(q[:500], G[:500] + noise * rng.standard_normal((500, 7)))
    fit = ls.fit_gravity(ds)
    predicted = ls.gravity_regressor(q[500:]) @ fit.theta
    rms = np.sqrt(np.mean((predicted - G[500:]) ** 2))
    assert rms < 0.1 * noise                            # averaged well below the label noise
    assert fit.rms_residual == pytest.approx(noise, rel=0.1)
    np.testing.assert_allclose(fit.gravity(q[600]), predicted[100], atol=1e-12)


def test_noise_free_fit_is_exact_though_parameters_are_not_unique(gravity_samples):
    q, G = gravity_samples
    fit = ls.fit_gravity(GravityDataset(q[:100], G[:100]))
    np.testing.assert_allclose(ls.gravity_regressor(q[100:]) @ fit.theta, G[100:], atol=1e-8)
    # Minimum norm: the unidentifiable parameters (e.g. link 1's mass) stay at zero.
    assert fit.theta[0] == pytest.approx(0.0, abs=1e-9)
    assert not np.allclose(fit.theta, ls.true_gravity_parameters(), atol=1e-3)


def test_fitted_model_validates_input(gravity_samples):
    q, G = gravity_samples
    fit = ls.fit_gravity(GravityDataset(q[:50], G[:50]))
    with pytest.raises(ValueError, match=r"q\[3\] = 0.5000 rad is outside"):
        fit.gravity([0, 0, 0, 0.5, 0, 1, 0])
    with pytest.raises(ValueError, match="rcond = 0 is outside"):
        ls.fit_gravity(GravityDataset(q[:50], G[:50]), rcond=0)
