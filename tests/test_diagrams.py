"""Tests of pandalab.diagrams and of the book's {pandalab-diagram} directive.

The schematics must show the library's own geometry: each test reads the drawn
artists back and compares them with the constants and functions they depict.
"""

import importlib.util
import io
import re
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Polygon, Rectangle  # noqa: E402
from matplotlib.text import Text  # noqa: E402

from pandalab import (  # noqa: E402
    diagrams,
    kinematics,
    perception,
    robot,
    sim,
    style,
    symbolic,
    task,
)

EXT = Path(__file__).resolve().parents[1] / "book" / "_ext"
DRAWINGS = ("pipeline", "panda_frames", "two_link_arm", "camera_model", "scene_from_above",
            "adaptive_loop")


def _figure(drawing) -> Figure:
    return drawing if isinstance(drawing, Figure) else drawing.figure


@pytest.fixture
def close_all():
    yield
    plt.close("all")


def _texts(figure: Figure) -> list[Text]:
    return [t for t in figure.findobj(Text) if t.get_visible() and t.get_text().strip()]


def _extension():
    spec = importlib.util.spec_from_file_location("diagram_pages", EXT / "diagram_pages.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# ------------------------------------------------------------------- every drawing

@pytest.mark.parametrize("name", DRAWINGS)
def test_draws_without_warnings_at_column_width_and_readable_size(name, close_all):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        drawing = getattr(diagrams, name)()
        figure = _figure(drawing)
        figure.canvas.draw()                     # ticks and legends exist once drawn
    expected = Figure if name == "camera_model" else matplotlib.axes.Axes
    assert isinstance(drawing, expected)
    assert figure.get_figwidth() == pytest.approx(diagrams.COLUMN_WIDTH)
    texts = _texts(figure)
    assert texts, "a schematic without a single label"
    small = [(t.get_text(), t.get_fontsize()) for t in texts
             if t.get_fontsize() < diagrams.MIN_FONT_SIZE]
    assert not small, f"text below {diagrams.MIN_FONT_SIZE} pt: {small}"


@pytest.mark.parametrize("name", DRAWINGS)
def test_nothing_is_cut_off_at_the_figure_edge(name, close_all):
    # A label or line running off the figure leaves ink on its outermost pixels.
    figure = _figure(getattr(diagrams, name)())
    figure.canvas.draw()
    pixels = np.asarray(figure.canvas.buffer_rgba())[..., :3]
    border = np.concatenate([pixels[:2].reshape(-1, 3), pixels[-2:].reshape(-1, 3),
                             pixels[:, :2].reshape(-1, 3), pixels[:, -2:].reshape(-1, 3)])
    assert (border == 255).all(), f"{(border < 255).any(axis=1).sum()} inked border pixels"


@pytest.mark.parametrize("name", ("pipeline", "two_link_arm", "scene_from_above",
                                  "adaptive_loop"))
def test_draws_into_a_given_axes(name, close_all):
    figure = plt.figure()
    ax = figure.add_subplot()
    assert getattr(diagrams, name)(ax=ax) is ax


def test_3d_drawings_draw_into_a_given_axes_or_figure(close_all):
    ax = plt.figure().add_subplot(projection="3d")
    assert diagrams.panda_frames(ax=ax) is ax
    figure = plt.figure()
    assert diagrams.camera_model(figure) is figure and len(figure.axes) == 2


def test_colours_are_the_books_palette():
    assert set(diagrams.OKABE_ITO.values()) == set(style.PALETTE)
    assert diagrams.COLUMN_WIDTH == style.COLUMN_WIDTH
    assert set(diagrams.AXIS_COLOURS) <= set(style.PALETTE)
    assert len(set(diagrams.AXIS_COLOURS)) == 3


# ------------------------------------------------------------------------ pipeline

ALL_BLOCKS = ("simulator", "true-model", "estimation", "planning", "controller", "model")


def test_pipeline_rejects_an_unknown_highlight_naming_the_argument():
    with pytest.raises(ValueError, match=r"highlight = 'bad' is not one of 'modeling'"):
        diagrams.pipeline(highlight="bad")


@pytest.mark.parametrize(("highlight", "expected"), [
    (None, set()),
    ("modeling", {"true-model", "model"}),
    ("perception-planning", {"estimation", "planning"}),
    ("control", {"controller"}),
    ("integration", set(ALL_BLOCKS)),
])
def test_pipeline_emphasises_the_blocks_each_part_opens(highlight, expected, close_all):
    ax = diagrams.pipeline(highlight=highlight)
    blocks = [p for p in ax.patches if p.get_gid()]
    assert sorted(p.get_gid() for p in blocks) == sorted(ALL_BLOCKS)
    assert {p.get_gid() for p in blocks if p.get_linewidth() > 2} == expected


def test_pipeline_names_the_modules_of_the_objects_it_shows(close_all):
    texts = {t.get_text() for t in diagrams.pipeline().texts}
    for obj in (sim.PandaSim, perception.detect, kinematics.ik):
        module = obj.__module__.removeprefix("pandalab.")
        assert any(module in t.split(", ") for t in texts), module
    for signal in (r"$\tau$ (clipped)", "$q + v$, RGB-D", r"$q_d, \dot q_d, \ddot q_d$"):
        assert signal in texts


# ---------------------------------------------------------------------- Panda frames

def test_panda_frames_are_the_kinematics_frames(rng, close_all):
    lim = robot.joint_limits()
    for q in (robot.Q_READY, rng.uniform(lim.q_min + 0.1, lim.q_max - 0.1)):
        ax = diagrams.panda_frames(q)
        lines = {line.get_gid(): np.array(line.get_data_3d()).T for line in ax.get_lines()}
        links = lines["links"]
        poses = kinematics.link_poses(q)
        expected = [np.zeros(3), *(T[:3, 3] for name, T in zip(kinematics.LINK_FRAMES, poses,
                                                               strict=True) if name != "hand")]
        np.testing.assert_allclose(links, expected, atol=1e-12)
        np.testing.assert_allclose(lines["camera-mount"], [kinematics.fk(q, "hand")[:3, 3],
                                           kinematics.fk(q, "camera")[:3, 3]], atol=1e-12)
        plt.close(ax.figure)


def test_panda_frames_label_every_frame_once(close_all):
    ax = diagrams.panda_frames()
    labels = [t.get_text() for t in ax.texts]
    names = [name for label in labels for name in label.split(", ")]
    assert sorted(names) == sorted(["0", "1", "2", "3", "4", "5", "6", "7", "flange", "hand",
                                    "grasp", "camera"])
    # At the ready pose frames 1 and 2, 5 and 6, flange and hand share their origins.
    assert {"1, 2", "5, 6", "flange, hand"} <= set(labels)


def test_panda_frames_axes_are_the_frames_columns(close_all):
    ax = diagrams.panda_frames()
    frames = np.concatenate([np.eye(4)[None], kinematics.link_poses(robot.Q_READY),
                             kinematics.fk(robot.Q_READY, "camera")[None]])
    quivers = {c.get_gid(): c for c in ax.collections}
    for axis, colour in zip("xyz", diagrams.AXIS_COLOURS, strict=True):
        quiver = quivers[f"{axis}-axes"]
        tips, tails = np.array(quiver._segments3d)[:len(frames)].transpose(1, 0, 2)  # shafts
        np.testing.assert_allclose(tails, frames[:, :3, 3], atol=1e-12)
        directions = (tips - tails) / np.linalg.norm(tips - tails, axis=1, keepdims=True)
        np.testing.assert_allclose(directions, frames[:, :3, "xyz".index(axis)], atol=1e-9)
        assert matplotlib.colors.same_color(quiver.get_color()[0], colour)


# ---------------------------------------------------------------------- two-link arm

@pytest.mark.parametrize("q", [(0.6, 0.5), (-0.4, 1.2), (2.0, -0.7)])
def test_two_link_arm_joints_and_centres_follow_the_model(q, close_all):
    p = symbolic.TWO_LINK_PARAMS
    ax = diagrams.two_link_arm(q)
    (links,) = [line for line in ax.get_lines() if line.get_gid() == "links"]
    q1, q12 = q[0], q[0] + q[1]
    elbow = p["l1"] * np.array([np.cos(q1), np.sin(q1)])
    tip = elbow + p["l2"] * np.array([np.cos(q12), np.sin(q12)])
    np.testing.assert_allclose(links.get_xydata(), [[0, 0], elbow, tip], atol=1e-12)
    centres = [line for line in ax.get_lines() if line.get_marker() == "o"
               and line.get_markerfacecolor() != "white"]
    np.testing.assert_allclose(centres[0].get_xydata(),
                               [p["r1"] * np.array([np.cos(q1), np.sin(q1)]),
                                elbow + p["r2"] * np.array([np.cos(q12), np.sin(q12)])],
                               atol=1e-12)


def test_two_link_arm_lists_the_parameters(close_all):
    texts = {t.get_text() for t in diagrams.two_link_arm().texts}
    for name in ("l1", "l2", "r1", "r2", "m1", "m2", "I1", "I2"):
        assert f"{symbolic.TWO_LINK_PARAMS[name]:g}" in texts, name
    assert {"$l_1$", "$l_2$", "$r_1$", "$r_2$", "$q_1$", "$q_2$", "$g$"} <= texts


# -------------------------------------------------------------------------- camera

def test_camera_model_numbers_are_the_intrinsics(close_all):
    figure = diagrams.camera_model()
    camera = sim.CameraConfig()
    K = camera.intrinsics()
    texts = " | ".join(t.get_text() for t in _texts(figure))
    assert f"$f_x = f_y$ = {K[0, 0]:.1f} px" in texts
    assert f"= ({K[0, 2]:g}, {K[1, 2]:g})" in texts
    assert f"{camera.width} × {camera.height} px" in texts
    assert f"{camera.fov_vertical_deg:g}°" in texts
    across = 2 * np.degrees(np.arctan(K[0, 2] / K[0, 0]))
    assert f"{across:.0f}°" in texts


def test_camera_model_mount_is_the_hand_to_camera_transform(close_all):
    mount = diagrams.camera_model().axes[1]
    (wedge,) = [p for p in mount.patches if isinstance(p, Polygon)]
    apex = wedge.get_xy()[0]
    np.testing.assert_allclose(apex, robot.T_HAND_CAMERA[[0, 2], 3], atol=1e-12)
    (grasp,) = [line for line in mount.get_lines() if line.get_marker() == "o"]
    np.testing.assert_allclose(grasp.get_xydata(), [[0.0, robot.GRASP_OFFSET]])


def test_pinhole_pixel_is_the_projection_of_its_point(close_all):
    pinhole = diagrams.camera_model().axes[0]
    K = sim.CameraConfig().intrinsics()
    lines = {line.get_gid(): np.array(line.get_data_3d()).T for line in pinhole.get_lines()}
    to_camera = diagrams._camera_view(np.eye(3)).T   # plotted (z, -x, -y) back to (x, y, z)
    centre, P = lines["ray"] @ to_camera
    np.testing.assert_allclose(centre, 0.0)
    (pixel,) = lines["pixel"] @ to_camera
    u, v, _ = perception.project(P, K, np.eye(4))
    np.testing.assert_allclose(pixel, [u - K[0, 2], v - K[1, 2], K[0, 0]], atol=1e-9)
    np.testing.assert_allclose(np.cross(pixel, P), 0.0, atol=1e-6)   # on the ray


# ----------------------------------------------------------------------------- scene

def _patch(ax, gid):
    (patch,) = [p for p in ax.patches if p.get_gid() == gid]
    return patch


def test_scene_from_above_is_the_task_scene(close_all):
    ax = diagrams.scene_from_above()
    corners = _patch(ax, "wall").get_xy()
    centre, size = np.array(task.WALL_CENTRE), np.array(task.WALL_SIZE)
    np.testing.assert_allclose(corners.min(axis=0), centre[:2] - size[:2] / 2, atol=1e-12)
    np.testing.assert_allclose(corners.max(axis=0), centre[:2] + size[:2] / 2, atol=1e-12)
    obj = _patch(ax, "object").get_xy()
    np.testing.assert_allclose(obj.max(axis=0) - obj.min(axis=0), task.OBJECT_SIZE[:2])
    (goal,) = [line for line in ax.get_lines() if line.get_gid() == "goal"]
    np.testing.assert_allclose(goal.get_xydata(), [task.GOAL_XY])
    (region,) = [p for p in ax.patches if isinstance(p, Rectangle)
                 and p.get_label() == "object region"]
    np.testing.assert_allclose(region.get_bbox().get_points(),
                               np.array([task.OBJECT_REGION_X, task.OBJECT_REGION_Y]).T)


def test_search_footprints_project_to_the_image_corners(close_all):
    camera = sim.CameraConfig()
    K = camera.intrinsics()
    footprints = diagrams._search_footprints()
    assert footprints.shape == (len(task.SEARCH_VIEWS), 4, 2)
    corners = [(0, 0), (camera.width, 0), (camera.width, camera.height), (0, camera.height)]
    for view, footprint in zip(task.SEARCH_VIEWS, footprints, strict=True):
        for (u, v), xy in zip(corners, footprint, strict=True):
            np.testing.assert_allclose(perception.project([*xy, 0.0], K, task.hand_down(view)),
                                       [u, v, view[2]], atol=1e-9)


# --------------------------------------------------------------------- adaptive loop

def test_adaptive_loop_shows_the_law_and_its_sums(close_all):
    ax = diagrams.adaptive_loop()
    texts = {t.get_text() for t in ax.texts}
    lines = {line for t in texts for line in t.split("\n")}
    for law in (r"$\dot{\hat m} = -\gamma\, Y_m^\top s$", r"$s = \dot{\tilde q} + \Lambda\tilde q$",
                r"$\dot q_r = \dot q_d - \Lambda\tilde q$",
                r"$\hat M\ddot q_r + \hat C\dot q_r + \hat G + Y_m\hat m$"):
        assert law in lines, law
    assert "control.AdaptiveController" in texts
    circles = [p for p in ax.patches if isinstance(p, matplotlib.patches.Circle)]
    assert len(circles) == 2
    assert sorted(texts & {"+", "−"}) == ["+", "−"]


# ------------------------------------------------------------------------ directive

PAGE = """# Diagrams

```{pandalab-diagram} pipeline
:highlight: control
:caption: The loop of the whole course; the Control part opens the highlighted box.
:alt: Block diagram of the course's loop
```

```{pandalab-diagram} scene_from_above
:caption: The scene from above, $x$ forward.
```
"""

BAD_PAGE = """# Bad

```{pandalab-diagram} pipeline
```

```{pandalab-diagram} pipelines
:caption: Not a diagram.
```

```{pandalab-diagram} pipeline
:caption: A bad highlight.
:highlight: everything
```
"""


@pytest.fixture(scope="module")
def built_site(tmp_path_factory):
    from sphinx.application import Sphinx

    src = tmp_path_factory.mktemp("book")
    (src / "conf.py").write_text(f"import sys\nsys.path.insert(0, {str(EXT)!r})\n"
                                 "extensions = ['myst_parser', 'diagram_pages']\n"
                                 "myst_enable_extensions = ['dollarmath']\n")
    (src / "index.md").write_text(PAGE + "\n```{toctree}\nbad\n```\n")
    (src / "bad.md").write_text(BAD_PAGE)
    out, warnings_out = src / "_build", io.StringIO()
    app = Sphinx(str(src), str(src), str(out / "html"), str(out / "doctrees"), "html",
                 status=io.StringIO(), warning=warnings_out, freshenv=True)
    app.build()
    plt.close("all")
    return out / "html", warnings_out.getvalue(), app.env


def test_directive_puts_an_inline_svg_in_a_captioned_figure(built_site):
    html, _, _ = built_site
    page = (html / "index.html").read_text()
    figures = re.findall(r"<figure[^>]*>(.*?)</figure>", page, re.S)
    assert len(figures) == 2
    for figure in figures:
        assert re.search(r"<svg\b[^>]*\brole=\"img\"", figure)
        assert figure.index("<svg") < figure.index("<figcaption>")
    assert 'aria-label="Block diagram of the course&#x27;s loop"' in figures[0]
    assert "the Control part opens the highlighted box" in figures[0]
    assert 'class="math' in figures[1], "the caption's math is parsed"


def test_directive_ids_are_unique_on_a_page(built_site):
    html, _, _ = built_site
    page = (html / "index.html").read_text()
    ids = re.findall(r'\bid="([^"]+)"', page)
    assert len(ids) == len(set(ids))
    references = set(re.findall(r'(?:href="#|url\(#)([^")]+)', page))
    assert references <= set(ids), "every reference in the SVGs resolves"


def test_directive_errors_name_what_is_wrong(built_site):
    _, warnings_out, _ = built_site
    assert re.search(r"bad\.md:\d+: ERROR: pandalab-diagram pipeline: a :caption: is required",
                     warnings_out)
    assert "unknown diagram 'pipelines'; choose one of pipeline" in warnings_out
    assert "highlight = 'everything' is not one of" in warnings_out
    assert "index.md" not in warnings_out


def test_page_is_reread_when_the_drawn_geometry_changes(built_site):
    _, _, env = built_site
    depends = {Path(p).resolve() for p in env.dependencies["index"]}
    for module in (diagrams, kinematics, task):
        assert Path(module.__file__).resolve() in depends, module.__name__


def test_rendered_svg_is_deterministic(close_all):
    render = _extension().render_svg
    first = render("two_link_arm", "a-")
    assert first == render("two_link_arm", "a-")
    assert first.startswith("<svg") and 'id="a-' in first
    assert not re.search(r'\bid="(?!a-)', first)
