"""Prediction paths: the router's dot kernel, ``out=`` buffers, the
estimator's fast input path, the batch pool and the CPUs it is sized by.

No test here times anything (benchmarks live in bench/)."""
import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from sasse import _core
from sasse.estimator import SASSE

U32 = 2.0 ** -24


@pytest.fixture(scope="module")
def est(scene):
    return SASSE(r=30, n_clusters=4, precision=16, random_state=0).fit(scene.X_train, scene.poses_train)


@pytest.fixture(scope="module")
def queries(scene):
    return np.ascontiguousarray(scene.X_test[:200], dtype=np.float32)


# ------------------------------------------------------------------ router dot kernel
@pytest.mark.parametrize("kernel", _core._kernel_names())
@pytest.mark.parametrize("m,n", [(1, 1), (3, 7), (3, 8), (2, 15), (3, 16), (4, 17), (5, 1024), (9, 1025),
                                 (7, 33), (1, 2048)])
def test_dot_kernel_matches_float64(kernel, m, n, rng):
    A = rng.standard_normal((m, n)).astype(np.float32)
    x = rng.standard_normal(n).astype(np.float32)
    b = rng.standard_normal(m).astype(np.float32)
    got = _core._kernel_dot(A, x, b, kernel)
    ref = A.astype(np.float64) @ x.astype(np.float64) + b
    bound = (n + 1) * U32 * (np.abs(A) @ np.abs(x) + np.abs(b)) * 1.01 + 1e-30
    assert np.all(np.abs(got - ref) <= bound)


def test_route_of_single_and_batch_rows_is_the_same(est, queries):
    core = est.core_model("float32")
    parts, _ = core.decision_batch(queries)
    np.testing.assert_array_equal([core.route(x) for x in queries], parts)
    # and it is the argmax of the stored router (float64), ties aside
    R = est.export_arrays("float32")["router"].astype(np.float64)
    sc = np.c_[queries @ R[:, :-1].T + R[:, -1], np.zeros(len(queries))]
    top2 = np.sort(sc, axis=1)[:, -2:]
    clear = top2[:, 1] - top2[:, 0] > 1e-4
    np.testing.assert_array_equal(parts[clear], np.argmax(sc, axis=1)[clear])


# ------------------------------------------------------------------ out=
def test_model_predict_writes_out_and_returns_it(est, queries):
    core = est.core_model()
    out1 = np.empty(7)
    got = core.predict(queries[0], out=out1)
    assert got is out1
    np.testing.assert_array_equal(out1, core.predict(queries[0]))
    outn = np.full((len(queries), 7), np.nan)
    got = core.predict(queries, 0, outn)
    assert got is outn
    np.testing.assert_array_equal(outn, core.predict_batch(queries, 1))
    # float64 input is converted, the buffer is still written
    outn[:] = 0
    core.predict(queries.astype(np.float64), out=outn)
    np.testing.assert_array_equal(outn, core.predict_batch(queries, 1))


BAD_OUT = [
    (lambda n: np.empty(7 if n is None else (n, 7), np.float32), "out must have dtype float64, got float32"),
    (lambda n: np.empty(6 if n is None else (n, 6)), r"out must have shape \((\d+, )?7,?\), got \((\d+, )?6,?\)"),
    (lambda n: np.empty((1, 7)) if n is None else np.empty(7), r"out must have shape"),
    (lambda n: np.empty(14)[::2] if n is None else np.empty((n, 14))[:, ::2], "out must be C-contiguous"),
    (lambda n: _read_only(np.empty(7 if n is None else (n, 7))), "out must be writable"),
    (lambda n: [0.0] * 7, "out must be a numpy array of shape .*, got list"),
]


def _read_only(a):
    a.flags.writeable = False
    return a


@pytest.mark.parametrize("make,msg", BAD_OUT)
@pytest.mark.parametrize("batch", [False, True])
def test_bad_out_is_a_value_error_naming_it(est, queries, make, msg, batch):
    core = est.core_model()
    X = queries[:5] if batch else queries[0]
    with pytest.raises(ValueError, match=msg):
        core.predict(X, out=make(5 if batch else None))
    with pytest.raises(ValueError, match=msg):
        est.predict(X, out=make(5 if batch else None))


def test_estimator_predict_out(est, queries, scene):
    want = est.predict(queries)
    out = np.empty_like(want)
    assert est.predict(queries, out=out) is out
    np.testing.assert_array_equal(out, want)
    one = np.empty(7)
    assert est.predict(scene.X_test[0], out=one) is one        # float64 row
    np.testing.assert_array_equal(one, want[0])


# ------------------------------------------------------------------ estimator fast path
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_fast_path_keeps_the_row_naming_errors(est, queries, dtype, bad):
    X = queries[:6].astype(dtype)
    X[4, 3] = bad
    for call in (est.predict, est.predict_with_confidence, est.route):
        with pytest.raises(ValueError, match=r"^X must be finite: row 4 holds NaN or Inf$"):
            call(X)
        with pytest.raises(ValueError, match=r"^X must be finite: row 0 holds NaN or Inf$"):
            call(X[4])


def test_fast_and_slow_inputs_give_the_same_poses(est, queries):
    want = est.predict(queries)                          # float32, C-contiguous: fast path
    np.testing.assert_array_equal(est.predict(np.asfortranarray(queries)), want)
    np.testing.assert_array_equal(est.predict(queries.astype(">f4")), want)
    np.testing.assert_array_equal(est.predict(queries.tolist()), want)      # slow path
    np.testing.assert_array_equal(est.predict(queries[3]), want[3])
    np.testing.assert_array_equal(est.predict(list(queries[3])), want[3])


def test_wrong_shapes_keep_their_errors(est, queries):
    d = queries.shape[1]
    with pytest.raises(ValueError, match=rf"X must have shape \({d},\) or \(n, {d}\), got \({d - 1},\)"):
        est.predict(queries[0, :-1])
    with pytest.raises(ValueError, match=rf"X must have shape \(n, {d}\), got \(3, {d + 1}\)"):
        est.predict(np.ones((3, d + 1), np.float32))
    with pytest.raises(ValueError, match="0 sample"):
        est.predict(np.ones((0, d), np.float32))


# ------------------------------------------------------------------ CPUs and pool
def _read(path):
    with open(path) as f:
        return f.read()


def _cgroup_quota():
    """ceil(quota / period) over this process's cgroup and its ancestors (v2 cpu.max,
    v1 cpu.cfs_quota_us), None when there is none."""
    best = None
    try:
        lines = _read("/proc/self/cgroup").splitlines()
    except OSError:
        return None
    for line in lines:
        _, ctrl, path = line.split(":", 2)
        if ctrl and "cpu" not in ctrl.split(","):
            continue
        while True:
            vals = []
            if not ctrl:
                try:
                    q, p = _read(f"/sys/fs/cgroup{path.rstrip('/')}/cpu.max").split()
                    if q != "max":
                        vals.append(math.ceil(int(q) / int(p)))
                except OSError:
                    pass
            else:
                for root in ("/sys/fs/cgroup/cpu", "/sys/fs/cgroup/cpu,cpuacct"):
                    try:
                        q = int(_read(f"{root}{path.rstrip('/')}/cpu.cfs_quota_us"))
                        p = int(_read(f"{root}{path.rstrip('/')}/cpu.cfs_period_us"))
                        if q > 0:
                            vals.append(math.ceil(q / p))
                    except OSError:
                        pass
            for v in vals:
                best = v if best is None else min(best, v)
            if path in ("", "/"):
                break
            path = path.rsplit("/", 1)[0] or "/"
    return best


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="Linux: sched_getaffinity")
def test_usable_cpus_is_the_affinity_capped_by_the_quota():
    want = len(os.sched_getaffinity(0))
    q = _cgroup_quota()
    if q is not None:
        want = min(want, q)
    assert _core._usable_cpus() == want


CHILD = textwrap.dedent("""\
    import os, sys
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    import numpy as np
    from sasse import _core
    from sasse.estimator import SASSE
    from sasse.synthetic import make_scene
    s = make_scene(400, 300, d=32, seed=1)
    core = SASSE(r=10, n_clusters=2, random_state=0).fit(s.X_train, s.poses_train).core_model()
    X = np.ascontiguousarray(s.X_test, np.float32)
    one = core.predict_batch(X, 1)
    assert (core.predict_batch(X, 0) == one).all() and (core.predict_batch(X, 4) == one).all()
    print(_core._usable_cpus(), _core._batch_threads(10**6, 0), _core._batch_threads(10**6, 8))
    """)


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux: sched_setaffinity")
def test_one_allowed_cpu_means_one_thread():
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["1", "1", "1"]


def test_one_thread_below_the_threshold():
    m = _core._MIN_ROWS_PER_THREAD
    cpus = _core._usable_cpus()
    assert _core._batch_threads(1, 0) == 1
    assert _core._batch_threads(2 * m - 1, 8) == 1
    assert _core._batch_threads(10**6, 1) == 1
    assert _core._batch_threads(10**6, 0) == cpus
    assert _core._batch_threads(10**6, 10**4) == cpus          # capped by the CPUs
    assert _core._batch_threads(2 * m, 0) == min(2, cpus)


def _threads_of_this_process():
    return len(os.listdir("/proc/self/task"))


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="Linux: /proc/self/task")
def test_batches_start_no_thread_per_call(est, scene):
    core = est.core_model()
    X = np.ascontiguousarray(np.tile(scene.X_test, (2, 1)), np.float32)
    want = core.predict_batch(X, 1)
    np.testing.assert_array_equal(core.predict_batch(X, 0), want)     # the pool exists now
    before = _threads_of_this_process()
    for _ in range(20):
        np.testing.assert_array_equal(core.predict_batch(X, 0), want)
    assert _threads_of_this_process() == before


FORKED = textwrap.dedent("""\
    import os, numpy as np
    from sasse.estimator import SASSE
    from sasse.synthetic import make_scene
    s = make_scene(400, 600, d=32, seed=1)
    core = SASSE(r=10, random_state=0).fit(s.X_train, s.poses_train).core_model()
    X = np.ascontiguousarray(np.tile(s.X_test, (4, 1)), np.float32)
    want = core.predict_batch(X, 1)
    assert (core.predict_batch(X, 0) == want).all()      # parent's pool started
    pid = os.fork()
    if pid == 0:
        ok = (core.predict_batch(X, 0) == want).all()    # child: its own pool, no hang
        os._exit(0 if ok else 3)
    _, status = os.waitpid(pid, 0)
    print(os.waitstatus_to_exitcode(status))
    """)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="POSIX fork")
@pytest.mark.slow
def test_a_forked_child_predicts_batches():
    out = subprocess.run([sys.executable, "-c", FORKED], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "0"


# ------------------------------------------------------------------ the bench yardstick
@pytest.mark.skipif("avx2" not in _core._kernel_names(), reason="sasse._bench is built with AVX2 flags")
def test_bench_floor_computes_the_plain_query(scene):
    """The floor of bench/test_bench_floor.py must do the work it stands for: W^T x + c,
    Z^T y + mu, sign decode of the b = 16 words (numpy float64 here)."""
    from sasse import _bench

    e = SASSE(r=30, precision=16, random_state=0).fit(scene.X_train, scene.poses_train)
    p = e.export_arrays("float16")["parts"][0]
    f = _bench.Floor(p["W"], p["c"], p["Z"], p["mu"], 16)
    X = np.ascontiguousarray(scene.X_test[:50], np.float32)
    s = (X.astype(np.float64) @ p["W"] + p["c"]) @ p["Z"] + p["mu"]
    bits = (s > 0).reshape(len(X), 7, 16)
    words = (bits * (1 << np.arange(15, -1, -1))).sum(axis=2).astype(np.uint16)
    want = words.view(np.float16).astype(np.float64)
    got = np.stack([f.predict(x) for x in X])
    clear = np.abs(s).reshape(len(X), 7, 16).min(axis=2) > 1e-3      # no score at float32 noise
    np.testing.assert_array_equal(got[clear], want[clear])
    assert clear.mean() > 0.9
    for half in (False, True):
        g = _bench.ResidentGemv(p["W"], p["c"], half)
        ref = X[0].astype(np.float64) @ p["W"] + p["c"]
        bound = 1026 * U32 * (np.abs(X[0]) @ np.abs(p["W"]) + np.abs(p["c"])) * 1.01
        assert np.all(np.abs(g(X[0]) - ref) <= bound)     # float16 weights: W is half-exact
