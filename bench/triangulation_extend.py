"""Track continuation (``extend_tracks``) chosen on the validation split of the one
rule (``sasse.selection.validation_split``): the 'triangulate' pool of the fit frames
with ``build.TRIANGULATION`` and each window of ``extend``; maps of the given settings
(landmarks, PQ m, bits) localized over every landmark (>= 12 inliers) on up to 200
validation frames; the share within 5 cm / 5 deg, 2 cm and 1 cm, and the pool's (and
the selected landmarks') share farther than 5 cm from the rendered surface of the same
scene rendered with depth (a training-side quantity).

    python bench/triangulation_extend.py DATA_NODEPTH DATA_DEPTH CACHE MODEL OUT.json 0,12,24 '[[3625,16,8],[7357,8,6]]'

MODEL: a .sasse file of the scene whose map extractor (RootSIFT, 1,000) gives the
features; DATA_DEPTH: the same render with its depth images.
"""
import sys, json, time, numpy as np
import sasse
from sasse.datasets import load_dataset
from sasse.selection import validation_split
from sasse.features.extract import extract
from sasse.features.query import QueryFeatureExtractor
from sasse.landmarks.build import landmark_pool, map_from_pool, select_landmarks, read_depth_png
import sasse.landmarks.build as B
from sasse.landmarks.acceptance import matching_outcomes
from sasse.landmarks.evaluate import depth_consistency_error
from sasse.datasets.camera import camera_of
from sasse.datasets.sevenscenes import depth_path

def main():
    data, depth_data, cache, model, out = sys.argv[1:6]
    windows = [int(x) for x in sys.argv[6].split(",")]
    settings = json.loads(sys.argv[7])
    tr = load_dataset(data).split("train"); dtr = load_dataset(depth_data).split("train")
    loc = sasse.load(model)
    ex = extract(tr.image_paths, QueryFeatureExtractor(loc.extractor), n_jobs=2, cache_dir=cache).descriptors
    feats = [(f.keypoints, f.descriptors) for f, _ in ex]
    seqs = np.asarray(tr.sequences); poses = np.asarray(tr.poses, float)
    fit, val, desc = validation_split(len(tr), seqs)
    intr = dict(tr.intrinsics); K = np.array(camera_of(intr).K)
    vq = val[np.unique(np.linspace(0, len(val) - 1, min(200, len(val))).round().astype(int))]
    vfeats = [feats[i] for i in vq]; vtruth = poses[vq]
    dmaps = {}
    rows = []
    base = dict(B.TRIANGULATION)
    for W in windows:
        B.TRIANGULATION = {**base, "extend": W}          # the override under test
        t0 = time.time()
        pool = landmark_pool([feats[i] for i in fit], poses[fit], seqs[fit], intr, source="triangulate")
        tp = time.time() - t0
        P, D, F, raw = pool
        Fs = [f[:: max(1, len(f) // 3)][:3] for f in F]
        for i in np.unique(np.concatenate(Fs)):
            if i not in dmaps: dmaps[i] = read_depth_png(depth_path(dtr.image_paths[fit[i]]))
        dl = [dmaps.get(i) for i in range(len(fit))]
        err = depth_consistency_error(P, Fs, dl, poses[fit], K)
        views = np.array([len(f) for f in F])
        print(f"extend {W}: pool {len(P)} in {tp:.1f} s, >5cm {np.nanmean(err > .05):.3f}, median views {np.median(views)}", flush=True)
        for n, m, bits in settings:
            mp, st = map_from_pool(pool, len(fit), intr, n_landmarks=n, pq_m=m, pq_bits=bits)
            idx = select_landmarks(F, len(fit), n, 20)
            o = matching_outcomes(mp, vfeats, vtruth, None, n_jobs=2)
            acc = o["inliers"] >= 12
            te = np.where(acc, o["te"], np.inf)
            row = {"dataset": data, "extend": W, "pool": len(P), "pool_s": tp, "pool_err_gt_5cm": float(np.nanmean(err > .05)),
                   "n": n, "pq": [m, bits], "validation_frames": len(vq),
                   "within_5cm_5deg": float((acc & o["ok"]).mean()), "within_2cm": float((te < 0.02).mean()),
                   "within_1cm": float((te < 0.01).mean()), "median_te_m": float(np.median(te)),
                   "wrong": int((acc & o["wrong"]).sum()), "selected_err_gt_5cm": float(np.nanmean(err[idx] > .05)),
                   "selected_median_views": float(np.median(views[idx]))}
            print(row, flush=True); rows.append(row)
    json.dump(rows, open(out, "w"), indent=1)

if __name__ == "__main__":
    main()
