"""Range-constrained decoding (sasse/decode.hpp, sasse.decoding): exact against brute
force over all 65,536 half patterns, against an independent digit DP for 32/64-bit
intervals, C++ equal to numpy, and the decoder as a model option stored in the file."""
import functools
import struct
import zlib

import numpy as np
import pytest

import sasse
from sasse import _core, codec, model_io
from sasse import _reference as reference
from sasse._reference import codec as refcodec
from sasse._reference import decoding
from sasse.estimator import SASSE

HALF_WORDS = np.arange(1 << 16, dtype=np.uint64)
with np.errstate(invalid="ignore"):
    HALF_VALUES = HALF_WORDS.astype(np.uint16).view(np.float16).astype(np.float64)
HALF_BITS = codec.words_to_bits(HALF_WORDS[:, None], 16).astype(np.float64) * 2 - 1   # (65536, 16) of +-1
FINITE_HALVES = np.unique(HALF_VALUES[np.isfinite(HALF_VALUES)])


def admissible_halves(lo, hi):
    """Independent membership: finite half values in [largest half <= lo, smallest half >= hi]."""
    below = FINITE_HALVES[FINITE_HALVES <= lo]
    above = FINITE_HALVES[FINITE_HALVES >= hi]
    rd = below.max() if below.size else FINITE_HALVES[0]
    ru = above.min() if above.size else FINITE_HALVES[-1]
    return np.isfinite(HALF_VALUES) & (HALF_VALUES >= rd) & (HALF_VALUES <= ru)


def in_intervals(words, intervals):
    words = np.asarray(words, dtype=np.uint64)
    m = np.zeros(words.shape, bool)
    for a, b in intervals:
        m |= (words >= np.uint64(a)) & (words <= np.uint64(b))
    return m


RANGES_16 = [(0.0, 1.0), (-1.0, 1.0), (-1.0, -0.25), (0.1, 0.3), (-0.3, -0.1), (0.0, 0.0), (-0.0, 0.0),
             (-2.5, 4.0), (1e-7, 2e-7), (-1e-9, 1e-9), (0.2999, 0.3001), (-1e6, 1e6), (7e4, 8e4),
             (-8e4, -7e4), (-70000.0, 3.0), (65504.0, 65504.0), (-3.0, -3.0)]


@pytest.mark.parametrize("lo,hi", RANGES_16)
def test_half_range_is_exactly_the_admissible_words(lo, hi):
    want = admissible_halves(lo, hi)
    for intervals in (_core.ieee_word_range(lo, hi, 16), decoding.ieee_word_range(lo, hi, 16)):
        assert 1 <= len(intervals) <= 2
        np.testing.assert_array_equal(in_intervals(HALF_WORDS, intervals), want)
    assert _core.ieee_word_range(lo, hi, 16) == decoding.ieee_word_range(lo, hi, 16)


@pytest.mark.parametrize("lo,hi", RANGES_16)
def test_range_decoder_is_the_brute_force_argmax_over_all_half_words(lo, hi, rng):
    ok = admissible_halves(lo, hi)
    intervals = decoding.ieee_word_range(lo, hi, 16)
    S = rng.standard_normal((40, 16)).astype(np.float32) * rng.choice([0.05, 1.0, 3.0], size=(40, 1)).astype(np.float32)
    S[:5] = np.sign(S[:5])                       # many exact ties
    S[5, 3:] = 0.0                               # zero scores read as 0 in the free bits
    all_scores = S.astype(np.float64) @ HALF_BITS.T                # (40, 65536)
    all_scores[:, ~ok] = -np.inf
    best = all_scores.max(axis=1)
    np_words = decoding.best_words_in_range(S, 16, intervals)
    for i, s in enumerate(S):
        w = _core.best_word_in_range(s, lo, hi, 16)
        assert w == np_words[i]
        assert ok[w], "decoded word outside the training range"
        assert all_scores[i, w] == pytest.approx(best[i], abs=1e-9)
        winners = np.flatnonzero(all_scores[i] >= best[i] - 1e-9)
        if winners.size == 1:
            assert w == winners[0]
        v = HALF_VALUES[w]
        assert np.isfinite(v)


def test_sign_word_is_kept_when_admissible(rng):
    s = np.array([-1, -1, 1, 1, -1, 1, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1], np.float32)  # 0x3400 = 0.25
    assert _core.best_word_in_range(s, 0.0, 1.0, 16) == 0x3400
    # Out of range (0.25 > 0.2): the decoder moves to the best admissible word.
    w = _core.best_word_in_range(s, 0.0, 0.2, 16)
    assert 0 <= HALF_VALUES[w] <= 0.2


def digit_dp(s, bits, A, B):
    """Independent oracle: max bit score over [A, B] by the textbook digit DP on
    (position, tight-low, tight-high), memoized recursion from the MSB."""
    s = [float(v) for v in s]

    @functools.lru_cache(maxsize=None)
    def f(j, tl, th):
        if j == bits:
            return 0.0
        pos = bits - 1 - j
        a, b = (A >> pos) & 1, (B >> pos) & 1
        best = -np.inf
        for bit in (0, 1):
            if tl and bit < a or th and bit > b:
                continue
            best = max(best, (s[j] if bit else -s[j]) + f(j + 1, tl and bit == a, th and bit == b))
        return best

    return f(0, True, True)


@pytest.mark.parametrize("bits", [1, 2, 3, 5, 8, 11])
def test_interval_argmax_against_brute_force_small_widths(bits, rng):
    words = np.arange(1 << bits, dtype=np.uint64)
    signs = codec.words_to_bits(words[:, None], bits).astype(np.float64) * 2 - 1
    for _ in range(60):
        A, B = sorted(int(v) for v in rng.integers(0, 1 << bits, size=2))
        s = rng.standard_normal(bits).astype(np.float32)
        if rng.random() < 0.3:
            s = np.sign(s).astype(np.float32)
        tot = signs[A:B + 1] @ s.astype(np.float64)
        w, sc = _core.best_word_in_interval(s, bits, A, B)
        nw, ns = decoding.best_words_in_interval(s[None], bits, A, B)
        assert (w, sc) == (int(nw[0]), float(ns[0]))
        assert A <= w <= B
        assert sc == pytest.approx(tot.max(), abs=1e-9)
        assert _core.word_score(s, bits, w) == pytest.approx(tot.max(), abs=1e-9)
        assert w == A + int(np.flatnonzero(tot >= tot.max() - 1e-9)[0])   # ties: smallest word
        assert digit_dp(s, bits, A, B) == pytest.approx(tot.max(), abs=1e-9)


@pytest.mark.parametrize("bits", [32, 64])
def test_interval_argmax_against_digit_dp_wide_words(bits, rng):
    top = (1 << bits) - 1
    for t in range(200):
        A, B = sorted(int(v) for v in rng.integers(0, top, size=2, dtype=np.uint64, endpoint=True))
        if t % 4 == 0:      # bounds sharing a long prefix
            B = A | int(rng.integers(0, 1 << 20))
        s = rng.standard_normal(bits).astype(np.float32)
        w, sc = _core.best_word_in_interval(s, bits, A, B)
        nw, ns = decoding.best_words_in_interval(s[None], bits, A, B)
        assert (w, sc) == (int(nw[0]), float(ns[0]))
        assert A <= w <= B
        assert sc == pytest.approx(digit_dp(s, bits, A, B), abs=1e-9)
        assert _core.word_score(s, bits, w) == pytest.approx(sc, abs=1e-9)


@pytest.mark.parametrize("bits,ftype,utype", [(32, np.float32, np.uint32), (64, np.float64, np.uint64)])
@pytest.mark.parametrize("lo,hi", [(0.0, 1.0), (-1.0, 1.0), (-2.5, -1e-3), (1e-30, 1e-29), (-0.0, 0.0),
                                   (0.1, 0.1), (-1e300, 1e300), (-3.0, 4.0)])
def test_wide_range_membership_matches_values(bits, ftype, utype, lo, hi, rng):
    intervals = _core.ieee_word_range(lo, hi, bits)
    assert intervals == decoding.ieee_word_range(lo, hi, bits)
    fin = np.finfo(ftype)
    with np.errstate(over="ignore"):
        f_lo, f_hi = ftype(lo), ftype(hi)
    # Compare in float64 (NEP 50 would round the Python float to ftype).
    rd = f_lo if float(f_lo) <= lo else np.nextafter(f_lo, ftype(-np.inf))
    ru = f_hi if float(f_hi) >= hi else np.nextafter(f_hi, ftype(np.inf))
    rd, ru = max(float(rd), float(-fin.max)), min(float(ru), float(fin.max))
    # Random words, the interval ends and their neighbours.
    ends = np.array([e + d for a, b in intervals for e in (a, b) for d in (-1, 0, 1)
                     if 0 <= e + d < 2 ** bits], dtype=np.uint64)
    words = np.concatenate([rng.integers(0, 2 ** bits - 1, size=20000, dtype=np.uint64, endpoint=True), ends])
    with np.errstate(invalid="ignore"):
        vals = words.astype(utype).view(ftype).astype(np.float64)
    want = np.isfinite(vals) & (vals >= rd) & (vals <= ru)
    np.testing.assert_array_equal(in_intervals(words, intervals), want)


@pytest.mark.parametrize("bits", [16, 32, 64])
def test_cpp_and_numpy_range_decoders_agree(bits, rng):
    lo = np.array([0.0, -1, -1, -0.2, -2, -3, 1.0])
    hi = np.array([1.0, 1, 0.5, 0.2, 2, 3, 1.5])
    center = np.array([1.0, 0, 0, 0, 0, 0, 1.25])
    L = 7 * bits
    part = _core.Part(np.zeros((4, 1), np.float32), np.zeros(1, np.float32), np.zeros((1, L), np.float32),
                      np.zeros(L, np.float32), lo, hi, center)
    m = _core.Model("ieee", bits, 4, "float32", np.zeros((0, 5), np.float32), [part], decoder="range")
    assert m.decoder == "range"
    S = (rng.standard_normal((300, L)) * rng.choice([0.1, 1, 10], size=(300, 1))).astype(np.float32)
    words = decoding.range_decode_words(S, bits, lo, hi)
    arrays = {"encoding": "ieee", "bits": bits, "decoder": "range"}
    p = {"lo": lo, "hi": hi, "center": center}
    ref = reference.safe_decode(arrays, p, S.astype(np.float64))
    for i in range(S.shape[0]):
        np.testing.assert_allclose(m.decode_scores(S[i], 0), ref[i], rtol=0, atol=1e-15)
        for c in range(7):
            assert _core.best_word_in_range(S[i, c * bits:(c + 1) * bits], lo[c], hi[c], bits) == words[i, c]
    vals = refcodec.ieee_values(words, bits)
    assert np.all(np.isfinite(vals))
    for c in range(7):
        iv = decoding.ieee_word_range(lo[c], hi[c], bits)
        assert in_intervals(words[:, c], iv).all()


@pytest.mark.parametrize("bits", [16, 32, 64])
def test_range_decoder_never_returns_nan_or_out_of_range(bits, rng):
    lo = np.array([0.0, -1, -1, -1, -2, -3, -4])
    hi = np.array([1.0, 1, 1, 1, 2, 3, 4])
    L = 7 * bits
    part = _core.Part(np.zeros((4, 1), np.float32), np.zeros(1, np.float32), np.zeros((1, L), np.float32),
                      np.zeros(L, np.float32), lo, hi, np.r_[1.0, 0, 0, 0, 0, 0, 0])
    m = _core.Model("ieee", bits, 4, "float32", np.zeros((0, 5), np.float32), [part], decoder="range")
    for _ in range(2000):
        s = rng.standard_normal(L).astype(np.float32) * np.float32(rng.choice([1e-3, 1, 1e30]))
        p = m.decode_scores(s, 0)
        assert np.all(np.isfinite(p))
        assert abs(np.linalg.norm(p[:4]) - 1) < 1e-12 and p[0] >= 0
        assert np.all(p[4:] >= lo[4:]) and np.all(p[4:] <= hi[4:])


# ----------------------------------------------------------- the model option
@pytest.fixture(scope="module")
def fitted(scene):
    return SASSE(r=30, n_clusters=2, precision=16, random_state=0).fit(scene.X_train[:1500], scene.poses_train[:1500])


def test_decoder_is_an_inference_option_of_the_estimator(fitted, scene):
    X = scene.X_test[:200]
    sign = fitted.set_params(decoder="sign").predict(X)
    rng_ = fitted.set_params(decoder="range").predict(X)
    assert fitted.core_model().decoder == "range"
    assert not np.array_equal(sign, rng_)
    arrays = fitted.export_arrays("float32")
    assert arrays["decoder"] == "range"
    ref, _, _ = reference.predict(arrays, np.asarray(X, np.float32))
    assert np.mean(np.all(np.abs(ref - rng_) < 1e-5, axis=1)) > 0.97
    fitted.set_params(decoder="sign")


def test_gray_and_continuous_range_decoding_equal_sign(scene):
    X, P = scene.X_train[:1000], scene.poses_train[:1000]
    for enc, b in (("gray", 8), ("continuous", 16)):
        est = SASSE(r=20, encoding=enc, precision=b, random_state=0).fit(X, P)
        a = est.predict(scene.X_test[:200])
        np.testing.assert_array_equal(est.set_params(decoder="range").predict(scene.X_test[:200]), a)


def test_decoder_is_stored_in_the_file_and_loads_back(fitted, scene, tmp_path):
    X = np.ascontiguousarray(scene.X_test[:100], np.float32)
    for dec in codec.DECODERS:
        fitted.set_params(decoder=dec)
        path = fitted.save(tmp_path / f"{dec}.sasse", dtype="float16")
        data = path.read_bytes()
        assert struct.unpack_from("<HH", data, 4) == model_io.FORMAT_VERSION == (1, 2)
        assert data[27] == codec.DECODERS.index(dec)
        m = sasse.Model.load(path)
        assert m.decoder == dec
        assert model_io.describe(path)["decoder"] == dec
        np.testing.assert_array_equal(m.predict_batch(X), fitted.core_model("float16").predict_batch(X))
    # What a 1.0 reader does with a range file: byte 27 ignored, i.e. sign decoding.
    as_sign = bytearray(data)
    as_sign[27] = 0
    as_sign[60:64] = struct.pack("<I", zlib.crc32(bytes(as_sign[:60])))
    m = _core.Model.from_bytes(bytes(as_sign))
    assert m.decoder == "sign"
    np.testing.assert_array_equal(m.predict_batch(X), fitted.set_params(decoder="sign").core_model("float16").predict_batch(X))


def test_unknown_decoder_byte_is_refused(fitted, tmp_path):
    data = bytearray(fitted.save(tmp_path / "m.sasse").read_bytes())
    data[27] = 2
    data[60:64] = struct.pack("<I", zlib.crc32(bytes(data[:60])))
    with pytest.raises(sasse.FormatError, match=r"byte 27: decoder: expected 0 \(sign\) or 1 \(range\), found 2$"):
        _core.Model.from_bytes(bytes(data), "<t>")


def test_golden_v1_reads_as_sign_decoder():
    m = sasse.Model.load(model_io.Path(__file__).parent / "data" / "golden_v1.sasse")
    assert m.decoder == "sign"


# ------------------------------------------------------------------ bad input
def test_bad_decoder_names_are_errors(scene):
    with pytest.raises(ValueError, match=r"decoder must be one of \('sign', 'range'\), got 'exact'"):
        SASSE(decoder="exact").fit(scene.X_train[:200], scene.poses_train[:200])
    part = _core.Part(np.zeros((4, 1), np.float32), np.zeros(1, np.float32), np.zeros((1, 112), np.float32),
                      np.zeros(112, np.float32), np.zeros(7), np.ones(7), np.r_[1.0, 0, 0, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="decoder must be 'sign' or 'range', got 'Range'"):
        _core.Model("ieee", 16, 4, "float32", np.zeros((0, 5), np.float32), [part], decoder="Range")
    with pytest.raises(ValueError, match=r"decoder must be one of"):
        codec.check_decoder(None)


def test_decoder_set_after_fit_is_checked_at_predict(fitted, scene):
    fitted.set_params(decoder="nearest")
    try:
        with pytest.raises(ValueError, match="decoder must be one of .* got 'nearest'"):
            fitted.predict(scene.X_test[:3])
    finally:
        fitted.set_params(decoder="sign")


@pytest.mark.parametrize("call,exc,msg", [
    (lambda: _core.ieee_word_range(1.0, 0.0, 16), ValueError, r"range needs lo <= hi, got \[1\.0+, 0\.0+\]"),
    (lambda: _core.ieee_word_range(0.0, np.nan, 16), ValueError, "range bounds must be finite"),
    (lambda: _core.ieee_word_range(0.0, 1.0, 8), ValueError, "ieee precision must be 16, 32 or 64 bits, got 8"),
    (lambda: decoding.ieee_word_range(1.0, 0.0, 16), ValueError, r"range needs lo <= hi, got \[1\.0, 0\.0\]"),
    (lambda: decoding.ieee_word_range(0.0, np.inf, 32), ValueError, "range bounds must be finite"),
    (lambda: decoding.ieee_word_range(0.0, 1.0, 8), ValueError, "ieee precision must be 16, 32 or 64 bits, got 8"),
    (lambda: _core.best_word_in_interval(np.zeros(15, np.float32), 16, 0, 5), ValueError,
     r"scores must have shape \(16,\), got 1-D array of 15 entries"),
    (lambda: _core.best_word_in_interval(np.zeros(16, np.float32), 16, 9, 5), ValueError,
     r"interval needs first <= last, got \[9, 5\]"),
    (lambda: _core.best_word_in_interval(np.zeros(16, np.float32), 16, 0, 1 << 16), ValueError,
     "last must fit in 16 bits"),
    (lambda: _core.word_score(np.zeros((2, 8), np.float32), 16, 0), ValueError, r"scores must have shape \(16,\)"),
    (lambda: decoding.best_words_in_interval(np.zeros((3, 15)), 16, 0, 5), ValueError,
     r"scores must have shape \(n, 16\), got \(3, 15\)"),
    (lambda: decoding.best_words_in_interval(np.zeros((3, 16)), 16, 9, 5), ValueError,
     r"interval must satisfy 0 <= first <= last < 2\^16, got \[9, 5\]"),
    (lambda: decoding.best_words_in_interval(np.zeros((3, 4), complex), 4, 0, 5), TypeError,
     "scores must be a real array, got dtype complex128"),
    (lambda: decoding.best_words_in_interval(np.full((3, 4), np.nan), 4, 0, 5), ValueError, "scores must be finite"),
    (lambda: decoding.best_words_in_range(np.zeros((3, 16)), 16, []), ValueError, "intervals must hold at least one"),
    (lambda: decoding.range_decode_words(np.zeros((3, 112)), 16, np.zeros(6), np.ones(7)), ValueError,
     r"lo and hi must have shape \(7,\), got \(6,\) and \(7,\)"),
    (lambda: decoding.range_decode_words(np.zeros((3, 110)), 16, np.zeros(7), np.ones(7)), ValueError,
     r"scores must have shape \(n, 112\), got \(3, 110\)"),
    (lambda: decoding.word_scores(np.zeros((3, 16)), 16, np.zeros(2, np.uint64)), ValueError,
     r"words must have shape \(3,\), got \(2,\)"),
])
def test_decoder_functions_validate_input(call, exc, msg):
    with pytest.raises(exc, match=msg):
        call()
