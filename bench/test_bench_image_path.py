"""Stage times of the image path on one core: decode, detect, detect+describe,
aggregate, regress and the whole query, for the default descriptor (vlad-rootsift, 1000
features) and the ``fast`` preset (:data:`sasse.features.descriptor.PRESETS`).

Group "image path"; each round is one 640 x 480 demo frame (40 query frames cycled),
OpenCV on one thread, BLAS on one thread.  *describe* = ``detect+describe`` minus
``detect`` (OpenCV's ``detectAndCompute`` builds the pyramid once; describing the
keypoints alone would build it again), as ``sasse experiment latency`` reports it.
*decode* reads a PNG written by ``cv2.imwrite`` and decodes it to grayscale
(``read_image``).  *query* is ``Localizer.localize`` on the in-memory BGR frame, what
``test_bench_latency.py::test_image_to_pose`` times.

    python -m pytest bench/test_bench_image_path.py --benchmark-only --benchmark-columns=median,iqr,rounds
"""
import itertools

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

import sasse
from sasse.features import extract
from sasse.features.descriptor import make_descriptor
from sasse.features.local import load_gray, read_image

pytestmark = pytest.mark.benchmark(group="image path")

NAMES = ("vlad-rootsift", "fast")
ROUNDS = {"vlad-rootsift": 30, "fast": 150}


@pytest.fixture(scope="module")
def path_data(demo_room, frames_of, one_cv2_thread, tmp_path_factory, write_pngs):
    """120 training frames, 40 query frames (another trajectory), the queries also as PNG
    files, and per descriptor a fitted Localizer (SASSE at RECOMMENDED)."""
    train, P = frames_of(demo_room, 120, seed=1, stride=10)
    queries, _ = frames_of(demo_room, 40, seed=2, stride=15)
    files = write_pngs(tmp_path_factory.mktemp("queries"), queries, "q{:02d}.png")
    locs = {}
    with threadpool_limits(1):
        for name in NAMES:
            desc = make_descriptor(name)
            tr = extract(train, desc.local, progress=False).descriptors
            desc.fit(tr)
            est = sasse.SASSE(**sasse.RECOMMENDED, random_state=0).fit(desc.aggregator.transform(tr), P)
            locs[name] = sasse.Localizer(est, desc)
    return locs, queries, files


def _per_frame(benchmark, fn, inputs, rounds, **info):
    it = itertools.cycle(inputs)
    benchmark.extra_info.update(**info)
    with threadpool_limits(1):
        return benchmark.pedantic(fn, setup=lambda: ((next(it),), {}), rounds=rounds,
                                  warmup_rounds=min(10, max(1, rounds // 10)))


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("stage", ["decode", "detect", "detect+describe", "aggregate", "regress", "query"])
def test_stage(benchmark, path_data, name, stage):
    locs, queries, files = path_data
    loc = locs[name]
    lf = loc.descriptor.local
    grays = [lf.prepare(load_gray(q)) for q in queries]
    info = dict(descriptor=name, stage=stage, d=loc.descriptor.dim)
    if stage == "decode":
        _per_frame(benchmark, read_image, files, ROUNDS[name], **info)
    elif stage == "detect":
        _per_frame(benchmark, lf.detect, grays, ROUNDS[name], **info)
    elif stage == "detect+describe":
        _per_frame(benchmark, lambda g: lf.expand(lf.finish(lf._detect_and_describe(g))), grays, ROUNDS[name],
                   **info)
    elif stage == "aggregate":
        feats = [lf.compute(q) for q in queries]
        _per_frame(benchmark, loc.descriptor.encode, feats, 500, **info)
    elif stage == "regress":
        X = [np.ascontiguousarray(loc.descriptor.compute(q), np.float32) for q in queries]
        _per_frame(benchmark, loc.core.predict, X, 2000, **info)
    else:
        _per_frame(benchmark, loc.localize, queries, ROUNDS[name], **info)
