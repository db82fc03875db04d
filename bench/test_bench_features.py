"""Descriptor benchmarks: C++ VLAD aggregation, localize per stage, batch extraction.

Run: python -m pytest bench/test_bench_features.py --benchmark-only
Stages run on one core (cv2.setNumThreads(1)); extraction uses 2 processes.
"""
import time

import cv2
import numpy as np
import pytest

import sasse
from sasse.features import FisherVector, ImageDescriptor, LocalFeatures, VLAD, extract, vlad_numpy
from sasse.synthetic import sift_like_locals


def canvas(seed, h, w, shapes):
    rng = np.random.default_rng(seed)
    img = np.full((h, w), 128, np.uint8)
    for _ in range(shapes):
        c = int(rng.integers(0, 256))
        x, y, s = int(rng.integers(0, w)), int(rng.integers(0, h)), int(rng.integers(4, 40))
        if rng.integers(0, 2):
            cv2.rectangle(img, (x, y), (x + s, y + int(rng.integers(4, 40))), c, -1)
        else:
            cv2.circle(img, (x, y), s // 2 + 2, c, -1)
    return img


@pytest.fixture(scope="module")
def world():
    return canvas(0, 960, 1280, 2500)


def crops(world, n, seed, h=480, w=640):
    rng = np.random.default_rng(seed)
    xy = rng.integers(0, [world.shape[1] - w, world.shape[0] - h], size=(n, 2))
    poses = np.zeros((n, 7))
    poses[:, 0] = 1
    poses[:, 4:6] = xy / 100.0
    return [np.ascontiguousarray(world[y:y + h, x:x + w]) for x, y in xy], poses


@pytest.fixture(scope="module")
def sift_1000():
    return sift_like_locals(1000, seed=0)


def test_vlad_cpp_1000_sift_k8(benchmark, sift_1000):
    X, C = sift_1000
    enc = sasse._core.VladEncoder(C)
    benchmark.extra_info["kernel"] = sasse._core._vlad_kernels()[-1]
    benchmark(enc.encode, X)


def test_vlad_numpy_1000_sift_k8(benchmark, sift_1000):
    X, C = sift_1000
    benchmark(vlad_numpy, X, C)


def test_fisher_1000_sift_k8(benchmark, sift_1000):
    X, _ = sift_1000
    fv = FisherVector(n_components=8, random_state=0).fit(X)
    benchmark(fv.encode, X)


LOCALIZERS = {
    "orb-vlad": lambda: ImageDescriptor(LocalFeatures("orb", 1000), VLAD(n_clusters=8)),
    "orb500-4lev-vlad": lambda: ImageDescriptor(LocalFeatures("orb", 500, orb_levels=4), VLAD(n_clusters=8)),
    "sift-vlad": lambda: ImageDescriptor(LocalFeatures("sift", 1000), VLAD(n_clusters=8)),
}


@pytest.fixture(scope="module", params=list(LOCALIZERS))
def localizer(request, world, one_cv2_thread):
    imgs, poses = crops(world, 60, 1)
    est = sasse.SASSE(r=50, precision=16, random_state=0)
    loc = sasse.Localizer.fit(imgs, poses, LOCALIZERS[request.param](), est)
    query = crops(world, 1, 99)[0][0]
    return request.param, loc, query


def test_localize_stage_features(benchmark, localizer):
    name, loc, q = localizer
    benchmark.extra_info["descriptor"] = name
    benchmark.extra_info["keypoints"] = len(loc.descriptor.local.compute(q))
    benchmark(loc.descriptor.local.compute, q)


def test_localize_stage_aggregation(benchmark, localizer):
    name, loc, q = localizer
    local = loc.descriptor.local.compute(q)
    benchmark.extra_info["descriptor"] = name
    benchmark(loc.descriptor.encode, local)


def test_localize_stage_pose(benchmark, localizer):
    name, loc, q = localizer
    x = loc.descriptor.compute(q)
    benchmark.extra_info["descriptor"] = name
    benchmark.extra_info["d"] = x.size
    benchmark(loc.core.predict, x)


def test_localize_end_to_end_640x480(benchmark, localizer):
    name, loc, q = localizer
    benchmark.extra_info["descriptor"] = name
    benchmark(loc.localize, q)


@pytest.mark.parametrize("kind,n_jobs", [("orb", 2), ("orb", 1), ("sift", 2)])
def test_extraction_1000_images_640x480(benchmark, world, tmp_path, kind, n_jobs):
    imgs, _ = crops(world, 1000, 5)
    paths = []
    for i, im in enumerate(imgs):
        p = tmp_path / f"{i:04d}.png"
        cv2.imwrite(str(p), im)
        paths.append(str(p))
    f = LocalFeatures(kind, 1000)
    t = []

    def run():
        t0 = time.perf_counter()
        extract(paths, f, n_jobs=n_jobs, progress=False, chunk_size=25)
        t.append(time.perf_counter() - t0)

    benchmark.pedantic(run, rounds=1, iterations=1)
    benchmark.extra_info["images_per_s"] = 1000 / t[0]
