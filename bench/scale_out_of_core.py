"""Out-of-core training benchmark: 10^6 synthetic descriptors at d = 1,024.

1. Writes a descriptor store of ``--n`` rows (float32, 4 GB at 10^6 x 1,024), chunk by
   chunk, never holding more than one chunk: descriptors are a random Fourier feature
   map of the pose as in :func:`sasse.synthetic.make_scene` (four rooms), one fixed map.
2. For each n in ``--ns`` (the store's first shards), fits ``sasse.scale.fit_store`` in
   a fresh spawned process (``--scheduler none``: out of core in that process) and
   reports the wall time, the throughput and the process's peak resident memory
   (``ru_maxrss``); then the fitted exponent of time against n (least squares on logs).
3. In the same process, the fit's floor over the same rows: one sequential read of the
   store's shards (``read_s``) plus the float64 statistics, ``X^T X`` by BLAS ``dsyrk``
   shard by shard (``syrk_s``), ``floor_s`` their sum; timed in a balanced order
   (floor, fit, fit, floor: the medians are reported) with the load average beside it;
   ``ratio`` = fit / floor; ``fit_stages_s``: the fit's own stage times (its log).

Run (niced, on the shared machine):
    nice python bench/scale_out_of_core.py --store /tmp/sasse-bench-store
Quick (10^5 x 1,024, the committed figure):
    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 nice -n 10 python bench/scale_out_of_core.py \
        --store /work/scratch/pipeline/bench-store --n 100000 --ns 100000 --json bench/results/scale-out-of-core-1e5.json
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import resource
import time
from pathlib import Path

import numpy as np


def generate(root, n, d, chunk, seed=0):
    from sasse.pose import quat_to_rotmat
    from sasse.scale.store import DescriptorStore
    from sasse.synthetic import _sample_poses

    rng = np.random.default_rng(seed)
    omega = rng.standard_normal((12, d))
    beta = rng.uniform(0, 2 * np.pi, size=d)
    st = DescriptorStore.create(root, d)
    t0 = time.perf_counter()
    for s in range(0, n, chunk):
        m = min(chunk, n - s)
        P, _ = _sample_poses(rng, m, 4.0, 4, 10.0, 2 * np.pi, 5.0)
        R = quat_to_rotmat(P[:, :4]).reshape(-1, 9)
        phi = np.concatenate([P[:, 4:], R / 0.7], axis=1)
        X = np.sqrt(2.0 / d) * np.cos(phi @ omega + beta)
        X += 0.1 * np.sqrt(1.0 / d) * rng.standard_normal(X.shape)
        st.append(X.astype(np.float32), P)
    return time.perf_counter() - t0


def _floor(st):
    """``(read_s, syrk_s)``: one sequential read of every shard's descriptors, and the
    float64 ``X^T X`` of the same rows (BLAS dsyrk, upper triangle), shard by shard (one
    shard resident at a time, so the peak memory stays the fit's)."""
    from scipy.linalg.blas import dsyrk

    read_s = syrk_s = 0.0
    G = np.zeros((st.dim, st.dim), order="F")
    for name, _ in st.shards:
        t0 = time.perf_counter()
        X = st.read(name)[0]
        t1 = time.perf_counter()
        G = dsyrk(1.0, np.asfortranarray(X, dtype=np.float64), beta=1.0, c=G, trans=1, lower=0, overwrite_c=1)
        t2 = time.perf_counter()
        read_s, syrk_s = read_s + t1 - t0, syrk_s + t2 - t1
    return read_s, syrk_s


def _fit(root, n_shards, q):
    from sasse.estimator import SASSE
    from sasse.scale.fit import fit_store
    from sasse.scale.store import DescriptorStore

    st = DescriptorStore(root)
    st.shards = st.shards[:n_shards]
    floors, fits, loads, stages = [], [], [], []
    for step in ("floor", "fit", "fit", "floor"):           # balanced order
        loads.append(os.getloadavg()[0])
        if step == "floor":
            floors.append(_floor(st))
        else:
            lines = []
            t0 = time.perf_counter()
            est = fit_store(st, SASSE(r=20, n_clusters=4, encoding="thermometer", precision=32, random_state=0),
                            log=lines.append)
            fits.append(time.perf_counter() - t0)
            stages.append({ln.split()[1]: float(ln.split()[2]) for ln in lines if ln.startswith("fit: ")})
    dt = float(np.median(fits))
    read_s, syrk_s = (float(np.median([f[i] for f in floors])) for i in (0, 1))
    q.put({"n": len(st), "d": st.dim, "fit_s": dt, "rows_per_s": len(st) / dt, "fit_runs_s": fits,
           "read_s": read_s, "syrk_s": syrk_s, "floor_s": read_s + syrk_s, "ratio": dt / (read_s + syrk_s),
           "floor_runs_s": [list(f) for f in floors], "loadavg_1min": loads, "fit_stages_s": stages,
           "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
           "part_sizes": [p.n_samples for p in est.parts_]})


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--store", default="/tmp/sasse-bench-store")
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--d", type=int, default=1024)
    ap.add_argument("--chunk", type=int, default=10_000, help="rows per shard")
    ap.add_argument("--ns", default="10000,30000,100000,300000,1000000")
    ap.add_argument("--json", help="write the rows here")
    a = ap.parse_args()
    root = Path(a.store)
    if not (root / "manifest.json").exists():
        gen_s = generate(root, a.n, a.d, a.chunk)
        size = sum(f.stat().st_size for f in root.glob("*.x.npy"))
        print(f"generated {a.n:,} x {a.d} float32 ({size / 1e9:.2f} GB) in {gen_s:.0f} s", flush=True)
    ctx = mp.get_context("spawn")
    rows = []
    for n in [int(x) for x in a.ns.split(",")]:
        q = ctx.Queue()
        p = ctx.Process(target=_fit, args=(os.fspath(root), -(-n // a.chunk), q))
        p.start()
        row = q.get()
        p.join()
        rows.append(row)
        print(json.dumps(row), flush=True)
        print(f"n = {row['n']:,}: fit {row['fit_s']:.1f} s, floor {row['floor_s']:.1f} s (read {row['read_s']:.1f} + "
              f"syrk {row['syrk_s']:.1f}): x{row['ratio']:.2f}", flush=True)
    if len(rows) > 1:
        slope = np.polyfit(np.log([r["n"] for r in rows]), np.log([r["fit_s"] for r in rows]), 1)[0]
        print(f"fit time ~ n^{slope:.2f} over n = {rows[0]['n']:,} .. {rows[-1]['n']:,}", flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
