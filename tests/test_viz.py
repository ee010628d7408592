"""Tests of pandalab.viz: static meshcat replays and the plot helpers."""

import base64
import json
import os
import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import meshcat  # noqa: E402
import numpy as np  # noqa: E402
import pybullet as p  # noqa: E402
import pytest  # noqa: E402
import umsgpack  # noqa: E402

from pandalab import robot, viz  # noqa: E402

FPS = 30.0


def _random_q(rng, n):
    lim = robot.joint_limits()
    return rng.uniform(lim.q_min + 0.1, lim.q_max - 0.1, size=(n, robot.N_JOINTS))


def _commands(html):
    """The scene commands embedded in a replay page, decoded from base64 msgpack."""
    payload = re.search(r'<script id="pandalab-commands" type="application/json">(.*?)</script>',
                        html, re.S).group(1)
    return [umsgpack.unpackb(base64.b64decode(c)) for c in json.loads(payload)]


def _clips(html):
    """Animation clips by scene path, from the page's single set_animation command."""
    (anim,) = [c for c in _commands(html) if c["type"] == "set_animation"]
    return {a["path"]: a["clip"] for a in anim["animations"]}


def _first_pose(clip):
    tracks = {t["name"]: t["keys"] for t in clip["tracks"]}
    return np.array(tracks[".position"][0]["value"] + tracks[".quaternion"][0]["value"])


@pytest.fixture(scope="module")
def replay_10s():
    """A 10 s replay at 30 fps, recorded at 100 Hz, with one moving box."""
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 10.0, 1001)
    q = robot.Q_READY + 0.3 * np.sin(np.outer(t, rng.uniform(0.2, 1.0, robot.N_JOINTS)))
    box = viz.BoxTrack("cube", (0.05, 0.05, 0.05), (0.8, 0.2, 0.2),
                       np.c_[0.5 + 0 * t, 0 * t, 0.025 + 0.02 * t])
    return viz.replay_html(t, q, fingers=0.02 + 0.02 * np.cos(t), boxes=[box], fps=FPS)


def test_replay_is_self_contained(replay_10s):
    html = replay_10s
    viewer_js = (Path(meshcat.viewer_assets_path()) / "dist" / "main.min.js").read_text()
    assert viewer_js in html
    # The base64 payload is random text ("cdn" occurs in it by chance): check the rest.
    page = re.sub(r'(<script id="pandalab-commands"[^>]*>).*?</script>', r"\1</script>", html,
                  flags=re.S)
    assert "<script src" not in page.lower()
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", page, re.I)
    assert "cdn" not in page.lower()
    assert "fetch(" not in page.split("</script>", 1)[1]   # nothing loaded after the viewer


def test_replay_size_is_small(replay_10s):
    size = len(replay_10s.encode("utf-8"))
    print(f"\n10 s replay at 30 fps with 1 box: {size / 1e6:.2f} MB")
    assert size < 3e6


def test_replay_animates_links_and_box(replay_10s):
    clips = _clips(replay_10s)
    moving = [f"{viz.ROBOT_PATH}/panda_link{i}" for i in range(1, 8)] + [
        f"{viz.ROBOT_PATH}/{n}" for n in ("panda_hand", "panda_leftfinger", "panda_rightfinger")]
    assert set(clips) == {*moving, f"{viz.BOX_PATH}/cube"}
    for clip in clips.values():
        assert clip["fps"] == pytest.approx(FPS)
        for track in clip["tracks"]:
            assert [k["time"] for k in track["keys"]] == list(range(300))
    objects = {c["path"] for c in _commands(replay_10s) if c["type"] == "set_object"}
    assert f"{viz.ROBOT_PATH}/panda_link0/collision" in objects
    assert f"{viz.BOX_PATH}/cube" in objects
    assert "/meshcat/table" in objects


def test_frames_pick_the_nearest_sample():
    # Irregular sampling; the box's x records the time, so each frame shows which
    # sample it picked.
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.005, 0.03, 200))
    box = viz.BoxTrack("clock", (0.1, 0.1, 0.1), (0, 0, 1), np.c_[t, 0 * t, 0 * t])
    html = viz.replay_html(t, np.zeros((len(t), 7)), boxes=[box], fps=FPS, table=False)
    keys = {tr["name"]: tr["keys"] for tr in _clips(html)[f"{viz.BOX_PATH}/clock"]["tracks"]}
    shown = np.array([k["value"][0] for k in keys[".position"]])
    frame_times = t[0] + np.arange(len(shown)) / FPS
    nearest = t[np.abs(t[None, :] - frame_times[:, None]).argmin(axis=1)]
    assert len(shown) == int(np.ceil((t[-1] - t[0]) * FPS))
    np.testing.assert_allclose(shown, nearest, rtol=1e-6)


def test_link_poses_equal_pybullet():
    rng = np.random.default_rng(2)
    q = _random_q(rng, 2)
    fingers = np.array([0.013, 0.03])
    clips = _clips(viz.replay_html([0.0, 1.0], q, fingers=fingers))
    c = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(robot.urdf_path()), useFixedBase=True,
                          flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c)
        for j in range(7):
            p.resetJointState(body, j, float(q[0, j]), physicsClientId=c)
        for j in (9, 10):
            p.resetJointState(body, j, float(fingers[0]), physicsClientId=c)
        for link, name in [(3, "panda_link4"), (8, "panda_hand"), (10, "panda_rightfinger")]:
            s = p.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=c)
            expected = np.array([*s[4], *s[5]])
            got = _first_pose(clips[f"{viz.ROBOT_PATH}/{name}"])
            np.testing.assert_allclose(got, expected, atol=1e-6, err_msg=name)
    finally:
        p.disconnect(physicsClientId=c)


def test_right_finger_mesh_is_turned_half_a_turn():
    # The URDF's right-finger collision origin is rpy (0, 0, pi); the others are identity.
    cmds = _commands(viz.replay_html([0.0], np.zeros((1, 7))))
    transforms = {c["path"]: np.array(c["matrix"]).reshape(4, 4).T
                  for c in cmds if c["type"] == "set_transform"}
    right = transforms[f"{viz.ROBOT_PATH}/panda_rightfinger/collision"]
    np.testing.assert_allclose(right, np.diag([-1.0, -1.0, 1.0, 1.0]), atol=1e-6)
    left = transforms[f"{viz.ROBOT_PATH}/panda_leftfinger/collision"]
    np.testing.assert_allclose(left, np.eye(4), atol=1e-12)


def test_static_box_has_a_fixed_pose():
    quat = [0.0, 0.0, np.sin(np.pi / 8), np.cos(np.pi / 8)]
    box = viz.BoxTrack("fixed", (0.1, 0.2, 0.3), (0.5, 0.5, 0.5), [0.4, -0.1, 0.15], quat)
    html = viz.replay_html([0.0, 1.0], np.zeros((2, 7)), boxes=[box])
    assert f"{viz.BOX_PATH}/fixed" not in _clips(html)
    (cmd,) = [c for c in _commands(html)
              if c["type"] == "set_transform" and c["path"] == f"{viz.BOX_PATH}/fixed"]
    T = np.array(cmd["matrix"]).reshape(4, 4).T
    np.testing.assert_allclose(T[:3, 3], [0.4, -0.1, 0.15], atol=1e-6)
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    np.testing.assert_allclose(T[:2, :2], [[c, -s], [s, c]], atol=1e-6)


def _meshcat_processes():
    count = 0
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            count += b"meshcat" in cmdline.read_bytes()
        except OSError:   # the process ended while we looked
            pass
    return count


def _pybullet_connections():
    return sum(p.getConnectionInfo(physicsClientId=i)["isConnected"] for i in range(64))


def test_no_server_process_and_no_client_left():
    servers, clients = _meshcat_processes(), _pybullet_connections()
    viz.replay_html([0.0, 0.5, 1.0], np.zeros((3, 7)))
    assert _meshcat_processes() == servers
    assert _pybullet_connections() == clients


def test_write_replay_is_atomic_and_readable(tmp_path):
    target = tmp_path / "sub" / "r.html"
    target.parent.mkdir()
    target.write_text("old")
    out = viz.write_replay(target, [0.0, 1.0], np.zeros((2, 7)))
    assert out == target
    assert target.read_text().startswith("<!DOCTYPE html>")
    assert os.listdir(target.parent) == ["r.html"]       # no temporary file left
    assert target.stat().st_mode & 0o444 == 0o444


def test_write_replay_leaves_no_file_on_bad_input(tmp_path):
    with pytest.raises(ValueError, match="q must have shape"):
        viz.write_replay(tmp_path / "r.html", [0.0, 1.0], np.zeros((2, 6)))
    assert list(tmp_path.iterdir()) == []


def test_embed_replay_inside_a_book(tmp_path, monkeypatch):
    (tmp_path / "_config.yml").write_text("title: test\n")
    (tmp_path / "part" / "chapter").mkdir(parents=True)
    monkeypatch.chdir(tmp_path / "part")
    out = viz.embed_replay("pick-and_place1", [0.0, 1.0], np.zeros((2, 7)), height=300)
    assert (tmp_path / "_extra" / "replays" / "pick-and_place1.html").is_file()
    assert 'src="../replays/pick-and_place1.html"' in out.data
    assert 'loading="lazy"' in out.data and 'height="300"' in out.data
    monkeypatch.chdir(tmp_path / "part" / "chapter")
    assert 'src="../../replays/b.html"' in viz.embed_replay("b", [0.0], np.zeros((1, 7))).data
    monkeypatch.chdir(tmp_path)
    assert 'src="./replays/c.html"' in viz.embed_replay("c", [0.0], np.zeros((1, 7))).data


def test_embed_replay_outside_a_book(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = viz.embed_replay("demo", [0.0, 1.0], np.zeros((2, 7)))
    assert (tmp_path / "demo.html").is_file()
    assert 'src="demo.html"' in out.data
    assert not (tmp_path / "_extra").exists()


def _bad_box(**kw):
    args = dict(name="b", size=(0.1, 0.1, 0.1), colour=(1, 0, 0), positions=[0, 0, 0])
    return viz.BoxTrack(**{**args, **kw})


@pytest.mark.parametrize("kwargs, match", [
    (dict(q=np.zeros((3, 6))), r"q must have shape \(N, 7\) with N = 3, got \(3, 6\)"),
    (dict(q=np.zeros((2, 7))), r"q must have shape \(N, 7\) with N = 3, got \(2, 7\)"),
    (dict(q=np.where(np.eye(3, 7) > 0, np.nan, 0.0)), r"q\[0, 0\] = nan is not finite"),
    (dict(times=[0.0, 0.5, 0.5]), r"times must be strictly increasing.*times\[2\]"),
    (dict(times=[0.0, np.inf, 2.0]), r"times\[1\] = inf is not finite"),
    (dict(times=np.zeros((3, 1))), r"times must have shape \(N,\)"),
    (dict(fingers=[0.01, 0.02]), r"fingers must have shape \(N\) with N = 3"),
    (dict(fps=0.0), r"fps"),
    (dict(boxes=[_bad_box(positions=np.zeros((2, 3)))]), r"positions must have N = 3 rows"),
    (dict(boxes=[_bad_box(), _bad_box()]), r"duplicate name"),
    (dict(boxes=["box"]), r"boxes must hold BoxTrack"),
])
def test_replay_rejects_bad_input(kwargs, match):
    args = {"times": [0.0, 0.5, 1.0], "q": np.zeros((3, 7)), **kwargs}
    with pytest.raises(ValueError, match=match):
        viz.replay_html(**args)


@pytest.mark.parametrize("kwargs, match", [
    (dict(name="a/b"), "BoxTrack.name"),
    (dict(size=(0.1, 0.0, 0.1)), "BoxTrack.size"),
    (dict(colour=(1.0, 2.0, 0.0)), "BoxTrack.colour"),
    (dict(positions=np.zeros((4, 2))), r"BoxTrack.positions must have shape \(N, 3\)"),
    (dict(quaternions=[0, 0, 0, 0]), "BoxTrack.quaternions must be non-zero"),
])
def test_box_track_rejects_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _bad_box(**kwargs)


@pytest.mark.parametrize("name", ["../up", "a b", "", "x.html", "é"])
def test_embed_replay_rejects_bad_name(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match="name must be letters"):
        viz.embed_replay(name, [0.0], np.zeros((1, 7)))
    assert list(tmp_path.iterdir()) == []


@pytest.fixture
def viz_close_figures():
    yield
    plt.close("all")


def test_plot_joint_series(viz_close_figures):
    rng = np.random.default_rng(3)
    t = np.linspace(0, 1, 50)
    ax = viz.plot_joint_series(t, rng.normal(size=(50, 7)), ylabel="q [rad]", title="joints")
    assert len(ax.get_lines()) == 7
    legend = ax.get_legend()
    assert [x.get_text() for x in legend.get_texts()] == [str(i) for i in range(1, 8)]
    assert legend.get_title().get_text() == "joint"
    # Above the axes, not over the data.
    ax.figure.canvas.draw()
    assert legend.get_window_extent().y0 >= ax.get_window_extent().y1 - 1
    assert ax.get_ylabel() == "q [rad]" and ax.get_title() == "joints"
    _, given = plt.subplots()
    out = viz.plot_joint_series(t, rng.normal(size=(50, 2)), ax=given, labels=["a", "b"])
    assert out is given and len(given.get_lines()) == 2
    with pytest.raises(ValueError, match=r"Y must have shape \(N, k\) with N = 50"):
        viz.plot_joint_series(t, np.zeros((49, 7)))


def test_plot_matrix(viz_close_figures):
    A = np.arange(12.0).reshape(3, 4) - 2.0
    ax = viz.plot_matrix(A, title="M")
    (image,) = ax.get_images()
    assert image.get_clim() == (-9.0, 9.0)                 # symmetric about zero
    assert len(ax.figure.axes) == 2                        # the heat map and its colourbar
    assert [x.get_text() for x in ax.get_xticklabels()] == ["1", "2", "3", "4"]
    assert [x.get_text() for x in ax.get_yticklabels()] == ["1", "2", "3"]
    with pytest.raises(ValueError, match=r"A must have shape \(m, n\)"):
        viz.plot_matrix(np.zeros(3))


def test_box_footprint_is_the_rectangle_upright_and_turns_with_the_box():
    upright = viz.BoxTrack("b", (0.2, 0.1, 0.3), (0.5, 0.5, 0.5), [0.5, -0.2, 0.15])
    np.testing.assert_allclose(viz.box_footprint(upright),
                               [[0.4, -0.25], [0.6, -0.25], [0.6, -0.15], [0.4, -0.15]],
                               atol=1e-12)
    # Turned 90 degrees about z: the long side now lies along y.
    s = np.sin(np.pi / 4)
    turned = viz.BoxTrack("b", (0.2, 0.1, 0.3), (0.5, 0.5, 0.5), [0.5, -0.2, 0.15],
                          quaternions=[0.0, 0.0, s, s])
    outline = viz.box_footprint(turned)
    np.testing.assert_allclose(outline.min(axis=0), [0.45, -0.3], atol=1e-12)
    np.testing.assert_allclose(outline.max(axis=0), [0.55, -0.1], atol=1e-12)
    # Tipped 45 degrees about x: the shadow is wider than the box in y.
    tipped = viz.BoxTrack("b", (0.2, 0.1, 0.3), (0.5, 0.5, 0.5), [0.5, -0.2, 0.15],
                          quaternions=[np.sin(np.pi / 8), 0.0, 0.0, np.cos(np.pi / 8)])
    width = np.ptp(viz.box_footprint(tipped)[:, 1])
    assert width == pytest.approx((0.1 + 0.3) * np.sqrt(0.5))
    # A moving box is drawn where it starts.
    moving = viz.BoxTrack("b", (0.2, 0.1, 0.3), (0.5, 0.5, 0.5),
                          np.array([[0.5, -0.2, 0.15], [0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(viz.box_footprint(moving), viz.box_footprint(upright))


def test_plot_top_view_draws_each_box_and_the_base(viz_close_figures):
    boxes = [viz.BoxTrack("wall", (0.3, 0.04, 0.3), (0.6, 0.6, 0.65), [0.5, 0.05, 0.15]),
             viz.BoxTrack("object", (0.04, 0.04, 0.08), (0.85, 0.1, 0.1), [0.5, -0.2, 0.04])]
    ax = viz.plot_top_view(boxes, title="scene")
    assert [patch.get_label() for patch in ax.patches] == ["wall", "object"]
    np.testing.assert_allclose(ax.patches[0].get_xy()[:4], viz.box_footprint(boxes[0]))
    assert ax.get_aspect() == 1.0 and ax.get_title() == "scene"
    assert [x.get_text() for x in ax.get_legend().get_texts()] == ["wall", "object",
                                                                   "robot base"]
    with pytest.raises(ValueError, match="boxes must hold BoxTrack objects, got dict"):
        viz.plot_top_view([{"name": "wall"}])


def test_mark_phases_shades_every_other_phase_and_names_each(viz_close_figures):
    t = np.arange(10.0)
    phase = np.array([0, 0, 0, 2, 2, 3, 3, 3, 3, 3])        # phase 1 never happens
    ax = plt.subplots()[1]
    assert viz.mark_phases(ax, t, phase, ["a", "b", "c", "d"]) is ax
    assert [text.get_text() for text in ax.texts] == ["a", "c", "d"]
    spans = [patch.get_x() for patch in ax.patches]         # phases 0 and 3 shaded, 2 not
    assert spans == [0.0, 5.0] and ax.patches[1].get_width() == pytest.approx(4.0)
    # exact: midpoints of small integers, (0 + 3) / 2 etc., have no rounding
    assert [text.get_position()[0] for text in ax.texts] == [1.5, 4.0, 7.0]
    with pytest.raises(ValueError, match=r"phase holds indices from 0 to 3, outside \[0, 2\]"):
        viz.mark_phases(ax, t, phase, ["a", "b", "c"])
    with pytest.raises(ValueError, match=r"phase must be integers of shape \(10,\)"):
        viz.mark_phases(ax, t, phase.astype(float), ["a", "b", "c", "d"])


def test_plot_rgbd_shows_colour_and_depth():
    from pandalab.sim import PandaSim

    with PandaSim() as sim:
        image = sim.camera_image()
    ax_rgb, ax_depth = viz.plot_rgbd(image)
    assert ax_rgb.images[0].get_array().shape == (120, 160, 3)
    np.testing.assert_array_equal(ax_depth.images[0].get_array(), image.depth)
    plt.close("all")


def test_plot_detection_outlines_the_mask_and_marks_the_centroid():
    from pandalab import perception
    from pandalab.sim import PandaSim

    with PandaSim() as sim:
        sim.add_object([0.33, 0.0, 0.02], 0.2, colour=(0.85, 0.1, 0.1, 1.0))
        image = sim.camera_image()
    detection = perception.detect(image, (0.85, 0.1, 0.1))
    ax = viz.plot_detection(image, detection)
    u, v = ax.lines[0].get_data()
    assert (u[0], v[0]) == (detection.u - 0.5, detection.v - 0.5)   # exact: the same subtraction
    assert "pixels" in ax.get_title()
    assert viz.plot_detection(image, None).get_title() == "no detection"
    plt.close("all")


class _Run:
    """What the control plots read from a RunLog."""

    def __init__(self, t, q, q_d, m_hat):
        self.t, self.q, self.q_d, self.m_hat = t, q, q_d, m_hat


def test_plot_tracking_error_draws_the_error_norm_on_a_log_scale(viz_close_figures):
    t = np.linspace(0.0, 1.0, 11)
    q_d = np.tile(robot.Q_READY, (11, 1))
    error = np.zeros((11, 7))
    error[:, 2], error[:, 5] = 3e-3 * t, 4e-3 * t          # |e| = 5e-3 t
    runs = {"a": _Run(t, q_d + error, q_d, 0 * t), "b": _Run(t, q_d + 2 * error, q_d, 0 * t)}
    ax = viz.plot_tracking_error(runs, title="errors")
    assert ax.get_yscale() == "log" and ax.get_title() == "errors"
    np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), 5e-3 * t, atol=1e-15)
    np.testing.assert_allclose(ax.get_lines()[1].get_ydata(), 1e-2 * t, atol=1e-15)
    assert [x.get_text() for x in ax.get_legend().get_texts()] == ["a", "b"]
    with pytest.raises(ValueError, match=r"run 'bad': t must be \(N,\) and q, q_d \(N, 7\)"):
        viz.plot_tracking_error({"bad": _Run(t, q_d[:, :6], q_d[:, :6], t)})


def test_plot_mass_estimate_marks_each_true_mass_and_its_band(viz_close_figures):
    t = np.linspace(0.0, 1.0, 5)
    runs = {"1 kg": _Run(t, None, None, t), "2 kg": _Run(t, None, None, 2 * t)}
    ax = viz.plot_mass_estimate(runs, {"1 kg": 1.0, "2 kg": 2.0}, band=0.1)
    estimates = [line for line in ax.get_lines() if line.get_label() in runs]
    truths = [line for line in ax.get_lines() if line.get_linestyle() == "--"]
    assert len(estimates) == 2 and [line.get_ydata()[0] for line in truths] == [1.0, 2.0]
    assert truths[1].get_color() == estimates[1].get_color()
    assert len(ax.patches) == 2
    band = ax.patches[1]                                   # 2 kg +- 10 %
    assert band.get_y() == pytest.approx(1.8) and band.get_height() == pytest.approx(0.4)
    one = viz.plot_mass_estimate({"x": runs["1 kg"]}, 1.0, band=0.0)
    assert len(one.patches) == 0 and len(one.get_lines()) == 2
    shared = viz.plot_mass_estimate(runs, 2.0)             # one truth, in black, for all runs
    (truth,) = [line for line in shared.get_lines() if line.get_linestyle() == "--"]
    assert truth.get_color() == "k" and len(shared.patches) == 1
    with pytest.raises(ValueError, match="true_mass has no entry for run '2 kg'"):
        viz.plot_mass_estimate(runs, {"1 kg": 1.0})
    with pytest.raises(ValueError, match="band = 2.0 is outside"):
        viz.plot_mass_estimate(runs, 1.0, band=2.0)


def test_table_is_one_markdown_output_with_formatted_numbers():
    out = viz.table([("joint 1", 0.12345, 3), ("a|b", 1.0, 4)], ["name", "x [m]", "n"],
                    formats=["", ".2f", "d"])
    lines = out.data.splitlines()
    assert lines[:2] == ["| name | x [m] | n |", "|---|---|---|"]
    assert lines[2] == "| joint 1 | 0.12 | 3 |" and lines[3] == "| a\\|b | 1.00 | 4 |"
    with pytest.raises(ValueError, match="row 0 has 2 cells, columns has 3"):
        viz.table([(1, 2)], ["a", "b", "c"])
    with pytest.raises(ValueError, match="formats must have 2 entries"):
        viz.table([(1, 2)], ["a", "b"], formats=[""])


def test_plot_cycle_times_counts_every_finite_cycle_and_names_the_percentiles(viz_close_figures):
    rng = np.random.default_rng(4)
    interval = np.r_[np.nan, 1e-3 + 1e-5 * rng.standard_normal(999), 5e-3]   # one stall
    share = 1e-4 + 1e-5 * rng.random(1001)
    top, bottom = viz.plot_cycle_times(interval, share)
    counts = [sum(patch.get_height() for patch in ax.patches) for ax in (top, bottom)]
    assert counts == [1000, 1001]                 # the NaN left out, the stall in the last bin
    assert top.patches[-1].get_height() == 1
    assert "99th percentile" in top.texts[0].get_text()
    assert bottom.get_xlabel().startswith("µs")


def test_plot_law_and_command_one_panel_per_joint(viz_close_figures):
    t = np.linspace(0.0, 1.0, 11)
    tau = np.tile(np.arange(7.0), (11, 1))
    axes = viz.plot_law_and_command(t, tau, tau - 1.0, joints=(1, 3))
    assert [ax.get_ylabel() for ax in axes] == ["joint 2 [N m]", "joint 4 [N m]"]
    np.testing.assert_array_equal(axes[1].get_lines()[1].get_ydata(), tau[:, 3] - 1.0)
