"""Property-based tests: random arrays and floats thrown at the numpy-only public API.

Every call either returns a finite result of the documented shape or raises
ValueError (or the documented error class) naming one of the arguments it was
given; nothing returns NaN or inf. The PyBullet-touching API is fuzzed in a
worker process (tests/test_fuzz_bullet.py), since a bad argument there can kill
the process. Seeded (``derandomize=True``): CI sees the same examples every run.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pandalab import control, kinematics, perception, planning, robot, task, trajectory
from pandalab.errors import IKError, PandalabError, PlanningError
from pandalab.learning import (
    data,
    experiments,
    friction_experiment,
    gravity_experiment,
    least_squares,
    mass_experiment,
)
from pandalab.sim import CameraConfig, CameraImage

N = robot.N_JOINTS
LIMITS = robot.joint_limits()


def fuzz(max_examples: int):
    """Seeded, no deadline (the machine is shared), no example database in the repo."""
    return settings(derandomize=True, max_examples=max_examples, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                           HealthCheck.function_scoped_fixture])


# -- strategies ---------------------------------------------------------------------------
# Every float there is (NaN, +-inf, 1e308, subnormals), values of the size of the
# arguments, and the special values each on their own.
FLOATS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-10.0, 10.0),
    st.sampled_from([np.nan, np.inf, -np.inf, 1e300, -1e300, 1e-300, 0.0, -1.0]),
)
POSITIVE = st.one_of(FLOATS, st.floats(1e-6, 10.0))


def vectors(n: int, elements=FLOATS):
    """Arrays of shape (n,) mostly, sometimes of a wrong shape."""
    shapes = st.one_of(st.just((n,)), st.just((n,)),
                       st.sampled_from([(), (0,), (n - 1,), (n + 1,), (n, 1), (1, n), (2, n)]))
    return shapes.flatmap(lambda shape: arrays(np.float64, shape, elements=elements))


def inside(low, high):
    return st.tuples(*(st.floats(lo, hi) for lo, hi in zip(low, high, strict=True))).map(np.array)


# A configuration: inside the limits half of the time (so that the work is done), or anything.
Q = st.one_of(inside(LIMITS.q_min, LIMITS.q_max), vectors(N))
DQ = st.one_of(inside(-LIMITS.dq_max, LIMITS.dq_max), vectors(N))
POINT = st.one_of(inside([-1, -1, 0.1], [1, 1, 2]), vectors(3))


@st.composite
def poses(draw):
    """A rigid transform (possibly far away) or a random 4x4 (or wrong-shaped) array."""
    if draw(st.booleans()):
        return draw(arrays(np.float64, st.sampled_from([(4, 4), (4, 4), (3, 3), (4,)]),
                           elements=FLOATS))
    T = kinematics.fk(draw(inside(LIMITS.q_min, LIMITS.q_max)))
    T[:3, 3] += draw(st.tuples(FLOATS, FLOATS, FLOATS) | st.just((0.0, 0.0, 0.0)))
    return T


class _ReachedSimulationError(Exception):
    """Raised by the stand-ins of the simulation: validation let the arguments through."""


# -- the property ---------------------------------------------------------------------------
def finite(x) -> bool:
    if isinstance(x, tuple | list):
        return all(finite(v) for v in x)
    return bool(np.all(np.isfinite(np.asarray(x, dtype=float))))


def outcome(call, names: tuple[str, ...], errors=(ValueError,)):
    """``call()``'s result, checked finite, or None if it raised one of ``errors``.

    A ValueError must name one of ``names`` (the arguments it was given); the other
    documented errors (IKError: no solution, PlanningError: no path) say what failed.
    Anything else fails the test.
    """
    try:
        result = call()
    except errors as error:
        # numpy's LinAlgError is a ValueError too, and names nothing: not good enough.
        if isinstance(error, ValueError) and not isinstance(error, PandalabError):
            message = str(error)
            assert any(name in message for name in names), (
                f"ValueError names none of {names}: {message!r}")
        return None
    if isinstance(result, np.ndarray | float | int | tuple | list):
        assert finite(result), f"non-finite result {result!r}"
    return result


# -- kinematics -----------------------------------------------------------------------------
@fuzz(150)
@given(q=Q, dq=DQ, frame=st.sampled_from([*kinematics.FRAMES, "nowhere"]))
def test_kinematics_return_finite_or_name_the_argument(q, dq, frame):
    names = ("q", "dq", "frame")
    T = outcome(lambda: kinematics.fk(q, frame), names)
    assert T is None or T.shape == (4, 4)
    J = outcome(lambda: kinematics.jacobian(q, frame), names)
    assert J is None or J.shape == (6, N)
    dJ = outcome(lambda: kinematics.jacobian_dot(q, dq, frame), names)
    assert dJ is None or dJ.shape == (6, N)
    pair = outcome(lambda: kinematics.jacobian_and_derivative(q, dq, frame), names)
    assert pair is None or [a.shape for a in pair] == [(6, N), (6, N)]
    poses_ = outcome(lambda: kinematics.link_poses(q), names)
    assert poses_ is None or poses_.shape == (10, 4, 4)


@fuzz(60)
@given(T=poses(), q0=st.none() | Q, rng=st.none() | st.integers(-5, 2**32) | st.just("seed"),
       tol=st.none() | POSITIVE, restarts=st.integers(-1, 2) | st.just(1.5))
def test_ik_returns_a_configuration_or_raises(T, q0, rng, tol, restarts):
    kw = {} if tol is None else {"tol_position": tol}
    names = ("T_target", "q0", "rng", "tol_position", "max_restarts")
    q = outcome(lambda: kinematics.ik(T, q0, rng=rng, max_restarts=restarts, **kw), names,
                (ValueError, IKError))
    if q is not None:
        assert q.shape == (N,)
        assert np.all(q >= LIMITS.q_min) and np.all(q <= LIMITS.q_max)  # exact: ik clips


@fuzz(100)
@given(R=arrays(np.float64, st.sampled_from([(3, 3), (3, 3), (4, 4)]), elements=FLOATS),
       quat=vectors(4), T_a=poses(), T_b=poses())
def test_pose_helpers(R, quat, T_a, T_b):
    # rotation_vector refuses anything but a rotation, naming R; a rotation's vector is finite.
    outcome(lambda: kinematics.rotation_vector(R), ("R",))
    outcome(lambda: kinematics.quat_xyzw_to_matrix(quat), ("quat",))
    outcome(lambda: kinematics.check_pose(T_a, "T_a"), ("T_a",))


# -- trajectory -----------------------------------------------------------------------------
@fuzz(40)
@given(path=st.one_of(st.lists(Q, min_size=0, max_size=4),
                      arrays(np.float64, st.sampled_from([(2, 7), (3, 7), (2, 6), (7,)]),
                             elements=FLOATS)),
       scale=POSITIVE, deviation=POSITIVE, t=FLOATS)
def test_time_parameterize(path, scale, deviation, t):
    names = ("path", "scale", "max_deviation")
    traj = outcome(lambda: trajectory.time_parameterize(path, scale=scale,
                                                        max_deviation=deviation), names)
    if traj is None:
        return
    assert np.isfinite(traj.duration) and traj.duration >= 0
    state = outcome(lambda: traj.sample(t), ("t",))
    assert state is None or [x.shape for x in state] == [(N,)] * 3
    many = traj.sample_many(np.linspace(0.0, traj.duration, 5))
    assert finite(many) and many[0].shape == (5, N)


@fuzz(40)
@given(q=Q, T=poses(), n_points=st.none() | st.integers(-1, 30) | st.just(10**9))
def test_cartesian_segment(q, T, n_points):
    path = outcome(lambda: trajectory.cartesian_segment(q, T, n_points=n_points),
                   ("q_start", "T_goal", "n_points"), (ValueError, IKError))
    if path is not None:
        assert path.ndim == 2 and path.shape[1] == N and len(path) >= 2


# -- perception -----------------------------------------------------------------------------
K_GOOD = CameraConfig().intrinsics()
INTRINSICS = st.one_of(st.just(K_GOOD),
                       arrays(np.float64, st.sampled_from([(3, 3), (3, 3), (2, 2)]),
                              elements=FLOATS))
CAMERA = st.one_of(st.just(np.eye(4)), poses())


@fuzz(150)
@given(p=POINT, K=INTRINSICS, T=CAMERA, u=FLOATS, v=FLOATS, depth=POSITIVE)
def test_projection(p, K, T, u, v, depth):
    names = ("p_world", "K", "T_world_camera")
    z = outcome(lambda: perception.project(p, K, T), names)
    assert z is None or z.shape == (3,)
    H = outcome(lambda: perception.project_jacobian(p, K, T), names)
    assert H is None or H.shape == (3, 3)
    back = outcome(lambda: perception.back_project(u, v, depth, K, T),
                   ("(u, v)", "depth", "K", "T_world_camera"))
    assert back is None or back.shape == (3,)


@st.composite
def images(draw):
    h, w = draw(st.integers(1, 6)), draw(st.integers(1, 6))
    rgb = draw(arrays(np.uint8, (h, w, 3)))
    depth = draw(arrays(np.float64, st.sampled_from([(h, w), (h, w), (w + 1, h)]),
                        elements=FLOATS))
    return CameraImage(rgb, depth, np.zeros((h, w), dtype=int), K_GOOD, np.eye(4))


@fuzz(80)
@given(image=images() | st.just("picture"),
       colour=vectors(3, st.floats(-0.5, 1.5) | FLOATS) | vectors(4),
       tolerance=POSITIVE, min_pixels=st.integers(-2, 4) | st.just(2.5),
       nearest_face=st.none() | POSITIVE)
def test_detect(image, colour, tolerance, min_pixels, nearest_face):
    names = ("image", "colour", "tolerance", "min_pixels", "nearest_face")
    found = outcome(lambda: perception.detect(image, colour, tolerance=tolerance,
                                              min_pixels=min_pixels, nearest_face=nearest_face),
                    names)
    if found is not None:
        assert np.isfinite(found.z).all() and found.depth > 0 and found.n_pixels >= 1


# -- planning (numpy part; the collision checker is in test_fuzz_bullet) ----------------------
def _ball(q) -> bool:
    return bool(np.linalg.norm(q - (robot.Q_READY + 0.5)) > 0.4)


@fuzz(120)
@given(q_a=Q, q_b=Q, resolution=POSITIVE)
def test_edge_is_free(q_a, q_b, resolution):
    free = outcome(lambda: planning.edge_is_free(q_a, q_b, _ball, resolution),
                   ("q_a", "q_b", "resolution"))
    assert free is None or isinstance(free, bool)


@fuzz(50)
@given(q_start=Q, q_goal=Q, rng=st.none() | st.integers(-3, 10) | st.just("x"),
       step=POSITIVE, max_iterations=st.integers(-1, 30) | st.just(5.5) | st.just(np.nan),
       resolution=POSITIVE)
def test_rrt_connect(q_start, q_goal, rng, step, max_iterations, resolution):
    names = ("q_start", "q_goal", "rng", "step", "max_iterations", "resolution")
    path = outcome(lambda: planning.rrt_connect(q_start, q_goal, _ball, rng, step=step,
                                                max_iterations=max_iterations,
                                                time_budget_s=0.5, resolution=resolution),
                   names, (ValueError, PlanningError))
    if path is not None:
        assert all(q.shape == (N,) for q in path) and len(path) >= 2
        short = planning.shortcut(path, _ball, rng=0, iterations=5)
        assert finite(short) and planning.path_length(short) <= planning.path_length(path) + 1e-9


@fuzz(60)
@given(path=arrays(np.float64, st.sampled_from([(2, 7), (3, 7), (1, 7), (3, 6)]),
                   elements=FLOATS), iterations=st.integers(-1, 5) | st.just(2.5),
       rng=st.none() | st.integers(-1, 5))
def test_shortcut_and_path_length(path, iterations, rng):
    names = ("path", "iterations", "rng", "resolution")
    length = outcome(lambda: planning.path_length(path), ("path",))
    assert length is None or length >= 0
    outcome(lambda: planning.shortcut(path, lambda q: True, rng=rng, iterations=iterations),
            names)


# -- control (numpy part) ----------------------------------------------------------------------
GAIN = st.one_of(FLOATS, vectors(N, st.floats(0.0, 1e3) | FLOATS),
                 arrays(np.float64, st.sampled_from([(7, 7), (6, 6)]), elements=FLOATS))


@fuzz(120)
@given(K=GAIN)
def test_as_gain(K):
    gain = outcome(lambda: control.as_gain(K, "K_P"), ("K_P",))
    if gain is not None:
        assert gain.shape == (N, N)
        assert np.linalg.eigvalsh(gain).min() > 0      # as_gain accepted it by this same test


@fuzz(120)
@given(q=Q, dq=DQ, q_d=Q, K_P=st.just(control.PD_STIFFNESS) | GAIN)
def test_pd_command(q, dq, q_d, K_P):
    names = ("q", "dq", "q_d", "dq_d", "ddq_d", "K_P")
    tau = outcome(lambda: control.PD(K_P=K_P).command(q, dq, q_d, np.zeros(N), np.zeros(N)),
                  names)
    if tau is not None:
        assert tau.shape == (N,) and np.all(np.abs(tau) <= LIMITS.tau_max)  # exact: clipped


@fuzz(80)
@given(q=Q, dq=DQ, dq_r=DQ, ddq_r=DQ)
def test_point_mass_regressor(q, dq, dq_r, ddq_r):
    names = ("q", "dq", "dq_r", "ddq_r")
    Y = outcome(lambda: control.point_mass_regressor(q, dq, dq_r, ddq_r), names)
    assert Y is None or Y.shape == (N,)
    pair = outcome(lambda: control.point_mass_dynamics(q, dq), names)
    assert pair is None or (pair[0].shape == (N, N) and pair[1].shape == (N,))


# -- learning (numpy part) ---------------------------------------------------------------------
@fuzz(80)
@given(window=arrays(np.float64, st.sampled_from([(5, 7), (3, 2), (2, 7), (5,)]),
                     elements=FLOATS),
       dt=POSITIVE, w=st.integers(-1, 40) | st.just(10**9), sigma=POSITIVE)
def test_acceleration_estimates(window, dt, w, sigma):
    ddq = outcome(lambda: experiments.estimate_acceleration(window, dt), ("q_window", "dt"))
    assert ddq is None or ddq.shape == window.shape[1:]
    std = outcome(lambda: experiments.acceleration_noise_std(w, dt, sigma),
                  ("window", "dt", "sigma"))
    assert std is None or std >= 0


@fuzz(80)
@given(tau=vectors(N), scale=POSITIVE,
       Delta=arrays(np.float64, st.sampled_from([(7, 7), (7, 6)]), elements=FLOATS),
       Qdd=arrays(np.float64, st.sampled_from([(7, 7), (6, 7)]), elements=FLOATS))
def test_probe_design(tau, scale, Delta, Qdd):
    T = outcome(lambda: experiments.probe_torques(tau, scale), ("tau_rest", "probe_scale"))
    assert T is None or T.shape == (N, N)
    M = outcome(lambda: experiments.mass_from_probes(Delta, Qdd), ("Delta", "Qdd"))
    assert M is None or M.shape == (N, N)


@fuzz(60)
@given(q=st.one_of(Q, arrays(np.float64, st.sampled_from([(3, 7), (3, 6)]), elements=FLOATS)),
       n=st.integers(-1, 3), margin=POSITIVE, rng=st.integers(-1, 3) | st.just("r"))
def test_gravity_regressor_and_targets(q, n, margin, rng):
    Y = outcome(lambda: least_squares.gravity_regressor(q), ("q",))
    assert Y is None or Y.shape[-2] == N
    targets = outcome(lambda: experiments.sample_targets(n, rng, margin),
                      ("n", "rng", "margin"))
    if targets is not None:
        assert targets.shape == (n, N)
        assert np.all(targets >= LIMITS.q_min) and np.all(targets <= LIMITS.q_max)


@fuzz(60)
@given(q=arrays(np.float64, st.sampled_from([(3, 7), (3, 6), (0, 7), (7,)]), elements=FLOATS),
       tau=arrays(np.float64, st.sampled_from([(3, 7), (2, 7)]), elements=FLOATS))
def test_datasets_validate_their_arrays(q, tau):
    outcome(lambda: data.GravityDataset(q, tau), ("q", "tau"))
    M = np.broadcast_to(np.eye(N), (len(tau), N, N))
    outcome(lambda: data.MassDataset(q, M), ("q", "M"))


# Arguments that must be refused before any simulation runs: the simulation is replaced by
# a stand-in that raises _ReachedSimulationError, so a value let through fails the test at once.
BAD_EXPERIMENT_ARGUMENTS = st.one_of(
    st.fixed_dictionaries({"n": st.sampled_from([0, -1, 1.5, np.nan, "3", None, True])}),
    st.fixed_dictionaries({"seed": st.sampled_from([-1, 1.5, "a", None, np.nan])}),
    st.fixed_dictionaries({"friction": st.sampled_from(["sticky", 3, "DRY"])}),
    st.fixed_dictionaries({"joint_noise_std": FLOATS.filter(lambda x: not 0 <= x <= 1)}),
    st.fixed_dictionaries({"velocity_noise_std": FLOATS.filter(lambda x: not 0 <= x <= 10)}),
    st.fixed_dictionaries({"compensation": st.sampled_from(["x", None, 1])}),
    st.fixed_dictionaries({"mu": vectors(N).filter(lambda m: m.shape != (N,)
                                                   or not np.all(np.isfinite(m) & (m >= 0)))}),
    st.fixed_dictionaries({"gains": st.sampled_from(["stiff", None, 1.0])}),
    st.fixed_dictionaries({"rest_tol": FLOATS.filter(lambda x: not 0 < x <= 1)}),
    st.fixed_dictionaries({"hold": st.sampled_from([0, -3, 2.5, 10**9])}),
    st.fixed_dictionaries({"max_steps": st.sampled_from([0, -3, 2.5, 10**9])}),
    st.fixed_dictionaries({"margin": FLOATS.filter(lambda x: not 0 <= x <= 0.5)}),
)
BAD_MASS_ARGUMENTS = st.one_of(
    st.fixed_dictionaries({"window": st.sampled_from([2, 0, 3.5, 10**9])}),
    st.fixed_dictionaries({"probes": st.sampled_from(["both", None])}),
    st.fixed_dictionaries({"probe_scale": FLOATS.filter(lambda x: not 0 < x <= 5)}),
    st.fixed_dictionaries({"method": st.sampled_from(["finite", None])}),
    st.fixed_dictionaries({"compensation": st.sampled_from(["two_sided", "x"])}),
)


@pytest.fixture
def no_simulation(monkeypatch):
    def reached(*args, **kwargs):
        raise _ReachedSimulationError
    for experiment in (gravity_experiment, mass_experiment, friction_experiment):
        monkeypatch.setattr(experiment, "_run_all", reached)
    monkeypatch.setattr(task, "_PickAndPlace", reached)


@fuzz(150)
@given(kwargs=BAD_EXPERIMENT_ARGUMENTS)
def test_collect_gravity_refuses_bad_arguments_before_simulating(no_simulation, kwargs):
    args = {"n": 2, **kwargs}
    with pytest.raises(ValueError) as error:
        experiments.collect_gravity(args.pop("n"), progress=False, **args)
    assert next(iter(kwargs)) in str(error.value)


@fuzz(150)
@given(kwargs=BAD_EXPERIMENT_ARGUMENTS | BAD_MASS_ARGUMENTS)
def test_collect_mass_refuses_bad_arguments_before_simulating(no_simulation, kwargs):
    args = {"n": 1, **kwargs}
    with pytest.raises(ValueError) as error:
        experiments.collect_mass(args.pop("n"), progress=False, **args)
    name = next(iter(kwargs))
    assert ("n_configs" if name == "n" else name) in str(error.value)


@pytest.mark.parametrize(("kwargs", "name"), [
    (dict(windows=[2]), "window"), (dict(windows=5), "windows"), (dict(windows=[]), "windows"),
    (dict(windows=[5], sigma=np.nan), "sigma"), (dict(windows=[5], n_configs=0), "n_configs"),
    (dict(windows=[5], seed=-1), "seed"), (dict(windows=[5], probes="x"), "probes"),
])
def test_window_tradeoff_refuses_bad_arguments_before_simulating(no_simulation, kwargs, name):
    with pytest.raises(ValueError, match=name):
        experiments.window_tradeoff(progress=False, **kwargs)


@pytest.mark.parametrize(("kwargs", "name"), [
    (dict(n_configs=0), "n_configs"), (dict(seed="a"), "seed"), (dict(friction="x"), "friction"),
    (dict(torque_max=np.inf), "torque_max"), (dict(iterations=0), "iterations"),
    (dict(iterations=10**6), "iterations"), (dict(steps=1), "steps"),
    (dict(joint_noise_std=-1.0), "joint_noise_std"),
])
def test_estimate_static_friction_refuses_bad_arguments_before_simulating(no_simulation, kwargs,
                                                                          name):
    with pytest.raises(ValueError, match=name):
        experiments.estimate_static_friction(progress=False, **kwargs)


# -- task: argument validation only (no simulation runs) ---------------------------------------
BAD_TASK_ARGUMENTS = st.one_of(
    st.fixed_dictionaries({"object_xy": vectors(2).filter(
        lambda xy: xy.shape != (2,) or not (0.4 <= xy[0] <= 0.6 and -0.3 <= xy[1] <= -0.1))}),
    st.fixed_dictionaries({"object_mass": FLOATS.filter(lambda m: not 0 < m <= 10)}),
    st.fixed_dictionaries({"seed": st.sampled_from([-1, 1.5, "a", None, True])}),
    st.fixed_dictionaries({"model": st.sampled_from(["perfect", None, 1])}),
    st.fixed_dictionaries({"friction": st.sampled_from(["viscous", None])}),
    st.fixed_dictionaries({"joint_noise_std": FLOATS.filter(lambda x: not 0 <= x <= 0.01)}),
    st.fixed_dictionaries({"depth_noise_std": FLOATS.filter(lambda x: not 0 <= x <= 0.05)}),
    st.fixed_dictionaries({"rgb_noise_std": FLOATS.filter(lambda x: not 0 <= x <= 50)}),
    st.fixed_dictionaries({"speed": FLOATS.filter(lambda x: not 0 < x <= 1)}),
    st.fixed_dictionaries({"adaptation_gain": FLOATS.filter(lambda x: not 0 < x <= 1e4)}),
    st.fixed_dictionaries({"rated_payload": FLOATS.filter(lambda x: not 0 < x <= 3)}),
    st.fixed_dictionaries({"object_friction": FLOATS.filter(lambda x: not 0 < x <= 10)}),
    st.fixed_dictionaries({"planning_attempts": st.sampled_from([0, 21, 2.0, True, "3"])}),
    st.fixed_dictionaries({"colour": st.just("red")}),
)


@fuzz(150)
@given(kwargs=BAD_TASK_ARGUMENTS)
def test_pick_and_place_refuses_bad_arguments_before_simulating(no_simulation, kwargs):
    args = {"object_xy": (0.5, -0.2), "object_mass": 1.0, **kwargs}
    with pytest.raises(ValueError) as error:
        task.pick_and_place(**args)
    assert next(iter(kwargs)) in str(error.value)


@pytest.mark.parametrize("option", ["adaptive", "friction_compensation", "gui"])
def test_pick_and_place_refuses_non_bool_flags(no_simulation, option):
    with pytest.raises(ValueError, match=option):
        task.pick_and_place((0.5, -0.2), 1.0, **{option: "no"})


def test_pick_and_place_refuses_a_progress_that_is_not_callable(no_simulation):
    with pytest.raises(ValueError, match="progress"):
        task.pick_and_place((0.5, -0.2), 1.0, progress="bar")
