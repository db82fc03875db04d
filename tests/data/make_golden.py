"""Writes the golden v1 model file and its expected predictions (run once, committed).

    python tests/data/make_golden.py

The files must keep loading and predicting the same poses with every later version of
the reader (tests/test_format.py::test_golden_v1_still_loads_and_predicts).
"""
from pathlib import Path

import numpy as np

from sasse import SASSE, load
from sasse.synthetic import make_scene

HERE = Path(__file__).parent


def main():
    sc = make_scene(600, 40, d=16, seed=7)
    est = SASSE(r=6, n_clusters=2, precision=16, random_state=7).fit(sc.X_train, sc.poses_train)
    est.save(HERE / "golden_v1.sasse", dtype="float16", dataset="synthetic-seed7",
             metadata={"created_unix": 0})
    model = load(HERE / "golden_v1.sasse")
    X = np.ascontiguousarray(sc.X_test, dtype=np.float32)
    np.savez(HERE / "golden_v1_expected.npz", X=X, poses=model.predict_batch(X))


if __name__ == "__main__":
    main()
