import numpy as np
import pytest

from sasse.synthetic import make_scene


@pytest.hookimpl(tryfirst=True)
def pytest_configure(config):
    """With ``-n`` (xdist's ``load`` distribution), the tests of one ``xdist_group`` run
    on one worker and the others are spread one by one (``loadgroup``): a module whose
    fixture renders, trains or builds (the demo, the C++ install) marks its tests with a
    group, so that its fixture runs once, not once per worker.  A worker parses the
    command line itself (``-n`` alone reads as no distribution there), so it is told to
    send its tests' groups, which every scheduler but ``loadgroup`` ignores."""
    if hasattr(config, "workerinput"):
        config.option.loadgroup = True
    elif getattr(config.option, "dist", None) == "load":
        config.option.dist = "loadgroup"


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


@pytest.fixture(scope="session")
def wall_localizer():
    """The factory ``wall_localizer(seed, n, half_width)``; a fixture, since a test module
    cannot import ``conftest`` by name when tests/attack has its own conftest."""
    return _wall_localizer


@pytest.fixture(scope="session")
def export_scene():
    """bench/export_scene.py as a module (its writers of COLMAP and kapture exports)."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("export_scene", Path(__file__).parents[1] / "bench" / "export_scene.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _wall_localizer(seed: int, n: int, half_width: float):
    """``(Localizer, P, D)``: a synthetic map of ``n`` landmarks on a wall 3.5-4.5 m ahead
    (x in +-half_width, y in +-2.6 m), each with a random RootSIFT-like descriptor
    (kind rootsift-map) coded by PQ 16 x 6, the mapping camera PINHOLE 640 x 480 f 500,
    and a small SASSE on random descriptors (its prior is not meant to be good)."""
    import sasse
    from sasse.features import ImageDescriptor, LocalFeatures, VLAD
    from sasse.landmarks.mapfile import LandmarkMapData
    from sasse.landmarks.pq import encode_pq, train_pq

    rng = np.random.default_rng(seed)
    P = np.column_stack([rng.uniform(-half_width, half_width, n), rng.uniform(-2.6, 2.6, n),
                         rng.uniform(3.5, 4.5, n)])
    D = np.abs(rng.normal(size=(n, 128))).astype(np.float32)
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    C = train_pq(D, 16, 6)
    intr = {"fx": 500.0, "fy": 500.0, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480}
    data = LandmarkMapData.from_arrays(P, encode_pq(C, D), C, intr, feature="rootsift-map", max_features=1000)
    X = rng.normal(size=(80, 256))
    poses = np.zeros((80, 7))
    poses[:, 0] = 1.0
    poses[:, 4:] = rng.normal(size=(80, 3)) * 0.05
    est = sasse.SASSE(r=8, encoding="continuous", random_state=0).fit(X, poses)
    vlad = VLAD(n_clusters=2).set_codebook(np.abs(rng.normal(size=(2, 128))).astype(np.float32))
    loc = sasse.Localizer(est, ImageDescriptor(LocalFeatures("rootsift-map", 1000), vlad))
    loc.set_landmarks(data)
    return loc, P, D
