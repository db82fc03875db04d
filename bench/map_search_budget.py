"""What the one map search (``sasse.landmarks.budget.select_map``) chooses for a whole
file of BUDGET bytes on disk on a built-in scene, as ``sasse train SCENE --landmarks
depth`` runs it: the chosen split, PQ layout, landmark count and candidate mode, its
validation share, the seconds the search takes; then, once, the test share of the
chosen file (SASSE prior, refined by the map in the chosen mode).

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 nice -n 10 python bench/map_search_budget.py \\
        /work/data/room --budget 256000 --out docs/results/map_search_room.json

Writes the JSON (every candidate with its validation score) and the model file
(``--model``, default beside the JSON's name in /tmp).
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("scene")
    ap.add_argument("--budget", default="256000")
    ap.add_argument("--out", required=True)
    ap.add_argument("--model", default=None)
    ap.add_argument("--cache", default=None, help="feature cache folder")
    ap.add_argument("--max-validation", type=int, default=60)
    ap.add_argument("--step", type=int, default=1, help="keep one in STEP training frames (a lighter run)")
    ap.add_argument("--pq-grid", default=None, help="PQ layouts m x bits tried, e.g. 16x4,16x6 (default PQ_GRID)")
    ap.add_argument("--count-fractions", default=None, help="e.g. 1.0 (default COUNT_FRACTIONS)")
    ap.add_argument("--keep-layouts", type=int, default=None, help="layouts kept after stage 1 (default 2)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--descriptor", default="vlad-rootsift-map",
                    help="the global descriptor (sasse train's default with a map; the committed room and hall "
                         "JSON were measured before it existed, with vlad-rootsift)")
    a = ap.parse_args(argv)

    import cv2

    cv2.setNumThreads(1)
    from sasse.cli import strict_json
    from sasse.datasets import load_7scenes
    from sasse.features.descriptor import make_descriptor
    from sasse import LocalizerOptions
    from sasse._core.landmarks import LandmarkQueryOptions
    from sasse.landmarks.budget import CANDIDATE_MODES, select_map
    from sasse.pose import rotation_error_deg, translation_error
    from sasse.selection import parse_bytes

    budget = parse_bytes(a.budget)
    ds = load_7scenes(a.scene)
    tr, te = ds.split("train"), ds.split("test")
    if a.step > 1:
        tr = tr.subset(np.arange(len(tr)) % a.step == 0)
    kw = {}
    if a.pq_grid:
        kw["pq_grid"] = tuple(tuple(int(x) for x in g.split("x")) for g in a.pq_grid.split(","))
    if a.count_fractions:
        kw["count_fractions"] = tuple(float(x) for x in a.count_fractions.split(","))
    if a.keep_layouts:
        kw["keep_layouts"] = a.keep_layouts
    desc = make_descriptor(a.descriptor, None, a.seed)
    meta = {"descriptor_name": a.descriptor}
    t0 = time.perf_counter()
    data, rep = select_map(tr, budget, source="depth", descriptor=desc, seed=a.seed, metadata=meta,
                           dataset=ds.name, max_validation=a.max_validation, cache_dir=a.cache, log=print, **kw)
    seconds = time.perf_counter() - t0
    loc, sel = rep["localizer"], rep["selection"]
    model = a.model or f"/tmp/{os.path.splitext(os.path.basename(a.out))[0]}.sasse"
    loc.save(model, dataset=ds.name, metadata={**meta, "selection": sel.metadata(), "map_search": rep["metadata"]})
    size = os.path.getsize(model)
    print(rep["line"])
    print(f"{model}: {size:,} bytes on disk (budget {budget:,}); search {seconds:.0f} s")
    # The test split, once, for the chosen file and mode, through the one query path.
    ch = rep["chosen"]
    opts = LocalizerOptions(landmarks=LandmarkQueryOptions(**CANDIDATE_MODES[ch["mode"]]))
    te_t, te_r, refined = [], [], []
    for path, pose in zip(te.image_paths, te.poses):
        r = loc.localize(str(path), options=opts)
        refined.append(bool(r.refined))
        te_t.append(float(translation_error(r.pose[None, 4:], pose[None, 4:])[0]))
        te_r.append(float(rotation_error_deg(r.pose[None, :4], pose[None, :4])[0]))
    te_t, te_r = np.array(te_t), np.array(te_r)
    within = float(np.mean((te_t < 0.05) & (te_r < 5.0)))
    print(f"test: {within:.1%} within 5 cm / 5 deg of {len(te_t)} frames, median {np.median(te_t) * 1e3:.1f} mm / "
          f"{np.median(te_r):.2f} deg, {np.mean(refined):.1%} refined")
    out = {"scene": ds.name, "command": "python bench/map_search_budget.py " + " ".join(argv or os.sys.argv[1:]),
           "budget_bytes": budget, "file_bytes": size, "train_frames": len(tr), "descriptor": a.descriptor, "search_seconds": seconds, "split": rep["split"],
           "fit_frames": rep["fit_frames"], "validation_frames": rep["validation_frames"],
           "chosen": {k: v for k, v in ch.items()}, "line": rep["line"],
           "selection": sel.metadata(), "candidates": rep["candidates"],
           "test": {"frames": int(len(te_t)), "within_5cm_5deg": within, "median_t_m": float(np.median(te_t)),
                    "median_r_deg": float(np.median(te_r)), "refined": float(np.mean(refined))},
           "machine_load_1min": os.getloadavg()[0]}
    os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
    with open(a.out, "w") as f:
        json.dump(strict_json(out), f, indent=1, allow_nan=False)


if __name__ == "__main__":
    main()
