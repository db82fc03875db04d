"""Landmark refinement against SASSE alone on one 7-Scenes-layout dataset.

``python -m sasse.landmarks.evaluate DATASET [--sources depth triangulate]`` trains
SASSE (VLAD-RootSIFT, the library defaults) on the train split, builds a landmark map
per source from the training frames, localizes every test frame and prints one row
per method: median errors, the share within 5 cm / 5 deg and 2 cm / 2 deg, the share
refined, the map bytes and the median per-stage query time (features, SASSE, matching,
RANSAC).  Intrinsics come from ``--K`` (the rendered demo's are
``sasse.datasets.render.DEFAULT_K``) or the dataset.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from sasse.pose import rotation_error_deg, translation_error

__all__ = ["evaluate_refinement", "depth_consistency_error", "source_gap"]


def _summary(name, P, truth, extra):
    te = translation_error(P[:, 4:], truth[:, 4:])
    re = rotation_error_deg(P[:, :4], truth[:, :4])
    row = {"method": name, "median_m": float(np.median(te)), "median_deg": float(np.median(re)),
           "within_5cm_5deg": float(np.mean((te < 0.05) & (re < 5))),
           "within_2cm_2deg": float(np.mean((te < 0.02) & (re < 2)))}
    row.update(extra)
    return row


def evaluate_refinement(dataset, *, sources=("depth", "triangulate"), intrinsics=None, n_landmarks=2000,
                        pq_m=16, pq_bits=6, max_features=1000, restrict=(True, False), n_jobs=1, seed=0):
    """Rows (list of dicts) for SASSE alone and SASSE + each landmark map."""
    from sasse import Localizer
    from sasse.datasets.sevenscenes import depth_path
    from sasse.features.local import load_gray
    from sasse.landmarks.build import build_map, rootsift

    intr = dict(intrinsics or dataset.intrinsics)
    train, test = dataset.split("train"), dataset.split("test")
    t0 = time.perf_counter()
    loc = Localizer.fit(train.image_paths, train.poses, n_jobs=n_jobs)
    timing = {"fit_sasse_s": time.perf_counter() - t0}
    sasse_bytes = int(loc.storage_bytes()["total"])

    t0 = time.perf_counter()
    train_feats = [rootsift(p, max_features) for p in train.image_paths]
    timing["train_features_s"] = time.perf_counter() - t0
    q_feats, q_times, priors, t_sasse = [], [], [], []
    for p in test.image_paths:
        g = load_gray(p)
        t0 = time.perf_counter()
        q_feats.append(rootsift(g, max_features))
        t1 = time.perf_counter()
        priors.append(loc.core.predict(loc.descriptor.compute(g)))
        t_sasse.append(time.perf_counter() - t1)
        q_times.append(t1 - t0)
    priors = np.array(priors)
    truth = test.poses
    rows = [_summary("SASSE", priors, truth, {"bytes_sasse": sasse_bytes, "bytes_map": 0,
                                              "refined": 0.0, "ms_features": 0.0,
                                              "ms_sasse": 1e3 * float(np.median(t_sasse)),
                                              "ms_matching": 0.0, "ms_ransac": 0.0})]
    for src in sources:
        depths = None
        if src == "depth":
            depths = [depth_path(p) for p in train.image_paths]
            if any(d is None for d in depths):
                rows.append({"method": f"+ {src}", "error": "dataset has no depth for every training frame"})
                continue
        t0 = time.perf_counter()
        data, stats = build_map(train.image_paths, train.poses, train.sequences, intr, source=src,
                                depths=depths, n_landmarks=n_landmarks, pq_m=pq_m, pq_bits=pq_bits,
                                max_features=max_features, seed=seed, features=train_feats)
        timing[f"build_{src}_s"] = time.perf_counter() - t0
        core = data.core()
        K = data.K
        from sasse._core.landmarks import LandmarkQueryOptions

        for r in restrict:
            out, tm, tr, ref, inl = [], [], [], [], []
            for (kp, desc), prior in zip(q_feats, priors):
                res = core.localize(kp, desc, K, prior, LandmarkQueryOptions(
                    restrict_to_prior=r, retry_all=False, image_width=int(intr["width"]),
                    image_height=int(intr["height"])))
                out.append(res.pose)
                tm.append(res.seconds_matching)
                tr.append(res.seconds_ransac)
                ref.append(res.refined)
                inl.append(res.num_inliers)
            rows.append(_summary(
                f"SASSE + {src} landmarks" + (" (prior-restricted)" if r else " (all landmarks)"),
                np.array(out), truth,
                {"bytes_sasse": sasse_bytes, "bytes_map": data.storage_bytes()["total"],
                 "landmarks": len(data), "refined": float(np.mean(ref)),
                 "median_inliers": float(np.median(inl)),
                 "ms_features": 1e3 * float(np.median(q_times)), "ms_sasse": 1e3 * float(np.median(t_sasse)),
                 "ms_matching": 1e3 * float(np.median(tm)), "ms_ransac": 1e3 * float(np.median(tr)),
                 **{f"map_{k}": v for k, v in stats.items() if k != "source"}}))
    return rows, timing


def depth_consistency_error(positions, frames, depths, poses, K) -> np.ndarray:
    """Per landmark, the median over its observing frames of the distance (metres)
    between the landmark and the surface point the frame's depth map shows at its
    projection (nan where no observing frame has a valid depth there).  A landmark
    from depth scores its back-projection noise, a triangulated one its error against
    the rendered geometry.  positions (N, 3); frames: N arrays of frame indices;
    depths: (h, w) arrays in metres (NaN invalid) per frame; poses (T, 7)."""
    from sasse.pose import quat_to_rotmat

    K = np.asarray(K, float)
    Kinv = np.linalg.inv(K)
    cams = [(quat_to_rotmat(np.asarray(p[:4], float)), np.asarray(p[4:], float)) for p in poses]
    by_frame = {}
    for n, fr in enumerate(frames):
        for f in np.atleast_1d(fr):
            by_frame.setdefault(int(f), []).append(n)
    errs = [[] for _ in range(len(positions))]
    for f, ids in by_frame.items():
        R, c = cams[f]
        X = np.asarray(positions, float)[ids]
        xc = (X - c) @ R
        p = xc @ K.T
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = p[:, :2] / p[:, 2:]
        z = depths[f]
        h, w = z.shape
        ui, vi = np.round(uv[:, 0]), np.round(uv[:, 1])
        ok = (xc[:, 2] > 0) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        zs = np.full(len(ids), np.nan)
        zs[ok] = z[vi[ok].astype(int), ui[ok].astype(int)]
        surf = (np.column_stack([uv, np.ones(len(ids))]) @ Kinv.T) * zs[:, None] @ R.T + c
        for n, e in zip(ids, np.linalg.norm(surf - X, axis=1)):
            if np.isfinite(e):
                errs[n].append(e)
    return np.array([np.median(e) if e else np.nan for e in errs])


def _share(data, feats, truth, threshold_m=0.05, threshold_deg=5.0):
    """Share within the thresholds of frames localized over all landmarks (a frame that
    is not refined counts as a failure), median errors of the refined ones."""
    from sasse._core.landmarks import LandmarkQueryOptions

    core, K = data.core(), data.K
    options = LandmarkQueryOptions(restrict_to_prior=False, image_width=int(data.intrinsics["width"]),
                                   image_height=int(data.intrinsics["height"]))
    te = np.full(len(truth), np.inf)
    re = np.full(len(truth), np.inf)
    for k, ((kp, desc), pose) in enumerate(zip(feats, truth)):
        r = core.localize(kp, desc, K, pose, options)
        if r.refined:
            te[k] = translation_error(r.pose[None, 4:], pose[None, 4:])[0]
            re[k] = rotation_error_deg(r.pose[None, :4], pose[None, :4])[0]
    ok = np.isfinite(te)
    return {"within_5cm_5deg": float(np.mean((te < threshold_m) & (re < threshold_deg))),
            "within_2cm_2deg": float(np.mean((te < 0.02) & (re < 2))), "refined": float(ok.mean()),
            "median_m": float(np.median(te)), "median_deg": float(np.median(re)), "frames": len(truth)}


def source_gap(dataset, features, *, split: str = "validation", budget_bytes: int = 238_340,
               layouts=((16, 4), (16, 6), (32, 6)), builders=None, seed: int = 0, log=print, on_row=None):
    """Depth against triangulated landmarks at one byte budget, localized over all
    landmarks.  features: :func:`~sasse.landmarks.build.rootsift` per frame of the
    dataset (its order).  split 'validation' maps the fit frames of the one validation
    rule (:func:`sasse.selection.validation_split` of the training sequences: with three
    or more, whole held-out sequences) and scores its validation frames;
    'test' maps every training frame and scores the test split.  builders: name ->
    ``f(features, poses, sequences, intrinsics, depths)`` giving a
    :func:`~sasse.landmarks.build.landmark_pool` (default 'depth' and 'triangulate').
    For each PQ layout (m, bits) the budget gives the landmark count
    (:func:`~sasse.landmarks.budget.landmarks_for_budget`, at most the pool).  Rows:
    one per builder and layout, with the pool's size, the seconds to build it, its
    depth-consistency error quantiles (:func:`depth_consistency_error`, metres) and the
    share.  ``on_row(rows)`` is called after each row (to save partial results)."""
    from sasse.datasets.sevenscenes import depth_path
    from sasse.landmarks.budget import landmarks_for_budget
    from sasse.landmarks.build import landmark_pool, map_from_pool, read_depth_png

    if split not in ("validation", "test"):
        raise ValueError(f"split must be 'validation' or 'test', got {split!r}")
    train = np.flatnonzero(dataset.splits == "train")
    if split == "validation":
        from sasse.selection import validation_split

        fit, ev, _ = validation_split(len(train), dataset.sequences[train])
        fit, ev = train[fit], train[ev]
    else:
        fit, ev = train, np.flatnonzero(dataset.splits == "test")
    intr = dict(dataset.intrinsics)
    poses, seqs = dataset.poses[fit], dataset.sequences[fit]
    depths = [read_depth_png(depth_path(dataset.image_paths[i])) for i in fit]
    feats = [features[i] for i in fit]
    if builders is None:
        builders = {
            "depth": lambda f, p, s, i, d: landmark_pool(f, p, s, i, source="depth", depths=d),
            "triangulate": lambda f, p, s, i, d: landmark_pool(f, p, s, i, source="triangulate")}
    rows = []
    for name, build in builders.items():
        t0 = time.perf_counter()
        pool = build(feats, poses, seqs, intr, depths)
        seconds = time.perf_counter() - t0
        err = depth_consistency_error(pool[0], pool[2], depths, poses, np.array([[intr["fx"], 0, intr["cx"]],
                                      [0, intr["fy"], intr["cy"]], [0, 0, 1]]))
        e = err[np.isfinite(err)]
        base = {"source": name, "split": split, "fit_frames": len(fit), "eval_frames": len(ev),
                "pool_observations": int(pool[3]), "pool_landmarks": len(pool[0]), "build_s": seconds,
                "median_views": float(np.median([len(f) for f in pool[2]])) if pool[2] else 0.0,
                **{f"error_p{q}_m": float(np.percentile(e, q)) if len(e) else float("nan") for q in (50, 75, 90, 95)},
                "error_over_5cm": float(np.mean(e > 0.05)) if len(e) else float("nan"),
                "error_over_20cm": float(np.mean(e > 0.20)) if len(e) else float("nan")}
        log(f"{dataset.name} {name}: pool {len(pool[0])} landmarks ({pool[3]} observations) in {seconds:.1f} s, "
            f"depth-consistency error median {base['error_p50_m']:.4f} m, p90 {base['error_p90_m']:.4f} m")
        for m, bits in layouts:
            n = min(landmarks_for_budget(budget_bytes, m, bits), len(pool[0]))
            data, stats = map_from_pool(pool, len(fit), intr, n_landmarks=n, pq_m=m, pq_bits=bits, seed=seed)
            row = {**base, "pq": f"{m}x{bits}", "landmarks": stats["landmarks"],
                   "map_bytes": int(data.storage_bytes()["total"]), "budget_bytes": int(budget_bytes),
                   "frames_min_landmarks": stats["frames_min_landmarks"],
                   "frames_median_landmarks": stats["frames_median_landmarks"],
                   **_share(data, [features[i] for i in ev], dataset.poses[ev])}
            log(f"  {m}x{bits}: {row['landmarks']} landmarks, {row['map_bytes']:,} B: "
                f"{row['within_5cm_5deg']:.1%} within 5 cm / 5 deg, refined {row['refined']:.1%}")
            rows.append(row)
            if on_row is not None:
                on_row(rows)
    return rows


def main(argv=None):
    from sasse.datasets import load_7scenes

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("dataset")
    ap.add_argument("--sources", nargs="+", default=["depth", "triangulate"], choices=["depth", "triangulate"])
    ap.add_argument("--landmarks", type=int, default=2000)
    ap.add_argument("--pq", default="16x6", help="sub-quantizers x bits")
    ap.add_argument("--rendered-K", action="store_true", help="use the built-in renderer's intrinsics")
    ap.add_argument("--jobs", type=int, default=1)
    a = ap.parse_args(argv)
    ds = load_7scenes(a.dataset)
    intr = None
    if a.rendered_K:
        from sasse.datasets.render import DEFAULT_K, HEIGHT, WIDTH

        intr = {"fx": DEFAULT_K[0, 0], "fy": DEFAULT_K[1, 1], "cx": DEFAULT_K[0, 2], "cy": DEFAULT_K[1, 2],
                "width": WIDTH, "height": HEIGHT}
    m, b = (int(v) for v in a.pq.split("x"))
    rows, timing = evaluate_refinement(ds, sources=a.sources, intrinsics=intr, n_landmarks=a.landmarks,
                                       pq_m=m, pq_bits=b, n_jobs=a.jobs)
    print(json.dumps({"rows": rows, "timing": timing}, indent=1))


if __name__ == "__main__":
    main()
