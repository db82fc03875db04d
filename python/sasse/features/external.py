"""User descriptors computed elsewhere: any (n, d) float array or .npy file."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = ["load_descriptors"]


def load_descriptors(source, dim: int | None = None) -> np.ndarray:
    """An ``(n, d)`` float32 array from an array or a ``.npy`` path; a 1-D array is one row.

    Models fitted on such descriptors are saved with descriptor kind ``external``.
    """
    if isinstance(source, (str, Path, os.PathLike)):
        try:
            a = np.load(os.fspath(source), allow_pickle=False)
        except (OSError, ValueError) as e:
            raise ValueError(f"{os.fspath(source)}: cannot read descriptors: {e}") from None
        name = os.fspath(source)
    else:
        a = np.asarray(source)
        name = "descriptors"
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.dtype.kind not in "fiu":
        raise ValueError(f"{name} must be a real array of shape (n, d), got shape {a.shape} dtype {a.dtype}")
    if dim is not None and a.shape[1] != dim:
        raise ValueError(f"{name} must have shape (n, {dim}), got {a.shape}")
    a = np.ascontiguousarray(a, np.float32)
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite")
    return a
