"""The whole refined query per stage on one core, from a decoded frame to the pose.

Run: SASSE_BENCH_SCENE=/work/data/room python -m pytest bench/test_bench_refined_query.py --benchmark-only
(the scene: a 7-Scenes folder with depth PNGs, as ``sasse render --depth`` writes it;
skipped when absent).  The map, the VLAD codebook and SASSE are fitted on every 4th fit
frame of the validation carve of :mod:`sasse.experiments.realtime` (the last 20 % of the
last training sequence held out, 10 frames of gap); the timed frames are validation
frames, decoded beforehand (decoding is not part of the query).  One thread:
``cv2.setNumThreads(1)``, one BLAS thread.  Stages: features (one extraction shared by
VLAD and the matcher), descriptor (VLAD), prior (the regression), refine (ADC matching +
ratio test + PROSAC LO-RANSAC + LM: ``LandmarkMap.localize``), and the whole query, for
the default (RootSIFT 1000, 2,000 landmarks PQ 16 x 6, prior then all) and the
real-time preset (:data:`PRESET`).  The figures of docs/results.md come from
``python -m sasse.experiments.realtime`` (JSON in bench/results/realtime/).
"""
import os
from pathlib import Path

import numpy as np
import pytest

from sasse.experiments import realtime as rt

SCENE = Path(os.environ.get("SASSE_BENCH_SCENE", "/work/data/room"))
#: The real-time preset (features, map layout, candidate mode), chosen on the room's
#: validation frames by realtime.choose_preset.
PRESET = ("rootsift-1000-third", "2000-16x6", "prior")
CONFIGS = {"default": rt.DEFAULT, "preset": PRESET}

pytestmark = pytest.mark.skipif(not (SCENE / "TrainSplit.txt").is_file(), reason=f"no scene at {SCENE}")


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    rt._one_core()
    feats = sorted({c[0] for c in CONFIGS.values()})
    layouts = {k: rt.LAYOUTS[k] for k in sorted({c[1] for c in CONFIGS.values()})}
    s = rt._Scene(SCENE, 4, feats, layouts, tmp_path_factory.mktemp("feats"), lambda _: None)
    s.frames = [rt._gray(s.train.image_paths[i]) for i in s.val[::4]]
    return s


@pytest.mark.parametrize("config", list(CONFIGS))
def test_stage_features(benchmark, scene, config):
    f = CONFIGS[config][0]
    it = iter(range(10 ** 9))
    benchmark(lambda: rt.extract(scene.frames[next(it) % len(scene.frames)], f))


@pytest.mark.parametrize("config", list(CONFIGS))
def test_stage_descriptor_and_prior(benchmark, scene, config):
    f = CONFIGS[config][0]
    part = scene.parts[f]
    _, desc = rt.extract(scene.frames[0], f)
    benchmark(lambda: part["core"].predict(np.ascontiguousarray(part["vlad"].transform([desc]), np.float32)[0]))


@pytest.mark.parametrize("config", list(CONFIGS))
def test_stage_refine(benchmark, scene, config):
    f, layout, mode = CONFIGS[config]
    part = scene.parts[f]
    kp, desc = rt.extract(scene.frames[0], f)
    prior = part["core"].predict(np.ascontiguousarray(part["vlad"].transform([desc]), np.float32)[0])
    lm = part["maps"][layout][0]
    r = benchmark(lm.localize, kp, desc, scene.K, prior, rt.query_options(scene, mode, True))
    benchmark.extra_info.update(candidates=r.num_candidates, matches=r.num_matches, inliers=r.num_inliers)


@pytest.mark.parametrize("config", list(CONFIGS))
def test_refined_query(benchmark, scene, config):
    """The whole query from a decoded frame (cycling over the validation frames)."""
    it = iter(range(10 ** 9))
    benchmark(lambda: rt._query(scene, *CONFIGS[config], scene.frames[next(it) % len(scene.frames)], True))
