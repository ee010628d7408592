"""Replays of the Panda as self-contained web pages, and the course's standard plots.

**Why no meshcat server.** ``meshcat.Visualizer()`` spawns a ZeroMQ/tornado server
process, which a crashed or interrupted kernel leaves orphaned, and whose scene
lives only as long as that process.  A course page needs the opposite: a file that
renders anywhere, offline, forever.  So this module builds meshcat's scene
commands itself (``meshcat.geometry``, ``meshcat.commands``,
``meshcat.animation``), packs them with msgpack exactly as the server does for
its ``static_html()`` and writes one HTML page that inlines the viewer's
JavaScript and replays the commands: no server, no network, no CDN.

The robot is drawn with the collision meshes of ``pybullet_data`` (0.4 MB; the
visual meshes are 9 MB).  Link poses come from PyBullet's forward kinematics in a
private DIRECT client, so the replay shows exactly the frames the simulation uses.
"""

from __future__ import annotations

import base64
import functools
import json
import os
import re
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import meshcat
import meshcat.animation as mc_animation
import meshcat.commands as mc_commands
import meshcat.geometry as mc_geometry
import meshcat.path as mc_path
import meshcat.transformations as mc_tf
import numpy as np
import umsgpack
from IPython.display import HTML

from pandalab import robot
from pandalab._checks import as_positive
from pandalab._pybullet import p
from pandalab.sim import TABLE_CENTRE, TABLE_SIZE, CameraImage

if TYPE_CHECKING:
    from matplotlib.axes import Axes

LINK_RGB = (0.90, 0.90, 0.92)
"""Colour of the arm links (white-grey, as the real arm)."""

HAND_RGB = (0.22, 0.22, 0.25)
"""Colour of the hand and fingers."""

TABLE_RGB = (0.62, 0.53, 0.42)
"""Colour of the table."""

# The table drawn is the simulator's (pandalab.sim.TABLE_SIZE, TABLE_CENTRE).

ROBOT_PATH = "/meshcat/panda"
"""Scene path of the robot; link ``L`` is animated at ``ROBOT_PATH/L``."""

BOX_PATH = "/meshcat/boxes"
"""Scene path of the boxes; box ``B`` is at ``BOX_PATH/B``."""

# Camera placement in world coordinates [m]: front-right of the robot, slightly
# above the shoulder, looking at the middle of the workspace.
_CAMERA_POSITION = (1.3, 0.9, 0.8)
_CAMERA_TARGET = (0.3, 0.0, 0.35)

_NAME_RE = re.compile(r"[A-Za-z0-9_-]+")
_HAND_LINKS = ("panda_hand", "panda_leftfinger", "panda_rightfinger")

_PAGE = """<!DOCTYPE html>
<html>
<head>
<meta charset="utf-8">
<title>{title}</title>
<style>
body {{ margin: 0; }}
#meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
</style>
</head>
<body>
<div id="meshcat-pane"></div>
<script>
{viewer_js}
</script>
<script id="pandalab-commands" type="application/json">{commands}</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
// Decoded synchronously, in order: meshcat's own page fetches data URLs, whose
// promises may settle out of order, and the animation must follow its objects.
JSON.parse(document.getElementById("pandalab-commands").textContent).forEach(function (b64) {{
  var bin = atob(b64), bytes = new Uint8Array(bin.length);
  for (var i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  viewer.handle_command_bytearray(bytes);
}});
// The orbit target lives in the camera's parent frame, which is y-up.
viewer.controls.target.set({target});
viewer.controls.update();
</script>
</body>
</html>
"""


# --------------------------------------------------------------------- validation

def _check_finite(arr: np.ndarray, name: str) -> None:
    bad = np.argwhere(~np.isfinite(arr))
    if bad.size:
        idx = tuple(int(i) for i in bad[0])
        where = ", ".join(map(str, idx))
        raise ValueError(f"{name}[{where}] = {arr[idx]} is not finite")


def _as_series(x, name: str, n: int, tail: tuple[int, ...] = ()) -> np.ndarray:
    """Return ``x`` as a finite float array of shape ``(n, *tail)`` or raise ValueError."""
    arr = np.asarray(x, dtype=float)
    if arr.shape != (n, *tail):
        dims = ", ".join(["N", *map(str, tail)])
        raise ValueError(f"{name} must have shape ({dims}) with N = {n}, got {arr.shape}")
    _check_finite(arr, name)
    return arr


def _as_times(times) -> np.ndarray:
    t = np.asarray(times, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"times must have shape (N,) with N >= 1, got {t.shape}")
    _check_finite(t, "times")
    steps = np.diff(t)
    if np.any(steps <= 0):
        i = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise ValueError(f"times must be strictly increasing, but times[{i}] = {t[i]} "
                         f"<= times[{i - 1}] = {t[i - 1]}")
    return t


def _as_track(x, name: str, width: int) -> np.ndarray:
    """A constant ``(width,)`` or per-sample ``(N, width)`` finite float array."""
    arr = np.asarray(x, dtype=float)
    if arr.shape != (width,) and (arr.ndim != 2 or arr.shape[1] != width):
        raise ValueError(f"{name} must have shape (N, {width}) or ({width},), got {arr.shape}")
    _check_finite(arr, name)
    return arr


def _check_name(name: str, what: str) -> None:
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name):
        raise ValueError(f"{what} must be letters, digits, '-' and '_' only, got {name!r}")


# ------------------------------------------------------------------------- boxes

@dataclass(frozen=True)
class BoxTrack:
    """A box that moves with the replay, e.g. a grasped object.

    Parameters
    ----------
    name : str
        Scene name (letters, digits, ``-``, ``_``), unique within a replay.
    size : tuple of float, shape (3,)
        Extent along the box's x, y, z [m].
    colour : tuple of float, shape (3,)
        RGB in [0, 1].
    positions : ndarray, shape (N, 3) or (3,)
        Centre in the world frame at each recorded time, or constant [m].
    quaternions : ndarray, shape (N, 4) or (4,), or None
        Orientation as (x, y, z, w), PyBullet's order; normalised here.
        ``None`` keeps the box axis-aligned.

    Examples
    --------
    >>> box = BoxTrack("cube", (0.05, 0.05, 0.05), (0.8, 0.2, 0.2), [0.5, 0.0, 0.025])
    >>> box.quaternions
    array([0., 0., 0., 1.])
    """

    name: str
    size: tuple
    colour: tuple
    positions: np.ndarray
    quaternions: np.ndarray | None = None

    def __post_init__(self):
        _check_name(self.name, "BoxTrack.name")
        size = np.asarray(self.size, dtype=float)
        if size.shape != (3,) or not np.all(np.isfinite(size)) or np.any(size <= 0):
            raise ValueError(f"BoxTrack.size must be 3 positive lengths [m], got {self.size}")
        colour = np.asarray(self.colour, dtype=float)
        if colour.shape != (3,) or not np.all((colour >= 0) & (colour <= 1)):
            raise ValueError(f"BoxTrack.colour must be 3 values in [0, 1], got {self.colour}")
        quats = _as_track([0.0, 0.0, 0.0, 1.0] if self.quaternions is None else self.quaternions,
                          "BoxTrack.quaternions", 4)
        norms = np.linalg.norm(quats, axis=-1, keepdims=True)
        if np.any(norms < 1e-9):
            raise ValueError("BoxTrack.quaternions must be non-zero")
        # Frozen dataclass: store the validated arrays once, at construction.
        object.__setattr__(self, "size", tuple(size.tolist()))
        object.__setattr__(self, "colour", tuple(colour.tolist()))
        object.__setattr__(self, "positions", _as_track(self.positions, "BoxTrack.positions", 3))
        object.__setattr__(self, "quaternions", quats / norms)

    @property
    def moves(self) -> bool:
        """Whether the box has per-sample poses."""
        return self.positions.ndim == 2 or self.quaternions.ndim == 2


def _check_boxes(boxes: Sequence[BoxTrack], n: int) -> None:
    names = set()
    for box in boxes:
        if not isinstance(box, BoxTrack):
            raise ValueError(f"boxes must hold BoxTrack objects, got {type(box).__name__}")
        if box.name in names:
            raise ValueError(f"boxes: duplicate name {box.name!r}")
        names.add(box.name)
        for field in ("positions", "quaternions"):
            arr = getattr(box, field)
            if arr.ndim == 2 and len(arr) != n:
                raise ValueError(f"boxes[{box.name!r}].{field} must have N = {n} rows "
                                 f"(one per time), got {arr.shape}")


# ------------------------------------------------------------ robot and kinematics

@dataclass(frozen=True)
class _LinkMesh:
    link: str
    obj_text: str
    origin: np.ndarray   # mesh frame in the link frame, (4, 4)


def _origin_matrix(origin: ET.Element | None) -> np.ndarray:
    if origin is None:
        return np.eye(4)
    xyz = [float(v) for v in origin.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in origin.get("rpy", "0 0 0").split()]
    T = mc_tf.euler_matrix(*rpy, axes="sxyz")   # URDF rpy: fixed axes x, y, z
    T[:3, 3] = xyz
    return T


@functools.cache
def _link_meshes() -> tuple[_LinkMesh, ...]:
    """Collision mesh and its origin for every link that has one, from the URDF.

    Read from the URDF rather than ``getCollisionShapeData``, which reports the
    collision frame relative to the link's inertial frame, not its URDF frame.
    """
    root = ET.parse(robot.urdf_path()).getroot()
    out = []
    for link in root.iter("link"):
        collision = link.find("collision")
        if collision is None:
            continue
        mesh = collision.find("geometry/mesh")
        out.append(_LinkMesh(link.get("name"), Path(mesh.get("filename")).read_text(),
                             _origin_matrix(collision.find("origin"))))
    return tuple(out)


def _link_poses(q: np.ndarray, fingers: np.ndarray) -> dict[str, np.ndarray]:
    """World poses of the moving links at each frame, ``(M, 7)`` rows of (x, y, z, quat xyzw).

    The base link (``panda_link0``) is fixed at the origin and is not returned.
    """
    client = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(robot.urdf_path()), useFixedBase=True,
                          flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client)
        info = [p.getJointInfo(body, j, physicsClientId=client)
                for j in range(p.getNumJoints(body, physicsClientId=client))]
        joint_index = {i[1].decode(): i[0] for i in info}
        link_index = {i[12].decode(): i[0] for i in info}
        arm = [joint_index[n] for n in robot.JOINT_NAMES]
        hand = [joint_index[n] for n in robot.FINGER_JOINT_NAMES]
        names = [m.link for m in _link_meshes() if m.link in link_index]
        indices = [link_index[n] for n in names]
        poses = np.empty((len(names), len(q), 7))
        for k in range(len(q)):
            for j, value in zip(arm, q[k].tolist(), strict=True):
                p.resetJointState(body, j, value, physicsClientId=client)
            for j in hand:
                p.resetJointState(body, j, float(fingers[k]), physicsClientId=client)
            states = p.getLinkStates(body, indices, computeForwardKinematics=True,
                                     physicsClientId=client)
            poses[:, k] = [(*s[4], *s[5]) for s in states]
    finally:
        p.disconnect(physicsClientId=client)
    return dict(zip(names, poses, strict=True))


# --------------------------------------------------------------- scene commands

def _frame_indices(times: np.ndarray, fps: float) -> np.ndarray:
    """Index of the recorded sample nearest to each replay frame ``times[0] + k / fps``.

    There are ``ceil(duration * fps)`` frames, so 10 s at 30 fps gives 300, whether
    the recording ends at 10 s or one step before it.

    >>> _frame_indices(np.array([0.0, 0.04, 0.05, 0.1]), fps=20.0)
    array([0, 2])
    """
    if len(times) == 1:
        return np.zeros(1, dtype=int)
    n_frames = max(1, int(np.ceil((times[-1] - times[0]) * fps - 1e-9)))
    t = times[0] + np.arange(n_frames) / fps
    right = np.clip(np.searchsorted(times, t), 1, len(times) - 1)
    left = right - 1
    return np.where(t - times[left] <= times[right] - t, left, right)


def _rgb_hex(rgb: Sequence[float]) -> int:
    r, g, b = (int(round(255 * c)) for c in rgb)
    return (r << 16) | (g << 8) | b


def _pose_matrix(pose: np.ndarray) -> np.ndarray:
    """(x, y, z, qx, qy, qz, qw) as a 4x4 homogeneous transform."""
    x, y, z, w = pose[3:]
    T = mc_tf.quaternion_matrix([w, x, y, z])   # meshcat's quaternions are (w, x, y, z)
    T[:3, 3] = pose[:3]
    return T


def _path(path: str) -> mc_path.Path:
    return mc_path.Path(tuple(path.strip("/").split("/")))


def _clip(poses: np.ndarray, fps: float) -> mc_animation.AnimationClip:
    """Keyframes at every frame (time in frames, as three.js's clip parser expects)."""
    frames = list(range(len(poses)))
    return mc_animation.AnimationClip(tracks={
        "position": mc_animation.AnimationTrack(
            "position", "vector3", frames, poses[:, :3].tolist()),
        "quaternion": mc_animation.AnimationTrack(
            "quaternion", "quaternion", frames, poses[:, 3:].tolist()),
    }, fps=fps)


def _robot_commands() -> list:
    cmds = []
    for mesh in _link_meshes():
        colour = HAND_RGB if mesh.link in _HAND_LINKS else LINK_RGB
        path = _path(f"{ROBOT_PATH}/{mesh.link}/collision")
        cmds.append(mc_commands.SetObject(
            mc_geometry.MeshGeometry(mesh.obj_text, "obj"),
            mc_geometry.MeshPhongMaterial(color=_rgb_hex(colour)), path))
        cmds.append(mc_commands.SetTransform(mesh.origin, path))
    return cmds


def _box_object(path: str, size, colour) -> mc_commands.SetObject:
    return mc_commands.SetObject(mc_geometry.Box(list(size)),
                                 mc_geometry.MeshPhongMaterial(color=_rgb_hex(colour)),
                                 _path(path))


def _view_commands(table: bool) -> list:
    x, y, z = _CAMERA_POSITION
    cmds = [
        # The default camera hangs under a frame rotated to y-up: world (x, y, z)
        # is (x, z, -y) there.
        mc_commands.SetProperty("position", [x, z, -y],
                                _path("/Cameras/default/rotated/<object>")),
        # The axes helper at the origin pokes out of the base link.
        mc_commands.SetProperty("visible", False, _path("/Axes")),
    ]
    if table:
        table_pose = np.eye(4)
        table_pose[:3, 3] = TABLE_CENTRE
        cmds += [
            # The grid lies in z = 0, the table top: hide it to avoid z-fighting.
            mc_commands.SetProperty("visible", False, _path("/Grid")),
            _box_object("/meshcat/table", TABLE_SIZE, TABLE_RGB),
            mc_commands.SetTransform(table_pose, _path("/meshcat/table")),
        ]
    return cmds


def _scene_commands(times, q, fingers, boxes, fps, table) -> list:
    idx = _frame_indices(times, fps)
    animation = mc_animation.Animation(default_framerate=fps)
    for link, poses in _link_poses(q[idx], fingers[idx]).items():
        animation.clips[_path(f"{ROBOT_PATH}/{link}")] = _clip(poses, fps)
    cmds = _view_commands(table) + _robot_commands()
    for box in boxes:
        path = f"{BOX_PATH}/{box.name}"
        cmds.append(_box_object(path, box.size, box.colour))
        n = len(times)
        poses = np.hstack([np.broadcast_to(box.positions, (n, 3)),
                           np.broadcast_to(box.quaternions, (n, 4))])
        if box.moves:
            animation.clips[_path(path)] = _clip(poses[idx], fps)
        else:
            cmds.append(mc_commands.SetTransform(_pose_matrix(poses[0]), _path(path)))
    # Last: the animation binds to scene nodes that must exist by then.
    cmds.append(mc_commands.SetAnimation(animation, play=True, repetitions=1))
    return cmds


@functools.cache
def _viewer_js() -> str:
    return (Path(meshcat.viewer_assets_path()) / "dist" / "main.min.js").read_text()


def _pack(command) -> str:
    # three.js keeps keyframes in Float32Array, so single precision loses nothing
    # on screen and halves the animation's size.
    data = umsgpack.packb(command.lower(), force_float_precision="single")
    return base64.b64encode(data).decode("ascii")


# ------------------------------------------------------------------- public API

def replay_html(times, q, *, fingers=None, boxes: Sequence[BoxTrack] = (),
                fps: float = 30.0, table: bool = True) -> str:
    """A self-contained HTML page that replays a recorded motion of the Panda.

    The page inlines meshcat's viewer (0.85 MB) and the robot's collision meshes and
    loads nothing from the network; no meshcat server is started.

    Parameters
    ----------
    times : array_like, shape (N,)
        Recording times, strictly increasing [s].
    q : array_like, shape (N, 7)
        Arm joint positions [rad].
    fingers : array_like, shape (N,), optional
        Opening of each finger [m], 0 (closed) to 0.04; default fully open.
    boxes : sequence of BoxTrack
        Boxes drawn with the robot, moving or fixed.
    fps : float
        Frame rate of the replay [1/s]; frame ``k`` shows the recorded sample
        nearest to ``times[0] + k / fps``, so 10 s at 30 fps is 300 frames.
    table : bool
        Draw a 1.2 m x 1.6 m table with its top at z = 0 under the robot.

    Returns
    -------
    str
        The HTML page.

    Raises
    ------
    ValueError
        If an argument has the wrong shape, is not finite, or ``times`` is not
        strictly increasing; the message names the argument.

    Examples
    --------
    >>> html = replay_html([0.0, 1.0], np.tile(robot.Q_READY, (2, 1)))
    >>> html.startswith("<!DOCTYPE html>"), "MeshCat.Viewer" in html
    (True, True)
    """
    t = _as_times(times)
    n = len(t)
    q_arr = _as_series(q, "q", n, (robot.N_JOINTS,))
    f_arr = (np.full(n, robot.FINGER_OPENING_MAX) if fingers is None
             else _as_series(fingers, "fingers", n))
    _check_boxes(boxes, n)
    fps = as_positive(fps, "fps")
    cmds = _scene_commands(t, q_arr, f_arr, boxes, fps, table)
    target = _CAMERA_TARGET[0], _CAMERA_TARGET[2], -_CAMERA_TARGET[1]
    return _PAGE.format(title="pandalab replay", viewer_js=_viewer_js(),
                        commands=json.dumps([_pack(c) for c in cmds]),
                        target=", ".join(map(str, target)))


def write_replay(path: str | os.PathLike, times, q, **kw) -> Path:
    """Write :func:`replay_html` to ``path`` atomically; return the path.

    The page is written to a temporary file in the same folder and renamed over
    ``path``, so a reader (or a book build) never sees half a file.  Missing
    parent folders are created.  ``kw`` are the keyword arguments of
    :func:`replay_html`.
    """
    path = Path(path)
    html = replay_html(times, q, **kw)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(html)
        # mkstemp creates the file 0600; a published page must be world-readable.
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise
    return path


def _book_root(start: Path) -> Path | None:
    for folder in (start, *start.parents):
        if (folder / "_config.yml").is_file():
            return folder
    return None


def embed_replay(name: str, times, q, *, height: int = 480, **kw) -> HTML:
    """Write a replay for a Jupyter Book page and return an iframe showing it.

    Inside a book (a ``_config.yml`` in the working directory or above it) the
    page goes to ``<book>/_extra/replays/<name>.html``, which the book publishes
    as ``<site>/replays/<name>.html``; the iframe's ``src`` is relative to the
    notebook's folder, so it works both in the built site and in Jupyter.
    Outside a book the page is written to ``<cwd>/<name>.html``.

    Parameters
    ----------
    name : str
        File name without extension: letters, digits, ``-`` and ``_``.
    times, q
        As for :func:`replay_html`.
    height : int
        Height of the iframe [px].
    **kw
        Further keyword arguments of :func:`replay_html`.

    Returns
    -------
    IPython.display.HTML
        ``<iframe src=... loading="lazy">`` for the notebook's output.
    """
    _check_name(name, "name")
    height = int(as_positive(height, "height"))
    cwd = Path.cwd().resolve()
    book = _book_root(cwd)
    if book is None:
        write_replay(cwd / f"{name}.html", times, q, **kw)
        src = f"{name}.html"
    else:
        write_replay(book / "_extra" / "replays" / f"{name}.html", times, q, **kw)
        rel = "/".join([".."] * len(cwd.relative_to(book).parts)) or "."
        src = f"{rel}/replays/{name}.html"
    # Wrapped in a div because IPython warns about HTML that starts with "<iframe".
    return HTML(f'<div><iframe src="{src}" loading="lazy" width="100%" height="{height}" '
                f'style="border: 0"></iframe></div>')


# ---------------------------------------------------------------------- plots

def _new_axes(ax: Axes | None) -> Axes:
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt  # deferred: importing viz must not pick a backend

    return plt.subplots()[1]


def plot_joint_series(t, Y, *, ax: Axes | None = None, ylabel: str = "",
                      title: str | None = None, labels: Sequence[str] | None = None) -> Axes:
    """Plot one line per joint against time.

    Parameters
    ----------
    t : array_like, shape (N,)
        Time [s].
    Y : array_like, shape (N, k)
        One column per joint (e.g. q [rad], torques [N m]).
    ax : matplotlib Axes, optional
        Where to draw; a new figure when None.
    ylabel, title : str
        Axis label (with its unit) and title.
    labels : sequence of str, length k, optional
        Legend entries; the joint numbers ``1 .. k`` (under the title "joint") by
        default. The legend stands in one row above the axes, never over the data.

    Returns
    -------
    matplotlib.axes.Axes
    """
    t = np.asarray(t, dtype=float)
    Y = np.asarray(Y, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"t must have shape (N,), got {t.shape}")
    if Y.ndim != 2 or len(Y) != len(t):
        raise ValueError(f"Y must have shape (N, k) with N = {len(t)}, got {Y.shape}")
    default = labels is None
    labels = [str(j + 1) for j in range(Y.shape[1])] if default else list(labels)
    if len(labels) != Y.shape[1]:
        raise ValueError(f"labels must have {Y.shape[1]} entries, got {len(labels)}")
    ax = _new_axes(ax)
    for column, label in zip(Y.T, labels, strict=True):
        ax.plot(t, column, label=label)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    if title is not None:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    legend_above(ax, ncol=min(len(labels), 7), title="joint" if default else None)
    return ax


def legend_above(ax: Axes, **kw) -> Axes:
    """A legend in a row above the axes, outside the data (``kw`` go to ``ax.legend``)."""
    ax.legend(**{"loc": "lower center", "bbox_to_anchor": (0.5, 1.0), "frameon": False,
                 "ncol": 4, "borderaxespad": 0.2, "columnspacing": 1.2,
                 "handlelength": 1.5, "title_fontsize": "small", **kw})
    return ax


def table(rows, columns: Sequence[str], *, formats: Sequence[str] | None = None):
    """A table as one Markdown output: the book renders it as one HTML table.

    Parameters
    ----------
    rows : iterable of sequences
        One sequence of cells per row, as many cells as ``columns``.
    columns : sequence of str
        Column headers (Markdown, e.g. ``"$\\hat m$ [kg]"``).
    formats : sequence of str, optional
        A format spec per column for numbers (e.g. ``".3f"``, ``".1%"``); strings
        and other cells are shown as they are.

    Returns
    -------
    IPython.display.Markdown

    Examples
    --------
    >>> rows = [("a", 1.23456), ("b", 2.0)]
    >>> print(table(rows, ["name", "value"], formats=["", ".2f"]).data)
    | name | value |
    |---|---|
    | a | 1.23 |
    | b | 2.00 |
    """
    from IPython.display import Markdown

    columns = list(columns)
    formats = [""] * len(columns) if formats is None else list(formats)
    if len(formats) != len(columns):
        raise ValueError(f"formats must have {len(columns)} entries, got {len(formats)}")

    def cell(value, spec: str) -> str:
        if spec and isinstance(value, int | float | np.integer | np.floating):
            return format(value, spec)
        return str(value).replace("|", "\\|")

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for i, row in enumerate(rows):
        row = list(row)
        if len(row) != len(columns):
            raise ValueError(f"row {i} has {len(row)} cells, columns has {len(columns)}")
        lines.append("| " + " | ".join(cell(v, f) for v, f in zip(row, formats,
                                                                    strict=True)) + " |")
    return Markdown("\n".join(lines))


def plot_matrix(A, *, ax: Axes | None = None, title: str | None = None,
                cmap: str = "RdBu_r") -> Axes:
    """Heat map of a matrix, colours symmetric about zero, indices from 1.

    Parameters
    ----------
    A : array_like, shape (m, n)
        The matrix, e.g. a mass matrix or a Jacobian.
    ax : matplotlib Axes, optional
        Where to draw; a new figure when None.
    title : str, optional
    cmap : str
        A diverging colour map, so that zero is the neutral colour.

    Returns
    -------
    matplotlib.axes.Axes
    """
    A = np.asarray(A, dtype=float)
    if A.ndim != 2:
        raise ValueError(f"A must have shape (m, n), got {A.shape}")
    vmax = float(np.nanmax(np.abs(A))) if np.any(np.isfinite(A)) else 0.0
    vmax = vmax if vmax > 0 else 1.0   # an all-zero matrix still needs a colour scale
    ax = _new_axes(ax)
    image = ax.imshow(A, cmap=cmap, vmin=-vmax, vmax=vmax)
    ax.figure.colorbar(image, ax=ax)
    ax.set_xticks(range(A.shape[1]), [str(j + 1) for j in range(A.shape[1])])
    ax.set_yticks(range(A.shape[0]), [str(i + 1) for i in range(A.shape[0])])
    if title is not None:
        ax.set_title(title)
    return ax


def box_footprint(box: BoxTrack) -> np.ndarray:
    """Corners of a box's outline seen from above, at its first pose [m].

    The convex hull of the eight corners projected on the table plane, counter-
    clockwise: the box's rectangle when it stands upright, its shadow when tilted.

    Returns
    -------
    ndarray, shape (k, 2)
        x, y of the outline's corners, 4 <= k <= 8.

    Examples
    --------
    >>> box = BoxTrack("cube", (0.2, 0.1, 0.05), (0.5, 0.5, 0.5), [0.5, 0.0, 0.025])
    >>> box_footprint(box).round(3)
    array([[ 0.4 , -0.05],
           [ 0.6 , -0.05],
           [ 0.6 ,  0.05],
           [ 0.4 ,  0.05]])
    """
    from scipy.spatial import ConvexHull

    from pandalab.kinematics import quat_xyzw_to_matrix

    position = box.positions if box.positions.ndim == 1 else box.positions[0]
    quaternion = box.quaternions if box.quaternions.ndim == 1 else box.quaternions[0]
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    corners = position + (signs * np.asarray(box.size) / 2) @ quat_xyzw_to_matrix(quaternion).T
    xy = corners[:, :2]
    hull = ConvexHull(xy)
    outline = xy[hull.vertices]           # counter-clockwise, from an arbitrary corner
    start = np.lexsort((outline[:, 0], outline[:, 1]))[0]    # lowest y, then lowest x
    return np.roll(outline, -start, axis=0)


def plot_top_view(boxes: Sequence[BoxTrack], *, ax: Axes | None = None,
                  title: str | None = None) -> Axes:
    """The scene seen from above: each box's footprint and the robot's base at the origin.

    Parameters
    ----------
    boxes : sequence of BoxTrack
        Drawn filled in their colour at their first pose, named in the legend.
    ax : matplotlib Axes, optional
        Where to draw; a new figure when None.
    title : str, optional

    Returns
    -------
    matplotlib.axes.Axes
        Equal scales in x and y [m], so that distances read true.
    """
    from matplotlib.patches import Polygon

    ax = _new_axes(ax)
    for box in boxes:
        if not isinstance(box, BoxTrack):
            raise ValueError(f"boxes must hold BoxTrack objects, got {type(box).__name__}")
        ax.add_patch(Polygon(box_footprint(box), closed=True, facecolor=box.colour,
                             edgecolor="k", lw=0.8, alpha=0.8, label=box.name))
    ax.plot(0.0, 0.0, "k^", ms=9, label="robot base")
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if title is not None:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    return ax


def mark_phases(ax: Axes, t, phase, names: Sequence[str], *, alpha: float = 0.08) -> Axes:
    """Shade every other phase of a time series and name each phase at the top.

    Parameters
    ----------
    ax : matplotlib Axes
        A plot against time [s], e.g. from :func:`plot_joint_series`.
    t : array_like, shape (N,)
        Time of each sample [s], increasing.
    phase : array_like of int, shape (N,)
        Index into ``names`` of each sample; a phase is a run of equal indices
        and lasts until the next one starts.
    names : sequence of str
        Phase names.
    alpha : float
        Opacity of the shading, in [0, 1].

    Returns
    -------
    matplotlib.axes.Axes
        ``ax``, with one text per phase that occurs.
    """
    t = np.asarray(t, dtype=float)
    phase = np.asarray(phase)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"t must have shape (N,) with N >= 1, got {t.shape}")
    if phase.shape != t.shape or not np.issubdtype(phase.dtype, np.integer):
        raise ValueError(f"phase must be integers of shape {t.shape}, got {phase.dtype} "
                         f"{phase.shape}")
    if phase.min() < 0 or phase.max() >= len(names):
        raise ValueError(f"phase holds indices from {phase.min()} to {phase.max()}, outside "
                         f"[0, {len(names) - 1}] for {len(names)} names")
    alpha = as_positive(alpha, "alpha", 1.0, allow_zero=True)
    starts = np.flatnonzero(np.r_[True, phase[1:] != phase[:-1]])
    ends = np.r_[t[starts[1:]], t[-1]]
    for k, (i, end) in enumerate(zip(starts, ends, strict=True)):
        if k % 2 == 0:
            ax.axvspan(t[i], end, color="k", alpha=alpha, lw=0)
        # x in data, y in axes coordinates: the labels stay at the top whatever the scale.
        ax.text((t[i] + end) / 2, 0.98, names[phase[i]], transform=ax.get_xaxis_transform(),
                ha="center", va="top", rotation=90, fontsize="x-small", color="0.3")
    return ax


def plot_rgbd(image: CameraImage, *, axes: Sequence[Axes] | None = None) -> Sequence[Axes]:
    """Show an RGB-D frame: the colour image beside the metric depth.

    Parameters
    ----------
    image : pandalab.sim.CameraImage
        A frame from :meth:`pandalab.sim.PandaSim.camera_image`.
    axes : pair of matplotlib Axes, optional
        Where to draw; a new figure with two panels when None.

    Returns
    -------
    pair of matplotlib.axes.Axes
    """
    if axes is None:
        import matplotlib.pyplot as plt  # deferred, as in _new_axes

        axes = plt.subplots(1, 2, figsize=(9, 3.4))[1]
    ax_rgb, ax_depth = axes
    ax_rgb.imshow(image.rgb)
    ax_rgb.set_title("colour")
    shown = ax_depth.imshow(image.depth, cmap="viridis")
    ax_depth.figure.colorbar(shown, ax=ax_depth, label="depth [m]")
    ax_depth.set_title("depth along the optical axis")
    for ax in axes:
        ax.set_xlabel("u [px]")
        ax.set_ylabel("v [px]")
    return axes


def plot_detection(image: CameraImage, detection, *, ax: Axes | None = None,
                   title: str | None = None) -> Axes:
    """The colour image with a detection's pixels outlined and its centroid marked.

    Parameters
    ----------
    image : pandalab.sim.CameraImage
    detection : pandalab.perception.Detection or None
        None draws the image alone, titled "no detection".
    ax : matplotlib Axes, optional
    title : str, optional

    Returns
    -------
    matplotlib.axes.Axes
    """
    ax = _new_axes(ax)
    ax.imshow(image.rgb)
    if detection is None:
        ax.set_title(title or "no detection")
        return ax
    ax.contour(detection.mask, levels=[0.5], colors="yellow", linewidths=1.0)
    # Pixel (row v, column u) has its centre at (u + 0.5, v + 0.5): imshow puts it at (u, v).
    ax.plot(detection.u - 0.5, detection.v - 0.5, "+", color="yellow", markersize=12)
    ax.set_title(title or f"{detection.n_pixels} pixels, depth {detection.depth:.3f} m")
    ax.set_xlabel("u [px]")
    ax.set_ylabel("v [px]")
    return ax


def _run_series(run, label: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``t``, ``q``, ``q_d`` of a run (anything with those attributes, e.g. a RunLog)."""
    t = np.asarray(run.t, dtype=float)
    q, q_d = np.asarray(run.q, dtype=float), np.asarray(run.q_d, dtype=float)
    if t.ndim != 1 or q.shape != (len(t), robot.N_JOINTS) or q_d.shape != q.shape:
        raise ValueError(f"run {label!r}: t must be (N,) and q, q_d (N, 7), got {t.shape}, "
                         f"{q.shape}, {q_d.shape}")
    return t, q, q_d


def plot_tracking_error(runs, *, ax: Axes | None = None, title: str | None = None) -> Axes:
    r"""Tracking error :math:`\|q(t) - q_d(t)\|_2` [rad] of several runs, log scale.

    Parameters
    ----------
    runs : mapping of str to run
        Legend label to a run with ``t`` (N,), ``q`` and ``q_d`` (N, 7), such as
        :class:`pandalab.control.RunLog`.
    ax : matplotlib Axes, optional
        Where to draw; a new figure when None.
    title : str, optional

    Returns
    -------
    matplotlib.axes.Axes
    """
    ax = _new_axes(ax)
    for label, run in runs.items():
        t, q, q_d = _run_series(run, label)
        ax.plot(t, np.linalg.norm(q - q_d, axis=1), label=label)
    ax.set_yscale("log", nonpositive="mask")   # the error is exactly 0 at the start
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\|q - q_d\|$ [rad]")
    if title is not None:
        ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize="small")
    return ax


def plot_cycle_times(interval, cycle_time, *, period: float = 1e-3,
                     axes: Sequence[Axes] | None = None) -> Sequence[Axes]:
    """Histograms of a real-time loop's timing, in microseconds, on log counts.

    Top, the wall-clock time between two states of the robot; bottom, the
    software's share of each cycle (state in to command out). The period is drawn
    dashed; values beyond twice it are counted in the last bin. Each panel names its
    median and 99th percentile.

    Parameters
    ----------
    interval, cycle_time : array_like, shape (K,)
        [s]; NaN entries (a first cycle with no interval) are left out.
    period : float
        The robot's control period [s].
    axes : two matplotlib Axes, optional
        Where to draw; a new column-wide figure when None.

    Returns
    -------
    list of matplotlib.axes.Axes
    """
    from pandalab import style

    period = as_positive(period, "period", 1.0)
    if axes is None:
        axes = style.column_figure(2, sharex=True)[1]
    top = 2e6 * period
    bins = np.linspace(0.0, top, 81)
    for ax, x, what in ((axes[0], interval, "time between states"),
                        (axes[1], cycle_time, "software's share of a cycle")):
        us = 1e6 * np.asarray(x, dtype=float)
        us = us[np.isfinite(us)]
        ax.hist(np.minimum(us, top), bins=bins)
        ax.axvline(1e6 * period, color="k", ls="--", lw=0.8)
        ax.set(yscale="log", ylabel="cycles", title=what)
        ax.text(0.99, 0.9, f"median {np.median(us):.0f} µs, 99th percentile "
                f"{np.percentile(us, 99):.0f} µs", transform=ax.transAxes, ha="right",
                va="top", fontsize="small")
    axes[1].set_xlabel("µs (longer values in the last bin)")
    return axes


def plot_law_and_command(t, tau, tau_command, joints: Sequence[int] = (1, 3), *,
                         axes: Sequence[Axes] | None = None) -> Sequence[Axes]:
    r"""The law's torque :math:`\tau` beside the command sent, :math:`\tau - \hat G(q)`,
    one panel per joint: what a robot that adds its own gravity receives.

    Parameters
    ----------
    t : array_like, shape (K,)
        [s].
    tau, tau_command : array_like, shape (K, 7)
        [N m].
    joints : sequence of int
        Joint indices, counted from 0 (the labels count from 1).
    axes : matplotlib Axes, one per joint, optional
        Where to draw; a new column-wide figure when None.

    Returns
    -------
    list of matplotlib.axes.Axes
    """
    from pandalab import style

    if axes is None:
        axes = style.column_figure(len(joints), sharex=True)[1]
    tau, tau_command = np.asarray(tau), np.asarray(tau_command)
    for ax, j in zip(axes, joints, strict=True):
        ax.plot(t, tau[:, j], label=r"the law's torque $\tau$")
        ax.plot(t, tau_command[:, j], label=r"the command $\tau - \hat G(q)$")
        ax.set_ylabel(f"joint {j + 1} [N m]")
    axes[-1].set_xlabel("t [s]")
    legend_above(axes[0], ncol=2)
    return axes


def plot_mass_estimate(runs, true_mass, *, band: float = 0.05, ax: Axes | None = None,
                       title: str | None = None) -> Axes:
    r"""Mass estimates :math:`\hat m(t)` of several runs beside the true masses.

    The true mass is drawn dashed with a shaded band of :math:`\pm` ``band`` times
    it: once, in black, when all runs share it; else per run, in the run's colour.

    Parameters
    ----------
    runs : mapping of str to run
        Legend label to a run with ``t`` (N,) and ``m_hat`` (N,) [kg], such as
        :class:`pandalab.control.RunLog`.
    true_mass : float or mapping of str to float
        The true payload [kg], one for all runs or one per label.
    band : float
        Relative half-width of the shaded band (0 draws none).
    ax : matplotlib Axes, optional
        Where to draw; a new figure when None.
    title : str, optional

    Returns
    -------
    matplotlib.axes.Axes
    """
    band = as_positive(band, "band", 1.0, allow_zero=True)
    shared = not hasattr(true_mass, "keys")
    masses = dict.fromkeys(runs, true_mass) if shared else true_mass
    ax = _new_axes(ax)

    def truth(m: float, colour) -> None:
        ax.axhline(m, color=colour, ls="--", lw=0.8)
        if band > 0 and m > 0:
            ax.axhspan(m * (1 - band), m * (1 + band), color=colour, alpha=0.12, lw=0)

    for label, run in runs.items():
        if label not in masses:
            raise ValueError(f"true_mass has no entry for run {label!r}")
        t, m_hat = np.asarray(run.t, dtype=float), np.asarray(run.m_hat, dtype=float)
        if t.ndim != 1 or m_hat.shape != t.shape:
            raise ValueError(f"run {label!r}: t and m_hat must both be (N,), got {t.shape} "
                             f"and {m_hat.shape}")
        (line,) = ax.plot(t, m_hat, label=label)
        if not shared:
            truth(float(masses[label]), line.get_color())
    if shared:
        truth(float(true_mass), "k")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\hat m$ [kg]")
    if title is not None:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    return ax


def plot_consistency(t, series, band, *, ax: Axes | None = None, ylabel: str = "NEES",
                     title: str | None = None, log: bool = True) -> Axes:
    r"""Run-averaged NEES (or NIS) per window, one line per filter, with its
    :math:`\chi^2` band shaded (:func:`pandalab.consistency.chi2_band`).

    Parameters
    ----------
    t : array_like, shape (W,)
        Time of each window [s] (its centre, say).
    series : mapping of str to array_like, shape (W,)
        Legend label to the filter's windowed average.
    band : (float, float)
        The band's ends, low and high: a consistent filter's average stays inside.
    ax : matplotlib Axes, optional
        Where to draw; a new figure when None.
    ylabel, title : str
        The y label and an optional title.
    log : bool
        A logarithmic y axis (default), for a NEES that may be orders of magnitude off.

    Returns
    -------
    matplotlib.axes.Axes

    Examples
    --------
    >>> import matplotlib
    >>> matplotlib.use("Agg")
    >>> ax = plot_consistency([0.05, 0.15], {"filter": [13.0, 15.0]}, (10.6, 17.9))
    >>> ax.get_yscale(), len(ax.lines)
    ('log', 1)
    """
    t = np.asarray(t, dtype=float)
    low, high = (float(v) for v in band)
    if not 0 < low < high:
        raise ValueError(f"band must be (low, high) with 0 < low < high, got {band}")
    ax = _new_axes(ax)
    ax.axhspan(low, high, color="0.5", alpha=0.2, lw=0, label="95 % band")
    for label, values in series.items():
        values = np.asarray(values, dtype=float)
        if values.shape != t.shape:
            raise ValueError(f"series {label!r} must have shape {t.shape}, got {values.shape}")
        ax.plot(t, values, "o-", ms=3, label=label)
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("$t$ [s]")
    ax.set_ylabel(ylabel)
    if title is not None:
        ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    legend_above(ax, ncol=min(len(series) + 1, 4))
    return ax


def plot_error_and_bound(n, error, bound, *, ax: Axes | None = None,
                         title: str | None = None) -> Axes:
    r"""An estimate's error beside the bound its covariance claims, against the number
    of measurements fused, on a log axis.

    ``error`` [m] is :math:`\|e\| = \|\hat p - p\|` after each of the ``n`` counts,
    ``bound`` [m] the radius of the filter's 95 % ellipsoid along the error,
    :math:`\sqrt{\chi^2_{3,0.95} / (u^\top P^{-1} u)}` with :math:`u = e/\|e\|`: the
    error is above it exactly when :math:`e^\top P^{-1} e > \chi^2_{3,0.95}`, the
    truth outside the ellipsoid. Both are plotted in mm.

    >>> import matplotlib
    >>> matplotlib.use("Agg")
    >>> ax = plot_error_and_bound([1, 2], [3e-3, 2e-3], [6e-3, 4e-3])
    >>> ax.get_yscale(), len(ax.lines)
    ('log', 2)
    """
    n = np.asarray(n, dtype=float)
    error, bound = (np.asarray(v, dtype=float) for v in (error, bound))
    if error.shape != n.shape or bound.shape != n.shape:
        raise ValueError(f"error and bound must have the shape of n, {n.shape}, got "
                         f"{error.shape} and {bound.shape}")
    ax = _new_axes(ax)
    ax.semilogy(n, 1e3 * error, "o-", ms=3, label=r"error $\|\hat p - p\|$")
    ax.semilogy(n, 1e3 * bound, "--", label="95 % ellipsoid along the error")
    ax.set_xlabel("detections fused")
    ax.set_ylabel("[mm]")
    if title is not None:
        ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    return ax


def plot_coverage(n, fractions, band, *, ax: Axes | None = None, level: float = 0.95) -> Axes:
    r"""Fraction of runs whose truth lies inside the filter's ``level`` ellipsoid, one
    line per filter, against the number of measurements fused, beside the band a
    consistent filter's fraction stays in (shaded).

    Parameters
    ----------
    n : array_like, shape (N,)
        Measurements fused.
    fractions : mapping of str to array_like, shape (N,)
        Legend label to the fraction of runs inside, in [0, 1].
    band : (float, float)
        The binomial band's ends (e.g. ``scipy.stats.binom.ppf([0.025, 0.975], runs,
        level) / runs``).

    Examples
    --------
    >>> import matplotlib
    >>> matplotlib.use("Agg")
    >>> ax = plot_coverage([1, 2], {"EKF": [0.9, 0.95]}, (0.88, 1.0))
    >>> len(ax.lines)
    2
    """
    n = np.asarray(n, dtype=float)
    low, high = (float(v) for v in band)
    if not 0 <= low <= high <= 1:
        raise ValueError(f"band must be (low, high) with 0 <= low <= high <= 1, got {band}")
    ax = _new_axes(ax)
    ax.axhspan(100 * low, 100 * high, color="0.5", alpha=0.2, lw=0,
               label="consistent filter's band")
    ax.axhline(100 * level, color="0.3", lw=0.8)
    for label, values in fractions.items():
        values = np.asarray(values, dtype=float)
        if values.shape != n.shape:
            raise ValueError(f"fractions {label!r} must have shape {n.shape}, got "
                             f"{values.shape}")
        ax.plot(n, 100 * values, "o-", ms=3, label=label)
    ax.set_xlabel("detections fused")
    ax.set_ylabel(f"runs inside the {100 * level:.0f} % ellipsoid [%]")
    ax.set_ylim(0, 105)
    ax.grid(alpha=0.3)
    legend_above(ax, ncol=min(len(fractions) + 1, 4))
    return ax
