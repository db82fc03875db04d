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
from sasse.features.query import Features, QueryFeatureExtractor, check_image_size, query_extractor, shares_extraction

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
        self._extractor = self._mapping_camera = None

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
        self._query = self._extractor = self._mapping_camera = None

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
            cache_dir=None, progress: bool = False, local_descriptors=None) -> "Localizer":
        """Extract local features, fit the aggregator, the global descriptors and the
        regressor (default ``SASSE()``) on training images and their poses;
        ``local_descriptors``: the images' ``descriptor.local`` features when already
        extracted (one ``(n_i, D)`` array per image)."""
        from sasse.estimator import SASSE

        descriptor = descriptor if descriptor is not None else ImageDescriptor()
        estimator = estimator if estimator is not None else SASSE()
        images = list(images)
        poses = np.asarray(poses)
        if len(poses) != len(images):
            raise ValueError(f"got {len(images)} images but {len(poses)} poses")
        locs = local_descriptors if local_descriptors is not None else \
            extract(images, descriptor.local, n_jobs=n_jobs, cache_dir=cache_dir, progress=progress).descriptors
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
        if self._mapping_camera is None:
            from sasse.datasets.camera import camera_of

            self._mapping_camera = camera_of(self.landmarks.intrinsics)
        return self._mapping_camera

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
                i = self.landmarks.intrinsics
                lm = {"map": self._landmark_core, "K": self.landmarks.K, "width": int(i["width"]),
                      "height": int(i["height"]), "feature_kind": self.landmarks.feature_code,
                      "max_features": int(self.landmarks.max_features), "camera": self.landmarks.camera}
            self._query = _core.Localizer.from_parts(self.core, vlad, lm)
        return self._query

    @property
    def default_options(self) -> "_core.LocalizerOptions":
        """The options of a query without ``options=``: the C++ defaults
        (``sasse.LocalizerOptions()``), with the landmark candidates (``restrict_to_prior``,
        ``retry_all``) of the mode that the file's map search chose on validation
        (``sasse train``'s ``map_search`` record; :data:`sasse.landmarks.budget.CANDIDATE_MODES`)."""
        opts = _core.LocalizerOptions()
        mode = (self.core.metadata.get("map_search") or {}).get("mode") if self.landmarks is not None else None
        if mode is not None:
            from sasse.landmarks.budget import CANDIDATE_MODES

            for k, v in CANDIDATE_MODES.get(mode, {}).items():
                setattr(opts.landmarks, k, v)
        return opts

    def localize(self, query, *, camera=None, options=None, n_jobs: int = 1, cache_dir=None, progress: bool = False):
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
        options : a :class:`sasse.LocalizerOptions` (None: :attr:`default_options`, the
            C++ defaults with the candidate mode the file's map search chose):
            ``refine``, ``landmarks`` (matching, ``landmarks.ransac``).

        n_jobs, cache_dir, progress : for a list of images, the query features are
            extracted by :func:`sasse.features.extract.extract` (``n_jobs`` processes,
            the feature cache in ``cache_dir``, a progress bar); ``seconds_features`` is
            then the extraction's own time (as measured when the cache entry was made).

        Errors: ValueError naming the shape and d for a float array that is neither
        ``(d,)`` nor ``(n, d)``, both dimensions for features of another dimension
        than the map's, both sizes for an image or features whose size is not the
        camera's; ``sasse._core.camera.CameraError`` (a ValueError, ``.field``) for a
        camera string that does not parse; :class:`~sasse.features.local.ImageReadError`
        for an unreadable image; TypeError for another kind of query, camera or options.
        """
        options = self.default_options if options is None else _check_options(options)
        camera = _check_camera(camera)
        if isinstance(query, (list, tuple)):
            if (n_jobs != 1 or cache_dir is not None) and query and all(_is_image(q) for q in query):
                return self._localize_images(list(query), camera, options, n_jobs, cache_dir, progress)
            return [self._localize_one(q, camera, options) for q in query]
        if isinstance(query, np.ndarray) and query.dtype.kind == "f":
            X = self._check_global(query)
            if X.ndim == 2:
                return [self._query_core().localize_descriptor(x) for x in X]
            return self._query_core().localize_descriptor(X)
        return self._localize_one(query, camera, options)

    def _localize_images(self, images, camera, options, n_jobs, cache_dir, progress):
        self._need_descriptor()
        need_map = options.refine and self.landmarks is not None
        shared = self.shared_extraction
        runs = [self.extractor] if shared or need_map else []
        if not shared:
            runs.append(self.descriptor.local)
        ex = [extract(images, self._query_features(camera, lf), n_jobs=n_jobs, cache_dir=cache_dir,
                      progress=progress, progress_desc="query features").descriptors for lf in runs]
        out = []
        for i in range(len(images)):
            if shared:
                f, sf = ex[0][i]
                x, sd = None, 0.0
                if self.descriptor.kind != "vlad":
                    t0 = time.perf_counter()
                    x = self.descriptor.encode(f.descriptors)
                    sd = time.perf_counter() - t0
                out.append(self._with_prior(f, x, sf, sd, camera, options))
                continue
            g, sd = ex[-1][i]
            t0 = time.perf_counter()
            x = self.descriptor.encode(g.descriptors)
            sd += time.perf_counter() - t0
            if not need_map:
                r = self._query_core().localize_descriptor(np.ascontiguousarray(x, np.float32))
                r.seconds_descriptor += sd
                out.append(r)
            else:
                f, sf = ex[0][i]
                out.append(self._with_prior(f, x, sf, sd, camera, options))
        return out

    def _check_global(self, X) -> np.ndarray:
        d = self.core.dim
        if X.ndim not in (1, 2) or X.shape[-1] != d:
            raise ValueError(f"global descriptors must have shape ({d},) or (n, {d}) (d = {d}, the model's), got "
                             f"{X.shape}; an image must be an integer array")
        return np.ascontiguousarray(X, np.float32)

    def _localize_one(self, q, camera, options):
        if isinstance(q, Features):
            return self._from_features(q, camera, options)
        if _is_image(q):
            return self._from_image(q, camera, options)
        if isinstance(q, np.ndarray) and q.dtype.kind == "f":
            X = self._check_global(q)
            if X.ndim != 1:
                raise ValueError(f"a list item of global descriptors must have shape ({self.core.dim},), got {X.shape}")
            return self._query_core().localize_descriptor(X)
        raise TypeError(f"query must be an image (a path or an integer array), sasse.Features or float global "
                        f"descriptors, got {type(q).__name__}")

    def _need_descriptor(self):
        if self.descriptor is None:
            raise ValueError("this model was trained on external descriptors (kind 'external'): query it with "
                             "global descriptors (d,) / (n, d) computed as at training time")

    def _query_features(self, camera, local=None) -> QueryFeatureExtractor:
        return QueryFeatureExtractor(self.extractor if local is None else local, camera, self.mapping_camera)

    def _from_image(self, image, camera, options):
        self._need_descriptor()
        if not self.shared_extraction and not (options.refine and self.landmarks is not None):
            # the prior alone: the descriptor's own features, not the map's
            t0 = time.perf_counter()
            f, _ = self._query_features(camera, self.descriptor.local).compute(image)
            r = self._query_core().localize_descriptor(np.ascontiguousarray(self.descriptor.encode(f.descriptors),
                                                                            np.float32))
            r.seconds_descriptor += time.perf_counter() - t0
            return r
        return self._with_prior(*self._frame(image, camera), camera, options)

    def _from_features(self, f, camera, options):
        return self._with_prior(*self._frame(f, camera), camera, options)

    def _check_features(self, f, camera) -> None:
        """A :class:`Features` query checked against the model's features."""
        check_image_size(f.image_size, camera, self.mapping_camera, "the features' image")
        ext = self.extractor
        if ext is None:
            self._need_descriptor()
        if f.dim != ext.dim:
            whose = "map's" if self.landmarks is not None else "descriptor's"
            raise ValueError(f"features have D = {f.dim}, the model's {whose} local features {ext.kind!r} have "
                             f"D = {ext.dim}")
        self._need_descriptor()
        if not self.shared_extraction:
            raise ValueError(f"this model's global descriptor uses {self.descriptor.local.kind!r} features and its "
                             f"map {ext.kind!r}: features alone cannot give the prior; query with the image")

    def _frame(self, frame, camera):
        """(map features, global descriptor or None when the C++ path computes it from
        them, seconds of the features, seconds of the global descriptor) of one image or
        :class:`Features` frame."""
        if isinstance(frame, Features):
            self._check_features(frame, camera)
            f, seconds_features, x, seconds_descriptor = frame, 0.0, None, 0.0
        elif _is_image(frame):
            self._need_descriptor()
            kp, desc, size, seconds_features = self._query_features(camera).extract(frame)
            f, x, seconds_descriptor = Features(kp, desc, size), None, 0.0
            if not self.shared_extraction:
                t1 = time.perf_counter()
                g, _ = self._query_features(camera, self.descriptor.local).compute(frame)
                x = self.descriptor.encode(g.descriptors)
                seconds_descriptor = time.perf_counter() - t1
        else:
            raise TypeError(f"a frame must be an image (a path or an integer array) or sasse.Features, got "
                            f"{type(frame).__name__}")
        if x is None and self.descriptor.kind != "vlad":
            t1 = time.perf_counter()
            x = self.descriptor.encode(f.descriptors)
            seconds_descriptor += time.perf_counter() - t1
        return f, x, seconds_features, seconds_descriptor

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
            topt = _core.TrackerOptions(localizer=self.default_options if options is None else
                                        _check_options(options))
        camera = _check_camera(camera)
        if self.landmarks is None:
            raise ValueError("tracking needs a landmark map: this model has none (train it with --landmarks)")
        tracker = _core.Tracker(self._query_core(), topt)
        run_camera = camera
        if camera is None and self.mapping_camera is not None and self.mapping_camera.has_distortion:
            run_camera = self.mapping_camera
        out = []
        for frame in frames:
            f, x, seconds_features, seconds_descriptor = self._frame(frame, camera)
            r = tracker.track(f.keypoints, f.descriptors, camera=run_camera,
                              x=None if x is None else np.ascontiguousarray(x, np.float32))
            r.seconds_features += seconds_features
            r.seconds_descriptor += seconds_descriptor
            out.append(r)
        return out

    def _with_prior(self, f, x, seconds_features, seconds_descriptor, camera, options):
        """The C++ query of the map's features ``f``: the VLAD of the same descriptors, or
        ``x`` (a descriptor computed apart: another feature's VLAD, a Fisher vector)."""
        r = self._run(f.keypoints, f.descriptors, camera, options, x)
        r.seconds_features += seconds_features
        r.seconds_descriptor += seconds_descriptor
        return r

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


def _is_image(q) -> bool:
    return isinstance(q, (str, bytes, Path, os.PathLike)) or (isinstance(q, np.ndarray) and q.dtype.kind in "iu")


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
