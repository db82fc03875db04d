"""``sasse train`` / ``sasse eval`` on a dataset folder: the logic behind the CLI.

Dataset detection is in :mod:`sasse.datasets`, the descriptor factory in
:mod:`sasse.features`, VO files and the per-sequence PGO in :mod:`sasse.pgo`, the
figures in :mod:`sasse.plots`."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from sasse.datasets import check_same_size, load_dataset
from sasse.evaluation import summarize
from sasse.features.descriptor import make_descriptor

__all__ = ["train", "evaluate"]


def train(dataset_path, out, *, fmt="auto", descriptor="vlad-rootsift", r=50, clusters=4,
          precision=16, encoding="ieee", decoder="sign", n_jobs=2, cache_dir=None, seed=0, dtype="float16",
          max_features=1000, progress=False, log=print, landmarks="none") -> dict:
    """Fit a Localizer on the train split and save it to ``out``; returns a summary.
    ``progress`` draws the extraction's bar (on a terminal only).  ``landmarks``:
    'none', or a source of :func:`sasse.landmarks.build.build_for_dataset` for a
    landmark map in the file."""
    from sasse.estimator import SASSE
    from sasse.localizer import Localizer

    ds = load_dataset(dataset_path, fmt)
    tr = ds.split("train")
    check_same_size(tr.image_paths)
    log(f"{ds.name}: {len(tr)} training images ({ds.info.get('layout')})")
    t0 = time.perf_counter()
    est = SASSE(r=r, n_clusters=clusters, precision=precision, encoding=encoding, decoder=decoder,
                random_state=seed)
    loc = Localizer.fit(tr.image_paths, tr.poses, make_descriptor(descriptor, max_features, seed), est,
                        n_jobs=n_jobs, cache_dir=cache_dir, progress=progress)
    if landmarks != "none":
        from sasse.landmarks.build import build_for_dataset

        loc.set_landmarks(build_for_dataset(tr, landmarks, log=log, seed=seed)[0])
    path = loc.save(out, dtype=dtype, dataset=ds.name, metadata={"descriptor_name": descriptor})
    return {"model": str(path), "train_images": len(tr), "train_s": time.perf_counter() - t0,
            "storage_bytes": loc.storage_bytes()["total"], "file_bytes": Path(path).stat().st_size}


def evaluate(model_path, dataset_path, *, fmt="auto", pgo=False, relative_poses=None, n_jobs=2,
             baselines=False, plots=None, progress=False) -> list[dict]:
    """Rows of errors on the test split: sasse, and sasse + PGO with ``pgo``.

    baselines : also fit the peers of :mod:`sasse.baselines` (mean pose, random pose,
        top-1 retrieval, direct ridge) on the training split's descriptors, computed
        with the model's own descriptor, and add their rows (+ PGO with ``pgo`` for the
        retrieval and ridge peers).  Storage of retrieval and ridge includes the
        descriptor's parameters (codebook / GMM), as sasse's does.
    plots : a folder for the figures of :func:`sasse.plots.write_figures`.
    Query times are per frame: sasse's includes the descriptor computation (the whole
    image-to-pose path); the baselines' are the batch prediction over the test set per
    frame, descriptors excluded.
    """
    from sasse.features.extract import extract
    from sasse.localizer import Localizer
    from sasse.pgo import refine_dataset
    from sasse.plots import write_figures

    loc = Localizer.load(model_path)
    loc._need_descriptor()                                # evaluation starts from images
    ds = load_dataset(dataset_path, fmt)
    te = ds.split("test")
    check_same_size(te.image_paths)
    t0 = time.perf_counter()
    Xte = extract(te.image_paths, loc.descriptor, n_jobs=n_jobs, progress=progress,
                  progress_desc="descriptors (test)").stacked()
    Xte = np.ascontiguousarray(Xte, np.float32)
    P = loc.core.predict_batch(Xte)
    per_frame = (time.perf_counter() - t0) / len(te)
    st = loc.storage_bytes()["total"]
    preds = {"sasse": P}
    rows = [{"method": "sasse", "storage_bytes": st, "train_s": 0.0, "query_us": per_frame * 1e6,
             "frames": len(te), **summarize(P, te.poses)}]

    def add_pgo(name, P, row):
        t0 = time.perf_counter()
        Pg = refine_dataset(te, P, relative_poses)
        pgo_us = (time.perf_counter() - t0) / len(te) * 1e6
        preds[f"{name} + PGO"] = Pg
        rows.append({**row, "method": f"{name} + PGO", "query_us": row["query_us"] + pgo_us,
                     **summarize(Pg, te.poses)})

    if pgo:
        add_pgo("sasse", P, rows[0])
    if baselines:
        from sasse.baselines import DirectRidge, MeanPose, RandomPose, Retrieval

        tr = ds.split("train")
        check_same_size(tr.image_paths)
        Xtr = np.ascontiguousarray(extract(tr.image_paths, loc.descriptor, n_jobs=n_jobs, progress=progress,
                                           progress_desc="descriptors (train)").stacked(), np.float32)
        desc_bytes = int(loc.descriptor.parameter_bytes(False))
        for peer, uses_desc in ((MeanPose(), False), (RandomPose(), False), (Retrieval(), True),
                                (DirectRidge(), True)):
            t0 = time.perf_counter()
            peer.fit(Xtr, tr.poses)
            fit_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            Pb = peer.predict(Xte)
            q_us = (time.perf_counter() - t0) / len(te) * 1e6
            preds[peer.name] = Pb
            row = {"method": peer.name, "storage_bytes": peer.storage_bytes() + (desc_bytes if uses_desc else 0),
                   "train_s": fit_s, "query_us": q_us, "frames": len(te), **summarize(Pb, te.poses)}
            rows.append(row)
            if pgo and uses_desc:
                add_pgo(peer.name, Pb, row)
    if plots is not None:
        focus = [n for n in ("sasse", "sasse + PGO") if n in preds]
        write_figures(plots, te.poses, preds, te.sequences, te.frames, focus=focus, trajectory_methods=focus,
                      along_methods=focus + [n for n in preds if n.startswith("top-1")][:1],
                      title=f"{ds.name}")
    return rows
