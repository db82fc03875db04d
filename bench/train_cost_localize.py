"""What one map-search candidate costs: the landmark pool of the fit frames, a map built
per PQ layout at the largest count of a 220 kB map, and the wall ms per validation frame
of each candidate mode (true poses as priors), on every 4th training frame of the room.

    OMP_NUM_THREADS=1 nice -n 10 python bench/train_cost_localize.py

Prints one line per (layout, mode); bench/results/train_cost_localize_room.json holds them.
"""
import time, sys, numpy as np, cv2
cv2.setNumThreads(1)
from sasse.datasets import load_7scenes
from sasse.features.extract import extract
from sasse.features.query import QueryFeatureExtractor
from sasse.features.local import LocalFeatures
from sasse.landmarks.build import landmark_pool, map_from_pool, dataset_sources
from sasse.landmarks.budget import _score, landmarks_for_budget
ds = load_7scenes("/work/data/room"); tr = ds.split("train")
idx = np.arange(0, len(tr), 4)  # 150 frames
tr = tr.subset(np.isin(np.arange(len(tr)), idx))
t=time.time()
ex = extract(tr.image_paths, QueryFeatureExtractor(LocalFeatures("rootsift-map", 1000)), cache_dir="/work/scratch/cost/cache_room600", progress=False)
feats = [(f.keypoints, f.descriptors) for f, _ in ex.descriptors]
print("extract", time.time()-t, "hits", ex.cache_hits, flush=True)
src, kw = dataset_sources(tr, "depth")
seq = np.asarray(tr.sequences)
fit = np.flatnonzero(seq != "seq-02"); val = np.flatnonzero(seq == "seq-02")[:20]
t=time.time()
pool = landmark_pool([feats[i] for i in fit], tr.poses[fit], seq[fit], tr.intrinsics, depths=[kw["depths"][i] for i in fit])
print("pool", time.time()-t, len(pool[0]), flush=True)
for m, bits in ((8,4),(16,6),(32,8)):
    n = min(landmarks_for_budget(220000, m, bits), len(pool[0]))
    t=time.time()
    data, st = map_from_pool(pool, len(fit), tr.intrinsics, n_landmarks=n, pq_m=m, pq_bits=bits)
    tb=time.time()-t
    for mode in ("all", "prior", "prior then all"):
        t=time.time()
        s = _score(data, [feats[i] for i in val], tr.poses[val], priors=tr.poses[val], mode=mode)
        print(f"{m}x{bits} n={n} build {tb:.2f}s  mode {mode}: {(time.time()-t)/len(val)*1000:.0f} ms/frame share {s[0]:.2f}", flush=True)
