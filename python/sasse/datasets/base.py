"""The Dataset record and the loaders' error type."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["Dataset", "DatasetError", "DatasetWarning", "parse_floats", "floats_at", "check_unit_quaternion",
           "missing_image", "Duplicates"]


class DatasetError(ValueError):
    """A dataset folder or file that cannot be read as documented; names file and line."""


class DatasetWarning(UserWarning):
    """Frames left out of a dataset on request (``skip_missing``), or a dataset that does
    not match the model evaluated on it."""


def missing_image(message: str, skip_missing: bool) -> None:
    """A listed or posed frame whose image file is absent: a DatasetError, or with
    ``skip_missing`` a DatasetWarning (the frame is then left out by the caller)."""
    if not skip_missing:
        raise DatasetError(message + "; pass --skip-missing (skip_missing=True) to leave such frames out")
    import warnings

    warnings.warn(message + "; frame skipped", DatasetWarning, stacklevel=3)


class Duplicates:
    """Records keyed by what must be unique in one file (an image id, an image name, a
    timestamp and device): a repeated key is a DatasetError naming both places, or with
    ``dedupe`` the later record is dropped and :meth:`warn` reports how many were.

    ``first(key, where, what)`` is True for the first record of a key (keep it) and
    False for a repeat (drop it; only with ``dedupe``); ``what`` names the key in the
    message (``"image id 3"``), ``where`` the place (``"line 7"``, ``"record 2 (byte 120)"``)."""

    def __init__(self, path, dedupe: bool = False):
        self.path, self.dedupe = path, dedupe
        self.seen: dict = {}
        self.dropped: list = []

    def first(self, key, where: str, what: str) -> bool:
        if key not in self.seen:
            self.seen[key] = where
            return True
        msg = f"{what} at {where} repeats {what} at {self.seen[key]}"
        if not self.dedupe:
            raise DatasetError(f"{self.path}: {msg} (pass --dedupe (dedupe=True) to keep the first "
                               "and drop the repeats)")
        self.dropped.append(msg)
        return False

    def warn(self) -> None:
        """One DatasetWarning with the number of records dropped and the first of them."""
        if self.dropped:
            import warnings

            n = len(self.dropped)
            warnings.warn(f"{self.path}: dropped {n} duplicate record{'s' if n > 1 else ''}, keeping the "
                          f"first of each ({self.dropped[0]}{', ...' if n > 1 else ''})", DatasetWarning,
                          stacklevel=3)


@dataclass
class Dataset:
    """Frames of one scene.  Arrays are aligned: row i is frame i.

    ``relative_poses``, when given, holds visual-odometry relative poses between
    consecutive frames of a sequence (row i: from frame i-1 to frame i, NaN for the
    first frame of each sequence), for pose-graph refinement.
    """

    name: str
    root: Path
    image_paths: list
    poses: np.ndarray            # (n, 7)
    sequences: np.ndarray        # (n,) sequence name of each frame
    frames: np.ndarray           # (n,) frame index within its sequence
    splits: np.ndarray           # (n,) "train" or "test"
    intrinsics: dict | None = None
    relative_poses: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.image_paths)

    def __repr__(self) -> str:          # the dataclass repr would print every path and pose
        n_train = int(np.sum(self.splits == "train"))
        layout = self.info.get("layout") if isinstance(self.info, dict) else None
        return (f"Dataset({self.name!r}, root={str(self.root)!r}, {len(self)} frames: {n_train} train, "
                f"{len(self) - n_train} test, {len(np.unique(self.sequences))} sequences"
                + (f", layout {layout!r}" if layout else "") + ")")

    def subset(self, mask) -> "Dataset":
        mask = np.asarray(mask)
        idx = np.flatnonzero(mask) if mask.dtype == bool else mask
        return Dataset(self.name, self.root, [self.image_paths[i] for i in idx], self.poses[idx],
                       self.sequences[idx], self.frames[idx], self.splits[idx], self.intrinsics,
                       None if self.relative_poses is None else self.relative_poses[idx], dict(self.info))

    def split(self, which: str) -> "Dataset":
        """The frames of one split; an empty split is an error naming the dataset."""
        if which not in ("train", "test"):
            raise ValueError(f"split must be 'train' or 'test', got {which!r}")
        sub = self.subset(self.splits == which)
        if len(sub) == 0:
            raise DatasetError(f"{self.root}: the {which} split of {self.name} is empty")
        return sub


def floats_at(tokens, where: str, what: str, shown: str | None = None) -> np.ndarray:
    """Finite floats of ``tokens``; DatasetError naming ``where`` (file:line or byte) and
    ``what``, quoting ``shown`` (default: the tokens)."""
    shown = " ".join(str(t) for t in tokens) if shown is None else shown
    try:
        vals = np.array([float(t) for t in tokens], dtype=np.float64)
    except ValueError:
        raise DatasetError(f"{where}: not a number in {what}: {shown!r}") from None
    if not np.all(np.isfinite(vals)):
        raise DatasetError(f"{where}: NaN or Inf in {what}: {shown!r}")
    return vals


def parse_floats(text: str, count: int, path: Path, line_no: int, what: str) -> np.ndarray:
    """``count`` floats from whitespace-separated ``text``; DatasetError naming path:line."""
    parts = text.split()
    if len(parts) != count:
        raise DatasetError(f"{path}:{line_no}: expected {count} numbers ({what}), found {len(parts)}: {text.strip()!r}")
    return floats_at(parts, f"{path}:{line_no}", what, text.strip())


def check_unit_quaternion(q, where: str) -> None:
    """DatasetError naming ``where`` unless ``|‖q‖ - 1| <= pose.QUAT_NORM_TOL``."""
    from sasse.pose import QUAT_NORM_TOL

    norm = float(np.linalg.norm(q))
    if not abs(norm - 1.0) <= QUAT_NORM_TOL:
        raise DatasetError(f"{where}: quaternion {np.asarray(q).tolist()} has norm {norm:.6g}, not 1 "
                           f"(within {QUAT_NORM_TOL:g}); is the order qw qx qy qz?")
