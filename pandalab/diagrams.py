r"""Schematic drawings of the course's systems, from the library's own geometry.

Each drawing reads its numbers from the modules it depicts, so that it cannot
drift from the code: the Panda's frames come from :func:`pandalab.kinematics.link_poses`,
the two-link arm from :func:`pandalab.symbolic.planar_arm` and
:data:`~pandalab.two_link.TWO_LINK_PARAMS`, the camera from
:class:`pandalab.sim.CameraConfig` and :data:`pandalab.robot.T_HAND_CAMERA`, the
scene from the constants of :mod:`pandalab.task`, and the module named under
each block of a block diagram from the object that block stands for.

* :func:`pipeline`: the loop of the whole course, one block per part of the book;
* :func:`panda_frames`: the Panda's link frames (Craig's modified DH convention);
* :func:`two_link_arm`: the planar arm of the Euler-Lagrange chapter;
* :func:`camera_model`: the eye-in-hand pinhole camera and its mount on the hand;
* :func:`scene_from_above`: the pick-and-place scene seen from above;
* :func:`adaptive_loop`: the block diagram of :class:`pandalab.control.AdaptiveController`.

House style (:mod:`pandalab.style`): drawn at the book's column width
(:data:`pandalab.style.COLUMN_WIDTH`), no text smaller than :data:`MIN_FONT_SIZE`,
colours from the colour-blind-safe Okabe-Ito palette (:data:`OKABE_ITO`, by name).
The block diagrams are laid out in inches of that width: drawn into a narrower
``ax`` they shrink, their text does not.

Layering: the top of the library, beside :mod:`pandalab.viz` (whose
:func:`~pandalab.viz.plot_top_view` it calls) and after :mod:`pandalab.task`
(whose scene constants it draws). Nothing in the library imports it: the
notebooks and the book's ``diagram_pages`` extension do.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from types import ModuleType
from typing import TYPE_CHECKING, TypeVar

import numpy as np

from pandalab import (
    control,
    dynamics,
    estimation,
    friction,
    kinematics,
    learning,
    perception,
    planning,
    robot,
    sim,
    symbolic,
    task,
    trajectory,
    two_link,
    viz,
)
from pandalab._checks import as_vector
from pandalab.style import COLUMN_WIDTH

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure
    from matplotlib.patches import Polygon, Rectangle

_Drawing = TypeVar("_Drawing")

FONT_SIZE = 10.0
"""Size of the labels [pt]."""
MIN_FONT_SIZE = 9.0
"""Size of the smallest text (module names, ticks, legends) [pt]."""

OKABE_ITO = {
    "black": "#000000", "orange": "#E69F00", "sky blue": "#56B4E9",
    "bluish green": "#009E73", "blue": "#0072B2", "vermillion": "#D55E00",
    "reddish purple": "#CC79A7",
}
"""The colours of :data:`pandalab.style.PALETTE` by their Okabe-Ito names (yellow, too
pale on white, left out), distinguishable with every common colour-vision deficiency."""
AXIS_COLOURS = (OKABE_ITO["vermillion"], OKABE_ITO["bluish green"], OKABE_ITO["blue"])
"""Colours of a frame's x, y and z axes, in every drawing."""

HIGHLIGHTS = ("modeling", "perception-planning", "control", "integration")
"""The parts of the book :func:`pipeline` can highlight (the book's folder names)."""

_GREY = "#6E6E6E"
_TINT = 0.16                       # opacity of a highlighted block's fill


# ------------------------------------------------------------------- helpers

def _figure(height: float, *, three_d: bool = False) -> Figure:
    """A column-wide figure; one with 3-D labels keeps its whole page when saved with a
    tight bounding box (the notebooks' inline backend), which cannot see where they land
    (see :func:`_out_of_layout`)."""
    import matplotlib.pyplot as plt  # deferred: importing diagrams must not pick a backend
    from matplotlib.patches import Rectangle

    fig = plt.figure(figsize=(COLUMN_WIDTH, height))
    if three_d:
        fig.add_artist(Rectangle((0, 0), 1, 1, transform=fig.transFigure, fill=False,
                                 edgecolor="none"))
    return fig


def _out_of_layout(ax: Axes) -> None:
    """Leave the texts of a 3-D axes out of tight bounding boxes, which would measure
    them where their 3-D coordinates are, read as 2-D ones."""
    for text in ax.texts:
        text.set_in_layout(False)


def _canvas(ax: Axes | None, height: float) -> Axes:
    """Frameless axes whose data unit is the inch of a column-wide figure ``height`` tall."""
    if ax is None:
        ax = _figure(height).add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_xlim(0.0, COLUMN_WIDTH)
    ax.set_ylim(0.0, height)
    ax.set_aspect("equal")
    ax.set_axis_off()
    return ax


def _module_names(*things) -> str:
    """The pandalab modules that define ``things`` (modules, classes or functions)."""
    names = [t.__name__ if isinstance(t, ModuleType) else t.__module__ for t in things]
    return ", ".join(dict.fromkeys(n.removeprefix("pandalab.") for n in names))


def _block(ax: Axes, x: float, y: float, w: float, h: float, lines: Sequence[str], *,
           title: str | None = None, module: str | None = None, colour: str = "k",
           emphasis: bool = False, reserve: float = 0.0, gid: str | None = None) -> None:
    """A rounded block at ``(x, y)`` (lower left, inches): bold title, centred lines, and
    the pandalab module it is in monospace at its foot; ``reserve`` inches above the
    foot are left free (for a block inside it). ``gid`` names the block's patch."""
    from matplotlib.colors import to_rgba
    from matplotlib.patches import FancyBboxPatch

    face = to_rgba(colour, _TINT) if emphasis else "white"
    ax.add_patch(FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0,rounding_size=0.08",
                                facecolor=face, edgecolor=colour, lw=2.4 if emphasis else 1.0,
                                gid=gid))
    top, bottom = y + h - 0.08, y + (0.26 if module else 0.06) + reserve
    if title is not None:
        ax.text(x + w / 2, top, title, ha="center", va="top", fontsize=FONT_SIZE,
                fontweight="bold")
        top -= 0.25
    if lines:
        ax.text(x + w / 2, (top + bottom) / 2, "\n".join(lines), ha="center", va="center",
                fontsize=FONT_SIZE, linespacing=1.35)
    if module is not None:
        ax.text(x + w / 2, y + 0.07, module, ha="center", va="bottom", family="monospace",
                fontsize=MIN_FONT_SIZE, color=_GREY)


def _arrow(ax: Axes, points: Iterable[Sequence[float]], label: str | None = None, *,
           at: Sequence[float] | None = None, ha: str = "center", va: str = "bottom",
           dashed: bool = False) -> None:
    """An arrow along the polyline ``points`` (inches), ``label`` (the signal, a size up
    from the blocks' text) at ``at``, by default just above the first segment's middle."""
    from matplotlib.patches import FancyArrowPatch
    from matplotlib.path import Path

    points = np.asarray(points, dtype=float)
    ax.add_patch(FancyArrowPatch(path=Path(points), arrowstyle="-|>,head_length=6,head_width=3",
                                 color="k", lw=1.2, shrinkA=0, shrinkB=0,
                                 linestyle="--" if dashed else "-"))
    if label is not None:
        at = (points[0] + points[1]) / 2 + (0.0, 0.05) if at is None else at
        ax.text(*at, label, ha=ha, va=va, fontsize=FONT_SIZE + 1)


def _typeset(drawing: _Drawing) -> _Drawing:
    """Set every text of ``drawing`` (Axes or Figure) in a math font whose l and I differ."""
    from matplotlib.text import Text

    for text in drawing.findobj(Text):
        text.set_math_fontfamily("stixsans")
    return drawing


def _check_highlight(highlight: str | None) -> None:
    if highlight is not None and highlight not in HIGHLIGHTS:
        raise ValueError(f"highlight = {highlight!r} is not one of "
                         f"{', '.join(map(repr, HIGHLIGHTS))} or None")


# ------------------------------------------------------------------ pipeline

# The blocks of the pipeline, and which of them each part of the book opens: the
# models are the arm inside the simulator (the truth) and inside the controller
# (its estimate).
_BLOCKS = ("simulator", "true-model", "estimation", "planning", "controller", "model")
_PART_BLOCKS = {
    "modeling": {"true-model", "model"},
    "perception-planning": {"estimation", "planning"},
    "control": {"controller"},
    "integration": set(_BLOCKS),
}


def pipeline(highlight: str | None = None, ax: Axes | None = None) -> Axes:
    r"""The loop of the whole course: simulator, estimation, planning, controller.

    Four blocks joined by the signals between them: the simulator (the truth:
    the arm with its joint friction, the table, the box and the camera) sends
    noisy joint readings :math:`q + v` and RGB-D images to estimation and
    perception (joint Kalman filter, landmark filter, detector); their estimates
    :math:`\hat q, \dot{\hat q}` go to the controller and the object's position
    :math:`\hat p_\mathrm{obj}` to planning (IK, RRT-Connect, timed trajectory),
    whose reference :math:`q_d, \dot q_d, \ddot q_d` the adaptive controller
    tracks with its model of the arm and its payload estimate :math:`\hat m`;
    its torques :math:`\tau`, clipped to the limits, drive the simulator. Under
    each block, the pandalab modules of the objects it stands for (e.g.
    ``estimation.JointFilter``), read from those objects.

    Parameters
    ----------
    highlight : str, optional
        One of :data:`HIGHLIGHTS`: fill and outline the blocks that part of the
        book opens ("modeling": the models inside the simulator and the
        controller; "perception-planning": estimation and planning; "control":
        the controller; "integration": all). None: no block stands out.
    ax : matplotlib Axes, optional
        Where to draw; a new column-wide figure when None.

    Returns
    -------
    matplotlib.axes.Axes

    Examples
    --------
    >>> pipeline(highlight="controls")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: highlight = 'controls' is not one of 'modeling', ...
    """
    _check_highlight(highlight)
    on = _PART_BLOCKS.get(highlight, set())
    ax = _canvas(ax, 3.5)
    w, h, left, right, low, high = 2.6, 1.5, 0.08, 3.82, 0.06, 1.94
    colours = dict(zip(_BLOCKS, ("k", OKABE_ITO["orange"], OKABE_ITO["sky blue"],
                                 OKABE_ITO["bluish green"], OKABE_ITO["vermillion"],
                                 OKABE_ITO["orange"]), strict=True))

    def block(name, x, y, bw, bh, lines, **kw):
        _block(ax, x, y, bw, bh, lines, colour=colours[name], emphasis=name in on, gid=name,
               **kw)

    inner = (left + 0.2, w - 0.4, 0.5)          # x, width, height of the models' blocks
    block("simulator", left, high, w, h, ["table, box of mass $m$, camera"],
          title="Simulator (truth)", module=_module_names(sim.PandaSim), reserve=0.58)
    block("true-model", inner[0], high + 0.28, *inner[1:], ["arm, joint friction"],
          module=_module_names(robot, friction.JointFriction))
    block("estimation", right, high, w, h, ["joint Kalman filter, landmark filter,",
                                            "object detector"],
          title="Estimation & perception",
          module=_module_names(estimation.JointFilter, estimation.LandmarkFilter,
                               perception.detect))
    block("planning", right, low, w, h, ["IK, RRT-Connect,", "timed trajectory"],
          title="Planning", module=_module_names(kinematics.ik, planning.rrt_connect,
                                                  trajectory.time_parameterize))
    block("controller", left, low, w, h, ["payload estimate $\\hat m$"],
          title="Adaptive controller", module=_module_names(control.AdaptiveController),
          reserve=0.58)
    block("model", inner[0], low + 0.28, *inner[1:], ["model $\\hat M, \\hat C, \\hat G$"],
          module=_module_names(dynamics.PandaModel, learning))

    mid = left + w, right
    _arrow(ax, [(mid[0], high + 1.1), (mid[1], high + 1.1)], "$q + v$, RGB-D")
    _arrow(ax, [(right + 0.5, high), (right + 0.5, low + h)], "$\\hat p_\\mathrm{obj}$",
           at=(right + 0.58, (low + h + high) / 2), ha="left", va="center")
    _arrow(ax, [(mid[1], high + 0.35), (mid[1] - 0.3, high + 0.35), (mid[1] - 0.3, low + 1.1),
                (mid[0], low + 1.1)], "$\\hat q, \\dot{\\hat q}$",
           at=(mid[1] - 0.22, (low + h + high) / 2), ha="left", va="center")
    _arrow(ax, [(mid[1], low + 0.45), (mid[0], low + 0.45)], "$q_d, \\dot q_d, \\ddot q_d$")
    _arrow(ax, [(left + 0.5, low + h), (left + 0.5, high)], "$\\tau$ (clipped)",
           at=(left + 0.58, (low + h + high) / 2), ha="left", va="center")
    return _typeset(ax)


# -------------------------------------------------------------- Panda frames

_AXIS_LENGTH = 0.05                # drawn length of a frame's axes [m]
_SAME_ORIGIN = 1e-6                # frames closer than this share a label [m]
_VIEW = (16.0, -62.0)              # elevation, azimuth of the 3-D views [deg]
_GRID = 0.1                        # spacing of the floor grid [m]
_ZOOM = 1.3                        # of the 3-D box in its axes


def _frame_labels() -> tuple[str, ...]:
    """Labels of the world frame and of ``kinematics.LINK_FRAMES``: 0..7 for the
    base and the joints' frames (link1 is frame 1), then the fixed frames' names."""
    return ("0", *(name.removeprefix("link") for name in kinematics.LINK_FRAMES))


def panda_frames(q=robot.Q_READY, ax: Axes | None = None) -> Axes:
    r"""The Panda's frames at ``q``, in Craig's modified Denavit-Hartenberg convention.

    The world frame 0 (the base) and every frame of
    :data:`pandalab.kinematics.LINK_FRAMES`, posed by
    :func:`pandalab.kinematics.link_poses` from :data:`~pandalab.kinematics.MDH_TABLE`:
    frames 1 to 7 on the joint axes (frame :math:`i`'s z axis is joint :math:`i`'s
    axis), then the flange, the hand (rotated by -45 deg about the flange's z) and
    the grasp point; and the camera, ``fk(q, "camera")``. The links are a polyline
    through the origins 0, 1, ..., 7, flange, grasp; the camera hangs off the hand
    by a dashed line. Each frame's x, y, z axes are arrows in :data:`AXIS_COLOURS`;
    frames with a common origin (1 and 2, 5 and 6, flange and hand) share a label.
    A 0.1 m grid on the table plane z = 0 gives the scale.

    Parameters
    ----------
    q : array_like, shape (7,)
        Joint angles [rad], within the limits; the default is ``robot.Q_READY``.
    ax : mpl_toolkits.mplot3d.axes3d.Axes3D, optional
        A 3-D axes to draw into; a new column-wide figure when None.

    Returns
    -------
    mpl_toolkits.mplot3d.axes3d.Axes3D
        Equal scales on x, y, z [m]; the links' polyline has ``gid="links"``, the
        x, y, z arrows ``gid="x-axes"`` and so on.

    Examples
    --------
    The links end at the grasp point:

    >>> import matplotlib.pyplot as plt
    >>> ax = panda_frames()
    >>> (links,) = [line for line in ax.get_lines() if line.get_gid() == "links"]
    >>> xyz = np.array(links.get_data_3d()).T
    >>> bool(np.allclose(xyz[-1], kinematics.fk(robot.Q_READY)[:3, 3]))
    True
    >>> plt.close(ax.figure)
    """
    poses = kinematics.link_poses(q)
    frames = np.concatenate([np.eye(4)[None], poses, kinematics.fk(q, "camera")[None]])
    origins = frames[:, :3, 3]
    hand = 1 + kinematics.LINK_FRAMES.index("hand")
    chain = [i for i in range(len(poses) + 1) if i != hand]     # the hand is on the flange
    if ax is None:
        ax = _figure(4.4, three_d=True).add_axes((0.0, 0.0, 1.0, 1.0), projection="3d")
    ax.plot(*origins[chain].T, color=_GREY, lw=3.0, marker="o", ms=4, label="links",
            gid="links")
    ax.plot(*origins[[hand, -1]].T, color=_GREY, lw=1.5, ls="--", label="camera mount",
            gid="camera-mount")
    for axis, colour in enumerate(AXIS_COLOURS):
        ax.quiver(*origins.T, *(_AXIS_LENGTH * frames[:, :3, axis]).T, color=colour,
                  arrow_length_ratio=0.25, lw=1.5, label=f"{'xyz'[axis]} axis",
                  gid=f"{'xyz'[axis]}-axes")
    tips = (origins[:, None] + _AXIS_LENGTH * np.swapaxes(frames[:, :3, :3], 1, 2)).reshape(-1, 3)
    drawn = np.concatenate([_samples(origins[chain]), _samples(origins[[hand, -1]]),
                            *(_samples(np.stack([o, t])) for o, t in
                              zip(np.repeat(origins, 3, axis=0), tips, strict=True))])
    _scene_3d(ax, np.concatenate([origins, tips]))
    _label_points(ax, origins, (*_frame_labels(), "camera"), drawn)
    _out_of_layout(ax)
    return _typeset(ax)


def _samples(polyline: np.ndarray, step: float = 0.01) -> np.ndarray:
    """Points every ``step`` [m] along a polyline, shape (k, 3)."""
    pieces = [np.linspace(a, b, max(2, int(np.linalg.norm(b - a) / step) + 1))
              for a, b in zip(polyline[:-1], polyline[1:], strict=True)]
    return np.concatenate(pieces)


def _screen_basis() -> tuple[np.ndarray, np.ndarray]:
    """World directions of the screen's right and up in the view :data:`_VIEW`."""
    elev, azim = np.radians(_VIEW)
    right = np.array([-np.sin(azim), np.cos(azim), 0.0])
    up = np.array([-np.sin(elev) * np.cos(azim), -np.sin(elev) * np.sin(azim), np.cos(elev)])
    return right, up


# Where a label may go around its point: screen direction, then alignment.
_PLACES = (((1.0, 0.0), "left", "center"), ((-1.0, 0.0), "right", "center"),
           ((0.7, 0.7), "left", "bottom"), ((-0.7, 0.7), "right", "bottom"),
           ((0.7, -0.7), "left", "top"), ((-0.7, -0.7), "right", "top"),
           ((0.0, 1.0), "center", "bottom"), ((0.0, -1.0), "center", "top"))


def _label_box(anchor: np.ndarray, size: np.ndarray, ha: str, va: str) -> np.ndarray:
    """Lower-left and upper-right corners of a text box of ``size`` at ``anchor``."""
    shift = np.array([{"left": 0.0, "center": -0.5, "right": -1.0}[ha],
                      {"bottom": 0.0, "center": -0.5, "top": -1.0}[va]])
    low = anchor + shift * size
    return np.stack([low, low + size])


def _clearance(box: np.ndarray, points: np.ndarray) -> float:
    """Distance from the box to the nearest of ``points`` (0 when one is inside)."""
    gap = np.maximum(np.maximum(box[0] - points, points - box[1]), 0.0)
    return float(np.sqrt((gap**2).sum(axis=1)).min())


def _on_screen(ax: Axes, points) -> np.ndarray:
    """Where 3-D ``points`` (k, 3) land in the figure, in points from its lower left."""
    from mpl_toolkits.mplot3d import proj3d

    ax.apply_aspect()
    x, y, _ = proj3d.proj_transform(*np.asarray(points, dtype=float).T, ax.get_proj())
    return ax.transData.transform(np.c_[x, y]) * 72.0 / ax.figure.dpi


def _label_points(ax: Axes, points: np.ndarray, labels: Sequence[str],
                  drawn: np.ndarray) -> None:
    """One label per distinct point, at the first place around it (of :data:`_PLACES`,
    nearest first) where its box keeps clear of what is drawn and labelled, else the
    clearest; worked out on the screen of the axes' final view, in points."""
    flat, taken = _on_screen(ax, points), _on_screen(ax, drawn)
    plane = np.stack(_screen_basis(), axis=1)            # world directions of right, up
    to_screen = (_on_screen(ax, plane.T) - _on_screen(ax, np.zeros((1, 3)))).T   # pt per m
    done = np.zeros(len(points), dtype=bool)
    for i, point in enumerate(points):
        if done[i]:
            continue
        same = np.linalg.norm(points - point, axis=1) < _SAME_ORIGIN
        done |= same
        text = ", ".join(label for label, s in zip(labels, same, strict=True) if s)
        size = FONT_SIZE * np.array([0.6 * len(text), 1.2])              # [pt]
        offset, ha, va = max(((gap * np.array(direction), ha, va) for gap in (3.0, 9.0)
                              for direction, ha, va in _PLACES),
                             key=lambda place: min(_clearance(_label_box(
                                 flat[i] + place[0], size, *place[1:]), taken), 3.0))
        taken = np.concatenate([taken, _label_box(flat[i] + offset, size, ha, va)])
        ax.text(*(point + plane @ np.linalg.solve(to_screen, offset)), text,
                fontsize=FONT_SIZE, ha=ha, va=va)


def _scene_3d(ax: Axes, points: np.ndarray) -> None:
    """Equal scales around ``points``, a grid on the table plane for scale, the view and
    a legend; no axes box (a schematic)."""
    low = np.floor(points.min(axis=0) / _GRID) * _GRID - _GRID / 2
    high = np.ceil(points.max(axis=0) / _GRID) * _GRID + _GRID / 2
    low[2] = min(low[2], 0.0)
    for k in (0, 1):                               # lines of constant x, then of constant y
        for c in np.arange(low[k] + _GRID / 2, high[k], _GRID):
            ends = np.array([[c, low[1 - k]], [c, high[1 - k]]])
            ax.plot(*(ends if k == 0 else ends[:, ::-1]).T, np.zeros(2), color="0.8", lw=0.6)
    ax.set(xlim=(low[0], high[0]), ylim=(low[1], high[1]), zlim=(low[2], high[2]))
    ax.set_box_aspect(high - low, zoom=_ZOOM)      # equal scales: the box is the data's
    ax.set_proj_type("ortho")
    ax.view_init(*_VIEW)
    ax.set_axis_off()
    # The 3-D box shrinks inside its axes: the legend goes by the figure's left edge,
    # beside the base (which the arm rises from, at the middle).
    ax.legend(loc="center left", bbox_to_anchor=(0.0, 0.5),
              bbox_transform=ax.figure.transFigure, fontsize=MIN_FONT_SIZE, frameon=False,
              title=f"grid on z = 0: {_GRID:g} m squares", title_fontsize=MIN_FONT_SIZE)


# ------------------------------------------------------------ two-link arm

def _two_link_points(q: np.ndarray) -> dict[str, np.ndarray]:
    """Joints, tip and centres of mass of ``planar_arm(2)`` at ``q`` with
    :data:`~pandalab.two_link.TWO_LINK_PARAMS`, from the model's own expressions
    ``p_c``: joint 2 is link 2's point at distance 0, the tip the one at ``l2``."""
    arm = symbolic.planar_arm(2)
    values = {s: two_link.TWO_LINK_PARAMS[s.name] for s in arm.parameters}
    values |= dict(zip(arm.q, q.tolist(), strict=True))
    r2, l2 = arm.r[1], arm.l[1]

    def at(expr) -> np.ndarray:
        return np.array(expr.xreplace(values), dtype=float).ravel()

    return {"base": np.zeros(2), "elbow": at(arm.p_c[1].xreplace({r2: 0})),
            "tip": at(arm.p_c[1].xreplace({r2: l2})), "com1": at(arm.p_c[0]),
            "com2": at(arm.p_c[1])}


def _dimension(ax: Axes, a: np.ndarray, b: np.ndarray, offset: float, label: str) -> None:
    """A dimension line from ``a`` to ``b`` set off by ``offset`` [m] to its left."""
    along = (b - a) / np.linalg.norm(b - a)
    normal = np.array([-along[1], along[0]]) * offset
    ax.annotate("", b + normal, a + normal, arrowprops=dict(arrowstyle="<|-|>", lw=0.9,
                color=_GREY, shrinkA=0, shrinkB=0, mutation_scale=8))
    for end in (a, b):
        ax.plot(*np.stack([end + 0.25 * normal, end + 1.15 * normal]).T, color=_GREY, lw=0.6)
    ax.text(*((a + b) / 2 + normal * (1 + 0.035 / abs(offset))), label, ha="center",
            va="center", fontsize=FONT_SIZE)


def _angle(ax: Axes, centre: np.ndarray, start: float, end: float, radius: float,
           label: str) -> None:
    """An arc from the angle ``start`` to ``end`` [rad] around ``centre``, arrow at the end."""
    t = np.linspace(start, end, 40)
    arc = centre + radius * np.c_[np.cos(t), np.sin(t)]
    ax.annotate("", arc[-1], arc[-4], arrowprops=dict(arrowstyle="-|>", lw=0.9, color="k",
                shrinkA=0, shrinkB=0, mutation_scale=8))
    ax.plot(*arc.T, color="k", lw=0.9)
    mid = (start + end) / 2
    ax.text(*(centre + (radius + 0.045) * np.array([np.cos(mid), np.sin(mid)])), label,
            ha="center", va="center", fontsize=FONT_SIZE)


def two_link_arm(q=(0.6, 0.5), ax: Axes | None = None) -> Axes:
    r"""The planar two-link arm of the Euler-Lagrange chapter, at ``q``.

    The links, the joints (○) and the centres of mass (●), with the
    parameters of :data:`pandalab.two_link.TWO_LINK_PARAMS`: link lengths
    :math:`l_1, l_2`, distances :math:`r_1, r_2` from each joint to its link's
    centre of mass, and the angles :math:`q_1` (from the x axis) and :math:`q_2`
    (relative to link 1), the convention of :func:`pandalab.symbolic.planar_arm`,
    whose expressions place every point:

    .. math:: p_\text{elbow} = l_1 \begin{pmatrix}\cos q_1\\ \sin q_1\end{pmatrix}, \quad
              p_{c_2} = p_\text{elbow}
              + r_2 \begin{pmatrix}\cos(q_1 + q_2)\\ \sin(q_1 + q_2)\end{pmatrix}.

    Gravity :math:`g` points along :math:`-y`; a table beside the arm lists the values.

    Parameters
    ----------
    q : array_like, shape (2,)
        Joint angles [rad], finite; the default shows both angles clearly.
    ax : matplotlib Axes, optional
        Where to draw; a new column-wide figure when None.

    Returns
    -------
    matplotlib.axes.Axes
        Equal scales, in metres; the links are the line with ``gid="links"``.

    Examples
    --------
    >>> import matplotlib.pyplot as plt
    >>> ax = two_link_arm((0.0, np.pi / 2))
    >>> (links,) = [line for line in ax.get_lines() if line.get_gid() == "links"]
    >>> links.get_xydata().round(3)
    array([[0. , 0. ],
           [0.5, 0. ],
           [0.5, 0.4]])
    >>> plt.close(ax.figure)
    """
    q = as_vector(q, "q", 2)
    P = _two_link_points(q)
    reach = two_link.TWO_LINK_PARAMS["l1"] + two_link.TWO_LINK_PARAMS["l2"]
    if ax is None:
        ax = _figure(3.3).add_axes((0.0, 0.0, 1.0, 1.0))
    theta = np.cumsum(q)                                       # absolute link angles
    ax.plot(*np.stack([P["base"], P["elbow"], P["tip"]]).T, color=OKABE_ITO["blue"], lw=5,
            solid_capstyle="round", gid="links", zorder=2)
    ax.plot(*np.stack([P["base"], P["elbow"]]).T, "o", ms=9, mfc="white", mec="k", zorder=3)
    ax.plot(*np.stack([P["com1"], P["com2"]]).T, "o", ms=7, color="k", zorder=3)
    # Link 1 is dimensioned on its left, link 2 on its right, clear of the angles' arcs.
    _dimension(ax, P["base"], P["com1"], 0.07, "$r_1$")
    _dimension(ax, P["base"], P["elbow"], 0.14, "$l_1$")
    _dimension(ax, P["elbow"], P["com2"], -0.1, "$r_2$")
    _dimension(ax, P["elbow"], P["tip"], -0.17, "$l_2$")
    # The angles, from the x axis and from link 1 produced past the elbow (q_2's arc
    # outside the centre of mass and r_2's dimension).
    ax.plot([0, 0.16], [0, 0], color=_GREY, lw=0.8, ls="--")
    ax.plot(*np.stack([P["elbow"], P["elbow"] + 0.26 * np.array(
        [np.cos(theta[0]), np.sin(theta[0])])]).T, color=_GREY, lw=0.8, ls="--")
    _angle(ax, P["base"], 0.0, theta[0], 0.11, "$q_1$")
    _angle(ax, P["elbow"], theta[0], theta[1], 0.22, "$q_2$")
    _two_link_frame(ax, reach)
    _parameter_table(ax, (1.12 * reach, 0.62 * reach))
    return _typeset(ax)


def _parameter_table(ax: Axes, top_left: tuple[float, float]) -> None:
    """The values of :data:`~pandalab.two_link.TWO_LINK_PARAMS`, one column per link."""
    params = two_link.TWO_LINK_PARAMS
    x, y = top_left
    rows = [("", "link 1", "link 2")] + [
        (f"${name}_i$ [{unit}]", f"{params[name + '1']:g}", f"{params[name + '2']:g}")
        for name, unit in (("l", "m"), ("r", "m"), ("m", "kg"), ("I", "kg m²"))]
    for k, row in enumerate(rows):
        for column, (dx, text) in enumerate(zip((0.0, 0.34, 0.5), row, strict=True)):
            ax.text(x + dx, y - 0.07 * k, text, fontsize=FONT_SIZE, va="top",
                    ha="left" if column == 0 else "center")
    notes = [f"$g$ = {params['g']:g} m/s²", "●  centre of mass of link $i$",
             "○  joint"]
    ax.text(x, y - 0.07 * len(rows) - 0.02, "\n".join(notes), fontsize=FONT_SIZE, va="top",
            linespacing=1.6)


def _two_link_frame(ax: Axes, reach: float) -> None:
    """The world's axes (beside the arm), gravity, the ground, equal scales, no frame."""
    corner = np.array([-0.12, 0.55 * reach])
    for direction, name in (((1, 0), "$x$"), ((0, 1), "$y$")):
        end = corner + 0.12 * np.array(direction)
        ax.annotate("", end, corner, arrowprops=dict(arrowstyle="-|>", lw=1.0, color="k",
                    shrinkA=0, shrinkB=0))
        ax.text(*(end + 0.03 * np.array(direction)), name, ha="center", va="center",
                fontsize=FONT_SIZE)
    g_top = corner + (0.0, -0.07)
    ax.annotate("", g_top - (0, 0.15), g_top, arrowprops=dict(
        arrowstyle="-|>", lw=1.5, color=OKABE_ITO["vermillion"], shrinkA=0, shrinkB=0))
    ax.text(*(g_top + (0.025, -0.09)), "$g$", ha="left", va="center",
            fontsize=FONT_SIZE, color=OKABE_ITO["vermillion"])
    ax.fill_between([-0.08, 0.08], -0.045, -0.02, facecolor="none", edgecolor=_GREY,
                    hatch="////", lw=0)
    ax.plot([-0.08, 0.08], [-0.02, -0.02], color="k", lw=1.0)
    ax.set_aspect("equal")
    ax.set_xlim(-0.2, 1.85 * reach)
    ax.set_ylim(-0.08, 0.8 * reach)
    ax.set_axis_off()


# ---------------------------------------------------------- scene from above

def _search_footprints() -> np.ndarray:
    """What the camera sees of the table (z = 0) from each of ``task.SEARCH_VIEWS``:
    the image's corners back-projected from the view's pose (``task.hand_down``, the
    camera looking straight down) at the depth of the table, shape (views, 4, 2) [m]."""
    camera = sim.CameraConfig()
    K = camera.intrinsics()
    corners = ((0, 0), (camera.width, 0), (camera.width, camera.height), (0, camera.height))
    return np.array([[perception.back_project(u, v, view[2], K, task.hand_down(view))[:2]
                      for u, v in corners] for view in task.SEARCH_VIEWS])


def scene_from_above(ax: Axes | None = None) -> Axes:
    r"""The pick-and-place scene seen from above, from the constants of :mod:`pandalab.task`.

    Drawn with :func:`pandalab.viz.plot_top_view`: the table
    (:data:`pandalab.sim.TABLE_CENTRE`, :data:`~pandalab.sim.TABLE_SIZE`), the wall
    (:data:`~pandalab.task.WALL_CENTRE`, :data:`~pandalab.task.WALL_SIZE`) and a box of
    :data:`~pandalab.task.OBJECT_SIZE` at the middle of the region where the object may
    stand; then that region (:data:`~pandalab.task.OBJECT_REGION_X`,
    :data:`~pandalab.task.OBJECT_REGION_Y`), the goal :data:`~pandalab.task.GOAL_XY`,
    and the search views :data:`~pandalab.task.SEARCH_VIEWS`: the camera's position
    and the patch of table its image covers from there (the image corners
    back-projected with :func:`pandalab.perception.back_project`). The robot's base
    is at the origin.

    Parameters
    ----------
    ax : matplotlib Axes, optional
        Where to draw; a new column-wide figure when None.

    Returns
    -------
    matplotlib.axes.Axes
        Equal scales, x and y [m]; the wall's patch has ``gid="wall"``, the goal's
        marker ``gid="goal"``.

    Examples
    --------
    >>> import matplotlib.pyplot as plt
    >>> ax = scene_from_above()
    >>> [line.get_xydata() for line in ax.get_lines() if line.get_gid() == "goal"]
    [array([[0.5, 0.3]])]
    >>> plt.close(ax.figure)
    """
    from matplotlib.colors import to_rgb

    region = np.array([task.OBJECT_REGION_X, task.OBJECT_REGION_Y])
    boxes = [viz.BoxTrack("table", sim.TABLE_SIZE, viz.TABLE_RGB, sim.TABLE_CENTRE),
             viz.BoxTrack("wall", task.WALL_SIZE, (0.6, 0.6, 0.6), task.WALL_CENTRE),
             viz.BoxTrack("object", task.OBJECT_SIZE, to_rgb(OKABE_ITO["vermillion"]),
                          [*region.mean(axis=1), task.OBJECT_SIZE[2] / 2])]
    if ax is None:
        ax = _figure(4.2).add_axes((0.11, 0.11, 0.56, 0.86))
    viz.plot_top_view(boxes, ax=ax)
    names = ("table top (z = 0)", f"wall, {task.WALL_SIZE[2]:g} m high", "object")
    for patch, box, name in zip(ax.patches, boxes, names, strict=True):
        patch.set(gid=box.name, label=name)
    ax.patches[0].set(alpha=0.35, zorder=0)                       # the table, behind
    (low, high) = region.T
    ax.add_patch(_rectangle(low, high, OKABE_ITO["blue"], "object region", ls="--"))
    footprints = _search_footprints()
    for k, footprint in enumerate(footprints):
        ax.add_patch(_polygon(footprint, OKABE_ITO["sky blue"],
                              "search view's image" if k == 0 else None))
    views = np.array(task.SEARCH_VIEWS)
    ax.plot(*views[:, :2].T, "o", color=OKABE_ITO["sky blue"], mec="k", ms=6,
            label="search camera")
    ax.plot(*task.GOAL_XY, "*", color=OKABE_ITO["bluish green"], mec="k", ms=15, gid="goal",
            label="goal")
    _top_view_style(ax, np.concatenate([footprints.reshape(-1, 2), [task.GOAL_XY, (0, 0)]]))
    return _typeset(ax)


def _rectangle(low, high, colour: str, label: str, ls: str = "-") -> Rectangle:
    from matplotlib.patches import Rectangle

    return Rectangle(low, *(np.asarray(high) - low), facecolor="none", edgecolor=colour,
                     lw=1.6, ls=ls, label=label)


def _polygon(corners: np.ndarray, colour: str, label: str | None) -> Polygon:
    from matplotlib.patches import Polygon

    return Polygon(corners, closed=True, facecolor="none", edgecolor=colour, lw=1.0, ls=":",
                   label=label)


def _top_view_style(ax: Axes, points: np.ndarray) -> None:
    """Limits around ``points`` with a margin, 0.2 m ticks, the legend beside the axes."""
    from matplotlib.ticker import MultipleLocator

    margin = 0.1
    ax.set_xlim(points[:, 0].min() - margin, points[:, 0].max() + margin)
    ax.set_ylim(points[:, 1].min() - margin, points[:, 1].max() + margin)
    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_locator(MultipleLocator(0.2))
    ax.set_xlabel("x [m]", fontsize=FONT_SIZE)
    ax.set_ylabel("y [m]", fontsize=FONT_SIZE)
    ax.tick_params(labelsize=MIN_FONT_SIZE)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=MIN_FONT_SIZE,
              frameon=False)


# -------------------------------------------------------------- camera model

def _camera_view(p: np.ndarray) -> np.ndarray:
    """Camera-frame points (..., 3) in the plot's axes, (z, -x, -y): the optical axis
    along the plot's x, and the camera's y (the image's rows) pointing down."""
    p = np.asarray(p, dtype=float)
    return np.stack([p[..., 2], -p[..., 0], -p[..., 1]], axis=-1)


def camera_model(fig: Figure | None = None) -> Figure:
    r"""The eye-in-hand pinhole camera, and where it sits on the hand.

    Left, the pinhole model in the camera's optical frame (x right along the
    image's columns, y down its rows, z the optical axis), the convention of
    :class:`pandalab.sim.CameraImage` and :mod:`pandalab.perception`: the image
    plane at the focal length :math:`f_x = f_y` of
    :meth:`pandalab.sim.CameraConfig.intrinsics`, :math:`W \times H` pixels with
    the principal point :math:`(c_x, c_y)`, and a point :math:`P` whose ray
    through the optical centre meets the plane at the pixel :math:`(u, v)` of
    :func:`pandalab.perception.project`. Lengths in that panel are in pixels.

    Right, the camera on the hand (in the hand's x-z plane, the hand pointing
    down as in the ready pose): the offset of :data:`pandalab.robot.T_HAND_CAMERA`,
    the grasp point :data:`pandalab.robot.GRASP_OFFSET` along the hand's z, and
    the horizontal field of view :math:`2\arctan(c_x / f_x)`, which keeps the
    fingers' plane (x = 0) out of the image down to below the grasp point.

    Parameters
    ----------
    fig : matplotlib Figure, optional
        An empty figure to draw into; a new column-wide one when None.

    Returns
    -------
    matplotlib.figure.Figure
        Two axes: the pinhole (3-D) and the mount (2-D, metres).
    """
    camera = sim.CameraConfig()
    K = camera.intrinsics()
    fig = _figure(3.2, three_d=True) if fig is None else fig
    _pinhole(fig.add_axes((0.0, 0.0, 0.62, 1.0), projection="3d"), camera, K)
    _mount(fig.add_axes((0.7, 0.14, 0.28, 0.78)), K)
    return _typeset(fig)


def _pinhole(ax: Axes, camera: sim.CameraConfig, K: np.ndarray) -> None:
    """The pinhole model in the camera frame, lengths in pixels."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    f, cx, cy = K[0, 0], K[0, 2], K[1, 2]
    W, H = camera.width, camera.height
    corners = np.array([[-cx, -cy, f], [W - cx, -cy, f], [W - cx, H - cy, f], [-cx, H - cy, f]])
    P = np.array([0.45 * W, -0.4 * H, 1.3 * f])                # a point in view [px]
    u, v, _ = perception.project(P, K, np.eye(4))
    pixel = np.array([u - cx, v - cy, f])
    ax.add_collection3d(Poly3DCollection([_camera_view(corners)], facecolor=OKABE_ITO["sky blue"],
                                         alpha=0.25, edgecolor=OKABE_ITO["blue"], lw=1.2))

    def line(points, **kw):
        ax.plot(*_camera_view(np.array(points, dtype=float)).T, **kw)

    def text(at, label, **kw):
        ax.text(*_camera_view(np.array(at, dtype=float)), label, fontsize=FONT_SIZE, **kw)

    def arrow(start, end, colour, both=False):
        start, end = _camera_view(np.array(start, float)), _camera_view(np.array(end, float))
        ax.quiver(*start, *(end - start), color=colour, lw=1.2, arrow_length_ratio=0.12)
        if both:
            ax.quiver(*end, *(start - end), color=colour, lw=1.2, arrow_length_ratio=0.12)

    line([[0, 0, 0], [0, 0, 1.2 * P[2]]], color=_GREY, lw=0.8, ls="--")        # optical axis
    line([[0, 0, 0], P], color=OKABE_ITO["vermillion"], lw=1.4, gid="ray")
    line([P], marker="o", color=OKABE_ITO["vermillion"], ms=6)
    line([pixel], marker="o", color="k", ms=4, gid="pixel")
    line([[0, 0, f]], marker="+", color="k", ms=9)
    for axis, colour in enumerate(AXIS_COLOURS):
        end = np.zeros(3)
        end[axis] = 0.45 * f
        arrow(np.zeros(3), end, colour)
        text(1.15 * end, "$" + "xyz"[axis] + "$", color=colour, ha="center", va="center")
    for axis, name in ((0, "$u$"), (1, "$v$")):                 # pixel axes, from (0, 0)
        end = corners[0].copy()
        end[axis] += 0.4 * (W, H)[axis]
        arrow(corners[0], end, "k")
        text(end + (end - corners[0]) * 0.2, name, ha="center", va="center")
    below = H - cy + 0.4 * H                                    # f's dimension line, below
    arrow([0, below, 0], [0, below, f], _GREY, both=True)
    for z in (0, f):
        line([[0, 0.55 * f if z == 0 else H - cy, z], [0, below + 6, z]], color=_GREY, lw=0.6)
    text([0, below + 16, f / 2], f"$f_x = f_y$ = {f:.1f} px", ha="center", va="top")
    text([0, 0, 0], "optical centre  ", ha="right", va="center")
    text([0, 0, f], f" $(c_x, c_y)$ = ({cx:g}, {cy:g})", ha="left", va="top")
    text(pixel, "$(u, v)$  ", ha="right", va="bottom")
    text(P, "  $P = (x, y, z)$", ha="left", va="center", color=OKABE_ITO["vermillion"])
    text(corners[0], f"{W} × {H} px  ", ha="right", va="center")
    ax.set_aspect("equal")
    ax.set_proj_type("ortho")
    ax.set_box_aspect(None, zoom=1.2)
    ax.view_init(elev=15, azim=-130)
    ax.set_axis_off()
    ax.text2D(0.5, 0.93, f"pinhole, vertical field of view {camera.fov_vertical_deg:g}°",
              transform=ax.transAxes, fontsize=FONT_SIZE, ha="center")
    _out_of_layout(ax)


def _mount(ax: Axes, K: np.ndarray) -> None:
    """The camera on the hand, in the hand's x-z plane, hand's z pointing down [m]."""
    T = robot.T_HAND_CAMERA
    half_fov = np.arctan(K[0, 2] / K[0, 0])                   # about the camera's y
    camera, grasp = T[[0, 2], 3], np.array([0.0, robot.GRASP_OFFSET])
    # Where the edge of the view meets the fingers' plane x = 0.
    enters = np.array([0.0, camera[1] + camera[0] / np.tan(half_fov)])
    depth = 1.25 * (enters[1] - camera[1])
    edges = camera + depth * np.array([[np.sin(a), np.cos(a)] for a in (-half_fov, half_fov)])
    ax.fill(*np.vstack([camera, edges]).T, color=OKABE_ITO["sky blue"], alpha=0.25, lw=0)
    for edge in edges:
        ax.plot(*np.stack([camera, edge]).T, color=OKABE_ITO["blue"], lw=0.9)
    ax.axvline(0.0, color=_GREY, lw=0.9, ls="--")
    ax.text(-0.004, 0.075, "fingers'\nplane", color=_GREY, fontsize=MIN_FONT_SIZE,
            ha="right", va="center")
    ax.plot(*enters, "x", color="k", ms=7)
    ax.text(*(enters + (0.008, 0.0)), "enters view", fontsize=MIN_FONT_SIZE, ha="left",
            va="center")
    ax.plot(*grasp, "o", color="k", ms=5)
    ax.text(*(grasp + (-0.006, 0.0)), "grasp", fontsize=FONT_SIZE, ha="right", va="center")
    ax.text(*(camera + (0.0, 0.5 * depth)), f"{np.degrees(2 * half_fov):.0f}°",
            fontsize=FONT_SIZE, ha="center", va="center", color=OKABE_ITO["blue"])
    for origin, R in ((np.zeros(2), np.eye(3)), (camera, T[:3, :3])):
        for column, colour, axis in ((0, AXIS_COLOURS[0], "x"), (2, AXIS_COLOURS[2], "z")):
            d = 0.03 * R[[0, 2], column]
            ax.annotate("", origin + d, origin, arrowprops=dict(arrowstyle="-|>", color=colour,
                        lw=1.4, shrinkA=0, shrinkB=0))
            beside = origin + d + (0.006, 0.0) if axis == "z" else origin + 1.35 * d
            ax.text(*beside, f"${axis}$", color=colour, fontsize=FONT_SIZE,
                    ha="left" if axis == "z" else "center", va="center")
    ax.text(-0.005, -0.005, "hand", fontsize=FONT_SIZE, ha="right", va="bottom")
    ax.text(*(camera + (0.003, -0.004)), "camera", fontsize=FONT_SIZE, ha="left", va="bottom")
    ax.set_aspect("equal")
    ax.set_xlim(-0.075, 0.135)
    ax.set_ylim(camera[1] + depth + 0.005, -0.03)              # the hand's z points down
    ax.set_xlabel("hand x [m]", fontsize=FONT_SIZE)
    ax.set_ylabel("hand z [m]", fontsize=FONT_SIZE)
    ax.tick_params(labelsize=MIN_FONT_SIZE)
    ax.set_title("on the hand", fontsize=FONT_SIZE)


# ------------------------------------------------------------ adaptive loop

def _junction(ax: Axes, centre: Sequence[float], signs: dict[str, str],
              radius: float = 0.12) -> None:
    """A summing junction: a circle with a sign at each input ("left", "top", "bottom")."""
    from matplotlib.patches import Circle

    ax.add_patch(Circle(centre, radius, facecolor="white", edgecolor="k", lw=1.2))
    offsets = {"left": (-1.0, 0.55), "top": (-0.6, 1.0), "bottom": (-0.6, -1.0)}
    for side, sign in signs.items():
        dx, dy = offsets[side]
        ax.text(centre[0] + 1.5 * radius * dx, centre[1] + 1.5 * radius * dy, sign,
                ha="center", va="center", fontsize=FONT_SIZE + 1)


def adaptive_loop(ax: Axes | None = None) -> Axes:
    r"""The block diagram of :class:`pandalab.control.AdaptiveController` in its loop.

    The reference :math:`q_d, \dot q_d` and the filtered state :math:`\hat q,
    \dot{\hat q}` meet at a summing junction, giving the errors
    :math:`\tilde q = \hat q - q_d`, :math:`\dot{\tilde q}`; from them and the
    reference the controller forms the sliding variable
    :math:`s = \dot{\tilde q} + \Lambda\tilde q` and the reference motion
    :math:`\dot q_r = \dot q_d - \Lambda\tilde q`,
    :math:`\ddot q_r = \ddot q_d - \Lambda\dot{\tilde q}`. The adaptation
    :math:`\dot{\hat m} = -\gamma\, Y_m^\top s`, projected on :math:`[0, m_{\max}]`,
    feeds :math:`\hat m` into the model term
    :math:`\hat M\ddot q_r + \hat C\dot q_r + \hat G + Y_m \hat m` (the arm model and
    the point-mass regressor :func:`pandalab.control.point_mass_regressor`), from
    which a second junction takes the damping :math:`K_D s` (:math:`K_D = \kappa
    \hat M(q)` by default). The torque, clipped to the limits, drives the arm; the
    joint Kalman filter turns the noisy readings :math:`q + v` and the torque into
    :math:`\hat q, \dot{\hat q}`. A dashed frame holds what the controller's
    ``command`` computes; under each block, the pandalab modules it comes from.

    Parameters
    ----------
    ax : matplotlib Axes, optional
        Where to draw; a new column-wide figure when None.

    Returns
    -------
    matplotlib.axes.Axes
    """
    ax = _canvas(ax, 3.55)
    red, blue, orange = OKABE_ITO["vermillion"], OKABE_ITO["sky blue"], OKABE_ITO["orange"]
    _controller_frame(ax, (0.72, 1.1), (5.38, 3.52))
    sum_e, sum_tau, y = (0.95, 1.75), (4.18, 1.75), 1.75
    _block(ax, 1.3, 1.3, 1.65, 0.9, [r"$s = \dot{\tilde q} + \Lambda\tilde q$",
                                     r"$\dot q_r = \dot q_d - \Lambda\tilde q$",
                                     r"$\ddot q_r = \ddot q_d - \Lambda\dot{\tilde q}$"],
           colour=red)
    _block(ax, 3.12, 1.35, 0.8, 0.8, ["$K_D\\, s$", r"$K_D = \kappa\hat M$"], colour=red)
    _block(ax, 1.2, 2.5, 1.35, 0.9, [r"$\dot{\hat m} = -\gamma\, Y_m^\top s$",
                                     "on $[0, m_{max}]$"], colour=red)
    _block(ax, 3.0, 2.5, 2.25, 0.9, [r"$\hat M\ddot q_r + \hat C\dot q_r + \hat G + Y_m\hat m$"],
           module=_module_names(dynamics.PandaModel, learning, control.point_mass_regressor),
           colour=orange)
    _block(ax, 4.45, 1.45, 0.8, 0.6, [r"clip $\pm\tau_{max}$"], colour=red)
    _block(ax, 5.5, 1.3, 0.95, 0.9, ["arm"], module=_module_names(sim.PandaSim), colour="k")
    _block(ax, 3.2, 0.1, 2.05, 0.75, ["joint Kalman filter"],
           module=_module_names(estimation.JointFilter), colour=blue)
    _junction(ax, sum_e, {"left": "−", "bottom": "+"})
    _junction(ax, sum_tau, {"left": "−", "top": "+"})
    _arrow(ax, [(0.05, y), (sum_e[0] - 0.12, y)], r"$q_d, \dot q_d$", at=(0.08, y + 0.05),
           ha="left")
    _arrow(ax, [(0.6, y), (0.6, 2.35), (1.45, 2.35), (1.45, 2.2)], r"$\dot q_d, \ddot q_d$",
           at=(0.66, 2.05), ha="left", va="center", dashed=True)
    _arrow(ax, [(sum_e[0] + 0.12, y), (1.3, y)])
    _arrow(ax, [(2.95, y), (3.12, y)])
    _arrow(ax, [(1.85, 2.2), (1.85, 2.5)], "$s$", at=(1.9, 2.35), ha="left", va="center")
    _arrow(ax, [(2.75, 2.2), (2.75, 2.7), (3.0, 2.7)], r"$\dot q_r, \ddot q_r$",
           at=(2.7, 2.35), ha="right", va="center")
    _arrow(ax, [(2.55, 3.1), (3.0, 3.1)], r"$\hat m$", at=(2.77, 3.15))
    _arrow(ax, [(3.92, y), (sum_tau[0] - 0.12, y)])
    _arrow(ax, [(sum_tau[0], 2.5), (sum_tau[0], y + 0.12)])
    _arrow(ax, [(sum_tau[0] + 0.12, y), (4.45, y)])
    _arrow(ax, [(5.25, y), (5.5, y)])
    _arrow(ax, [(4.85, 1.45), (4.85, 0.85)], r"$\tau$", at=(4.91, 1.0), ha="left", va="center")
    _arrow(ax, [(5.97, 1.3), (5.97, 0.47), (5.25, 0.47)], "$q + v$", at=(6.03, 0.9),
           ha="left", va="center")
    _arrow(ax, [(3.2, 0.47), (sum_e[0], 0.47), (sum_e[0], y - 0.12)],
           r"$\hat q, \dot{\hat q}$", at=(2.1, 0.52))
    return _typeset(ax)


def _controller_frame(ax: Axes, low: tuple[float, float], high: tuple[float, float]) -> None:
    """A dashed frame around what ``AdaptiveController.command`` computes, named at its foot."""
    from matplotlib.patches import Rectangle

    ax.add_patch(Rectangle(low, high[0] - low[0], high[1] - low[1], facecolor="none",
                           edgecolor=_GREY, lw=1.0, ls="--"))
    ax.text(low[0] + 0.33, low[1] + 0.03, f"{_module_names(control.AdaptiveController)}."
            f"{control.AdaptiveController.__name__}", family="monospace",
            fontsize=MIN_FONT_SIZE, color=_GREY, va="bottom")
