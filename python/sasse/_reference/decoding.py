"""Decoders from label scores to words (numpy mirror of ``sasse/decode.hpp``; tests and
benchmarks only).

The bit score of a b-bit word ``w`` for the scores ``s`` of one component (MSB first)
is ``sum_j s_j (+1 if bit j of w is 1 else -1)``.  ``sign`` decoding (the paper) takes
each bit separately, ``s_j > 0``, which maximizes the bit score over all ``2^b``
words, NaN and far-out exponents included; the safe decode then clamps.  ``range``
decoding maximizes it over the words whose value lies in the part's training range,
so it never builds a NaN, Inf or out-of-range value in the first place and keeps the
bits whose scores are confident.

The computations mirror the C++ ones operation for operation (same summation order,
same ties), so on the same float32 scores both return the same words.
"""
from __future__ import annotations

import numpy as np

__all__ = ["ieee_word_range", "sign_words", "word_scores",
           "best_words_in_interval", "best_words_in_range", "range_decode_words"]

_FLOAT = {16: np.float16, 32: np.float32, 64: np.float64}
_UINT = {16: np.uint16, 32: np.uint32, 64: np.uint64}
_MAX_FINITE = {16: 0x7BFF, 32: 0x7F7FFFFF, 64: 0x7FEFFFFFFFFFFFFF}


def _check_ieee_bits(bits):
    if isinstance(bits, (bool, np.bool_)) or bits not in (16, 32, 64):
        raise ValueError(f"ieee precision must be 16, 32 or 64 bits, got {bits!r}")
    return int(bits)


def _check_scores(S, bits, name="scores"):
    S = np.asarray(S)
    if S.dtype.kind not in "fiu":
        raise TypeError(f"{name} must be a real array, got dtype {S.dtype}")
    if S.ndim != 2 or S.shape[1] != bits:
        raise ValueError(f"{name} must have shape (n, {bits}), got {S.shape}")
    S = S.astype(np.float64)
    if not np.isfinite(S).all():
        raise ValueError(f"{name} must be finite")
    return S


def _low_mask(n: int) -> int:
    return (1 << 64) - 1 if n >= 64 else (1 << n) - 1


# Keys order IEEE words by value (see decode.cpp): non-negative words get the sign bit
# set, negative words are complemented; -0 and +0 are neighbours, NaNs lie beyond Inf.
def _word_to_key(w: int, b: int) -> int:
    S = 1 << (b - 1)
    return (~w & _low_mask(b)) if w & S else (w | S)


def _key_to_word(k: int, b: int) -> int:
    S = 1 << (b - 1)
    return (k ^ S) if k & S else (~k & _low_mask(b))


def _key_value(k: int, b: int) -> float:
    return float(np.array(_key_to_word(k, b), dtype=_UINT[b]).view(_FLOAT[b]))


def ieee_word_range(lo: float, hi: float, bits: int) -> list:
    """Word intervals ``[(first, last), ...]`` (one or two, negatives first) of the
    b-bit IEEE words whose value lies in ``[rd(lo), ru(hi)]``: lo rounded down and hi
    up to values of the format, both zeros inside when 0 is, never NaN or Inf (bounds
    beyond the largest finite value are cut there)."""
    b = _check_ieee_bits(bits)
    lo, hi = float(lo), float(hi)
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise ValueError(f"range bounds must be finite, got [{lo}, {hi}]")
    if lo > hi:
        raise ValueError(f"range needs lo <= hi, got [{lo}, {hi}]")
    S = 1 << (b - 1)
    kmax = _word_to_key(_MAX_FINITE[b], b)
    kmin = _word_to_key(_MAX_FINITE[b] | S, b)

    def start(v):
        with np.errstate(over="ignore"):
            w = int(np.array(v, dtype=np.float64).astype(_FLOAT[b]).view(_UINT[b]))
        return min(max(_word_to_key(w, b), kmin), kmax)

    val = lambda k: _key_value(k, b)  # noqa: E731
    kL = start(lo)
    while kL > kmin and val(kL) > lo:
        kL -= 1
    while kL < kmax and val(kL + 1) <= lo:
        kL += 1
    while kL > kmin and val(kL - 1) == val(kL):
        kL -= 1
    kH = start(hi)
    while kH < kmax and val(kH) < hi:
        kH += 1
    while kH > kmin and val(kH - 1) >= hi:
        kH -= 1
    while kH < kmax and val(kH + 1) == val(kH):
        kH += 1
    out = []
    if kL < S:
        out.append((_key_to_word(min(kH, S - 1), b), _key_to_word(kL, b)))
    if kH >= S:
        out.append((_key_to_word(max(kL, S), b), _key_to_word(kH, b)))
    return out


def sign_words(S: np.ndarray, bits: int) -> np.ndarray:
    """Words ``(n,)`` uint64 with bit j = 1 iff ``S[:, j] > 0`` (MSB first)."""
    w = np.zeros(S.shape[0], dtype=np.uint64)
    for j in range(bits):
        w = (w << np.uint64(1)) | (S[:, j] > 0).astype(np.uint64)
    return w


def word_scores(S, bits: int, words) -> np.ndarray:
    """Bit scores ``(n,)`` of ``words (n,)`` for scores ``S (n, b)``, summed from the MSB."""
    S = _check_scores(S, bits)
    words = np.asarray(words, dtype=np.uint64)
    if words.shape != (S.shape[0],):
        raise ValueError(f"words must have shape ({S.shape[0]},), got {words.shape}")
    t = np.zeros(S.shape[0])
    for j in range(bits):
        bit = ((words >> np.uint64(bits - 1 - j)) & np.uint64(1)).astype(bool)
        t = t + np.where(bit, S[:, j], -S[:, j])
    return t


def best_words_in_interval(S, bits: int, first: int, last: int):
    """``(words (n,), scores (n,))``: for each row of ``S (n, b)`` the word of highest bit
    score in ``[first, last]``, exact, ties to the smallest word.

    Above and at the first bit where ``first`` and ``last`` differ the interval fixes
    the bits (a 0 there keeps ``x >= first`` tight, a 1 keeps ``x <= last`` tight).
    Below it the best word equals a bound, or follows it down to one bit where it
    leaves it (a 0 of ``first`` raised, a 1 of ``last`` lowered) and takes the sign bits
    after: 2b + 2 candidates scored by prefix + bit + suffix sums.
    """
    if not 1 <= int(bits) <= 64:
        raise ValueError(f"bits must be in [1, 64], got {bits!r}")
    S = _check_scores(S, bits)
    A, B = int(first), int(last)
    if not (0 <= A <= B <= _low_mask(bits)):
        raise ValueError(f"interval must satisfy 0 <= first <= last < 2^{bits}, got [{first}, {last}]")
    n = S.shape[0]
    free = sign_words(S, bits)
    suffix = np.zeros((n, bits + 1))
    for j in range(bits - 1, -1, -1):
        suffix[:, j] = suffix[:, j + 1] + np.abs(S[:, j])
    best = np.full(n, -np.inf)
    best_w = np.zeros(n, dtype=np.uint64)

    def offer(sc, w):
        w = np.broadcast_to(np.asarray(w, dtype=np.uint64), (n,))
        take = (sc > best) | ((sc == best) & (w < best_w))
        best[take] = sc[take]
        best_w[take] = w[take]

    pdiff = (A ^ B).bit_length() - 1          # -1 when A == B
    pa = np.zeros(n)
    pb = np.zeros(n)
    for j in range(bits):
        pos = bits - 1 - j
        v = S[:, j]
        a, bb = (A >> pos) & 1, (B >> pos) & 1
        if pos < pdiff:
            high = ~_low_mask(pos + 1) & _low_mask(64)
            below = np.uint64(_low_mask(pos))
            if not a:
                offer((pa + v) + suffix[:, j + 1], np.uint64((A & high) | (1 << pos)) | (free & below))
            if bb:
                offer((pb - v) + suffix[:, j + 1], np.uint64(B & high) | (free & below))
        pa = pa + (v if a else -v)
        pb = pb + (v if bb else -v)
    offer(pa, A)
    offer(pb, B)
    return best_w, best


def best_words_in_range(S, bits: int, intervals) -> np.ndarray:
    """The range decoder on one component: the sign word where it lies in one of the
    ``intervals``, else the best word of each interval, the higher score winning
    (ties: the smaller word).  ``S (n, b)``; returns uint64 ``(n,)``."""
    S = _check_scores(S, bits)
    if not intervals:
        raise ValueError("intervals must hold at least one (first, last) pair")
    w = sign_words(S, bits)
    inside = np.zeros(S.shape[0], bool)
    for a, b in intervals:
        inside |= (w >= np.uint64(a)) & (w <= np.uint64(b))
    out = w.copy()
    best = None
    for a, b in intervals:
        cw, cs = best_words_in_interval(S, bits, a, b)
        if best is None:
            best, best_w = cs, cw
        else:
            take = (cs > best) | ((cs == best) & (cw < best_w))
            best, best_w = np.where(take, cs, best), np.where(take, cw, best_w)
    out[~inside] = best_w[~inside]
    return out


def range_decode_words(S, bits: int, lo, hi) -> np.ndarray:
    """Range-decoded ieee words ``(n, C)`` of the score rows ``S (n, C b)`` of one part
    with training range ``lo, hi (C,)`` (C = 7, or 12 for the matrix rotation)."""
    b = _check_ieee_bits(bits)
    C = 12 if np.ndim(S) == 2 and np.shape(S)[1] == 12 * b else 7
    S = _check_scores(S, C * b)
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    if lo.shape != (C,) or hi.shape != (C,):
        raise ValueError(f"lo and hi must have shape ({C},), got {lo.shape} and {hi.shape}")
    return np.stack([best_words_in_range(S[:, c * b:(c + 1) * b], b, ieee_word_range(lo[c], hi[c], b))
                     for c in range(C)], axis=1)
