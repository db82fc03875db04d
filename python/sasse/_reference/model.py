"""Pure-numpy prediction and confidence, kept to cross-check the C++ core (tests and
benchmarks only).

It takes the arrays of :meth:`SASSE.export_arrays` -- the same stored weights the
core uses -- and computes in float64, so differences to the core come only from
float32 accumulation: a bit can differ only where its score is within rounding
of zero.
"""
from __future__ import annotations

import numpy as np

from sasse import codec
from sasse._reference import codec as refcodec
from sasse._reference import decoding
from sasse.pose import nearest_rotation, rotmat_to_quat

__all__ = ["route", "scores", "decode_words", "decode_values", "safe_decode", "predict", "router_margin",
           "flip_probability", "confidence", "predict_with_confidence", "ROTATION_WEIGHT", "MIN_SPAN",
           "CONFIDENCE_FLOOR", "FLIP_SATURATION", "score_overshoot", "rotation_to_quaternion", "rotation_defect", "ROTATION_CHANGE_SCALE"]

#: Weight of the quaternion term of the confidence (``Model::confidence``).
ROTATION_WEIGHT = 0.25
#: Factor from a change of the rotation values to a change of a unit quaternion, per
#: rotation representation (``RotationInfo::change_scale``): ||dR||_F ~ 2 sqrt(2) ||dq||.
ROTATION_CHANGE_SCALE = {"quaternion": 1.0, "hemisphere": 1.0, "matrix": 1.0 / (2.0 * np.sqrt(2.0))}
#: Smallest translation span (metres) the confidence divides by.
MIN_SPAN = 1e-6
#: Smallest confidence (``sasse::confidence_from``): the smallest positive normal double.
CONFIDENCE_FLOOR = float(np.finfo(np.float64).tiny)
#: |s| from which :func:`flip_probability` stays at its cap of 1/2; the score overshoot
#: of the word encodings counts from here (``Model::confidence``).
FLIP_SATURATION = 2.0


def _router_scores(arrays: dict, X: np.ndarray) -> np.ndarray:
    """``[H [x; 1], 0]`` for each row: (n, k); the last part's implicit score is 0."""
    X = np.asarray(X, dtype=np.float64)
    H = np.asarray(arrays["router"], dtype=np.float64)
    return np.concatenate([X @ H[:, :-1].T + H[:, -1], np.zeros((X.shape[0], 1))], axis=1)


def route(arrays: dict, X: np.ndarray) -> np.ndarray:
    """Part of each row: argmax over ``[H [x; 1], 0]``, first index on ties."""
    return np.argmax(_router_scores(arrays, X), axis=1)


def scores(part: dict, X: np.ndarray) -> np.ndarray:
    """``Z^T (W^T x + c) + mu`` for each row of X, float64."""
    X = np.asarray(X, dtype=np.float64)
    y = X @ part["W"].astype(np.float64) + part["c"].astype(np.float64)
    return y @ part["Z"].astype(np.float64) + part["mu"].astype(np.float64)


def decode_words(arrays: dict, part: dict, s: np.ndarray) -> np.ndarray:
    """Words ``(n, 7)`` of score rows ``(n, L)`` under the model's decoder (ieee, gray).

    ``range`` applies to ieee only: every gray word decodes into [lo, hi], so there
    the range decoder is the sign decoder (see :mod:`sasse._reference.decoding`).
    """
    enc, bits = arrays["encoding"], arrays["bits"]
    if enc == "ieee" and arrays.get("decoder", "sign") == "range":
        return decoding.range_decode_words(s, bits, part["lo"], part["hi"])
    return refcodec.bits_to_words(refcodec.scores_to_bits(s), bits)


def decode_values(arrays: dict, part: dict, s: np.ndarray) -> np.ndarray:
    """Raw component values ``(n, 7)`` before the safe decode (may be NaN/Inf for sign)."""
    enc, bits = arrays["encoding"], arrays["bits"]
    if enc == "continuous":
        return np.array(s, dtype=np.float64)
    if enc == "thermometer":       # counts, not words; every count is in range
        return refcodec.thermometer_values(refcodec.scores_to_bits(s), bits, part["lo"], part["hi"])
    return _word_values(arrays, part, decode_words(arrays, part, s))


def _word_values(arrays, part, words):
    """Values of ieee/gray words ``(n, 7)`` (ieee may be NaN/Inf)."""
    enc, bits = arrays["encoding"], arrays["bits"]
    return refcodec.ieee_values(words, bits) if enc == "ieee" else refcodec.gray_values(words, bits, part["lo"], part["hi"])


def _rotation(arrays) -> str:
    return arrays.get("rotation", "quaternion")


def rotation_to_quaternion(rotation: str, r: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(n, 4)``, qw >= 0, of safe rotation values ``r (n, 4 or 9)``
    (``RotationInfo::to_quaternion``): the quaternion renormalized, or the row-major 3x3
    matrix projected onto SO(3) (SVD, det +1) and converted; ``fallback`` (the part's
    centre rotation values) where the norm is below 1e-6."""
    r = np.asarray(r, dtype=np.float64)
    n = np.linalg.norm(r, axis=1)
    small = ~(n >= 1e-6) | ~np.isfinite(n)
    if codec.rotation_row(rotation)["components"] == 9:
        M = np.where(small[:, None], np.asarray(fallback, float)[None, :9], r)
        q = rotmat_to_quat(nearest_rotation(M.reshape(-1, 3, 3)))
    else:
        q = np.where(small[:, None], np.asarray(fallback, float)[:4], r / np.where(small, 1.0, n)[:, None])
    q[q[:, 0] < 0] *= -1.0
    return q


def rotation_defect(rotation: str, r: np.ndarray) -> np.ndarray:
    """Distance ``(n,)`` of raw rotation values from the rotation manifold
    (``RotationInfo::defect``): ``| |q| - 1 |``, or ``||M - proj(M)||_F / sqrt(3)``."""
    r = np.asarray(r, dtype=np.float64)
    if codec.rotation_row(rotation)["components"] == 9:
        M = r.reshape(-1, 3, 3)
        return np.linalg.norm((M - nearest_rotation(M)).reshape(-1, 9), axis=1) / np.sqrt(3.0)
    return np.abs(np.linalg.norm(r, axis=1) - 1.0)


def _safe(part, v):
    """NaN -> the part's center, then clamp into [lo, hi] (``safe_component`` in C++)."""
    return np.clip(np.where(np.isnan(v), part["center"], v), part["lo"], part["hi"])


def safe_decode(arrays: dict, part: dict, s: np.ndarray) -> np.ndarray:
    """Scores ``(n, L)`` to poses ``(n, 7)``: decoder, NaN -> center, clamp to [lo, hi],
    then the rotation values to a quaternion (:func:`rotation_to_quaternion`)."""
    v = _safe(part, decode_values(arrays, part, s))
    nr = codec.rotation_row(_rotation(arrays))["components"]
    q = rotation_to_quaternion(_rotation(arrays), v[:, :nr], part["center"][:nr])
    return np.concatenate([q, v[:, nr:]], axis=1)


def predict(arrays: dict, X: np.ndarray):
    """Returns ``(poses (n, 7), parts (n,), scores (n, L))``."""
    X = np.asarray(X, dtype=np.float64)
    parts = route(arrays, X)
    L = codec.label_dim(arrays["encoding"], arrays["bits"], _rotation(arrays))
    S = np.zeros((X.shape[0], L))
    out = np.zeros((X.shape[0], 7))
    for j, part in enumerate(arrays["parts"]):
        rows = np.flatnonzero(parts == j)
        if rows.size:
            S[rows] = scores(part, X[rows])
            out[rows] = safe_decode(arrays, part, S[rows])
    return out, parts, S


def router_margin(arrays: dict, X: np.ndarray) -> np.ndarray:
    """Top router score minus the runner-up (the implicit 0 of the last part included);
    +Inf for every row when k = 1."""
    if np.asarray(arrays["router"]).shape[0] == 0:
        return np.full(np.shape(X)[0], np.inf)
    top2 = np.sort(_router_scores(arrays, X), axis=1)[:, -2:]
    return top2[:, 1] - top2[:, 0]


def flip_probability(s: np.ndarray) -> np.ndarray:
    """Flip-probability proxy of bits with scores ``s``: ``0.5 min(1, ||s| - 1|)``
    (``sasse::flip_probability``): ambiguous near 0, extrapolating beyond +-1."""
    return 0.5 * np.minimum(1.0, np.abs(np.abs(np.asarray(s, dtype=np.float64)) - 1.0))


def score_overshoot(s: np.ndarray) -> np.ndarray:
    """``(n,)``: RMS over each score row ``s (n, L)`` of ``max(0, |s_j| - 2)``, how far the
    scores extrapolate past the point where the flip probability is capped.  The
    expected bit-flip change is bounded (p <= 1/2, values clamped into [lo, hi]), so
    without this term descriptors scaled far off score as high as ordinary ones."""
    over = np.maximum(np.abs(np.asarray(s, dtype=np.float64)) - FLIP_SATURATION, 0.0)
    return np.sqrt(np.mean(over * over, axis=1))


def confidence(arrays: dict, part: dict, s: np.ndarray, margin: np.ndarray) -> np.ndarray:
    """Confidences ``(n,)`` in (0, 1] of score rows ``s (n, L)`` of one part with router
    margins ``margin (n,)``: ``exp(-u) (1 - exp(-2 m) / 2)`` floored at
    :data:`CONFIDENCE_FLOOR`, u as in ``Model::confidence``
    (expected value change under bit flips plus :func:`score_overshoot` for ieee/gray,
    rises for thermometer, quaternion norm defect and distance outside the training
    range for continuous)."""
    s = np.asarray(s, dtype=np.float64)
    rotation = _rotation(arrays)
    nr = codec.rotation_row(rotation)["components"]
    C = nr + 3
    span = max(float(np.linalg.norm(part["hi"][nr:] - part["lo"][nr:])), MIN_SPAN)
    if arrays["encoding"] == "continuous":
        out = s - np.clip(s, part["lo"], part["hi"])
        finite = np.isfinite(s).all(axis=1)[:, None]      # overflowed rows get u = inf below
        u = rotation_defect(rotation, np.where(finite, s[:, :nr], 0.0)) + np.linalg.norm(out, axis=1) / span
    elif arrays["encoding"] == "thermometer":
        # A thermometer code's scores fall from +1 to -1 along the thresholds; every rise
        # s[j+1] > s[j] contradicts the code.  E = step * (sum of the rises) per component
        # (Model::confidence).  Bit-flip expectations, as for ieee/gray, ranked errors
        # *inversely* here (AUC 0.42-0.50 on the demo scene): ambiguous bits near the
        # transition are normal for this code; the rises gave 0.54-0.63.
        bits = arrays["bits"]
        sb = s.reshape(-1, C, bits)
        E = np.clip(np.diff(sb, axis=2), 0.0, None).sum(axis=2) * ((part["hi"] - part["lo"]) / bits)
    else:
        bits = arrays["bits"]
        words = decode_words(arrays, part, s)
        base = _safe(part, _word_values(arrays, part, words))
        p_flip = flip_probability(s).reshape(-1, C, bits)
        E = np.zeros((s.shape[0], C))
        for j in range(bits):
            flipped = _safe(part, _word_values(arrays, part, words ^ np.uint64(1 << (bits - 1 - j))))
            E += p_flip[:, :, j] * np.abs(flipped - base)
    if arrays["encoding"] != "continuous":   # E (n, C): expected change of each component
        u = (np.linalg.norm(E[:, nr:], axis=1) / span
             + ROTATION_WEIGHT * ROTATION_CHANGE_SCALE[rotation] * np.linalg.norm(E[:, :nr], axis=1) / 2.0)
    if arrays["encoding"] in ("ieee", "gray"):
        with np.errstate(invalid="ignore", over="ignore"):   # overflowed rows get u = inf below
            u = u + score_overshoot(np.where(np.isfinite(s), s, 0.0))
    margin = np.asarray(margin, dtype=np.float64)
    router = np.where(np.isinf(margin), 1.0, 1.0 - 0.5 * np.exp(-2.0 * np.where(np.isinf(margin), 0.0, margin)))
    u = np.where(np.isfinite(s).all(axis=1), u, np.inf)    # overflowed scores: least confidence
    with np.errstate(under="ignore", invalid="ignore"):
        c = np.exp(-u) * router
    # exp(-u) underflows for far-off queries: floored, so the range stays (0, 1] and
    # every normal value keeps its order (NaN from overflowing scores floors too).
    return np.where(c >= CONFIDENCE_FLOOR, c, CONFIDENCE_FLOOR)


def predict_with_confidence(arrays: dict, X: np.ndarray):
    """Returns ``(poses (n, 7), confidence (n,))``, as ``Model::predict_batch_with_confidence``."""
    X = np.asarray(X, dtype=np.float64)
    poses, parts, S = predict(arrays, X)
    margin = router_margin(arrays, X)
    conf = np.zeros(X.shape[0])
    for j, part in enumerate(arrays["parts"]):
        rows = np.flatnonzero(parts == j)
        if rows.size:
            conf[rows] = confidence(arrays, part, S[rows], margin[rows])
    return poses, conf
