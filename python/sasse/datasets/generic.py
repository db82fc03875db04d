"""Users' own captures: a CSV or JSON list of images with poses and a split.

CSV: a header row with ``image`` and ``split`` columns and either the 7 columns
``qw qx qy qz tx ty tz`` or the 16 columns ``m00 .. m33`` of a camera-to-world matrix
(row-major); an optional ``sequence`` column.  JSON: a list of objects with ``image``,
``split``, optional ``sequence``, and either ``pose`` (7 numbers) or ``matrix``
(4x4).  Image paths are relative to the list file's folder unless absolute.
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from sasse.datasets.base import Dataset, DatasetError, missing_image
from sasse.pose import as_poses, matrix_to_pose

__all__ = ["load_generic"]

POSE_COLS = ["qw", "qx", "qy", "qz", "tx", "ty", "tz"]
MATRIX_COLS = [f"m{i}{j}" for i in range(4) for j in range(4)]


def _pose(values, kind, where):
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise DatasetError(f"{where}: {kind} must be numbers, got {values!r}") from None
    try:
        if kind == "matrix":
            if arr.size != 16:
                raise DatasetError(f"{where}: matrix must have 16 numbers, got {arr.size}")
            return matrix_to_pose(arr.reshape(4, 4), name=where)
        if arr.size != 7:
            raise DatasetError(f"{where}: pose must have 7 numbers [qw qx qy qz tx ty tz], got {arr.size}")
        return as_poses(arr[None], name=where)[0]
    except DatasetError:
        raise
    except ValueError as e:
        raise DatasetError(str(e)) from None


def _check_split(split, where):
    if split not in ("train", "test"):
        raise DatasetError(f"{where}: split must be 'train' or 'test', got {split!r}")
    return split


def load_generic(path, name: str | None = None, skip_missing: bool = False) -> Dataset:
    """Load a ``.csv`` or ``.json`` image list (see the module docstring).  An image
    listed twice is a DatasetError.  A listed image that is absent fails when it is read
    (ImageReadError naming it), or with ``skip_missing`` is left out with a DatasetWarning."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such image list")
    rows = []
    if path.suffix.lower() == ".json":
        try:
            items = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise DatasetError(f"{path}:{e.lineno}: invalid JSON ({e.msg})") from None
        if not isinstance(items, list):
            raise DatasetError(f"{path}: expected a JSON list of frames, got {type(items).__name__}")
        for i, it in enumerate(items):
            where = f"{path}[{i}]"
            if not isinstance(it, dict) or "image" not in it or "split" not in it:
                raise DatasetError(f"{where}: expected an object with 'image', 'split' and 'pose' or 'matrix'")
            if ("pose" in it) == ("matrix" in it):
                raise DatasetError(f"{where}: give exactly one of 'pose' or 'matrix'")
            kind = "pose" if "pose" in it else "matrix"
            rows.append((it["image"], _check_split(it["split"], where), str(it.get("sequence", "")),
                         _pose(it[kind], kind, where)))
    elif path.suffix.lower() == ".csv":
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            cols = reader.fieldnames or []
            if "image" not in cols or "split" not in cols:
                raise DatasetError(f"{path}:1: header must have 'image' and 'split' columns, got {cols}")
            if all(c in cols for c in POSE_COLS):
                kind, keys = "pose", POSE_COLS
            elif all(c in cols for c in MATRIX_COLS):
                kind, keys = "matrix", MATRIX_COLS
            else:
                raise DatasetError(f"{path}:1: header needs the columns {POSE_COLS} or m00..m33, got {cols}")
            for line_no, r in enumerate(reader, 2):
                where = f"{path}:{line_no}"
                try:
                    vals = [float(r[k]) for k in keys]
                except (TypeError, ValueError):
                    raise DatasetError(f"{where}: not a number among {keys}") from None
                rows.append((r["image"], _check_split(r["split"], where), r.get("sequence") or "",
                             _pose(vals, kind, where)))
    else:
        raise DatasetError(f"{path}: expected a .csv or .json image list, got {path.suffix!r}")
    if not rows:
        raise DatasetError(f"{path}: no frames listed")
    base = path.parent
    seen, kept = {}, []
    for i, row in enumerate(rows):
        img = Path(row[0]) if Path(row[0]).is_absolute() else base / row[0]
        where = f"{path}[{i}]" if path.suffix.lower() == ".json" else f"{path}:{i + 2}"
        if img in seen:
            raise DatasetError(f"{where}: {row[0]} listed twice (first at {seen[img]})")
        seen[img] = where
        if skip_missing and not img.is_file():        # else: ImageReadError when it is read
            missing_image(f"{where}: image {img} not found", skip_missing)
            continue
        kept.append(row)
    rows = kept
    if not rows:
        raise DatasetError(f"{path}: none of the listed images exists")
    images = [Path(img) if Path(img).is_absolute() else base / img for img, *_ in rows]
    seqs = np.array([s for _, _, s, _ in rows])
    frames = np.zeros(len(rows), dtype=int)
    for s in np.unique(seqs):
        idx = np.flatnonzero(seqs == s)
        frames[idx] = np.arange(idx.size)
    return Dataset(name or path.stem, base, images, np.array([p for *_, p in rows]), seqs, frames,
                   np.array([sp for _, sp, _, _ in rows]), None, info={"layout": "generic"})
