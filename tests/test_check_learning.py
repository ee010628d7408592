"""The learning chapters' checkers: a right answer passes, a typical slip is named,
and None says that there is no answer yet. No simulation runs here: the inputs are
built from the true model or from small untrained networks."""

import numpy as np
import pytest
import torch

from pandalab import check, robot
from pandalab.dynamics import PandaModel
from pandalab.learning import least_squares, networks
from pandalab.learning.data import GravityDataset

Q_REST = robot.Q_READY + np.array([0.0, 0.3, 0.0, 0.4, 0.0, -0.3, 0.0])


@pytest.fixture(scope="module")
def model():
    with PandaModel() as m:
        yield m


@pytest.fixture(scope="module")
def q_test():
    lim = robot.joint_limits()
    return np.random.default_rng(0).uniform(lim.q_min, lim.q_max, size=(40, 7))


@pytest.fixture(scope="module")
def perturbed_ls():
    # The true parameters, a little off: an estimator with a small, known error.
    theta = least_squares.true_gravity_parameters()
    theta = theta * (1 + 0.01 * np.random.default_rng(1).standard_normal(theta.shape))
    return least_squares.GravityLS(theta=theta, rank=28, singular_values=np.ones(28),
                                   rms_residual=0.0)


@pytest.fixture(scope="module")
def learned():
    torch.manual_seed(0)
    return networks.LearnedModel(gravity_net=networks.GravityNet(),
                                 mass_net=networks.MassNet(hidden=(8,)))


def test_every_learning_checker_is_registered_and_some_ask_why():
    kinds = {name: check.EXERCISES[name] for name in check.learning.__all__}
    assert set(kinds.values()) == {"compute", "why"}
    assert {n for n, k in kinds.items() if k == "why"} == {
        "why_least_squares_wins", "why_one_step_difference_fails", "why_two_slopes"}
    for name in kinds:
        assert getattr(check, name).__doc__, f"{name} has no docstring"


def _pooled(estimator, model, q):
    G = np.array([model.gravity(qi) for qi in q])
    G_hat = np.array([estimator.gravity(qi) for qi in q])
    return np.sqrt(np.mean((G_hat - G) ** 2)) / np.sqrt(np.mean(G**2)), G_hat - G


def test_gravity_pooled_error_names_percent_and_per_joint_slips(model, q_test, perturbed_ls):
    pooled, err = _pooled(perturbed_ls, model, q_test)
    assert 1e-4 < pooled < 0.1
    assert check.gravity_pooled_error(pooled, perturbed_ls, q_test)
    assert "percent" in check.gravity_pooled_error(100 * pooled, perturbed_ls, q_test).message
    assert "N m" in check.gravity_pooled_error(np.sqrt(np.mean(err**2)), perturbed_ls,
                                               q_test).message
    per_joint = np.sqrt(np.mean(err**2, axis=0))
    assert "per joint" in check.gravity_pooled_error(per_joint, perturbed_ls, q_test).message
    assert "no answer yet" in check.gravity_pooled_error(None, perturbed_ls, q_test).message


def test_learned_g1_rms_names_the_zero_based_column(q_test, learned):
    G_hat = np.array([learned.gravity(q) for q in q_test])
    rms = np.sqrt(np.mean(G_hat**2, axis=0))
    assert check.learned_g1_rms(rms[0], learned, q_test)
    wrong = check.learned_g1_rms(rms[1], learned, q_test)
    assert not wrong and "column 0" in wrong.message
    assert "square root" in check.learned_g1_rms(rms[0] ** 2, learned, q_test).message
    assert "no answer yet" in check.learned_g1_rms(None, learned, q_test).message


@pytest.mark.parametrize(("checker", "right"), [
    (check.why_least_squares_wins, "a"),
    (check.why_one_step_difference_fails, "b"),
    (check.why_two_slopes, "b"),
])
def test_why_exercises_explain_every_option(checker, right):
    assert checker(right) and checker(right.upper())
    for wrong in sorted({"a", "b", "c", "d"} - {right}):
        result = checker(wrong)
        assert not result and result.message.startswith("No:"), (wrong, result.message)
    assert "no answer yet" in checker(None).message
    assert "answer with one of" in checker("e").message


def _probe_pair(model):
    M = model.mass_matrix(Q_REST)
    Delta = np.diag([10.0, 10, 5, 5, 2, 2, 1]) @ np.eye(7)[::-1] + np.eye(7)
    e = np.linspace(-0.01, 0.01, 7)   # a rest-torque error, the same in every probe
    Qp = np.linalg.solve(M, Delta + e[:, None])
    Qm = np.linalg.solve(M, -Delta + e[:, None])
    return M, Delta, Qp, Qm


def test_mass_from_probe_pair_wants_the_inverse_on_the_right(model):
    M, Delta, Qp, Qm = _probe_pair(model)
    right = 2 * Delta @ np.linalg.inv(Qp - Qm)
    assert check.mass_from_probe_pair(right, Q_REST, Delta, Qp, Qm)
    left = check.mass_from_probe_pair(2 * np.linalg.inv(Qp - Qm) @ Delta, Q_REST, Delta,
                                      Qp, Qm)
    assert not left and "on the left" in left.message
    one_sided = check.mass_from_probe_pair(Delta @ np.linalg.inv(Qp), Q_REST, Delta, Qp, Qm)
    assert not one_sided and "one-sided" in one_sided.message
    half = check.mass_from_probe_pair(right / 2, Q_REST, Delta, Qp, Qm)
    assert not half and "half" in half.message
    assert "no answer yet" in check.mass_from_probe_pair(None, Q_REST, Delta, Qp,
                                                         Qm).message


def test_smallest_learned_eigenvalue_names_the_largest(learned, q_test):
    eig = np.linalg.eigvalsh(np.array([learned.mass_matrix(q) for q in q_test]))
    assert check.smallest_learned_eigenvalue(eig.min(), learned, q_test)
    largest = check.smallest_learned_eigenvalue(eig.max(), learned, q_test)
    assert not largest and "largest" in largest.message
    negative = check.smallest_learned_eigenvalue(-eig.min(), learned, q_test)
    assert not negative and "no eigenvalue <= 0" in negative.message
    assert "no answer yet" in check.smallest_learned_eigenvalue(None, learned,
                                                                q_test).message


def test_learned_skew_matrix_from_a_finite_difference(learned, q_test):
    q, dq, h = q_test[0], np.linspace(-1.0, 1.0, 7), 1e-6
    dM_dt = (learned.mass_matrix(q + h * dq) - learned.mass_matrix(q - h * dq)) / (2 * h)
    C = learned.coriolis(q, dq)
    N = dM_dt - 2 * C
    assert np.abs(N + N.T).max() < 1e-6 * np.abs(N).max()   # skew-symmetric
    assert check.learned_skew_matrix(N, learned, q, dq)
    assert "factor 2" in check.learned_skew_matrix(dM_dt - C, learned, q, dq).message
    assert "opposite sign" in check.learned_skew_matrix(-N, learned, q, dq).message
    assert "no answer yet" in check.learned_skew_matrix(None, learned, q, dq).message


def test_breakaway_friction_is_half_the_dead_zone():
    mu = robot.coulomb_friction_levels()[3]
    assert check.breakaway_friction(1.02 * mu, 4)
    assert "factor 1/2" in check.breakaway_friction(2 * mu, 4).message
    assert "centre" in check.breakaway_friction(0.1 * mu, 4).message
    assert not check.breakaway_friction(mu, 3)
    assert "no answer yet" in check.breakaway_friction(None, 4).message
    with pytest.raises(ValueError, match="from 1 to 7"):
        check.breakaway_friction(mu, 0)


def test_two_sided_gravity_label_explains_a_label_still_in_the_band(model):
    G = model.gravity(Q_REST)
    mu = robot.coulomb_friction_levels()
    assert check.two_sided_gravity_label(G + 0.05, Q_REST)
    one_side = check.two_sided_gravity_label(G - 0.9 * mu, Q_REST)
    assert not one_side and "inside the friction band" in one_side.message
    assert "no answer yet" in check.two_sided_gravity_label(None, Q_REST).message


def test_interval_loss_of_the_truth_is_small_but_not_zero():
    rng = np.random.default_rng(2)
    G = rng.normal(0.0, 10.0, size=(30, 7))
    band = np.full((30, 7), 0.5)
    tau = G + rng.uniform(-0.55, 0.55, size=G.shape)   # a few labels just outside the band
    ds = GravityDataset(q=np.zeros((30, 7)), tau=tau, band=band, G_true=G)
    expected = float(networks.interval_loss(*(torch.as_tensor(x) for x in (G, tau, band))))
    assert expected > 0
    assert check.interval_loss_of_truth(expected, ds)
    assert "labels themselves" in check.interval_loss_of_truth(0.0, ds).message
    assert "mean squared label error" in check.interval_loss_of_truth(
        np.mean((G - tau) ** 2), ds).message
    assert "no answer yet" in check.interval_loss_of_truth(None, ds).message


def test_regrouped_mass_residual_is_zero_and_names_the_unfitted_column():
    q = np.random.default_rng(0).uniform(-1, 1, (30, 7)) + robot.Q_READY
    Y = np.vstack([least_squares.gravity_regressor(x) for x in q])
    column, link_2 = Y[:, 8], Y[:, 4:8]
    fit = link_2 @ np.linalg.lstsq(link_2, column, rcond=None)[0]
    assert check.regrouped_mass_residual(
        np.linalg.norm(column - fit) / np.linalg.norm(column), q)
    assert "take the fit away" in check.regrouped_mass_residual(1.0, q).message
    assert not check.regrouped_mass_residual(0.3, q)
    assert "no answer yet" in check.regrouped_mass_residual(None, q).message
