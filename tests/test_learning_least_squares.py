import numpy as np
import pytest
from conftest import random_configurations

from pandalab import kinematics, robot
from pandalab.dynamics import PandaModel
from pandalab.learning import least_squares as ls
from pandalab.learning.data import GravityDataset, MassDataset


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
    assert theta[0, 0] == links["panda_link1"].mass    # exact: copied, not computed


def test_regressor_shapes_and_structure(rng):
    q = random_configurations(rng, 5)
    Y = ls.gravity_regressor(q)
    assert Y.shape == (5, 7, ls.N_PARAMS)
    # One row alone or in a batch of five: the same formula, so rounding at most (|Y| < 10).
    np.testing.assert_allclose(ls.gravity_regressor(q[2]), Y[2], rtol=0, atol=1e-12)
    # Joint 1 is vertical: no parameter moves it; link 1's columns are zero.
    # exact: z_1 = (0, 0, 1) exactly (alpha_1 = 0), so w_1 = z_1 x g = 0 exactly, and the
    # blocks of links before joint i are never written.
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
    # One sample or a batch of 200 through Y theta (|G| up to ~50 N m): rounding only.
    np.testing.assert_allclose(fit.gravity(q[600]), predicted[100], rtol=0, atol=1e-10)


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


# --------------------------------------------------------------------------- #
# Mass matrix
# --------------------------------------------------------------------------- #
@pytest.fixture(scope="module")
def mass_samples():
    rng = np.random.default_rng(13)
    q = random_configurations(rng, 300, margin=0.0)
    with PandaModel() as model:
        M = np.array([model.mass_matrix(qi) for qi in q])
    return q, M


def test_mass_regressor_spans_the_model(mass_samples):
    # Noise-free: 60 configurations pin down every identifiable combination, so
    # the fit reproduces the model anywhere (M is linear in the inertial parameters).
    q, M = mass_samples
    fit = ls.fit_mass(MassDataset(q[:60], M[:60]))
    assert np.max(np.abs(fit.mass_matrices(q[60:]) - M[60:])) < 1e-9
    assert np.max(np.abs(M)) > 1                        # a non-trivial check
    np.testing.assert_allclose(fit.mass_matrix(q[100]), M[100], atol=1e-9)


def test_thirty_nine_mass_parameter_combinations_are_identifiable(mass_samples):
    q, M = mass_samples
    fit = ls.fit_mass(MassDataset(q[:100], M[:100]))
    assert fit.rank == 39
    assert fit.singular_values[38] > 1e-6 * fit.singular_values[0]
    assert fit.singular_values[39] < 1e-12 * fit.singular_values[0]


def test_mass_regressor_structure(rng):
    q = random_configurations(rng, 4)
    Y = ls.mass_regressor(q).reshape(4, 7, 7, 7, 10)
    assert ls.mass_regressor(q[1]).shape == (7, 7, ls.N_MASS_PARAMS)
    # exact: entries (i, j) and (j, i) are the same products of the same factors, summed
    # in the same order (a commutative expression), not two computations.
    np.testing.assert_array_equal(Y, Y.transpose(0, 2, 1, 3, 4))     # M symmetric
    # exact: the joints beyond the link have J = 0 exactly (np.where), so products of zeros.
    for link in range(7):                               # link l moves with joints <= l only
        assert np.all(Y[:, link + 1:, :, link] == 0)
    turned = q.copy()
    turned[:, 0] += 0.8                                 # a fixed base: q_1 changes nothing
    np.testing.assert_allclose(ls.mass_regressor(turned), ls.mass_regressor(q), atol=1e-13)


def test_mass_fit_on_noisy_labels_averages_the_noise(mass_samples):
    q, M = mass_samples
    rng = np.random.default_rng(4)
    D = np.sqrt(np.mean(np.diagonal(M, axis1=1, axis2=2), axis=0))
    noisy = M[:200] + 0.01 * D[:, None] * D * rng.standard_normal((200, 7, 7))
    fit = ls.fit_mass(MassDataset(q[:200], noisy))
    M_hat = fit.mass_matrices(q[200:])
    rel = np.linalg.norm(M_hat - M[200:], axis=(1, 2)) / np.linalg.norm(M[200:], axis=(1, 2))
    assert np.median(rel) < 0.002                       # 1 % label noise, averaged
    assert np.all(np.linalg.eigvalsh(M_hat) > 0)


def test_mass_fit_validates_input(mass_samples):
    q, M = mass_samples
    with pytest.raises(ValueError, match="rcond = 1.5 is outside"):
        ls.fit_mass(MassDataset(q[:10], M[:10]), rcond=1.5)
    with pytest.raises(ValueError, match=r"got \(6,\)"):
        ls.mass_regressor(np.zeros(6))
    with pytest.raises(ValueError, match="NaN or inf"):
        ls.mass_regressor([0, 0, np.inf, 0, 0, 0, 0])
    fit = ls.fit_mass(MassDataset(q[:60], M[:60]))
    with pytest.raises(ValueError, match=r"q\[3\] = 0.5000 rad is outside"):
        fit.mass_matrix([0, 0, 0, 0.5, 0, 1, 0])
