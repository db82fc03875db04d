"""Numpy mirrors of the C++ word decoders (``sasse/codec.hpp`` and the rows of
``sasse/encoding.hpp``), for tests and benchmarks only; production code decodes in
``sasse._core``.  Bits are MSB first per component; a score reads as bit 1 iff it is
``> 0`` (the label convention of :mod:`sasse.codec`).
"""
from __future__ import annotations

import numpy as np

__all__ = ["scores_to_bits", "bits_to_words", "ieee_values", "gray_values", "thermometer_values",
           "decode_bits"]

_UINT = {16: np.uint16, 32: np.uint32, 64: np.uint64}
_FLOAT = {16: np.float16, 32: np.float32, 64: np.float64}


def scores_to_bits(scores: np.ndarray) -> np.ndarray:
    """Scores to bits: 1 iff score > 0 (a score of exactly 0 reads as 0)."""
    return (np.asarray(scores) > 0).astype(np.uint8)


def bits_to_words(b: np.ndarray, bits: int) -> np.ndarray:
    """Bits ``(n, 7 b)`` (MSB first per component) to unsigned words ``(n, 7)`` (uint64)."""
    b = np.asarray(b).astype(np.uint64)
    b = b.reshape(b.shape[:-1] + (b.shape[-1] // bits, bits))
    shifts = np.arange(bits - 1, -1, -1, dtype=np.uint64)
    return np.bitwise_or.reduce(b << shifts, axis=-1)


def ieee_values(words: np.ndarray, bits: int) -> np.ndarray:
    """Inverse of :func:`ieee_words`: uint words to float64 values (may be NaN/Inf)."""
    w = np.asarray(words, dtype=np.uint64).astype(_UINT[bits])
    with np.errstate(invalid="ignore"):   # NaN patterns are expected here
        return w.view(_FLOAT[bits]).astype(np.float64)


def _ungray(g: np.ndarray) -> np.ndarray:
    g = np.asarray(g, dtype=np.uint64).copy()
    s = 1
    while s < 64:
        g ^= g >> np.uint64(s)
        s <<= 1
    return g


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
