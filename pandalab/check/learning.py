"""Checkers for the exercises of the learning chapters: gravity, mass matrix, friction.

Each computes its reference from the library (the true model, the estimator the
reader is asked about, the friction levels), so an exercise cell passes only the
inputs its problem states.
"""

from __future__ import annotations

import numpy as np

from pandalab import robot
from pandalab.check._results import CheckResult, choice, compare, exercise
from pandalab.dynamics import PandaModel

__all__ = [
    "breakaway_friction",
    "gravity_pooled_error",
    "interval_loss_of_truth",
    "learned_g1_rms",
    "learned_skew_matrix",
    "mass_from_probe_pair",
    "regrouped_mass_residual",
    "smallest_learned_eigenvalue",
    "two_sided_gravity_label",
    "why_least_squares_wins",
    "why_one_step_difference_fails",
    "why_two_slopes",
]


def _close(answer, value, rtol: float, atol: float = 0.0) -> bool:
    """Whether ``answer`` (any array-like) equals ``value`` to the tolerances."""
    try:
        arr = np.asarray(answer, dtype=float)
    except (TypeError, ValueError):
        return False
    value = np.asarray(value, dtype=float)
    return arr.shape == value.shape and bool(np.allclose(arr, value, rtol=rtol, atol=atol))


def _with_hint(result: CheckResult, answer, hints) -> CheckResult:
    """``result``, or the first hint whose value the (wrong) answer matches."""
    if result or answer is None:
        return result
    for value, rtol, atol, message in hints:
        if _close(answer, value, rtol, atol):
            return CheckResult(False, message)
    return result


def _scalar(answer) -> float | None:
    """``answer`` as a float when it is one finite number, else None."""
    try:
        value = np.asarray(answer, dtype=float)
    except (TypeError, ValueError):
        return None
    return float(value) if value.ndim == 0 and np.isfinite(value) else None


def _gravity_of(estimator, q: np.ndarray) -> np.ndarray:
    return np.array([estimator.gravity(qi) for qi in np.atleast_2d(q)])


# --------------------------------------------------------------------------- #
# Learning the gravity vector
# --------------------------------------------------------------------------- #
@exercise("compute")
def gravity_pooled_error(answer, estimator, q_test) -> CheckResult:
    r"""Exercise: the pooled relative error of a gravity model on test configurations.

    .. math:: e = \sqrt{\overline{(\hat G - G)^2}} \,/\, \sqrt{\overline{G^2}}

    the means over every configuration and joint, as a fraction (not a percentage).

    Parameters
    ----------
    answer : float or None
    estimator : object with ``gravity(q)``
        The fitted model, e.g. ``least_squares.fit_gravity(data)``.
    q_test : array_like, shape (N, 7)
        The test configurations [rad].
    """
    q_test = np.atleast_2d(np.asarray(q_test, dtype=float))
    with PandaModel() as model:
        G = _gravity_of(model, q_test)
    err = _gravity_of(estimator, q_test) - G
    rms_err, rms_G = np.sqrt(np.mean(err**2)), np.sqrt(np.mean(G**2))
    expected = rms_err / rms_G
    per_joint = np.sqrt(np.mean(err**2, axis=0))
    result = compare(answer, expected, "pooled relative error", rtol=1e-6, atol=1e-12)
    return _with_hint(result, answer, [
        (100 * expected, 1e-6, 0.0, "that is the error in percent: give it as a fraction"),
        (rms_err, 1e-6, 0.0, "that is the RMS error in N m: divide it by the RMS of the "
                             "true G, over all samples and joints"),
        (expected**2, 1e-6, 0.0, "that is the square of the ratio: take the square roots "
                                 "of both means"),
        (per_joint, 1e-6, 0.0, "that is the RMS error per joint: pool the joints (one mean "
                               "over samples and joints) and divide by the RMS of the true G"),
    ])


@exercise("compute")
def learned_g1_rms(answer, estimator, q_test) -> CheckResult:
    r"""Exercise: the RMS over test configurations of a learned model's :math:`\hat G_1` [N m].

    Joint 1's axis is vertical, so the true :math:`G_1` is zero everywhere; the
    exercise measures how close to zero a network comes without being told.

    Parameters
    ----------
    answer : float or None
    estimator : object with ``gravity(q)``
        The learned model, e.g. ``networks.LearnedModel(gravity_net)``.
    q_test : array_like, shape (N, 7)
        The test configurations [rad].
    """
    G_hat = _gravity_of(estimator, np.asarray(q_test, dtype=float))
    rms = np.sqrt(np.mean(G_hat**2, axis=0))
    result = compare(answer, rms[0], "RMS of the learned G_1 [N m]", rtol=1e-6, atol=1e-12)
    return _with_hint(result, answer, [
        (rms[1], 1e-6, 0.0, "that is joint 2 (column 1): joint 1 is column 0"),
        (np.mean(G_hat[:, 0]), 1e-6, 1e-12, "that is the mean of the learned G_1: square, "
                                             "average, then take the square root"),
        (rms[0] ** 2, 1e-6, 0.0, "that is the mean square: take its square root"),
    ])


@exercise("compute")
def regrouped_mass_residual(answer, q) -> CheckResult:
    r"""Exercise: what is left of link 3's mass column of the stacked gravity regressor
    after its least-squares fit by link 2's four columns, relative to the column's norm.

    The reference is zero up to rounding: link 3's mass sits on joint 3's axis, which
    link 2 carries, so it is regrouped into link 2's parameters.

    Parameters
    ----------
    answer : float or None
    q : array_like, shape (N, 7)
        The configurations the regressor is stacked over [rad].
    """
    from pandalab.learning import least_squares  # the learning layer, on demand

    Y = np.vstack([least_squares.gravity_regressor(x) for x in np.asarray(q, dtype=float)])
    column, link_2 = Y[:, 8], Y[:, 4:8]
    fit = link_2 @ np.linalg.lstsq(link_2, column, rcond=None)[0]
    reference = np.linalg.norm(column - fit) / np.linalg.norm(column)
    result = compare(answer, reference, "relative residual", rtol=0.0, atol=1e-8)
    return _with_hint(result, answer, [
        (1.0, 1e-6, 0.0, "that is the whole column: fit it by link 2's columns, "
                         "Y_stack[:, 4:8], and take the fit away"),
    ])


@exercise("why")
def why_least_squares_wins(answer) -> CheckResult:
    """Exercise: why least squares on :math:`G = Y_g(q)\\theta` beat the chain network.

    ``answer`` is one of ``"a"``, ``"b"``, ``"c"``, ``"d"``; the page states the options.
    """
    options = {
        "a": "Right. The regressor Y_g is built from the Panda's own link frames: the "
             "kinematics are given, G is exactly linear in the 28 masses and first "
             "moments, and the fit only has to average out the labels' small errors. "
             "The chain network must discover the kinematics too, from the same few "
             "hundred samples. The price: with joint springs, which Y_g cannot express, "
             "least squares would lose to the MLP.",
        "b": "No: both were fitted to the same labels, the commanded torques at rest. "
             "The true model only grades the results, afterwards.",
        "c": "No: the chain's candidates include the true potential of any serial chain "
             "of revolute joints, the Panda's among them. It is not too small; it has "
             "more to find out from the data.",
        "d": "No: a model linear in its parameters is only as good as its structure. "
             "Add joint springs (cables, a counterbalance) and G = Y_g theta cannot "
             "express them however much data it gets, while the MLP potential can.",
    }
    return choice(answer, "a", options, "why least squares wins")


# --------------------------------------------------------------------------- #
# Learning the mass matrix
# --------------------------------------------------------------------------- #
@exercise("compute")
def mass_from_probe_pair(answer, q, Delta, Qdd_plus, Qdd_minus) -> CheckResult:
    r"""Exercise: the mass matrix from a symmetric pair of probes,
    :math:`M(\ddot Q_+ - \ddot Q_-) = 2\Delta`, so :math:`M = 2\Delta(\ddot Q_+ - \ddot Q_-)^{-1}`.

    The reference is the true :math:`M(q)` [kg m^2], shape (7, 7), to a relative
    :math:`10^{-6}`: the rest-torque error of a one-sided estimate must cancel.

    Parameters
    ----------
    answer : array_like, shape (7, 7), or None
    q : array_like, shape (7,)
        The rest configuration the probes start from [rad].
    Delta : array_like, shape (7, 7)
        The probes, one per column [N m].
    Qdd_plus, Qdd_minus : array_like, shape (7, 7)
        The accelerations under :math:`+\Delta` and :math:`-\Delta` [rad/s^2].
    """
    Delta, Qp, Qm = (np.asarray(x, dtype=float) for x in (Delta, Qdd_plus, Qdd_minus))
    with PandaModel() as model:
        M = model.mass_matrix(np.asarray(q, dtype=float))
    result = compare(answer, M, "M from the symmetric pair", rtol=1e-6)
    left = 2 * np.linalg.solve(Qp - Qm, Delta)
    return _with_hint(result, answer, [
        (left, 1e-6, 1e-9, "the inverse is on the left: M stands left of the "
                           "accelerations, so multiply by their inverse from the right"),
        (Delta @ np.linalg.inv(Qp), 1e-9, 1e-12,
         "that is the one-sided estimate from Qdd alone: use the difference of the pair"),
        (0.5 * left, 1e-6, 1e-9, "the inverse is on the left, and a factor 2 is missing"),
    ])


@exercise("compute")
def smallest_learned_eigenvalue(answer, estimator, q) -> CheckResult:
    r"""Exercise: the smallest eigenvalue of a learned :math:`\hat M(q)` over configurations
    [kg m^2].

    Parameters
    ----------
    answer : float or None
    estimator : object with ``mass_matrix(q)``
        The learned model, e.g. ``networks.LearnedModel(mass_net=...)``.
    q : array_like, shape (N, 7)
        The configurations [rad].
    """
    M_hat = np.array([estimator.mass_matrix(qi) for qi in np.atleast_2d(q)])
    eig = np.linalg.eigvalsh(M_hat)
    expected = float(eig.min())
    result = compare(answer, expected, "smallest eigenvalue of the learned M",
                     rtol=1e-6, atol=1e-12)
    if not result and _close(answer, eig[:, -1].max(), 1e-6):
        return CheckResult(False, "that is the largest eigenvalue: eigvalsh sorts them in "
                                  "ascending order, take the first of each")
    if not result and _close(answer, np.diagonal(M_hat, axis1=1, axis2=2).min(), 1e-6):
        return CheckResult(False, "that is the smallest diagonal entry, not an eigenvalue")
    value = _scalar(answer)
    if not result and value is not None and value <= 0:
        return CheckResult(False, "M-hat = L L^T + eps I has no eigenvalue <= 0: look for a "
                                  "slip in how you computed the eigenvalues")
    return result


@exercise("compute")
def learned_skew_matrix(answer, estimator, q, dq) -> CheckResult:
    r"""Exercise: :math:`N = \dot{\hat M} - 2\hat C` of a learned mass matrix along a motion.

    .. math:: \dot{\hat M} = \sum_k \frac{\partial \hat M}{\partial q_k}\,\dot q_k

    compared, to a relative :math:`10^{-5}`, with the exact derivative by
    forward-mode differentiation through the network.

    Parameters
    ----------
    answer : array_like, shape (7, 7), or None
    estimator : networks.LearnedModel
        With a ``mass_net``.
    q, dq : array_like, shape (7,)
        Configuration [rad] and velocity [rad/s].
    """
    import torch

    from pandalab.learning import networks

    q, dq = (np.asarray(x, dtype=float) for x in (q, dq))
    with torch.no_grad():
        q_t = torch.as_tensor(q[None], dtype=networks.DTYPE)
        dM = networks.mass_jacobian(estimator.mass_net, q_t)[0].numpy()   # dM_ij/dq_k
    dM_dt, C = dM @ dq, estimator.coriolis(q, dq)
    result = compare(answer, dM_dt - 2 * C, "dM/dt - 2C", rtol=1e-5, atol=1e-7)
    return _with_hint(result, answer, [
        (dM_dt - C, 1e-5, 1e-7, "that is dM/dt - C: the factor 2 on C is missing"),
        (dM_dt, 1e-5, 1e-7, "that is dM/dt alone: subtract 2 C"),
        (-2 * C, 1e-5, 1e-7, "that is -2 C alone: add the finite difference of M along dq"),
    ])


@exercise("why")
def why_one_step_difference_fails(answer) -> CheckResult:
    """Exercise: why three-reading accelerations made the mass matrix useless.

    ``answer`` is one of ``"a"``, ``"b"``, ``"c"``, ``"d"``; the page states the options.
    """
    options = {
        "a": "No: without encoder noise one simulator step from rest gave the "
             "acceleration, and M with it, to about the rest-torque error; the simulator "
             "is not what fails.",
        "b": "Right. The second difference (q_2 - 2 q_1 + q_0) / dt^2 divides the "
             "encoder noise by dt^2 = 1e-6 s^2: its standard deviation, sqrt(6) sigma / "
             "dt^2, is tens of rad/s^2, as large as the accelerations the probes cause. "
             "A longer quadratic fit averages it down as w^(-5/2).",
        "c": "No: the velocity terms come back as the velocity grows during the window, "
             "a bias that rises with the window, roughly as w^2. At three readings it is "
             "at its smallest.",
        "d": "No: the rest-torque error e limited the noise-free one-sided estimate to "
             "about 1e-3, far from an error of more than half.",
    }
    return choice(answer, "b", options, "why three readings fail")


# --------------------------------------------------------------------------- #
# Friction
# --------------------------------------------------------------------------- #
@exercise("compute")
def breakaway_friction(answer, joint: int) -> CheckResult:
    r"""Exercise: a joint's static friction level :math:`\mu_j` [N m] from breakaway steps,
    to 3 %.

    Half the distance between the two torque steps at which the joint breaks away,
    upwards and downwards: the dead zone between them is :math:`2\mu_j` wide.

    Parameters
    ----------
    answer : float or None
    joint : int
        The joint, numbered from 1.
    """
    if not isinstance(joint, int | np.integer) or not 1 <= joint <= robot.N_JOINTS:
        raise ValueError(f"joint must be a joint number from 1 to {robot.N_JOINTS}, "
                         f"got {joint!r}")
    mu = robot.coulomb_friction_levels()[joint - 1]
    result = compare(answer, mu, f"static friction of joint {joint} [N m]", rtol=0.03)
    value = _scalar(answer)
    if result or value is None:
        return result
    if abs(value) < 0.5 * mu:
        return CheckResult(False, "that is much less than the dead zone's half-width: is it "
                                  "its centre (the mean of the two crossings) instead?")
    return result


@exercise("compute")
def two_sided_gravity_label(answer, q) -> CheckResult:
    r"""Exercise: a gravity label from two rests, approached from either side of the band.

    The mean of the two rest torques must match the true :math:`G(q)` [N m],
    shape (7,), within 0.1 N m on every joint: well inside the friction band,
    which a one-sided rest does not reach.

    Parameters
    ----------
    answer : array_like, shape (7,), or None
    q : array_like, shape (7,)
        The configuration the label is for [rad].
    """
    with PandaModel() as model:
        G = model.gravity(np.asarray(q, dtype=float))
    result = compare(answer, G, "two-sided label [N m]", rtol=0, atol=0.1)
    if result:
        worst = float(np.max(np.abs(np.asarray(answer, dtype=float) - G)))
        return CheckResult(True, f"every joint within 0.1 N m of the true G(q) (the worst "
                                 f"off by {worst:.3f} N m), well inside the friction band")
    if not _close(answer, G, 0.0, 1e300):   # wrong, yet numbers of G's shape
        return result
    off = np.abs(np.asarray(answer, dtype=float) - G)
    if np.all(off <= 1.1 * robot.coulomb_friction_levels()):
        worst = int(np.argmax(off))
        return CheckResult(False, f"inside the friction band but not at its centre (joint "
                                  f"{worst + 1} is off by {off[worst]:.2f} N m): average the "
                                  "rest torques of both starts, above and below")
    return result


@exercise("compute")
def interval_loss_of_truth(answer, ds) -> CheckResult:
    r"""Exercise: the interval loss of the true gravity on a friction data set,

    .. math:: \ell = \overline{\max\bigl(0,\ |G - \tau| - b\bigr)^2}

    the mean over samples and joints [N^2 m^2].

    Parameters
    ----------
    answer : float or None
    ds : GravityDataset
        With ``tau``, ``band`` and ``G_true`` (``collect_gravity(..., friction="dry")``).
    """
    G, tau, band = (np.asarray(x, dtype=float) for x in (ds.G_true, ds.tau, ds.band))
    outside = np.maximum(0.0, np.abs(G - tau) - band)
    expected = float(np.mean(outside**2))
    result = compare(answer, expected, "interval loss of the truth", rtol=1e-6, atol=1e-12)
    return _with_hint(result, answer, [
        (0.0, 0.0, 1e-15, "zero is the loss of the labels themselves (G-hat = tau); the "
                          "truth's is the mean of the squared excess over the band"),
        (float(np.mean((G - tau) ** 2)), 1e-6, 0.0,
         "that is the mean squared label error: subtract the band b from |G - tau| and "
         "clip at zero before squaring"),
        (float(np.sum(outside**2)), 1e-6, 0.0, "that is the sum: take the mean over "
                                               "samples and joints"),
        (float(np.mean(outside)), 1e-6, 0.0, "square the excess over the band before "
                                             "averaging"),
    ])


@exercise("why")
def why_two_slopes(answer) -> CheckResult:
    """Exercise: why joint 4's acceleration rose with a different slope for steps up
    and steps down.

    ``answer`` is one of ``"a"``, ``"b"``, ``"c"``, ``"d"``; the page states the options.
    """
    options = {
        "a": "No: the Coulomb torque has the same size mu_4 at every step, so it shifts "
             "where each line crosses zero (the dead zone), not its slope.",
        "b": "Right. Stepping down, the other joints stay stuck: the arm moves as if they "
             "were locked, and joint 4 alone has the inertia M_44. Stepping up, joints 2 "
             "and 6 slide along while the others stick, and joint 4 sees the arm of the "
             "sliding joints S = {2, 4, 6}, [(M_SS)^-1]_44. A stuck joint "
             "is a constraint: Eq. 7 applied to such probes measures the inertia of "
             "another mechanism.",
        "c": "No: at rest the rest torque balances gravity, and over the 29 ms window the "
             "arm moves too little for gravity to change; a constant torque would shift "
             "the line, not tilt it.",
        "d": "No: the sweep reads noise-free encoders, and noise would scatter the points "
             "about one line, not give two lines of different slope.",
    }
    return choice(answer, "b", options, "why two slopes")
