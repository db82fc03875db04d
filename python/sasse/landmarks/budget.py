"""A landmark map that fits a byte budget: the landmark count and the PQ
layout are chosen on a validation split carved from the training sequences.

Bytes of a map (section bodies, :meth:`LandmarkMapData.storage_bytes`):
``40 (CAMK) + 16 + 2 * 2**bits * D (LMPQ, float16 codebook) + 44 + n (6 + m) (LMKS)``
with D = 128 (RootSIFT).  For each PQ layout of :data:`PQ_GRID` the budget gives the
largest n; each candidate map is built from the *fit* frames only and localizes the
*validation* frames over all landmarks (no prior: the choice does not depend on the
SASSE part).  Score: the share of validation frames refined *and* within 5 cm / 5°,
then the lower median translation error (a frame that falls back counts as infinitely
wrong).  The chosen layout is rebuilt from every training frame.

Validation split (:func:`validation_split`): with >= 3 training sequences the last one
whole, else the last ``fraction`` of each sequence as one contiguous block.  Test
frames are never seen.
"""
from __future__ import annotations

import time

import numpy as np

from sasse.selection import parse_bytes  # noqa: F401  (the one byte-size parser: KB = 1000, KiB = 1024)

__all__ = ["PQ_GRID", "map_bytes", "landmarks_for_budget", "validation_split", "select_map", "parse_bytes"]

#: PQ layouts the budget search tries: (m sub-quantizers, bits per code).
PQ_GRID = ((8, 4), (16, 4), (8, 6), (16, 6), (32, 6), (16, 8), (32, 8))
#: The fewest landmarks a candidate may have (below it the layout is skipped).
MIN_LANDMARKS = 200


def map_bytes(n: int, m: int, bits: int, dim: int = 128) -> int:
    """Bytes of the three map sections for n landmarks, PQ m x bits (see module doc)."""
    from sasse.landmarks.mapfile import _CAM, _LM, _PQ

    return _CAM.size + _PQ.size + 2 * (1 << bits) * dim + _LM.size + n * (6 + m)


def landmarks_for_budget(budget_bytes: int, m: int, bits: int, dim: int = 128) -> int:
    """The largest n with ``map_bytes(n, m, bits) <= budget_bytes`` (0 if none)."""
    return max(0, (int(budget_bytes) - map_bytes(0, m, bits, dim)) // (6 + m))


def validation_split(sequences, fraction: float = 0.2):
    """(fit indices, validation indices) of training frames with sequence labels
    (frames in dataset order): the last sequence whole when there are >= 3, else the
    last ``fraction`` of each sequence (a contiguous block)."""
    seq = np.asarray(sequences)
    if not (0 < fraction < 1):
        raise ValueError(f"fraction must be in (0, 1), got {fraction!r}")
    names = list(dict.fromkeys(seq.tolist()))
    if len(names) >= 3:
        val = seq == names[-1]
    else:
        val = np.zeros(len(seq), bool)
        for s in names:
            idx = np.flatnonzero(seq == s)
            k = max(1, int(round(fraction * len(idx))))
            val[idx[-k:]] = True
    fit, v = np.flatnonzero(~val), np.flatnonzero(val)
    if fit.size == 0 or v.size == 0:
        raise ValueError(f"cannot carve a validation split from {len(seq)} training frames")
    return fit, v


def _score(data, feats, truth, threshold_m=0.05, threshold_deg=5.0):
    from sasse._core.landmarks import LandmarkQueryOptions
    from sasse.pose import rotation_error_deg, translation_error

    core, K = data.core(), data.K
    size = (int(data.intrinsics["width"]), int(data.intrinsics["height"]))
    te = np.full(len(truth), np.inf)
    re = np.full(len(truth), np.inf)
    for k, ((kp, desc), pose) in enumerate(zip(feats, truth)):
        r = core.localize(kp, desc, K, pose, LandmarkQueryOptions(restrict_to_prior=False, image_width=size[0],
                                                                  image_height=size[1]))
        if r.refined:
            te[k] = translation_error(r.pose[None, 4:], pose[None, 4:])[0]
            re[k] = rotation_error_deg(r.pose[None, :4], pose[None, :4])[0]
    return float(np.mean((te < threshold_m) & (re < threshold_deg))), float(np.median(te))


def _inputs(train, source):
    """(images, poses, sequences, intrinsics, source, pool kwargs) of a Dataset or a dict."""
    from sasse.landmarks.build import dataset_sources

    if hasattr(train, "image_paths"):
        src, kw = dataset_sources(train, source)
        return list(train.image_paths), np.asarray(train.poses, float), np.asarray(train.sequences), \
            dict(train.intrinsics), src, kw
    need = ("images", "poses", "sequences", "intrinsics")
    missing = [k for k in need if k not in train]
    if missing:
        raise ValueError(f"select_map needs a Dataset or a dict with {need}; missing {missing}")
    src = train.get("source", source)
    if src == "auto":
        src = "depth" if train.get("depths") is not None else "sfm" if train.get("sfm") is not None else "triangulate"
    kw = {k: train[k] for k in ("depths", "sfm") if train.get(k) is not None}
    return list(train["images"]), np.asarray(train["poses"], float), np.asarray(train["sequences"]), \
        dict(train["intrinsics"]), src, kw


def select_map(train, budget_bytes, *, source: str = "auto", validation=None, features=None,
               pq_grid=PQ_GRID, max_validation: int = 60, max_features: int = 1000, voxel: float = 0.02,
               min_per_frame: int = 20, seed: int = 0, pools=None, log=None):
    """The best landmark map of at most ``budget_bytes`` (int or ``"128KB"``) and a report.

    train : the training split (a :class:`sasse.datasets.Dataset`) or a dict with
        ``images, poses, sequences, intrinsics`` and ``depths`` or ``sfm`` (see
        :func:`sasse.landmarks.build.landmark_pool`).
    validation : (fit indices, validation indices) into ``train``; default
        :func:`validation_split` of its sequences.  At most ``max_validation``
        validation frames (evenly spaced) are localized per candidate.
    features : precomputed :func:`~sasse.landmarks.build.rootsift` per training frame.
    pools : a dict that keeps the landmark pools (keys ``fit``, ``all``) between calls on
        the same frames, features and source (a budget sweep builds them once).

    Returns ``(map, report)``: report has ``budget_bytes``, ``source``, ``chosen``
    (m, bits, n, bytes), ``candidates`` (one row per layout with its validation score)
    and ``seconds``.  ValueError when no layout fits the budget.
    """
    from sasse.landmarks.build import landmark_pool, map_from_pool, rootsift

    t0 = time.perf_counter()
    budget = parse_bytes(budget_bytes)
    images, poses, seqs, intr, src, kw = _inputs(train, source)
    T = len(poses)
    feats = features if features is not None else [rootsift(im, max_features) for im in images]
    if len(feats) != T:
        raise ValueError(f"features must have one entry per training frame ({T}), got {len(feats)}")
    fit, val = validation if validation is not None else validation_split(seqs)
    fit, val = np.asarray(fit, int), np.asarray(val, int)
    if np.intersect1d(fit, val).size:
        raise ValueError("the fit and validation frames overlap")
    val_q = val[np.unique(np.linspace(0, len(val) - 1, min(max_validation, len(val))).round().astype(int))]

    def sub_kw(idx):
        out = {}
        if "depths" in kw:
            out["depths"] = [kw["depths"][i] for i in idx]
        if "sfm" in kw:
            from sasse.landmarks.sfm import SfmTracks

            t = kw["sfm"]
            new = np.full(T, -1)
            new[idx] = np.arange(len(idx))
            keep = new[t.frame] >= 0
            out["sfm"] = SfmTracks(t.xyz, t.point[keep], new[t.frame[keep]], t.xy[keep])
        return out

    pools = {} if pools is None else pools
    if "fit" not in pools:
        pools["fit"] = landmark_pool([feats[i] for i in fit], poses[fit], seqs[fit], intr, source=src,
                                     voxel=voxel, **sub_kw(fit))
    fit_pool = pools["fit"]
    rows = []
    for m, bits in pq_grid:
        n = min(landmarks_for_budget(budget, m, bits), len(fit_pool[0]))
        row = {"m": m, "bits": bits, "n": n, "bytes": map_bytes(n, m, bits)}
        if n < max(MIN_LANDMARKS, 1 << bits):
            rows.append({**row, "status": "too few landmarks in the budget"})
            continue
        data, _ = map_from_pool(fit_pool, len(fit), intr, n_landmarks=n, pq_m=m, pq_bits=bits,
                                min_per_frame=min_per_frame, max_features=max_features, seed=seed)
        within, med = _score(data, [feats[i] for i in val_q], poses[val_q])
        rows.append({**row, "val_within_5cm_5deg": within, "val_median_m": med, "status": "ok"})
        if log:
            log(f"  budget {budget:,} B: PQ {m}x{bits}, {n} landmarks: {within:.0%} within 5 cm / 5 deg "
                f"on {len(val_q)} validation frames")
    ok = [r for r in rows if r["status"] == "ok"]
    if not ok:
        raise ValueError(f"no PQ layout of {tuple(pq_grid)} fits {budget:,} bytes with >= {MIN_LANDMARKS} landmarks")
    best = max(ok, key=lambda r: (r["val_within_5cm_5deg"], -r["val_median_m"], r["n"]))
    if "all" not in pools:
        pools["all"] = landmark_pool(feats, poses, seqs, intr, source=src, voxel=voxel, **kw)
    pool = pools["all"]
    n = min(landmarks_for_budget(budget, best["m"], best["bits"]), len(pool[0]))
    data, stats = map_from_pool(pool, T, intr, n_landmarks=n, pq_m=best["m"], pq_bits=best["bits"],
                                min_per_frame=min_per_frame, max_features=max_features, seed=seed)
    report = {"budget_bytes": budget, "source": src, "fit_frames": len(fit), "validation_frames": len(val_q),
              "chosen": {"m": best["m"], "bits": best["bits"], "n": len(data),
                         "bytes": data.storage_bytes()["total"]},
              "candidates": rows, "map_stats": stats, "seconds": time.perf_counter() - t0}
    return data, report
