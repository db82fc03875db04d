"""Peak memory of training, measured in a fresh process per configuration (group "memory").

Each configuration runs ``bench/memory_child.py`` in a subprocess on synthetic float32
descriptors (d = 1024, four rooms), r = 50, b = 16, and reads back (see that file):
``fit_peak - loaded_rss`` from the peak resident set VmHWM (everything resident, BLAS and
liblinear included) or the tracemalloc peak of the fit (allocations through Python's allocators:
numpy arrays, not BLAS/liblinear/OpenMP buffers).  The per-part statistics are
accumulated in chunks of ``chunk_size`` rows, so for k = 1 the fit's extra memory should
stop growing once n exceeds ``chunk_size``.  The time pytest-benchmark reports is the
child's wall time (interpreter start included); the fit alone is ``fit_seconds``, with
scikit-learn's OpenMP pool on one thread (see memory_child.py).

Run:  python -m pytest bench/test_bench_memory.py --benchmark-only --benchmark-json=memory.json
      python bench/tables.py memory.json
"""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sasse.synthetic import make_scene

CHILD = Path(__file__).with_name("memory_child.py")
N_MAX = 7000

pytestmark = pytest.mark.benchmark(group="memory")


def run_child(*args):
    res = subprocess.run([sys.executable, str(CHILD), *map(str, args)], capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise RuntimeError(f"memory_child.py {' '.join(map(str, args))} failed:\n{res.stderr}")
    return json.loads(res.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def data_files(tmp_path_factory):
    """``files(n) -> (X.npy, P.npy)``: the first n rows of one n = 7000 scene."""
    s = make_scene(N_MAX, 1, d=1024, n_regions=4, seed=0)
    X = np.ascontiguousarray(s.X_train, np.float32)
    folder = tmp_path_factory.mktemp("memory")
    made = {}

    def files(n):
        if n not in made:
            made[n] = (folder / f"X{n}.npy", folder / f"P{n}.npy")
            np.save(made[n][0], X[:n])
            np.save(made[n][1], s.poses_train[:n])
        return made[n]

    return files


def test_import_only(benchmark):
    out = {}
    benchmark.pedantic(lambda: out.update(run_child("import")), rounds=1, iterations=1)
    benchmark.extra_info.update(mode="import", **out)


CONFIGS = ([("rss", n, 1, 4096) for n in (1000, 2000, 4000, 7000)]
           + [("rss", n, 4, 4096) for n in (1000, 4000, 7000)]
           + [("rss", 7000, 1, 512)]
           + [("tracemalloc", n, k, 4096) for k in (1, 4) for n in (1000, 7000)])


@pytest.mark.parametrize("mode,n,k,chunk", CONFIGS, ids=[f"{m}-n{n}-k{k}-chunk{c}" for m, n, k, c in CONFIGS])
def test_fit_peak_memory(benchmark, data_files, mode, n, k, chunk):
    X, P = data_files(n)
    out = {}
    benchmark.pedantic(lambda: out.update(run_child(mode, X, P, "--k", k, "--chunk-size", chunk)),
                       rounds=1, iterations=1)
    benchmark.extra_info.update(out, mode=mode, k=k, chunk_size=chunk,
                                fit_extra_bytes=out["fit_peak"] - out["loaded_rss"])
