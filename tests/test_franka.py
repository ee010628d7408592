"""The real-arm backend against a protocol simulator: pandalab.franka on franka-sim.

The server is franka-sim 1.1.7 (libfranka's protocol, version 10, over a MuJoCo
FR3) in its own virtual environment (``make franka-sim``), started by
``pandalab.protocol_sim`` on a loopback address with its strict checks on
(twenty lost cycles in a row abort the motion, as do torque range and rate
violations), bounded in time by its watchdog, and stopped by its process id.
The client is pylibfranka 0.21.3 in .venv.

Without the simulator's environment the tests that need it skip, unless ``CI``
is set or ``PANDALAB_FRANKA_SIM_PYTHON`` names it (``make test`` does): then they
fail with what to run. The tests that need no server run everywhere.

Timing is not asserted here (a loaded machine would flip it): the loop rate and
the cycle-time percentiles are measured by ``benchmarks/bench_franka.py``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pandalab import control, franka, robot
from pandalab.dynamics import PandaModel
from pandalab.errors import FrankaControlError
from pandalab.loop import RunLog
from pandalab.protocol_sim import ENV_VAR, ProtocolSimulator, find_python

# One server per test run: with `pytest -n N --dist loadgroup` (make unit) every test
# of this module runs in one worker.
pytestmark = pytest.mark.xdist_group("franka-sim")

# One address per test process, inside 127.0.0.0/8: two runs on one machine (two
# work trees, a benchmark) each get a port 1337 of their own.
HOST = f"127.0.{(os.getpid() >> 8) & 255}.{(os.getpid() & 255) or 1}"
SIM_START = np.array([0.0, 0.0, 0.0, -1.57, 0.0, 1.57, 0.785])   # franka-sim's initial pose


def _require(what: str, fix: str):
    message = f"{what}: {fix}"
    if os.environ.get("CI") or os.environ.get(ENV_VAR):
        pytest.fail(message)
    pytest.skip(message)


@pytest.fixture(scope="module")
def server():
    python = find_python(Path(__file__).resolve().parent)   # the repository's, wherever run
    if python is None or not python.exists():
        _require("the protocol simulator's environment (.cache/franka-sim-venv) is missing",
                 "run 'make franka-sim' (franka-sim==1.1.7, franky-sim==1.0.4)")
    try:
        import pylibfranka  # noqa: F401
    except ImportError:
        _require("pylibfranka is not installed in this environment", franka.EXTRA)
    sim = ProtocolSimulator(python, HOST, strict=True, lifetime=240.0, startup_timeout=60.0)
    sim.start()
    try:
        yield sim
    finally:
        code = sim.stop()
        assert sim.pid is None and code is not None, "the server was left running"


@pytest.fixture(scope="module")
def adaptive_run(server):
    """The adaptive law on the tour (about 11 s), strict mode, no payload."""
    q0 = franka.read_state(HOST).q
    np.testing.assert_allclose(q0, SIM_START, atol=1e-3)
    tour = franka.tour(q0)
    with PandaModel() as model:
        law = control.AdaptiveController(model, franka.CONTROL_PERIOD, K_D=franka.FR3_DAMPING)
        before = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
        start = time.monotonic()
        run = franka.run(HOST, law, tour)
        wall = time.monotonic() - start
        after = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
        gravity = np.array([model.gravity(q) for q in run.log.q[::50]])
    # libfranka raises the controlling thread to SCHED_FIFO 99 where it may; the run
    # puts it back, or this test process and all it starts would keep it.
    assert after == before, (before, after)
    return run, tour, wall, gravity


def test_the_adaptive_law_tracks_the_tour_without_a_reflex(adaptive_run):
    run, tour, wall, _ = adaptive_run
    assert tour.duration >= 10.0
    log = run.log
    assert isinstance(log, RunLog)
    assert log.stopped is None and run.reflexes == ()
    assert len(log.t) == int(round(tour.duration / franka.CONTROL_PERIOD))
    assert wall < 3 * tour.duration + 10, f"{wall:.1f} s of wall clock for {tour.duration:.1f} s"
    assert run.command_success_rate() >= 0.95
    assert np.nanmin(run.success_rate[-100:]) >= 0.95
    assert log.tracking_rms() < 0.01, log.tracking_rms()
    assert log.max_error() < 0.05, log.max_error()
    # It ends where it started, at rest.
    assert np.abs(log.q[-1] - log.q_d[-1]).max() < 0.01
    assert np.abs(log.dq[-1]).max() < 0.05


def test_the_command_excludes_gravity_and_respects_the_torque_rate(adaptive_run):
    run, _, _, gravity = adaptive_run
    # What went on the wire is the law's torque less G(q) (the robot adds gravity),
    # wherever the rate limit did not act.
    step = np.abs(np.diff(run.tau_command, axis=0))
    assert step.max() <= franka.MAX_TORQUE_RATE * franka.CONTROL_PERIOD + 1e-12
    expected = run.log.tau[::50] - gravity
    free = np.abs(run.tau_command[::50] - expected).max(axis=1) < 1e-9
    assert free.mean() > 0.9, "the rate limit acted in most periods: the gains are too stiff"
    # Gravity is most of the law's torque at the shoulder and elbow, so the command
    # is much smaller than the torque.
    assert np.abs(run.tau_command[:, 1]).max() < 0.5 * np.abs(run.log.tau[:, 1]).max()
    assert np.all(np.abs(run.tau_command) <= franka.fr3_limits().tau_max)


def test_the_payload_estimate_stays_near_zero_without_a_payload(adaptive_run):
    run, *_ = adaptive_run
    assert 0.0 <= run.log.m_hat.max() < 0.5


class _Stall:
    """A law that stops answering for ``pause`` seconds at ``at`` seconds."""

    def __init__(self, law, at: float, pause: float):
        self.law, self.model = law, law.model
        self.k, self.at, self.pause = 0, int(at / franka.CONTROL_PERIOD), pause

    def command(self, *args):
        self.k += 1
        if self.k == self.at:
            time.sleep(self.pause)
        return self.law.command(*args)


def test_a_stall_is_a_reflex_named_in_the_error(server, adaptive_run):
    q0 = franka.read_state(HOST).q
    hold = franka.tour(q0)      # only its first half second runs
    with PandaModel() as model:
        law = _Stall(control.PDGravity(model), at=0.3, pause=0.1)
        with pytest.raises(FrankaControlError, match="communication_constraints_violation") as e:
            franka.run(HOST, law, hold, duration=1.0)
    assert "communication_constraints_violation" in e.value.reflexes
    assert 0.25 <= e.value.t <= 0.45
    # Nothing is left running: the next session connects and reads the arm.
    assert np.abs(franka.read_state(HOST).q - q0).max() < 0.05


def test_a_reference_that_does_not_start_at_the_arm_is_refused(server, adaptive_run):
    q0 = franka.read_state(HOST).q
    away = franka.tour(q0 + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1]))
    with PandaModel() as model:
        with pytest.raises(ValueError, match="joint 7 .* start_tolerance"):
            franka.run(HOST, control.PDGravity(model), away)


# ----------------------------------------------------------------- no server needed

def test_a_reference_outside_the_fr3_limits_is_refused_before_connecting():
    # Joint 6 at 0.3 rad is inside the Panda's range and below the FR3's 0.5445 rad.
    q = robot.Q_READY.copy()
    q[5] = 0.3
    with PandaModel() as model:
        with pytest.raises(ValueError, match=r"q_d\[0, 5\] = 0.3000 rad .* FR3's \[0.5445"):
            franka.run("127.0.0.1", control.PDGravity(model), franka.tour(q))


def test_the_fr3_limits_differ_from_the_panda_s_where_the_datasheets_do():
    fr3, panda = franka.fr3_limits(), robot.joint_limits()
    assert fr3.q_min[5] > 0.5 > panda.q_min[5]
    assert fr3.q_max[5] > 4.5 > panda.q_max[5]
    np.testing.assert_array_equal(fr3.tau_max, panda.tau_max)
    assert np.all(fr3.q_min < fr3.q_max)


def test_config_rejects_bad_values_by_name():
    with pytest.raises(ValueError, match="max_torque_rate = 2000.0"):
        franka.FrankaConfig(max_torque_rate=2000.0)
    with pytest.raises(ValueError, match=r"upper_torque_thresholds\[2\] = -1.0"):
        franka.FrankaConfig(upper_torque_thresholds=(20, 20, -1, 18, 16, 14, 12))
    with pytest.raises(ValueError, match=r"lower_force_thresholds must have shape \(6,\)"):
        franka.FrankaConfig(lower_force_thresholds=(1.0,) * 7)
    with pytest.raises(ValueError, match="address"):
        franka.run("", None, None)


def test_a_refused_connection_is_a_franka_control_error():
    pytest.importorskip("pylibfranka")
    with PandaModel() as model:     # nothing serves on this address
        with pytest.raises(FrankaControlError, match="before the motion: libfranka") as e:
            franka.run("127.0.33.33", control.PDGravity(model), franka.tour(SIM_START))
    assert e.value.kind == "NetworkException" and np.isnan(e.value.t)


def test_a_missing_pylibfranka_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "pylibfranka", None)
    with pytest.raises(ImportError, match=r"pandalab\[franka\]"):
        franka.read_state("127.0.0.1")


def test_importing_pandalab_never_imports_pylibfranka():
    code = ("import sys, pandalab, pandalab.franka, pandalab.protocol_sim, pandalab.loop; "
            "assert 'pylibfranka' not in sys.modules, 'imported'")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_the_simulator_serves_loopback_only(tmp_path):
    with pytest.raises(ValueError, match="loopback"):
        ProtocolSimulator(sys.executable, "0.0.0.0")
    with pytest.raises(ValueError, match="loopback"):
        ProtocolSimulator(sys.executable, "192.168.1.2")
    with pytest.raises(ValueError, match="make franka-sim"):
        ProtocolSimulator(tmp_path / "no-python", "127.0.0.1")
