"""Choose the landmark matcher's ratio test and separation on validation data only.

    python bench/choose_matcher.py demo:hall CACHE [--out grid.json]

The scene (a built-in one, rendered with depth into CACHE as ``sasse experiment refine``
does: 4 sequences x 200 frames) is split as the refine study splits it: the map is built
from every MAP_STEP-th training frame, of which the last training sequence is held out
whole as validation (``sasse.landmarks.budget.validation_split``).  For each PQ layout of
the study, at the map budget of the "256 kB in all" model, a map is built from the fit
frames only, and every validation frame is localized over all landmarks for each
(separation, ratio) pair.  The pair with the best mean validation share within
5 cm / 5 deg over the layouts becomes ``LandmarkQueryOptions``' default.  Test frames are
never read.  Output: one line per (layout, pair), then the ranking.
"""
import argparse
import collections
import itertools
import json
import time

import numpy as np

from sasse._core.landmarks import LandmarkQueryOptions
from sasse.experiments import refine as R
from sasse.experiments.context import Context
from sasse.experiments.runner import open_dataset
from sasse.landmarks.budget import landmarks_for_budget, validation_split
from sasse.landmarks.build import dataset_sources, intrinsics_matrix, landmark_pool, map_from_pool
from sasse.pose import rotation_error_deg, translation_error

SEPARATIONS = (0.0, 0.05, 0.1, 0.25, 0.5)
RATIOS = (0.8, 0.85, 0.9, 0.95)
LAYOUTS = ((32, 6), (16, 6), (16, 4))
#: bytes of the small SASSE of the "in all" model on the built-in scenes (its r = 5
#: regressor and the 4,096-byte VLAD codebook), as ``sasse experiment refine`` reports it
SMALL_SASSE_BYTES = 17_660


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene")
    ap.add_argument("cache")
    ap.add_argument("--out")
    a = ap.parse_args(argv)
    ds = open_dataset(a.scene, a.cache, demo_sequences=4, demo_frames=200)
    ctx = Context(ds, seeds=1, cache_dir=a.cache, n_jobs=1, log=print)
    train_all = ds.split("train")
    train = train_all.subset(np.arange(0, len(train_all), R.MAP_STEP))
    feats, _ = R._features(ctx, train.image_paths, "train")
    _, kw = dataset_sources(train, "depth")
    fit, val = validation_split(train.sequences)
    poses = np.asarray(train.poses, float)
    intr = dict(train.intrinsics)
    K = intrinsics_matrix(intr)
    size = (int(intr["width"]), int(intr["height"]))
    pool = landmark_pool([feats[i] for i in fit], poses[fit], train.sequences[fit], intr, source="depth",
                         depths=[kw["depths"][i] for i in fit])
    budget = R.IN_ALL - SMALL_SASSE_BYTES
    print(f"{a.scene}: {len(fit)} fit, {len(val)} validation frames, {len(pool[0])} landmarks in the pool, "
          f"map budget {budget:,} B", flush=True)
    rows = []
    for m, bits in LAYOUTS:
        n = min(landmarks_for_budget(budget, m, bits), len(pool[0]))
        data, _ = map_from_pool(pool, len(fit), intr, n_landmarks=n, pq_m=m, pq_bits=bits)
        core = data.core()
        for sep, ratio in itertools.product(SEPARATIONS, RATIOS):
            t0 = time.perf_counter()
            ok = []
            for i in val:
                kp, desc = feats[i]
                r = core.localize(kp, desc, K, poses[i], LandmarkQueryOptions(
                    restrict_to_prior=False, image_width=size[0], image_height=size[1], ratio=ratio,
                    separation=sep))
                te = translation_error(r.pose[None, 4:], poses[i][None, 4:])[0]
                re = rotation_error_deg(r.pose[None, :4], poses[i][None, :4])[0]
                ok.append(bool(r.refined and te < 0.05 and re < 5))
            row = dict(m=m, bits=bits, n=n, separation=sep, ratio=ratio, val_within=float(np.mean(ok)),
                       frames=len(val), seconds=time.perf_counter() - t0)
            print(row, flush=True)
            rows.append(row)
    agg = collections.defaultdict(list)
    for r in rows:
        agg[(r["separation"], r["ratio"])].append(r["val_within"])
    ranking = sorted(agg.items(), key=lambda kv: -np.mean(kv[1]))
    print("separation, ratio: mean validation share within 5 cm / 5 deg over the layouts")
    for (sep, ratio), v in ranking:
        print(f"  {sep:.2f} m, {ratio:.2f}: {np.mean(v):.3f}  {v}")
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"scene": a.scene, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
