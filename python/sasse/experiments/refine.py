"""``sasse experiment refine DATASET``: the landmark map refining the SASSE pose.

Per landmark source (depth images, an SfM model, triangulation from the training
poses; each where the dataset allows) and per map budget (:data:`BUDGETS`), the map is
chosen by :func:`sasse.landmarks.budget.select_map` on a validation split carved from
the training sequences, then every test frame (or every ``step``-th one, stated in the
table) is localized with and without the prior restriction.  Peers: SASSE alone (the
library's recommended configuration) and the uncompressed structure-based map (every
deduplicated landmark, float32 RootSIFT, exact 2-NN by OpenCV's brute-force matcher,
the same LO-RANSAC).  The "in all" rows put a small SASSE (:data:`SMALL_SASSE`) and the
map into 256 kB (256,000 bytes) together.

Per-stage query times are medians per frame: features (RootSIFT, 1,000 keypoints),
SASSE (its VLAD descriptor from the image plus the regression), matching (ADC 2-NN) and
RANSAC (LO-RANSAC P3P + LM), as the C++ core reports them.  Failure cases: the frames
not within 5 cm / 5 deg, with their keypoint count (textureless views), the number of
map landmarks visible from their true pose and the distance to the nearest training
camera (queries far from the training trajectories).
"""
from __future__ import annotations

import csv
import time

import numpy as np

from sasse.experiments.registry import Section, register

__all__ = ["BUDGETS", "SMALL_SASSE", "refine_rows"]

#: Map budgets (bytes) of the study.
BUDGETS = (32_000, 64_000, 128_000, 256_000)
#: PQ layouts the study's budget search tries (a subset of ``budget.PQ_GRID``, for time:
#: the 8-bit codebooks take 65,536 B (64 KiB), a poor use of the small budgets).
STUDY_PQ_GRID = ((8, 4), (16, 4), (16, 6), (32, 6))
#: Localized frames per scene: test frames (evenly spaced), validation frames per
#: candidate layout, and the test frames of the uncompressed map (exact float32 2-NN
#: over every landmark costs seconds per query on this machine).
N_TEST, N_VALIDATION, N_UNCOMPRESSED = 200, 50, 20
#: Every MAP_STEP-th training frame builds the map (features and triangulation).
MAP_STEP = 2
#: The SASSE part of the "256 kB in all" model: the recommended encoding, fewer parts.
SMALL_SASSE = dict(encoding="thermometer", precision=32, r=5, n_clusters=1, decoder="sign")
IN_ALL = 256_000


def _errors(P, truth):
    from sasse.pose import rotation_error_deg, translation_error

    return translation_error(P[:, 4:], truth[:, 4:]), rotation_error_deg(P[:, :4], truth[:, :4])


def _row(method, P, truth, **extra):
    te, re = _errors(P, truth)
    return {"method": method, "median_cm": 100 * float(np.median(te)), "median_deg": float(np.median(re)),
            "within_5cm_5deg": float(np.mean((te < 0.05) & (re < 5))),
            "within_2cm_2deg": float(np.mean((te < 0.02) & (re < 2))), **extra}


def _features(ctx, paths, tag, max_features=1000):
    """RootSIFT (landmark settings) of images, cached in ctx.cache_dir; (feats, seconds each)."""
    from sasse.landmarks.build import CONTRAST_THRESHOLD, rootsift

    f = ctx._cache_file(f"rootsift-{tag}", {"paths": [str(p) for p in paths], "max_features": max_features,
                                            "contrast": CONTRAST_THRESHOLD})
    if f is not None and f.is_file():
        with np.load(f, allow_pickle=False) as z:
            # Each z[...] reads (and decompresses) the whole array again: read each once,
            # and copy the slices so that no frame keeps the whole array alive.
            starts, kp, desc = z["starts"], z["kp"], z["desc"]
            feats = [(kp[a:b].copy(), desc[a:b].copy()) for a, b in zip(starts[:-1], starts[1:])]
            return feats, z["seconds"]
    feats, secs = [], []
    for p in paths:
        t0 = time.perf_counter()
        feats.append(rootsift(p, max_features))
        secs.append(time.perf_counter() - t0)
    if f is not None:
        f.parent.mkdir(parents=True, exist_ok=True)
        starts = np.cumsum([0] + [len(k) for k, _ in feats])
        np.savez(f, kp=np.concatenate([k for k, _ in feats]), desc=np.concatenate([d for _, d in feats]),
                 starts=starts, seconds=np.array(secs))
    return feats, np.array(secs)


#: Candidate modes: the landmarks visible from the prior, all of them, or the visible
#: ones first and all of them when that falls back (``LandmarkQueryOptions.retry_all``).
MODES = ("prior", "all", "prior, then all")


def _localize_all(data, feats, priors, mode):
    from sasse._core import landmarks as lmk

    core, K = data.core(), data.K
    size = (int(data.intrinsics["width"]), int(data.intrinsics["height"]))
    out, tm, tr, ref, inl = [], [], [], [], []
    for (kp, desc), prior in zip(feats, priors):
        r = core.localize(kp, desc, K, prior, lmk.LandmarkQueryOptions(
            restrict_to_prior=mode != "all", image_width=size[0], image_height=size[1],
            retry_all=mode == "prior, then all"))
        out.append(r.pose)
        tm.append(r.seconds_matching)
        tr.append(r.seconds_ransac)
        ref.append(r.refined)
        inl.append(r.num_inliers)
    return np.array(out), np.array(tm), np.array(tr), np.array(ref), np.array(inl)


def _distinct_pairs(knn, P, ratio, separation, K=8):
    """(query, landmark) pairs passing the ratio test of the C++ matcher
    (``sasse::pq_search_2nn`` with ``separation``) on exact k-NN lists: the second
    neighbour is the nearest of the K that lies farther than ``separation`` from the
    first, else the K-th (when there are K), else none: the match is unambiguous and
    kept, as ``LandmarkMap::localize`` keeps it."""
    pairs = []
    for row in knn:
        if len(row) < 2:            # the C++ query searches only with >= 2 candidates
            continue
        first = row[0]
        second = None
        if separation > 0:
            p0 = P[first.trainIdx]
            second = next((b for b in row[1:] if np.linalg.norm(P[b.trainIdx] - p0) > separation), None)
            if second is None and len(row) == K:
                second = row[-1]
        elif len(row) > 1:
            second = row[1]
        if second is None or first.distance < ratio * second.distance:
            pairs.append((first.queryIdx, first.trainIdx))
    return pairs


def _uncompressed(pool, intr, feats, priors, min_inliers=12):
    """Every landmark with its float32 descriptor, exact k-NN (OpenCV), the compact
    map's ratio test and separation (the core's defaults), the same RANSAC."""
    import cv2

    from sasse._core import landmarks as lmk
    from sasse._core import pose as ap
    from sasse.landmarks.build import intrinsics_matrix

    ratio, separation = lmk.DEFAULT_RATIO, lmk.DEFAULT_SEPARATION
    P, D = pool[0].astype(np.float64), np.ascontiguousarray(pool[1], np.float32)
    K = intrinsics_matrix(intr)
    bf = cv2.BFMatcher(cv2.NORM_L2)
    out, tm, tr, ref = [], [], [], []
    for (kp, desc), prior in zip(feats, priors):
        t0 = time.perf_counter()
        k = lmk.DISTINCT_NEIGHBOURS if separation > 0 else 2
        pairs = _distinct_pairs(bf.knnMatch(np.float32(desc), D, k=k), P, ratio, separation, k) if len(desc) else []
        t1 = time.perf_counter()
        pose, ok = prior, False
        if len(pairs) >= min_inliers:
            q, t = np.array(pairs).T
            r = ap.estimate_absolute_pose(kp[q], P[t], K, threshold=4.0, seed=0)
            if r["success"] and r["num_inliers"] >= min_inliers:
                pose, ok = ap.to_pose(r["R"], r["t"]), True
        tm.append(t1 - t0)
        tr.append(time.perf_counter() - t1)
        out.append(pose)
        ref.append(ok)
    return np.array(out), np.array(tm), np.array(tr), np.array(ref)


def _sasse(ctx, params, Xtr, Ptr, Xte):
    from sasse import model_io
    from sasse.estimator import MIN_PART_SAMPLES, SASSE, PartTooSmallError

    # a small dataset: fewer parts (each needs MIN_PART_SAMPLES frames), down to one
    params = {**params, "n_clusters": max(1, min(params["n_clusters"], len(Xtr) // MIN_PART_SAMPLES))}
    try:
        est = SASSE(**params, random_state=0).fit(Xtr, Ptr)
    except PartTooSmallError:
        params = {**params, "n_clusters": 1}
        est = SASSE(**params, random_state=0).fit(Xtr, Ptr)
    core = est.core_model(est.dtype)
    t0 = time.perf_counter()
    P = np.array([core.predict(x) for x in Xte])
    per = (time.perf_counter() - t0) / len(Xte)
    return P, model_io.storage(est)["model"], per


def _descriptor_seconds(ctx, train_paths, test_paths, n=8):
    """Median seconds of the VLAD descriptor of one image (fitted on a few training images)."""
    from sasse.features.descriptor import make_descriptor

    desc = make_descriptor(ctx.descriptor, ctx.max_features, seed=0)
    desc.fit([desc.local.compute(p) for p in train_paths[:: max(1, len(train_paths) // 16)][:16]])
    secs = []
    for p in test_paths[:n]:
        t0 = time.perf_counter()
        desc.compute(p)
        secs.append(time.perf_counter() - t0)
    return float(np.median(secs))


def _failures(name, P, truth, feats, data, train_poses):
    """Failure-case summary of one method: frames not within 5 cm / 5 deg."""
    te, re = _errors(P, truth)
    bad = ~((te < 0.05) & (re < 5))
    n_kp = np.array([len(k) for k, _ in feats])
    core, K = data.core(), data.K
    w, h = int(data.intrinsics["width"]), int(data.intrinsics["height"])
    visible = np.array([len(core.visible(p, K, w, h, margin=0.0)) for p in truth])
    near = np.array([np.min(np.linalg.norm(train_poses[:, 4:] - p[4:], axis=1)) for p in truth])
    view = _nearest_view(truth, train_poses)

    def med(a, m):
        return float(np.median(a[m])) if m.any() else float("nan")

    return {"method": name, "failures": int(bad.sum()), "frames": len(bad),
            "keypoints_fail": med(n_kp, bad), "keypoints_ok": med(n_kp, ~bad),
            "visible_fail": med(visible, bad), "visible_ok": med(visible, ~bad),
            "nearest_train_m_fail": med(near, bad), "nearest_train_m_ok": med(near, ~bad),
            "view_deg_fail": med(view, bad), "view_deg_ok": med(view, ~bad),
            "fail_with_lt_100_keypoints": int((bad & (n_kp < 100)).sum()),
            "fail_farther_than_0.5m": int((bad & (near > 0.5)).sum()),
            "fail_no_training_view_within_1m_30deg": int((bad & (view > 30)).sum())}


def _nearest_view(truth, train_poses, radius=1.0):
    """Per query: the smallest angle (degrees) between its optical axis and that of a
    training camera within ``radius`` metres (180 when none is that close)."""
    from sasse.pose import quat_to_rotmat

    z_tr = quat_to_rotmat(train_poses[:, :4])[:, :, 2]
    out = np.full(len(truth), 180.0)
    for k, p in enumerate(truth):
        close = np.linalg.norm(train_poses[:, 4:] - p[4:], axis=1) <= radius
        if close.any():
            z = quat_to_rotmat(p[:4])[:, 2]
            out[k] = float(np.degrees(np.arccos(np.clip(z_tr[close] @ z, -1, 1))).min())
    return out


def refine_rows(ctx, *, budgets=BUDGETS, n_test: int = N_TEST, map_step: int = MAP_STEP, sources=None,
                pq_grid=STUDY_PQ_GRID, n_validation: int = N_VALIDATION, n_uncompressed: int = N_UNCOMPRESSED,
                log=print):
    """(rows, failure rows, notes) of the study on a :class:`Context`'s dataset."""
    from sasse.estimator import RECOMMENDED
    from sasse.landmarks.budget import select_map
    from sasse.landmarks.build import SOURCES, dataset_sources, landmark_pool

    ds = ctx.dataset
    train_all, test = ds.split("train"), ds.split("test")
    train = train_all.subset(np.arange(0, len(train_all), map_step))
    if not train.intrinsics:
        raise ValueError(f"{ds.name}: the dataset has no camera intrinsics; landmarks need them")
    intr = dict(train.intrinsics)
    q = np.unique(np.linspace(0, len(test) - 1, min(n_test, len(test))).round().astype(int))
    truth = test.poses[q]
    X = ctx.descriptors().X
    Xtr, Xte = X[ctx.train_idx], X[ctx.test_idx][q]
    desc_bytes = ctx.descriptors().param_bytes
    t_desc = _descriptor_seconds(ctx, list(train.image_paths), [test.image_paths[i] for i in q], n=5)
    log("refine: landmark features of the training and test frames")
    tr_feats, _ = _features(ctx, train.image_paths, "train")
    te_feats, te_secs = _features(ctx, [test.image_paths[i] for i in q], "test")
    ms_feat = 1e3 * float(np.median(te_secs))
    rows, fails = [], []
    priors = {}
    for label, params in (("SASSE", {k: v for k, v in RECOMMENDED.items()}), ("SASSE small", SMALL_SASSE)):
        P, b, per = _sasse(ctx, params, Xtr, train_all.poses, Xte)
        priors[label] = (P, b + desc_bytes)
        rows.append(_row(f"{label} alone (r={params['r']}, k={params['n_clusters']})", P, truth,
                         source="-", budget_kb="-", restrict="-", bytes_sasse=b + desc_bytes, bytes_map=0,
                         bytes_total=b + desc_bytes, landmarks=0, refined=0.0, ms_features=0.0,
                         ms_sasse=1e3 * (t_desc + per), ms_matching=0.0, ms_ransac=0.0))
    P_sasse, sasse_bytes = priors["SASSE"]
    notes = []
    for src in sources or SOURCES:
        try:
            src, kw = dataset_sources(train, src)
        except ValueError as e:
            notes.append(f"{src}: not available ({e})")
            continue
        log(f"refine: {src} landmarks")
        pools = {}
        for budget in budgets:
            try:
                data, rep = select_map(train, budget, source=src, features=tr_feats, seed=0, pools=pools,
                                       pq_grid=pq_grid, max_validation=n_validation, log=log)
            except ValueError as e:
                notes.append(f"{src} at {budget // 1000} kB: {e}")
                continue
            mb = data.storage_bytes()["total"]
            ch = rep["chosen"]
            for mode in MODES:
                Pr, tm, trs, ref, inl = _localize_all(data, te_feats, P_sasse, mode)
                rows.append(_row(f"SASSE + {src} map", Pr, truth, source=src, budget_kb=budget // 1000,
                                 restrict=mode, bytes_sasse=sasse_bytes,
                                 bytes_map=mb, bytes_total=sasse_bytes + mb, landmarks=len(data),
                                 pq=f"{ch['m']}x{ch['bits']}", refined=float(np.mean(ref)),
                                 median_inliers=float(np.median(inl)), ms_features=ms_feat,
                                 ms_sasse=rows[0]["ms_sasse"], ms_matching=1e3 * float(np.median(tm)),
                                 ms_ransac=1e3 * float(np.median(trs))))
                if budget == budgets[-1]:
                    fails.append(_failures(f"{src} {budget // 1000} kB, {mode}",
                                           Pr, truth, te_feats, data, train_all.poses))
        # the "256 kB in all" model: the small SASSE and the map of the budget left
        P_small, small_bytes = priors["SASSE small"]
        left = IN_ALL - small_bytes
        try:
            data, rep = select_map(train, left, source=src, features=tr_feats, seed=0, pools=pools,
                                   pq_grid=pq_grid, max_validation=n_validation, log=log)
            mb = data.storage_bytes()["total"]
            for mode in MODES:
                Pr, tm, trs, ref, inl = _localize_all(data, te_feats, P_small, mode)
                rows.append(_row(f"SASSE small + {src} map, {IN_ALL // 1000} kB in all", Pr, truth, source=src,
                                 budget_kb=round(left / 1000, 1), restrict=mode,
                                 bytes_sasse=small_bytes, bytes_map=mb, bytes_total=small_bytes + mb,
                                 landmarks=len(data), pq=f"{rep['chosen']['m']}x{rep['chosen']['bits']}",
                                 refined=float(np.mean(ref)), median_inliers=float(np.median(inl)),
                                 ms_features=ms_feat, ms_sasse=rows[1]["ms_sasse"],
                                 ms_matching=1e3 * float(np.median(tm)), ms_ransac=1e3 * float(np.median(trs))))
        except ValueError as e:
            notes.append(f"{src}, {IN_ALL // 1000} kB in all: {e}")
        # the uncompressed structure-based map: every landmark, float32 RootSIFT
        pool = pools.get("all") or landmark_pool(tr_feats, train.poses, train.sequences, intr, source=src, **kw)
        u = np.unique(np.linspace(0, len(q) - 1, min(n_uncompressed, len(q))).round().astype(int))
        Pu, tm, trs, ref = _uncompressed(pool, intr, [te_feats[i] for i in u], P_sasse[u])
        ub = len(pool[0]) * (12 + 4 * pool[1].shape[1])
        rows.append(_row(f"uncompressed {src} map (float32 SIFT, {len(u)} frames)", Pu, truth[u], source=src,
                         budget_kb="-",
                         restrict="all", bytes_sasse=sasse_bytes, bytes_map=ub, bytes_total=sasse_bytes + ub,
                         landmarks=len(pool[0]), pq="none", refined=float(np.mean(ref)), ms_features=ms_feat,
                         ms_sasse=rows[0]["ms_sasse"], ms_matching=1e3 * float(np.median(tm)),
                         ms_ransac=1e3 * float(np.median(trs))))
    notes.append(f"{len(q)} of {len(test)} test frames localized (evenly spaced); the map is built from one in "
                 f"{map_step} training frames ({len(train)} of {len(train_all)}), SASSE from all of them; "
                 f"PQ layouts tried {list(pq_grid)} on {n_validation} validation frames")
    return rows, fails, notes


COLUMNS = [("method", "method", "{}"), ("source", "source", "{}"), ("budget_kb", "map budget kB", "{}"),
           ("restrict", "candidates", "{}"), ("landmarks", "landmarks", "{}"), ("pq", "PQ m x bits", "{}"),
           ("median_cm", "median cm", "{:.2f}"), ("median_deg", "median °", "{:.2f}"),
           ("within_5cm_5deg", "5 cm / 5°", "{:.1%}"), ("within_2cm_2deg", "2 cm / 2°", "{:.1%}"),
           ("refined", "refined", "{:.0%}"), ("bytes_sasse", "SASSE B", "{:,}"), ("bytes_map", "map B", "{:,}"),
           ("bytes_total", "total B", "{:,}"), ("ms_features", "features ms", "{:.0f}"),
           ("ms_sasse", "SASSE ms", "{:.0f}"), ("ms_matching", "matching ms", "{:.1f}"),
           ("ms_ransac", "RANSAC ms", "{:.2f}")]
FAIL_COLUMNS = [("method", "map", "{}"), ("failures", "failures", "{}"), ("frames", "frames", "{}"),
                ("keypoints_fail", "keypoints (fail)", "{:.0f}"), ("keypoints_ok", "keypoints (ok)", "{:.0f}"),
                ("visible_fail", "visible landmarks (fail)", "{:.0f}"),
                ("visible_ok", "visible landmarks (ok)", "{:.0f}"),
                ("nearest_train_m_fail", "nearest training camera m (fail)", "{:.2f}"),
                ("nearest_train_m_ok", "nearest training camera m (ok)", "{:.2f}"),
                ("view_deg_fail", "nearest training view ° (fail)", "{:.0f}"),
                ("view_deg_ok", "nearest training view ° (ok)", "{:.0f}"),
                ("fail_with_lt_100_keypoints", "fail, < 100 keypoints", "{}"),
                ("fail_farther_than_0.5m", "fail, > 0.5 m from training", "{}"),
                ("fail_no_training_view_within_1m_30deg", "fail, no training view within 1 m / 30°", "{}")]


def _write_csv(path, rows):
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, keys)
        w.writeheader()
        w.writerows(rows)


@register("refine", "Landmark map refinement", "SASSE pose refined by a compact landmark map, per budget")
def refine(ctx, out) -> Section:
    """SASSE pose refined by a compact landmark map, per source and map budget."""
    from pathlib import Path

    sec = Section("Landmark map refinement")
    ds = ctx.dataset
    if not ds.intrinsics or not all(Path(p).is_file() for p in ds.image_paths[:1]):
        sec.text(f"Not run: {ds.name} has no images with camera intrinsics (a landmark map needs both).")
        sec.data.update(rows=[], failures=[], notes=["no images with intrinsics"])
        return sec
    kw = dict(budgets=BUDGETS[:2], n_test=20, n_validation=10, n_uncompressed=5, pq_grid=STUDY_PQ_GRID[:2]) \
        if ctx.quick else {}
    rows, fails, notes = refine_rows(ctx, log=ctx.log, **kw)
    sec.text(f"{ctx.dataset.name}: {ctx.train_idx.size} training frames, {len(ctx.test_idx)} test frames.  "
             "Map layout chosen per budget on a validation split of the training sequences "
             "(`sasse.landmarks.budget.select_map`).")
    sec.table(rows, COLUMNS)
    _write_csv(out / "refine.csv", rows)
    sec.csv(out / "refine.csv")
    sec.text("Failure cases (frames not within 5 cm / 5°) at the largest budget:")
    sec.table(fails, FAIL_COLUMNS)
    _write_csv(out / "refine_failures.csv", fails)
    sec.csv(out / "refine_failures.csv")
    if notes:
        sec.text("Notes: " + "; ".join(notes) + ".")
    sec.data.update(rows=rows, failures=fails, notes=notes)
    return sec
