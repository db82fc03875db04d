"""Save-fault campaign: kill -9 a process at random points while it saves
models over one path, then check that the path holds the old or the new complete file.

    python bench/save_faults.py --kills 100          # prints the counts (about 2 min here)

Each round starts a child that loads three pickled estimators (A, B, and C whose
float16 weights overflow) and saves A, B, C, A, B, C, ... over ``m.sasse`` until it is
killed with SIGKILL after a random delay.  C's saves must be refused every time
(ModelSaveError), never reach the path.  After each kill the path must load, hold A or
B (metadata "which" and predictions equal to that estimator's), and the folder may hold
at most one temporary file, which the next save into the folder must remove.
``tests/test_safety_io.py`` runs a reduced count.
"""
from __future__ import annotations

import argparse
import os
import pickle
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CHILD = r"""
import pickle, sys
from sasse import model_io
with open(sys.argv[1], "rb") as f:
    models = pickle.load(f)
print("ready", flush=True)
refused = 0
i = 0
while True:
    name = "ABC"[i % 3]
    try:
        model_io.save(models[name], sys.argv[2], dtype="float16", metadata={"which": name})
    except model_io.ModelSaveError:
        refused += 1
        if name != "C":
            raise
    i += 1
"""


def make_models():
    from sasse.estimator import SASSE
    from sasse.synthetic import make_scene

    sc = make_scene(400, 50, d=64, seed=5)
    a = SASSE(r=10, n_clusters=2, encoding="thermometer", precision=32, random_state=0).fit(sc.X_train, sc.poses_train)
    b = SASSE(r=8, encoding="gray", precision=8, random_state=1).fit(sc.X_train, sc.poses_train)
    c = SASSE(r=6, alpha=1e-12, random_state=0).fit(sc.X_train * 1e-6, sc.poses_train)  # W beyond 65504
    return {"A": a, "B": b, "C": c}, sc.X_test.astype(np.float32)


def run(kills: int, folder, seed: int = 0, max_delay_s: float = 0.4) -> dict:
    """``kills`` rounds; returns the counts (and raises AssertionError on any violation)."""
    import sasse
    from sasse import model_io

    folder = Path(folder)
    models, X = make_models()
    want = {k: m.predict(X) for k, m in models.items() if k != "C"}
    pkl = folder / "models.pkl"
    with open(pkl, "wb") as f:
        pickle.dump(models, f)
    work = folder / "target"
    work.mkdir()
    path = work / "m.sasse"
    model_io.save(models["A"], path, metadata={"which": "A"})
    rng = np.random.default_rng(seed)
    counts = {"kills": 0, "held_A": 0, "held_B": 0, "temp_left_after_kill": 0, "temp_left_after_next_save": 0,
              "child_errors": 0}
    for _ in range(kills):
        child = subprocess.Popen([sys.executable, "-c", CHILD, str(pkl), str(path)], stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True)
        assert child.stdout.readline() == "ready\n", child.stderr.read()
        time.sleep(float(rng.uniform(0.0, max_delay_s)))
        if child.poll() is not None:                 # it must still be saving
            counts["child_errors"] += 1
            raise AssertionError(f"save child ended early: {child.stderr.read()}")
        os.kill(child.pid, signal.SIGKILL)
        child.communicate()
        counts["kills"] += 1
        m = sasse.Model.load(path)                         # old or new complete file
        which = m.metadata["which"]
        assert which in want, which
        np.testing.assert_array_equal(m.predict_batch(X), want[which])
        counts[f"held_{which}"] += 1
        left = [e for e in os.listdir(work) if e != "m.sasse"]
        assert all(e.endswith(model_io.TEMP_SUFFIX) for e in left) and len(left) <= 1, left
        counts["temp_left_after_kill"] += len(left)
        model_io.save(models["B"], path, metadata={"which": "B"})          # the next save cleans up
        left = [e for e in os.listdir(work) if e != "m.sasse"]
        counts["temp_left_after_next_save"] += len(left)
        assert not left, left
    return counts


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        counts = run(args.kills, d, args.seed)
    print(", ".join(f"{k} {v}" for k, v in counts.items()) + f"; {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
