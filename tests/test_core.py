"""The C++ inference core against the numpy reference and against closed forms."""
import threading

import numpy as np
import pytest

from sasse import _core, codec
from sasse import _reference as reference
from sasse._reference import codec as refcodec
from sasse.estimator import SASSE

U32 = 2.0 ** -24  # unit roundoff of float32


@pytest.fixture(scope="module")
def fitted(scene):
    return {
        "ieee": SASSE(r=50, n_clusters=4, precision=16, random_state=0).fit(scene.X_train, scene.poses_train),
        "gray": SASSE(r=40, n_clusters=2, encoding="gray", precision=10, random_state=0).fit(scene.X_train, scene.poses_train),
        "continuous": SASSE(n_clusters=3, encoding="continuous", random_state=0).fit(scene.X_train, scene.poses_train),
        "thermometer": SASSE(r=40, n_clusters=2, encoding="thermometer", precision=32,
                             random_state=0).fit(scene.X_train, scene.poses_train),
        "ieee64": SASSE(r=60, precision=64, random_state=0).fit(scene.X_train[:800], scene.poses_train[:800]),
    }


@pytest.mark.parametrize("kernel", _core._kernel_names())
@pytest.mark.parametrize("n,m,q", [(1, 1, 1), (7, 3, 1), (1024, 50, 1), (9, 113, 5), (1024, 50, 64),
                                   (8, 7, 3), (16, 2, 4), (50, 112, 4), (50, 448, 9), (3, 65, 1)])
def test_kernels_match_float64_matmul(kernel, n, m, q, rng):
    B = rng.standard_normal((n, m)).astype(np.float32)
    X = rng.standard_normal((q, n)).astype(np.float32)
    b = rng.standard_normal(m).astype(np.float32)
    got = _core._kernel_gemm(B, X, b, kernel)
    ref = X.astype(np.float64) @ B.astype(np.float64) + b
    bound = (n + 1) * U32 * (np.abs(X) @ np.abs(B) + np.abs(b)) * 1.01 + 1e-30
    assert np.all(np.abs(got - ref) <= bound)


def _score_error_bound(arrays, parts, X):
    """First-order bound on |float32 score - exact score| for each score."""
    out = np.zeros((X.shape[0], codec.label_dim(arrays["encoding"], arrays["bits"])))
    for j, p in enumerate(arrays["parts"]):
        rows = parts == j
        ax = np.abs(X[rows].astype(np.float64))
        W, Z = np.abs(p["W"].astype(np.float64)), np.abs(p["Z"].astype(np.float64))
        d, r = W.shape
        y = np.abs(reference.scores({**p, "Z": np.eye(r, dtype=np.float32), "mu": np.zeros(r, np.float32)}, X[rows]))
        ey = (d + 1) * U32 * (ax @ W + np.abs(p["c"])) * 1.01
        out[rows] = (r + 1) * U32 * ((y + ey) @ Z + np.abs(p["mu"])) * 1.01 + ey @ Z
    return out


@pytest.mark.parametrize("name", ["ieee", "gray", "ieee64", "thermometer"])
@pytest.mark.parametrize("dtype", ["float32", "float16"])
def test_cpp_bits_equal_numpy_reference(fitted, scene, name, dtype):
    est = fitted[name]
    arrays = est.export_arrays(dtype)
    core = est.core_model(dtype)
    X = np.ascontiguousarray(scene.X_test, dtype=np.float32)
    parts, S = core.decision_batch(X)
    ref_pose, ref_parts, ref_S = reference.predict(arrays, X)
    # Routing: equal except where the reference's two best router scores tie within rounding.
    np.testing.assert_array_equal(parts, ref_parts)
    bits, ref_bits = refcodec.scores_to_bits(S), refcodec.scores_to_bits(ref_S)
    differ = bits != ref_bits
    # A bit may differ only where its exact score is within float32 rounding of 0.
    bound = _score_error_bound(arrays, ref_parts, X)
    assert np.all(np.abs(ref_S[differ]) <= bound[differ]), "bit differs on a score far from 0"
    assert differ.mean() < 1e-3
    # Where all bits of a row agree, the decoded poses agree.
    same = ~differ.any(axis=1)
    assert same.mean() > 0.9
    np.testing.assert_allclose(core.predict_batch(X)[same], ref_pose[same], rtol=0, atol=1e-12)


def test_continuous_core_equals_reference(fitted, scene):
    est = fitted["continuous"]
    X = np.ascontiguousarray(scene.X_test, dtype=np.float32)
    ref_pose, _, _ = reference.predict(est.export_arrays(est.dtype), X)
    np.testing.assert_allclose(est.predict(X), ref_pose, atol=1e-5)


def test_single_and_batch_predictions_agree(fitted, scene):
    X = np.ascontiguousarray(scene.X_test[:300], dtype=np.float32)
    for est in fitted.values():
        core = est.core_model("float32")
        single = np.array([core.predict(x) for x in X])
        np.testing.assert_allclose(core.predict_batch(X, num_threads=1), single, atol=1e-6)
        np.testing.assert_array_equal(core.predict_batch(X, num_threads=1), core.predict_batch(X, num_threads=2))
        np.testing.assert_array_equal([core.route(x) for x in X], core.decision_batch(X)[0])


def test_concurrent_predict_on_one_model(fitted, scene):
    core = fitted["ieee"].core_model("float32")
    X = np.ascontiguousarray(np.tile(scene.X_test, (3, 1)), dtype=np.float32)
    expected = core.predict_batch(X, num_threads=1)
    results = [None] * 6
    def run(i):
        results[i] = core.predict_batch(X, num_threads=2)
    threads = [threading.Thread(target=run, args=(i,)) for i in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for r in results:
        np.testing.assert_array_equal(r, expected)


def _part_decoder(enc="ieee", bits=16, lo=None, hi=None, center=None):
    L = codec.label_dim(enc, bits)
    lo = np.array([0.0, -1, -1, -1, -2, -3, -4]) if lo is None else lo
    hi = np.array([1.0, 1, 1, 1, 2, 3, 4]) if hi is None else hi
    center = np.array([1.0, 0, 0, 0, 0.5, 0.25, 0.125]) if center is None else center
    part = _core.Part(np.zeros((4, 1), np.float32), np.zeros(1, np.float32), np.zeros((1, L), np.float32),
                      np.zeros(L, np.float32), lo, hi, center)
    return _core.Model(enc, bits, 4, "float32", np.zeros((0, 5), np.float32), [part])


def _scores_for(words, bits=16):
    return (2.0 * codec.words_to_bits(np.asarray(words, np.uint64)[None], bits)[0] - 1).astype(np.float32)


def test_safe_decode_nan_inf_and_zero_quaternion():
    m = _part_decoder()
    nan16, inf16, ninf16 = 0x7E00, 0x7C00, 0xFC00
    one, half = 0x3C00, 0x3800
    # qw = NaN -> center qw (1.0); tx = +Inf -> hi; ty = -Inf -> lo; tz = 100.0 -> hi
    hundred = int(np.float16(100.0).view(np.uint16))
    p = m.decode_scores(_scores_for([nan16, 0, 0, 0, inf16, ninf16, hundred]), 0)
    np.testing.assert_array_equal(p, [1.0, 0, 0, 0, 2.0, -3.0, 4.0])
    # all-zero quaternion falls back to the centre rotation
    p = m.decode_scores(_scores_for([0, 0, 0, 0, one, half, 0]), 0)
    np.testing.assert_array_equal(p, [1.0, 0, 0, 0, 1.0, 0.5, 0.0])
    # a non-unit quaternion is renormalized
    p = m.decode_scores(_scores_for([half, half, 0, 0, 0, 0, 0]), 0)
    np.testing.assert_allclose(p[:4], [np.sqrt(0.5), np.sqrt(0.5), 0, 0])


@pytest.mark.parametrize("enc,bits", [("ieee", 16), ("ieee", 32), ("ieee", 64), ("gray", 8), ("continuous", 0),
                                      ("thermometer", 64)])
def test_decode_never_returns_nan(enc, bits, rng):
    m = _part_decoder(enc, bits)
    lo, hi = np.array([0.0, -1, -1, -1, -2, -3, -4]), np.array([1.0, 1, 1, 1, 2, 3, 4])
    for _ in range(3000):
        s = rng.standard_normal(m.label_dim).astype(np.float32) * rng.choice([1e-3, 1, 1e30])
        p = m.decode_scores(s, 0)
        assert np.all(np.isfinite(p))
        assert abs(np.linalg.norm(p[:4]) - 1) < 1e-12 and p[0] >= 0
        assert np.all(p[4:] >= lo[4:]) and np.all(p[4:] <= hi[4:])


def test_input_errors_are_value_errors(fitted):
    core = fitted["ieee"].core_model("float32")
    with pytest.raises(ValueError, match="x must have 256 elements, got 255"):
        core.predict(np.zeros(255, np.float32))
    with pytest.raises(ValueError, match=r"X must have shape \(n, 256\), got \(3, 100\)"):
        core.predict_batch(np.zeros((3, 100), np.float32))
    x = np.zeros(256, np.float32)
    x[7] = np.nan
    with pytest.raises(ValueError, match="finite"):
        core.predict(x)
    X = np.zeros((5, 256), np.float32)
    X[3, 0] = np.inf
    with pytest.raises(ValueError, match="row 3"):
        core.predict_batch(X)
    with pytest.raises(ValueError, match="part must be in"):
        core.scores(np.zeros(256, np.float32), 9)


def _valid_part(d=4, r=2, L=112):
    return dict(W=np.zeros((d, r), np.float32), c=np.zeros(r, np.float32), Z=np.zeros((r, L), np.float32),
                mu=np.zeros(L, np.float32), lo=np.zeros(7), hi=np.ones(7), center=np.r_[1.0, 0, 0, 0, 0, 0, 0])


@pytest.mark.parametrize("change,msg", [
    (dict(bits=8), r"ieee encoding needs bits in \{16, 32, 64\}, got 8"),
    (dict(part=dict(W=np.zeros((5, 2), np.float32))), r"part 0: W must have shape \(4, r\).*got \(5, 2\)"),
    (dict(part=dict(c=np.zeros(3, np.float32))), "part 0: c must have 2 entries, got 3"),
    (dict(part=dict(Z=np.zeros((2, 100), np.float32))), r"part 0: Z must have shape \(2, 112\), got \(2, 100\)"),
    (dict(part=dict(mu=np.zeros(5, np.float32))), "part 0: mu must have 112 entries"),
    (dict(part=dict(lo=np.full(7, 2.0))), "lo must be <= hi"),
    (dict(part=dict(center=np.r_[2.0, 0, 0, 0, 0, 0, 0])), "center quaternion must have unit norm"),
    (dict(part=dict(W=np.full((4, 2), np.nan, np.float32))), "W must be finite"),
    (dict(storage="float16", part=dict(W=np.full((4, 2), 0.1, np.float32))), "not float16"),
    (dict(router=np.zeros((1, 5), np.float32)), r"router must have shape \(0, 0\) for 1 parts, got \(1, 5\)"),
    (dict(storage="float8"), "storage dtype must be 'float16' or 'float32'"),
    (dict(encoding="binary"), "encoding must be 'ieee', 'gray', 'continuous' or 'thermometer'"),
    (dict(encoding="thermometer", bits=65), r"thermometer encoding needs bits in \[1, 64\], got 65"),
])
def test_model_construction_is_validated(change, msg):
    part = {**_valid_part(), **change.get("part", {})}
    args = dict(encoding=change.get("encoding", "ieee"), bits=change.get("bits", 16), dim=4,
                storage=change.get("storage", "float32"), router=change.get("router", np.zeros((0, 0), np.float32)))
    with pytest.raises(ValueError, match=msg):
        _core.Model(**args, parts=[_core.Part(**part)])


def test_storage_matches_paper_formula(fitted):
    est = fitted["ieee"]
    k, r, d, b = 4, 50, 256, 16
    assert list(est.r_) == [r] * k
    s64 = est.storage_bytes(as_float64=True)
    assert s64["W"] + s64["Z"] + s64["router"] == 8 * (k * r * (d + 7 * b) + (k - 1) * (d + 1))
    s16 = est.storage_bytes("float16")
    assert s16["W"] == 2 * k * d * r and s16["Z"] == 2 * k * r * 7 * b and s16["router"] == 2 * (k - 1) * (d + 1)
    assert s16["biases"] == 4 * k * (r + 7 * b) and s16["bounds"] == k * 3 * 7 * 8
    assert s16["total"] == sum(v for key, v in s16.items() if key != "total")
    s32 = est.storage_bytes("float32")
    assert s32["W"] == 2 * s16["W"]


def test_kernel_in_use_is_reported(fitted):
    assert fitted["ieee"].core_model().kernel in _core._kernel_names()


def test_predict_accepts_any_float_vector_or_matrix(fitted, scene):
    core = fitted["ieee"].core_model("float32")
    x32 = np.ascontiguousarray(scene.X_test[0], dtype=np.float32)
    want = core.predict(x32)
    np.testing.assert_array_equal(core.predict(x32.astype(np.float64)), want)
    strided = np.zeros(512, np.float32)
    strided[::2] = x32
    np.testing.assert_array_equal(core.predict(strided[::2]), want)
    np.testing.assert_array_equal(core.predict(np.stack([x32, x32])), np.stack([want, want]))
    with pytest.raises(ValueError, match=r"x must have shape \(256,\) or \(n, 256\), got 3 dimensions"):
        core.predict(np.zeros((2, 1, 256), np.float32))
