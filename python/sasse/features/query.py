"""Query features: what one query hands to the localizer, and how it is extracted.

A query is matched with the local features of the model file's landmark map (its LMKS
kind, ``rootsift-map`` for the project's own maps) and, when the global descriptor was
trained on the same features, its VLAD is computed from the very same keypoints and
descriptors: one extraction per query (:func:`query_extractor`).

:class:`Features` carries a query's keypoints (pixels of its camera), descriptors and
the image size, validated at construction.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sasse.features.local import KIND_TABLE, LocalFeatures

__all__ = ["Features", "QueryFeatureExtractor", "query_extractor", "shares_extraction", "resize_for_camera",
           "keypoints_in_original", "check_image_size", "FOCAL_TOLERANCE"]

#: Relative focal-length difference below which a query image is not resized.
FOCAL_TOLERANCE = 1e-3


@dataclass(frozen=True, eq=False)
class Features:
    """Local features of one query image.

    keypoints : (n, 2) pixels (x right, y down; the centre of the top-left pixel at
        (0, 0), OpenCV's convention), float64 after validation.
    descriptors : (n, D), one row per keypoint, float32 after validation (binary
        descriptors unpacked to {0, 1}, as :class:`LocalFeatures` gives them).
    image_size : (width, height) in pixels of the image the keypoints come from.

    Raises ValueError naming the field: shapes, a non-numeric dtype, non-finite values,
    a row count that differs, an image size that is not two positive integers.
    """

    keypoints: np.ndarray
    descriptors: np.ndarray
    image_size: tuple

    def __post_init__(self):
        kp = _numeric(self.keypoints, "keypoints")
        if kp.ndim != 2 or kp.shape[1] != 2:
            raise ValueError(f"keypoints must have shape (n, 2), got {kp.shape}")
        desc = _numeric(self.descriptors, "descriptors")
        if desc.ndim != 2:
            raise ValueError(f"descriptors must have shape (n, D), got {desc.shape}")
        if len(desc) != len(kp):
            raise ValueError(f"keypoints and descriptors must have one row each per keypoint, got "
                             f"{len(kp)} and {len(desc)}")
        kp = np.ascontiguousarray(kp, np.float64)
        desc = np.ascontiguousarray(desc, np.float32)
        if not np.isfinite(kp).all():
            raise ValueError("keypoints must be finite")
        if not np.isfinite(desc).all():
            raise ValueError("descriptors must be finite (and within float32)")
        size = self.image_size
        try:
            w, h = size
        except (TypeError, ValueError):
            raise ValueError(f"image_size must be (width, height), got {size!r}") from None
        for name, v in (("width", w), ("height", h)):
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"image_size {name} must be a positive integer, got {v!r}")
        object.__setattr__(self, "keypoints", kp)
        object.__setattr__(self, "descriptors", desc)
        object.__setattr__(self, "image_size", (int(w), int(h)))

    def __len__(self) -> int:
        return len(self.keypoints)

    @property
    def dim(self) -> int:
        return self.descriptors.shape[1]

    def __repr__(self):
        return f"Features(n={len(self)}, D={self.dim}, image_size={self.image_size})"


def _numeric(a, name) -> np.ndarray:
    a = np.asarray(a)
    if a.dtype.kind not in "fiub" or a.dtype.kind == "b":
        raise ValueError(f"{name} must be a numeric array, got dtype {a.dtype}")
    return a


def query_extractor(landmarks, descriptor) -> LocalFeatures | None:
    """The query's one extractor: the landmark map's features (``landmarks``: a
    :class:`~sasse.landmarks.mapfile.LandmarkMapData`, its ``feature`` kind and
    ``max_features``) when the model has a map, else the global descriptor's local
    features (``descriptor``: an :class:`~sasse.features.descriptor.ImageDescriptor`),
    None for a model on external descriptors without a map."""
    if landmarks is not None:
        if getattr(landmarks, "user_kind", None) is not None:      # the user's own: no extractor
            from sasse.features.hloc import UserLocalFeatures

            if descriptor is not None and getattr(descriptor.local, "user_kind", None) == landmarks.user_kind:
                return descriptor.local
            return UserLocalFeatures(landmarks.user_kind, int(landmarks.max_features))
        if landmarks.feature not in KIND_TABLE:
            raise ValueError(f"landmark map: feature kind {landmarks.feature!r} has no extractor here")
        return LocalFeatures(landmarks.feature, int(landmarks.max_features))
    return None if descriptor is None else descriptor.local


def shares_extraction(extractor, descriptor) -> bool:
    """True when the global descriptor is computed from the extractor's very features
    (same kind and settings): one extraction then feeds both (:func:`query_extractor`)."""
    if extractor is None or descriptor is None:
        return False
    return extractor.params() == descriptor.local.params()


def resize_for_camera(gray, camera, mapping_camera):
    """``(image, (sx, sy))``: a query image of ``camera`` resized by the focal ratio
    ``sqrt(fx_m fy_m / (fx fy))`` to the mapping camera's scale (``cv2.resize``;
    INTER_AREA when shrinking, INTER_LINEAR when growing), so the descriptor sees it as
    the map's images were seen; ``sx, sy`` are the actual per-axis factors (the new size
    is rounded), and a pixel ``u`` of the resized image is ``(u + 0.5) / s - 0.5`` of the
    original.  A ratio within :data:`FOCAL_TOLERANCE` of 1: the image as is, (1, 1)."""
    import cv2

    s = float(np.sqrt(mapping_camera.fx * mapping_camera.fy / (camera.fx * camera.fy)))
    if abs(s - 1.0) <= FOCAL_TOLERANCE:
        return gray, (1.0, 1.0)
    h, w = gray.shape[:2]
    size = (max(1, int(round(w * s))), max(1, int(round(h * s))))
    out = cv2.resize(gray, size, interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    return out, (size[0] / w, size[1] / h)


def keypoints_in_original(kp, scale) -> np.ndarray:
    """Keypoints of a resized image (:func:`resize_for_camera`) in the original's pixels."""
    if scale == (1.0, 1.0):
        return kp
    return (kp + 0.5) / np.asarray(scale, float) - 0.5


def check_image_size(size, camera=None, mapping_camera=None, what="the image") -> None:
    """ValueError naming both sizes when ``size`` (width, height) is not the camera's, or
    without a camera the mapping camera's (an image of that size is taken to be from it)."""
    if camera is not None:
        want, whose = (int(camera.width), int(camera.height)), "the camera's"
    elif mapping_camera is not None:
        want, whose = (int(mapping_camera.width), int(mapping_camera.height)), "the mapping camera's"
    else:
        return
    if tuple(size) != want:
        hint = "" if camera is not None else '; give the query\'s camera (camera="MODEL W H PARAMS...")'
        raise ValueError(f"{what} is {size[0]} x {size[1]} pixels, {whose} is {want[0]} x {want[1]}{hint}")


class QueryFeatureExtractor:
    """The query's features of an image as :func:`sasse.features.extract.extract` runs
    them (processes, the feature cache): the image checked against the camera's size
    (:func:`check_image_size`), resized to the mapping camera's scale
    (:func:`resize_for_camera`), ``local.keypoints_and_descriptors``, keypoints back in
    the image's pixels.

    The cache stores one float32 array ``(1 + n, 4 + D)``: row 0 ``[width, height,
    seconds, 0, ...]``, then per keypoint ``[x_hi, y_hi, x_lo, y_lo, descriptor]``, the
    float64 keypoint split into two float32 parts (exact to about 1e-12 px);
    :meth:`expand` gives ``(Features, seconds)`` back."""

    def __init__(self, local: LocalFeatures, camera=None, mapping_camera=None):
        self.local = local
        self.camera = camera
        self.mapping_camera = mapping_camera

    @property
    def dim(self) -> int:
        return self.local.dim

    @property
    def layout(self):
        return np.dtype(np.float32), (4 + self.local.dim,)

    def params(self) -> dict:
        return {"query_features": 1, "local": self.local.params(),
                "camera": None if self.camera is None else self.camera.to_string(),
                "mapping_camera": None if self.mapping_camera is None else self.mapping_camera.to_string()}

    def extract(self, image):
        """``(keypoints, descriptors, (width, height), seconds)`` of one image (path or
        array); decoding a path is not counted in the seconds."""
        import time

        from sasse.features.local import read_image, to_gray

        if isinstance(image, np.ndarray):
            t0 = time.perf_counter()
            gray = to_gray(image)
        else:
            gray = read_image(image)
            t0 = time.perf_counter()
        h, w = gray.shape[:2]
        check_image_size((w, h), self.camera, self.mapping_camera)
        scale = (1.0, 1.0)
        if self.camera is not None and self.mapping_camera is not None:
            gray, scale = resize_for_camera(gray, self.camera, self.mapping_camera)
        kp, desc = self.local.keypoints_and_descriptors(gray)
        return keypoints_in_original(kp, scale), desc, (w, h), time.perf_counter() - t0

    def compute_compact(self, image) -> np.ndarray:
        kp, desc, (w, h), seconds = self.extract(image)
        out = np.zeros((1 + len(kp), 4 + self.local.dim), np.float32)
        out[0, :3] = (w, h, seconds)
        hi = kp.astype(np.float32)
        out[1:, 0:2] = hi
        out[1:, 2:4] = kp - hi.astype(np.float64)
        out[1:, 4:] = desc
        return out

    def compute(self, image) -> tuple:
        return self.expand(self.compute_compact(image))

    def expand(self, a) -> tuple:
        a = np.asarray(a)
        kp = a[1:, 0:2].astype(np.float64) + a[1:, 2:4].astype(np.float64)
        return Features(kp, a[1:, 4:], (int(a[0, 0]), int(a[0, 1]))), float(a[0, 2])
