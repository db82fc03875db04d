"""Train/test splits and sequences for formats that have no split of their own
(COLMAP models, a single kapture folder): the one rule, used by both loaders.

- With a test list (a text file, one image name per line; only the first
  whitespace-separated token counts, so hloc's query lists with intrinsics
  ``name MODEL W H PARAMS...`` work as they are, their cameras validated by the
  camera table as a model's are; ``#`` lines are comments), the
  listed images are the test split and all others the training split.  A listed
  name that is not an image of the dataset is an error (a typo would otherwise
  silently move nothing).
- Without one, every :data:`TEST_EVERY`-th image in name order is a test image (the
  1st, 9th, 17th, ...): the hold-out rule of the LLFF / mip-NeRF scenes, deterministic
  and spread over the whole capture.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from sasse.datasets.base import DatasetError

__all__ = ["TEST_EVERY", "read_name_list", "read_query_list", "assign_splits", "sequences_and_frames"]

#: Without a test list, images ``0, TEST_EVERY, 2 TEST_EVERY, ...`` in name order are the test split.
TEST_EVERY = 8


def read_name_list(path) -> list[str]:
    """Image names of a list file (first token of each non-comment line); the camera
    after a name (hloc's ``MODEL W H PARAMS...``) must be one the camera table accepts
    (DatasetError naming the line otherwise)."""
    return [name for name, _ in read_query_list(path)]


def read_query_list(path) -> list:
    """``(name, camera or None)`` of each line of a list file (hloc's query lists: ``name``
    or ``name MODEL W H PARAMS...``); DatasetError naming the file and line for a camera
    the camera table refuses."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DatasetError(f"{p}: test list not found") from None
    except UnicodeDecodeError as e:
        raise DatasetError(f"{p}: test list is not UTF-8 text (byte {e.start})") from None
    from sasse.datasets.camera import parse_camera

    out = []
    for i, ln in enumerate(text.splitlines(), 1):
        if not ln.strip() or ln.startswith("#"):
            continue
        tok = ln.split(maxsplit=1)
        # hloc's camera of the query: validated as the model's are
        out.append((tok[0], parse_camera(f"{p}:{i}: {tok[0]}", tok[1]) if len(tok) > 1 else None))
    if not out:
        raise DatasetError(f"{p}: the test list names no image")
    return out


def assign_splits(names, test_list=None) -> np.ndarray:
    """``"train"``/``"test"`` per name (see the module docstring for the rule)."""
    names = list(names)
    if test_list is None:
        order = sorted(range(len(names)), key=lambda i: names[i])
        splits = np.full(len(names), "train", dtype="<U5")
        splits[[i for rank, i in enumerate(order) if rank % TEST_EVERY == 0]] = "test"
        return splits
    listed = read_name_list(test_list)
    known = set(names)
    missing = [n for n in listed if n not in known]
    if missing:
        raise DatasetError(f"{test_list}: {len(missing)} listed name(s) are not images of the dataset, "
                           f"e.g. {missing[:3]}")
    wanted = set(listed)
    return np.array(["test" if n in wanted else "train" for n in names], dtype="<U5")


def sequences_and_frames(names, keys=None, sequences=None):
    """Sequence of each image (default: the folder part of its name, ``""`` at the top
    level) and its frame index: its rank within the sequence by ``keys`` (default: the name)."""
    names = list(names)
    seqs = np.array([n.rsplit("/", 1)[0] if "/" in n else "" for n in names] if sequences is None
                    else [str(s) for s in sequences])
    keys = names if keys is None else list(keys)
    frames = np.zeros(len(names), dtype=int)
    for s in np.unique(seqs):
        idx = np.flatnonzero(seqs == s)
        frames[idx[sorted(range(idx.size), key=lambda j: keys[idx[j]])]] = np.arange(idx.size)
    return seqs, frames
