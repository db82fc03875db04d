"""PQ codebooks: Lloyd from random training rows (faiss's initialization, what
``sasse.landmarks.pq.train_pq`` does) against scikit-learn's KMeans with k-means++
seeding (what it did before), on the map's own RootSIFT of a rendered scene.

The descriptors of the training frames' first half train each codebook; the other half
is held out.  Reported per PQ layout of ``budget.PQ_GRID``: the mean squared
reconstruction error of the held-out descriptors and the seconds of one codebook, on one
thread, in a balanced order (the two methods alternate which runs first per layout).

    python bench/pq_init.py DATASET [--frames 120] [--rows 15000] [--out JSON]
"""
import argparse
import json
import time

import numpy as np
from threadpoolctl import threadpool_limits


def sklearn_pq(X, m, nbits, seed=0, max_iter=25):
    from sklearn.cluster import KMeans

    dsub, ks = X.shape[1] // m, 1 << nbits
    C = np.empty((m, ks, dsub), np.float32)
    for j in range(m):
        km = KMeans(n_clusters=ks, n_init=1, max_iter=max_iter, random_state=seed + j)
        C[j] = km.fit(X[:, j * dsub:(j + 1) * dsub]).cluster_centers_
    return C.astype(np.float16)


def distortion(C, X):
    from sasse.landmarks.pq import encode_pq

    codes = encode_pq(C, X)
    rec = np.concatenate([C[j].astype(np.float32)[codes[:, j]] for j in range(C.shape[0])], 1)
    return float(((X - rec) ** 2).sum(1).mean())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset")
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--rows", type=int, default=15000, help="training rows (the largest maps' landmark count)")
    ap.add_argument("--out")
    a = ap.parse_args()
    import cv2

    from sasse.datasets import load_dataset
    from sasse.landmarks.budget import PQ_GRID
    from sasse.landmarks.build import rootsift
    from sasse.landmarks.pq import train_pq

    cv2.setNumThreads(1)
    tr = load_dataset(a.dataset).split("train")
    idx = np.linspace(0, len(tr) - 1, min(a.frames, len(tr))).round().astype(int)
    D = [rootsift(tr.image_paths[i])[1] for i in idx]
    half = len(D) // 2
    rng = np.random.default_rng(0)
    train = np.concatenate(D[:half])
    train = train[np.sort(rng.choice(len(train), min(a.rows, len(train)), replace=False))]
    held = np.concatenate(D[half:])
    rows = []
    with threadpool_limits(limits=1):
        for k, (m, bits) in enumerate(PQ_GRID):
            order = [("lloyd, random rows", train_pq), ("sklearn k-means++", sklearn_pq)]
            if k % 2:
                order.reverse()
            for name, fn in order:
                t = time.perf_counter()
                C = fn(train, m, bits, seed=0)
                sec = time.perf_counter() - t
                rows.append({"pq": f"{m}x{bits}", "method": name, "train_rows": len(train),
                             "held_out_rows": len(held), "held_out_mse": distortion(C, held), "seconds": sec})
                print(rows[-1], flush=True)
    out = {"dataset": a.dataset, "frames": len(idx), "rows": rows}
    if a.out:
        with open(a.out, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
