r"""The Franka Emika Panda: limits, frames, identified inertials and its URDF.

Data sources (copied into ``pandalab/data``):

* ``panda_inertial_gaz2019.csv``: link masses, centres of mass and inertia
  tensors identified by Gaz, Cognetti, Oliva, Robuffo Giordano and De Luca,
  IEEE RA-L 4(4), 2019 (supplementary Tables VIII-IX); hand and finger values
  from ``franka_description``.
* ``panda_friction_gaz2019.csv``: the joint friction identified in the same work.
* ``panda_limits.csv``: joint limits from ``franka_description`` and libfranka.

**How link7 and the hand are split.** The paper does not say whether its link-7
row includes a hand; ``franka_description`` uses that row (0.74 kg) for the bare
link and adds the 0.73 kg hand as a body of its own, which is what the
identified mass suggests (link 7 alone is the size of link 5, 1.2 kg, less the
flange). pandalab follows ``franka_description``: ``panda_link7`` carries the
identified link-7 row, ``panda_hand`` (rigidly fixed 0.107 m further along z,
rotated by -45 deg) carries the hand row, and each finger its own row. The
dynamics of joint 7 therefore see link7 + hand + fingers, 1.49 kg in all; a test
checks the split in the generated URDF and in the loaded body.

The URDF is generated at run time from ``pybullet_data/franka_panda/panda.urdf``
(its meshes and joint frames, which are the modified-DH frames of the data) with
the identified inertials and the limits above, and written once per content
hash under the system's temporary folder.
"""

from __future__ import annotations

import csv
import functools
import hashlib
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

N_JOINTS = 7
"""Number of arm joints."""

JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, N_JOINTS + 1))
"""URDF names of the arm joints, ``panda_joint1`` to ``panda_joint7``."""
FINGER_JOINT_NAMES = ("panda_finger_joint1", "panda_finger_joint2")
"""URDF names of the two finger joints."""
FINGER_OPENING_MAX = 0.04
"""Travel of each finger [m]. The hand opens to 0.08 m."""

RATED_PAYLOAD_KG = 3.0
"""The Panda's rated payload [kg]."""

GRAVITY = np.array([0.0, 0.0, -9.81])
"""Gravity in the world frame [m/s^2]."""

Q_READY = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
"""Franka's "ready" pose [rad], elbow up, the hand pointing down in front of the base."""

GRASP_OFFSET = 0.105
"""Distance from the hand frame to the grasp point along the hand's z [m] (the
``panda_grasptarget`` frame of the URDF, between the fingertips)."""

T_HAND_CAMERA = np.array([
    [1.0, 0.0, 0.0, 0.06],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.04],
    [0.0, 0.0, 0.0, 1.0],
])
"""Pose of the eye-in-hand camera in the hand frame [m], shape (4, 4).

6 cm off the fingers' plane along the hand's x and 4 cm down, looking along the
hand's z (the approach direction), image rows along the hand's x: the fingers stay
out of a 58 deg field of view."""


def _data_file(name: str) -> Path:
    return Path(str(resources.files("pandalab") / "data" / name))


def _read_csv(name: str) -> list[dict[str, str]]:
    with open(_data_file(name), newline="") as f:
        rows = [line for line in f if not line.startswith("#")]
    return list(csv.DictReader(rows))


@dataclass(frozen=True)
class JointLimits:
    """Joint limits of the arm, each of shape (7,)."""

    #: Lower joint angles [rad].
    q_min: np.ndarray
    #: Upper joint angles [rad].
    q_max: np.ndarray
    #: Largest joint speeds [rad/s].
    dq_max: np.ndarray
    #: Largest joint accelerations [rad/s^2].
    ddq_max: np.ndarray
    #: Largest joint torques [N m].
    tau_max: np.ndarray


@dataclass(frozen=True)
class LinkInertial:
    """Inertial parameters of one link, in its URDF link frame."""

    #: URDF name of the link.
    name: str
    #: Mass of the link [kg].
    mass: float
    #: Centre of mass in the link frame, (3,) [m].
    com: np.ndarray
    #: About the centre of mass, axes of the link frame, (3, 3) [kg m^2].
    inertia: np.ndarray


@dataclass(frozen=True)
class FrictionParameters:
    """Identified joint friction (Gaz 2019), each of shape (7,).

    ``tau_f = phi1 / (1 + exp(-phi2 (dq + phi3))) - phi1 / (1 + exp(-phi2 phi3))``.
    """

    #: Friction amplitudes [N m].
    phi1: np.ndarray
    #: Slopes of the sigmoid [s/rad].
    phi2: np.ndarray
    #: Velocity offsets of the sigmoid [rad/s].
    phi3: np.ndarray


@functools.cache
def joint_limits() -> JointLimits:
    """The Panda's joint limits from ``panda_limits.csv``."""
    return _read_joint_limits("panda_limits.csv")


def _read_joint_limits(name: str) -> JointLimits:
    """The :class:`JointLimits` in the package's data file ``name`` (one row per
    joint, a column per field), read-only."""
    rows = _read_csv(name)
    cols = {k: np.array([float(r[k]) for r in rows]) for k in rows[0] if k != "joint"}
    for arr in cols.values():
        arr.setflags(write=False)
    return JointLimits(**cols)


@functools.cache
def inertials() -> dict[str, LinkInertial]:
    """Identified inertial parameters of every link, keyed by URDF link name."""
    out = {}
    for r in _read_csv("panda_inertial_gaz2019.csv"):
        f = {k: float(v) for k, v in r.items() if k != "link"}
        inertia = np.array([
            [f["ixx"], f["ixy"], f["ixz"]],
            [f["ixy"], f["iyy"], f["iyz"]],
            [f["ixz"], f["iyz"], f["izz"]],
        ])
        com = np.array([f["com_x"], f["com_y"], f["com_z"]])
        out[r["link"]] = LinkInertial(r["link"], f["mass"], com, inertia)
    return out


@functools.cache
def friction_parameters() -> FrictionParameters:
    """Identified joint friction from ``panda_friction_gaz2019.csv``."""
    rows = _read_csv("panda_friction_gaz2019.csv")
    return FrictionParameters(*(np.array([float(r[k]) for r in rows])
                                for k in ("phi1", "phi2", "phi3")))


def coulomb_friction_levels() -> np.ndarray:
    r"""Dry-friction level per joint [N m]: half the span of Gaz's model.

    Gaz's sigmoid goes from :math:`-\phi_1 s_0` at large negative velocity to
    :math:`\phi_1 (1 - s_0)` at large positive velocity, with
    :math:`s_0 = 1 / (1 + e^{-\phi_2 \phi_3})`: two levels of different size
    wherever :math:`\phi_3 \ne 0` (joint 3: +0.39 and -0.25 N m). The symmetric
    Coulomb level is the mean of their magnitudes, exactly :math:`\mu_j =
    \phi_{1,j} / 2`.
    """
    return friction_parameters().phi1 / 2


def pybullet_panda_dir() -> Path:
    """Folder of the Panda in the installed ``pybullet_data``."""
    import pybullet_data

    return Path(pybullet_data.getDataPath()) / "franka_panda"


def _set_inertial(link: ET.Element, p: LinkInertial) -> None:
    inertial = link.find("inertial")
    inertial.find("origin").attrib.update(
        xyz=" ".join(f"{v:.9g}" for v in p.com), rpy="0 0 0")
    inertial.find("mass").set("value", f"{p.mass:.9g}")
    names = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
    index = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
    inertial.find("inertia").attrib.update(
        {k: f"{p.inertia[ij]:.9g}" for k, ij in zip(names, index, strict=True)})


def _exact_angles(rpy: str) -> str:
    """Angles that are multiples of pi/4 to the 12 digits written in pybullet_data's
    URDF ("1.57079632679") in full double precision, as in ``MDH_TABLE``: the chain
    and the frames computed from it then agree to rounding, not to 5e-12 rad."""
    angles = []
    for value in map(float, rpy.split()):
        eighths = round(value / (np.pi / 4))
        exact = eighths * (np.pi / 4)
        angles.append(repr(exact) if abs(value - exact) < 1e-10 else repr(value))
    return " ".join(angles)


def urdf_text() -> str:
    """The Panda URDF with identified inertials, Franka's limits, absolute mesh paths."""
    src = pybullet_panda_dir()
    root = ET.parse(src / "panda.urdf").getroot()
    params = inertials()
    for link in root.iter("link"):
        name = link.get("name")
        if name in params:
            _set_inertial(link, params[name])
        elif link.find("inertial") is not None:
            # Frame-only links (link8, grasptarget) carry a placeholder inertia of
            # 0.1 kg m^2 in pybullet_data that Bullet adds to joint 7 despite zero mass.
            _set_inertial(link, LinkInertial(name, 0.0, np.zeros(3), np.zeros((3, 3))))
    for origin in root.iter("origin"):
        if "rpy" in origin.attrib:
            origin.set("rpy", _exact_angles(origin.get("rpy")))
    for mesh in root.iter("mesh"):
        rel = mesh.get("filename").removeprefix("package://")
        mesh.set("filename", str(src / rel))
    limits = joint_limits()
    for joint in root.iter("joint"):
        name = joint.get("name")
        if name in JOINT_NAMES:
            i = JOINT_NAMES.index(name)
            joint.find("limit").attrib.update(
                lower=f"{limits.q_min[i]}", upper=f"{limits.q_max[i]}",
                velocity=f"{limits.dq_max[i]}", effort=f"{limits.tau_max[i]}")
        mimic = joint.find("mimic")
        if mimic is not None:  # Bullet ignores <mimic>; the sim couples the fingers itself
            joint.remove(mimic)
    return ET.tostring(root, encoding="unicode")


@functools.cache
def urdf_path() -> Path:
    """Path of the generated URDF (written once, atomically, per content hash).

    A file already there is used only if its content is what would be written (a
    file damaged since, e.g. truncated by a full disk, is written again).
    """
    from pandalab._lifetime import write_atomic  # pybullet only when a URDF is needed

    text = urdf_text()
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    folder = Path(tempfile.gettempdir()) / f"pandalab-urdf-{digest}"
    path = folder / "panda.urdf"
    if not _has_content(path, text):
        folder.mkdir(parents=True, exist_ok=True)
        write_atomic(path, text)
    return path


def _has_content(path: Path, text: str) -> bool:
    try:
        return path.read_text(encoding="utf-8") == text
    except (OSError, UnicodeDecodeError):
        return False
