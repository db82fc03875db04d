"""Training time vs n, without and with feature extraction (the paper's training-time table).

- Descriptors given (group "training"): ``SASSE.fit`` on synthetic d = 1024 descriptors
  (four rooms), n in {250, 500, 1000, 2000}, k in {1, 4}, r = 50, b = 16.
- With extraction (group "training-extraction"): ``Localizer.fit`` from 640 x 480 demo
  frames stored as PNG files: read, SIFT (1000 features) in one process with OpenCV on
  one thread, VLAD K = 8 codebook (d = 1024), descriptors, ``SASSE.fit``.  Rendering the
  frames is not counted.  n in {60, 120, 240} at k = 1 and n = 120 at k = 4 (n must
  exceed r = 50).

Run:  python -m pytest bench/test_bench_training.py --benchmark-only --benchmark-json=training.json
      python bench/tables.py training.json
"""
import numpy as np
import pytest
from threadpoolctl import threadpool_limits

import sasse
from sasse.features import ImageDescriptor, LocalFeatures, VLAD
from sasse.synthetic import make_scene

D, R, B = 1024, 50, 16


@pytest.fixture(scope="module")
def scenes():
    cache = {}

    def get(n):
        if n not in cache:
            s = make_scene(n, 1, d=D, n_regions=4, seed=0)
            cache[n] = (np.ascontiguousarray(s.X_train, np.float32), s.poses_train)
        return cache[n]

    return get


@pytest.mark.benchmark(group="training")
@pytest.mark.parametrize("k", [1, 4])
@pytest.mark.parametrize("n", [250, 500, 1000, 2000])
def test_fit_descriptors(benchmark, scenes, n, k):
    X, P = scenes(n)
    est = sasse.SASSE(r=R, n_clusters=k, precision=B, random_state=0)
    benchmark.extra_info.update(n=n, k=k, d=D, extraction=False)
    benchmark.pedantic(est.fit, args=(X, P), rounds=3 if k == 1 else 2, iterations=1)


@pytest.mark.benchmark(group="training-threads")
def test_fit_descriptors_n2000_k4_one_openmp_thread(benchmark, scenes):
    """The k = 4 fit with scikit-learn's OpenMP pool (k-means of the partition step) on
    one thread, BLAS unchanged: on a loaded machine the default two OpenMP threads spin
    against other processes.  Compare with test_fit_descriptors[2000-4]."""
    X, P = scenes(2000)
    est = sasse.SASSE(r=R, n_clusters=4, precision=B, random_state=0)

    def fit():
        with threadpool_limits(1, user_api="openmp"):
            est.fit(X, P)

    benchmark.extra_info.update(n=2000, k=4, d=D, extraction=False, openmp_threads=1)
    benchmark.pedantic(fit, rounds=2, iterations=1)


@pytest.fixture(scope="module")
def frame_files(demo_room, frames_of, tmp_path_factory, write_pngs):
    """240 demo frames written as PNG, spread over an 80 s trajectory, and their poses."""
    frames, P = frames_of(demo_room, 240, seed=4, stride=10)
    return write_pngs(tmp_path_factory.mktemp("training_frames"), frames, "frame-{:06d}.png"), P


@pytest.mark.benchmark(group="training-extraction")
@pytest.mark.parametrize("n,k", [(60, 1), (120, 1), (240, 1), (120, 4)])
def test_fit_from_images(benchmark, frame_files, one_cv2_thread, n, k):
    paths, P = frame_files
    step = len(paths) // n
    paths, P = paths[::step][:n], P[::step][:n]

    def fit():
        desc = ImageDescriptor(LocalFeatures("sift", 1000), VLAD(n_clusters=8, random_state=0))
        est = sasse.SASSE(r=R, n_clusters=k, precision=B, random_state=0)
        return sasse.Localizer.fit(paths, P, desc, est, n_jobs=1)

    benchmark.extra_info.update(n=n, k=k, d=8 * 128, extraction=True, descriptor="SIFT-VLAD K=8", n_jobs=1)
    benchmark.pedantic(fit, rounds=1, iterations=1)
