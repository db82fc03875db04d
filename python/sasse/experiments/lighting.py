"""``sasse experiment lighting DATASET``: the landmark map's share under other light and optics.

A model with a depth landmark map is trained on the native training frames, with one
feature extraction per frame (RootSIFT at the map's contrast threshold, the
``rootsift-map`` row) feeding both the VLAD descriptor of the SASSE prior and the map;
then query frames are localized under photometric variants
(:mod:`sasse.datasets.variants`, written as a copy of the dataset's frames and read back
like the native ones): the share within 5 cm / 5 deg against the native share, the
SASSE prior's medians, and the share of the frames reported refined that are more than
25 cm or 5 deg off.  Each run compares contrast normalisations of the grey image before
detection (``LocalFeatures(contrast=...)``, :func:`sasse.features.local.normalize_contrast`).

Two splits: ``validation`` (the last 20 % of the last training sequence, a gap of
:data:`GAP` frames before it left out, under :data:`VALIDATION_VARIANTS`), where the
setting is chosen, and ``test`` (the test sequences, :data:`TEST_VARIANTS`, parameters
other than validation's), reported once for the chosen setting against none.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from sasse.experiments.refine import _write_csv as write_rows
from sasse.experiments.registry import Section, register

__all__ = ["VALIDATION_VARIANTS", "TEST_VARIANTS", "CANDIDATES", "CHOSEN", "carve_validation", "extract",
           "lighting_rows"]

#: Variants that choose the setting (validation frames) and those that test it.
VALIDATION_VARIANTS = ("native", "dusk:0.4,1.3", "blur:1.2", "jpeg:40", "gamma:0.7", "gamma:1.4")
TEST_VARIANTS = ("native", "dusk:0.3,1.4", "blur:1.5", "jpeg:30", "gamma:0.6", "gamma:1.6")
#: Contrast normalisations compared on validation, and the one chosen there.
CANDIDATES = ("none", "std", "clahe")
CHOSEN = "clahe"
#: Frames left out between the fitting frames and the validation block.
GAP = 10
#: A refined frame more than this far off counts as a confident wrong pose (metres, deg).
WRONG_M, WRONG_DEG = 0.25, 5.0


def carve_validation(sequences, fraction: float = 0.2, gap: int = GAP):
    """(fit indices, validation indices) of training frames in dataset order: the last
    ``fraction`` of the last sequence, and ``gap`` frames before it in neither."""
    seq = np.asarray(sequences)
    last = np.flatnonzero(seq == list(dict.fromkeys(seq.tolist()))[-1])
    k = max(1, int(round(fraction * len(last))))
    val = last[-k:]
    drop = set(last[max(0, len(last) - k - gap):len(last) - k].tolist()) | set(val.tolist())
    fit = np.array([i for i in range(len(seq)) if i not in drop], int)
    if fit.size == 0 or val.size == 0:
        raise ValueError(f"cannot carve a validation split from {len(seq)} training frames")
    return fit, val


def extract(paths, contrast: str, max_features: int = 1000, cache=None):
    """RootSIFT of the map's setting (``rootsift-map``: SIFT contrast threshold 0.01, the
    strongest ``max_features``) after :func:`normalize_contrast` of the grey image:
    ``(list of (keypoints (n, 2), descriptors (n, 128)), seconds per frame, seconds of
    the normalisation per frame)``; cached in the ``cache`` .npz when given."""
    import cv2

    from sasse.features.local import load_gray, normalize_contrast
    from sasse.landmarks.build import CONTRAST_THRESHOLD

    if cache is not None and Path(cache).is_file():
        with np.load(cache, allow_pickle=False) as z:
            s, kp, d = z["starts"], z["kp"], z["desc"]
            return [(kp[a:b].copy(), d[a:b].copy()) for a, b in zip(s[:-1], s[1:])], z["seconds"], z["seconds_norm"]
    sift = cv2.SIFT_create(nfeatures=int(max_features), contrastThreshold=CONTRAST_THRESHOLD)
    feats, secs, norm = [], [], []
    for p in paths:
        gray = load_gray(p)
        t0 = time.perf_counter()
        g = normalize_contrast(gray, contrast)
        t1 = time.perf_counter()
        kps, desc = sift.detectAndCompute(g, None)
        if desc is None or not kps:
            kp, desc = np.zeros((0, 2)), np.zeros((0, 128), np.float32)
        else:
            kp = np.array([k.pt for k in kps[:max_features]], np.float64)
            desc = desc[:max_features] / np.maximum(desc[:max_features].sum(1, keepdims=True), 1e-12)
            desc = np.sqrt(desc).astype(np.float32)
        feats.append((kp, desc))
        secs.append(time.perf_counter() - t0)
        norm.append(t1 - t0)
    if cache is not None:
        Path(cache).parent.mkdir(parents=True, exist_ok=True)
        starts = np.cumsum([0] + [len(k) for k, _ in feats])
        np.savez(cache, kp=np.concatenate([k for k, _ in feats]), desc=np.concatenate([d for _, d in feats]),
                 starts=starts, seconds=np.array(secs), seconds_norm=np.array(norm))
    return feats, np.array(secs), np.array(norm)


#: The local-feature kind of each contrast mode that has a row of its own (the one
#: query path extracts by kind); other modes are queried through the low-level pieces.
KIND_OF_CONTRAST = {"none": "rootsift-map", "clahe": "rootsift-map-clahe"}


def _fit(train, feats, contrast: str, seed=0):
    """A :class:`sasse.Localizer` (SASSE prior, VLAD, depth landmark map) from one
    extraction of the training frames."""
    from sasse.datasets.sevenscenes import depth_path
    from sasse.estimator import MIN_PART_SAMPLES, RECOMMENDED, SASSE, PartTooSmallError
    from sasse.features.descriptor import ImageDescriptor
    from sasse.features.local import LocalFeatures
    from sasse.features.vlad import VLAD
    from sasse.landmarks.build import build_map
    from sasse.localizer import Localizer

    vlad = VLAD(n_clusters=8, random_state=seed).fit([d for _, d in feats])
    X = np.stack([vlad.encode(d) for _, d in feats]).astype(np.float64)
    params = {**RECOMMENDED, "n_clusters": max(1, min(RECOMMENDED["n_clusters"], len(X) // MIN_PART_SAMPLES))}
    try:
        est = SASSE(**params, random_state=seed).fit(X, train.poses)
    except PartTooSmallError:
        est = SASSE(**{**params, "n_clusters": 1}, random_state=seed).fit(X, train.poses)
    depths = [depth_path(p) for p in train.image_paths]
    data, _ = build_map(list(train.image_paths), train.poses, train.sequences, dict(train.intrinsics),
                        source="depth", depths=depths, features=feats, seed=seed)
    kind = KIND_OF_CONTRAST.get(contrast, "rootsift-map")
    data.feature = kind
    loc = Localizer(est, ImageDescriptor(LocalFeatures(kind, 1000, contrast=contrast), vlad))
    loc.set_landmarks(data)
    return loc


def _query(loc, contrast, paths, feats):
    """(priors, poses, refined, seconds per query) of query frames: through the one
    query path ``Localizer.localize(image)`` when the contrast mode has a kind of its
    own, else the VLAD prior and ``LandmarkMap.localize`` on the given features."""
    from sasse._core.landmarks import LandmarkQueryOptions

    prior, pose, refined, secs = [], [], [], []
    if contrast in KIND_OF_CONTRAST:
        for p in paths:
            r = loc.localize(str(p))
            prior.append(np.asarray(r.prior, float))
            pose.append(np.asarray(r.pose, float))
            refined.append(bool(r.refined))
            secs.append(r.seconds_total)
        return np.array(prior), np.array(pose), np.array(refined), np.array(secs)
    data = loc.landmarks
    lm, K = data.core(), data.K
    vlad = loc.descriptor.aggregator
    opt = LandmarkQueryOptions()
    opt.image_width, opt.image_height = int(data.intrinsics["width"]), int(data.intrinsics["height"])
    for kp, desc in feats:
        p = np.asarray(loc.core.predict(vlad.encode(desc).astype(np.float32)), float)
        r = lm.localize(kp, desc, K, p, opt)
        prior.append(p)
        pose.append(np.asarray(r.pose, float))
        refined.append(bool(r.refined))
        secs.append(float("nan"))
    return np.array(prior), np.array(pose), np.array(refined), np.array(secs)


def _row(scene, split, contrast, variant, truth, prior, pose, refined, feats, secs, norm):
    from sasse.pose import rotation_error_deg, translation_error

    te, re = translation_error(pose[:, 4:], truth[:, 4:]), rotation_error_deg(pose[:, :4], truth[:, :4])
    pt, pr = translation_error(prior[:, 4:], truth[:, 4:]), rotation_error_deg(prior[:, :4], truth[:, :4])
    wrong = refined & ((te > WRONG_M) | (re > WRONG_DEG))
    return {"scene": scene, "split": split, "contrast": contrast, "variant": variant, "frames": len(truth),
            "within_5cm_5deg": float(np.mean((te < 0.05) & (re < 5))),
            "median_cm": 100 * float(np.median(te)), "median_deg": float(np.median(re)),
            "prior_median_m": float(np.median(pt)), "prior_median_deg": float(np.median(pr)),
            "refined": float(np.mean(refined)),
            "wrong_of_refined": float(wrong.sum() / max(1, refined.sum())),
            "median_keypoints": float(np.median([len(k) for k, _ in feats])),
            "ms_features": 1e3 * float(np.median(secs)), "ms_normalize": 1e3 * float(np.median(norm))}


def lighting_rows(root, split: str, *, contrasts=CANDIDATES, variants=None, map_step: int = 2, n_query=None,
                  work=None, log=print):
    """Rows (one per contrast x variant) of one scene (a 7-Scenes folder with depth).
    ``split`` 'validation' or 'test'; the model uses every ``map_step``-th fitting frame
    (SASSE and map alike), the queries ``n_query`` evenly spaced frames (all: None);
    ``work`` holds the variant copies and the feature caches."""
    from sasse.datasets import load_dataset
    from sasse.datasets.variants import write_variant

    if split not in ("validation", "test"):
        raise ValueError(f"split must be 'validation' or 'test', got {split!r}")
    root = Path(root)
    variants = variants or (VALIDATION_VARIANTS if split == "validation" else TEST_VARIANTS)
    work = Path(work) if work is not None else root.parent / "lighting-work"
    ds = load_dataset(root)
    train = ds.split("train")
    if split == "validation":
        fit, val = carve_validation(train.sequences)
        fit_ds, query = train.subset(fit), train.subset(val)
    else:
        fit_ds, query = train, ds.split("test")
    fit_ds = fit_ds.subset(np.arange(0, len(fit_ds), map_step))
    if n_query is not None and n_query < len(query):
        query = query.subset(np.unique(np.linspace(0, len(query) - 1, n_query).round().astype(int)))
    scene = root.name
    tag = f"{scene}-{split}-{map_step}-{len(query)}"
    rows = []
    for contrast in contrasts:
        log(f"lighting: {scene} {split}: contrast {contrast}, {len(fit_ds)} training frames")
        tr, _, _ = extract(fit_ds.image_paths, contrast, cache=work / "cache" / f"{tag}-train-{contrast}.npz")
        loc = _fit(fit_ds, tr, contrast)
        for v in variants:
            vdir = work / "variants" / scene / v.replace(":", "_").replace(",", "_")
            paths = [vdir / Path(p).resolve().relative_to(root.resolve()) for p in query.image_paths]
            if not all(p.is_file() for p in paths):
                write_variant(root, vdir, v, query.image_paths, seed=0, overwrite=True)
            feats, secs, norm = extract(paths, contrast, cache=work / "cache" / f"{tag}-{v}-{contrast}.npz")
            prior, pose, refined, total = _query(loc, contrast, paths, feats)
            rows.append(_row(scene, split, contrast, v, query.poses, prior, pose, refined, feats, secs, norm))
            rows[-1]["ms_query"] = 1e3 * float(np.median(total))
            r = rows[-1]
            log(f"  {v}: {r['within_5cm_5deg']:.1%} within 5 cm / 5 deg, prior {r['prior_median_m']:.2f} m / "
                f"{r['prior_median_deg']:.1f} deg, wrong of refined {r['wrong_of_refined']:.1%}, "
                f"{r['median_keypoints']:.0f} keypoints")
    return rows


def pivot_markdown(rows) -> str:
    """Markdown: one line per (scene, contrast), one column per variant: the share within
    5 cm / 5 deg (and its ratio to the native share), then the prior's medians and the
    share of refined frames > 25 cm or 5 deg off, and the median keypoints."""
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    keys = list(dict.fromkeys((r["scene"], r["contrast"]) for r in rows))
    by = {(r["scene"], r["contrast"], r["variant"]): r for r in rows}
    head = "| scene | contrast | " + " | ".join(variants) + " | worst ratio | refined > 25 cm or 5° (max) |"
    out = [head, "|---|---|" + "---:|" * (len(variants) + 2)]
    for sc, c in keys:
        nat = by.get((sc, c, "native"))
        cells, ratios, wrong = [], [], []
        for v in variants:
            r = by.get((sc, c, v))
            if r is None:
                cells.append("-")
                continue
            ratio = r["within_5cm_5deg"] / nat["within_5cm_5deg"] if nat and nat["within_5cm_5deg"] else float("nan")
            if v != "native":
                ratios.append(ratio)
            wrong.append(r["wrong_of_refined"])
            cells.append(f"{r['within_5cm_5deg']:.1%}" + ("" if v == "native" else f" ({ratio:.2f}x)"))
        out.append(f"| {sc} | {c} | " + " | ".join(cells) + f" | {min(ratios):.2f}x | {max(wrong):.1%} |")
    out += ["", "| scene | contrast | " + " | ".join(variants) + " |", "|---|---|" + "---|" * len(variants)]
    for sc, c in keys:
        cells = []
        for v in variants:
            r = by.get((sc, c, v))
            cells.append("-" if r is None else f"{r['prior_median_m']:.2f} m / {r['prior_median_deg']:.1f}°, "
                                               f"{r['median_keypoints']:.0f} kp")
        out.append(f"| {sc} | {c} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


@register("lighting", "Any light", "the landmark map's share under dusk, blur, JPEG and gamma query variants")
def lighting(ctx, out) -> Section:
    """The landmark map's share under dusk, blur, JPEG and gamma query variants."""
    from sasse.datasets.sevenscenes import depth_path

    sec = Section("Any light")
    ds = ctx.dataset
    if not ds.intrinsics or not len(ds) or depth_path(ds.image_paths[0]) is None:
        sec.text(f"Not run: {ds.name} has no 7-Scenes frames with depth and camera intrinsics (the map needs both).")
        sec.data.update(rows=[])
        return sec
    kw = dict(map_step=6, n_query=10) if ctx.quick else {}
    rows = lighting_rows(Path(ds.root), "test", contrasts=("none", CHOSEN), work=Path(out) / "work", log=ctx.log,
                         **kw)
    sec.text(f"{ds.name}: one extraction per frame feeds the VLAD prior and the depth landmark map; contrast "
             f"normalisation `{CHOSEN}` (chosen on validation variants) against none.  Test variants: "
             f"{', '.join(TEST_VARIANTS[1:])}.")
    sec.text(pivot_markdown(rows))
    write_rows(Path(out) / "lighting.csv", rows)
    sec.csv(Path(out) / "lighting.csv")
    sec.data.update(rows=rows)
    return sec


def main(argv=None):
    """``python -m sasse.experiments.lighting SPLIT OUT.json ROOT...``: the rows of each scene."""
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("split", choices=("validation", "test", "markdown"))
    ap.add_argument("out")
    ap.add_argument("roots", nargs="+")
    ap.add_argument("--contrasts", default=",".join(CANDIDATES))
    ap.add_argument("--map-step", type=int, default=2)
    ap.add_argument("--n-query", type=int, default=None)
    ap.add_argument("--work", default=None)
    a = ap.parse_args(argv)
    import cv2

    cv2.setNumThreads(1)
    if a.split == "markdown":          # lighting markdown OUT.md ROWS.json...
        rows = [r for f in a.roots for r in json.loads(Path(f).read_text())]
        Path(a.out).write_text(pivot_markdown(rows))
        return 0
    rows = []
    for r in a.roots:
        rows += lighting_rows(r, a.split, contrasts=tuple(a.contrasts.split(",")), map_step=a.map_step,
                              n_query=a.n_query, work=a.work)
        Path(a.out).write_text(json.dumps(rows, indent=1))
        write_rows(Path(a.out).with_suffix(".csv"), rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
