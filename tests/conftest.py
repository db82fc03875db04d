import numpy as np
import pytest

from sasse.synthetic import make_scene


@pytest.fixture(scope="session")
def scene():
    """One room, 4 m, any yaw; d = 256 random-Fourier-feature descriptors."""
    return make_scene(3000, 1000, d=256, seed=0)


@pytest.fixture(scope="session")
def small_scene():
    return make_scene(400, 100, d=64, seed=1)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
