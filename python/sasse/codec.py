"""Label codecs: pose components to binary labels (training side).

The paper's ``h(p)`` writes each of the 7 pose components as its IEEE-754 bit
pattern, most significant bit first, and concatenates them to ``7b`` labels.  The
encodings themselves -- names, file bytes, valid bits, label width -- are the C++
table ``sasse/encoding.hpp``, read here through ``sasse._core.encodings()``; this
module validates from it and holds the encoders (training is Python).  The decoders
are C++ (``sasse._core.Model``); their numpy mirrors are in the private
``sasse._reference``, for tests only.

Label convention (the one place it is decided): a bit ``1`` is the label ``+1`` and
a bit ``0`` is ``-1``; a predicted score is read as bit 1 iff it is ``> 0``.  The
paper writes ``Y in {0, 1}`` with ``sign(a) = 1 if a > 0``, which taken literally
would need a 0.5 threshold on a least-squares reconstruction of {0,1} labels; ±1
labels with a threshold at 0 are the equivalent that works with ``sign``.
"""
from __future__ import annotations

import numpy as np

from sasse import _core

__all__ = [
    "ENCODINGS",
    "ENCODING_CODES",
    "DECODERS",
    "ROTATIONS",
    "ROTATION_CODES",
    "rotation_row",
    "check_rotation",
    "n_components",
    "pose_components",
    "encoding_row",
    "check_precision",
    "check_decoder",
    "label_dim",
    "bits_to_labels",
    "ieee_words",
    "gray_levels",
    "thermometer_levels",
    "words_to_bits",
    "encode",
]

#: The rows of the C++ encoding table, by name (``sasse._core.encodings()``).
_ROWS = {row["name"]: row for row in _core.encodings()}
#: Encoding names, in the order of their file byte.
ENCODINGS = tuple(_ROWS)
#: Encoding name -> the model file's encoding byte.
ENCODING_CODES = {name: row["code"] for name, row in _ROWS.items()}
#: Decoder names, in the order of the model-file header byte 27 (0 sign, 1 range).
DECODERS = ("sign", "range")
#: The rows of the C++ rotation table, by name (``sasse._core.rotations()``).
_ROTATION_ROWS = {row["name"]: row for row in _core.rotations()}
#: Rotation representations, in the order of their file byte (header byte 44):
#: ``quaternion`` (canonical, qw >= 0: the paper), ``hemisphere`` (the sign of each
#: training quaternion nearest the part's mean rotation), ``matrix`` (the 9 entries of
#: the rotation matrix, projected back onto SO(3) when decoding).
ROTATIONS = tuple(_ROTATION_ROWS)
#: Rotation name -> the model file's rotation byte.
ROTATION_CODES = {name: row["code"] for name, row in _ROTATION_ROWS.items()}

_UINT = {16: np.uint16, 32: np.uint32, 64: np.uint64}
_FLOAT = {16: np.float16, 32: np.float32, 64: np.float64}


def encoding_row(encoding) -> dict:
    """The table row of ``encoding`` (see ``sasse._core.encodings``); ValueError if unknown."""
    if not isinstance(encoding, str) or encoding not in _ROWS:
        raise ValueError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
    return _ROWS[encoding]


def rotation_row(rotation) -> dict:
    """The table row of ``rotation`` (see ``sasse._core.rotations``); ValueError if unknown."""
    if not isinstance(rotation, str) or rotation not in _ROTATION_ROWS:
        raise ValueError(f"rotation must be one of {ROTATIONS}, got {rotation!r}")
    return _ROTATION_ROWS[rotation]


def check_rotation(rotation) -> str:
    """``rotation`` if it is one of :data:`ROTATIONS`, else ValueError naming it."""
    rotation_row(rotation)
    return rotation


def n_components(rotation: str = "quaternion") -> int:
    """Pose components C of a rotation representation: 3 + its rotation values (7 or 12)."""
    return 3 + rotation_row(rotation)["components"]


def pose_components(P: np.ndarray, rotation: str, reference=None) -> np.ndarray:
    """Poses ``(n, 7)`` as the ``(n, C)`` values regressed in ``rotation``, rotation first.

    quaternion: the poses as they are (canonical, qw >= 0).  hemisphere: each quaternion
    with the sign that makes ``q . reference >= 0`` (``reference``: the part's mean
    rotation, a unit quaternion).  matrix: the 9 entries of the rotation matrix,
    row-major, then the centre.  The one definition of the targets, for SASSE and for
    the ridge peer (:class:`sasse.baselines.DirectRidge`).
    """
    from sasse.pose import quat_to_rotmat

    P = np.asarray(P, dtype=np.float64)
    rotation = check_rotation(rotation)
    if rotation == "matrix":
        return np.concatenate([quat_to_rotmat(P[:, :4]).reshape(-1, 9), P[:, 4:]], axis=1)
    if rotation == "hemisphere":
        if reference is None:
            raise ValueError("rotation='hemisphere' needs the reference quaternion of the part")
        P = P.copy()
        P[P[:, :4] @ np.asarray(reference, dtype=np.float64) < 0, :4] *= -1.0
    return P


def check_decoder(decoder) -> str:
    """``decoder`` if it is one of :data:`DECODERS`, else ValueError naming it."""
    if not isinstance(decoder, str) or decoder not in DECODERS:
        raise ValueError(f"decoder must be one of {DECODERS}, got {decoder!r}")
    return decoder


def check_precision(encoding: str, precision) -> int:
    """Return the number of bits per component for ``encoding`` (0 for continuous).

    The valid ``precision`` is the table row's: {16, 32, 64} for ieee, [1, 32] for gray,
    [1, 64] for thermometer; an encoding without bits (continuous) ignores it.
    """
    valid = encoding_row(encoding)["valid_bits"]
    if valid == (0,):
        return 0
    if isinstance(precision, (bool, np.bool_)) or not isinstance(precision, (int, np.integer)):
        raise ValueError(f"precision must be an integer, got {precision!r}")
    precision = int(precision)
    if precision not in valid:
        contiguous = valid == tuple(range(valid[0], valid[-1] + 1))
        rule = f"in [{valid[0]}, {valid[-1]}]" if contiguous else f"one of {valid}"
        raise ValueError(f"precision must be {rule} for encoding={encoding!r}, got {precision}")
    return precision


def label_dim(encoding: str, bits: int, rotation: str = "quaternion") -> int:
    """Number of label columns L: C (7, or 12 for ``rotation="matrix"``) times the row's
    label width (``C b`` for bit encodings, C for continuous); ValueError for bits the
    row does not allow."""
    return n_components(rotation) * encoding_row(encoding)["label_width"][check_precision(encoding, bits)]


def bits_to_labels(bits: np.ndarray) -> np.ndarray:
    """Bits {0, 1} to labels {-1, +1} (int8)."""
    return (2 * np.asarray(bits, dtype=np.int8) - 1).astype(np.int8)


def words_to_bits(words: np.ndarray, bits: int) -> np.ndarray:
    """Unsigned words ``(n, C)`` to bits ``(n, C b)``, MSB first within each component."""
    w = np.asarray(words).astype(np.uint64)
    shifts = np.arange(bits - 1, -1, -1, dtype=np.uint64)
    out = (w[..., None] >> shifts) & np.uint64(1)
    return out.reshape(w.shape[:-1] + (w.shape[-1] * bits,)).astype(np.uint8)


def ieee_words(P: np.ndarray, bits: int) -> np.ndarray:
    """IEEE-754 bit patterns of the components, as uint64 ``(n, C)``.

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


def _gray(levels: np.ndarray) -> np.ndarray:
    return levels ^ (levels >> np.uint64(1))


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


def encode(P: np.ndarray, encoding: str, bits: int, lo=None, hi=None) -> np.ndarray:
    """Label matrix of pose components ``(n, C)`` (poses ``(n, 7)``, or their
    :func:`pose_components` in another rotation representation).

    ieee/gray/thermometer: ±1 labels ``(n, C b)`` int8 (see the module's label
    convention).  continuous: the components themselves, float64 ``(n, C)``.
    gray and thermometer need the fixed-point range ``lo, hi`` (C,) of the part.

    thermometer (an encoding designed for this learner, not in the paper): component
    level m in [0, b] is written as b bits, bit j (j = 0..b-1) = 1 iff j < m, i.e. "the
    value exceeds the j-th of b evenly spaced thresholds of the training range".  Each
    such bit is a half-space of the value, which a linear model of the descriptor can
    learn; the bits of ieee and Gray words are parity-like functions of the value that
    it cannot.  Never NaN, always in range, one wrong bit = one step.
    """
    encoding_row(encoding)
    return _ENCODERS[encoding](P, bits, lo, hi)


def _encode_ieee(P, bits, lo, hi):
    return bits_to_labels(words_to_bits(ieee_words(P, bits), bits))


def _encode_gray(P, bits, lo, hi):
    return bits_to_labels(words_to_bits(_gray(gray_levels(P, bits, lo, hi)), bits))


def _encode_thermometer(P, bits, lo, hi):
    lev = thermometer_levels(P, bits, lo, hi).astype(np.int64)
    b = (np.arange(bits)[None, None, :] < lev[:, :, None]).astype(np.uint8)
    return bits_to_labels(b.reshape(lev.shape[0], lev.shape[1] * bits))


def _encode_continuous(P, bits, lo, hi):
    return np.asarray(P, dtype=np.float64)


#: The encoder of every row of the C++ table (tests/test_encodings.py checks that
#: every row has one): training is Python, the decoders are the table's.
_ENCODERS = {"ieee": _encode_ieee, "gray": _encode_gray, "continuous": _encode_continuous,
             "thermometer": _encode_thermometer}
