"""CPU seconds of landmarks_from_triangulation on the first N training frames of a
built-in render (features from bench/triangulation_gap.py's cache).

    python bench/triangulation_cputime.py DATASET N CACHE
"""
import sys, time, json, os
from pathlib import Path

import cv2
import numpy as np
cv2.setNumThreads(1)
sys.path.insert(0, str(Path(__file__).resolve().parent))
from triangulation_gap import features
from sasse.datasets import load_7scenes
from sasse.landmarks.build import landmarks_from_triangulation, intrinsics_matrix
scene, n, cache = sys.argv[1], int(sys.argv[2]), Path(sys.argv[3])
ds = load_7scenes(scene)
feats = features(ds, cache)
tr = np.flatnonzero(ds.splits == "train")[:n]
K = intrinsics_matrix(ds.intrinsics)
w0, c0 = time.perf_counter(), time.process_time()
P, D, F = landmarks_from_triangulation([feats[i] for i in tr], ds.poses[tr], ds.sequences[tr], K)
print(json.dumps({"scene": scene, "frames": len(tr), "points": len(P), "wall_s": time.perf_counter() - w0,
                  "cpu_s": time.process_time() - c0, "loadavg": os.getloadavg()}))
