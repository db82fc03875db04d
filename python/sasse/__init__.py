"""sasse: tiny, fast, descriptor-agnostic 6-DOF camera relocalization (Le et al.).

>>> import sasse
>>> model = sasse.SASSE(r=50, n_clusters=4, precision=16).fit(X, poses)   # doctest: +SKIP
>>> model.predict(X_query)                       # (n, 7) [qw qx qy qz tx ty tz]  # doctest: +SKIP
>>> loc = sasse.load("scene.sasse")              # a sasse.Localizer; its pose model: loc.model  # doctest: +SKIP
>>> loc.localize("query.png").pose               # (7,), refined by the file's landmark map  # doctest: +SKIP

``import sasse`` loads nothing: the C++ core (``Model``, ``FormatError``,
``__version__``), the estimator (scikit-learn), the localizer
(OpenCV) and every subpackage (``sasse.datasets``, ``sasse.pgo``, ``sasse.features``,
``sasse.baselines``, ``sasse.experiments``, ...) are imported on first attribute access
(PEP 562), so ``import sasse`` stays fast (the ``sasse`` command's Ctrl-C handling starts
before any of it: sasse._entry), and ``sasse.datasets.load_7scenes`` works
without a separate import.
"""
from __future__ import annotations

import importlib

#: Public names defined in a submodule: name -> module, imported on first access.
_LAZY_NAMES = {
    "__version__": "sasse._core",
    "Model": "sasse._core",
    "FormatError": "sasse._core",
    "SASSE": "sasse.estimator",
    "PAPER": "sasse.estimator",
    "RECOMMENDED": "sasse.estimator",
    "PRESETS": "sasse.estimator",
    "PartTooSmallError": "sasse.estimator",
    "Localizer": "sasse.localizer",
    "Features": "sasse.features.query",
    "LocalizerOptions": "sasse.localizer",
    "LocalizationResult": "sasse.localizer",
    "LandmarkQueryOptions": "sasse.localizer",
    "RansacOptions": "sasse.localizer",
    "TrackerOptions": "sasse.localizer",
    "select": "sasse.selection",
    "load": "sasse.localizer",
    "as_poses": "sasse.pose",
    "matrix_to_pose": "sasse.pose",
    "pose_to_matrix": "sasse.pose",
    "poses_from_matrices": "sasse.pose",
    "rotation_error_deg": "sasse.pose",
    "translation_error": "sasse.pose",
}

#: Subpackages and modules reachable as ``sasse.<name>`` after ``import sasse``.
_SUBMODULES = frozenset({
    "baselines", "cli", "cmake", "codec", "datasets", "demo", "embedding", "estimator",
    "evaluation", "experiments", "features", "localizer", "model_io", "pgo", "plots", "pose",
    "progress", "report", "results", "scale", "landmarks", "selection", "stats", "synthetic", "workflow",
})

__all__ = [
    *_LAZY_NAMES,
    *sorted(_SUBMODULES),
]


def __getattr__(name: str):
    if name in _LAZY_NAMES:
        value = getattr(importlib.import_module(_LAZY_NAMES[name]), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f"sasse.{name}")
    else:
        raise AttributeError(f"module 'sasse' has no attribute {name!r}")
    globals()[name] = value   # later accesses skip __getattr__
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
