"""Landmarks from an SfM model's 3D points and tracks (COLMAP ``points3D``).

A COLMAP track lists, per observation, the image and the index of its 2-D keypoint
(``images``: ``xys``).  COLMAP's files keep the keypoint position only, not the scale
and orientation a SIFT descriptor needs, so each observation takes the descriptor of
the nearest RootSIFT keypoint detected in that training image (the map's own features,
:func:`sasse.landmarks.build.rootsift`) within ``radius`` pixels; observations without
one are dropped.  A point keeps its SfM position and the medoid of its observations'
descriptors (the one nearest their mean), seen by the frames of those observations.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SfmTracks", "tracks_from_colmap", "tracks_for_dataset", "landmarks_from_sfm"]


@dataclass
class SfmTracks:
    """3-D points and their observations in the training frames.

    xyz (N, 3) metres, world frame; point (M,) int, frame (M,) int (training frame
    index) and xy (M, 2) pixels: one row per observation."""

    xyz: np.ndarray
    point: np.ndarray
    frame: np.ndarray
    xy: np.ndarray

    def __len__(self) -> int:
        return len(self.xyz)


def tracks_from_colmap(model, frame_of_image: dict) -> SfmTracks:
    """:class:`SfmTracks` of a :class:`sasse.datasets.colmap.ColmapModel` (read with
    points3D).  frame_of_image: COLMAP image id -> training frame index; observations in
    other images (test images, unregistered ones) are left out.  A track element whose
    keypoint index is out of its image's range raises ValueError naming the point."""
    pts = sorted(model.points3D.values(), key=lambda p: p.point3D_id)
    xyz = np.array([p.xyz for p in pts], float).reshape(-1, 3)
    point, frame, xy = [], [], []
    for k, p in enumerate(pts):
        for img, idx in zip(p.image_ids.tolist(), p.point2D_idxs.tolist()):
            f = frame_of_image.get(int(img))
            if f is None:
                continue
            im = model.images.get(int(img))
            if im is None or not (0 <= idx < len(im.xys)):
                n = "no such image" if im is None else f"{len(im.xys)} keypoints"
                raise ValueError(f"point3D {p.point3D_id}: track element (image {img}, keypoint {idx}) "
                                 f"is outside its image ({n})")
            point.append(k)
            frame.append(f)
            xy.append(im.xys[idx])
    return SfmTracks(xyz, np.array(point, int), np.array(frame, int), np.array(xy, float).reshape(-1, 2))


def tracks_for_dataset(train) -> SfmTracks:
    """The SfM tracks of a dataset loaded from a COLMAP model (``info["model_dir"]`` and
    ``info["image_ids"]``, :func:`sasse.datasets.colmap.load_colmap`), restricted to its
    frames (pass the training split).  ValueError when the dataset is not a COLMAP one."""
    from sasse.datasets.colmap import read_colmap_model

    info = getattr(train, "info", None) or {}
    if "model_dir" not in info or "image_ids" not in info:
        raise ValueError(f"{train.name}: --landmarks sfm needs a COLMAP model (points3D with tracks); "
                         "this dataset was not loaded from one")
    import warnings

    from sasse.datasets.base import DatasetWarning

    with warnings.catch_warnings():        # the dataset's load already warned of what dedupe dropped
        warnings.simplefilter("ignore", DatasetWarning)
        model = read_colmap_model(info["model_dir"], points3D=True, dedupe=bool(info.get("dedupe")))
    ids = info["image_ids"]
    frame_of_image = {int(ids[str(p)]): i for i, p in enumerate(train.image_paths) if str(p) in ids}
    return tracks_from_colmap(model, frame_of_image)


def landmarks_from_sfm(features, tracks: SfmTracks, *, radius: float = 2.0):
    """World points of SfM tracks with the descriptors of the training features.

    features: list of (keypoints (n_i, 2), descriptors (n_i, D)) per training frame.
    Returns (positions (N, 3), descriptors (N, D) medoid per point, frames: list of N
    arrays of the frames whose observation found a keypoint within ``radius`` px)."""
    from scipy.spatial import cKDTree

    from sasse.landmarks.build import medoid

    if not (radius > 0):
        raise ValueError(f"radius must be > 0 pixels, got {radius!r}")
    if len(tracks.frame) and (tracks.frame.min() < 0 or tracks.frame.max() >= len(features)):
        raise ValueError(f"tracks refer to frame {int(tracks.frame.max())}, but features has "
                         f"{len(features)} frames")
    d = next((f[1].shape[1] for f in features if len(f[1])), 128)
    desc_of = np.full(len(tracks.frame), -1, np.int64)   # feature index within its frame
    for f in np.unique(tracks.frame):
        kp = features[f][0]
        if len(kp) == 0:
            continue
        rows = np.flatnonzero(tracks.frame == f)
        dist, idx = cKDTree(kp).query(tracks.xy[rows], distance_upper_bound=radius)
        ok = np.isfinite(dist)
        desc_of[rows[ok]] = idx[ok]
    found = np.flatnonzero(desc_of >= 0)
    if found.size == 0:
        return np.zeros((0, 3)), np.zeros((0, d), np.float32), []
    order = found[np.argsort(tracks.point[found], kind="stable")]
    pts = tracks.point[order]
    groups = np.split(order, np.flatnonzero(np.diff(pts)) + 1)
    P = np.empty((len(groups), 3))
    D = np.empty((len(groups), d), np.float32)
    F = []
    for k, g in enumerate(groups):
        desc = np.stack([features[f][1][i] for f, i in zip(tracks.frame[g], desc_of[g])])
        P[k] = tracks.xyz[tracks.point[g[0]]]
        D[k] = medoid(desc)
        F.append(np.unique(tracks.frame[g]))
    return P, D, F
