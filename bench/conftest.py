import numpy as np
import pytest

from sasse.estimator import SASSE
from sasse.synthetic import make_scene

D, R, B = 1024, 50, 16


@pytest.fixture(scope="session")
def big_scene():
    """n = 7000 training frames, d = 1024, four separated rooms."""
    return make_scene(7000, 2000, d=D, n_regions=4, seed=0)


@pytest.fixture(scope="session")
def models(big_scene):
    out = {}
    for k in (1, 10):
        est = SASSE(r=R, n_clusters=k, precision=B, random_state=0).fit(big_scene.X_train, big_scene.poses_train)
        out[k] = est
    return out


@pytest.fixture(scope="session")
def queries(big_scene):
    return np.ascontiguousarray(big_scene.X_test, dtype=np.float32)
