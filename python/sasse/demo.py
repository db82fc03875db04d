"""``sasse demo``: render the built-in scene, train, evaluate, compare with baselines.

Pipeline (every method sees the same descriptors):
  1. render the demo room (:mod:`sasse.datasets.render`) in the 7-Scenes layout;
  2. load it with the 7-Scenes loader; RootSIFT features, VLAD with 8 codewords
     (d = 1024), as in the paper;
  3. fit SASSE variants and baselines on the training sequences, predict the test
     sequences, and refine with translation-only PGO on the rendered VO;
  4. return one row per method: errors, accuracy shares, storage, query time.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from sasse.datasets import load_7scenes
from sasse.datasets.render import render_dataset
from sasse.estimator import SASSE
from sasse.evaluation import summarize
from sasse.pose import mean_rotation
from sasse.workflow import pgo_refine

__all__ = ["run_demo"]

def _timed(fn, X, repeats=3):
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn(X)
        best = min(best, time.perf_counter() - t0)
    return out, best / max(len(X), 1)


def run_demo(out=None, n_sequences: int = 4, frames: int = 250, seed: int = 0, n_jobs: int = 2,
             local: str = "rootsift", max_features: int = 1000, log=print) -> list[dict]:
    """Render (into ``out``, a temporary folder if None), train, evaluate; rows per method."""
    from sasse.features.descriptor import ImageDescriptor
    from sasse.features.extract import extract
    from sasse.features.local import LocalFeatures
    from sasse.features.vlad import VLAD

    tmp = None
    if out is None:
        tmp = tempfile.TemporaryDirectory(prefix="sasse-demo-")
        out = tmp.name
    out = Path(out)
    stages = {}
    t0 = time.perf_counter()
    render_dataset(out, n_sequences=n_sequences, frames_per_sequence=frames, seed=seed)
    stages["render"] = time.perf_counter() - t0
    ds = load_7scenes(out, name="demo-room")
    train, test = ds.split("train"), ds.split("test")
    log(f"scene: rendered room, {len(train)} train / {len(test)} test frames "
        f"({n_sequences} sequences of {frames}), seed {seed}; rendered in {stages['render']:.1f} s")

    t0 = time.perf_counter()
    desc = ImageDescriptor(LocalFeatures(local, max_features), VLAD(n_clusters=8, random_state=seed))
    loc_tr = extract(train.image_paths, desc.local, n_jobs=n_jobs, progress=False).descriptors
    loc_te = extract(test.image_paths, desc.local, n_jobs=n_jobs, progress=False).descriptors
    stages["features"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    desc.fit(loc_tr)
    Xtr = np.ascontiguousarray(desc.aggregator.transform(loc_tr), np.float32)
    Xte = np.ascontiguousarray(desc.aggregator.transform(loc_te), np.float32)
    stages["vlad"] = time.perf_counter() - t0
    codebook_bytes = int(desc.parameter_bytes(False))
    log(f"descriptors: {local} + VLAD-8, d = {Xtr.shape[1]}; features {stages['features']:.1f} s, "
        f"VLAD {stages['vlad']:.1f} s")

    rows = []
    Ptr, Pte = train.poses, test.poses
    m = np.r_[mean_rotation(Ptr[:, :4]), Ptr[:, 4:].mean(0)]
    rows.append({"method": "mean training pose", "storage_bytes": 56, "train_s": 0.0, "query_us": 0.0,
                 **summarize(np.tile(m, (len(Pte), 1)), Pte)})
    rng = np.random.default_rng(seed)
    q = rng.standard_normal((len(Pte), 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    rand = np.concatenate([q, rng.uniform(Ptr[:, 4:].min(0), Ptr[:, 4:].max(0), (len(Pte), 3))], axis=1)
    rows.append({"method": "random pose", "storage_bytes": 0, "train_s": 0.0, "query_us": 0.0,
                 **summarize(rand, Pte)})
    db = Xtr.astype(np.float16).astype(np.float32)
    def retrieve(X):
        return Ptr[np.argmax(X @ db.T, axis=1)]          # VLAD is L2-normalized: max cosine
    P, q = _timed(retrieve, Xte)
    rows.append({"method": "top-1 retrieval (fp16 db)", "storage_bytes": db.size * 2 + len(Ptr) * 7 * 4,
                 "train_s": 0.0, "query_us": q * 1e6, **summarize(P, Pte)})

    # 4 descriptor-space parts; fewer on small scenes, where a k-means part can end up
    # below the estimator's minimum size.
    # The probe is the continuous configuration itself, kept and reused below.
    k = 4
    while True:
        t0 = time.perf_counter()
        try:
            probe = SASSE(encoding="continuous", n_clusters=k, random_state=seed).fit(Xtr, Ptr)
            probe_s = time.perf_counter() - t0
            break
        except ValueError as e:
            if k == 1 or "training samples; each cluster needs" not in str(e):
                raise
            k -= 1
    configs = [
        (f"sasse ieee b=16 r=50 k={k} (paper)", dict(encoding="ieee", precision=16, r=50, n_clusters=k)),
        (f"sasse gray b=8 r=50 k={k}", dict(encoding="gray", precision=8, r=50, n_clusters=k)),
        (f"sasse continuous k={k}", dict(encoding="continuous", n_clusters=k)),
    ]
    t_stage = time.perf_counter()
    for name, params in configs:
        if params["encoding"] == "continuous":
            est, train_s = probe, probe_s
        else:
            t0 = time.perf_counter()
            est = SASSE(random_state=seed, **params).fit(Xtr, Ptr)
            train_s = time.perf_counter() - t0
        core = est.core_model("float16")
        P, q = _timed(lambda X: np.array([core.predict(x) for x in X]), Xte, repeats=1)
        storage = core.storage_bytes()["total"] + codebook_bytes
        rows.append({"method": name, "storage_bytes": storage, "train_s": train_s, "query_us": q * 1e6,
                     **summarize(P, Pte)})
        t0 = time.perf_counter()
        Pg = pgo_refine(test, P)
        pgo_us = (time.perf_counter() - t0) / len(P) * 1e6
        rows.append({"method": name.split(" (")[0] + " + PGO", "storage_bytes": storage, "train_s": train_s,
                     "query_us": q * 1e6 + pgo_us, **summarize(Pg, Pte)})
    stages["train+eval"] = time.perf_counter() - t_stage
    log("stages (s): " + ", ".join(f"{k} {v:.1f}" for k, v in stages.items()))
    if tmp is not None:
        tmp.cleanup()
    return rows
