"""Landmarks from the training frames: depth back-projection or triangulation from
the known poses, voxel dedupe and coverage-driven selection.

Features are RootSIFT (OpenCV SIFT, L1-normalized, square-rooted), keypoints in pixels.
Poses are the library's (camera-to-world quaternion, camera centre); cameras are
those of the camera table (``sasse._core.camera``, OpenCV axes): triangulation
undistorts the keypoints first, depth back-projection and the stored map use the
pinhole part (fx fy cx cy).

* **Depth**: each keypoint with a valid depth ``z`` (and no depth edge in its 3 x 3
  neighbourhood) gives ``X = R_wc z K^-1 [u, v, 1] + c``.
* **Triangulation**: frames ``i`` and ``i + o`` (o in ``offsets``, same sequence) are
  matched (ratio test); matches join into tracks (union-find over the observations);
  a track seen in >= ``min_views`` frames is triangulated (linear DLT over all its
  views, then checked) and kept when every view reprojects within ``max_reprojection``
  pixels, in front of the camera, with a parallax of at least ``min_parallax_deg``.
* **Dedupe**: observations falling in the same ``voxel`` (metres) cell become one
  landmark at their mean position, with the descriptor nearest their mean (a medoid),
  seen by the union of their frames.
* **Selection** (Camposeco et al. 2019's coverage idea): landmarks by decreasing
  number of observing frames, first each one that helps a frame with fewer than
  ``min_per_frame`` selected landmarks, then the best remaining up to ``n_landmarks``.
"""
from __future__ import annotations

import cv2
import numpy as np

from sasse.features.local import KIND_TABLE
from sasse.pose import quat_to_rotmat

__all__ = ["rootsift", "landmarks_from_depth", "landmarks_from_triangulation", "voxel_dedupe",
           "select_landmarks", "read_depth_png", "landmark_pool", "map_from_pool", "build_map",
           "build_for_dataset", "dataset_sources", "intrinsics_matrix", "landmark_camera", "undistorted",
           "SOURCES"]


#: SIFT contrast threshold of landmark features (OpenCV's default is 0.04): the demo
#: scene's upscaled photographs give 6-120 keypoints per frame at 0.04 and 280-900 at
#: 0.01 (seq-03 of a 3 x 200-frame render).  The ``rootsift-map`` row of the C++
#: local-feature table (sasse/local_features.hpp), the LMKS section's feature kind.
CONTRAST_THRESHOLD = KIND_TABLE["rootsift-map"]["contrast_threshold"]


def rootsift(image, max_features: int = 1000):
    """``(keypoints (n, 2) float64 pixels, descriptors (n, 128) float32)`` of an image
    (SIFT with :data:`CONTRAST_THRESHOLD`, the strongest ``max_features``): the query's
    extractor, ``LocalFeatures("rootsift-map")`` (:mod:`sasse.features.query`)."""
    from sasse.features.local import LocalFeatures

    return LocalFeatures("rootsift-map", int(max_features)).keypoints_and_descriptors(image)


def read_depth_png(path) -> np.ndarray:
    """Depth (metres, float32) of a 7-Scenes ``.depth.png``; invalid (0, 65535) is NaN."""
    d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if d is None or d.dtype != np.uint16 or d.ndim != 2:
        raise ValueError(f"{path}: not a 16-bit single-channel depth PNG")
    z = d.astype(np.float32) / 1000.0
    z[(d == 0) | (d == 65535)] = np.nan
    return z


def _camera(pose):
    return quat_to_rotmat(np.asarray(pose[:4], float)), np.asarray(pose[4:], float)


def _check_K(K) -> np.ndarray:
    K = np.asarray(K, float)
    if K.shape != (3, 3):
        raise ValueError(f"K must have shape (3, 3), got {K.shape}")
    return K


def landmarks_from_depth(features, depths, poses, K, *, max_edge: float = 0.05):
    """World points from keypoints with depth.

    features: list of (keypoints (n_i, 2), descriptors (n_i, D)); depths: list of
    (h, w) depth maps in metres (NaN invalid); poses: (T, 7).  A keypoint is kept when
    the 3 x 3 depths around it are valid and within ``max_edge`` * z of each other.
    Returns (positions (N, 3), descriptors (N, D), frames (N,) int).
    """
    K = _check_K(K)
    if not (len(features) == len(depths) == len(poses)):
        raise ValueError(f"features, depths and poses must have the same length, got "
                         f"{len(features)}, {len(depths)}, {len(poses)}")
    Kinv = np.linalg.inv(K)
    P, D, F = [], [], []
    for f, ((kp, desc), z, pose) in enumerate(zip(features, depths, poses)):
        if len(kp) == 0:
            continue
        h, w = z.shape
        ui = np.clip(np.round(kp[:, 0]).astype(int), 1, w - 2)
        vi = np.clip(np.round(kp[:, 1]).astype(int), 1, h - 2)
        win = np.stack([z[vi + dy, ui + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)], 1)
        zc = z[vi, ui]
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(win).all(1) & (np.ptp(win, axis=1) <= max_edge * zc) & (zc > 0)
        if not ok.any():
            continue
        rays = np.column_stack([kp[ok], np.ones(int(ok.sum()))]) @ Kinv.T
        R, c = _camera(pose)
        P.append((rays * zc[ok, None]) @ R.T + c)
        D.append(desc[ok])
        F.append(np.full(int(ok.sum()), f))
    if not P:
        d = features[0][1].shape[1] if features else 128
        return np.zeros((0, 3)), np.zeros((0, d), np.float32), np.zeros(0, int)
    return np.concatenate(P), np.concatenate(D), np.concatenate(F)


def _match(d1, d2, ratio):
    if len(d1) < 2 or len(d2) < 2:
        return np.zeros((0, 2), int)
    m = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2)
    pairs = [(a.queryIdx, a.trainIdx) for a, b in m if a.distance < ratio * b.distance]
    return np.array(pairs, int).reshape(-1, 2)


def _find(parent, i):
    root = i
    while parent[root] != root:
        root = parent[root]
    while parent[i] != root:
        parent[i], i = root, parent[i]
    return root


def landmarks_from_triangulation(features, poses, sequences, K, *, offsets=(3, 6), ratio: float = 0.7,
                                 max_reprojection: float = 1.5, min_parallax_deg: float = 2.0,
                                 min_views: int = 3):
    """World points triangulated from training frames with known poses.

    features: list of (keypoints, descriptors) in frame order; poses (T, 7); sequences
    (T,) labels (frames are matched within a sequence only).  Returns (positions
    (N, 3), descriptors (N, D) -- the medoid of the track's --, frames: list of N
    arrays of the frames that see each point).
    """
    K = _check_K(K)
    T = len(features)
    if len(poses) != T or len(sequences) != T:
        raise ValueError(f"features, poses and sequences must have the same length, got "
                         f"{T}, {len(poses)}, {len(sequences)}")
    start = np.cumsum([0] + [len(f[0]) for f in features])
    parent = list(range(int(start[-1])))
    for i in range(T):
        for o in offsets:
            j = i + o
            if j >= T or sequences[j] != sequences[i]:
                continue
            for a, b in _match(features[i][1], features[j][1], ratio):
                ra, rb = _find(parent, start[i] + a), _find(parent, start[j] + b)
                if ra != rb:
                    parent[ra] = rb
    roots = np.array([_find(parent, i) for i in range(len(parent))], int)
    frame_of = np.repeat(np.arange(T), np.diff(start))
    order = np.argsort(roots, kind="stable")
    groups = np.split(order, np.flatnonzero(np.diff(roots[order])) + 1) if len(order) else []
    cams = [_camera(p) for p in poses]
    Pm = [K @ np.column_stack([R.T, -R.T @ c]) for R, c in cams]
    out_P, out_D, out_F = [], [], []
    for g in groups:
        fr = frame_of[g]
        if len(np.unique(fr)) < min_views or len(np.unique(fr)) != len(fr):
            continue  # too short, or two features of one frame in a track (ambiguous)
        uv = np.stack([features[f][0][k - start[f]] for f, k in zip(fr, g)])
        A = np.concatenate([np.stack([u * Pm[f][2] - Pm[f][0], v * Pm[f][2] - Pm[f][1]])
                            for f, (u, v) in zip(fr, uv)])
        X = np.linalg.svd(A)[2][-1]
        if abs(X[3]) < 1e-12:
            continue
        X = X[:3] / X[3]
        ok = True
        rays = []
        for f, (u, v) in zip(fr, uv):
            R, c = cams[f]
            xc = R.T @ (X - c)
            if xc[2] <= 0:
                ok = False
                break
            p = K @ xc
            if np.hypot(p[0] / p[2] - u, p[1] / p[2] - v) > max_reprojection:
                ok = False
                break
            rays.append((X - c) / np.linalg.norm(X - c))
        if not ok:
            continue
        rays = np.array(rays)
        parallax = np.degrees(np.arccos(np.clip((rays @ rays.T).min(), -1, 1)))
        if parallax < min_parallax_deg:
            continue
        desc = np.stack([features[f][1][k - start[f]] for f, k in zip(fr, g)])
        out_P.append(X)
        out_D.append(desc[np.argmin(((desc - desc.mean(0)) ** 2).sum(1))])
        out_F.append(np.unique(fr))
    d = features[0][1].shape[1] if features else 128
    if not out_P:
        return np.zeros((0, 3)), np.zeros((0, d), np.float32), []
    return np.array(out_P), np.array(out_D, np.float32), out_F


def voxel_dedupe(positions, descriptors, frames, voxel: float = 0.02):
    """Merge observations per ``voxel`` cell (metres).  frames: (N,) int (one frame per
    observation) or a list of N frame arrays.  Returns (positions (M, 3) mean per cell,
    descriptors (M, D) medoid per cell, frames: list of M arrays of observing frames)."""
    positions = np.asarray(positions, float)
    if not (voxel > 0):
        raise ValueError(f"voxel must be > 0 metres, got {voxel!r}")
    if len(positions) == 0:
        return positions.reshape(0, 3), np.asarray(descriptors), []
    frames = [np.atleast_1d(f) for f in frames]
    keys = np.floor(positions / voxel).astype(np.int64)
    _, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.ravel()
    order = np.argsort(inv, kind="stable")
    cells = np.split(order, np.flatnonzero(np.diff(inv[order])) + 1)
    P = np.empty((len(cells), 3))
    D = np.empty((len(cells), descriptors.shape[1]), np.float32)
    F = []
    for k, c in enumerate(cells):
        P[k] = positions[c].mean(0)
        d = descriptors[c]
        D[k] = d[np.argmin(((d - d.mean(0)) ** 2).sum(1))]
        F.append(np.unique(np.concatenate([frames[i] for i in c])))
    return P, D, F


def select_landmarks(frames, n_frames: int, n_landmarks: int, min_per_frame: int = 20) -> np.ndarray:
    """Indices (sorted) of at most ``n_landmarks`` landmarks: coverage first (every
    frame gets up to ``min_per_frame`` of the landmarks it observes), then by decreasing
    number of observing frames.  frames: list of arrays of the frames seeing each one."""
    if n_landmarks < 1:
        raise ValueError(f"n_landmarks must be >= 1, got {n_landmarks!r}")
    support = np.array([len(f) for f in frames])
    order = np.argsort(-support, kind="stable")
    count = np.zeros(n_frames, int)
    chosen = np.zeros(len(frames), bool)
    taken = 0
    for i in order:
        if taken >= n_landmarks:
            break
        if (count[frames[i]] < min_per_frame).any():
            chosen[i] = True
            count[frames[i]] += 1
            taken += 1
    for i in order:
        if taken >= n_landmarks:
            break
        if not chosen[i]:
            chosen[i] = True
            taken += 1
    return np.flatnonzero(chosen)


SOURCES = ("depth", "sfm", "triangulate")


def intrinsics_matrix(intrinsics: dict) -> np.ndarray:
    """K (3, 3) of an intrinsics dict, taken from its validated camera
    (:func:`sasse.datasets.camera.camera_of`: the dict's model and parameters, or
    fx fy cx cy width height); ValueError for a dict without a usable camera."""
    from sasse.datasets.camera import camera_of

    return np.array(camera_of(intrinsics).K)


def landmark_camera(train):
    """The validated camera of a dataset for its landmark map; ValueError naming the
    dataset when its images do not share one camera or it has none with a focal length
    (kapture's UNKNOWN_CAMERA).  Cheap: the training commands call it before extraction."""
    from sasse.datasets.camera import camera_of

    if not train.intrinsics:
        raise ValueError(f"{train.name}: the dataset has no camera intrinsics"
                         + (" shared by all images" if (train.info or {}).get("intrinsics_by_image") else "")
                         + "; landmarks need them")
    return camera_of(train.intrinsics, f"{train.name}: the dataset's camera")


def undistorted(features, camera) -> list:
    """Features with their keypoints moved to the camera's pinhole part (K of the same
    fx fy cx cy, distortion removed: ``Camera.undistort``), keypoints that do not
    undistort (beyond the fold of a strong distortion) dropped; unchanged for a camera
    without distortion."""
    if not camera.has_distortion:
        return features
    out = []
    for kp, desc in features:
        u = camera.undistort(np.asarray(kp, float).reshape(-1, 2))
        ok = np.isfinite(u).all(1)
        out.append((u[ok], desc[ok]))
    return out


def landmark_pool(features, poses, sequences, intrinsics: dict, *, source: str = "depth", depths=None,
                  sfm=None, voxel: float = 0.02):
    """Every candidate landmark of a source, deduplicated: (positions (N, 3),
    descriptors (N, D), frames: list of N arrays of observing frames, raw observation
    count).  features: :func:`rootsift` output per frame; 'depth' needs ``depths``
    (depth-PNG paths or (h, w) arrays in metres), 'sfm' a
    :class:`sasse.landmarks.sfm.SfmTracks` (``sfm``), 'triangulate' the poses only
    (its keypoints undistorted first, :func:`undistorted`).  K is the pinhole part of
    the intrinsics' validated camera."""
    if source not in SOURCES:
        raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
    from sasse.datasets.camera import camera_of

    camera = camera_of(intrinsics)
    K = np.array(camera.K)
    poses = np.asarray(poses, float)
    if source == "depth":
        if depths is None or len(depths) != len(poses):
            raise ValueError("source 'depth' needs one depth map per frame")
        zs = [read_depth_png(d) if not isinstance(d, np.ndarray) else d for d in depths]
        P, D, F = landmarks_from_depth(features, zs, poses, K)
    elif source == "sfm":
        from sasse.landmarks.sfm import landmarks_from_sfm

        if sfm is None:
            raise ValueError("source 'sfm' needs the SfM tracks (sfm=)")
        P, D, F = landmarks_from_sfm(features, sfm)
    else:
        P, D, F = landmarks_from_triangulation(undistorted(features, camera), poses, np.asarray(sequences), K)
    raw = len(P)
    P, D, F = voxel_dedupe(P, D, F, voxel)
    return P, D, F, raw


def map_from_pool(pool, n_frames: int, intrinsics: dict, *, n_landmarks: int = 2000, pq_m: int = 16,
                  pq_bits: int = 6, min_per_frame: int = 20, max_features: int = 1000, seed: int = 0,
                  feature=None):
    """(:class:`~sasse.landmarks.mapfile.LandmarkMapData`, stats) of the coverage-first
    selection of ``n_landmarks`` from a :func:`landmark_pool`, PQ ``pq_m`` x ``pq_bits``.
    ``feature``: None (the map's RootSIFT) or a user's kind
    (:class:`sasse.features.hloc.UserKind`); a binary kind keeps its raw bits (D / 8
    bytes a landmark; ``pq_m`` and ``pq_bits`` unused)."""
    from sasse.landmarks.mapfile import LandmarkMapData
    from sasse.landmarks.pq import encode_pq, train_pq

    P, D, F, raw = pool
    binary = feature is not None and feature.binary
    if feature is not None and D.shape[1] != feature.dim:
        raise ValueError(f"descriptors have D = {D.shape[1]}, expected {feature.dim} for feature {feature.name!r}")
    if not binary and len(P) < 2 ** pq_bits:
        raise ValueError(f"only {len(P)} landmarks; PQ with {pq_bits} bits needs >= {2 ** pq_bits}")
    keep = select_landmarks(F, n_frames, n_landmarks, min_per_frame)
    kind = {} if feature is None else {"feature": feature}
    if binary:
        data = LandmarkMapData.from_arrays(P[keep], np.packbits(D[keep] > 0.5, axis=1), None, intrinsics,
                                           max_features=max_features, **kind)
    else:
        codebook = train_pq(D[keep], pq_m, pq_bits, seed=seed)
        data = LandmarkMapData.from_arrays(P[keep], encode_pq(codebook, D[keep]), codebook, intrinsics,
                                           max_features=max_features, **kind)
    covered = np.zeros(n_frames, int)
    for k in keep:
        covered[F[k]] += 1
    stats = {"observations": raw, "deduped": len(F), "landmarks": len(keep),
             "pq_m": None if binary else pq_m, "pq_bits": None if binary else pq_bits,
             "frames_min_landmarks": int(covered.min()) if n_frames else 0,
             "frames_median_landmarks": float(np.median(covered)) if n_frames else 0.0}
    return data, stats


def build_map(images, poses, sequences, intrinsics: dict, *, source: str = "depth", depths=None, sfm=None,
              n_landmarks: int = 2000, pq_m: int = 16, pq_bits: int = 6, max_features: int = 1000,
              voxel: float = 0.02, min_per_frame: int = 20, seed: int = 0, features=None, feature=None):
    """A :class:`~sasse.landmarks.mapfile.LandmarkMapData` from training frames.

    images: T paths or arrays; poses (T, 7); sequences (T,); intrinsics: fx, fy, cx, cy,
    width, height.  source 'depth' needs ``depths`` (T depth-PNG paths or (h, w) arrays
    in metres); 'sfm' the tracks of an SfM model (``sfm``, :mod:`sasse.landmarks.sfm`);
    'triangulate' uses the poses only.  ``features``: precomputed :func:`rootsift`
    output per frame (else extracted here), or with ``feature`` (a user's kind,
    :class:`sasse.features.hloc.UserKind`) the user's own (keypoints (n_i, 2) pixels,
    descriptors (n_i, D); binary as 0 / 1 bits: :func:`sasse.features.hloc.user_features`
    / :func:`~sasse.features.hloc.read_features`).  Returns (map, stats dict).
    """
    if source not in SOURCES:
        raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
    if feature is not None:
        feats = _user_features(features, feature, len(poses))
    else:
        feats = features if features is not None else [rootsift(im, max_features) for im in images]
    pool = landmark_pool(feats, poses, sequences, intrinsics, source=source, depths=depths, sfm=sfm, voxel=voxel)
    if feature is not None and feature.binary:
        data, stats = map_from_pool(pool, len(poses), intrinsics, n_landmarks=n_landmarks,
                                    min_per_frame=min_per_frame, max_features=max_features, feature=feature)
        return data, {"source": source, **stats}
    if len(pool[0]) < 2 ** pq_bits:
        raise ValueError(f"only {len(pool[0])} landmarks from {source}; PQ with {pq_bits} bits needs "
                         f">= {2 ** pq_bits}")
    data, stats = map_from_pool(pool, len(poses), intrinsics, n_landmarks=n_landmarks, pq_m=pq_m,
                                pq_bits=pq_bits, min_per_frame=min_per_frame, max_features=max_features,
                                seed=seed, feature=feature)
    return data, {"source": source, **stats}


def _user_features(features, feature, n_frames: int) -> list:
    """The user's (keypoints, descriptors) per frame, checked against their kind."""
    from sasse.features.hloc import UserFeatureError

    if features is None:
        raise ValueError(f"feature {feature.name!r} is the user's own: build_map needs its features= per frame")
    features = list(features)
    if len(features) != n_frames:
        raise UserFeatureError("features", f"got features of {len(features)} images for {n_frames} poses")
    out = []
    for i, (kp, desc) in enumerate(features):
        kp, desc = np.asarray(kp, float), np.asarray(desc, np.float32)
        if desc.ndim != 2 or desc.shape[1] != feature.dim:
            raise UserFeatureError("features", f"descriptors must have shape (n, {feature.dim}) (the kind "
                                               f"{feature.name!r}), got {desc.shape}", i)
        if len(kp) != len(desc):
            raise UserFeatureError("features", f"keypoints and descriptors must have the same count n, got "
                                               f"{len(kp)} keypoints and {len(desc)} descriptors", i)
        out.append((kp, desc))
    return out


def build_for_dataset(train, source: str = "auto", *, log=print, **kwargs):
    """:func:`build_map` on a dataset's training frames.  source 'auto', in this order:
    'depth' when every training frame has a depth image (7-Scenes ``.depth.png``),
    'sfm' when the dataset is a COLMAP model with 3-D points, else 'triangulate'.
    Intrinsics are the dataset's.  Returns (map, stats)."""
    source, inputs = dataset_sources(train, source)
    data, stats = build_map(train.image_paths, train.poses, train.sequences, train.intrinsics, source=source,
                            **inputs, **kwargs)
    log(f"landmarks ({source}): {stats['landmarks']} of {stats['deduped']} after dedupe, "
        f"{data.storage_bytes()['total']:,} bytes")
    return data, stats


def dataset_sources(train, source: str = "auto") -> tuple:
    """(source, kwargs) that :func:`landmark_pool` needs for a dataset: the depth files,
    the SfM tracks or nothing; 'auto' resolved as in :func:`build_for_dataset`."""
    from sasse.datasets.sevenscenes import depth_path

    if source not in ("auto",) + SOURCES:
        raise ValueError(f"landmarks must be one of {('auto',) + SOURCES}, got {source!r}")
    landmark_camera(train)
    depths = [depth_path(p) for p in train.image_paths]
    have_depth = all(d is not None for d in depths)
    have_sfm = "model_dir" in (train.info or {})
    if source == "auto":
        source = "depth" if have_depth else "sfm" if have_sfm else "triangulate"
    if source == "depth" and not have_depth:
        raise ValueError(f"{train.name}: --landmarks depth needs a frame-XXXXXX.depth.png beside every "
                         f"training image; {sum(d is None for d in depths)} are missing")
    if source == "depth":
        return source, {"depths": depths}
    if source == "sfm":
        from sasse.landmarks.sfm import tracks_for_dataset

        return source, {"sfm": tracks_for_dataset(train)}
    return source, {}

