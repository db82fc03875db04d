"""The demo: train and evaluate SASSE against baselines on a built-in scene.

Until the rendered image scene lands (issue: datasets and demo scene), the built-in
scene is synthetic *descriptors* (:mod:`sasse.synthetic`): a smooth nonlinear random
feature map of handheld poses in a 4 m room.  Every method sees the same descriptors.
"""
from __future__ import annotations

import time

import numpy as np

from sasse.estimator import SASSE
from sasse.evaluation import summarize
from sasse.pose import mean_rotation
from sasse.synthetic import make_scene

__all__ = ["run_demo"]


def _timed_predict(fn, X, repeats=3):
    best = np.inf
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn(X)
        best = min(best, time.perf_counter() - t0)
    return out, best / len(X)


def run_demo(n_train: int = 3000, n_test: int = 1000, d: int = 256, seed: int = 0,
             log=print) -> list[dict]:
    """Train every method on one scene; returns one result row per method."""
    log(f"scene: synthetic descriptors, {n_train} train / {n_test} test frames, d = {d}, seed {seed}")
    sc = make_scene(n_train, n_test, d=d, seed=seed)
    Xq = np.ascontiguousarray(sc.X_test, dtype=np.float32)
    rows = []

    mean = np.r_[mean_rotation(sc.poses_train[:, :4]), sc.poses_train[:, 4:].mean(0)]
    rows.append({"method": "mean training pose", "storage_bytes": 7 * 8, "train_s": 0.0,
                 "query_us": 0.0, **summarize(np.tile(mean, (n_test, 1)), sc.poses_test)})

    # Top-1 retrieval: nearest training descriptor (float16 database), its pose.
    db = sc.X_train.astype(np.float16).astype(np.float32)
    def retrieve(X):
        sims = X @ db.T - 0.5 * np.sum(db * db, axis=1)
        return sc.poses_train[np.argmax(sims, axis=1)]
    P, q = _timed_predict(retrieve, Xq)
    rows.append({"method": "top-1 retrieval (fp16 db)", "storage_bytes": db.size * 2 + n_train * 7 * 4,
                 "train_s": 0.0, "query_us": q * 1e6, **summarize(P, sc.poses_test)})

    configs = [
        ("sasse ieee b=16 r=50 (paper)", dict(encoding="ieee", precision=16, r=50)),
        ("sasse ieee b=16 all columns", dict(encoding="ieee", precision=16, r=112)),
        ("sasse gray b=10 r=50", dict(encoding="gray", precision=10, r=50)),
        ("sasse continuous (7-D ridge)", dict(encoding="continuous")),
    ]
    for name, params in configs:
        t0 = time.perf_counter()
        est = SASSE(random_state=seed, **params).fit(sc.X_train, sc.poses_train)
        train_s = time.perf_counter() - t0
        core = est.core_model("float16")
        P, q = _timed_predict(lambda X: core.predict_batch(X, num_threads=1), Xq)
        rows.append({"method": name, "storage_bytes": core.storage_bytes()["total"], "train_s": train_s,
                     "query_us": q * 1e6, **summarize(P, sc.poses_test)})
        log(f"  trained {name} in {train_s:.2f} s")
    return rows
