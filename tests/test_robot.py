import numpy as np
import pybullet as p
import pytest

from pandalab import robot


@pytest.fixture(scope="module")
def loaded():
    c = p.connect(p.DIRECT)
    body = p.loadURDF(str(robot.urdf_path()), useFixedBase=True,
                      flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c)
    yield c, body
    p.disconnect(physicsClientId=c)


def link_index(c, body, name):
    for j in range(p.getNumJoints(body, physicsClientId=c)):
        if p.getJointInfo(body, j, physicsClientId=c)[12].decode() == name:
            return j
    raise KeyError(name)


def test_limits_match_the_csv():
    lim = robot.joint_limits()
    assert lim.q_min.shape == (7,)
    assert np.all(lim.q_min < lim.q_max)
    assert lim.q_max[3] == pytest.approx(-0.0698)
    np.testing.assert_array_equal(lim.tau_max, [87, 87, 87, 87, 12, 12, 12])
    assert np.all((lim.q_min <= robot.Q_READY) & (robot.Q_READY <= lim.q_max))


def test_inertias_are_physical():
    """Each tensor is SPD and meets the triangle inequality (Bullet zeroes one that fails)."""
    for link in robot.inertials().values():
        eig = np.linalg.eigvalsh(link.inertia)
        assert np.all(eig > 0), link.name
        assert eig[0] + eig[1] >= eig[2], link.name


def test_urdf_carries_the_identified_inertials(loaded):
    c, body = loaded
    for name, link in robot.inertials().items():
        if name == "panda_link0":  # the fixed base: its inertia never enters the dynamics
            continue
        j = link_index(c, body, name)
        info = p.getDynamicsInfo(body, j, physicsClientId=c)
        assert info[0] == pytest.approx(link.mass), name
        np.testing.assert_allclose(info[3], link.com, atol=1e-9, err_msg=name)
        np.testing.assert_allclose(sorted(info[2]), np.linalg.eigvalsh(link.inertia),
                                   rtol=1e-6, err_msg=name)


def test_link7_and_hand_are_separate_bodies(loaded):
    """link7 carries Gaz's link-7 row only; hand and fingers are added on top (1.49 kg)."""
    c, body = loaded
    masses = {name: p.getDynamicsInfo(body, link_index(c, body, name), physicsClientId=c)[0]
              for name in ("panda_link7", "panda_hand", "panda_leftfinger",
                           "panda_rightfinger", "panda_link8", "panda_grasptarget")}
    assert masses["panda_link7"] == pytest.approx(0.735522)
    assert masses["panda_hand"] == pytest.approx(0.73)
    assert sum(masses.values()) == pytest.approx(0.735522 + 0.73 + 0.03)


def test_frame_only_links_add_no_inertia(loaded):
    """pybullet_data's 0.1 kg m^2 placeholders on link8 and grasptarget are removed."""
    c, body = loaded
    for name in ("panda_link8", "panda_grasptarget"):
        info = p.getDynamicsInfo(body, link_index(c, body, name), physicsClientId=c)
        assert info[0] == 0.0
        np.testing.assert_array_equal(info[2], [0.0, 0.0, 0.0])


def test_urdf_joint_limits_are_frankas(loaded):
    c, body = loaded
    lim = robot.joint_limits()
    for j in range(7):
        info = p.getJointInfo(body, j, physicsClientId=c)
        assert (info[8], info[9]) == pytest.approx((lim.q_min[j], lim.q_max[j]))


def test_urdf_meshes_come_from_pybullet_data():
    text = robot.urdf_text()
    assert "package://" not in text
    assert str(robot.pybullet_panda_dir()) in text
    assert "<mimic" not in text


def test_urdf_path_is_stable():
    assert robot.urdf_path() == robot.urdf_path()
    assert robot.urdf_path().read_text() == robot.urdf_text()


def test_coulomb_levels_are_half_gaz_span():
    levels = robot.coulomb_friction_levels()
    assert levels.shape == (7,)
    np.testing.assert_allclose(levels, robot.friction_parameters().phi1 / 2)
