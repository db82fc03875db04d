"""Tracking against frame-by-frame localization on a scene's test sequences.

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python bench/track_sequences.py MODEL DATASET OUT.json

For each test sequence: ``Localizer.localize`` of every frame alone, and
``Localizer.track`` of the sequence (the previous refined pose is the prior), run in the
order A B B A on one core (``cv2.setNumThreads(1)``); per-frame stage times are the
medians over both runs of each method.  Frames are decoded once beforehand (decoding is
not a stage).  Accuracy: median translation / rotation error, the share within
5 cm / 5 deg, the share refined, and the share of frames reported refined that are more
than 25 cm or 5 deg off.
"""
from __future__ import annotations

import json
import os
import sys
import time

import cv2
import numpy as np


def summary(results, truth):
    from sasse.pose import rotation_error_deg, translation_error

    P = np.array([r.pose for r in results])
    dt = translation_error(P, truth)
    dr = rotation_error_deg(P, truth)
    refined = np.array([r.refined for r in results])
    wrong = (dt > 0.25) | (dr > 5.0)
    return {
        "frames": len(results),
        "median_m": float(np.median(dt)), "median_deg": float(np.median(dr)),
        "within_5cm_5deg": float(np.mean((dt <= 0.05) & (dr <= 5.0))),
        "refined": float(refined.mean()),
        "tracked": float(np.mean([getattr(r, "tracked", False) for r in results])),
        "refined_but_wrong_of_refined": float(wrong[refined].mean()) if refined.any() else 0.0,
    }


def stage_medians(runs):
    keys = ("seconds_features", "seconds_descriptor", "seconds_prior", "seconds_matching", "seconds_ransac")
    out = {}
    for k in keys:
        out[k] = float(np.median([getattr(r, k) for run in runs for r in run]))
    out["seconds_total"] = float(np.median([r.seconds_total for run in runs for r in run]))
    out["seconds_wall_per_frame"] = float(np.median([run.wall / len(run) for run in runs]))
    return out


class Run(list):
    wall = 0.0


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 3:
        print(__doc__)
        return 2
    model, dataset, out = argv
    cv2.setNumThreads(1)
    import sasse
    from sasse.datasets import load_dataset
    from sasse.features.local import read_image

    loc = sasse.load(model)
    te = load_dataset(dataset).split("test")
    report = {"model": os.path.basename(model), "model_bytes": os.path.getsize(model), "dataset": dataset,
              "load_average_start": os.getloadavg()[0], "sequences": {}}
    for seq in sorted(set(te.sequences)):
        idx = np.flatnonzero(te.sequences == seq)
        idx = idx[np.argsort(te.frames[idx])]
        images = [read_image(te.image_paths[i]) for i in idx]
        truth = te.poses[idx]
        runs = {"frames": [], "track": []}
        for method in ("frames", "track", "track", "frames"):        # A B B A
            t0 = time.perf_counter()
            res = loc.localize(images) if method == "frames" else loc.track(images)
            run = Run(res)
            run.wall = time.perf_counter() - t0
            runs[method].append(run)
        report["sequences"][str(seq)] = {
            m: {"accuracy": summary(runs[m][0], truth), "per_frame": stage_medians(runs[m])} for m in runs}
    report["load_average_end"] = os.getloadavg()[0]
    with open(out, "w") as f:
        json.dump(report, f, indent=2)
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
