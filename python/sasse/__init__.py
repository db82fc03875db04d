"""sasse: tiny, fast, descriptor-agnostic 6-DOF camera relocalization (Le et al.).

>>> import sasse
>>> model = sasse.SASSE(r=50, n_clusters=4, precision=16).fit(X, poses)   # doctest: +SKIP
>>> model.predict(X_query)                       # (n, 7) [qw qx qy qz tx ty tz]  # doctest: +SKIP
"""
from sasse._core import FormatError, __version__
from sasse.estimator import PAPER, RECOMMENDED, SASSE, PartTooSmallError
from sasse.localizer import Localizer
from sasse.model_io import load
from sasse.pose import (as_poses, matrix_to_pose, pose_to_matrix, poses_from_matrices,
                        rotation_error_deg, translation_error)

__all__ = [
    "__version__",
    "SASSE",
    "PAPER",
    "RECOMMENDED",
    "FormatError",
    "PartTooSmallError",
    "Localizer",
    "load",
    "as_poses",
    "matrix_to_pose",
    "pose_to_matrix",
    "poses_from_matrices",
    "rotation_error_deg",
    "translation_error",
]
