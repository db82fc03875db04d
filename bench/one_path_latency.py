"""Per-stage time of the one query path, ``sasse.load(MODEL).localize(gray)``, on decoded
test frames, ordered sampling off and on in a balanced order (ABBA per frame).

Run: OMP_NUM_THREADS=1 python bench/one_path_latency.py MODEL SCENE [N] > out.json
Per frame: the result's per-stage seconds (wall, as the query reports them) and the CPU
time of the calling thread for the whole call; medians over N evenly spaced test frames.
"""
import json
import sys
import time

import cv2
import numpy as np

import sasse
from sasse.datasets import load_7scenes
from sasse.features.local import load_gray
from sasse.pose import rotation_error_deg, translation_error

cv2.setNumThreads(1)
model, scene = sys.argv[1], sys.argv[2]
n = int(sys.argv[3]) if len(sys.argv) > 3 else 20
loc = sasse.load(model)
test = load_7scenes(scene).split("test")
idx = np.unique(np.linspace(0, len(test) - 1, n).round().astype(int))
grays = [load_gray(test.image_paths[i]) for i in idx]
STAGES = ("features", "descriptor", "prior", "matching", "ransac", "total")
out = {"command": "python bench/one_path_latency.py " + " ".join(sys.argv[1:]), "frames": len(idx), "runs": {}}
per = {False: [], True: []}
for k, g in enumerate(grays):
    for ordered in ([False, True] if k % 2 == 0 else [True, False]):
        opt = sasse.LocalizerOptions()
        opt.landmarks.ransac.ordered_sampling = ordered
        c0 = time.thread_time()
        r = loc.localize(g, options=opt)
        cpu = time.thread_time() - c0
        per[ordered].append({**{s: getattr(r, f"seconds_{s}") for s in STAGES}, "cpu": cpu, "pose": list(r.pose),
                             "refined": bool(r.refined)})
for ordered, rows in per.items():
    P = np.array([r["pose"] for r in rows])
    te = translation_error(P[:, 4:], test.poses[idx, 4:])
    re = rotation_error_deg(P[:, :4], test.poses[idx, :4])
    out["runs"]["ordered" if ordered else "uniform"] = {
        **{f"{s}_ms": 1e3 * float(np.median([r[s] for r in rows])) for s in STAGES + ("cpu",)},
        "within_5cm_5deg": float(np.mean((te < 0.05) & (re < 5))), "median_m": float(np.median(te)),
        "refined": float(np.mean([r["refined"] for r in rows]))}
print(json.dumps(out, indent=1))
