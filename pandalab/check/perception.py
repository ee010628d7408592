"""Checkers for the exercises of the Perception and Planning part.

Grouped by chapter: the joint Kalman filter, the camera and the landmark filter,
kinematics and inverse kinematics, planning and trajectories. Each computes its
reference from the library (or, for a ``"why"`` exercise, knows the right option)
and explains a wrong answer.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from pandalab import collision, kinematics, perception, planning, robot
from pandalab.check._results import CheckResult, choice, compare, exercise
from pandalab.estimation import JointFilter

__all__ = [
    "bias_floor_std",
    "branch_meeting",
    "camera_projection",
    "configuration_is_free",
    "ellipsoid_quantile",
    "finite_difference_noise",
    "grasp_position",
    "ik_family",
    "jacobian_column",
    "joint_path_length",
    "joint_process_noise",
    "landmark_error_floor",
    "manipulability",
    "min_jerk_duration",
    "nis_diagnosis",
    "overconfidence_fix",
    "pixel_chromaticity",
    "rrt_connect_checks",
]

N = robot.N_JOINTS


def _as_array(answer) -> np.ndarray | None:
    """The answer as a float array, or None when it is not numeric."""
    try:
        return np.asarray(answer, dtype=float)
    except (TypeError, ValueError):
        return None


def _slip(answer, candidates, rtol: float = 1e-6, atol: float = 1e-12) -> str | None:
    """The hint of the first ``(value, hint)`` in ``candidates`` that ``answer`` matches."""
    arr = _as_array(answer)
    if answer is None or arr is None:
        return None
    for value, hint in candidates:
        value = np.asarray(value, dtype=float)
        if arr.shape == value.shape and np.allclose(arr, value, rtol=rtol, atol=atol):
            return hint
    return None


def _compare_with_hints(answer, expected, name: str, candidates, rtol: float = 1e-6,
                        atol: float = 1e-12) -> CheckResult:
    """:func:`compare`, after naming any slip of ``candidates`` that the answer shows."""
    result = compare(answer, expected, name, rtol=rtol, atol=atol)
    if result:
        return result
    hint = _slip(answer, candidates, rtol=rtol, atol=atol)
    return CheckResult(False, f"{name}: {hint}") if hint else result


# ------------------------------------------------------ Kalman filtering the joints

@exercise("compute")
def finite_difference_noise(answer, sigma: float, dt: float) -> CheckResult:
    r"""Exercise: the standard deviation [rad/s] of the one-step finite difference
    :math:`(z_{k+1} - z_k)/\Delta t` of readings with independent noise of standard
    deviation ``sigma`` [rad], ``dt`` [s] apart: :math:`\sqrt 2\,\sigma/\Delta t`."""
    expected = np.sqrt(2.0) * sigma / dt
    return _compare_with_hints(answer, expected, "finite-difference noise std", [
        (sigma / dt, "that is one reading's noise over Δt; the difference of two "
                     "independent readings has the variance σ² + σ² = 2σ²"),
        (2 * sigma / dt, "standard deviations do not add, variances do: "
                         "the difference has the variance 2σ², so its std is √2 σ"),
        (np.sqrt(2.0) * sigma, "that is the std of the difference z_{k+1} - z_k; "
                               "the velocity divides it by Δt"),
        (2 * sigma**2 / dt**2, "that is the variance; the standard deviation is its root"),
    ], rtol=1e-3)


@exercise("compute")
def joint_process_noise(answer, dt: float, sigma_acc: float) -> CheckResult:
    r"""Exercise: the process noise :math:`Q = B B^\top \sigma_a^2` of one joint's
    state :math:`[q, \dot q]`, with :math:`B = [\Delta t^2, \Delta t]^\top` (the
    semi-implicit Euler step of the chapter), a 2x2 matrix."""
    full = JointFilter(dt, 1e-3, sigma_acc=sigma_acc).kf.Q
    expected = full[np.ix_([0, N], [0, N])]
    B_exact = np.array([[dt**2 / 2], [dt]])
    B = np.array([[dt**2], [dt]])
    return _compare_with_hints(answer, expected, "Q of one joint", [
        (B_exact @ B_exact.T * sigma_acc**2,
         "that B has the exact integral's Δt²/2; the chapter's B follows the simulator's "
         "semi-implicit Euler step, q_{k+1} = q_k + Δt q̇_{k+1}, which puts Δt² in it"),
        (B @ B.T * sigma_acc, "σ_a is a standard deviation: it enters Q squared"),
        (B @ B.T, "the acceleration noise's variance σ_a² is missing"),
    ], rtol=1e-9, atol=0.0)


@exercise("why")
def nis_diagnosis(answer) -> CheckResult:
    """Exercise: a joint filter's normalised innovation squared averages far above its
    expected value (the number of readings, 7): which is the cause?"""
    options = {
        "a": "Q too small makes the filter trust its prediction more than it deserves: "
             "P, and with it S = HPHᵀ + R, claims the prediction is better than it is, "
             "so the real innovations (driven by what the model misses) are large "
             "against S and yᵀS⁻¹y runs high. Raise σ_a until the NIS mean comes "
             "down to 7.",
        "b": "A too large R makes S too large: the innovations look small against it, "
             "and the NIS falls below its mean of 7, not above.",
        "c": "A too large Q inflates P and S: the filter expects large innovations, and "
             "the NIS falls below 7 (while the estimate passes on more of the readings' "
             "noise).",
        "d": "Each step's NIS is chi-squared with 7 degrees of freedom, mean 7, however "
             "long the log: more steps only make the mean more precise, they do not "
             "raise it.",
    }
    return choice(answer, "a", options, "the cause of a high NIS")


# --------------------------------------------------------------- finding the object

@exercise("compute")
def camera_projection(answer, p_world, K, q) -> CheckResult:
    r"""Exercise: the pixel and depth :math:`(u, v, \text{depth})` of the world point
    ``p_world`` [m] in the camera with intrinsics ``K`` on the hand at the joint
    angles ``q``, :math:`T_{WC}` = ``kinematics.fk(q, "camera")``."""
    p_world = np.asarray(p_world, dtype=float)
    K = np.asarray(K, dtype=float)
    T = kinematics.fk(q, "camera")
    expected = perception.project(p_world, K, T)
    R, t = T[:3, :3], T[:3, 3]

    def pixel(p):
        return np.array([K[0, 0] * p[0] / p[2] + K[0, 2], K[1, 1] * p[1] / p[2] + K[1, 2],
                         p[2]])

    p_cam = R.T @ (p_world - t)
    candidates = [
        (pixel(R @ p_world + t), "you moved the point with T_WC itself; a world point in "
                                 "the camera frame is T_WC⁻¹ p, i.e. Rᵀ(p − t)"),
        (pixel(R @ (p_world - t)), "the rotation must be transposed: p_C = Rᵀ(p − t)"),
        (expected[[1, 0, 2]], "u and v are swapped: u runs along the columns (x, f_x, "
                              "c_x), v along the rows (y, f_y, c_y)"),
        ([*expected[:2], np.linalg.norm(p_cam)], "depth is the camera-frame z of the "
                                                 "point, not its distance from the camera"),
    ]
    if expected[2] > 0:
        candidates.append(([*(p_cam[:2] / p_cam[2]), p_cam[2]],
                           "u, v are in pixels: multiply x/z and y/z by the focal lengths "
                           "and add the principal point"))
    return _compare_with_hints(answer, expected, "(u, v, depth)", candidates, rtol=1e-6,
                               atol=1e-9)


@exercise("compute")
def pixel_chromaticity(answer, rgb) -> CheckResult:
    r"""Exercise: the chromaticity :math:`\mathrm{rgb}/(r + g + b)` of one pixel's
    colour ``rgb`` (three numbers, 0 to 255)."""
    rgb = np.asarray(rgb, dtype=float)
    expected = perception.chromaticity(rgb)
    return _compare_with_hints(answer, expected, "chromaticity", [
        (rgb / 255.0, "dividing by 255 only rescales the colour; divide by the pixel's "
                      "brightness r + g + b, so that shading cancels"),
        (rgb / rgb.max(), "divide by the sum r + g + b, not by the largest channel"),
        (rgb / np.linalg.norm(rgb), "divide by the sum r + g + b, not by the Euclidean norm"),
    ], rtol=1e-6, atol=1e-9)


@exercise("why")
def landmark_error_floor(answer) -> CheckResult:
    """Exercise: why the landmark filter's own standard deviation falls with every
    detection while its error stays at a few millimetres from the first detections on."""
    options = {
        "a": "Independent noise, however large, does average out, as 1/√n: that is "
             "exactly what the filter's falling standard deviation shows. The 1 cm depth "
             "noise cannot be what stops the error.",
        "b": "Part of every detection's error is shared by all the views: from an oblique "
             "view the centroid includes some of the box's sides, and the camera's pose "
             "carries the joint filter's small error. The filter models each detection's "
             "error as independent noise (its R), so P shrinks with every update, while "
             "the shared part, a bias, does not average away.",
        "c": "The linearisation is not the problem: the Jacobian of h is tested against "
             "finite differences, and the estimate is within millimetres of the truth "
             "from the first detection on, where the EKF's linear model of h is very "
             "accurate.",
        "d": "With Q = 0 the estimate is the weighted average of every detection so far, "
             "which is right for a box that does not move: the gain falls because each "
             "new detection is one among n. The error stalls because that average itself "
             "is biased.",
    }
    return choice(answer, "b", options, "why the error does not fall")


@exercise("compute")
def ellipsoid_quantile(answer, dof: int = 3, level: float = 0.95) -> CheckResult:
    r"""Exercise: the threshold :math:`c` of the ``level`` ellipsoid
    :math:`e^\top P^{-1} e \le c` of a ``dof``-dimensional Gaussian estimate: the
    ``level`` quantile of :math:`\chi^2(\text{dof})`."""
    expected = float(stats.chi2.ppf(level, dof))
    return _compare_with_hints(answer, expected, "ellipsoid threshold", [
        (stats.norm.ppf(0.5 + level / 2) ** 2, "that is the one-dimensional threshold "
         "(±1.96 σ squared); in 3-D the squared distance e'P⁻¹e sums three squared "
         "standard normals, a chi-square with 3 degrees of freedom"),
        (dof * stats.norm.ppf(0.5 + level / 2) ** 2, "a box of ±1.96 σ per axis is not the "
         "ellipsoid: take the chi-square quantile of the sum, stats.chi2.ppf(level, dof)"),
        (float(stats.chi2.ppf(1 - level, dof)), "that quantile leaves 95 % above it; "
         "the ellipsoid holds the estimate with probability level: chi2.ppf(level, dof)"),
        (np.sqrt(expected), "that is the threshold's square root, a distance in "
                            "standard deviations; the threshold bounds e'P⁻¹e, a square"),
    ], rtol=1e-3, atol=0.0)


@exercise("compute")
def bias_floor_std(answer, sigma_bias_pixel: float, depth: float, fx: float) -> CheckResult:
    r"""Exercise: the standard deviation [m] of the object's estimate across the optical
    axis that no number of views near one another can go below, when every detection
    shares a centroid error of standard deviation ``sigma_bias_pixel`` [px], at
    ``depth`` [m] with focal length ``fx`` [px]: :math:`\sigma_b z / f_x`."""
    expected = sigma_bias_pixel * depth / fx
    return _compare_with_hints(answer, expected, "floor's standard deviation", [
        (sigma_bias_pixel * fx / depth, "a pixel at depth z spans z/f_x metres, not "
                                        "f_x/z: multiply by the depth, divide by f_x"),
        (sigma_bias_pixel / fx, "that is the angle [rad]; times the depth it is a "
                                "distance [m]"),
        (expected / np.sqrt(20), "dividing by √n is what a shared error does not allow: "
                                 "it is the same in every detection, so it does not "
                                 "average away"),
    ], rtol=1e-6, atol=1e-12)


@exercise("why")
def overconfidence_fix(answer) -> CheckResult:
    """Exercise: the landmark filter's 95 % ellipsoid holds the truth in far fewer than
    95 % of the runs after 20 detections, and its error stays at a few millimetres:
    which change makes its covariance mean what it says?"""
    options = {
        "a": "A larger R makes every detection count for less, but they still count as "
             "independent: P still shrinks as 1/n, only from higher up. After enough "
             "detections the ellipsoid is again smaller than the error that does not "
             "average away, and the runs fall outside again.",
        "b": "The error that every detection shares is a quantity of its own: as a state "
             "b beside p, with z = h(p) + b + w, the filter knows that n detections "
             "cannot tell p from b better than the views differ, so P stops shrinking "
             "near the bias's size, as the error does, and the ellipsoid covers it.",
        "c": "Q > 0 would say the box moves: P would grow between detections whether or "
             "not anything is shared, and the filter would forget old detections, which "
             "for a box at rest are as good as new ones.",
        "d": "More detections make it worse: P keeps shrinking as 1/n while the error "
             "stays where the shared part puts it, so the coverage falls further.",
    }
    return choice(answer, "b", options, "what makes the covariance honest")


# ------------------------------------------------------- kinematics and inverse kinematics

def _mdh_product(rows, theta) -> np.ndarray:
    """Product of MDH steps for ``(a, alpha, d)`` rows and joint angles ``theta``."""
    T = np.eye(4)
    for (a, alpha, d), th in zip(rows, theta, strict=True):
        T = T @ kinematics.mdh_transform(a, alpha, d, th)
    return T


@exercise("compute")
def grasp_position(answer, q) -> CheckResult:
    r"""Exercise: the grasp point's world position [m] at ``q``, from the product of the
    ten transforms of ``kinematics.MDH_TABLE`` (rows ``(a, d, alpha, offset)``,
    :math:`\theta_i = q_i + \text{offset}_i`, and ``mdh_transform(a, alpha, d, theta)``)."""
    q = np.asarray(q, dtype=float)
    expected = kinematics.fk(q)[:3, 3]
    a, d, alpha, offset = kinematics.MDH_TABLE.T
    theta = np.r_[q, np.zeros(len(a) - N)] + offset
    rows = np.stack([a, alpha, d], axis=1)
    hand = _mdh_product(rows[:-1], theta[:-1])     # the flange's origin too: same point
    return _compare_with_hints(answer, expected, "grasp position", [
        (_mdh_product(np.stack([a, d, alpha], axis=1), theta)[:3, 3],
         "the arguments are in the table's order; mdh_transform takes (a, alpha, d, theta)"),
        (hand[:3, 3], "that is the origin of the flange and the hand: the last row, the "
                      "grasp point further along the hand's z, is missing"),
    ], rtol=1e-9, atol=1e-12)


@exercise("compute")
def jacobian_column(answer, q, joint: int) -> CheckResult:
    r"""Exercise: the linear part :math:`z_i \times (p - o_i)` [m/rad] of the Jacobian's
    column of ``joint`` (1 to 7) at ``q``, with :math:`p` the grasp point."""
    q = np.asarray(q, dtype=float)
    if not isinstance(joint, int | np.integer) or not 1 <= joint <= N:
        raise ValueError(f"joint must be a joint number from 1 to {N}, got {joint!r}")
    expected = kinematics.jacobian(q)[:3, joint - 1]
    frames = kinematics.link_poses(q)
    z, p = frames[joint - 1, :3, 2], frames[-1, :3, 3]
    candidates = [
        (-expected, "it has the opposite sign: the order is z_i × (p - o_i); swapping the "
                    "factors, or writing o_i - p, flips it"),
        (np.cross(z, p), "the lever arm is p - o_i, from the joint's axis to the point, "
                         "not p itself"),
        (z, "that is the angular part, z_i; the linear part is z_i × (p - o_i)"),
    ]
    if joint < N:
        z_next, o_next = frames[joint, :3, 2], frames[joint, :3, 3]
        candidates.append((np.cross(z_next, p - o_next),
                           f"that is joint {joint + 1}'s column: link_poses(q)[k] is the "
                           f"pose of frame k + 1, so joint {joint} is "
                           f"link_poses(q)[{joint - 1}]"))
    return _compare_with_hints(answer, expected, f"J_v column of joint {joint}", candidates,
                               rtol=1e-9, atol=1e-12)


@exercise("compute")
def manipulability(answer, q) -> CheckResult:
    r"""Exercise: the manipulability :math:`w = \sqrt{\det(J J^\top)}` of the full
    :math:`6 \times 7` Jacobian at ``q``."""
    J = kinematics.jacobian(q)
    expected = float(np.prod(np.linalg.svd(J, compute_uv=False)))
    J_p = J[:3]
    return _compare_with_hints(answer, expected, "manipulability", [
        (expected**2, "that is det(J Jᵀ) = w²: take its square root"),
        (np.sqrt(np.linalg.det(J_p @ J_p.T)), "that uses the three linear rows only; "
                                               "w here is of the full 6 × 7 Jacobian"),
    ], rtol=1e-9, atol=1e-15)


@exercise("why")
def ik_family(answer) -> CheckResult:
    """Exercise: why a grasp pose in the Panda's workspace has a one-parameter family of
    joint solutions (the self-motion), where a six-joint arm has finitely many."""
    options = {
        "a": "Seven unknowns, six equations: the solutions of fk(q) = T form a set of "
             "7 - 6 = 1 dimension, a curve in joint space. At each of its points the "
             "curve's tangent is the null space of J (J n = 0), which is what the "
             "self-motion follows; a six-joint arm has no such direction at a regular "
             "configuration.",
        "b": "The tolerance is not the reason: every member holds the pose to within "
             "the solver's 1e-5 m and 1e-4 rad, while the elbow sweeps tens of "
             "centimetres along the family.",
        "c": "Joint limits only remove solutions, they never add any. Elbow-up and "
             "elbow-down branches are the finite set a six-joint arm has; the family "
             "here is continuous.",
        "d": "The pose fixes the hand's whole orientation, including the rotation about "
             "its z axis: pose_error has three rotation rows, and every member of the "
             "family holds all three.",
    }
    return choice(answer, "a", options, "why there is a family of solutions")


@exercise("why")
def branch_meeting(answer) -> CheckResult:
    """Exercise: near the points where two closed-form branches meet, with a vertical
    tangent in the sweep over q7, a tiny change of q7 swings q1 and the elbow far. Why?"""
    options = {
        "a": "For a fixed q7 the two arm planes are where the cone that axis 5 sweeps "
             "about SW cuts the plane through W perpendicular to axis 6. Towards the "
             "meeting point the cone comes to touch that plane and the two planes close "
             "in, their angle shrinking like the square root of the distance in q7: a "
             "vertical tangent. Along the self-motion the arm passes smoothly from one "
             "branch to the other while q7 stops and turns back (the null-space "
             "direction has n_7 = 0 there), so a tiny step in q7 is a large step along "
             "the family. The Jacobian need not lose rank there.",
        "b": "The stretched arm is where the two elbow solutions q4 = phi +- beta meet "
             "(beta = pi), not two arm planes; the points in the sweep are at bent "
             "elbows, and J keeps its rank there.",
        "c": "The sampling decides which solutions kinematics.ik sees, not how the "
             "solutions depend on q7: ik_branches is exact at every q7, and the curves "
             "turn back in it as well.",
        "d": "The curves turn back well inside joint 7's range; its limits cut the "
             "curves off, they do not bend them.",
    }
    return choice(answer, "a", options, "why q7 is a poor coordinate there")


# ------------------------------------------------------------- RRT and trajectories

@exercise("compute")
def joint_path_length(answer, path) -> CheckResult:
    r"""Exercise: the joint-space length :math:`\sum_k \|q_{k+1} - q_k\|` [rad] of a
    path of configurations."""
    Q = np.asarray(path, dtype=float)
    expected = planning.path_length(Q)
    steps = np.diff(Q, axis=0)
    return _compare_with_hints(answer, expected, "path length", [
        (np.linalg.norm(Q[-1] - Q[0]), "that is the straight distance from the first "
                                       "waypoint to the last; the path goes through the "
                                       "middle one"),
        (np.sum(steps**2), "that sums squared lengths: take the norm of each edge, "
                           "then add"),
        (np.sqrt(np.sum(steps**2)), "that is the norm of all the edges stacked; add the "
                                    "edges' norms instead"),
        (np.abs(steps).sum(), "that adds the joints' absolute changes (an L1 length); "
                              "the book measures each edge by its Euclidean norm"),
    ])


@exercise("compute")
def min_jerk_duration(answer, distance: float, v_max: float) -> CheckResult:
    r"""Exercise: the shortest duration [s] of a rest-to-rest minimum-jerk move over
    ``distance`` [rad] whose peak velocity :math:`1.875\,d/T` stays within ``v_max``
    [rad/s]."""
    expected = 1.875 * distance / v_max
    return _compare_with_hints(answer, expected, "minimum duration", [
        (distance / v_max, "that is a move at constant speed; the minimum-jerk move "
                           "peaks at 1.875 times its average speed"),
        (v_max / (1.875 * distance), "that is 1/T: solve 1.875 d / T = v for T"),
        (1.5 * distance / v_max, "1.5 d / T is the peak of a cubic time law; the "
                                 "minimum-jerk quintic peaks at 1.875 d / T"),
    ])


@exercise("compute")
def configuration_is_free(answer, q, wall_centre, wall_size,
                          margin: float = collision.DEFAULT_MARGIN) -> CheckResult:
    """Exercise: whether the configuration ``q`` is free (``True`` or ``False``) in the
    scene of the planning chapter: the table and one box (``wall_centre``,
    ``wall_size`` [m]), at a clearance of ``margin`` [m]."""
    with collision.CollisionChecker(margin=margin) as checker:
        checker.add_box(wall_centre, wall_size)
        expected = bool(checker.is_free(q))
        clearance = checker.distance(q)
    if answer is None:
        return CheckResult.no_answer("replace None with True or False")
    if not isinstance(answer, bool | np.bool_):
        return CheckResult(False, f"answer with True or False, got {answer!r}")
    if bool(answer) == expected:
        return CheckResult(True, f"q is {'free' if expected else 'in collision'}: its "
                                 f"smallest clearance is {1e3 * clearance:.1f} mm")
    if expected:
        return CheckResult(False, "q is free: the grasp point is the point between the "
                                  "fingertips, not a part of the robot. Where are the "
                                  f"fingers? (smallest clearance {1e3 * clearance:.1f} mm, "
                                  f"margin {1e3 * margin:.0f} mm)")
    return CheckResult(False, f"q is in collision: some part of the arm comes within "
                              f"{1e3 * clearance:.1f} mm of the scene, inside the "
                              f"{1e3 * margin:.0f} mm margin")


@exercise("why")
def rrt_connect_checks(answer) -> CheckResult:
    """Exercise: why RRT-Connect finds a path around the wall with fewer collision checks
    than RRT spends."""
    options = {
        "a": "Both planners check their edges at the same resolution "
             "(planning.DEFAULT_RESOLUTION), and one check costs the same in both.",
        "b": "RRT's goal bias aims at the goal, behind the wall, so those steps hit it, "
             "and its one tree has to find the gap over the wall by chance. RRT-Connect's "
             "two trees only have to meet: each CONNECT heads for the other tree's newest "
             "node and walks the whole way at once when the line is clear.",
        "c": "Both planners had the same budget, 20 000 iterations and 30 000 collision "
             "checks: RRT ran out of it on most seeds, RRT-Connect used a fifth or less.",
        "d": "The checks are spent on the search, most of them on edges that are rejected "
             "or never become part of the path; and RRT-Connect's paths are not the "
             "shorter ones.",
    }
    return choice(answer, "b", options, "why RRT-Connect needs fewer checks")
