"""Hardening: determinism across processes, random sources, resources, atomic files.

* Determinism: the same seed gives bit-identical outputs in two fresh processes
  (hashes of the arrays' bytes) for the experiments, training, planning, IK, the
  joint filter and a pick and place; every random source of the library takes a seed.
* Resources: no PyBullet client outlives its owner (clients are counted before and
  after), the replays start no meshcat server (threads and child processes are
  counted), and memory stays flat over repeated runs.
* Files: what the library writes is written atomically (an interrupted write leaves
  the previous file) and checked when read back.
"""

from __future__ import annotations

import gc
import inspect
import json
import os
import re
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import numpy as np
import psutil
import pybullet as p
import pytest

import pandalab
from pandalab import _lifetime, planning, robot, task, viz
from pandalab.dynamics import PandaModel
from pandalab.errors import CheckpointError, SimulationClosedError
from pandalab.learning import pretrained
from pandalab.sim import PandaSim
from pandalab.symbolic import TwoLinkBullet

ROOT = Path(__file__).resolve().parents[1]


def _run_python(*parts: str, stack_dump_after: float | None = None) -> subprocess.Popen:
    """A fresh interpreter running the parts of a script (each dedented on its own).

    With ``stack_dump_after`` [s], a script still running then prints every thread's
    stack to its stderr and exits, so that a hang fails with where it hung. Its
    OpenBLAS runs on one thread: the test workers already use every core, and
    BLAS threads on top of them would only compete for the cores.
    """
    code = "\n".join(textwrap.dedent(part) for part in parts)
    if stack_dump_after is not None:
        code = ("import faulthandler\n"
                f"faulthandler.dump_traceback_later({stack_dump_after}, exit=True)\n" + code)
    return subprocess.Popen([sys.executable, "-c", code],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})


def _twice(*parts: str, timeout: float = 900) -> tuple[dict, dict]:
    """Run a script in two fresh processes at once; each prints one JSON dict last."""
    procs = [_run_python(*parts, stack_dump_after=timeout - 60) for _ in range(2)]
    outs = []
    for proc in procs:
        out, err = proc.communicate(timeout=timeout)
        assert proc.returncode == 0, err[-3000:]
        outs.append(json.loads(out.strip().splitlines()[-1]))
    return outs[0], outs[1]


HASH = """
import hashlib, json, numpy as np, torch
torch.set_num_threads(1)
def digest(*arrays):
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str(a.dtype).encode() + str(a.shape).encode() + a.tobytes())
    return h.hexdigest()
"""


# -- determinism ------------------------------------------------------------------------------
def test_same_seed_same_bits_in_two_processes():
    code = """
    from pandalab import control, kinematics, planning, robot, task
    from pandalab.dynamics import PandaModel
    from pandalab.estimation import JointFilter
    from pandalab.learning import experiments, networks
    from pandalab.sim import PandaSim
    out = {}
    gravity = experiments.collect_gravity(6, seed=3, joint_noise_std=1e-3, progress=False)
    out["collect_gravity"] = digest(gravity.q, gravity.tau, gravity.G_true)
    mass = experiments.collect_mass(1, seed=3, joint_noise_std=1e-4, window=10,
                                    progress=False)
    out["collect_mass"] = digest(mass.q, mass.M)
    net, report = networks.train_gravity(gravity, seed=1, hidden=(16,), epochs=20,
                                         lbfgs_epochs=3, val_fraction=0.34, progress=False)
    out["train_gravity"] = digest(*[v.detach().numpy() for v in net.state_dict().values()],
                                  networks.LearnedModel(net).gravity(robot.Q_READY))
    with planning.CollisionChecker() as checker:
        checker.add_box(task.WALL_CENTRE, task.WALL_SIZE)
        a, b = (kinematics.ik(task.hand_down([*xy, 0.14]), robot.Q_READY)
                for xy in ((0.5, -0.2), task.GOAL_XY))
        path = planning.rrt_connect(a, b, checker.is_free, rng=4, max_iterations=5000)
        out["rrt_connect"] = digest(*path, *planning.shortcut(path, checker.is_free, rng=4))
    # Short descents from a far guess (the same answer with max_restarts=0: no seeded
    # restart is reached since the closed form came in).
    T = kinematics.fk(robot.Q_READY + 0.4)
    out["ik"] = digest(kinematics.ik(T, kinematics.Q_MIDDLE - 0.9, rng=7, max_iterations=30))
    with PandaSim(seed=5, joint_noise_std=1e-3) as sim, PandaModel() as model:
        f = JointFilter(sim.dt, 1e-3, model=model)
        pd = control.PDGravity(model)
        estimates = []
        for k in range(300):
            f.update(sim.read_joints().q)
            sim.step(pd.command(f.q, f.dq, robot.Q_READY + 0.1, np.zeros(7), np.zeros(7)))
            f.predict(sim.tau_commanded)
            estimates.append(np.r_[f.q, f.dq])
        out["joint_filter"] = digest(np.array(estimates), f.P, sim.q)
    print(json.dumps(out))
    """
    first, second = _twice(HASH, code)
    assert set(first) == {"collect_gravity", "collect_mass", "train_gravity", "rrt_connect",
                          "ik", "joint_filter"}
    # exact: the same seeded runs in two processes on one machine (the bits may differ on
    # another CPU, whose BLAS and SIMD kernels round differently; both runs share one)
    assert first == second


def test_pick_and_place_same_seed_same_bits_in_two_processes():
    code = """
    import pybullet as p
    from pandalab import task
    r = task.pick_and_place((0.45, -0.15), 0.8, seed=2, model="true")
    log = r.log
    clients = sum(p.getConnectionInfo(i)["isConnected"] for i in range(64))
    print(json.dumps({"log": digest(log.t, log.q, log.q_d, log.tau, log.m_hat, log.fingers,
                                    log.object_position, log.phase),
                      "result": [r.success, r.reason, r.placement_error_m,
                                 r.mass_estimate_kg, r.object_estimate.tolist()],
                      "clients_after": clients}))
    """
    first, second = _twice(HASH, code)
    assert first["result"][0], first["result"]
    assert first == second                  # exact: the same seeded run, one machine
    assert first["clients_after"] == 0      # and nothing was left connected


# Library random sources must be explicit generators: no numpy global state, no module
# ``random``, and torch's global seed only inside a fork_rng block that restores it.
# (Network weights are drawn from torch's global generator at construction, as torch's
# own layers do; train_gravity and train_mass seed it inside fork_rng, which the
# two-process test above checks bit for bit.)
GLOBAL_NUMPY = re.compile(r"np\.random\.(?!default_rng\b|SeedSequence\b|Generator\b)(\w+)")


def _library_sources():
    for path in sorted((ROOT / "pandalab").rglob("*.py")):
        yield path.relative_to(ROOT).as_posix(), path.read_text().splitlines()


def test_no_global_random_state_in_the_library():
    found = []
    for name, lines in _library_sources():
        for i, line in enumerate(lines, 1):
            code = line.split("#")[0]
            if GLOBAL_NUMPY.search(code) or re.search(r"^\s*(import random|from random)", code):
                found.append(f"{name}:{i}: {line.strip()}")
            if "torch.manual_seed" in code and not any(
                    "fork_rng" in prev for prev in lines[max(0, i - 4):i - 1]):
                found.append(f"{name}:{i}: torch.manual_seed outside torch.random.fork_rng")
    assert not found, "\n".join(found)


def test_every_default_rng_takes_a_seed():
    """``np.random.default_rng()`` with no argument is fresh entropy: not reproducible."""
    bare = [f"{name}:{i}" for name, lines in _library_sources()
            for i, line in enumerate(lines, 1) if "default_rng()" in line.split("#")[0]]
    assert not bare, bare


@pytest.mark.parametrize(("func", "name"), [
    ("pandalab.kinematics.ik", "rng"), ("pandalab.planning.rrt", "rng"),
    ("pandalab.planning.rrt_connect", "rng"), ("pandalab.planning.shortcut", "rng"),
    ("pandalab.sim.PandaSim", "seed"), ("pandalab.task.pick_and_place", "seed"),
    ("pandalab.learning.experiments.collect_gravity", "seed"),
    ("pandalab.learning.experiments.collect_mass", "seed"),
    ("pandalab.learning.experiments.window_tradeoff", "seed"),
    ("pandalab.learning.experiments.estimate_static_friction", "seed"),
    ("pandalab.learning.experiments.sample_targets", "rng"),
    ("pandalab.learning.networks.train_gravity", "seed"),
    ("pandalab.learning.networks.train_mass", "seed"),
    ("pandalab.learning.pretrained.train", "seed"),
    ("pandalab.learning.pretrained.grade", "seed"),
])
def test_random_entry_points_take_a_seed(func, name):
    module, attr = func.rsplit(".", 1)
    obj = getattr(__import__(module, fromlist=[attr]), attr)
    assert name in inspect.signature(obj).parameters


# -- PyBullet clients ------------------------------------------------------------------------
def connected() -> set[int]:
    return {i for i in range(64) if p.getConnectionInfo(i)["isConnected"]}


@pytest.mark.parametrize("make", [PandaSim, planning.CollisionChecker, TwoLinkBullet])
def test_owners_disconnect_on_close_with_and_garbage_collection(make):
    before = connected()
    obj = make()
    assert len(connected() - before) == 1
    obj.close()
    obj.close()                                   # twice is harmless
    assert connected() == before
    with make():
        assert len(connected() - before) == 1
    assert connected() == before
    obj = make()
    del obj
    gc.collect()
    assert connected() == before


def test_a_failed_from_sim_leaves_no_client():
    with PandaSim() as world:
        p.createMultiBody(0.1, p.createCollisionShape(p.GEOM_SPHERE, radius=0.05,
                                                      physicsClientId=world.client),
                          basePosition=[0.5, 0.0, 0.3], physicsClientId=world.client)
        before = connected()
        with pytest.raises(ValueError, match="single box"):
            planning.CollisionChecker.from_sim(world)
        assert connected() == before


def test_the_model_opens_no_client():
    """PandaModel is Pinocchio's: it needs no physics client, so none can leak."""
    before = connected()
    with PandaModel() as model:
        model.payload_regressor(robot.Q_READY, np.zeros(7), np.zeros(7), np.zeros(7))
        assert connected() == before
    with pytest.raises(SimulationClosedError, match="closed"):
        model.gravity(robot.Q_READY)


def test_a_failed_pick_and_place_leaves_no_client(monkeypatch):
    monkeypatch.setattr(task, "SEARCH_VIEWS", ((0.5, 0.3, 0.5),))   # looks away
    before = connected()
    result = task.pick_and_place((0.5, -0.2), 1.0, seed=0, model="true")
    assert not result.success and "not found" in result.reason
    assert connected() == before


def test_an_exception_inside_pick_and_place_leaves_no_client():
    before = connected()

    def progress(phase):
        raise RuntimeError("interrupted by the caller")

    try:
        task.pick_and_place((0.5, -0.2), 1.0, seed=0, model="true", progress=progress)
    except RuntimeError:
        assert connected() == before


# -- no meshcat server --------------------------------------------------------------------------
def test_replays_start_no_server(tmp_path):
    me = psutil.Process()
    threads, children = threading.active_count(), me.children(recursive=True)
    t = np.linspace(0.0, 1.0, 20)
    q = robot.Q_READY + np.outer(np.sin(t), np.full(7, 0.1))
    boxes = [viz.BoxTrack(name="box", size=(0.04, 0.04, 0.04), colour=(1.0, 0.0, 0.0),
                          positions=np.array([0.5, 0.0, 0.02]))]
    page = viz.replay_html(t, q, boxes=boxes)
    path = viz.write_replay(tmp_path / "replay.html", t, q, boxes=boxes)
    assert path.read_text(encoding="utf-8").startswith("<!DOCTYPE html>")
    assert threading.active_count() == threads
    assert me.children(recursive=True) == children
    assert not any("meshcat" in " ".join(c.cmdline()) for c in me.children(recursive=True))
    # A static page: the scene is inlined, not served.
    assert "127.0.0.1:7000" not in page and "tcp://" not in page


# -- memory -------------------------------------------------------------------------------------
RSS = """
def rss_mb(field="VmRSS"):
    for line in open("/proc/self/status"):
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
"""


def test_memory_stays_flat_over_create_and_close_cycles():
    code = """
    import gc, json
    from pandalab import planning
    from pandalab.dynamics import PandaModel
    from pandalab.sim import PandaSim
    from pandalab import robot
    import numpy as np
    rss = []
    for k in range(60):
        with PandaSim() as s, planning.CollisionChecker() as c, PandaModel() as m:
            s.step(np.zeros(7)); c.is_free(robot.Q_READY); m.gravity(robot.Q_READY)
        gc.collect()
        rss.append(rss_mb())
    print(json.dumps(rss))
    """
    proc = _run_python(RSS, code)
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-2000:]
    rss = json.loads(out.strip().splitlines()[-1])
    # RSS moves between two levels about 20 MB apart as the allocator takes and returns
    # memory, and may stay on the upper one for 30 cycles; a leak raises the floor
    # steadily. Compare the floors of cycles 10-19 and 50-59: a client that leaked would
    # cost about 2 MB a cycle, at least 60 MB between them.
    assert min(rss[50:]) - min(rss[10:20]) < 40.0, rss


def test_memory_stays_flat_over_pick_and_place_runs():
    """Three runs in one process: the third must not need more memory than the first.

    benchmarks/bench_memory.py does the same over 20 runs.
    """
    code = """
    import gc, json, torch
    torch.set_num_threads(1)
    from pandalab import task
    rss, peak = [], []
    for k, (xy, m) in enumerate([((0.45, -0.15), 0.5), ((0.55, -0.25), 2.0),
                                 ((0.5, -0.2), 1.0)]):
        task.pick_and_place(xy, m, seed=k, model="true")
        gc.collect()
        rss.append(rss_mb())
        peak.append(rss_mb("VmHWM"))
    print(json.dumps([rss, peak]))
    """
    proc = _run_python(RSS, code)
    out, err = proc.communicate(timeout=900)
    assert proc.returncode == 0, err[-2000:]
    rss, peak = json.loads(out.strip().splitlines()[-1])
    # The first run sets the high-water mark (about 80 MB above what it keeps after it
    # ends, which the allocator holds for the next run); later runs stay under it.
    assert rss[2] - rss[1] < 20.0, (rss, peak)
    assert rss[2] < peak[0] + 30.0, (rss, peak)


# -- atomic writes ------------------------------------------------------------------------------
def test_write_atomic_replaces_or_leaves_the_previous_file(tmp_path, monkeypatch):
    path = tmp_path / "data.json"
    _lifetime.write_atomic(path, "old\n")
    assert path.read_text() == "old\n" and (path.stat().st_mode & 0o777) == 0o644

    def fail(fd):      # the data are in the temporary file; the disk "fails" to sync them
        raise OSError("disk full")

    monkeypatch.setattr(_lifetime.os, "fsync", fail)
    with pytest.raises(OSError, match="disk full"):
        _lifetime.write_atomic(path, "new, and longer than the old\n")
    assert path.read_text() == "old\n"
    assert sorted(f.name for f in tmp_path.iterdir()) == ["data.json"]   # no temp left
    monkeypatch.undo()
    _lifetime.write_atomic(path, b"new\n")
    assert path.read_text() == "new\n"


def test_a_killed_write_leaves_the_previous_file(tmp_path):
    """The process dies between writing the data and the rename (os._exit: no cleanup)."""
    path = tmp_path / "report.json"
    path.write_text('{"old": true}\n')
    proc = _run_python(f"""
    import os
    from pandalab import _lifetime
    os.replace = lambda *a: os._exit(9)
    _lifetime.write_atomic({str(path)!r}, "x" * 10_000_000)
    """)
    proc.communicate(timeout=120)
    assert proc.returncode == 9
    assert path.read_text() == '{"old": true}\n'


def test_training_writes_its_report_atomically():
    # The report is written last, through write_atomic (its behaviour is tested above).
    source = inspect.getsource(pretrained.train)
    assert "write_atomic(directory / REPORT_FILE" in source
    assert ".write_text(" not in source and "open(" not in source
    assert pretrained.write_atomic is _lifetime.write_atomic


@pytest.mark.parametrize(("text", "found"), [
    ('{"seed": 0, "n_gravity": 3', "unreadable"),                   # truncated
    ("[1, 2, 3]\n", "no seed"),                                     # not an object
    ('{"seed": 0, "n_gravity": 3, "n_mass": 2}\n', "no gravity_pooled_error"),
    (b"\xff\xfe\x00", "unreadable"),
])
def test_a_damaged_report_is_refused(tmp_path, text, found):
    path = tmp_path / pretrained.REPORT_FILE
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(CheckpointError, match=found) as error:
        pretrained.report(tmp_path)
    assert error.value.path == path


def test_a_missing_report_says_how_to_make_one(tmp_path):
    with pytest.raises(CheckpointError, match="python -m pandalab train"):
        pretrained.report(tmp_path)


def test_a_complete_report_is_read(tmp_path):
    summary = {key: 1 for key in pretrained.REPORT_KEYS}
    _lifetime.write_atomic(tmp_path / pretrained.REPORT_FILE, json.dumps(summary))
    assert pretrained.report(tmp_path) == summary


@pytest.fixture
def private_urdf(tmp_path, monkeypatch):
    """robot.urdf_path() writing under tmp_path (the shared copy in /tmp stays untouched)."""
    import tempfile

    monkeypatch.setattr(tempfile, "gettempdir", lambda: str(tmp_path))
    robot.urdf_path.cache_clear()
    yield
    robot.urdf_path.cache_clear()


def test_a_damaged_urdf_is_written_again(private_urdf, tmp_path):
    path = robot.urdf_path()
    assert path.is_relative_to(tmp_path)
    text = path.read_text()
    assert text == robot.urdf_text()
    path.write_text(text[: len(text) // 2])                 # truncated, e.g. a full disk
    robot.urdf_path.cache_clear()
    assert robot.urdf_path() == path and path.read_text() == text
    assert sorted(f.name for f in path.parent.iterdir()) == ["panda.urdf"]


def test_an_interrupted_replay_leaves_the_previous_page(tmp_path, monkeypatch):
    t = np.linspace(0.0, 1.0, 5)
    q = np.tile(robot.Q_READY, (5, 1))
    path = viz.write_replay(tmp_path / "replay.html", t, q)
    page = path.read_text(encoding="utf-8")

    def fail(*args):                         # after the page is written, before the rename
        raise OSError("interrupted")

    monkeypatch.setattr(viz.os, "chmod", fail)
    with pytest.raises(OSError, match="interrupted"):
        viz.write_replay(path, t, q + 0.1)
    assert path.read_text(encoding="utf-8") == page
    assert sorted(f.name for f in tmp_path.iterdir()) == ["replay.html"]


def test_an_interrupted_checkpoint_leaves_the_previous_one(tmp_path, monkeypatch):
    import torch

    from pandalab.learning import networks

    path = tmp_path / "gravity.pt"
    net = networks.GravityNet(hidden=(8,))
    networks.save_checkpoint(path, net)
    before = path.read_bytes()

    def half_then_fail(obj, f, *args, **kwargs):
        f.write(b"PK\x03\x04 half a zip")
        raise OSError("killed halfway")

    monkeypatch.setattr(torch, "save", half_then_fail)
    with pytest.raises(OSError, match="halfway"):
        networks.save_checkpoint(path, networks.GravityNet(hidden=(8,)))
    assert path.read_bytes() == before
    monkeypatch.undo()
    assert isinstance(networks.load_checkpoint(path), networks.GravityNet)


def test_pandalab_exports_its_errors():
    assert issubclass(pandalab.CheckpointError, ValueError)
    assert os.fspath(CheckpointError("x.pt", "a", "b").path) == "x.pt"
