"""Landmark refinement against SASSE alone on one 7-Scenes-layout dataset.

``python -m sasse.landmarks.evaluate DATASET [--sources depth triangulate]`` trains
SASSE (VLAD-RootSIFT, the library defaults) on the train split, builds a landmark map
per source from the training frames, localizes every test frame and prints one row
per method: median errors, the share within 5 cm / 5 deg and 2 cm / 2 deg, the share
refined, the map bytes and the median per-stage query time (features, SASSE, matching,
RANSAC).  Intrinsics come from ``--K`` (the rendered demo's are
``sasse.datasets.render.DEFAULT_K``) or the dataset.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from sasse.pose import rotation_error_deg, translation_error

__all__ = ["evaluate_refinement"]


def _summary(name, P, truth, extra):
    te = translation_error(P[:, 4:], truth[:, 4:])
    re = rotation_error_deg(P[:, :4], truth[:, :4])
    row = {"method": name, "median_m": float(np.median(te)), "median_deg": float(np.median(re)),
           "within_5cm_5deg": float(np.mean((te < 0.05) & (re < 5))),
           "within_2cm_2deg": float(np.mean((te < 0.02) & (re < 2)))}
    row.update(extra)
    return row


def evaluate_refinement(dataset, *, sources=("depth", "triangulate"), intrinsics=None, n_landmarks=2000,
                        pq_m=16, pq_bits=6, max_features=1000, restrict=(True, False), n_jobs=1, seed=0):
    """Rows (list of dicts) for SASSE alone and SASSE + each landmark map."""
    from sasse import Localizer
    from sasse.datasets.sevenscenes import depth_path
    from sasse.features.local import load_gray
    from sasse.landmarks.build import build_map, rootsift

    intr = dict(intrinsics or dataset.intrinsics)
    train, test = dataset.split("train"), dataset.split("test")
    t0 = time.perf_counter()
    loc = Localizer.fit(train.image_paths, train.poses, n_jobs=n_jobs)
    timing = {"fit_sasse_s": time.perf_counter() - t0}
    sasse_bytes = int(loc.storage_bytes()["total"])

    t0 = time.perf_counter()
    train_feats = [rootsift(p, max_features) for p in train.image_paths]
    timing["train_features_s"] = time.perf_counter() - t0
    q_feats, q_times, priors, t_sasse = [], [], [], []
    for p in test.image_paths:
        g = load_gray(p)
        t0 = time.perf_counter()
        q_feats.append(rootsift(g, max_features))
        t1 = time.perf_counter()
        priors.append(loc.core.predict(loc.descriptor.compute(g)))
        t_sasse.append(time.perf_counter() - t1)
        q_times.append(t1 - t0)
    priors = np.array(priors)
    truth = test.poses
    rows = [_summary("SASSE", priors, truth, {"bytes_sasse": sasse_bytes, "bytes_map": 0,
                                              "refined": 0.0, "ms_features": 0.0,
                                              "ms_sasse": 1e3 * float(np.median(t_sasse)),
                                              "ms_matching": 0.0, "ms_ransac": 0.0})]
    for src in sources:
        depths = None
        if src == "depth":
            depths = [depth_path(p) for p in train.image_paths]
            if any(d is None for d in depths):
                rows.append({"method": f"+ {src}", "error": "dataset has no depth for every training frame"})
                continue
        t0 = time.perf_counter()
        data, stats = build_map(train.image_paths, train.poses, train.sequences, intr, source=src,
                                depths=depths, n_landmarks=n_landmarks, pq_m=pq_m, pq_bits=pq_bits,
                                max_features=max_features, seed=seed, features=train_feats)
        timing[f"build_{src}_s"] = time.perf_counter() - t0
        core = data.core()
        K = data.K
        from sasse._core.landmarks import LandmarkQueryOptions

        for r in restrict:
            out, tm, tr, ref, inl = [], [], [], [], []
            for (kp, desc), prior in zip(q_feats, priors):
                res = core.localize(kp, desc, K, prior, LandmarkQueryOptions(
                    restrict_to_prior=r, retry_all=False, image_width=int(intr["width"]),
                    image_height=int(intr["height"])))
                out.append(res.pose)
                tm.append(res.seconds_matching)
                tr.append(res.seconds_ransac)
                ref.append(res.refined)
                inl.append(res.num_inliers)
            rows.append(_summary(
                f"SASSE + {src} landmarks" + (" (prior-restricted)" if r else " (all landmarks)"),
                np.array(out), truth,
                {"bytes_sasse": sasse_bytes, "bytes_map": data.storage_bytes()["total"],
                 "landmarks": len(data), "refined": float(np.mean(ref)),
                 "median_inliers": float(np.median(inl)),
                 "ms_features": 1e3 * float(np.median(q_times)), "ms_sasse": 1e3 * float(np.median(t_sasse)),
                 "ms_matching": 1e3 * float(np.median(tm)), "ms_ransac": 1e3 * float(np.median(tr)),
                 **{f"map_{k}": v for k, v in stats.items() if k != "source"}}))
    return rows, timing


def main(argv=None):
    from sasse.datasets import load_7scenes

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("dataset")
    ap.add_argument("--sources", nargs="+", default=["depth", "triangulate"], choices=["depth", "triangulate"])
    ap.add_argument("--landmarks", type=int, default=2000)
    ap.add_argument("--pq", default="16x6", help="sub-quantizers x bits")
    ap.add_argument("--rendered-K", action="store_true", help="use the built-in renderer's intrinsics")
    ap.add_argument("--jobs", type=int, default=1)
    a = ap.parse_args(argv)
    ds = load_7scenes(a.dataset)
    intr = None
    if a.rendered_K:
        from sasse.datasets.render import DEFAULT_K, HEIGHT, WIDTH

        intr = {"fx": DEFAULT_K[0, 0], "fy": DEFAULT_K[1, 1], "cx": DEFAULT_K[0, 2], "cy": DEFAULT_K[1, 2],
                "width": WIDTH, "height": HEIGHT}
    m, b = (int(v) for v in a.pq.split("x"))
    rows, timing = evaluate_refinement(ds, sources=a.sources, intrinsics=intr, n_landmarks=a.landmarks,
                                       pq_m=m, pq_bits=b, n_jobs=a.jobs)
    print(json.dumps({"rows": rows, "timing": timing}, indent=1))


if __name__ == "__main__":
    main()
