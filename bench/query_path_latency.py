"""Per-stage latency of the default refined query, from a decoded image array to the pose.

    python bench/query_path_latency.py BEFORE.sasse AFTER.sasse DATASET --frames 20 \
        --out bench/results/query-path-latency-room.json

* ``before``: the query as ``Localizer.localize_refined`` ran it before the one query
  path (the same steps on the same C++ core): the global descriptor's own RootSIFT
  (contrast 0.04) and VLAD, the SASSE prior, a second RootSIFT at the map's contrast
  (0.01) for the matcher, ``LandmarkMap.localize`` with the default options.  BEFORE is
  the model of the old default descriptor (vlad-rootsift): ``--make-before AFTER DATASET
  OUT [CACHE] [STEP]`` fits its SASSE part as ``sasse train DATASET --landmarks depth
  --descriptor vlad-rootsift --r 20`` does (RECOMMENDED with r = 20, VLAD K = 8, seed 0,
  float16), on every STEP-th training frame (default 1; 2 in the committed run, for want
  of CPU on a shared machine: it changes the prior's accuracy, not the work a query
  does), and gives it AFTER's landmark map, the map that command builds too (the same
  features, source and seed).
* ``after``: ``Localizer.localize(gray)`` on AFTER, the model that ``sasse train
  --landmarks depth`` writes now (``vlad-rootsift-map``: one extraction feeds the VLAD
  and the matcher).

Frames: ``--frames`` evenly spaced over the test split, decoded (grayscale) before
timing.  One core: the process is pinned to one CPU, OpenCV and BLAS to one thread.
Order: per frame A, B, B, A (ABBA), so drift in the machine's load falls on both; every
figure is a median over the 2 x frames runs of each.  Stage times are wall clock (the
C++ core's own for matching and RANSAC); ``total_cpu`` is the query's CPU time on its
one thread (``time.thread_time``), which a loaded machine inflates less.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time


def make_before(after_path, dataset, out, cache_dir=None, step=1) -> None:
    import numpy as np

    import sasse
    from sasse.datasets import load_dataset
    from sasse.estimator import RECOMMENDED, SASSE
    from sasse.features.descriptor import make_descriptor

    tr = load_dataset(dataset).split("train")
    tr = tr.subset(np.arange(0, len(tr), int(step)))
    est = SASSE(**{**RECOMMENDED, "r": 20}, random_state=0, dtype="float16")
    loc = sasse.Localizer.fit(tr.image_paths, tr.poses, make_descriptor("vlad-rootsift", None, 0), est,
                              cache_dir=cache_dir)
    import os
    import time

    while not os.path.exists(after_path):           # AFTER may still be training
        time.sleep(10)
    loc.set_landmarks(sasse.load(after_path).landmarks)
    loc.save(out, dataset=tr.name, metadata={"descriptor_name": "vlad-rootsift"})


def main(argv=None) -> int:
    import sys

    if argv is None and len(sys.argv) > 1 and sys.argv[1] == "--make-before":
        make_before(*sys.argv[2:5], cache_dir=sys.argv[5] if len(sys.argv) > 5 else None,
                    step=int(sys.argv[6]) if len(sys.argv) > 6 else 1)
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before")
    ap.add_argument("after")
    ap.add_argument("dataset")
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--cpu", type=int, default=None, help="CPU to pin to (default: the last one allowed)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)

    cpus = sorted(os.sched_getaffinity(0))
    cpu = cpus[-1] if args.cpu is None else args.cpu
    os.sched_setaffinity(0, {cpu})
    import cv2
    import numpy as np

    cv2.setNumThreads(1)
    import sasse
    from sasse.datasets import load_dataset
    from sasse.landmarks.build import rootsift
    from sasse.pose import rotation_error_deg, translation_error

    te = load_dataset(args.dataset).split("test")
    idx = np.linspace(0, len(te) - 1, args.frames).round().astype(int)
    grays = [cv2.imread(str(te.image_paths[i]), cv2.IMREAD_GRAYSCALE) for i in idx]
    truth = te.poses[idx]

    before, after = sasse.load(args.before), sasse.load(args.after)
    assert before.landmarks is not None and after.landmarks is not None
    assert not before.shared_extraction and after.shared_extraction
    i = before.landmarks.intrinsics
    opts = sasse.LandmarkQueryOptions(image_width=int(i["width"]), image_height=int(i["height"]))
    core_b, K_b = before.landmarks.core(), before.landmarks.K
    nfeat = before.landmarks.max_features

    def run_before(gray):
        c0 = time.thread_time()
        t0 = time.perf_counter()
        x = before.descriptor.compute(gray)
        t1 = time.perf_counter()
        prior = before.model.predict(x)
        t2 = time.perf_counter()
        kp, desc = rootsift(gray, nfeat)
        t3 = time.perf_counter()
        r = core_b.localize(kp, desc, K_b, prior, opts)
        t4 = time.perf_counter()
        return r.pose, {"descriptor": t1 - t0, "prior": t2 - t1, "features": t3 - t2,
                        "matching": r.seconds_matching, "ransac": r.seconds_ransac, "total": t4 - t0,
                        "total_cpu": time.thread_time() - c0}

    def run_after(gray):
        c0 = time.thread_time()
        t0 = time.perf_counter()
        r = after.localize(gray)
        t1 = time.perf_counter()
        return r.pose, {"features": r.seconds_features, "descriptor": r.seconds_descriptor,
                        "prior": r.seconds_prior, "matching": r.seconds_matching, "ransac": r.seconds_ransac,
                        "total": t1 - t0, "total_cpu": time.thread_time() - c0}

    runs = {"before": [], "after": []}
    poses = {"before": [None] * len(grays), "after": [None] * len(grays)}
    run_before(grays[0])               # warm-up: detectors built, pages touched
    run_after(grays[0])
    for k, g in enumerate(grays):
        for name in ("before", "after", "after", "before"):
            p, st = (run_before if name == "before" else run_after)(g)
            runs[name].append(st)
            poses[name][k] = p
    out = {"command": "python bench/query_path_latency.py " + " ".join(argv or __import__("sys").argv[1:]),
           "date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()), "cpu": cpu,
           "machine": platform.processor() or platform.machine(), "load_average": os.getloadavg(),
           "frames": [str(te.image_paths[i]) for i in idx], "order": "per frame: before, after, after, before",
           "models": {"before": args.before, "after": args.after}}
    for name in runs:
        stages = {s: float(np.median([r[s] for r in runs[name]])) * 1e3 for s in runs[name][0]}
        P = np.array(poses[name])
        te_m = translation_error(P[:, 4:], truth[:, 4:])
        re_d = rotation_error_deg(P[:, :4], truth[:, :4])
        out[name] = {"median_ms": stages, "runs": len(runs[name]),
                     "median_translation_m": float(np.median(te_m)), "median_rotation_deg": float(np.median(re_d)),
                     "within_5cm_5deg": float(np.mean((te_m < 0.05) & (re_d < 5)))}
    out["speedup_total"] = out["before"]["median_ms"]["total"] / out["after"]["median_ms"]["total"]
    out["speedup_total_cpu"] = out["before"]["median_ms"]["total_cpu"] / out["after"]["median_ms"]["total_cpu"]
    with open(args.out, "w") as f:
        json.dump(out, f, indent=2)
    for name in runs:
        print(name, {k: round(v, 2) for k, v in out[name]["median_ms"].items()},
              f"{out[name]['within_5cm_5deg']:.0%} within 5 cm / 5 deg")
    print(f"speed-up of the whole query: {out['speedup_total']:.2f}x wall, {out['speedup_total_cpu']:.2f}x CPU")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
