"""One SASSE.fit in a fresh process, reporting its peak memory (run by test_bench_memory.py).

    python bench/memory_child.py import
    python bench/memory_child.py rss X.npy P.npy --k 1 --chunk-size 4096
    python bench/memory_child.py tracemalloc X.npy P.npy --k 1 --chunk-size 4096

Prints one JSON object (bytes, seconds):
- ``import_peak``: peak resident set (VmHWM) after ``import sasse`` (numpy, scipy,
  scikit-learn, OpenCV come with it);
- ``loaded_rss``: resident set once X, P are loaded and BLAS/LAPACK have been warmed up
  (their per-thread buffers are allocated on first use and would otherwise count as fit);
  the peak is then reset to it (``/proc/self/clear_refs``);
- ``fit_peak`` (rss): VmHWM after the fit, so ``fit_peak - loaded_rss`` is the fit's extra
  resident memory, everything included (numpy, BLAS, liblinear, OpenMP);
- ``tracemalloc_peak`` (tracemalloc): the peak of memory allocated during the fit through
  Python's allocators, numpy arrays included; C/C++ buffers of BLAS, liblinear and
  OpenMP are not seen.

Why not ``getrusage(...).ru_maxrss``: Linux carries a process's high-water mark across
``exec``, so a child forked from a 300 MB pytest process reports at least 300 MB whatever
it does.  VmHWM belongs to the new address space, and can be reset.

scikit-learn's OpenMP pool (k-means) runs on one thread during the fit: on a shared
machine its spinning threads made the k = 4 fit ten times slower, and its thread count
does not change the memory measured.  BLAS keeps its default threads.
"""
from __future__ import annotations

import argparse
import json
import time


def status_bytes(field: str) -> int:
    """A ``kB`` field of /proc/self/status (VmRSS, VmHWM) in bytes."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024
    raise RuntimeError(f"/proc/self/status has no {field} (Linux only)")


def reset_peak() -> None:
    """VmHWM := VmRSS (Linux >= 4.0)."""
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=["import", "rss", "tracemalloc"])
    ap.add_argument("X", nargs="?")
    ap.add_argument("P", nargs="?")
    ap.add_argument("--k", type=int, default=1)
    ap.add_argument("--chunk-size", type=int, default=4096)
    args = ap.parse_args(argv)

    import numpy as np
    from threadpoolctl import threadpool_limits

    import sasse

    out = {"import_peak": status_bytes("VmHWM")}
    if args.mode != "import":
        if not (args.X and args.P):
            ap.error(f"mode {args.mode} needs X.npy and P.npy")
        X, P = np.load(args.X), np.load(args.P)
        a = np.random.default_rng(0).random((512, 512))
        g = a @ a.T + 512 * np.eye(512)
        np.linalg.cholesky(g)
        np.linalg.eigh(g)
        est = sasse.SASSE(r=50, n_clusters=args.k, precision=16, chunk_size=args.chunk_size, random_state=0)
        out.update(data_bytes=int(X.nbytes + P.nbytes), n=len(X), d=X.shape[1])
        with threadpool_limits(1, user_api="openmp"):
            if args.mode == "tracemalloc":
                import tracemalloc

                tracemalloc.start()
            reset_peak()
            out["loaded_rss"] = status_bytes("VmRSS")
            t0 = time.perf_counter()
            est.fit(X, P)
            out["fit_seconds"] = time.perf_counter() - t0
            out["fit_peak"] = status_bytes("VmHWM")
            if args.mode == "tracemalloc":
                out["tracemalloc_peak"] = tracemalloc.get_traced_memory()[1]
                tracemalloc.stop()
    print(json.dumps(out))


if __name__ == "__main__":
    main()
