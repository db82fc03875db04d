"""The must-show run of the user-feature map: scikit-image's ORB written to an hloc-style
features.h5, on both built-in scenes, against sasse's own features at the same budget on
disk (:mod:`sasse.experiments.user_features`).

    OMP_NUM_THREADS=1 nice -n 10 python bench/user_features.py /work/data/room /work/data/hall \\
        --out OUT --features-dir /work/scratch/features

writes OUT/user_features.csv and .json (committed under docs/results/).  With
``--acceptance``, after that run: the user map's acceptance (min_inliers, ratio) chosen
on validation frames of the training sequences (``choose_acceptance``), then the test
frames queried with it, into OUT/user_features_acceptance.json.
"""
import argparse
import json
from pathlib import Path

import cv2

from sasse.experiments.user_features import choose_acceptance, user_feature_rows, write_results

if __name__ == "__main__":
    cv2.setNumThreads(1)
    ap = argparse.ArgumentParser(description="skimage ORB (features.h5) against sasse's own features")
    ap.add_argument("scenes", nargs="+", help="7-Scenes folders with depth")
    ap.add_argument("--out", required=True, help="folder of the CSV / JSON and the model files")
    ap.add_argument("--features-dir", help="features.h5 cache folder (default OUT/work/features)")
    ap.add_argument("--acceptance", action="store_true",
                    help="choose the user map's acceptance on validation (after a run with the same OUT)")
    a = ap.parse_args()
    if a.acceptance:
        res = {s: choose_acceptance(s, Path(a.out) / "work", features_dir=a.features_dir) for s in a.scenes}
        (Path(a.out) / "user_features_acceptance.json").write_text(json.dumps(res, indent=1))
    else:
        for p in write_results(user_feature_rows(a.scenes, a.out, features_dir=a.features_dir), a.out):
            print(p)
