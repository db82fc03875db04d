"""Cambridge Landmarks.

``dataset_train.txt`` / ``dataset_test.txt``: three header lines, then
``ImageFile X Y Z W P Q R`` per frame.  ``X Y Z`` is the camera centre in world
coordinates; ``W P Q R`` is the world-to-camera rotation quaternion, w first.  The
camera-to-world rotation is its transpose, i.e. the conjugate quaternion
``[W, -P, -Q, -R]`` -- the conversion peers most often get wrong.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from sasse.datasets.base import Dataset, DatasetError, missing_image, parse_floats
from sasse.pose import as_poses

__all__ = ["load_cambridge", "cambridge_line_to_pose"]


def cambridge_line_to_pose(values: np.ndarray) -> np.ndarray:
    """``[X Y Z W P Q R]`` (centre, world-to-camera quaternion) to ``[qw qx qy qz tx ty tz]``."""
    X, Y, Z, W, P, Q, R = values
    return np.array([W, -P, -Q, -R, X, Y, Z])


def _read_list(path: Path):
    if not path.is_file():
        raise DatasetError(f"{path}: Cambridge list file not found")
    lines = path.read_text().splitlines()
    if len(lines) < 3:
        raise DatasetError(f"{path}: expected 3 header lines, found {len(lines)} lines in all")
    out = []
    for i, line in enumerate(lines[3:], 4):
        if not line.strip():
            continue
        head, _, rest = line.strip().partition(" ")
        vals = parse_floats(rest, 7, path, i, "X Y Z W P Q R")
        try:
            pose = as_poses(cambridge_line_to_pose(vals)[None], name=f"{path}:{i}: pose")[0]
        except ValueError as e:
            raise DatasetError(str(e)) from None
        out.append((head, pose, i))
    return out


def load_cambridge(root, name: str | None = None, skip_missing: bool = False) -> Dataset:
    """Load one Cambridge Landmarks scene folder (both splits).  An image listed twice
    (in one list or both) is a DatasetError.  A listed image that is absent fails when it
    is read (ImageReadError naming it), or with ``skip_missing`` is left out with a
    DatasetWarning."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: no such Cambridge Landmarks scene folder")
    paths, poses, seqs, frames, splits = [], [], [], [], []
    seen = {}
    for split in ("train", "test"):
        lst = root / f"dataset_{split}.txt"
        for img, pose, line in _read_list(lst):
            if img in seen:
                raise DatasetError(f"{lst}:{line}: {img} listed twice (first at {seen[img]})")
            seen[img] = f"{lst.name}:{line}"
            if skip_missing and not (root / img).is_file():   # else: ImageReadError when read
                missing_image(f"{lst}:{line}: image {root / img} not found", skip_missing)
                continue
            paths.append(root / img)
            poses.append(pose)
            seqs.append(img.split("/")[0] if "/" in img else "")
            stem = Path(img).stem
            digits = "".join(ch for ch in stem if ch.isdigit())
            frames.append(int(digits) if digits else len(frames))
            splits.append(split)
    return Dataset(name or root.name, root, paths, np.array(poses).reshape(-1, 7), np.array(seqs),
                   np.array(frames), np.array(splits), None, info={"layout": "cambridge"})
