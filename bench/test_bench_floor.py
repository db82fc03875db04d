"""The regression at its floor: one pytest run gives every ratio.

    python -m pytest bench/test_bench_floor.py bench/test_bench_format.py --benchmark-only \\
        --benchmark-json=floor.json
    python bench/ratios.py floor.json

Group "floor" (per-frame samples, as bench/test_bench_latency.py: one query per round,
cycling through 1000 distinct test descriptors; d = 1024, r = 50, b = 16, n = 1000):
- ``Floor``: the plain Eigen float32 gemv ``W^T x + c``, ``Z^T y + mu`` and sign decode
  (``sasse._bench``, compiled with the flags of the AVX2 kernel), called from Python as
  ``Model.predict`` is, and timed inside C++ (rounds of 20 queries);
- ``Model.predict`` at k = 1 and k = 4, float16 and float32 storage;
- the resident weight type: the same AVX2 GEMV loop over W held as float32 or float16
  (F16C widening in the loop), timed inside C++;
- ``SASSE.predict`` against the core call on 1 and 4 rows at d = 256.
Group "batch-threshold": ``predict_batch`` of n rows on 1 thread against 2 (the pool),
the figure behind ``Model::kMinRowsPerThread``.
"""
import itertools

import numpy as np
import pytest

import sasse
from sasse import _core
from sasse.synthetic import make_scene

B = 16                       # the query scene of bench/conftest.py: n = 1000, d = 1024, r = 50
LOOP = 20   # queries per round of a C++ loop: short rounds, so that the median of the
            # rounds leaves out those a busy machine preempted

pytestmark = pytest.mark.benchmark(group="floor")

if "avx2" not in _core._kernel_names():
    pytest.skip("sasse._bench is built with the AVX2 kernel flags: this CPU lacks them",
                allow_module_level=True)
from sasse import _bench  # noqa: E402  (only after the CPUID check above)


def per_frame(benchmark, fn, inputs, label, rounds=2000, frames_per_round=1, **info):
    it = itertools.cycle(inputs)
    benchmark.extra_info.update(label=label, frames_per_round=frames_per_round, **info)
    return benchmark.pedantic(fn, setup=lambda: ((next(it),), {}), rounds=rounds,
                              warmup_rounds=min(50, rounds // 10))


@pytest.fixture(scope="module")
def floor(query_estimators):
    p = query_estimators[1].export_arrays("float16")["parts"][0]     # the weights Model.predict uses
    return _bench.Floor(p["W"], p["c"], p["Z"], p["mu"], B), p


def test_floor_from_python(benchmark, floor, query_scene):
    per_frame(benchmark, floor[0].predict, query_scene[2], "floor (Eigen gemv + sign), from Python",
              flags=_bench.flags)


def _chunks(Q, m=LOOP):
    return [Q[i:i + m] for i in range(0, len(Q) - m + 1, m)]


def test_floor_inside_cpp(benchmark, floor, query_scene):
    per_frame(benchmark, lambda X: floor[0].time_loop(X, len(X)), _chunks(query_scene[2]), "floor, C++ loop",
              frames_per_round=LOOP, flags=_bench.flags)


@pytest.mark.parametrize("storage", ["float16", "float32"])
@pytest.mark.parametrize("k", [1, 4])
def test_model_predict(benchmark, query_estimators, query_scene, k, storage):
    core = query_estimators[k].core_model(storage)
    per_frame(benchmark, core.predict, query_scene[2], f"Model.predict, k={k}, {storage}", kernel=core.kernel)


@pytest.mark.parametrize("k", [1, 4])
def test_model_predict_in_part_order(benchmark, query_estimators, query_scene, k):
    """The same 1000 queries ordered by the part k = 4 routes them to, as a trajectory
    that stays in one region for a while: the k = 4 query then pays the router but finds
    its part's weights where the previous query left them (the cycling order above makes
    every query fetch a different part's 230 KB of W)."""
    c4 = query_estimators[4].core_model("float16")
    Q = query_scene[2]
    order = np.argsort([c4.route(q) for q in Q], kind="stable")
    core = query_estimators[k].core_model("float16")
    per_frame(benchmark, core.predict, Q[order], f"Model.predict, k={k}, float16, queries in part order")


@pytest.mark.parametrize("order", ["cycling", "part order"])
def test_k4_against_k1_interleaved(benchmark, query_estimators, query_scene, order):
    """k = 4 against k = 1 in the same rounds, so that the machine's drift between two
    benchmarks (the sequential tests above) cancels: each round times a block of LOOP
    queries on both models (from Python, one call per query), in a balanced order: k = 1
    first in even rounds, k = 4 first in odd ones (whichever runs second finds the
    block's descriptors in cache, which favoured k = 4 when k = 1 always ran first).
    ``extra_info`` holds the median of the per-round ratios, and the medians of each
    order apart.  The blocks come from the 1000 test descriptors cycled in their order,
    or ordered by part."""
    import time

    c1 = query_estimators[1].core_model("float16")
    c4 = query_estimators[4].core_model("float16")
    Q = query_scene[2]
    if order == "part order":
        Q = Q[np.argsort([c4.route(q) for q in Q], kind="stable")]
    blocks = itertools.cycle(_chunks(Q))
    ratios, t1s, t4s, first = [], [], [], []

    def timed(predict, block):
        t0 = time.perf_counter()
        for x in block:
            predict(x)
        return (time.perf_counter() - t0) / len(block)

    def one_round():
        block = next(blocks)
        k1_first = len(ratios) % 2 == 0
        if k1_first:
            a = timed(c1.predict, block)
            b = timed(c4.predict, block)
        else:
            b = timed(c4.predict, block)
            a = timed(c1.predict, block)
        t1s.append(a)
        t4s.append(b)
        ratios.append(b / a)
        first.append(k1_first)

    benchmark.pedantic(one_round, rounds=2000, warmup_rounds=50)
    r, f = np.array(ratios), np.array(first)
    benchmark.extra_info.update(label=f"k=4 / k=1 interleaved, {order}", frames_per_round=2 * LOOP,
                                ratio_median=float(np.median(r)), ratio_median_k1_first=float(np.median(r[f])),
                                ratio_median_k4_first=float(np.median(r[~f])), k1_median_s=float(np.median(t1s)),
                                k4_median_s=float(np.median(t4s)), order="balanced: k=1 first in even rounds")


def test_model_predict_out(benchmark, query_estimators, query_scene):
    core = query_estimators[1].core_model("float16")
    out = np.empty(7)
    per_frame(benchmark, lambda x: core.predict(x, 0, out), query_scene[2], "Model.predict(out=), k=1, float16")


@pytest.mark.parametrize("half", [False, True])
def test_resident_weights_gemv(benchmark, floor, query_scene, half):
    p = floor[1]
    gemv = _bench.ResidentGemv(p["W"], p["c"], half)
    what = "float16" if half else "float32"
    per_frame(benchmark, lambda X: gemv.time_loop(X, len(X)), _chunks(query_scene[2]),
              f"W^T x + c, W resident {what}, C++ loop", frames_per_round=LOOP)


# ---------------------------------------------------------------- estimator vs core, d = 256
@pytest.fixture(scope="module")
def small():
    s = make_scene(2000, 200, d=256, seed=0)
    est = sasse.SASSE(r=50, random_state=0).fit(s.X_train, s.poses_train)
    return est, np.ascontiguousarray(s.X_test, np.float32)


@pytest.mark.parametrize("rows", [1, 4])
def test_estimator_predict_d256(benchmark, small, rows):
    est, Q = small
    inputs = [Q[i] for i in range(len(Q))] if rows == 1 else [Q[i:i + 4] for i in range(0, len(Q) - 4, 4)]
    per_frame(benchmark, est.predict, inputs, f"SASSE.predict, {rows} row(s), d=256")


@pytest.mark.parametrize("rows", [1, 4])
def test_core_predict_d256(benchmark, small, rows):
    est, Q = small
    core = est.core_model()
    inputs = [Q[i] for i in range(len(Q))] if rows == 1 else [Q[i:i + 4] for i in range(0, len(Q) - 4, 4)]
    per_frame(benchmark, core.predict, inputs, f"Model.predict, {rows} row(s), d=256")


# ---------------------------------------------------------------- batch threshold
@pytest.mark.benchmark(group="batch-threshold")
@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("n", [128, 256, 1000, 4000])
def test_batch_threads(benchmark, query_estimators, query_scene, n, threads):
    """predict_batch of n rows on `threads` threads, the threshold lowered to 1 row per
    thread for the measurement (work is handed out in blocks of 64 rows, so 2 threads
    work from 128 rows on)."""
    core = query_estimators[1].core_model("float16")
    X = np.ascontiguousarray(np.tile(query_scene[2], (4, 1))[:n])
    old = _core._set_min_rows_per_thread(1)
    try:
        benchmark.extra_info.update(label=f"batch of {n}, {threads} thread(s)", frames_per_round=n,
                                    threads_used=_core._batch_threads(n, threads))
        benchmark.pedantic(core.predict_batch, args=(X, threads), rounds=200, warmup_rounds=20)
    finally:
        _core._set_min_rows_per_thread(old)
