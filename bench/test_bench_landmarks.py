"""Per-stage query time of the landmark refinement.

Run: python -m pytest bench/test_bench_landmarks.py --benchmark-only
Stages: RootSIFT features on a rendered 640 x 480 frame (1,000 keypoints); the SASSE
stage (VLAD-RootSIFT descriptor of the frame + the regression); ADC 2-NN
matching of 1,000 query descriptors against 2,000 landmarks (PQ 16 x 6 bits), over all
landmarks and over those visible from the prior; LO-RANSAC P3P + LM on 300 matches
with 40% outliers; the whole C++ query (matching + RANSAC).
Measured (medians, this shared 2-core machine at load ~13, --benchmark-max-time=0.5,
2026-12-16): features 424 ms, SASSE 352 ms, matching 94.8 ms over all landmarks / 39.0 ms
prior-restricted, RANSAC 0.26 ms, query 112 / 60.3 ms (bench/README.md).
"""
import numpy as np
import pytest

from sasse._core import landmarks as lmk
from sasse._core import pose as ap
from sasse.datasets import render as rd
from sasse.landmarks.build import rootsift
from sasse.landmarks.pq import encode_pq, train_pq

K = rd.DEFAULT_K
W, H = rd.WIDTH, rd.HEIGHT


@pytest.fixture(scope="module")
def frame():
    room = rd.make_room(seed=0)
    P = rd.trajectory(room, 1, seed=0)[0]
    from sasse.pose import quat_to_rotmat

    return rd.render(room, quat_to_rotmat(P[:4]), P[4:])


@pytest.fixture(scope="module")
def scene():
    """2,000 landmarks on the walls of a 6 x 5 x 3 m room, RootSIFT-like descriptors."""
    rng = np.random.default_rng(0)
    n = 2000
    Pw = rng.uniform([-3, -2.5, 0], [3, 2.5, 3], size=(n, 3))
    wall = rng.integers(0, 4, n)
    Pw[wall == 0, 0], Pw[wall == 1, 0], Pw[wall == 2, 1], Pw[wall == 3, 1] = -3, 3, -2.5, 2.5
    D = np.sqrt(rng.dirichlet(np.full(128, 0.3), size=n)).astype(np.float32)
    C = train_pq(D, 16, 6)
    m = lmk.LandmarkMap(Pw, encode_pq(C, D), lmk.PqCodebook(C))
    c = np.array([0.0, 0.0, 1.5])
    R_wc = rd.camera_rotation(0.0)
    R, t = R_wc.T, -R_wc.T @ c
    Xc = Pw @ R.T + t
    uv = Xc[:, :2] / Xc[:, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    vis = (Xc[:, 2] > 0.1) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    kp = np.vstack([uv[vis] + 0.5 * rng.normal(size=(vis.sum(), 2)), rng.uniform([0, 0], [W, H], (1000 - vis.sum(), 2))])
    desc = np.vstack([D[vis] + 0.01 * rng.normal(size=(vis.sum(), 128)).astype(np.float32),
                      np.sqrt(rng.dirichlet(np.full(128, 0.3), size=1000 - vis.sum())).astype(np.float32)])
    return m, kp, desc, ap.to_pose(R, t)


def test_stage_features_rootsift(benchmark, frame):
    benchmark(rootsift, frame, 1000)


def test_stage_sasse(benchmark, frame):
    """The SASSE stage: the VLAD-RootSIFT descriptor of the image and the pose regression
    (recommended configuration, r = 20, k = 4, fitted on random descriptors of d = 1024)."""
    from sasse.estimator import RECOMMENDED, SASSE
    from sasse.features.descriptor import make_descriptor

    room = rd.make_room(seed=0)
    from sasse.pose import quat_to_rotmat

    P = rd.trajectory(room, 4, seed=1)
    imgs = [rd.render(room, quat_to_rotmat(p[:4]), p[4:]) for p in P]
    desc = make_descriptor("vlad-rootsift", 1000, seed=0)
    desc.fit([desc.local.compute(im) for im in imgs])
    rng = np.random.default_rng(0)
    X = rng.normal(size=(400, desc.dim)).astype(np.float32)
    poses = np.column_stack([np.ones(400), np.zeros((400, 3)), rng.uniform(-2, 2, (400, 3))])
    core = SASSE(**RECOMMENDED, random_state=0).fit(X, poses).core_model("float16")
    benchmark(lambda: core.predict(desc.compute(frame)))


@pytest.mark.parametrize("restrict", [False, True])
def test_stage_matching(benchmark, scene, restrict):
    m, kp, desc, prior = scene
    cand = m.visible(prior, K, W, H, 0.5) if restrict else None
    benchmark.extra_info["candidates"] = len(m) if cand is None else len(cand)
    # what LandmarkMap.localize runs: the distinct second neighbour at the default separation
    benchmark(lmk.pq_search_2nn, m.codebook, m.codes, desc, cand, positions=m.positions,
              separation=lmk.DEFAULT_SEPARATION)


def test_stage_ransac(benchmark):
    rng = np.random.default_rng(1)
    n = 300
    uv = rng.uniform([0, 0], [W, H], size=(n, 2))
    z = rng.uniform(1, 5, n)
    X = np.column_stack([(uv - K[:2, 2]) / [K[0, 0], K[1, 1]] * z[:, None], z])
    kp = uv + 0.5 * rng.normal(size=uv.shape)
    out = rng.uniform(size=n) < 0.4
    kp[out] = rng.uniform([0, 0], [W, H], size=(out.sum(), 2))
    benchmark(ap.estimate_absolute_pose, kp, X, K)


@pytest.mark.parametrize("restrict", [False, True])
def test_query_matching_and_ransac(benchmark, scene, restrict):
    m, kp, desc, prior = scene
    r = benchmark(m.localize, kp, desc, K, prior, restrict_to_prior=restrict, retry_all=False,
                  image_size=(W, H))
    assert r["refined"]
