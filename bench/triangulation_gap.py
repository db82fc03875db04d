"""Landmarks from depth against landmarks triangulated from the training poses, at one
byte budget, on a 7-Scenes-layout scene with depth (the built-in renders).

    python bench/triangulation_gap.py DATASET CACHE [--split validation|test]
        [--baseline-rev REV] [--budget 238340] [--layouts 16x4 16x6 32x6] [--out rows.json]

Features: RootSIFT of every frame (``sasse.landmarks.build.rootsift``, 1,000), computed
once into ``CACHE/feats_<name>.npz``.  ``--split validation`` maps the fit frames of
the one validation rule (``sasse.selection.validation_split``: of three training
sequences, the middle one held out whole) and scores its frames; ``test`` maps every
training frame and scores the test split.  Every frame is localized over all landmarks
(no prior; a frame not refined counts as a failure).  ``--baseline-rev`` adds the
triangulation of build.py at a git revision (``git show REV:python/sasse/landmarks/build.py``,
run from the repository) as a third source, e.g. the code before a change.
"""
import argparse
import importlib.util
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np


def features(ds, cache: Path):
    from sasse.landmarks.build import rootsift

    path = cache / f"feats_{Path(ds.root).name}.npz"
    if path.exists():
        z = np.load(path)
        if [str(p) for p in z["paths"]] == [str(p) for p in ds.image_paths]:
            ends = np.cumsum(z["n"])
            return [(k, d) for k, d in zip(np.split(z["kp"], ends[:-1]), np.split(z["desc"], ends[:-1]))]
    t0 = time.perf_counter()
    out = [rootsift(p, 1000) for p in ds.image_paths]
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(path, kp=np.concatenate([k for k, _ in out]), desc=np.concatenate([d for _, d in out]),
             n=np.array([len(k) for k, _ in out]), paths=np.array([str(p) for p in ds.image_paths]))
    print(f"features of {len(out)} frames in {time.perf_counter() - t0:.0f} s -> {path}", file=sys.stderr)
    return out


def module_at(rev: str):
    """sasse.landmarks.build as it was at git revision ``rev``."""
    src = subprocess.run(["git", "show", f"{rev}:python/sasse/landmarks/build.py"], check=True,
                         capture_output=True, text=True, cwd=Path(__file__).resolve().parent).stdout
    spec = importlib.util.spec_from_loader(f"build_at_{rev}", loader=None)
    mod = importlib.util.module_from_spec(spec)
    exec(compile(src, f"{rev}:build.py", "exec"), mod.__dict__)
    return mod


def variant_pool(feats, poses, sequences, intrinsics, opts):
    """landmark_pool's triangulation branch with other options (the built-in scenes'
    camera has no distortion)."""
    from sasse.landmarks.build import intrinsics_matrix, landmarks_from_triangulation, voxel_dedupe

    P, D, F = landmarks_from_triangulation(feats, poses, sequences, intrinsics_matrix(intrinsics), **opts)
    return (*voxel_dedupe(P, D, F), len(P))


def main(argv=None):
    from sasse.datasets import load_7scenes
    from sasse.landmarks.build import landmark_pool
    from sasse.landmarks.evaluate import source_gap

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("dataset")
    ap.add_argument("cache", type=Path)
    ap.add_argument("--split", choices=("validation", "test"), default="validation")
    ap.add_argument("--baseline-rev", default=None, help="also run the triangulation of this git revision")
    ap.add_argument("--budget", type=int, default=238_340, help="map bytes (the map's share of 256 kB in all)")
    ap.add_argument("--layouts", nargs="+", default=["16x4", "16x6", "32x6"], help="PQ m x bits")
    ap.add_argument("--sources", nargs="*", default=["depth", "triangulate"], choices=("depth", "triangulate"),
                    help="the built-in sources to run (none: only --variant and --baseline-rev rows)")
    ap.add_argument("--variant", action="append", default=[], metavar="JSON",
                    help="also a triangulation with these landmarks_from_triangulation options, e.g. "
                         "'{\"max_uncertainty\": 0.02}' (repeatable)")
    ap.add_argument("--out", type=Path, default=None, help="rows as JSON")
    a = ap.parse_args(argv)
    cv2.setNumThreads(1)
    ds = load_7scenes(a.dataset)
    feats = features(ds, a.cache)
    builders = {
        "depth": lambda f, p, s, i, d: landmark_pool(f, p, s, i, source="depth", depths=d),
        "triangulate": lambda f, p, s, i, d: landmark_pool(f, p, s, i, source="triangulate")}
    builders = {k: builders[k] for k in a.sources}
    if a.baseline_rev:
        old = module_at(a.baseline_rev)
        builders[f"triangulate@{a.baseline_rev}"] = lambda f, p, s, i, d: old.landmark_pool(f, p, s, i,
                                                                                              source="triangulate")
    for v in a.variant:
        opts = json.loads(v)
        builders[f"triangulate{json.dumps(opts, sort_keys=True)}"] = (
            lambda f, p, s, i, d, opts=opts: variant_pool(f, p, s, i, opts))
    layouts = [tuple(int(v) for v in L.split("x")) for L in a.layouts]
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).resolve().parent).stdout.strip()
    meta = {"dataset": str(a.dataset), "split": a.split, "budget_bytes": a.budget, "command": " ".join(sys.argv),
            "commit": commit}

    def save(rows):
        meta["loadavg"] = list(os.getloadavg())
        if a.out:
            a.out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1) + "\n")

    rows = source_gap(ds, feats, split=a.split, budget_bytes=a.budget, layouts=layouts, builders=builders,
                      log=lambda m: print(m, file=sys.stderr, flush=True), on_row=save)
    save(rows)
    print(json.dumps({"meta": meta, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
