"""The must-show run of the user-feature map: scikit-image's ORB written to an hloc-style
features.h5, on both built-in scenes, against sasse's own features at the same budget on
disk (:mod:`sasse.experiments.user_features`).

    OMP_NUM_THREADS=1 nice -n 10 python bench/user_features.py /work/data/room /work/data/hall \\
        --out OUT --features-dir /work/scratch/features

writes OUT/user_features.csv and .json (committed under docs/results/).
"""
import argparse

import cv2

from sasse.experiments.user_features import user_feature_rows, write_results

if __name__ == "__main__":
    cv2.setNumThreads(1)
    ap = argparse.ArgumentParser(description="skimage ORB (features.h5) against sasse's own features")
    ap.add_argument("scenes", nargs="+", help="7-Scenes folders with depth")
    ap.add_argument("--out", required=True, help="folder of the CSV / JSON and the model files")
    ap.add_argument("--features-dir", help="features.h5 cache folder (default OUT/work/features)")
    a = ap.parse_args()
    for p in write_results(user_feature_rows(a.scenes, a.out, features_dir=a.features_dir), a.out):
        print(p)
