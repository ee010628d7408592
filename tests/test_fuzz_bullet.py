"""Property-based tests of the PyBullet-touching API, run in a worker process.

PyBullet can segfault on a bad argument (FIELD-NOTES: numpy arrays or NaN in some
calls), which would take pytest down with it. So every call here runs in a worker
process (a small driver fed pickled snippets over a pipe); the test process sees
it return, raise or die, and a death fails the test with the input that caused it.
The property is that of tests/test_fuzz_api.py: a finite result or a ValueError
(or the documented error) naming an argument, and the process survives.
"""

from __future__ import annotations

import os
import pickle
import resource
import select
import struct
import subprocess
import sys

import pytest
from hypothesis import given
from hypothesis import strategies as st
from test_fuzz_api import CAMERA, DQ, FLOATS, INTRINSICS, POINT, POSITIVE, Q, fuzz, vectors

from pandalab import robot

N = robot.N_JOINTS

# The worker: reads (code, variables) pickles from stdin, runs the code, and writes back
# what happened. PyBullet prints to fd 1, so the replies go through a copy of it.
DRIVER = r"""
import os, pickle, struct, sys, warnings
replies = os.fdopen(os.dup(1), "wb")
os.dup2(2, 1)
warnings.simplefilter("ignore")
import numpy as np
from pandalab import control, robot
from pandalab.dynamics import PandaModel
from pandalab.estimation import JointFilter, LandmarkFilter
from pandalab.perception import Detection
from pandalab.collision import CollisionChecker
from pandalab.sim import CameraConfig, PandaSim

_kept = {}
def kept(cls):
    # One long-lived instance per class: the calls below reuse it.
    if cls.__name__ not in _kept:
        _kept[cls.__name__] = cls()
    return _kept[cls.__name__]

def finite(x):
    if isinstance(x, (tuple, list)):
        return all(finite(v) for v in x)
    if isinstance(x, (np.ndarray, float, int, np.floating)):
        return bool(np.all(np.isfinite(np.asarray(x, dtype=float))))
    return True

stdin = sys.stdin.buffer
while True:
    header = stdin.read(4)
    if len(header) < 4:
        break
    code, variables = pickle.loads(stdin.read(struct.unpack("!I", header)[0]))
    space = dict(globals(), **variables)
    try:
        exec(code, space)
        reply = ("ok", finite(space.get("result")), repr(space.get("result"))[:300])
    except Exception as error:
        reply = ("raised", [c.__name__ for c in type(error).__mro__], str(error))
    data = pickle.dumps(reply)
    replies.write(struct.pack("!I", len(data)) + data)
    replies.flush()
"""

MEMORY_LIMIT = 4 << 30   # [B]: a bad size must fail an allocation, not exhaust the machine


def _limit_memory():
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))


class WorkerDiedError(AssertionError):
    """The worker process died (segfault, abort) or hung on a call."""


class Worker:
    """A persistent worker process; restarted after it dies."""

    timeout = 120.0   # [s] per call

    def __init__(self):
        self._start()

    def _start(self):
        self.proc = subprocess.Popen([sys.executable, "-c", DRIVER], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                     preexec_fn=_limit_memory)

    def _read(self, n: int) -> bytes:
        data = b""
        while len(data) < n:
            ready, _, _ = select.select([self.proc.stdout], [], [], self.timeout)
            chunk = os.read(self.proc.stdout.fileno(), n - len(data)) if ready else b""
            if not chunk:
                return data
            data += chunk
        return data

    def run(self, code: str, **variables):
        """``("ok", finite, repr)`` or ``("raised", mro names, message)``."""
        data = pickle.dumps((code, variables))
        try:
            self.proc.stdin.write(struct.pack("!I", len(data)) + data)
            self.proc.stdin.flush()
            header = self._read(4)
        except BrokenPipeError:
            header = b""
        if len(header) < 4:
            self.proc.kill()
            code_ = self.proc.wait()
            self._start()
            raise WorkerDiedError(f"the worker died (exit code {code_}) or hung on {code!r} "
                                  f"with {variables!r}")
        return pickle.loads(self._read(struct.unpack("!I", header)[0]))

    def close(self):
        self.proc.stdin.close()
        self.proc.wait(timeout=30)


@pytest.fixture(scope="module")
def worker():
    w = Worker()
    yield w
    w.close()


def check(worker: Worker, code: str, names: tuple[str, ...], errors=("ValueError",),
          **variables) -> bool:
    """Run ``code`` in the worker: True if it returned a finite ``result``, False if it
    raised one of ``errors`` (a ValueError naming one of ``names``); else fail."""
    reply = worker.run(code, **variables)
    if reply[0] == "ok":
        assert reply[1], f"non-finite result of {code!r}: {reply[2]}"
        return True
    mro, message = reply[1], reply[2]
    assert any(e in mro for e in errors), f"{mro[0]} from {code!r}: {message}"
    # numpy's LinAlgError is a ValueError too, and names nothing: not good enough.
    if "ValueError" in mro and "PandalabError" not in mro:
        assert any(name in message for name in names), (
            f"ValueError names none of {names}: {message!r}")
    return False


def test_the_worker_reports_a_death_and_restarts(worker):
    with pytest.raises(WorkerDiedError, match="exit code -11"):
        worker.run("import os, signal; os.kill(os.getpid(), signal.SIGSEGV)")
    assert check(worker, "result = 1.0", ())


# -- dynamics ---------------------------------------------------------------------------------
@fuzz(60)
@given(q=Q, dq=DQ, ddq=DQ, tau=DQ | vectors(N))
def test_panda_model_queries(worker, q, dq, ddq, tau):
    names = ("q", "dq", "ddq", "tau", "dq_r", "ddq_r")
    for code in ("result = kept(PandaModel).mass_matrix(q)",
                 "result = kept(PandaModel).gravity(q)",
                 "result = kept(PandaModel).coriolis_vector(q, dq)",
                 "result = kept(PandaModel).inverse_dynamics(q, dq, ddq)",
                 "result = kept(PandaModel).forward_dynamics(q, dq, tau)",
                 "result = kept(PandaModel).reference_torque(q, dq, dq, ddq)",
                 "result = kept(PandaModel).payload_regressor(q, dq, tau, ddq)",
                 "result = kept(PandaModel).payload_dynamics(q, dq)",
                 "result = kept(PandaModel).adaptive_terms(q, dq, tau, ddq)"):
        check(worker, code, names, q=q, dq=dq, ddq=ddq, tau=tau)


@fuzz(15)
@given(q=Q, dq=DQ)
def test_panda_model_coriolis_matrix(worker, q, dq):
    check(worker, "result = kept(PandaModel).coriolis(q, dq)", ("q", "dq"), q=q, dq=dq)


@fuzz(30)
@given(payload_mass=POSITIVE, finger_opening=POSITIVE | st.just(0.02))
def test_panda_model_construction(worker, payload_mass, finger_opening):
    check(worker, "with PandaModel(payload_mass, finger_opening) as m:\n"
                  "    result = m.gravity(robot.Q_READY)",
          ("payload_mass", "finger_opening"), payload_mass=payload_mass,
          finger_opening=finger_opening)


def test_a_closed_model_says_so(worker):
    check(worker, "m = PandaModel(); m.close(); m.gravity(robot.Q_READY)", (),
          errors=("SimulationClosedError",))


# -- simulator ----------------------------------------------------------------------------------
@fuzz(60)
@given(q=Q, dq=st.none() | DQ, fingers=POSITIVE | st.just(0.02), tau=DQ | vectors(N),
       mass=POSITIVE | st.just(1.0), width=POSITIVE, force=POSITIVE | st.just(20.0))
def test_sim_state_changes(worker, q, dq, fingers, tau, mass, width, force):
    state = "\nresult = (kept(PandaSim).q, kept(PandaSim).dq)"
    check(worker, "kept(PandaSim).reset(q, dq, fingers)" + state, ("q", "dq", "fingers"),
          q=q, dq=dq, fingers=fingers)
    check(worker, "kept(PandaSim).step(tau)" + state, ("tau",), tau=tau)
    check(worker, "kept(PandaSim).set_payload(mass)" + state, ("mass",), mass=mass)
    check(worker, "kept(PandaSim).open_gripper(width); kept(PandaSim).step(np.zeros(7))" + state,
          ("width",), width=width)
    check(worker, "kept(PandaSim).close_gripper(force); kept(PandaSim).step(np.zeros(7))"
          + state, ("force",), force=force)
    # Leave the kept simulator usable for the next example.
    check(worker, "kept(PandaSim).set_payload(0.0); kept(PandaSim).reset()", ())


SIZE = st.one_of(st.just((0.04, 0.04, 0.04)), vectors(3, st.floats(-0.1, 0.6) | FLOATS))
COLOUR = st.one_of(st.just((0.85, 0.1, 0.1, 1.0)), vectors(4, st.floats(-0.5, 1.5) | FLOATS))


@fuzz(25)
@given(position=POINT, mass=POSITIVE | st.just(1.0), size=SIZE, colour=COLOUR,
       friction=POSITIVE | st.just(1.0))
def test_sim_add_object(worker, position, mass, size, colour, friction):
    # A fresh world for each example, stepped once with the box in it.
    check(worker, "with PandaSim() as s:\n"
                  "    b = s.add_object(position, mass, size, colour, friction)\n"
                  "    s.step(np.zeros(7))\n"
                  "    result = (s.q, *s.object_pose(b))",
          ("position", "mass", "size", "colour", "lateral_friction"), position=position,
          mass=mass, size=size, colour=colour, friction=friction)


@fuzz(10)
@given(position=POINT, size=st.just((0.1, 0.1, 0.1)) | vectors(3, st.floats(0.01, 0.5) | FLOATS))
def test_sim_add_obstacle(worker, position, size):
    check(worker, "with PandaSim() as s:\n"
                  "    s.add_obstacle(position, size)\n"
                  "    s.step(np.zeros(7))\n"
                  "    result = s.q",
          ("position", "size"), position=position, size=size)


@pytest.mark.parametrize("size", [(0.0, 0.1, 0.1), (-1.0, 1.0, 1.0), (1e300, 1.0, 1.0)])
def test_sim_refuses_obstacles_without_a_size(worker, size):
    assert not check(worker, "with PandaSim() as s:\n"
                             "    s.add_obstacle([0.5, 0.0, 0.2], size)",
                     ("size",), size=size)


@fuzz(40)
@given(dt=POSITIVE | st.just(1e-3), friction=st.sampled_from([None, "none", "dry", "sticky", 3]),
       seed=st.none() | st.integers(0, 2**33),
       noise=POSITIVE | st.just(0.0))
def test_sim_construction(worker, dt, friction, seed, noise):
    check(worker, "with PandaSim(dt=dt, friction=friction, seed=seed, joint_noise_std=noise,\n"
                  "              velocity_noise_std=noise) as s:\n"
                  "    s.step(np.zeros(7))\n"
                  "    r = s.read_joints()\n"
                  "    result = (r.q, r.dq)",
          ("dt", "friction", "seed", "joint_noise_std", "velocity_noise_std"),
          dt=dt, friction=friction, seed=seed, noise=noise)


@pytest.mark.parametrize("seed", [-1, "a", 2.5])
def test_sim_names_a_bad_seed(worker, seed):
    check(worker, "PandaSim(seed=seed)", ("seed",), seed=seed)


@pytest.mark.parametrize("iterations", [0, -5, float("nan"), 10**12])
def test_sim_checks_solver_iterations(worker, iterations):
    assert not check(worker, "PandaSim(solver_iterations=n).close()", ("solver_iterations",),
                     n=iterations)


@pytest.mark.parametrize("code", ["kept(PandaSim).object_pose(12345)",
                                  "kept(PandaSim).link_pose(99)",
                                  "kept(PandaSim).link_pose(-5)"])
def test_sim_names_unknown_bodies_and_links(worker, code):
    check(worker, code, ("body", "link"))


@pytest.mark.parametrize("config", [dict(near=0.0), dict(width=0), dict(fov_vertical_deg=-10.0),
                                    dict(width=100_000, height=100_000)])
def test_sim_checks_the_camera_config(worker, config):
    assert not check(worker, "with PandaSim(camera=CameraConfig(**config)) as s:\n"
                             "    result = s.camera_image().depth",
                     ("width", "height", "near", "far", "fov_vertical_deg"), config=config)


# -- collision checker -------------------------------------------------------------------------
@fuzz(50)
@given(q=Q, max_distance=POSITIVE | st.just(0.1))
def test_checker_queries(worker, q, max_distance):
    check(worker, "result = float(kept(CollisionChecker).is_free(q))", ("q",), q=q)
    check(worker, "result = kept(CollisionChecker).distance(q, max_distance)",
          ("q", "max_distance"), q=q, max_distance=max_distance)


@fuzz(40)
@given(position=POINT, size=SIZE, quaternion=st.none() | vectors(4), T=CAMERA)
def test_checker_boxes(worker, position, size, quaternion, T):
    check(worker, "c = kept(CollisionChecker)\n"
                  "box = c.add_box(position, size, quaternion)\n"
                  "try:\n"
                  "    result = float(c.is_free(robot.Q_READY))\n"
                  "finally:\n"
                  "    c.remove(box)",
          ("position", "size", "quaternion"), position=position, size=size,
          quaternion=quaternion)
    check(worker, "c = kept(CollisionChecker)\n"
                  "box = c.add_box([0.3, 0.3, 0.5], [0.02, 0.02, 0.02])\n"
                  "try:\n"
                  "    c.attach(box, T)\n"
                  "    result = float(c.is_free(robot.Q_READY))\n"
                  "finally:\n"
                  "    c.remove(box)",
          ("T_hand_box",), T=T)


@fuzz(20)
@given(margin=POSITIVE | st.just(0.01), fingers=POSITIVE | st.just(0.02))
def test_checker_construction(worker, margin, fingers):
    check(worker, "with CollisionChecker(margin, fingers=fingers) as c:\n"
                  "    result = float(c.is_free(robot.Q_READY))",
          ("margin", "fingers"), margin=margin, fingers=fingers)


def test_a_closed_checker_says_so(worker):
    check(worker, "c = CollisionChecker(); c.close(); c.is_free(robot.Q_READY)", (),
          errors=("SimulationClosedError",))


# -- controllers on the model ------------------------------------------------------------------
GAIN = st.one_of(st.just(400.0), FLOATS, vectors(N, st.floats(0.0, 1e3) | FLOATS))


@fuzz(50)
@given(q=Q, dq=DQ, q_d=Q, dq_d=DQ, ddq_d=DQ, K_P=GAIN)
def test_computed_torque(worker, q, dq, q_d, dq_d, ddq_d, K_P):
    check(worker, "c = control.ComputedTorque(kept(PandaModel), K_P=K_P)\n"
                  "result = c.command(q, dq, q_d, dq_d, ddq_d)\n"
                  # exact at the bound: every command is clipped to the limits
                  "assert np.all(np.abs(result) <= robot.joint_limits().tau_max)",
          ("q", "dq", "q_d", "dq_d", "ddq_d", "K_P"), q=q, dq=dq, q_d=q_d, dq_d=dq_d,
          ddq_d=ddq_d, K_P=K_P)


@fuzz(50)
@given(q=Q, dq=DQ, q_d=Q, dq_d=DQ, ddq_d=DQ, dt=POSITIVE | st.just(1e-3),
       gamma=POSITIVE | st.just(5.0), m_hat=POSITIVE | st.just(0.0), Lambda=GAIN)
def test_adaptive_controller(worker, q, dq, q_d, dq_d, ddq_d, dt, gamma, m_hat, Lambda):
    check(worker, "c = control.AdaptiveController(kept(PandaModel), dt, gamma=gamma,\n"
                  "                               m_hat=m_hat, Lambda=Lambda)\n"
                  "result = (c.command(q, dq, q_d, dq_d, ddq_d), c.m_hat)",
          ("q", "dq", "q_d", "dq_d", "ddq_d", "dt", "gamma", "m_hat", "Lambda", "damping"),
          q=q, dq=dq, q_d=q_d, dq_d=dq_d, ddq_d=ddq_d, dt=dt, gamma=gamma, m_hat=m_hat,
          Lambda=Lambda)


# -- estimation --------------------------------------------------------------------------------
@fuzz(50)
@given(dt=POSITIVE | st.just(1e-3),
       sigma_q=POSITIVE | st.just(1e-3),
       q0=st.none() | Q,
       tau=DQ | vectors(N), z=Q, with_model=st.booleans())
def test_joint_filter(worker, dt, sigma_q, q0, tau, z, with_model):
    check(worker, "f = JointFilter(dt, sigma_q, q0=q0,\n"
                  "                model=kept(PandaModel) if with_model else None)\n"
                  "for _ in range(3):\n"
                  "    f.predict(tau)\n"
                  "    f.update(z)\n"
                  "result = (f.q, f.dq, f.P)",
          ("dt", "sigma_q", "q0", "tau", "q_measured", "q"), dt=dt, sigma_q=sigma_q, q0=q0,
          tau=tau, z=z, with_model=with_model)


def test_joint_filter_with_a_tiny_sigma(worker):
    check(worker, "f = JointFilter(1e-3, 1e-300); f.update(robot.Q_READY + 1.0); result = f.q",
          ("sigma_q",))


@fuzz(60)
@given(p0=POINT, u=st.floats(-1e6, 1e6) | st.floats(0, 160),
       v=st.floats(-1e6, 1e6) | st.floats(0, 120), depth=st.floats(1e-3, 1e3), K=INTRINSICS,
       T=CAMERA)
def test_landmark_filter(worker, p0, u, v, depth, K, T):
    check(worker, "f = LandmarkFilter(p0)\n"
                  "f.update(Detection(u, v, depth, 10, None), K, T)\n"
                  "result = (f.p, f.P)",
          ("p0", "p_world", "K", "T_world_camera", "detection", "u", "v", "depth"),
          p0=p0, u=u, v=v, depth=depth, K=K, T=T)


def test_landmark_filter_refuses_a_nan_detection(worker):
    check(worker, "f = LandmarkFilter([0.0, 0.0, 1.0])\n"
              "f.update(Detection(np.nan, 60.0, 1.0, 10, None), CameraConfig().intrinsics(),\n"
              "         np.eye(4))\n"
              "result = f.p", ("detection", "u"))
