"""Bit codecs: C++ decoders against numpy, exhaustively for half precision."""
import numpy as np
import pytest

from sasse import _core, codec
from sasse._reference import codec as refcodec

ALL_HALF = np.arange(1 << 16, dtype=np.uint32).astype(np.uint16)


def _numpy_class(f16):
    f = f16.astype(np.float64)
    cls = np.full(f.shape, 2, dtype=np.uint8)            # normal
    cls[f == 0] = 0
    cls[(f != 0) & (np.abs(f) < np.finfo(np.float16).tiny)] = 1
    cls[np.isinf(f)] = 3
    cls[np.isnan(f)] = 4
    return cls


def test_half_to_float_bit_exact_for_all_patterns():
    ref = ALL_HALF.view(np.float16).astype(np.float32)
    got = _core.half_to_float(ALL_HALF)
    nan = np.isnan(ref)
    assert nan.sum() == 2 * 1023 * 1  # 2 signs x 1023 non-zero mantissas
    np.testing.assert_array_equal(np.isnan(got), nan)
    np.testing.assert_array_equal(got.view(np.uint32)[~nan], ref.view(np.uint32)[~nan])
    # NaNs keep their sign
    np.testing.assert_array_equal(np.signbit(got[nan]), np.signbit(ref[nan]))


def test_half_classification_matches_numpy():
    cls = _core.classify_half(ALL_HALF)
    np.testing.assert_array_equal(cls, _numpy_class(ALL_HALF.view(np.float16)))
    # subnormals, both zeros and both infinities are all present
    assert np.count_nonzero(cls == 1) == 2 * 1023
    assert np.count_nonzero(cls == 0) == 2
    assert np.count_nonzero(cls == 3) == 2


def test_signed_zero_and_smallest_subnormal():
    got = _core.half_to_float(np.array([0x0000, 0x8000, 0x0001, 0x8001, 0x03FF, 0x7C00, 0xFC00],
                                       dtype=np.uint16))
    assert got[0] == 0 and not np.signbit(got[0])
    assert got[1] == 0 and np.signbit(got[1])
    assert got[2] == 2.0 ** -24 and got[3] == -(2.0 ** -24)
    assert got[4] == 1023 * 2.0 ** -24
    assert np.isposinf(got[5]) and np.isneginf(got[6])


@pytest.mark.parametrize("kernel", _core._kernel_names())
def test_half_kernels_agree_with_scalar(kernel):
    ref = _core.half_to_float(ALL_HALF)
    got = _core._kernel_half_to_float(ALL_HALF, kernel)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
    ok = ~np.isnan(ref)
    np.testing.assert_array_equal(got.view(np.uint32)[ok], ref.view(np.uint32)[ok])


def test_float_to_half_matches_numpy_rounding(rng):
    special = np.array([0.0, -0.0, 65504.0, 65520.0, 1e6, -1e6, 2.0 ** -24, 2.0 ** -25,
                        3 * 2.0 ** -26, 2.0 ** -14, np.inf, -np.inf, 1 + 2.0 ** -11,
                        1 + 3 * 2.0 ** -11], dtype=np.float32)
    vals = np.concatenate([special, (rng.standard_normal(200000) * 10.0 ** rng.uniform(-9, 5, 200000)).astype(np.float32)])
    got = _core.float_to_half(vals)
    with np.errstate(over="ignore"):
        ref = vals.astype(np.float16).view(np.uint16)
    np.testing.assert_array_equal(got, ref)
    assert np.isnan(_core.half_to_float(_core.float_to_half(np.array([np.nan], np.float32))))[0]


def test_float_and_double_patterns_roundtrip(rng):
    u32 = rng.integers(0, 2 ** 32, size=100000, dtype=np.uint64).astype(np.uint32)
    f = _core.bits_to_float(u32)
    ref = u32.view(np.float32)
    nan = np.isnan(ref)
    np.testing.assert_array_equal(np.isnan(f), nan)
    np.testing.assert_array_equal(f.view(np.uint32)[~nan], u32[~nan])
    u64 = rng.integers(0, 2 ** 63, size=100000, dtype=np.uint64) * np.uint64(2) + rng.integers(0, 2, 100000, dtype=np.uint64)
    g = _core.bits_to_double(u64)
    ref = u64.view(np.float64)
    nan = np.isnan(ref)
    np.testing.assert_array_equal(np.isnan(g), nan)
    np.testing.assert_array_equal(g.view(np.uint64)[~nan], u64[~nan])


def test_msb_first_layout_hand_example():
    # 1.0 in binary16 is 0x3C00 = 0011 1100 0000 0000; -2.0 is 0xC000.
    P = np.array([[1.0, -2.0, 0.0, 0.5, 0.0, 0.0, 0.0]])
    b = codec.words_to_bits(codec.ieee_words(P, 16), 16)
    assert b.shape == (1, 112)
    assert "".join(map(str, b[0, :16])) == "0011110000000000"
    assert "".join(map(str, b[0, 16:32])) == "1100000000000000"
    labels = codec.encode(P, "ieee", 16)
    np.testing.assert_array_equal(labels, 2 * b.astype(np.int8) - 1)


@pytest.mark.parametrize("bits", [16, 32, 64])
def test_ieee_encode_decode_roundtrip(bits, rng):
    P = rng.uniform(-3, 3, size=(500, 7))
    labels = codec.encode(P, "ieee", bits)
    back = refcodec.decode_bits(refcodec.scores_to_bits(labels), "ieee", bits)
    ftype = {16: np.float16, 32: np.float32, 64: np.float64}[bits]
    np.testing.assert_array_equal(back, P.astype(ftype).astype(np.float64))


@pytest.mark.parametrize("bits", [16, 32, 64])
def test_cpp_ieee_word_decoder_matches_numpy(bits, rng):
    words = rng.integers(0, 2 ** min(bits, 63), size=3000, dtype=np.uint64)
    ref = refcodec.ieee_values(words[:, None], bits)[:, 0]
    got = np.array([_core.decode_ieee_word(int(w), bits) for w in words])
    nan = np.isnan(ref)
    np.testing.assert_array_equal(np.isnan(got), nan)
    np.testing.assert_array_equal(got[~nan], ref[~nan])


def test_ieee_overflow_is_an_error():
    P = np.array([[1.0, 0, 0, 0, 70000.0, 0, 0]])
    with pytest.raises(ValueError, match=r"\[0, 4\].*16-bit"):
        codec.encode(P, "ieee", 16)


@pytest.mark.parametrize("bits", [1, 4, 10, 16, 32])
def test_gray_roundtrip_and_single_bit_steps(bits, rng):
    lo, hi = -np.arange(1, 8, dtype=float), np.arange(1, 8, dtype=float) * 2
    P = rng.uniform(lo, hi, size=(1000, 7))
    labels = codec.encode(P, "gray", bits, lo, hi)
    back = refcodec.decode_bits(refcodec.scores_to_bits(labels), "gray", bits, lo, hi)
    step = (hi - lo) / (2 ** bits - 1)
    assert np.all(np.abs(back - P) <= step / 2 * (1 + 1e-9))
    levels = np.arange(min(2 ** bits, 4096), dtype=np.uint64)
    g = levels ^ (levels >> np.uint64(1))
    flips = [bin(int(x)).count("1") for x in (g[1:] ^ g[:-1])]
    assert set(flips) == {1}
    np.testing.assert_array_equal(_core.gray_to_binary(g), levels)


def test_cpp_gray_word_decoder_matches_numpy(rng):
    for bits in (3, 10, 32):
        words = rng.integers(0, 2 ** bits, size=500, dtype=np.uint64)
        ref = refcodec.gray_values(words[:, None], bits, np.array([-1.5]), np.array([2.25]))[:, 0]
        got = np.array([_core.decode_gray_word(int(w), bits, -1.5, 2.25) for w in words])
        np.testing.assert_array_equal(got, ref)


def test_thermometer_labels_by_hand():
    lo, hi = np.zeros(7), np.full(7, 4.0)
    P = np.array([[0.0, 1.0, 2.0, 3.0, 4.0, 1.4, 2.6]])
    labels = codec.encode(P, "thermometer", 4, lo, hi)
    assert labels.dtype == np.int8 and labels.shape == (1, 28)
    # level m of a component: the first m of its 4 bits are 1 (label +1), the rest -1.
    want = [[-1, -1, -1, -1], [1, -1, -1, -1], [1, 1, -1, -1], [1, 1, 1, -1], [1, 1, 1, 1],
            [1, -1, -1, -1], [1, 1, 1, -1]]
    np.testing.assert_array_equal(labels.reshape(7, 4), want)
    back = refcodec.decode_bits(refcodec.scores_to_bits(labels), "thermometer", 4, lo, hi)
    np.testing.assert_array_equal(back, [[0.0, 1, 2, 3, 4, 1, 3]])


@pytest.mark.parametrize("bits", [1, 7, 32, 64])
def test_thermometer_roundtrip_bubbles_and_cpp(bits, rng):
    lo, hi = -np.arange(1, 8, dtype=float), np.arange(1, 8, dtype=float) * 2
    P = rng.uniform(lo, hi, size=(500, 7))
    labels = codec.encode(P, "thermometer", bits, lo, hi)
    back = refcodec.decode_bits(refcodec.scores_to_bits(labels), "thermometer", bits, lo, hi)
    step = (hi - lo) / bits
    assert np.all(np.abs(back - P) <= step / 2 * (1 + 1e-9))
    # Any bit vector decodes to lo + step * (number of ones), e.g. a "bubble" 1 0 1 ...
    b = rng.integers(0, 2, size=(200, 7 * bits)).astype(np.uint8)
    ones = b.reshape(200, 7, bits).sum(-1)
    np.testing.assert_allclose(refcodec.decode_bits(b, "thermometer", bits, lo, hi), lo + step * ones, rtol=1e-14)
    # The C++ decoder, fed scores whose signs are these bits, agrees exactly with numpy.
    s = np.where(b == 1, 1.0, -1.0).astype(np.float32) * rng.uniform(1e-3, 5, b.shape).astype(np.float32)
    ref = refcodec.thermometer_values(b, bits, lo, hi)
    for i in range(20):
        for c in range(7):
            got = _core.decode_thermometer(s[i, c * bits:(c + 1) * bits], bits, lo[c], hi[c])
            assert got == ref[i, c]


@pytest.mark.parametrize("enc,prec,msg", [
    ("thermometer", 0, r"precision must be in \[1, 64\] for encoding='thermometer'"),
    ("thermometer", 65, r"precision must be in \[1, 64\] for encoding='thermometer'"),
    ("ieee", 8, r"precision must be one of \(16, 32, 64\)"),
    ("ieee", 16.0, "precision must be an integer"),
    ("gray", 0, r"precision must be in \[1, 32\]"),
    ("gray", 33, r"precision must be in \[1, 32\]"),
    ("binary", 16, "encoding must be one of"),
])
def test_bad_precision_and_encoding(enc, prec, msg):
    with pytest.raises(ValueError, match=msg):
        codec.check_precision(enc, prec)


def test_cpp_decoders_reject_bad_bits():
    with pytest.raises(ValueError, match="16, 32 or 64"):
        _core.decode_ieee_word(0, 8)
    with pytest.raises(ValueError, match=r"\[1, 32\]"):
        _core.decode_gray_word(0, 40, 0.0, 1.0)
