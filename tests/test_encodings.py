"""The encoding table (``sasse/encoding.hpp``, ``sasse._core.encodings()``): every row is
validated the same way by the C++ model, the file reader and Python; every row has an
encoder and a numpy mirror that agree with the core; the confidence stays in (0, 1]
for every row on far-off inputs; production code never imports ``sasse._reference``."""
import pkgutil
import re
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import rankdata

import sasse
from sasse import _core, codec, model_io
from sasse import _reference as reference
from sasse._reference import model as reference_model
from sasse.estimator import MIN_PART_SAMPLES, PartTooSmallError, SASSE
from sasse.synthetic import make_scene

ROWS = _core.encodings()
NAMES = [row["name"] for row in ROWS]
TINY = np.finfo(np.float64).tiny

#: The documented rules (docs/architecture.md, "Encodings"), written out independently
#: of the table.
DOCUMENTED_BITS = {"ieee": {16, 32, 64}, "gray": set(range(1, 33)), "continuous": {0},
                   "thermometer": set(range(1, 65))}
#: One valid b per encoding for the fitted models below.
FIT_BITS = {"ieee": 16, "gray": 8, "continuous": 0, "thermometer": 16}


def test_table_rows_are_in_code_order_and_match_the_documented_rules():
    assert [row["code"] for row in ROWS] == list(range(len(ROWS)))
    assert NAMES == ["ieee", "gray", "continuous", "thermometer"]
    assert codec.ENCODINGS == tuple(NAMES)
    assert codec.ENCODING_CODES == {row["name"]: row["code"] for row in ROWS}
    for row in ROWS:
        assert set(row["valid_bits"]) == DOCUMENTED_BITS[row["name"]]
        width = 1 if row["name"] == "continuous" else None
        assert all(w == (width or b) for b, w in row["label_width"].items())
    assert [row["name"] for row in ROWS if row["range_decoder"]] == ["ieee"]
    assert [row["name"] for row in ROWS if row["words"]] == ["ieee", "gray"]


def test_every_row_has_a_python_encoder():
    assert set(codec._ENCODERS) == set(NAMES)


def _tiny_model(enc, bits):
    L = 7 * (1 if enc == "continuous" else max(bits, 1))
    part = _core.Part(np.zeros((4, 1), np.float32), np.zeros(1, np.float32), np.zeros((1, L), np.float32),
                      np.zeros(L, np.float32), np.r_[0.0, -1, -1, -1, -2, -3, -4], np.r_[1.0, 1, 1, 1, 2, 3, 4],
                      np.r_[1.0, 0, 0, 0, 0, 0, 0])
    return _core.Model(enc, bits, 4, "float32", np.zeros((0, 5), np.float32), [part])


@pytest.mark.parametrize("enc", NAMES)
def test_model_and_python_accept_exactly_the_documented_bits(enc):
    for bits in range(0, 70):
        ok = bits in DOCUMENTED_BITS[enc]
        if ok:
            assert _tiny_model(enc, bits).label_dim == codec.label_dim(enc, bits)
        else:
            with pytest.raises(ValueError, match=rf"{enc} encoding needs bits in .*, got {bits}$"):
                _tiny_model(enc, bits)
        if enc != "continuous":          # continuous ignores the precision
            if ok:
                assert codec.check_precision(enc, bits) == bits
            else:
                for f in (codec.check_precision, codec.label_dim):
                    with pytest.raises(ValueError, match=rf"precision must be .* for encoding='{enc}', got {bits}$"):
                        f(enc, bits)


@pytest.fixture(scope="module")
def small():
    return make_scene(600, 200, d=64, seed=1)


@pytest.fixture(scope="module")
def fitted(small):
    out = {}
    for enc in NAMES:
        for k in (1, 4):
            kw = dict(encoding=enc, n_clusters=k, random_state=0)
            if enc != "continuous":
                kw.update(precision=FIT_BITS[enc], r=20)
            out[enc, k] = SASSE(**kw).fit(small.X_train, small.poses_train)
    return out


@pytest.mark.parametrize("enc", NAMES)
@pytest.mark.slow
def test_reader_rejects_bits_outside_each_rows_rule(fitted, enc):
    data = bytearray(model_io.encode_model(fitted[enc, 1].export_arrays("float32")))
    bad = 0 if enc != "continuous" else 3
    data[20:24] = bad.to_bytes(4, "little")
    struct.pack_into("<I", data, 60, zlib.crc32(bytes(data[:60])))     # header CRC-32 of the edit
    prose = {"ieee": "16, 32 or 64", "gray": "1..32", "continuous": "0", "thermometer": "1..64"}[enc]
    with pytest.raises(sasse.FormatError, match=rf"byte 20: bits: expected {prose} for this encoding, found {bad}$"):
        _core.Model.from_bytes(bytes(data))


@pytest.mark.parametrize("enc", NAMES)
@pytest.mark.parametrize("k", [1, 4])
def test_core_decode_equals_numpy_mirror_for_every_row(fitted, small, enc, k):
    est = fitted[enc, k]
    X = np.ascontiguousarray(small.X_test, np.float32)
    core = est.core_model("float32")
    parts, S = core.decision_batch(X)
    arrays = est.export_arrays("float32")
    got = np.array([core.decode_scores(s, int(j)) for s, j in zip(S, parts)])
    want = np.concatenate([reference.safe_decode(arrays, arrays["parts"][j], S[i][None].astype(np.float64))
                           for i, j in enumerate(parts)])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def _far_inputs(small, rng):
    d = small.X_test.shape[1]
    return {
        "scaled 1e6": small.X_test[:40] * 1e6,
        "random 1e12": rng.standard_normal((40, d)) * 1e12,
        "random 1e30": rng.standard_normal((40, d)) * 1e30,
        "random 3e37": rng.standard_normal((40, d)) * 3e37,   # float32 scores overflow to Inf/NaN
    }


@pytest.mark.parametrize("enc", NAMES)
@pytest.mark.parametrize("k", [1, 4])
def test_confidence_stays_in_0_1_on_far_off_inputs(fitted, small, enc, k):
    est = fitted[enc, k]
    core = est.core_model("float32")
    arrays = est.export_arrays("float32")
    rng = np.random.default_rng(7)
    for what, X in _far_inputs(small, rng).items():
        X = np.ascontiguousarray(X, np.float32)
        poses, conf = est.predict_with_confidence(X)
        assert np.isfinite(poses).all(), what
        assert np.all((conf >= TINY) & (conf <= 1.0)), (what, conf.min(), conf.max())
        single = np.array([core.predict_with_confidence(x)[1] for x in X[:5]])
        assert np.all((single >= TINY) & (single <= 1.0)), what
        if what == "random 3e37":          # no overflow in the float64 mirror to compare
            # Rows whose float32 scores overflowed (single-row products, as decision_batch;
            # the blocked GEMM of the batch path sums in another order) get the floor.
            bad = ~np.isfinite(core.decision_batch(X)[1]).all(axis=1)
            one = np.array([core.predict_with_confidence(x)[1] for x in X])
            assert bad.any() and np.all(one[bad] == TINY)
            continue
        ref = reference.predict_with_confidence(arrays, X.astype(np.float64))[1]
        assert np.all((ref >= TINY) & (ref <= 1.0)), what
        # The same score rows and margins through both: equal.
        parts, S = core.decision_batch(X)
        m = reference.router_margin(arrays, X.astype(np.float64))
        for s, j, mi in zip(S[:10], parts[:10], m[:10]):
            want = reference.confidence(arrays, arrays["parts"][j], s[None].astype(np.float64), np.array([mi]))[0]
            assert core.confidence(s, int(j), float(mi)) == pytest.approx(want, rel=1e-12, abs=0)


def _old_formula(arrays, X, monkeypatch):
    """The confidence without the floor: exp(-u) (1 - exp(-2 m) / 2), as before."""
    with monkeypatch.context() as mp:
        mp.setattr(reference_model, "CONFIDENCE_FLOOR", 0.0)
        return reference.predict_with_confidence(arrays, X)[1]


@pytest.mark.parametrize("enc", NAMES)
@pytest.mark.parametrize("k", [1, 4])
def test_floor_leaves_ordinary_confidences_and_their_ranking_unchanged(fitted, small, enc, k, monkeypatch):
    est = fitted[enc, k]
    arrays = est.export_arrays(est.dtype)          # what the estimator's core predicts with
    X = small.X_test.astype(np.float64)
    old = _old_formula(arrays, X, monkeypatch)
    new = reference.predict_with_confidence(arrays, X)[1]
    assert np.all(old >= TINY)                  # ordinary inputs never reach the floor
    np.testing.assert_array_equal(new, old)
    np.testing.assert_array_equal(rankdata(new), rankdata(old))
    conf = est.predict_with_confidence(np.ascontiguousarray(X, np.float32))[1]
    close = np.abs(conf - new) <= 1e-4 * np.maximum(new, 1e-3)
    assert close.mean() > 0.95                  # float32 core vs float64 mirror


@pytest.mark.parametrize("enc", ["thermometer", "continuous"])
def test_old_formula_underflowed_where_the_floor_now_holds(fitted, small, enc, monkeypatch):
    arrays = fitted[enc, 4].export_arrays("float32")
    X = small.X_test[:40] * 1e6
    old = _old_formula(arrays, X, monkeypatch)
    assert np.any(old < TINY)                   # the old bug: 0.0 or subnormal
    new = reference.predict_with_confidence(arrays, X)[1]
    assert np.all(new[old < TINY] == TINY)


def test_part_too_small_is_a_typed_error_with_fields():
    sc = make_scene(400, 100, d=64, seed=1)
    X = sc.X_train.copy()
    X[:3] += 100.0            # three far outliers become their own k-means cluster
    with pytest.raises(PartTooSmallError, match=r"cluster (\d) received 3 training samples") as info:
        SASSE(r=10, n_clusters=2, random_state=0).fit(X, sc.poses_train)
    e = info.value
    assert isinstance(e, ValueError) and sasse.PartTooSmallError is PartTooSmallError
    assert (e.size, e.minimum, e.n_clusters) == (3, MIN_PART_SAMPLES, 2) and e.part in (0, 1)
    import pickle
    back = pickle.loads(pickle.dumps(e))
    assert (back.part, back.size, back.minimum, back.n_clusters, str(back)) == \
        (e.part, e.size, e.minimum, e.n_clusters, str(e))


def test_experiment_context_lowers_k_on_part_too_small_only(small):
    from sasse.experiments.context import Context
    calls = []

    class Ctx(Context):
        def __init__(self):
            pass

        def evaluate_sasse(self, **p):
            calls.append(p["n_clusters"])
            err = PartTooSmallError(0, 3, MIN_PART_SAMPLES, p["n_clusters"]) if p["n_clusters"] > 1 else None
            return {"status": f"refused: {err}" if err else "ok", "_error": err}

    assert Ctx().default_sasse()["status"] == "ok"
    assert calls == [4, 2, 1]
    calls.clear()

    class Other(Ctx):
        def evaluate_sasse(self, **p):
            calls.append(p["n_clusters"])
            err = ValueError("each cluster needs at least 10 (but another error)")
            return {"status": f"refused: {err}", "_error": err}

    assert Other().default_sasse()["status"].startswith("refused")
    assert calls == [4]                           # not retried: the message is not read


def _production_modules():
    root = Path(sasse.__file__).parent
    names = []
    for m in pkgutil.walk_packages([str(root)], prefix="sasse."):
        if m.name.startswith("sasse._reference") or m.name == "sasse.__main__":
            continue
        names.append(m.name)
    return root, names


@pytest.mark.slow
def test_production_code_never_imports_the_reference():
    root, names = _production_modules()
    assert "sasse.estimator" in names and "sasse.experiments.context" in names
    code = ("import importlib, sys\n"
            f"for n in {names!r}:\n    importlib.import_module(n)\n"
            "print('sasse._reference' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
    for f in root.rglob("*.py"):
        if "_reference" in f.relative_to(root).parts:
            continue
        imports = re.findall(r"^\s*(?:from|import)\s+sasse[\w.]*\s*(?:import\s+)?.*_reference", f.read_text(), re.M)
        assert not imports, f"{f} imports the reference: {imports}"
