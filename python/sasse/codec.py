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

_UINT = {16: np.uint16, 32: np.uint32, 64: np.uint64}
_FLOAT = {16: np.float16, 32: np.float32, 64: np.float64}


def encoding_row(encoding) -> dict:
    """The table row of ``encoding`` (see ``sasse._core.encodings``); ValueError if unknown."""
    if not isinstance(encoding, str) or encoding not in _ROWS:
        raise ValueError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
    return _ROWS[encoding]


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


def label_dim(encoding: str, bits: int) -> int:
    """Number of label columns L: 7 times the row's label width (``7 b`` for bit
    encodings, 7 for continuous); ValueError for bits the row does not allow."""
    return 7 * encoding_row(encoding)["label_width"][check_precision(encoding, bits)]


def bits_to_labels(bits: np.ndarray) -> np.ndarray:
    """Bits {0, 1} to labels {-1, +1} (int8)."""
    return (2 * np.asarray(bits, dtype=np.int8) - 1).astype(np.int8)


def words_to_bits(words: np.ndarray, bits: int) -> np.ndarray:
    """Unsigned words ``(n, 7)`` to bits ``(n, 7 b)``, MSB first within each component."""
    w = np.asarray(words).astype(np.uint64)
    shifts = np.arange(bits - 1, -1, -1, dtype=np.uint64)
    out = (w[..., None] >> shifts) & np.uint64(1)
    return out.reshape(w.shape[:-1] + (w.shape[-1] * bits,)).astype(np.uint8)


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
    encoding_row(encoding)
    return _ENCODERS[encoding](P, bits, lo, hi)


def _encode_ieee(P, bits, lo, hi):
    return bits_to_labels(words_to_bits(ieee_words(P, bits), bits))


def _encode_gray(P, bits, lo, hi):
    return bits_to_labels(words_to_bits(_gray(gray_levels(P, bits, lo, hi)), bits))


def _encode_thermometer(P, bits, lo, hi):
    lev = thermometer_levels(P, bits, lo, hi).astype(np.int64)
    b = (np.arange(bits)[None, None, :] < lev[:, :, None]).astype(np.uint8)
    return bits_to_labels(b.reshape(lev.shape[0], 7 * bits))


def _encode_continuous(P, bits, lo, hi):
    return np.asarray(P, dtype=np.float64)


#: The encoder of every row of the C++ table (tests/test_encodings.py checks that
#: every row has one): training is Python, the decoders are the table's.
_ENCODERS = {"ieee": _encode_ieee, "gray": _encode_gray, "continuous": _encode_continuous,
             "thermometer": _encode_thermometer}
