"""``sasse experiment user-features DATASET``: a map from features sasse does not compute.

scikit-image's ORB (``skimage.feature.ORB``, 1,000 keypoints, 256 bits) is extracted
for the training and test frames and written to an hloc-style ``features.h5``
(:mod:`sasse.features.hloc`; cached: a frame already in the file is not extracted
again).  From that file alone -- keypoints and descriptors, the images are not read
again -- a model is built as a user would: the VLAD codebook (K = 8) is fitted on the
user's bits (0 / 1 floats, as the built-in ORB), SASSE regresses the pose from that
VLAD, and the landmark map (depth back-projection) stores the landmarks' raw bits
(32 bytes each, Hamming 2-NN).  A test query gives its features from the same file:
one extraction for both the global descriptor and the matcher.

The peer is the project's own: ``vlad-rootsift`` for SASSE and the map's RootSIFT
(PQ 16 x 6 bits), as ``sasse train --landmarks depth`` builds them today.  Both use the
same frames, the same SASSE configuration (:data:`SASSE_PARAMS`, the "256 kB in all"
one of the refine study) and the same budget on disk (:data:`BUDGET` bytes, the whole
file): the landmark count of each is the largest whose file fits.

Frames: every :data:`TRAIN_STEP`-th training frame and every :data:`TEST_STEP`-th test
frame (skimage's ORB takes about 10 s a 640 x 480 frame on this loaded machine).
"""
from __future__ import annotations

import csv
import json
import time
from pathlib import Path

import numpy as np

from sasse.experiments.registry import Section, register
from sasse.features.hloc import USER_SASSE as SASSE_PARAMS

__all__ = ["BUDGET", "SASSE_PARAMS", "TRAIN_STEP", "TEST_STEP", "EXTRACTOR", "skimage_orb_h5", "user_feature_rows",
           "run_scene"]

BUDGET = 256_000
TRAIN_STEP, TEST_STEP = 4, 2
#: The extractor of the cached features (checked against the cache's attribute).
EXTRACTOR = "skimage.feature.ORB(n_keypoints=1000, fast_threshold=0.05)"
FEATURE_NAME = "skimage-orb"


def skimage_orb_h5(root, names, out) -> Path:
    """Extract scikit-image's ORB for the images ``names`` (relative to ``root``) into
    the hloc-style ``out`` (packed bits, uint8 (32, n)); images already there are kept."""
    import h5py
    from skimage.feature import ORB

    from sasse.features.local import read_image

    out = Path(out)
    with h5py.File(out, "a") as f:
        if f.attrs.get("extractor", EXTRACTOR) != EXTRACTOR:
            raise ValueError(f"{out}: holds features of {f.attrs['extractor']!r}, not {EXTRACTOR!r}")
        f.attrs.update({"sasse_feature": FEATURE_NAME, "sasse_binary": 1, "extractor": EXTRACTOR})
        todo = [n for n in names if n not in f]
    for n in todo:
        img = read_image(Path(root) / n)
        o = ORB(n_keypoints=1000, fast_threshold=0.05)
        o.detect_and_extract(img.astype(np.float64) / 255.0)
        with h5py.File(out, "a") as f:
            g = f.create_group(n)
            g.create_dataset("keypoints", data=o.keypoints[:, ::-1].astype(np.float32))   # (row, col) -> (x, y)
            g.create_dataset("descriptors", data=np.packbits(o.descriptors.astype(np.uint8), axis=1).T.copy())
            g.create_dataset("scores", data=o.responses.astype(np.float32))
            g.create_dataset("image_size", data=np.array([img.shape[1], img.shape[0]]))
    return out


def _names(ds, idx):
    return [Path(ds.image_paths[i]).relative_to(ds.root).as_posix() for i in idx]


def _errors(P, truth):
    from sasse.pose import rotation_error_deg, translation_error

    return translation_error(P[:, 4:], truth[:, 4:]), rotation_error_deg(P[:, :4], truth[:, :4])


def _row(scene, method, P, truth, refined, file_bytes, n_landmarks, seconds):
    te, re = _errors(P, truth)
    ok = (te < 0.05) & (re < 5)
    bad = refined & ((te > 0.25) | (re > 5))
    return {"scene": scene, "method": method, "file_bytes": int(file_bytes), "landmarks": int(n_landmarks),
            "frames": len(P), "median_cm": 100 * float(np.median(te)), "median_deg": float(np.median(re)),
            "within_5cm_5deg": float(np.mean(ok)), "refined": float(np.mean(refined)),
            "refined_wrong": int(bad.sum()),
            "refined_wrong_share": float(bad.sum() / max(1, refined.sum())),
            "median_query_ms": 1000 * float(np.median(seconds))}   # seconds_total: the user's from its features


def run_scene(root, work, *, budget: int = BUDGET, features_dir=None, log=print) -> list:
    """``features_dir``: where the features.h5 caches live (SCENE-skimage-orb.h5; default
    ``work/features``)."""
    # Both pipelines on one 7-Scenes folder: rows of _row per method.
    import sasse
    from sasse.datasets import load_7scenes
    from sasse.datasets.sevenscenes import depth_path
    from sasse.estimator import SASSE
    from sasse.features.descriptor import make_descriptor
    from sasse.features.extract import extract
    from sasse.features.hloc import most_landmarks_within, read_features, train_with_features
    from sasse.landmarks.build import landmark_pool, map_from_pool, rootsift
    from sasse.localizer import Localizer

    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    ds = load_7scenes(root)
    scene = ds.name
    train_idx = np.flatnonzero(ds.splits == "train")[::TRAIN_STEP]
    test_idx = np.flatnonzero(ds.splits == "test")[::TEST_STEP]
    features_dir = Path(work) / "features" if features_dir is None else Path(features_dir)
    features_dir.mkdir(parents=True, exist_ok=True)
    h5 = features_dir / f"{scene}-skimage-orb.h5"
    skimage_orb_h5(ds.root, _names(ds, train_idx) + _names(ds, test_idx), h5)
    Ptr, Pte = ds.poses[train_idx], ds.poses[test_idx]
    seqs = ds.sequences[train_idx]
    intr = ds.intrinsics
    rows = []

    # ---- the user's features: skimage ORB from features.h5, trained as `sasse train --features` does
    train = ds.subset(np.isin(np.arange(len(ds)), train_idx))
    path = work / f"{scene}-user.sasse"
    res = train_with_features(train, h5, path, landmarks="depth", budget=budget, sasse_params=SASSE_PARAMS, log=log)
    size, lm = res.file_bytes, res.landmarks
    loc = sasse.load(path)                                    # as a user loads it: the one query path
    P, refined, secs = [], [], []
    for f in read_features(h5, _names(ds, test_idx))[1]:
        r = loc.localize(sasse.Features(f.keypoints, f.descriptors, f.image_size))
        secs.append(r.seconds_total)
        P.append(r.pose)
        refined.append(r.refined)
    rows.append(_row(scene, "skimage ORB (features.h5), binary map", np.array(P), Pte, np.array(refined), size,
                     len(lm), secs))

    # ---- the project's own: vlad-rootsift + the map's RootSIFT, PQ
    desc = make_descriptor("vlad-rootsift", seed=0)
    train_paths = [ds.image_paths[i] for i in train_idx]
    locs = extract(train_paths, desc.local, n_jobs=1).descriptors
    desc.fit(locs)
    est2 = SASSE(**SASSE_PARAMS, random_state=0).fit(desc.aggregator.transform(locs), Ptr)
    loc = Localizer(est2, desc)
    rs = [rootsift(p) for p in train_paths]
    pool2 = landmark_pool(rs, Ptr, seqs, intr, source="depth", depths=[depth_path(p) for p in train_paths])
    path2 = work / f"{scene}-own.sasse"

    def save_own(lm2):
        loc.set_landmarks(lm2)
        loc.save(path2)
        return path2.stat().st_size

    lm2, size2 = most_landmarks_within(budget, lambda n: map_from_pool(pool2, len(train_idx), intr, n_landmarks=n)[0],
                                       save_own, 64, len(pool2[0]))
    log(f"{scene}: own map {len(lm2)} landmarks, {size2:,} bytes on disk")
    loc2 = sasse.load(path2)
    P, refined, secs = [], [], []
    for i in test_idx:
        r = loc2.localize(ds.image_paths[i])
        secs.append(r.seconds_total)
        P.append(r.pose)
        refined.append(r.refined)
    rows.append(_row(scene, "sasse's own (vlad-rootsift + rootsift-map PQ 16x6)", np.array(P), Pte,
                     np.array(refined), size2, len(lm2), secs))
    return rows


def user_feature_rows(roots, out, *, features_dir=None, log=print) -> list:
    rows = []
    for root in roots:
        rows += run_scene(root, Path(out) / "work", features_dir=features_dir, log=log)
    return rows


def write_results(rows, out) -> tuple:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    csv_path, json_path = out / "user_features.csv", out / "user_features.json"
    with open(csv_path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    json_path.write_text(json.dumps({"budget_bytes": BUDGET, "train_step": TRAIN_STEP, "test_step": TEST_STEP,
                                     "extractor": EXTRACTOR, "sasse": SASSE_PARAMS, "rows": rows}, indent=1))
    return csv_path, json_path


@register("user-features", "A map from the user's own local features",
          "skimage ORB from an hloc features.h5 against sasse's own features, same budget on disk")
def experiment_user_features(ctx, out) -> Section:
    """``ctx.dataset``'s scene (a 7-Scenes folder with depth): both pipelines."""
    from sasse.datasets.sevenscenes import depth_path

    sec = Section("A map from the user's own local features")
    ds = ctx.dataset
    why = None
    if ctx.quick:
        why = "a quick run (scikit-image's ORB takes seconds a frame)"
    elif ds is None or (ds.info or {}).get("layout") != "7scenes" or depth_path(ds.image_paths[0]) is None:
        why = "the dataset is not a 7-Scenes folder with depth images"
    else:
        try:
            import h5py  # noqa: F401
            import skimage  # noqa: F401
        except ImportError as e:
            why = f"{e.name} is not installed"
    if why:
        sec.text(f"Not run: {why}.")
        return sec
    rows = run_scene(ds.root, Path(out) / "work",
                     features_dir=None if ctx.cache_dir is None else ctx.cache_dir / "features")
    csv_path, _ = write_results(rows, out)
    sec.text(__doc__.split("\n\n", 1)[1])
    sec.table(rows)
    sec.csv(csv_path)
    return sec



#: The acceptance grid of :func:`choose_acceptance`: (min_inliers, ratio).
ACCEPTANCE_GRID = tuple((n, r) for n in (12, 20, 30, 50) for r in (0.95, 0.9, 0.8))


def _share(loc, feats, truth, options):
    P, refined = [], []
    for f in feats:
        r = loc.localize(f, options=options)
        P.append(r.pose)
        refined.append(r.refined)
    te, re = _errors(np.array(P), truth)
    refined = np.array(refined)
    bad = refined & ((te > 0.25) | (re > 5))
    return float(np.mean((te < 0.05) & (re < 5))), float(bad.sum() / max(1, refined.sum()))


def _options(min_inliers, ratio):
    import sasse

    o = sasse.LocalizerOptions()
    o.landmarks.min_inliers, o.landmarks.ratio = int(min_inliers), float(ratio)
    return o


def choose_acceptance(root, work, *, features_dir, budget: int = BUDGET, log=print) -> dict:
    """The user map's acceptance (min_inliers, ratio) chosen on validation only: a map
    from the first two training sequences' frames (every TRAIN_STEP-th) localizes the
    third's; the best share within 5 cm / 5 deg among the settings whose refined frames
    are at most 1 % more than 25 cm or 5 deg off (ties: the grid's order, the default
    first).  Then the full model of :func:`run_scene` (already written under ``work``) is
    queried on the test frames with it.  Returns the grid and the test row."""
    import sasse
    from sasse.datasets import load_7scenes
    from sasse.features.hloc import read_features, train_with_features

    work = Path(work)
    ds = load_7scenes(root)
    h5 = Path(features_dir) / f"{ds.name}-skimage-orb.h5"
    tr = np.flatnonzero(ds.splits == "train")[::TRAIN_STEP]
    seqs = np.unique(ds.sequences[tr])
    fit, val = tr[np.isin(ds.sequences[tr], seqs[:-1])], tr[ds.sequences[tr] == seqs[-1]]
    path = work / f"{ds.name}-user-validation.sasse"
    train_with_features(ds.subset(np.isin(np.arange(len(ds)), fit)), h5, path, landmarks="depth", budget=budget,
                        sasse_params=SASSE_PARAMS, log=log)
    loc = sasse.load(path)

    def features(idx):
        return [sasse.Features(f.keypoints, f.descriptors, f.image_size) for f in read_features(h5, _names(ds, idx))[1]]

    vf = features(val)
    grid = []
    for n, r in ACCEPTANCE_GRID:
        share, wrong = _share(loc, vf, ds.poses[val], _options(n, r))
        grid.append({"scene": ds.name, "min_inliers": n, "ratio": r, "validation_within_5cm_5deg": share,
                     "validation_refined_wrong_share": wrong})
        log(f"{ds.name} validation: min_inliers {n}, ratio {r}: {share:.3f} within, {wrong:.3f} refined wrong")
    ok = [g for g in grid if g["validation_refined_wrong_share"] <= 0.01] or grid
    best = max(ok, key=lambda g: g["validation_within_5cm_5deg"])        # max keeps the first of ties
    te = np.flatnonzero(ds.splits == "test")[::TEST_STEP]
    full = sasse.load(work / f"{ds.name}-user.sasse")
    P, refined, secs = [], [], []
    for f in features(te):
        res = full.localize(f, options=_options(best["min_inliers"], best["ratio"]))
        P.append(res.pose)
        refined.append(res.refined)
        secs.append(res.seconds_total)
    row = _row(ds.name, f"skimage ORB, binary map, min_inliers {best['min_inliers']} ratio {best['ratio']} "
               f"(chosen on validation)", np.array(P), ds.poses[te], np.array(refined),
               (work / f"{ds.name}-user.sasse").stat().st_size, len(full.landmarks), secs)
    return {"grid": grid, "chosen": best, "test": row}
