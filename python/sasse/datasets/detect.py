"""Which loader reads a dataset path, and checks shared by every loader's users."""
from __future__ import annotations

from pathlib import Path

from sasse.datasets.base import Dataset, DatasetError
from sasse.datasets.cambridge import load_cambridge
from sasse.datasets.colmap import find_model_dir, load_colmap
from sasse.datasets.generic import load_generic
from sasse.datasets.kapture import is_kapture, load_kapture
from sasse.datasets.sevenscenes import load_7scenes

__all__ = ["FORMATS", "detect_format", "load_dataset", "check_same_size"]

FORMATS = ("auto", "7scenes", "cambridge", "generic", "colmap", "kapture")
#: Formats without a split of their own, which take a test list (sasse.datasets.splits).
SPLIT_BY_LIST = ("colmap", "kapture")


def detect_format(path) -> str:
    """7scenes (TrainSplit.txt), cambridge (dataset_train.txt), kapture (sensors/sensors.txt
    or mapping/sensors/sensors.txt), colmap (cameras + images .bin/.txt in the folder, in
    sparse/0 or in sparse) or generic (a .csv/.json file), checked in this order."""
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
    if is_kapture(p):
        return "kapture"
    if find_model_dir(p) is not None:
        return "colmap"
    raise DatasetError(f"{p}: not a 7-Scenes scene (no TrainSplit.txt), a Cambridge scene (no "
                       "dataset_train.txt), a kapture folder (no sensors/sensors.txt) nor a COLMAP model "
                       "(no cameras and images .bin/.txt); pass --format or a .csv/.json list")


def load_dataset(path, fmt: str = "auto", *, images_dir=None, test_list=None, skip_missing: bool = False,
                 dedupe: bool = False) -> Dataset:
    """The Dataset at ``path`` in format ``fmt`` (``auto``: :func:`detect_format`).
    ``images_dir`` (COLMAP only) and ``test_list`` (COLMAP and kapture) are passed to
    :func:`load_colmap` / :func:`load_kapture`; for other formats they are errors.
    ``skip_missing`` (7-Scenes, Cambridge, generic lists): a listed image that does not
    exist is left out with a warning instead of an error.  ``dedupe`` (COLMAP and
    kapture): duplicate records keep the first, with a warning, instead of an error."""
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")
    fmt = detect_format(path) if fmt == "auto" else fmt
    if images_dir is not None and fmt != "colmap":
        raise DatasetError(f"{path}: --images applies to COLMAP models only, this is a {fmt} dataset")
    if test_list is not None and fmt not in SPLIT_BY_LIST:
        raise DatasetError(f"{path}: --test-list applies to COLMAP and kapture only; a {fmt} dataset "
                           "has its own split")
    if dedupe and fmt not in SPLIT_BY_LIST:
        raise DatasetError(f"{path}: --dedupe applies to COLMAP and kapture only; a {fmt} dataset refuses "
                           "duplicates")
    if fmt == "colmap":
        return load_colmap(path, images_dir, test_list=test_list, dedupe=dedupe)
    if fmt == "kapture":
        return load_kapture(path, test_list=test_list, dedupe=dedupe)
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
