"""Writer of the .sasse model file (the reader is C++: ``sasse._core.Model.load``).

Layout (docs/model-format.md): a 64-byte little-endian header with the dimensions
and two CRC-32 checksums, then sections ``tag u32-flags u64-length body`` padded to 8
bytes: ``ROUT`` (router, k > 1), one ``PART`` per part, ``META`` (JSON), and any
optional sections of the descriptor (later issues).
"""
from __future__ import annotations

import json
import os
import struct
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np

from sasse import _core
from sasse.codec import DECODERS, ENCODING_CODES, label_dim

__all__ = ["MAGIC", "FORMAT_VERSION", "HEADER_BYTES", "DESCRIPTOR_KINDS", "encode_model", "save", "load",
           "describe", "paper_storage_bytes"]

MAGIC = b"SASS"
#: 1.1 gave header byte 27 (reserved zero in 1.0) the decoder; 1.0 files read as sign.
FORMAT_VERSION = (1, 1)
HEADER_BYTES = 64
_ENCODINGS = ENCODING_CODES
_STORAGE = {"float16": 0, "float32": 1}
_DECODERS = {name: i for i, name in enumerate(DECODERS)}
DESCRIPTOR_KINDS = {"external": 0, "vlad": 1, "fisher": 2}
#: Section flag bit 0: a reader that does not know the tag must refuse the file.
REQUIRED = 1


def _section(tag: bytes, body: bytes, flags: int = 0) -> bytes:
    if len(tag) != 4:
        raise ValueError(f"section tag must be 4 bytes, got {tag!r}")
    pad = (-len(body)) % 8
    return tag + struct.pack("<IQ", flags, len(body)) + body + b"\0" * pad


def _weights(a: np.ndarray, storage: str) -> bytes:
    return np.ascontiguousarray(a, dtype="<f2" if storage == "float16" else "<f4").tobytes()


def encode_model(arrays: dict, metadata: dict | None = None, descriptor: str = "external",
                 extra_sections=(), version=FORMAT_VERSION) -> bytes:
    """Bytes of a model file from :meth:`SASSE.export_arrays` output.

    ``extra_sections``: ``(tag, body, flags)`` triples appended after the parts.
    """
    if descriptor not in DESCRIPTOR_KINDS:
        raise ValueError(f"descriptor must be one of {tuple(DESCRIPTOR_KINDS)}, got {descriptor!r}")
    storage = arrays["storage"]
    k = len(arrays["parts"])
    d = int(arrays["dim"])
    L = label_dim(arrays["encoding"], arrays["bits"])
    sections = []
    if k > 1:
        sections.append(_section(b"ROUT", _weights(arrays["router"], storage), REQUIRED))
    for j, p in enumerate(arrays["parts"]):
        r = p["W"].shape[1]
        body = b"".join([
            struct.pack("<IIII", j, r, L, 0),
            _weights(p["W"], storage), _weights(p["Z"], storage),
            np.ascontiguousarray(p["c"], "<f4").tobytes(), np.ascontiguousarray(p["mu"], "<f4").tobytes(),
            np.ascontiguousarray(p["lo"], "<f8").tobytes(), np.ascontiguousarray(p["hi"], "<f8").tobytes(),
            np.ascontiguousarray(p["center"], "<f8").tobytes(),
        ])
        sections.append(_section(b"PART", body, REQUIRED))
    if metadata is not None:
        sections.append(_section(b"META", json.dumps(metadata, sort_keys=True).encode("utf-8")))
    for tag, body, flags in extra_sections:
        sections.append(_section(tag, body, flags))
    payload = b"".join(sections)
    head = struct.pack("<4sHHIIIIBBBBIQI", MAGIC, version[0], version[1], HEADER_BYTES, d, k,
                       int(arrays["bits"]), _ENCODINGS[arrays["encoding"]], _STORAGE[storage],
                       DESCRIPTOR_KINDS[descriptor], _DECODERS[arrays.get("decoder", "sign")],
                       len(sections), len(payload),
                       zlib.crc32(payload))
    head += b"\0" * (60 - len(head))
    head += struct.pack("<I", zlib.crc32(head))
    assert len(head) == HEADER_BYTES
    return head + payload


def _atomic_write(path: Path, data: bytes) -> None:
    """Write to a temporary file beside ``path``, fsync, then rename over it.

    A failure at any point leaves an existing file at ``path`` untouched.
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a directory, not a model file path")
    try:
        mode = path.stat().st_mode & 0o777          # keep an existing file's permissions
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        mode = 0o666 & ~umask                       # what open() would have given
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def default_metadata(estimator, dataset: str | None = None) -> dict:
    from sasse import __version__

    return {
        "library": "sasse",
        "library_version": __version__,
        "created_unix": int(time.time()),
        "dataset": dataset,
        "descriptor": {"kind": "external"},
        "training_params": {k: v for k, v in estimator.get_params().items()
                            if isinstance(v, (int, float, str, bool, type(None)))},
        "parts": [{"n_samples": p.n_samples, "r": int(p.columns.size),
                   "selection_objective": float(p.objective / p.label_norm) if p.label_norm > 0 else 0.0}
                  for p in estimator.parts_],
    }


def save(estimator, path, dtype: str = "float16", metadata: dict | None = None,
         dataset: str | None = None, descriptor: str = "external", extra_sections=()) -> Path:
    """Write a fitted estimator to ``path`` atomically; returns the path.

    ``metadata`` (JSON-serializable) is merged over the default metadata (training
    parameters, library version, dataset name).
    """
    meta = default_metadata(estimator, dataset)
    if metadata:
        meta.update(metadata)
    data = encode_model(estimator.export_arrays(dtype), meta, descriptor, extra_sections)
    path = Path(os.fspath(path))
    _atomic_write(path, data)
    return path


def paper_storage_bytes(d: int, k: int, r, bits: int, label_dim: int) -> int:
    """The paper's Eq. final_storage at 8 bytes a number, per-part r allowed:
    ``8 (sum_j r_j (d + L) + (k - 1)(d + 1))`` with L = 7b (= ``8 (k r (d + 7b) + (k-1)(d+1))``)."""
    return 8 * (sum(int(x) * (d + label_dim) for x in r) + (k - 1) * (d + 1))


def describe(path) -> dict:
    """Dimensions, per-part storage in bytes, the paper's formula and the file size."""
    path = Path(os.fspath(path))
    m = load(path)
    k, d = m.num_parts, m.dim
    w = 2 if m.storage == "float16" else 4
    L = m.label_dim
    parts = []
    for j in range(k):
        r = m.rank(j)
        parts.append({"part": j, "r": r, "W": d * r * w, "Z": r * L * w, "biases": 4 * (r + L),
                      "bounds": 3 * 7 * 8})
    st = m.storage_bytes()
    return {
        "path": str(path), "file_bytes": path.stat().st_size, "dim": d, "parts": k,
        "encoding": m.encoding, "bits": m.bits, "decoder": m.decoder, "label_dim": L, "storage": m.storage,
        "descriptor": m.descriptor_kind, "kernel": m.kernel, "storage_bytes": st, "per_part": parts,
        "paper_formula_bytes": paper_storage_bytes(d, k, [p["r"] for p in parts], m.bits, L),
        "paper_formula_at_storage_dtype": st["W"] + st["Z"] + st["router"],
        "extra_sections": {t: len(b) for t, b in m.extra_sections.items()},
        "metadata": m.metadata,
    }


def load(path) -> "_core.Model":
    """Load a model file through the C++ reader; raises :class:`sasse.FormatError`."""
    return _core.Model.load(os.fspath(path))
