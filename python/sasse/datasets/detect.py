"""Which loader reads a dataset path, and checks shared by every loader's users."""
from __future__ import annotations

from pathlib import Path

from sasse.datasets.base import Dataset, DatasetError
from sasse.datasets.cambridge import load_cambridge
from sasse.datasets.generic import load_generic
from sasse.datasets.sevenscenes import load_7scenes

__all__ = ["FORMATS", "detect_format", "load_dataset", "check_same_size"]

FORMATS = ("auto", "7scenes", "cambridge", "generic")


def detect_format(path) -> str:
    """7scenes (TrainSplit.txt), cambridge (dataset_train.txt) or generic (.csv/.json)."""
    p = Path(path)
    if not p.exists():
        raise DatasetError(f"{p}: no such dataset folder or file")
    if p.is_file():
        if p.suffix.lower() in (".csv", ".json"):
            return "generic"
        raise DatasetError(f"{p}: a dataset file must be a .csv or .json image list")
    if (p / "TrainSplit.txt").is_file():
        return "7scenes"
    if (p / "dataset_train.txt").is_file():
        return "cambridge"
    raise DatasetError(f"{p}: not a 7-Scenes scene (no TrainSplit.txt) nor a Cambridge scene "
                       "(no dataset_train.txt); pass --format or a .csv/.json list")


def load_dataset(path, fmt: str = "auto", skip_missing: bool = False) -> Dataset:
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")
    fmt = detect_format(path) if fmt == "auto" else fmt
    return {"7scenes": load_7scenes, "cambridge": load_cambridge, "generic": load_generic}[fmt](
        path, skip_missing=skip_missing)


def check_same_size(paths):
    """All images of a run must share one size (descriptors would not be comparable)."""
    from sasse.features.local import read_image   # refuses FIFOs and oversized images

    sizes = {}
    for p in paths:
        img = read_image(p)
        sizes.setdefault(img.shape[:2], p)
        if len(sizes) > 1:
            (s1, p1), (s2, p2) = list(sizes.items())[:2]
            raise DatasetError(f"mixed image sizes: {p1} is {s1[1]}x{s1[0]}, {p2} is {s2[1]}x{s2[0]}")
