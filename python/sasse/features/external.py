"""User descriptors computed elsewhere: any (n, d) float array, or a .npy / .npz file."""
from __future__ import annotations

import os
import stat
import zipfile
from pathlib import Path

import numpy as np

__all__ = ["load_descriptors", "read_array_file", "NPZ_KEYS"]

#: Member names tried, in order, in a .npz with several arrays.
NPZ_KEYS = ("X", "descriptors")


def read_array_file(path) -> np.ndarray:
    """The array of a ``.npy`` file, or of a ``.npz`` with one array (or a member named
    ``X`` / ``descriptors``); every failure is a ValueError naming the file and what it
    holds (empty, text, pickled objects, a zip without arrays, a FIFO, ...)."""
    name = os.fspath(path)
    try:
        st = os.stat(name)
    except OSError as e:
        raise ValueError(f"{name}: cannot read descriptors: {e.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{name}: cannot read descriptors: not a regular file")
    with open(name, "rb") as f:
        magic = f.read(6)
    if not magic:
        raise ValueError(f"{name}: cannot read descriptors: empty file, expected a .npy or .npz array file")
    try:
        if magic == b"\x93NUMPY":
            with open(name, "rb") as fh:
                return np.load(fh, allow_pickle=False)
        if magic[:4] in (b"PK\x03\x04", b"PK\x05\x06"):           # a zip (the second: empty)
            with open(name, "rb") as fh, np.load(fh, allow_pickle=False) as z:
                files = list(z.files)
                if not files:
                    raise ValueError(f"{name}: cannot read descriptors: the .npz holds no array")
                key = files[0] if len(files) == 1 else next((k for k in NPZ_KEYS if k in files), None)
                if key is None:
                    raise ValueError(f"{name}: cannot read descriptors: the .npz holds {len(files)} arrays "
                                     f"({', '.join(files)}); name the descriptors one of {NPZ_KEYS}")
                return z[key]
    except ValueError as e:
        if str(e).startswith(name):
            raise
        raise ValueError(f"{name}: cannot read descriptors: {e}") from None
    except (OSError, EOFError, zipfile.BadZipFile) as e:
        raise ValueError(f"{name}: cannot read descriptors: damaged array file ({type(e).__name__}: {e})") from None
    kind = "text" if all(32 <= c < 127 or c in (9, 10, 13) for c in magic) else "binary data"
    raise ValueError(f"{name}: cannot read descriptors: not a .npy or .npz file (starts with {kind} {magic!r})")


def load_descriptors(source, dim: int | None = None) -> np.ndarray:
    """An ``(n, d)`` float32 array from an array or a ``.npy`` / ``.npz`` path; a 1-D
    array is one row.

    Models fitted on such descriptors are saved with descriptor kind ``external``.
    """
    if isinstance(source, (str, bytes, Path, os.PathLike)):
        a = read_array_file(source)
        name = os.fsdecode(os.fspath(source))
    else:
        a = np.asarray(source)
        name = "descriptors"
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.dtype.kind not in "fiu":
        raise ValueError(f"{name} must be a real array of shape (n, d), got shape {a.shape} dtype {a.dtype}")
    if a.shape[0] == 0:
        raise ValueError(f"{name} must hold at least one row, got shape {a.shape}")
    if dim is not None and a.shape[1] != dim:
        raise ValueError(f"{name} must have shape (n, {dim}), got {a.shape}")
    a = np.ascontiguousarray(a, np.float32)
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite")
    return a
