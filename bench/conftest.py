import os

import numpy as np
import pytest

from sasse.estimator import SASSE
from sasse.synthetic import make_scene

D, R, B = 1024, 50, 16


def pytest_benchmark_update_machine_info(config, machine_info):
    """Record how busy the machine was (1, 5, 15 min load averages when the JSON is
    written): timings on a shared machine are only comparable with their load."""
    machine_info["loadavg_at_save"] = list(os.getloadavg())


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
def query_scene():
    """``(X_train, poses_train, X_test)``: n = 1000 training and 1000 query frames,
    d = 1024 (float32), four rooms: the single-query benchmarks (floor, latency)."""
    s = make_scene(1000, 1000, d=D, n_regions=4, seed=0)
    return (np.ascontiguousarray(s.X_train, np.float32), s.poses_train,
            np.ascontiguousarray(s.X_test, np.float32))


@pytest.fixture(scope="session")
def query_estimators(query_scene):
    """SASSE at r = 50, b = 16, k in {1, 4} on :func:`query_scene`."""
    X, P, _ = query_scene
    return {k: SASSE(r=R, n_clusters=k, precision=B, random_state=0).fit(X, P) for k in (1, 4)}


@pytest.fixture(scope="session")
def queries(big_scene):
    return np.ascontiguousarray(big_scene.X_test, dtype=np.float32)


# ---------------------------------------------------------------- demo-scene frames
# Rendered with the demo renderer (sasse.datasets.render), 640 x 480, nothing downloaded.

@pytest.fixture(scope="session")
def demo_room():
    from sasse.datasets import render as rd

    return rd.make_room(seed=0)


def _render_frames(room, n, seed, stride=10):
    """``n`` BGR 640 x 480 frames and their poses (n, 7): every ``stride``-th frame of a
    30 Hz demo trajectory, so that the frames spread around the room."""
    from sasse.datasets import render as rd
    from sasse.pose import quat_to_rotmat

    P = rd.trajectory(room, n * stride, seed=seed)[::stride]
    return [rd.render(room, quat_to_rotmat(p[:4]), p[4:]) for p in P], P


@pytest.fixture(scope="session")
def frames_of():
    """``frames_of(room, n, seed, stride=10) -> (frames, poses)``, see ``_render_frames``."""
    return _render_frames


@pytest.fixture(scope="session")
def one_cv2_thread():
    """OpenCV on one thread, as a per-frame query would run beside other work."""
    import cv2

    n = cv2.getNumThreads()
    cv2.setNumThreads(1)
    yield
    cv2.setNumThreads(n)


@pytest.fixture(scope="session")
def write_pngs():
    """``write(folder, images, name)``: ``images`` written as PNG files ``folder / name.format(i)``;
    returns their paths (str), in order."""
    import cv2

    def write(folder, images, name):
        paths = []
        for i, im in enumerate(images):
            path = folder / name.format(i)
            cv2.imwrite(str(path), im)
            paths.append(str(path))
        return paths

    return write
