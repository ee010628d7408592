"""Shared fixtures: seeded generators and random configurations inside the limits."""

import numpy as np
import pytest

from pandalab import robot


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def random_configurations(rng, n, margin=0.1):
    """n configurations drawn uniformly inside the joint limits shrunk by ``margin`` rad."""
    lim = robot.joint_limits()
    return rng.uniform(lim.q_min + margin, lim.q_max - margin, size=(n, robot.N_JOINTS))
