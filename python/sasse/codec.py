"""Label codecs: pose components to binary labels and back (numpy reference).

The paper's ``h(p)`` writes each of the 7 pose components as its IEEE-754 bit
pattern, most significant bit first, and concatenates them to ``7b`` labels.  The
C++ core decodes the same words (``sasse/codec.hpp``); tests hold the two equal.

Label convention (the one place it is decided): a bit ``1`` is the label ``+1`` and
a bit ``0`` is ``-1``; a predicted score is read as bit 1 iff it is ``> 0``.  The
paper writes ``Y in {0, 1}`` with ``sign(a) = 1 if a > 0``, which taken literally
would need a 0.5 threshold on a least-squares reconstruction of {0,1} labels; ±1
labels with a threshold at 0 are the equivalent that works with ``sign``.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "ENCODINGS",
    "IEEE_BITS",
    "GRAY_MAX_BITS",
    "THERMOMETER_MAX_BITS",
    "check_precision",
    "label_dim",
    "bits_to_labels",
    "scores_to_bits",
    "ieee_words",
    "ieee_values",
    "gray_levels",
    "gray_values",
    "thermometer_levels",
    "thermometer_values",
    "words_to_bits",
    "bits_to_words",
    "encode",
    "decode_bits",
]

ENCODINGS = ("ieee", "gray", "continuous", "thermometer")
IEEE_BITS = (16, 32, 64)
GRAY_MAX_BITS = 32
#: Thresholds per component of the thermometer code; 7 x 64 = 448 labels is the
#: core's label-dimension cap, the same as 64-bit ieee.
THERMOMETER_MAX_BITS = 64

_UINT = {16: np.uint16, 32: np.uint32, 64: np.uint64}
_FLOAT = {16: np.float16, 32: np.float32, 64: np.float64}


def check_precision(encoding: str, precision) -> int:
    """Return the number of bits per component for ``encoding`` (0 for continuous).

    ieee: ``precision`` in {16, 32, 64}; gray: an integer in [1, 32]; continuous has
    no bits and ignores ``precision`` (its labels are the real pose values).
    """
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
    if encoding == "continuous":
        return 0
    if isinstance(precision, (bool, np.bool_)) or not isinstance(precision, (int, np.integer)):
        raise ValueError(f"precision must be an integer, got {precision!r}")
    precision = int(precision)
    if encoding == "ieee" and precision not in IEEE_BITS:
        raise ValueError(f"precision must be one of {IEEE_BITS} for encoding='ieee', got {precision}")
    if encoding == "gray" and not 1 <= precision <= GRAY_MAX_BITS:
        raise ValueError(f"precision must be in [1, {GRAY_MAX_BITS}] for encoding='gray', got {precision}")
    if encoding == "thermometer" and not 1 <= precision <= THERMOMETER_MAX_BITS:
        raise ValueError(f"precision must be in [1, {THERMOMETER_MAX_BITS}] for encoding='thermometer', "
                         f"got {precision}")
    return precision


def label_dim(encoding: str, bits: int) -> int:
    """Number of label columns L: ``7 b`` for bit encodings, 7 for continuous."""
    return 7 if encoding == "continuous" else 7 * bits


def bits_to_labels(bits: np.ndarray) -> np.ndarray:
    """Bits {0, 1} to labels {-1, +1} (int8)."""
    return (2 * np.asarray(bits, dtype=np.int8) - 1).astype(np.int8)


def scores_to_bits(scores: np.ndarray) -> np.ndarray:
    """Scores to bits: 1 iff score > 0 (a score of exactly 0 reads as 0)."""
    return (np.asarray(scores) > 0).astype(np.uint8)


def words_to_bits(words: np.ndarray, bits: int) -> np.ndarray:
    """Unsigned words ``(n, 7)`` to bits ``(n, 7 b)``, MSB first within each component."""
    w = np.asarray(words).astype(np.uint64)
    shifts = np.arange(bits - 1, -1, -1, dtype=np.uint64)
    out = (w[..., None] >> shifts) & np.uint64(1)
    return out.reshape(w.shape[:-1] + (w.shape[-1] * bits,)).astype(np.uint8)


def bits_to_words(b: np.ndarray, bits: int) -> np.ndarray:
    """Bits ``(n, 7 b)`` (MSB first per component) to unsigned words ``(n, 7)`` (uint64)."""
    b = np.asarray(b).astype(np.uint64)
    b = b.reshape(b.shape[:-1] + (b.shape[-1] // bits, bits))
    shifts = np.arange(bits - 1, -1, -1, dtype=np.uint64)
    return np.bitwise_or.reduce(b << shifts, axis=-1)


def ieee_words(P: np.ndarray, bits: int) -> np.ndarray:
    """IEEE-754 bit patterns of the components, as uint64 ``(n, 7)``.

    Raises ValueError if a component overflows the format (only possible for
    b = 16: |value| > 65504).
    """
    P = np.asarray(P, dtype=np.float64)
    with np.errstate(over="ignore"):
        f = P.astype(_FLOAT[bits])
    if not np.all(np.isfinite(f)):
        row, col = np.argwhere(~np.isfinite(f))[0]
        raise ValueError(
            f"pose component [{row}, {col}] = {P[row, col]!r} does not fit in a {bits}-bit "
            "IEEE float; use a larger precision or rescale the scene")
    return f.view(_UINT[bits]).astype(np.uint64)


def ieee_values(words: np.ndarray, bits: int) -> np.ndarray:
    """Inverse of :func:`ieee_words`: uint words to float64 values (may be NaN/Inf)."""
    w = np.asarray(words, dtype=np.uint64).astype(_UINT[bits])
    with np.errstate(invalid="ignore"):   # NaN patterns are expected here
        return w.view(_FLOAT[bits]).astype(np.float64)


def _gray(levels: np.ndarray) -> np.ndarray:
    return levels ^ (levels >> np.uint64(1))


def _ungray(g: np.ndarray) -> np.ndarray:
    g = np.asarray(g, dtype=np.uint64).copy()
    s = 1
    while s < 64:
        g ^= g >> np.uint64(s)
        s <<= 1
    return g


def _levels(P, top: int, lo, hi) -> np.ndarray:
    """Fixed-point levels ``round((v - lo) / (hi - lo) top)`` in [0, top], uint64;
    a component with ``hi == lo`` (constant in training) is level 0."""
    P = np.asarray(P, dtype=np.float64)
    top = float(top)
    span = np.asarray(hi, float) - np.asarray(lo, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(span > 0, (P - lo) / np.where(span > 0, span, 1.0), 0.0)
    return np.rint(np.clip(u, 0.0, 1.0) * top).astype(np.uint64)


def gray_levels(P: np.ndarray, bits: int, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Fixed-point levels ``round((v - lo) / (hi - lo) (2^b - 1))`` in [0, 2^b - 1], uint64.

    A component with ``hi == lo`` (constant in training) is level 0.
    """
    return _levels(P, (1 << bits) - 1, lo, hi)


def thermometer_levels(P: np.ndarray, bits: int, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Levels ``round((v - lo) / (hi - lo) b)`` in [0, b] of the b-threshold thermometer code."""
    return _levels(P, bits, lo, hi)


def thermometer_values(b: np.ndarray, bits: int, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Thermometer bits ``(n, 7 b)`` to values ``lo + (hi - lo) count / b``.

    Decoding counts the ones of each component instead of looking for the first zero:
    a bit vector that is not a thermometer code (a "bubble", e.g. 1 1 0 1 0) still
    decodes, and every wrong bit moves the value by exactly one step (hi - lo) / b.
    Measured on the demo scene (RootSIFT VLAD-8, full ridge), counting beat the
    maximum-agreement codeword (argmax over levels of the soft scores' agreement):
    0.280 m / 8.42 deg against 0.289 m / 8.41 deg at b = 32.
    """
    b = np.asarray(b)
    count = b.reshape(b.shape[:-1] + (b.shape[-1] // bits, bits)).sum(axis=-1).astype(np.float64)
    return np.asarray(lo, float) + (np.asarray(hi, float) - np.asarray(lo, float)) * (count / bits)


def gray_values(words: np.ndarray, bits: int, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Gray words ``(n, 7)`` to values ``lo + (hi - lo) level / (2^b - 1)``."""
    level = _ungray(words).astype(np.float64)
    top = float((1 << bits) - 1)
    return np.asarray(lo, float) + (np.asarray(hi, float) - np.asarray(lo, float)) * (level / top)


def encode(P: np.ndarray, encoding: str, bits: int, lo=None, hi=None) -> np.ndarray:
    """Label matrix of poses ``(n, 7)``.

    ieee/gray/thermometer: ±1 labels ``(n, 7 b)`` int8 (see the module's label
    convention).  continuous: the poses themselves, float64 ``(n, 7)``.
    gray and thermometer need the fixed-point range ``lo, hi`` (7,) of the part.

    thermometer (an encoding designed for this learner, not in the paper): component
    level m in [0, b] is written as b bits, bit j (j = 0..b-1) = 1 iff j < m, i.e. "the
    value exceeds the j-th of b evenly spaced thresholds of the training range".  Each
    such bit is a half-space of the value, which a linear model of the descriptor can
    learn; the bits of ieee and Gray words are parity-like functions of the value that
    it cannot.  Never NaN, always in range, one wrong bit = one step.
    """
    if encoding == "continuous":
        return np.asarray(P, dtype=np.float64)
    if encoding == "thermometer":
        lev = thermometer_levels(P, bits, lo, hi).astype(np.int64)
        b = (np.arange(bits)[None, None, :] < lev[:, :, None]).astype(np.uint8)
        return bits_to_labels(b.reshape(lev.shape[0], 7 * bits))
    if encoding == "ieee":
        words = ieee_words(P, bits)
    elif encoding == "gray":
        words = _gray(gray_levels(P, bits, lo, hi))
    else:
        raise ValueError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
    return bits_to_labels(words_to_bits(words, bits))


def decode_bits(b: np.ndarray, encoding: str, bits: int, lo=None, hi=None) -> np.ndarray:
    """Bits ``(n, 7 b)`` to raw component values ``(n, 7)`` (no clamping; ieee may be NaN/Inf)."""
    if encoding == "thermometer":
        return thermometer_values(b, bits, lo, hi)
    words = bits_to_words(b, bits)
    if encoding == "ieee":
        return ieee_values(words, bits)
    if encoding == "gray":
        return gray_values(words, bits, lo, hi)
    raise ValueError(f"decode_bits needs a bit encoding ('ieee', 'gray' or 'thermometer'), got {encoding!r}")
