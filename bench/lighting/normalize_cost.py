"""Median milliseconds of each contrast normalisation of a 640 x 480 grey frame, one
core (``python bench/lighting/normalize_cost.py OUT.json FRAME...``); modes are timed in
a rotating order, round after round, so that load changes hit all alike."""
import json
import sys
import time

import cv2
import numpy as np

from sasse.features.local import CONTRAST_MODES, load_gray, normalize_contrast

cv2.setNumThreads(1)
out, frames = sys.argv[1], sys.argv[2:]
grays = [load_gray(f) for f in frames]
modes = [m for m in CONTRAST_MODES if m != "none"]
times = {m: [] for m in modes}
for r in range(20):
    order = modes[r % len(modes):] + modes[:r % len(modes)]
    for m in order:
        for g in grays:
            t0 = time.perf_counter()
            normalize_contrast(g, m)
            times[m].append(time.perf_counter() - t0)
res = {"frames": frames, "shape": list(grays[0].shape), "rounds": 20,
       "median_ms": {m: 1e3 * float(np.median(v)) for m, v in times.items()}}
json.dump(res, open(out, "w"), indent=1)
print(res["median_ms"])
