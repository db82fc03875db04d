"""From an image to a pose: the model file's descriptor + the SASSE regressor.

>>> loc = sasse.Localizer.load("model.sasse")          # doctest: +SKIP
>>> loc.localize("query.png")                         # (7,) [qw qx qy qz tx ty tz]  # doctest: +SKIP

The descriptor (local features, VLAD codebook or Fisher GMM) is read from the model
file's optional section, so the descriptor is computed exactly as at training time.
"""
from __future__ import annotations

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
            self.core = model.core_model(model._check_dtype(model.dtype))   # what its file predicts
        elif isinstance(model, _core.Model):
            self.estimator = None
            self.core = model
        else:
            raise ValueError(f"model must be a fitted SASSE or a sasse._core.Model, got {type(model).__name__}")
        if descriptor is not None and descriptor.dim != self.core.dim:
            raise ValueError(f"descriptor dimension must equal the model's d = {self.core.dim}, got {descriptor.dim}")
        self.descriptor = descriptor
        #: Optional landmark map (sasse.landmarks.LandmarkMapData): localize refines with it.
        self.landmarks = None
        self._landmark_core = None

    @property
    def descriptor_kind(self) -> str:
        return "external" if self.descriptor is None else self.descriptor.kind

    # ------------------------------------------------------------ persistence
    @classmethod
    def load(cls, path) -> "Localizer":
        """Model and descriptor from a model file; raises sasse.FormatError / ValueError."""
        m = model_io.load(path)                     # the C++ reader validates every section
        if m.descriptor_kind == "external":
            loc = cls(m, None)
        else:
            loc = cls(m, ImageDescriptor.from_model(m))   # the header's kind has its section (checked at load)
        from sasse.landmarks.mapfile import LandmarkMapData

        loc._attach_landmarks(LandmarkMapData.from_model(m))   # validated by the load already
        return loc

    def set_landmarks(self, landmarks) -> None:
        """Attach (or with None, remove) a landmark map: localize then refines with it.
        The map's sections are validated by the C++ reader first (sasse.FormatError
        naming the field); on any error the localizer keeps its previous map."""
        if landmarks is not None:
            landmarks.check()
        self._attach_landmarks(landmarks)

    def _attach_landmarks(self, landmarks) -> None:
        # Builds the C++ map before anything is replaced, so an error keeps the old map.
        core = None if landmarks is None else landmarks.core()
        self.landmarks, self._landmark_core = landmarks, core

    def save(self, path, dtype: str | None = None, metadata: dict | None = None, dataset: str | None = None,
             extra_sections=()) -> Path:
        """Write the model file with the descriptor as an optional section (flags 0);
        ``dtype`` defaults to the estimator's (:func:`sasse.model_io.save`);
        ``extra_sections``: more ``(tag, body, flags)`` sections (training statistics)."""
        if self.estimator is None:
            raise ValueError("save needs the fitted SASSE estimator; this Localizer was loaded from a file")
        meta = {"descriptor": {"kind": "external"} if self.descriptor is None else self.descriptor.metadata()}
        meta.update(metadata or {})
        extra = [] if self.descriptor is None else self.descriptor.sections()
        if self.landmarks is not None:
            extra += self.landmarks.sections()
        extra += list(extra_sections)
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

    def localize(self, image, refine: bool = True) -> np.ndarray:
        """Pose ``(7,)`` ``[qw qx qy qz tx ty tz]`` of one image (path or array); refined
        with the landmark map when the model has one, unless ``refine=False``."""
        if refine and self.landmarks is not None:
            return self.localize_refined(image)["pose"]
        self._need_descriptor()
        return self.core.predict(self.descriptor.compute(image))

    def localize_refined(self, image, *, restrict_to_prior: bool = True, margin: float = 0.5,
                         ratio: float | None = None, separation: float | None = None,
                         threshold: float = 4.0, min_inliers: int = 12, retry_all: bool = True) -> dict:
        """SASSE pose refined by the landmark map (``sasse._core.landmarks.LandmarkMap
        .localize``): a dict with ``pose``, ``prior`` (SASSE's), ``refined`` (False: the
        prior was kept), ``num_matches``, ``num_inliers``, ``confidence`` and per-stage
        seconds ``seconds_features``, ``seconds_sasse``, ``seconds_matching``,
        ``seconds_ransac``.  Raises ValueError when the model has no landmark map."""
        import time

        from sasse.features.local import load_gray

        self._need_descriptor()
        if self.landmarks is None:
            raise ValueError("this model has no landmark map (train with --landmarks)")
        gray = load_gray(image)
        t0 = time.perf_counter()
        prior = self.core.predict(self.descriptor.compute(gray))
        seconds_sasse = time.perf_counter() - t0
        r = self.refine_prior(gray, prior, restrict_to_prior=restrict_to_prior, margin=margin, ratio=ratio,
                              separation=separation, threshold=threshold, min_inliers=min_inliers,
                              retry_all=retry_all)
        r["seconds_sasse"] = seconds_sasse
        return r

    def refine_prior(self, image, prior, *, restrict_to_prior: bool = True, margin: float = 0.5,
                     ratio: float | None = None, separation: float | None = None,
                     threshold: float = 4.0, min_inliers: int = 12, retry_all: bool = True) -> dict:
        """A given prior pose ``(7,)`` refined by the landmark map from one image's
        RootSIFT features: the dict of :meth:`localize_refined` (without
        ``seconds_sasse``).  With ``restrict_to_prior`` and ``retry_all``, a frame that
        falls back is matched again against every landmark (a prior off by more than
        the margin; stage times add up; ``retried_all`` says so).  ``ratio`` (Lowe's
        ratio test) and ``separation`` (metres: the test's second neighbour is the
        nearest landmark that far from the first) default to the C++ core's
        ``LandmarkQueryOptions``.  Raises ValueError when the model has no landmark map."""
        import time

        from sasse.features.local import load_gray
        from sasse.landmarks.build import rootsift

        if self.landmarks is None:
            raise ValueError("this model has no landmark map (train with --landmarks)")
        prior = np.asarray(prior, float)
        if prior.shape != (7,):
            raise ValueError(f"prior must have shape (7,), got {prior.shape}")
        t0 = time.perf_counter()
        kp, desc = rootsift(load_gray(image), self.landmarks.max_features)
        t1 = time.perf_counter()
        i = self.landmarks.intrinsics
        kw = dict(image_size=(int(i["width"]), int(i["height"])), margin=margin, threshold=threshold,
                  min_inliers=min_inliers, retry_all=retry_all)
        kw.update({k: v for k, v in (("ratio", ratio), ("separation", separation)) if v is not None})
        r = self._landmark_core.localize(kp, desc, self.landmarks.K, prior, restrict_to_prior=restrict_to_prior, **kw)
        r["prior"] = prior
        r["seconds_features"] = t1 - t0
        return r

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
        """:func:`sasse.model_io.storage`: the parameters at their stored dtype, pose model
        (``model``) and ``descriptor`` (codebook / GMM) apart, ``total`` both.
        ``as_float64`` counts weights and descriptor parameters at 8 bytes instead, the
        paper's convention."""
        if not as_float64:
            return model_io.storage(self)
        st = dict(self.core.storage_bytes(True))
        st["model"] = st["total"]
        st["descriptor"] = 0 if self.descriptor is None else int(self.descriptor.parameter_bytes(True))
        st["total"] += st["descriptor"]
        return st
