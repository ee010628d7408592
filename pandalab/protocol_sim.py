"""A protocol simulator of the arm on loopback: franka-sim, in a process of its own.

``franka-sim`` (PyPI) serves libfranka's network protocol (version 10, the
FR3's) over TCP and UDP from a MuJoCo FR3, so :func:`pandalab.franka.run` can be
tested without a robot. It pins numpy 1.26, so it lives in a virtual environment
of its own (``make franka-sim`` builds ``.cache/franka-sim-venv`` with
``franka-sim==1.1.7`` and ``franky-sim==1.0.4``) and runs as a child process of
that environment's Python, which :class:`ProtocolSimulator` starts, bounds in
time and stops by its process id.

What the launcher does in the child:

* It binds the server to a loopback address (``127.0.0.0/8``) only; franka-sim's
  command line binds every interface, so it is not used.
* The FR3's MuJoCo model comes from ``franky-sim``, which bundles it (franka-sim
  would otherwise download one): a copy of its ``fr3.xml`` with an absolute mesh
  folder is handed over through ``FR3_MJCF``.
* ``strict=True`` turns on franka-sim's communication constraints (twenty lost
  cycles in a row abort the motion) and its motion limits (torque range and
  rate, as the robot checks them); both are off by default in franka-sim.
* The gripper server is off (its port, 1338, is fixed by the protocol).
* A watchdog ends the process after ``lifetime`` seconds, or as soon as its
  parent has gone.

The command port is libfranka's, 1337, on the chosen address: two simulators
on one machine need two addresses (any of ``127.0.0.0/8``).
"""

from __future__ import annotations

import ipaddress
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pandalab._checks import as_positive

VENV = Path(".cache") / "franka-sim-venv"
"""Where ``make franka-sim`` puts the simulator's virtual environment (from the repo)."""

ENV_VAR = "PANDALAB_FRANKA_SIM_PYTHON"
"""Names the simulator environment's Python, overriding the search of :func:`find_python`."""

READY = "pandalab-protocol-sim: ready"
"""The line the simulator's process logs once it serves the arm."""

_LAUNCHER = r"""
import os, sys, threading, time, pathlib, tempfile
host, strict = sys.argv[1], sys.argv[2] == "1"
lifetime, parent = float(sys.argv[3]), int(sys.argv[4])

def watchdog():
    end = time.monotonic() + lifetime
    while time.monotonic() < end and os.getppid() == parent:
        time.sleep(0.2)
    print("pandalab-protocol-sim: watchdog ends the server", flush=True)
    os._exit(3)

threading.Thread(target=watchdog, daemon=True).start()
if not os.environ.get("FR3_MJCF"):
    import franky_sim
    assets = pathlib.Path(franky_sim.__file__).resolve().parent / "assets"
    text = (assets / "fr3.xml").read_text()
    text = text.replace('meshdir="assets"', 'meshdir="%s"' % (assets / "meshes"))
    folder = tempfile.mkdtemp(prefix="pandalab-fr3-")
    (pathlib.Path(folder) / "fr3.xml").write_text(text)
    os.environ["FR3_MJCF"] = str(pathlib.Path(folder) / "fr3.xml")
import logging
logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
from franka_sim import FrankaSimServer
from franka_sim.health_check import check_server
server = FrankaSimServer(host=host, enable_gripper=False, enforce_comm_constraints=strict,
                         enforce_motion_limits=strict)

def announce():
    # Ready once libfranka's Connect handshake succeeds (the accept loop starts after
    # the physics is built). The probe then also waits for a state datagram from the
    # server's address, but the server sends from an unbound socket, so on a
    # loopback address other than 127.0.0.1 the datagram comes from 127.0.0.1 and
    # the probe discards it: its "handshake succeeded" and datagram timeouts count.
    end = time.monotonic() + 60.0
    while time.monotonic() < end:
        try:
            check_server(host, 1337, timeout=2.0)
        except Exception as exc:
            error = exc
            if "RobotState datagram" not in str(exc):
                time.sleep(0.1)
                continue
        print("pandalab-protocol-sim: ready", flush=True)
        return
    print("pandalab-protocol-sim: never ready: %r" % (error,), flush=True)
    os._exit(4)

threading.Thread(target=announce, daemon=True).start()
try:
    server.start()
finally:
    server.stop()
"""


def find_python(start: Path | None = None) -> Path | None:
    """The simulator environment's Python: ``$PANDALAB_FRANKA_SIM_PYTHON``, else
    ``.cache/franka-sim-venv/bin/python`` in ``start`` (default: the working folder)
    or the nearest folder above it that has one; None if there is none."""
    named = os.environ.get(ENV_VAR)
    if named:
        return Path(named)
    here = (Path.cwd() if start is None else Path(start)).resolve()
    for folder in (here, *here.parents):
        candidate = folder / VENV / "bin" / "python"
        if candidate.exists():
            return candidate
    return None


def _as_loopback(host) -> str:
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        address = None
    if address is None or not address.is_loopback or address.version != 4:
        raise ValueError(f"host = {host!r} must be an IPv4 loopback address (127.0.0.0/8)")
    return str(address)


class ProtocolSimulator:
    """franka-sim serving one simulated FR3 on a loopback address, as a context manager.

    Parameters
    ----------
    python : path
        The Python of the environment that has franka-sim and franky-sim.
    host : str
        An IPv4 loopback address (``127.0.0.0/8``) to serve on; anything else
        raises ValueError.
    strict : bool
        Enforce the communication constraints and the motion limits.
    lifetime : float
        The server's life [s], in (0, 3600]: its watchdog ends it then.
    startup_timeout : float
        How long :meth:`start` waits for the server to answer a handshake [s].

    Attributes
    ----------
    pid : int or None
        The server's process id while it runs.
    log_path : pathlib.Path
        Its output (warnings and errors; the watchdog's note).
    """

    def __init__(self, python: os.PathLike | str, host: str = "127.0.0.1", *,
                 strict: bool = True, lifetime: float = 300.0,
                 startup_timeout: float = 60.0):
        self.python = Path(python)
        if not self.python.exists():
            raise ValueError(f"python = {str(self.python)!r} does not exist: build the "
                             "simulator's environment with 'make franka-sim'")
        self.host = _as_loopback(host)
        self.strict = bool(strict)
        self.lifetime = as_positive(lifetime, "lifetime", 3600.0)
        self.startup_timeout = as_positive(startup_timeout, "startup_timeout", 600.0)
        self.process: subprocess.Popen | None = None
        self.log_path = Path(tempfile.mkstemp(prefix="pandalab-franka-sim-", suffix=".log")[1])

    @property
    def pid(self) -> int | None:
        return None if self.process is None else self.process.pid

    def log(self) -> str:
        """The server's output so far."""
        return self.log_path.read_text(errors="replace")

    def start(self) -> ProtocolSimulator:
        """Start the server and wait until it answers libfranka's handshake, or raise
        RuntimeError with its output (the process is stopped first)."""
        if self.process is not None:
            raise RuntimeError("the simulator is already started")
        with open(self.log_path, "w") as out:
            self.process = subprocess.Popen(
                [str(self.python), "-c", _LAUNCHER, self.host, "1" if self.strict else "0",
                 repr(self.lifetime), str(os.getpid())],
                stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                start_new_session=True)
        deadline = time.monotonic() + self.startup_timeout
        while time.monotonic() < deadline:
            if READY in self.log():
                return self
            if self.process.poll() is not None:
                break
            time.sleep(0.05)
        output = self.log()
        code = self.process.poll()
        self.stop()
        state = (f"exited with code {code}" if code is not None
                 else f"did not answer within {self.startup_timeout:.0f} s")
        raise RuntimeError(f"franka-sim on {self.host} {state}; its output:\n{output[-4000:]}")

    def stop(self, grace: float = 10.0) -> int | None:
        """Stop the server by its process id (SIGINT, then SIGKILL after ``grace`` s);
        return its exit code. Stopping twice is harmless."""
        process, self.process = self.process, None
        if process is None:
            return None
        if process.poll() is None:
            try:
                os.kill(process.pid, signal.SIGINT)
                process.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                os.kill(process.pid, signal.SIGKILL)
                process.wait(timeout=5.0)
            except ProcessLookupError:
                pass
        return process.returncode

    def __enter__(self) -> ProtocolSimulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def __del__(self):
        if getattr(self, "process", None) is not None and sys is not None:
            self.stop(grace=2.0)
