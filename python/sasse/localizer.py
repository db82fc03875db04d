"""From a query to a pose: the model file's descriptor, the SASSE regressor and the
landmark map, through one typed path.

>>> loc = sasse.load("model.sasse")                       # doctest: +SKIP
>>> r = loc.localize("query.png")                          # doctest: +SKIP
>>> r.pose, r.refined, r.seconds_total                     # doctest: +SKIP

A query is an image (a path, or an integer array H x W / H x W x 3), a
:class:`sasse.Features` (keypoints, descriptors, image size) or float global
descriptors ``(d,)`` / ``(n, d)`` (SASSE's prior alone); a list gives a list.  The
answer is a :class:`sasse.LocalizationResult` (``sasse._core.LocalizationResult``),
the options a :class:`sasse.LocalizerOptions`, both the C++ structs of
``sasse/localizer.hpp``.  One extraction per query: when the global descriptor was
trained on the map's features, its VLAD is computed from the matched keypoints'
descriptors (:mod:`sasse.features.query`).
"""
from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from sasse import _core, model_io
from sasse.features.descriptor import ImageDescriptor
from sasse.features.extract import extract
from sasse.features.query import (Features, keypoints_in_original, query_extractor, resize_for_camera,
                                  shares_extraction)

__all__ = ["Localizer", "Features", "LocalizerOptions", "LocalizationResult", "LandmarkQueryOptions",
           "RansacOptions", "TrackerOptions", "load"]

#: The C++ structs of sasse/localizer.hpp and sasse/landmarks.hpp (defaults there only).
LocalizerOptions = _core.LocalizerOptions
LocalizationResult = _core.LocalizationResult
LandmarkQueryOptions = _core.landmarks.LandmarkQueryOptions
RansacOptions = _core.landmarks.RansacOptions
TrackerOptions = _core.TrackerOptions


class Localizer:
    """A regressor plus the image descriptor it was trained on.

    Parameters
    ----------
    model : sasse.SASSE (fitted) or sasse._core.Model
    descriptor : ImageDescriptor (fitted) or None
        None for models on external (user) descriptors: then :meth:`localize` takes
        global descriptors only.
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
        self._query = None            # the C++ query path (sasse._core.Localizer), built on first use
        self._extractor = None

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
        self._query = self._extractor = None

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
    @property
    def model(self) -> "_core.Model":
        """The pose model (``sasse._core.Model``)."""
        return self.core

    @property
    def mapping_camera(self):
        """The camera of the landmark map (``sasse._core.camera.Camera``), or None
        without a map: a query image without ``camera=`` must have its size."""
        if self.landmarks is None:
            return None
        from sasse.datasets.camera import camera_of

        return camera_of(self.landmarks.intrinsics)

    @property
    def extractor(self):
        """The query's local features (:func:`sasse.features.query.query_extractor`): the
        map's when the model has one, else the global descriptor's; None for external
        descriptors without a map."""
        if self._extractor is None:
            self._extractor = query_extractor(self.landmarks, self.descriptor)
        return self._extractor

    @property
    def shared_extraction(self) -> bool:
        """True when one extraction feeds the global descriptor and the matcher."""
        return shares_extraction(self.extractor, self.descriptor)

    def _query_core(self) -> "_core.Localizer":
        if self._query is None:
            vlad = None
            if self.descriptor is not None and self.descriptor.kind == "vlad":
                vlad = self.descriptor.aggregator.encoder()
            lm = None
            if self.landmarks is not None:
                from sasse.landmarks.mapfile import MAP_FEATURES

                i = self.landmarks.intrinsics
                lm = {"map": self._landmark_core, "K": self.landmarks.K, "width": int(i["width"]),
                      "height": int(i["height"]), "feature_kind": MAP_FEATURES[self.landmarks.feature],
                      "max_features": int(self.landmarks.max_features)}
            self._query = _core.Localizer.from_parts(self.core, vlad, lm)
        return self._query

    def localize(self, query, *, camera=None, options=None):
        """Localize a query: a :class:`sasse.LocalizationResult`, or a list of them for a
        list (or an ``(n, d)`` array of global descriptors).

        query : an image (a path, or an integer array H x W, H x W x 3 BGR, H x W x 4),
            a :class:`sasse.Features` (the map's local features), or float global
            descriptors ``(d,)`` / ``(n, d)`` (SASSE's prior alone, ``refined`` False).
        camera : None, a COLMAP camera string ``"MODEL W H PARAMS..."`` or a
            ``sasse._core.camera.Camera``.  None: the query comes from the mapping
            camera, so an image (or features) of another size is refused; an image of
            the same size is taken to be from the mapping camera.  With a camera, the
            image is resized by the focal ratio to the mapping camera's scale before
            extraction, and the keypoints are undistorted through the camera and
            re-projected with the map's K before matching.
        options : a :class:`sasse.LocalizerOptions` (None: its defaults): ``refine``,
            ``landmarks`` (matching, ``landmarks.ransac``).

        Errors: ValueError naming the shape and d for a float array that is neither
        ``(d,)`` nor ``(n, d)``, both dimensions for features of another dimension
        than the map's, both sizes for an image or features whose size is not the
        camera's; ``sasse._core.camera.CameraError`` (a ValueError, ``.field``) for a
        camera string that does not parse; :class:`~sasse.features.local.ImageReadError`
        for an unreadable image; TypeError for another kind of query, camera or options.
        """
        options = _check_options(options)
        camera = _check_camera(camera)
        if isinstance(query, (list, tuple)):
            return [self._localize_one(q, camera, options) for q in query]
        if isinstance(query, np.ndarray) and query.dtype.kind == "f":
            X = self._check_global(query)
            if X.ndim == 2:
                return [self._query_core().localize_descriptor(x) for x in X]
            return self._query_core().localize_descriptor(X)
        return self._localize_one(query, camera, options)

    def _check_global(self, X) -> np.ndarray:
        d = self.core.dim
        if X.ndim not in (1, 2) or X.shape[-1] != d:
            raise ValueError(f"global descriptors must have shape ({d},) or (n, {d}) (d = {d}, the model's), got "
                             f"{X.shape}; an image must be an integer array")
        return np.ascontiguousarray(X, np.float32)

    def _localize_one(self, q, camera, options):
        if isinstance(q, Features):
            return self._from_features(q, camera, options)
        if isinstance(q, (str, bytes, Path, os.PathLike)) or (isinstance(q, np.ndarray) and q.dtype.kind in "iu"):
            return self._from_image(q, camera, options)
        if isinstance(q, np.ndarray) and q.dtype.kind == "f":
            X = self._check_global(q)
            if X.ndim != 1:
                raise ValueError(f"a list item of global descriptors must have shape ({self.core.dim},), got {X.shape}")
            return self._query_core().localize_descriptor(X)
        raise TypeError(f"query must be an image (a path or an integer array), sasse.Features or float global "
                        f"descriptors, got {type(q).__name__}")

    def _check_size(self, size, camera, what):
        want = None
        if camera is not None:
            want, whose = (int(camera.width), int(camera.height)), "the camera's"
        elif self.mapping_camera is not None:
            mc = self.mapping_camera
            want, whose = (int(mc.width), int(mc.height)), "the mapping camera's"
        if want is not None and tuple(size) != want:
            hint = "" if camera is not None else "; give the query's camera (camera=\"MODEL W H PARAMS...\")"
            raise ValueError(f"{what} is {size[0]} x {size[1]} pixels, {whose} is {want[0]} x {want[1]}{hint}")

    def _need_descriptor(self):
        if self.descriptor is None:
            raise ValueError("this model was trained on external descriptors (kind 'external'): query it with "
                             "global descriptors (d,) / (n, d) computed as at training time")

    def _from_image(self, image, camera, options):
        gray, scale, t0 = self._gray(image, camera)
        if not self.shared_extraction and not (options.refine and self.landmarks is not None):
            x = self.descriptor.compute(gray)          # the prior alone: the map's features are not needed
            r = self._query_core().localize_descriptor(np.ascontiguousarray(x, np.float32))
            r.seconds_descriptor += time.perf_counter() - t0
            return r
        kp, desc, x, seconds_features, seconds_descriptor = self._image_features(gray, scale, t0)
        r = self._run(kp, desc, camera, options, x)
        r.seconds_features += seconds_features
        r.seconds_descriptor += seconds_descriptor
        return r

    def _gray(self, image, camera):
        """(grey image at the mapping camera's scale, the scale, the time the query
        started: after decoding a file)."""
        from sasse.features.local import read_image, to_gray

        self._need_descriptor()
        if isinstance(image, np.ndarray):
            t0 = time.perf_counter()
            gray = to_gray(image)
        else:
            gray = read_image(image)                  # decoding is not a stage of the query
            t0 = time.perf_counter()
        h, w = gray.shape[:2]
        self._check_size((w, h), camera, "the image")
        mc = self.mapping_camera
        scale = (1.0, 1.0)
        if camera is not None and mc is not None:
            gray, scale = resize_for_camera(gray, camera, mc)
        return gray, scale, t0

    def _image_features(self, gray, scale, t0):
        """(keypoints in the query's pixels, descriptors, the global descriptor or None
        when the C++ path computes it from the descriptors, seconds of the features,
        seconds of the global descriptor)."""
        kp, desc = self.extractor.keypoints_and_descriptors(gray)
        kp = keypoints_in_original(kp, scale)
        seconds_features = time.perf_counter() - t0
        x, seconds_descriptor = None, 0.0
        if not self.shared_extraction or self.descriptor.kind != "vlad":
            t1 = time.perf_counter()
            x = self.descriptor.encode(desc) if self.shared_extraction else self.descriptor.compute(gray)
            seconds_descriptor = time.perf_counter() - t1
        return kp, desc, x, seconds_features, seconds_descriptor

    def _from_features(self, f, camera, options):
        kp, desc, x, seconds_descriptor = self._feature_query(f, camera)
        r = self._run(kp, desc, camera, options, x)
        r.seconds_descriptor += seconds_descriptor
        return r

    def _feature_query(self, f, camera):
        """(keypoints, descriptors, global descriptor or None, its seconds) of a
        :class:`Features` query, checked against the model's features."""
        self._check_size(f.image_size, camera, "the features' image")
        ext = self.extractor
        if ext is None:
            self._need_descriptor()
        if f.dim != ext.dim:
            whose = "map's" if self.landmarks is not None else "descriptor's"
            raise ValueError(f"features have D = {f.dim}, the model's {whose} local features {ext.kind!r} have "
                             f"D = {ext.dim}")
        if self.descriptor is None:
            self._need_descriptor()
        x, seconds_descriptor = None, 0.0
        if not self.shared_extraction:
            raise ValueError(f"this model's global descriptor uses {self.descriptor.local.kind!r} features and its "
                             f"map {ext.kind!r}: features alone cannot give the prior; query with the image")
        if self.descriptor.kind != "vlad":
            t1 = time.perf_counter()
            x = self.descriptor.encode(f.descriptors)
            seconds_descriptor = time.perf_counter() - t1
        return f.keypoints, f.descriptors, x, seconds_descriptor

    def track(self, frames, *, camera=None, options=None) -> list:
        """Localize a sequence, frame after frame, each frame's prior the previous
        frame's refined pose (``sasse._core.Tracker``, sasse/tracker.hpp): a list of
        :class:`sasse.LocalizationResult`, ``tracked`` True where the previous pose was
        the prior.

        While tracking, a frame is matched only against the landmarks visible from the
        previous pose (no global descriptor, no SASSE prior); a frame that refines with
        fewer than ``min_inliers`` inliers, or moved more than ``max_step_m`` /
        ``max_step_deg`` from the previous pose, loses tracking and is relocalized
        globally (:meth:`localize`'s path), which starts tracking again when it refines.

        frames : images or :class:`sasse.Features` of one sequence, in order (any
            iterable; each is read when its turn comes).
        camera : as :meth:`localize`, for every frame.
        options : a :class:`sasse.TrackerOptions` (tracking settings, with the global
            relocalization's ``LocalizerOptions`` as ``.localizer``), or a
            :class:`sasse.LocalizerOptions` (then the default tracking settings).
        Raises ValueError when the model has no landmark map, and as :meth:`localize`
        for a frame (the frames before it are not returned)."""
        if isinstance(options, _core.TrackerOptions):
            topt = options
        else:
            topt = _core.TrackerOptions(localizer=_check_options(options))
        camera = _check_camera(camera)
        if self.landmarks is None:
            raise ValueError("tracking needs a landmark map: this model has none (train it with --landmarks)")
        tracker = _core.Tracker(self._query_core(), topt)
        run_camera = camera
        if camera is None and self.mapping_camera is not None and self.mapping_camera.has_distortion:
            run_camera = self.mapping_camera
        out = []
        for f in frames:
            if isinstance(f, Features):
                kp, desc, x, seconds_descriptor = self._feature_query(f, camera)
                seconds_features = 0.0
            elif isinstance(f, (str, bytes, Path, os.PathLike)) or (isinstance(f, np.ndarray) and f.dtype.kind in "iu"):
                gray, scale, t0 = self._gray(f, camera)
                kp, desc, x, seconds_features, seconds_descriptor = self._image_features(gray, scale, t0)
            else:
                raise TypeError(f"a frame must be an image (a path or an integer array) or sasse.Features, got "
                                f"{type(f).__name__}")
            r = tracker.track(kp, desc, camera=run_camera, x=None if x is None else np.ascontiguousarray(x, np.float32))
            r.seconds_features += seconds_features
            r.seconds_descriptor += seconds_descriptor
            out.append(r)
        return out

    def _run(self, kp, desc, camera, options, x):
        if camera is None and self.mapping_camera is not None and self.mapping_camera.has_distortion:
            camera = self.mapping_camera              # the map's K is its pinhole part: undistort
        return self._query_core().localize(kp, desc, camera=camera, options=options,
                                           x=None if x is None else np.ascontiguousarray(x, np.float32))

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


def _check_options(options):
    if options is None:
        return _core.LocalizerOptions()
    if not isinstance(options, _core.LocalizerOptions):
        raise TypeError(f"options must be a sasse.LocalizerOptions, got {type(options).__name__}")
    return options


def _check_camera(camera):
    if camera is None or isinstance(camera, _core.camera.Camera):
        return camera
    if isinstance(camera, str):
        return _core.camera.Camera.parse(camera)        # CameraError naming the field
    raise TypeError(f"camera must be None, a COLMAP camera string 'MODEL W H PARAMS...' or a "
                    f"sasse._core.camera.Camera, got {type(camera).__name__}")


def load(path) -> Localizer:
    """The :class:`Localizer` of a model file (``sasse.load``): its pose model is
    ``.model``; raises :class:`sasse.FormatError` for content, an ``OSError`` subclass
    for a path that cannot be opened."""
    return Localizer.load(path)
