"""Where the triangulation's error tail comes from: the depth-consistency error
(``sasse.landmarks.evaluate.depth_consistency_error``, metres from the rendered surface)
of every triangulated track of the fit frames of the one validation rule
(``sasse.selection.validation_split``), by track attribute: number of views, frame
span within one sequence, tracks joining two sequences, widest parallax, distance to
the cameras.

    python bench/triangulation_tail.py DATASET CACHE [--options JSON] [--out tail.json]
    python bench/triangulation_tail.py DATASET --pairs [--out pairs.json]

``--pairs``: only the camera-centre distances of the cross-sequence pairs
(``triangulation_pairs``) over all training frames, with their distance unbounded and
bounded (the default), for the function's offsets and the chosen ones.

``CACHE``: the feature cache of ``bench/triangulation_gap.py``; ``--options``: overrides
of ``sasse.landmarks.build.triangulation_tracks``'s defaults (default: none, its
defaults; ``TRIANGULATION`` is what the 'triangulate' source runs).
"""
import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(argv=None):
    from triangulation_gap import features

    from sasse.datasets import load_7scenes
    from sasse.datasets.sevenscenes import depth_path
    from sasse.landmarks import build as B
    from sasse.landmarks.evaluate import depth_consistency_error
    from sasse.selection import validation_split

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("dataset")
    ap.add_argument("cache", type=Path, nargs="?")
    ap.add_argument("--pairs", action="store_true", help="only the cross-sequence pairs' distances")
    ap.add_argument("--options", default="{}", help="triangulation_tracks options as JSON")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    cv2.setNumThreads(1)
    opts = json.loads(a.options)
    ds = load_7scenes(a.dataset)
    if a.pairs:
        return pair_stats(ds, a)
    feats = features(ds, a.cache)
    train = np.flatnonzero(ds.splits == "train")
    fit, _, split = validation_split(len(train), ds.sequences[train])
    fit = train[fit]
    K = B.intrinsics_matrix(ds.intrinsics)
    poses, seqs = ds.poses[fit], ds.sequences[fit]
    t0 = time.process_time()
    P, tracks = B.triangulation_tracks([feats[i] for i in fit], poses, seqs, K, **opts)
    cpu = time.process_time() - t0
    depths = [B.read_depth_png(depth_path(ds.image_paths[i])) for i in fit]
    err = depth_consistency_error(P, [t[0] for t in tracks], depths, poses, K)
    C = poses[:, 4:]
    views = np.array([len(t[0]) for t in tracks])
    span = np.array([t[0].max() - t[0].min() for t in tracks])
    cross = np.array([len(np.unique(seqs[t[0]])) > 1 for t in tracks])
    par, dist = [], []
    for x, (fr, _) in zip(P, tracks):
        r = x - C[fr]
        dist.append(float(np.median(np.linalg.norm(r, axis=1))))
        r /= np.linalg.norm(r, axis=1, keepdims=True)
        par.append(float(np.degrees(np.arccos(np.clip((r @ r.T).min(), -1, 1)))))
    par, dist = np.array(par), np.array(dist)
    ok = np.isfinite(err)

    def row(name, mask):
        e = err[mask & ok]
        out = {"group": name, "tracks": int(mask.sum())}
        if len(e):
            out.update(p50_m=float(np.median(e)), p90_m=float(np.percentile(e, 90)),
                       over_5cm=float(np.mean(e > 0.05)), over_20cm=float(np.mean(e > 0.20)))
        print(json.dumps(out), file=sys.stderr)
        return out

    rows = [row("all", np.ones(len(P), bool))]
    edges = {"views": (views, (3, 4, 5, 6, 8, 12, 10 ** 6)), "span (one sequence)": (span, (0, 8, 16, 32, 64, 10 ** 6)),
             "parallax deg": (par, (0, 3, 5, 10, 20, 180)), "distance m": (dist, (0, 2, 4, 8, 100))}
    rows += [row("two sequences", cross), row("one sequence", ~cross)]
    for name, (v, e) in edges.items():
        base = ~cross if name.startswith("span") else np.ones(len(P), bool)
        rows += [row(f"{name} [{lo}, {hi})", base & (v >= lo) & (v < hi)) for lo, hi in zip(e[:-1], e[1:])]
    meta = {"dataset": str(a.dataset), "split": split, "fit_frames": len(fit), "options": opts,
            "cpu_s": cpu, "command": " ".join(sys.argv)}
    if a.out:
        a.out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1) + "\n")


def pair_stats(ds, a):
    from sasse.landmarks.build import TRIANGULATION, triangulation_pairs

    train = np.flatnonzero(ds.splits == "train")
    P, s = ds.poses[train], ds.sequences[train]
    rows = []
    for offsets in ((1, 2, 4, 8), TRIANGULATION["offsets"]):
        for bound in (np.inf, None):
            pr = triangulation_pairs(P, s, offsets=offsets, max_cross_distance=bound)
            cr = pr[s[pr[:, 0]] != s[pr[:, 1]]]
            d = np.linalg.norm(P[cr[:, 0], 4:] - P[cr[:, 1], 4:], axis=1)
            rows.append({"offsets": list(offsets), "max_cross_distance": "unbounded" if bound else "default",
                         "pairs": len(pr), "cross_pairs": len(cr),
                         **{f"cross_distance_p{q}_m": float(np.percentile(d, q)) if len(d) else None
                            for q in (10, 50, 90, 99)}})
            print(json.dumps(rows[-1]), file=sys.stderr)
    if a.out:
        a.out.write_text(json.dumps({"meta": {"dataset": str(a.dataset), "train_frames": len(train),
                                              "command": " ".join(sys.argv)}, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
