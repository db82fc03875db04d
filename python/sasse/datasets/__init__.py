"""Dataset loaders: 7-Scenes, Cambridge Landmarks, COLMAP models, kapture folders and a
generic CSV/JSON list (docs/datasets.md describes every format).

Each returns a :class:`Dataset` of image paths (never decoded here), canonical poses
``(n, 7)`` ``[qw qx qy qz tx ty tz]`` (camera-to-world rotation, camera centre in
metres), sequence names, frame indices and the split of every frame.
"""
from sasse.datasets.base import Dataset, DatasetError, DatasetWarning
from sasse.datasets.cambridge import load_cambridge
from sasse.datasets.colmap import read_colmap_model, load_colmap
from sasse.datasets.generic import load_generic
from sasse.datasets.kapture import load_kapture
from sasse.datasets.sevenscenes import SEVEN_SCENES_INTRINSICS, load_7scenes
from sasse.datasets.detect import FORMATS, check_same_size, detect_format, load_dataset

__all__ = ["Dataset", "DatasetError", "DatasetWarning", "load_7scenes", "load_cambridge", "load_generic", "load_colmap",
           "read_colmap_model", "load_kapture", "SEVEN_SCENES_INTRINSICS", "FORMATS", "detect_format",
           "load_dataset", "check_same_size"]
