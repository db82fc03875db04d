"""From an image to a pose: the model file's descriptor + the SASSE regressor.

>>> loc = sasse.Localizer.load("model.sasse")          # doctest: +SKIP
>>> loc.localize("query.png")                         # (7,) [qw qx qy qz tx ty tz]  # doctest: +SKIP

The descriptor (local features, VLAD codebook or Fisher GMM) is read from the model
file's optional section, so the descriptor is computed exactly as at training time.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from sasse import _core, model_io
from sasse.features.descriptor import ImageDescriptor
from sasse.features.external import load_descriptors
from sasse.features.extract import extract

__all__ = ["Localizer"]


class Localizer:
    """A regressor plus the image descriptor it was trained on.

    Parameters
    ----------
    model : sasse.SASSE (fitted) or sasse._core.Model
    descriptor : ImageDescriptor (fitted) or None
        None for models on external (user) descriptors: then only
        :meth:`localize_descriptors` applies.
    """

    def __init__(self, model, descriptor: ImageDescriptor | None = None):
        from sasse.estimator import SASSE

        if isinstance(model, SASSE):
            self.estimator = model
            self.core = model.core_model("float32")
        elif isinstance(model, _core.Model):
            self.estimator = None
            self.core = model
        else:
            raise ValueError(f"model must be a fitted SASSE or a sasse._core.Model, got {type(model).__name__}")
        if descriptor is not None and descriptor.dim != self.core.dim:
            raise ValueError(f"descriptor dimension must equal the model's d = {self.core.dim}, got {descriptor.dim}")
        self.descriptor = descriptor

    @property
    def descriptor_kind(self) -> str:
        return "external" if self.descriptor is None else self.descriptor.kind

    # ------------------------------------------------------------ persistence
    @classmethod
    def load(cls, path) -> "Localizer":
        """Model and descriptor from a model file; raises sasse.FormatError / ValueError."""
        m = model_io.load(path)
        if m.descriptor_kind == "external":
            return cls(m, None)
        desc = ImageDescriptor.from_sections(m.extra_sections)
        if desc.kind != m.descriptor_kind:
            raise ValueError(f"{os.fspath(path)}: descriptor kind {m.descriptor_kind!r} in the header but a "
                             f"{desc.kind!r} section")
        return cls(m, desc)

    def save(self, path, dtype: str = "float16", metadata: dict | None = None, dataset: str | None = None,
             extra_sections=()) -> Path:
        """Write the model file with the descriptor as an optional section (flags 0);
        ``extra_sections``: more ``(tag, body, flags)`` sections (training statistics)."""
        if self.estimator is None:
            raise ValueError("save needs the fitted SASSE estimator; this Localizer was loaded from a file")
        meta = {"descriptor": {"kind": "external"} if self.descriptor is None else self.descriptor.metadata()}
        meta.update(metadata or {})
        extra = ([] if self.descriptor is None else [self.descriptor.section()]) + list(extra_sections)
        return model_io.save(self.estimator, path, dtype=dtype, metadata=meta, dataset=dataset,
                             descriptor=self.descriptor_kind, extra_sections=extra)

    @classmethod
    def fit(cls, images, poses, descriptor: ImageDescriptor | None = None, estimator=None, *, n_jobs: int = 1,
            cache_dir=None, progress: bool = False) -> "Localizer":
        """Extract local features, fit the aggregator, the global descriptors and the
        regressor (default ``SASSE()``) on training images and their poses."""
        from sasse.estimator import SASSE

        descriptor = descriptor if descriptor is not None else ImageDescriptor()
        estimator = estimator if estimator is not None else SASSE()
        images = list(images)
        poses = np.asarray(poses)
        if len(poses) != len(images):
            raise ValueError(f"got {len(images)} images but {len(poses)} poses")
        locs = extract(images, descriptor.local, n_jobs=n_jobs, cache_dir=cache_dir, progress=progress).descriptors
        descriptor.fit(locs)
        X = descriptor.aggregator.transform(locs)
        estimator.fit(X, poses)
        return cls(estimator, descriptor)

    # ------------------------------------------------------------- inference
    def _need_descriptor(self):
        if self.descriptor is None:
            raise ValueError("this model was trained on external descriptors (kind 'external'); "
                             "use localize_descriptors(X) with descriptors computed as at training time")

    def localize(self, image) -> np.ndarray:
        """Pose ``(7,)`` ``[qw qx qy qz tx ty tz]`` of one image (path or array)."""
        self._need_descriptor()
        return self.core.predict(self.descriptor.compute(image))

    def localize_batch(self, images, n_jobs: int = 1, progress: bool = False) -> np.ndarray:
        """Poses ``(n, 7)`` of a list of images; an unreadable image raises ImageReadError."""
        self._need_descriptor()
        images = list(images)
        if not images:
            return np.zeros((0, 7))
        X = extract(images, self.descriptor, n_jobs=n_jobs, progress=progress).stacked()
        return self.core.predict_batch(np.ascontiguousarray(X, np.float32))

    def localize_descriptors(self, X) -> np.ndarray:
        """Poses ``(n, 7)`` of descriptors ``X (n, d)`` (an array or a .npy path)."""
        X = load_descriptors(X, self.core.dim)
        return self.core.predict_batch(X)

    def localize_with_confidence(self, image):
        """``(pose (7,), confidence)`` of one image; confidence in (0, 1], higher = more
        trustworthy (:meth:`sasse.SASSE.predict_with_confidence`)."""
        self._need_descriptor()
        return self.core.predict_with_confidence(self.descriptor.compute(image))

    def localize_batch_with_confidence(self, images, n_jobs: int = 1, progress: bool = False):
        """``(poses (n, 7), confidences (n,))`` of a list of images."""
        self._need_descriptor()
        images = list(images)
        if not images:
            return np.zeros((0, 7)), np.zeros(0)
        X = extract(images, self.descriptor, n_jobs=n_jobs, progress=progress).stacked()
        return self.core.predict_batch_with_confidence(np.ascontiguousarray(X, np.float32))

    def localize_descriptors_with_confidence(self, X):
        """``(poses (n, 7), confidences (n,))`` of descriptors ``X (n, d)`` (array or .npy path)."""
        return self.core.predict_batch_with_confidence(load_descriptors(X, self.core.dim))

    def storage_bytes(self, as_float64: bool = False) -> dict:
        """The model's breakdown (:meth:`sasse._core.Model.storage_bytes`) plus
        ``descriptor`` (codebook / GMM) and ``total`` including it; ``as_float64`` counts
        weights and descriptor parameters at 8 bytes, the paper's convention."""
        st = dict(self.core.storage_bytes(as_float64))
        st["descriptor"] = 0 if self.descriptor is None else int(self.descriptor.parameter_bytes(as_float64))
        st["total"] += st["descriptor"]
        return st
