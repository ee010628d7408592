"""Shared fixtures: seeded generators and random configurations inside the limits."""

import numpy as np
import pytest

from pandalab import robot


@pytest.fixture(scope="module")
def one_torch_thread():
    """One torch thread for a module's tiny networks: two were 6x slower here while
    another process kept the second core busy."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def random_configurations(rng, n, margin=0.1):
    """n configurations drawn uniformly inside the joint limits shrunk by ``margin`` rad."""
    lim = robot.joint_limits()
    return rng.uniform(lim.q_min + margin, lim.q_max - margin, size=(n, robot.N_JOINTS))
