"""Pure-numpy prediction, kept to cross-check the C++ core (never on a hot path).

It takes the arrays of :meth:`SASSE.export_arrays` -- the same stored weights the
core uses -- and computes in float64, so differences to the core come only from
float32 accumulation: a bit can differ only where its score is within rounding
of zero.
"""
from __future__ import annotations

import numpy as np

from sasse import codec, decoding

__all__ = ["route", "scores", "decode_words", "decode_values", "safe_decode", "predict"]


def route(arrays: dict, X: np.ndarray) -> np.ndarray:
    """Part of each row: argmax over ``[H [x; 1], 0]``, first index on ties."""
    X = np.asarray(X, dtype=np.float64)
    H = np.asarray(arrays["router"], dtype=np.float64)
    if H.shape[0] == 0:
        return np.zeros(X.shape[0], dtype=np.intp)
    s = X @ H[:, :-1].T + H[:, -1]
    s = np.concatenate([s, np.zeros((X.shape[0], 1))], axis=1)
    return np.argmax(s, axis=1)


def scores(part: dict, X: np.ndarray) -> np.ndarray:
    """``Z^T (W^T x + c) + mu`` for each row of X, float64."""
    X = np.asarray(X, dtype=np.float64)
    y = X @ part["W"].astype(np.float64) + part["c"].astype(np.float64)
    return y @ part["Z"].astype(np.float64) + part["mu"].astype(np.float64)


def decode_words(arrays: dict, part: dict, s: np.ndarray) -> np.ndarray:
    """Words ``(n, 7)`` of score rows ``(n, L)`` under the model's decoder (ieee, gray).

    ``range`` applies to ieee only: every gray word decodes into [lo, hi], so there
    the range decoder is the sign decoder (see :mod:`sasse.decoding`).
    """
    enc, bits = arrays["encoding"], arrays["bits"]
    if enc == "ieee" and arrays.get("decoder", "sign") == "range":
        return decoding.range_decode_words(s, bits, part["lo"], part["hi"])
    return codec.bits_to_words(codec.scores_to_bits(s), bits)


def decode_values(arrays: dict, part: dict, s: np.ndarray) -> np.ndarray:
    """Raw component values ``(n, 7)`` before the safe decode (may be NaN/Inf for sign)."""
    enc, bits = arrays["encoding"], arrays["bits"]
    if enc == "continuous":
        return np.array(s, dtype=np.float64)
    words = decode_words(arrays, part, s)
    return codec.ieee_values(words, bits) if enc == "ieee" else codec.gray_values(words, bits, part["lo"], part["hi"])


def safe_decode(arrays: dict, part: dict, s: np.ndarray) -> np.ndarray:
    """Scores ``(n, L)`` to poses: decoder, NaN -> center, clamp to [lo, hi], renormalize q."""
    v = decode_values(arrays, part, s)
    v = np.where(np.isnan(v), part["center"], v)
    v = np.clip(v, part["lo"], part["hi"])
    n = np.linalg.norm(v[:, :4], axis=1)
    small = ~(n >= 1e-6) | ~np.isfinite(n)
    v[:, :4] = np.where(small[:, None], part["center"][:4], v[:, :4] / np.where(small, 1.0, n)[:, None])
    v[v[:, 0] < 0, :4] *= -1.0
    return v


def predict(arrays: dict, X: np.ndarray):
    """Returns ``(poses (n, 7), parts (n,), scores (n, L))``."""
    X = np.asarray(X, dtype=np.float64)
    parts = route(arrays, X)
    L = codec.label_dim(arrays["encoding"], arrays["bits"])
    S = np.zeros((X.shape[0], L))
    out = np.zeros((X.shape[0], 7))
    for j, part in enumerate(arrays["parts"]):
        rows = np.flatnonzero(parts == j)
        if rows.size:
            S[rows] = scores(part, X[rows])
            out[rows] = safe_decode(arrays, part, S[rows])
    return out, parts, S
