"""Query latency per frame: the paper's query-time figure (Fig. query_time) as a box plot.

Every benchmark here is in group "latency" and times one query per round, cycling
through distinct query frames (a batch benchmark times one batch of M frames per round
and records ``extra_info["frames_per_round"] = M``), so ``stats.data`` holds one
per-frame sample per round, like the paper's 1000 test images.

Operating point: n = 1000 training frames, d = 1024, r = 50, b = 16 (float16 storage);
descriptor-level methods run on a synthetic scene (their cost does not depend on the
descriptor values), the image path on 640 x 480 demo-scene frames held in memory
(decoding a file is not counted), OpenCV on one thread.

Run and plot:
    python -m pytest bench/test_bench_latency.py --benchmark-only --benchmark-json=latency.json
    python bench/plot_latency.py latency.json latency.png
"""
import itertools
import math

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

import sasse
from sasse import _reference as reference
from sasse import pgo
from sasse.baselines import CompressedRetrieval, Retrieval
from sasse.features import FisherVector, ImageDescriptor, LocalFeatures, VLAD, extract
from sasse.pose import quat_to_rotmat

R, B = 50, 16               # the query scene of bench/conftest.py: n = 1000, d = 1024

pytestmark = pytest.mark.benchmark(group="latency")


def per_frame(benchmark, fn, inputs, label, rounds, frames_per_round=1, **info):
    """Time ``fn(x)`` once per round, ``x`` cycling through ``inputs``.  A single-frame
    query runs with BLAS on one thread (as the C++ single query does): a threaded BLAS
    gemv of one query against the retrieval database measured 0.1 ms in one run and 12 ms
    in the next on the shared machine.  Batches keep the default threads."""
    it = itertools.cycle(inputs)
    blas_threads = 1 if frames_per_round == 1 else None
    benchmark.extra_info.update(label=label, frames_per_round=frames_per_round,
                                blas_threads=blas_threads or "default", **info)
    with threadpool_limits(blas_threads, user_api="blas"):
        return benchmark.pedantic(fn, setup=lambda: ((next(it),), {}), rounds=rounds,
                                  warmup_rounds=min(10, max(1, rounds // 10)))


# ------------------------------------------------------------------ SASSE, descriptor in
@pytest.mark.parametrize("k", [1, 4])
def test_cpp_single_query(benchmark, query_estimators, query_scene, k):
    core = query_estimators[k].core_model("float16")
    per_frame(benchmark, core.predict, query_scene[2], f"C++ single, k={k}", 1000,
              kernel=core.kernel, storage_bytes=query_estimators[k].storage_bytes("float16")["total"])


@pytest.mark.parametrize("threads", [0, 1])
def test_cpp_batch(benchmark, query_estimators, query_scene, threads):
    """predict_batch of 1000 frames; num_threads=0 is the default (the persistent pool, one
    thread per CPU this process may use)."""
    core = query_estimators[1].core_model("float16")
    Q = query_scene[2]
    what = "default threads" if threads == 0 else "1 thread"
    per_frame(benchmark, lambda X: core.predict_batch(X, threads), [Q],
              f"C++ batch of {len(Q)} ({what}), k=1", 30, frames_per_round=len(Q), kernel=core.kernel,
              num_threads=threads)


def test_numpy_reference_single(benchmark, query_estimators, query_scene):
    arrays = query_estimators[1].export_arrays("float16")
    per_frame(benchmark, lambda x: reference.predict(arrays, x[None]), query_scene[2],
              "numpy reference, k=1", 1000)


def test_numpy_reference_batch(benchmark, query_estimators, query_scene):
    arrays = query_estimators[1].export_arrays("float16")
    Q = query_scene[2]
    per_frame(benchmark, lambda X: reference.predict(arrays, X), [Q],
              f"numpy reference batch of {len(Q)}, k=1", 10, frames_per_round=len(Q))


# ------------------------------------------------------------------ retrieval peers
@pytest.fixture(scope="module")
def peers(query_scene, query_estimators):
    X, P, _ = query_scene
    full = Retrieval(dtype="float16").fit(X, P)
    # Subsampled to SASSE's storage (k=1, float16): the smallest m that fits.
    m = math.ceil(full.storage_bytes() / query_estimators[1].storage_bytes("float16")["total"])
    return {
        "top-1 retrieval, fp16": full,
        "PCA64+PQ8x8 retrieval": CompressedRetrieval(64, 8, 8, random_state=0).fit(X, P),
        f"top-1 retrieval, every {m}th": Retrieval(subsample=m, dtype="float16").fit(X, P),
    }


@pytest.mark.parametrize("which", [0, 1, 2], ids=["full_fp16", "pca_pq", "subsampled"])
def test_retrieval_single_query(benchmark, peers, query_scene, which):
    label, peer = list(peers.items())[which]
    info = {"storage_bytes": peer.storage_bytes(), "database": len(peer.poses_)}
    if isinstance(peer, CompressedRetrieval):
        info["backend"] = peer.backend_
    per_frame(benchmark, peer.predict, query_scene[2], label, 1000, **info)


# ------------------------------------------------------------------ image -> pose
DESCRIPTORS = {   # all d = 1024
    "ORB-VLAD": ("orb", lambda: VLAD(n_clusters=4)),
    "SIFT-VLAD": ("sift", lambda: VLAD(n_clusters=8)),
    "RootSIFT-VLAD": ("rootsift", lambda: VLAD(n_clusters=8)),
    "SIFT-Fisher": ("sift", lambda: FisherVector(n_components=4, random_state=0)),
}
IMAGE_ROUNDS = {"orb": 150, "sift": 40, "rootsift": 40}


@pytest.fixture(scope="module")
def image_data(demo_room, frames_of, one_cv2_thread):
    """60 training and 40 query frames (different trajectories), local features of the
    training frames per local kind (SIFT shared by SIFT-VLAD and SIFT-Fisher)."""
    train, P = frames_of(demo_room, 60, seed=1, stride=20)
    queries, _ = frames_of(demo_room, 40, seed=2, stride=15)
    locals_ = {kind: extract(train, LocalFeatures(kind, 1000), progress=False).descriptors
               for kind in ("orb", "sift", "rootsift")}
    return locals_, P, queries


@pytest.mark.parametrize("name", list(DESCRIPTORS))
def test_image_to_pose(benchmark, image_data, name):
    """Localizer.localize on a 640 x 480 BGR frame: gray, local features, aggregation, pose.
    SASSE's query cost does not depend on n, so 60 training frames suffice here."""
    locals_, P, queries = image_data
    kind, aggregator = DESCRIPTORS[name]
    desc = ImageDescriptor(LocalFeatures(kind, 1000), aggregator()).fit(locals_[kind])
    est = sasse.SASSE(r=R, precision=B, random_state=0).fit(desc.aggregator.transform(locals_[kind]), P)
    loc = sasse.Localizer(est, desc)
    per_frame(benchmark, loc.localize, queries, f"image→pose {name}", IMAGE_ROUNDS[kind],
              d=desc.dim, n_train=len(P), keypoints_mean=float(np.mean([len(desc.local.compute(q))
                                                                       for q in queries[:5]])))


# ------------------------------------------------------------------ PGO
def test_pgo_window_T10(benchmark, demo_room):
    """One translation-only PGO solve over a T = 10 chain window (Python -> C++): the cost
    added to each frame by online smoothing, which solves one window per new frame."""
    from sasse.datasets import render as rd

    rng = np.random.default_rng(0)
    Pt = rd.trajectory(demo_room, 1000, seed=3)
    Rs = quat_to_rotmat(Pt[:, :4])
    C = Pt[:, 4:]
    t_rel = np.einsum("nji,nj->ni", Rs[:-1], C[1:] - C[:-1]) + rng.normal(0, 0.005, (len(C) - 1, 3))
    t_hat = C + rng.normal(0, 0.2, C.shape)
    edges = pgo.chain_edges(10)
    windows = [(np.ascontiguousarray(Rs[i:i + 10]), np.ascontiguousarray(t_hat[i:i + 10]), edges,
                np.ascontiguousarray(t_rel[i:i + 9])) for i in range(0, len(C) - 10)]
    it = itertools.cycle(windows)
    benchmark.extra_info.update(label="PGO window T=10", frames_per_round=1, solver="auto")
    benchmark.pedantic(pgo.refine_translations, setup=lambda: (next(it), {}), rounds=1000, warmup_rounds=10)
