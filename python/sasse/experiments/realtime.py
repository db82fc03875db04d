"""The refined query in real time: per-stage latency and an accuracy-latency frontier.

``python -m sasse.experiments.realtime DATA [DATA ...] --out bench/results/realtime``
(or ``sasse experiment realtime`` on one scene).  One configuration is a local feature
(the map's RootSIFT at full, 1/2, 1/3 or 1/4 scale and with several caps; OpenCV ORB, its bits
unpacked to floats, through the same PQ path), a map layout (landmark count, PQ m x
bits) and a candidate mode (``prior``: the landmarks visible from the SASSE prior,
then all of them when that falls back; ``all``: every landmark).  One extraction per
query feeds both the global descriptor (VLAD, K = 8, fitted on the fit frames' features)
and the matcher.

Held-out discipline.  Validation frames are carved from the training sequences: the
last ``VAL_FRACTION`` of the last training sequence, with ``GAP`` frames before it left
out of the fit.  The map (depth back-projection, coverage selection), the VLAD codebook
and SASSE (RECOMMENDED) are fitted on the fit frames only, every ``--stride``-th one.
The preset rule is fixed before any result is read (:func:`choose_preset`): the most
accurate configuration (share within 5 cm / 5 deg, then median error) whose median query
is <= ``BUDGET_MS`` on the first scene's validation frames.  The test split is read
only with ``--test`` (the final report, for the preset and the default).

Timing: one core (``cv2.setNumThreads(1)``, one BLAS thread), a decoded grayscale array
to the pose (decoding apart), per stage in CPU seconds of the calling thread
(``time.thread_time``; on a shared machine wall time adds what other processes take):
features, descriptor (VLAD), prior (regression), matching and RANSAC (the C++ query's
own stage times, wall clock, inside one call).  Configurations are timed interleaved
frame by frame, in an order reversed on every other frame (balanced).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["FEATURES", "LAYOUTS", "MODES", "DEFAULT", "BUDGET_MS", "extract", "carve_validation",
           "choose_preset", "main"]

#: Query budget of the real-time preset (ms, one core, median over validation frames).
BUDGET_MS = 20.0
VAL_FRACTION = 0.2
GAP = 10
#: name -> (kind, max_features, downscale, ORB FAST threshold).  "rootsift" is the map's
#: RootSIFT (SIFT at the map's contrast threshold, L1 + sqrt); "orb": OpenCV ORB, 256 bits
#: as {0, 1} floats (OpenCV's FAST threshold is 20; the rendered scenes' frames give about
#: 220 keypoints at 20, hence the lower thresholds).
FEATURES = {
    "rootsift-1000": ("rootsift", 1000, 1, None),
    "rootsift-500": ("rootsift", 500, 1, None),
    "rootsift-1000-half": ("rootsift", 1000, 2, None),
    "rootsift-500-half": ("rootsift", 500, 2, None),
    "rootsift-1000-third": ("rootsift", 1000, 3, None),
    "rootsift-1000-quarter": ("rootsift", 1000, 4, None),
    "orb-1000": ("orb", 1000, 1, 20),
    "orb-500": ("orb", 500, 1, 20),
    "orb-1000-t5": ("orb", 1000, 1, 5),
    "orb-600-t5": ("orb", 600, 1, 5),
    "orb-1000-t10": ("orb", 1000, 1, 10),
}
#: name -> (landmarks, PQ m, PQ bits).
LAYOUTS = {"2000-16x6": (2000, 16, 6), "1000-16x6": (1000, 16, 6)}
MODES = ("prior", "all")
#: The default query: the map's RootSIFT, 1000 features, 2,000 landmarks PQ 16 x 6, prior then all.
DEFAULT = ("rootsift-1000", "2000-16x6", "prior")


def _one_core():
    import cv2

    cv2.setNumThreads(1)
    for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(v, "1")
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except ImportError:                  # pragma: no cover - threadpoolctl comes with scikit-learn
        pass


_DETECTORS: dict = {}


def extract(gray, feature: str):
    """``(keypoints (n, 2) float64 full-resolution pixels, descriptors (n, D) float32)``
    of a grayscale uint8 image for a :data:`FEATURES` name.  Reduced scale s: the image is
    shrunk by s (area averaging) and the keypoints mapped back, u = s (u' + 0.5) - 0.5."""
    import cv2

    from sasse.landmarks.build import CONTRAST_THRESHOLD

    kind, cap, down, fast = FEATURES[feature]
    if feature not in _DETECTORS:
        _DETECTORS[feature] = (cv2.SIFT_create(nfeatures=cap, contrastThreshold=CONTRAST_THRESHOLD)
                               if kind == "rootsift" else cv2.ORB_create(nfeatures=cap, fastThreshold=fast))
    det = _DETECTORS[feature]
    img = gray if down == 1 else cv2.resize(gray, (gray.shape[1] // down, gray.shape[0] // down),
                                            interpolation=cv2.INTER_AREA)
    kps, desc = det.detectAndCompute(img, None)
    dim = 128 if kind == "rootsift" else 256
    if desc is None or not kps:
        return np.zeros((0, 2)), np.zeros((0, dim), np.float32)
    kps, desc = kps[:cap], desc[:cap]
    if kind == "rootsift":
        desc = desc / np.maximum(desc.sum(1, keepdims=True), 1e-12)
        desc = np.sqrt(desc).astype(np.float32)
    else:
        desc = np.unpackbits(desc, axis=1).astype(np.float32)
    kp = np.array([k.pt for k in kps], np.float64)
    if down != 1:
        kp = down * (kp + 0.5) - 0.5
    return kp, np.ascontiguousarray(desc)


def carve_validation(sequences, fraction: float = VAL_FRACTION, gap: int = GAP):
    """(fit rows, validation rows) of training frames in acquisition order: the last
    ``fraction`` of the last sequence is validation, the ``gap`` frames before it are in
    neither (near-duplicates of validation frames stay out of the map)."""
    seq = np.asarray(sequences)
    last = list(dict.fromkeys(seq.tolist()))[-1]
    idx = np.flatnonzero(seq == last)
    k = max(1, int(round(fraction * len(idx))))
    val = idx[-k:]
    dropped = idx[max(0, len(idx) - k - gap):len(idx) - k]
    fit = np.setdiff1d(np.arange(len(seq)), np.concatenate([val, dropped]))
    if fit.size == 0:
        raise ValueError(f"cannot carve a validation split from {len(seq)} training frames")
    return fit, val


def choose_preset(rows, budget_ms: float = BUDGET_MS):
    """The rule fixed before reading results: among rows with ``total_ms`` <= budget,
    the highest ``within_5cm_5deg``, then the lower ``median_m``; None when none fits."""
    ok = [r for r in rows if r["total_ms"] <= budget_ms]
    if not ok:
        return None
    return min(ok, key=lambda r: (-r["within_5cm_5deg"], r["median_m"], r["total_ms"]))


def _gray(path):
    from sasse.features.local import load_gray

    return load_gray(path)


class _Scene:
    """The fitted pieces of one scene for every feature: map per layout, VLAD, SASSE."""

    def __init__(self, root, stride: int, features, layouts, cache: Path, log):
        from sasse.datasets.sevenscenes import depth_path, load_7scenes

        self.ds = load_7scenes(root)
        self.name = Path(root).name
        tr = self.ds.split("train")
        self.train, self.test = tr, self.ds.split("test")
        fit, self.val = carve_validation(tr.sequences)
        self.fit = fit[::stride]
        self.intr = dict(tr.intrinsics)
        self.K = np.array([[self.intr["fx"], 0, self.intr["cx"]], [0, self.intr["fy"], self.intr["cy"]], [0, 0, 1]])
        self.size = (int(self.intr["width"]), int(self.intr["height"]))
        self.depths = [depth_path(tr.image_paths[i]) for i in self.fit]
        self.parts = {}
        for f in features:
            feats = self._fit_features(f, cache, log)
            self.parts[f] = self._fit(f, feats, layouts, log)

    def _fit_features(self, f, cache: Path, log):
        file = cache / f"{self.name}-{f}-fit{len(self.fit)}.npz"
        if file.is_file():
            z = np.load(file, allow_pickle=True)
            return list(zip(z["kp"], z["desc"]))
        t0 = time.perf_counter()
        feats = [extract(_gray(self.train.image_paths[i]), f) for i in self.fit]
        cache.mkdir(parents=True, exist_ok=True)
        kp = np.empty(len(feats), object)
        de = np.empty(len(feats), object)
        for i, (a, b) in enumerate(feats):
            kp[i], de[i] = a, b
        np.savez(file, kp=kp, desc=de)
        log(f"{self.name} {f}: {len(feats)} fit frames extracted in {time.perf_counter() - t0:.0f} s")
        return feats

    def _fit(self, f, feats, layouts, log):
        from sasse.estimator import RECOMMENDED, SASSE
        from sasse.features.vlad import VLAD
        from sasse.landmarks.build import landmark_pool, map_from_pool

        poses = self.train.poses[self.fit]
        seqs = self.train.sequences[self.fit]
        pool = landmark_pool(feats, poses, seqs, self.intr, source="depth", depths=self.depths)
        maps = {}
        for name, (n, m, bits) in layouts.items():
            data, _ = map_from_pool(pool, len(poses), self.intr, n_landmarks=n, pq_m=m, pq_bits=bits,
                                    max_features=FEATURES[f][1])
            maps[name] = (data.core(), data.storage_bytes()["total"])
        vlad = VLAD(n_clusters=8, random_state=0).fit([d for _, d in feats])
        X = np.ascontiguousarray(vlad.transform([d for _, d in feats]), np.float32)
        core = SASSE(**RECOMMENDED, random_state=0).fit(X, poses).core_model("float16")
        log(f"{self.name} {f}: pool {len(pool[0])}, maps {', '.join(maps)}, SASSE on d = {X.shape[1]}")
        return {"maps": maps, "vlad": vlad, "core": core}


def _query(scene, f, layout, mode, gray, ordered: bool):
    """One refined query from a decoded grayscale frame: (pose, refined, stage ms dict)."""
    part = scene.parts[f]
    lm = part["maps"][layout][0]
    c0 = time.thread_time()
    kp, desc = extract(gray, f)
    c1 = time.thread_time()
    x = np.ascontiguousarray(part["vlad"].transform([desc]), np.float32)[0]
    c2 = time.thread_time()
    prior = part["core"].predict(x)
    c3 = time.thread_time()
    r = lm.localize(kp, desc, scene.K, prior, query_options(scene, mode, ordered))
    c4 = time.thread_time()
    ms = {"features": 1e3 * (c1 - c0), "descriptor": 1e3 * (c2 - c1), "prior": 1e3 * (c3 - c2),
          "matching_wall": 1e3 * r.seconds_matching, "ransac_wall": 1e3 * r.seconds_ransac,
          "refine": 1e3 * (c4 - c3), "total": 1e3 * (c4 - c0), "keypoints": len(kp)}
    return np.asarray(r.pose), bool(r.refined), ms


def query_options(scene, mode: str, ordered: bool):
    """The C++ LandmarkQueryOptions of a candidate mode (``prior``: restricted, then all
    on a fall-back; ``all``), the C++ defaults otherwise."""
    from sasse._core import landmarks as lmk

    return lmk.LandmarkQueryOptions(restrict_to_prior=mode == "prior", retry_all=True, image_width=scene.size[0],
                                    image_height=scene.size[1], ransac=lmk.RansacOptions(ordered_sampling=ordered))


def _errors(P, truth):
    from sasse.pose import rotation_error_deg, translation_error

    return translation_error(P[:, 4:], truth[:, 4:]), rotation_error_deg(P[:, :4], truth[:, :4])


def run(scene, configs, frames, truth, *, ordered: bool, repeats: int = 1):
    """Rows (one per configuration) over ``frames`` (image paths), timed interleaved in
    a balanced order (reversed on every other frame)."""
    grays = [_gray(p) for p in frames]
    poses = {c: [] for c in configs}
    refined = {c: [] for c in configs}
    stages = {c: [] for c in configs}
    for i, g in enumerate(grays):
        order = list(configs) if i % 2 == 0 else list(reversed(configs))
        for c in order:
            best = None
            for _ in range(repeats):
                p, ok, ms = _query(scene, *c, g, ordered)
                best = ms if best is None or ms["total"] < best["total"] else best
            poses[c].append(p)
            refined[c].append(ok)
            stages[c].append(best)
    rows = []
    for c in configs:
        te, re = _errors(np.array(poses[c]), truth)
        st = stages[c]
        row = {"scene": scene.name, "features": c[0], "layout": c[1], "mode": c[2], "ordered_sampling": ordered,
               "map_bytes": scene.parts[c[0]]["maps"][c[1]][1], "frames": len(frames),
               "within_5cm_5deg": float(np.mean((te < 0.05) & (re < 5.0))),
               "median_m": float(np.median(te)), "median_deg": float(np.median(re)),
               "refined": float(np.mean(refined[c])),
               "refined_wrong": int(np.sum(np.array(refined[c]) & ((te > 0.25) | (re > 5.0))))}
        for k in ("features", "descriptor", "prior", "matching_wall", "ransac_wall", "refine", "total", "keypoints"):
            row[f"{k}_ms" if k != "keypoints" else k] = float(np.median([s[k] for s in st]))
        rows.append(row)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sasse.experiments.realtime", description=__doc__.split("\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("data", nargs="+", help="7-Scenes scene folders (the first chooses the preset)")
    ap.add_argument("--out", default="bench/results/realtime", help="folder for the JSON and CSV")
    ap.add_argument("--cache", default="/tmp/sasse-realtime-cache", help="feature cache of the fit frames")
    ap.add_argument("--stride", type=int, default=2, help="every stride-th fit frame builds the map and SASSE")
    ap.add_argument("--val", type=int, default=20, help="validation frames (evenly spaced)")
    ap.add_argument("--features", default=",".join(FEATURES), help="comma-separated FEATURES names")
    ap.add_argument("--layouts", default=",".join(LAYOUTS), help="comma-separated LAYOUTS names")
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("--ordered", choices=("on", "off", "both"), default="on", help="PROSAC sampling")
    ap.add_argument("--test", type=int, default=0, help="test frames for the preset and the default (0: none)")
    ap.add_argument("--preset", default=None, help="features,layout,mode of the preset (else chosen on validation)")
    args = ap.parse_args(argv)
    _one_core()
    feats = args.features.split(",")
    layouts = {k: LAYOUTS[k] for k in args.layouts.split(",")}
    configs = [(f, l, m) for f in feats for l in layouts for m in args.modes.split(",")]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    result = {"command": "python -m sasse.experiments.realtime " + " ".join(argv if argv is not None else sys.argv[1:]),
              "budget_ms": BUDGET_MS, "scenes": {}, "rows": []}
    preset = tuple(args.preset.split(",")) if args.preset else None
    orders = {"on": [True], "off": [False], "both": [True, False]}[args.ordered]
    for si, root in enumerate(args.data):
        scene = _Scene(root, args.stride, sorted(set(feats) | ({DEFAULT[0]} if args.test else set())), layouts,
                       Path(args.cache), log)
        vi = scene.val[np.unique(np.linspace(0, len(scene.val) - 1, min(args.val, len(scene.val))).round().astype(int))]
        frames = [scene.train.image_paths[i] for i in vi]
        truth = scene.train.poses[vi]
        rows = []
        for o in orders:
            rows += run(scene, configs, frames, truth, ordered=o)
        for r in rows:
            r["split"] = "validation"
            log(json.dumps(r))
        result["rows"] += rows
        result["scenes"][scene.name] = {"fit_frames": len(scene.fit), "validation_frames": len(frames)}
        if si == 0 and preset is None:
            best = choose_preset([r for r in rows if r["ordered_sampling"] == orders[0]])
            preset = None if best is None else (best["features"], best["layout"], best["mode"])
            result["preset"] = preset
            log(f"preset: {preset}")
        if args.test and preset is not None:
            ti = np.unique(np.linspace(0, len(scene.test) - 1, min(args.test, len(scene.test))).round().astype(int))
            pair = [DEFAULT, preset] if preset != DEFAULT else [DEFAULT]
            trows = run(scene, pair, [scene.test.image_paths[i] for i in ti], scene.test.poses[ti], ordered=orders[0])
            for r in trows:
                r["split"] = "test"
                log(json.dumps(r))
            result["rows"] += trows
    tag = "-".join(Path(d).name for d in args.data)
    (out / f"realtime-{tag}.json").write_text(json.dumps(result, indent=1))
    import csv

    with open(out / f"realtime-{tag}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(result["rows"][0]))
        w.writeheader()
        w.writerows(result["rows"])
    log(f"wrote {out / f'realtime-{tag}.json'}")
    return 0


def _register():
    from sasse.experiments.registry import Section, register

    @register("realtime", "The refined query in real time",
              "features x map layout x candidate mode: per-stage latency on one core against the share within 5 cm")
    def experiment_realtime(ctx, out) -> Section:
        """:func:`main` on the experiment's scene (a 7-Scenes folder with depth PNGs)."""
        root = None if getattr(ctx, "_fixed", None) else Path(ctx.dataset.root)
        if root is None or not (root / "TrainSplit.txt").is_file():
            sec = Section("The refined query in real time")
            sec.text("Not run: the study times the refined query from images and builds maps from depth; it "
                     "needs a 7-Scenes scene folder with depth PNGs, and this context has none.")
            sec.data.update(rows=[], skipped="no 7-Scenes images")
            return sec
        argv = [str(root), "--out", str(out), "--val", "10" if ctx.quick else "20",
                "--cache", str((ctx.cache_dir or Path(out)) / "realtime")]
        main(argv)
        rows = json.loads((Path(out) / f"realtime-{root.name}.json").read_text())["rows"]
        sec = Section("The refined query in real time")
        sec.text(__doc__.split("\n\n")[1])
        sec.table(rows, [("features", "features", "{}"), ("layout", "layout", "{}"), ("mode", "mode", "{}"),
                         ("within_5cm_5deg", "5 cm / 5°", "{:.2f}"), ("median_m", "median m", "{:.4f}"),
                         ("total_ms", "query ms", "{:.1f}"), ("features_ms", "features ms", "{:.1f}"),
                         ("refine_ms", "refine ms", "{:.1f}")])
        sec.csv(Path(out) / f"realtime-{root.name}.csv")
        return sec

    return experiment_realtime


if __name__ != "__main__":       # run as a script, the package import has registered it already
    _register()


if __name__ == "__main__":
    sys.exit(main())
