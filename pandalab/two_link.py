r"""A two-link planar arm in PyBullet, made to match :func:`pandalab.symbolic.planar_arm`.

:data:`TWO_LINK_PARAMS` and :func:`two_link_urdf_path` describe the arm;
:class:`TwoLinkBullet` loads it in PyBullet the way the rest of pandalab loads the
Panda, so that the symbolic model can be checked against the simulator.
"""

from __future__ import annotations

import tempfile
from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType

import numpy as np

from pandalab._checks import as_positive, as_vector
from pandalab._lifetime import OwnsClient
from pandalab._pybullet import p
from pandalab.errors import SimulationClosedError

TWO_LINK_PARAMS: Mapping[str, float] = MappingProxyType({
    "m1": 2.0, "m2": 1.2,       # link masses [kg]
    "l1": 0.5, "l2": 0.4,       # link lengths [m]
    "r1": 0.2, "r2": 0.15,      # joint to centre of mass along the link [m] (not l/2)
    "I1": 0.045, "I2": 0.018,   # inertia about the COM, joint-axis direction [kg m^2]
    "g": 9.81,                  # [m/s^2]
})
"""Parameters of ``pandalab/data/two_link.urdf``, keyed like ``planar_arm(2).parameters``."""

_URDF_NAME = "two_link.urdf"


def two_link_urdf_text(params: Mapping[str, float] = TWO_LINK_PARAMS) -> str:
    r"""URDF of the two-link planar arm with the given parameters.

    The world :math:`x`-:math:`z` plane is the arm's plane (PyBullet's gravity is
    along :math:`-z`, the model's :math:`y`). Both joints turn about :math:`-y`, so a
    positive angle lifts a link from :math:`+x` towards :math:`+z`, as in the model.
    Each link frame sits at its joint with :math:`x` along the link; the inertial
    origin is at :math:`(r_i, 0, 0)` and :math:`I_{yy} = I_i` is the inertia about
    the joint-axis direction (:math:`I_{zz} = I_i` and a small :math:`I_{xx}`, as for
    a thin rod; neither enters the planar motion). The fixed base has no mass.
    ``g`` is not part of a URDF: it is the physics client's setting.

    Parameters
    ----------
    params : mapping
        ``m1, m2, l1, l2, r1, r2, I1, I2`` (``g`` optional, unused) in SI units.

    Returns
    -------
    str
    """
    keys = ("m1", "m2", "l1", "l2", "r1", "r2", "I1", "I2")
    missing = [k for k in keys if k not in params]
    if missing:
        raise ValueError(f"params must give {list(keys)}; missing {missing}")
    v = {k: float(params[k]) for k in keys}
    for k in ("m1", "m2", "l1", "l2", "I1", "I2"):
        as_positive(v[k], k)
    for k in ("r1", "r2"):
        if not np.isfinite(v[k]):
            raise ValueError(f"{k} = {v[k]} is not finite")

    def link(i: int) -> str:
        m, l, r, I = v[f"m{i}"], v[f"l{i}"], v[f"r{i}"], v[f"I{i}"]
        return f"""  <link name="link{i}">
    <inertial>
      <origin xyz="{r!r} 0 0" rpy="0 0 0"/>
      <mass value="{m!r}"/>
      <inertia ixx="{round(I / 100, 12)!r}" ixy="0" ixz="0" iyy="{I!r}" iyz="0" izz="{I!r}"/>
    </inertial>
    <visual>
      <origin xyz="{l / 2!r} 0 0" rpy="0 0 0"/>
      <geometry><box size="{l!r} 0.03 0.03"/></geometry>
    </visual>
  </link>
"""

    def joint(i: int, parent: str, x: float) -> str:
        return f"""  <joint name="joint{i}" type="continuous">
    <parent link="{parent}"/>
    <child link="link{i}"/>
    <origin xyz="{x!r} 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
  </joint>
"""

    return ("<?xml version=\"1.0\"?>\n"
            "<!-- A two-link planar arm for pandalab.symbolic, written by two_link_urdf_text();\n"
            "     the arm moves in the x-z plane, both joints turn about -y. -->\n"
            "<robot name=\"two_link_planar\">\n"
            "  <link name=\"base\">\n"
            "    <inertial><mass value=\"0\"/>"
            "<inertia ixx=\"0\" ixy=\"0\" ixz=\"0\" iyy=\"0\" iyz=\"0\" izz=\"0\"/></inertial>\n"
            "  </link>\n"
            + joint(1, "base", 0.0) + link(1) + joint(2, "link1", v["l1"]) + link(2)
            + "</robot>\n")


def two_link_urdf_path() -> Path:
    """Path of the packaged ``two_link.urdf``, the text of :func:`two_link_urdf_text`
    for :data:`TWO_LINK_PARAMS`."""
    return Path(__file__).resolve().parent / "data" / _URDF_NAME


class TwoLinkBullet(OwnsClient):
    r"""The two-link arm in a headless PyBullet client of its own.

    Set up as pandalab sets up the Panda: inertia from the file
    (``URDF_USE_INERTIA_FROM_FILE``), zero damping on every link, the default
    velocity motors disabled, gravity :math:`(0, 0, -g)` set in this client (the
    dynamics queries use the client's gravity), Python lists to every
    ``calculate*`` call.

    Parameters
    ----------
    params : mapping
        As :data:`TWO_LINK_PARAMS` (the default, which loads the packaged URDF);
        other values are written to a temporary URDF.
    dt : float
        Time step [s].

    Examples
    --------
    >>> from pandalab.symbolic import lambdify_dynamics, planar_arm
    >>> with TwoLinkBullet() as arm:
    ...     M = arm.mass_matrix([0.3, -0.5])
    >>> symbolic = lambdify_dynamics(planar_arm(2), TWO_LINK_PARAMS)
    >>> bool(np.allclose(M, symbolic.M([0.3, -0.5])))
    True
    """

    n = 2

    def __init__(self, params: Mapping[str, float] = TWO_LINK_PARAMS, dt: float = 1e-3):
        g = as_positive(params.get("g", TWO_LINK_PARAMS["g"]), "g", upper=100.0)
        self.dt = as_positive(dt, "dt", upper=0.01)
        text = two_link_urdf_text(params)
        self._client = p.connect(p.DIRECT)
        c = self._client
        p.setGravity(0.0, 0.0, -g, physicsClientId=c)
        p.setTimeStep(self.dt, physicsClientId=c)
        flags = p.URDF_USE_INERTIA_FROM_FILE
        if text == two_link_urdf_text(TWO_LINK_PARAMS):
            self.body = p.loadURDF(str(two_link_urdf_path()), useFixedBase=True, flags=flags,
                                   physicsClientId=c)
        else:
            with tempfile.TemporaryDirectory() as folder:
                path = Path(folder) / _URDF_NAME
                path.write_text(text)
                self.body = p.loadURDF(str(path), useFixedBase=True, flags=flags,
                                       physicsClientId=c)
        for link in range(-1, self.n):
            p.changeDynamics(self.body, link, linearDamping=0.0, angularDamping=0.0,
                             jointDamping=0.0, physicsClientId=c)
        p.setJointMotorControlArray(self.body, list(range(self.n)), p.VELOCITY_CONTROL,
                                    forces=[0.0] * self.n, physicsClientId=c)

    @property
    def client(self) -> int:
        if self._client is None:
            raise SimulationClosedError("this TwoLinkBullet is closed; create a new one")
        return self._client

    def _list(self, x, name: str) -> list[float]:
        return as_vector(x, name, self.n).tolist()

    def mass_matrix(self, q) -> np.ndarray:
        """``calculateMassMatrix``, shape (2, 2) [kg m^2]."""
        return np.array(p.calculateMassMatrix(self.body, self._list(q, "q"),
                                              physicsClientId=self.client))

    def inverse_dynamics(self, q, dq, ddq) -> np.ndarray:
        """``calculateInverseDynamics``, shape (2,) [N m]."""
        return np.array(p.calculateInverseDynamics(
            self.body, self._list(q, "q"), self._list(dq, "dq"), self._list(ddq, "ddq"),
            physicsClientId=self.client))

    def gravity(self, q) -> np.ndarray:
        """Gravity torques, inverse dynamics at rest, shape (2,) [N m]."""
        return self.inverse_dynamics(q, [0.0, 0.0], [0.0, 0.0])

    def reset(self, q, dq=(0.0, 0.0)) -> None:
        """Put the arm at angles ``q`` [rad] with velocities ``dq`` [rad/s]."""
        for j, (qj, dqj) in enumerate(zip(self._list(q, "q"), self._list(dq, "dq"),
                                          strict=True)):
            p.resetJointState(self.body, j, qj, dqj, physicsClientId=self.client)

    def step(self, tau) -> None:
        """Apply the joint torques ``tau`` [N m] for one time step."""
        p.setJointMotorControlArray(self.body, list(range(self.n)), p.TORQUE_CONTROL,
                                    forces=self._list(tau, "tau"), physicsClientId=self.client)
        p.stepSimulation(physicsClientId=self.client)

    @property
    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles (2,) [rad] and velocities (2,) [rad/s]."""
        states = p.getJointStates(self.body, list(range(self.n)), physicsClientId=self.client)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])


__all__ = ["TWO_LINK_PARAMS", "TwoLinkBullet", "two_link_urdf_path", "two_link_urdf_text"]
