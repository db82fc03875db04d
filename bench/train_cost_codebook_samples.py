"""The SASSE selection of the map search's fit frames (what ``sasse train --landmarks``
runs first) at several VLAD codebook sample sizes: the best validation score within each
share of the 256 kB budget and the seconds, to choose ``codebook_samples`` on validation.

    OMP_NUM_THREADS=1 nice -n 10 python bench/train_cost_codebook_samples.py /work/data/room 2 \\
        bench/results/train_cost_codebook_samples_room.json 100000,25000,10000 --cache CACHE

Every STEP-th training frame; the one validation rule holds out the map search's
validation frames, and the selection splits the rest again (the test split is never read).
"""
import argparse
import json
import time

import cv2
import numpy as np

cv2.setNumThreads(1)
from sasse.datasets import load_7scenes  # noqa: E402
from sasse.features.descriptor import make_descriptor  # noqa: E402
from sasse.features.extract import extract  # noqa: E402
from sasse.features.local import LocalFeatures  # noqa: E402
from sasse.features.query import QueryFeatureExtractor  # noqa: E402
from sasse.selection import select_images_within, validation_split  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("scene")
ap.add_argument("step", type=int)
ap.add_argument("out")
ap.add_argument("samples")
ap.add_argument("--cache", default=None)
a = ap.parse_args()
budgets = [30720, 51200, 89600]                 # select_map's shares 0.12 / 0.2 / 0.35 of 256,000
tr = load_7scenes(a.scene).split("train")
tr = tr.subset(np.arange(len(tr)) % a.step == 0)
seq = np.asarray(tr.sequences)
fit, _, _ = validation_split(len(seq), seq)
ex = extract([tr.image_paths[i] for i in fit], QueryFeatureExtractor(LocalFeatures("rootsift-map", 1000)),
             cache_dir=a.cache, progress=False)
locs = [f.descriptors for f, _ in ex.descriptors]
rows = []
for ns in (int(x) for x in a.samples.split(",")):
    t = time.time()
    got = select_images_within([tr.image_paths[i] for i in fit], tr.poses[fit],
                               make_descriptor("vlad-rootsift-map", 1000, 0), budgets, groups=seq[fit],
                               local_descriptors=locs, codebook_samples=ns)
    dt = time.time() - t
    for b, (_, sel) in zip(budgets, got):
        rows.append({"scene": a.scene, "step": a.step, "codebook_samples": ns, "budget": b, "chosen": sel.best.label(),
                     "score": sel.best.score, "t_median_m": sel.best.t_median, "R_median_deg": sel.best.R_median,
                     "seconds": dt})
        print(json.dumps(rows[-1]), flush=True)
json.dump(rows, open(a.out, "w"), indent=1)
