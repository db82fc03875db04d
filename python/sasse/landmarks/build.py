"""Landmarks from the training frames: depth back-projection or triangulation from
the known poses, voxel dedupe and coverage-driven selection.

Features are RootSIFT (OpenCV SIFT, L1-normalized, square-rooted), keypoints in pixels.
Poses are the library's (camera-to-world quaternion, camera centre); cameras are
those of the camera table (``sasse._core.camera``, OpenCV axes): the whole camera
(distortion included) is the dataset's and the stored map's; triangulation undistorts
the keypoints first and depth back-projection their rays, both then use the pinhole
part (fx fy cx cy).

* **Depth**: each keypoint with a valid depth ``z`` (and no depth edge in its 3 x 3
  neighbourhood) gives ``X = R_wc z K^-1 [u, v, 1] + c``.
* **Triangulation** (:func:`triangulation_tracks`): frames ``i`` and ``i + o`` of a
  sequence (o in ``offsets``) and each frame's nearest overlapping frames of the other
  sequences are matched under the epipolar constraint of their known poses (ratio
  test among the keypoints near the epipolar line, mutual); matches join into tracks
  by a union-find that never puts two keypoints of one frame in a track; a track of
  >= ``min_views`` frames is triangulated (N-view DLT, Gauss-Newton on the pixel
  error), its worst view dropped while one reprojects beyond ``max_reprojection``
  pixels or lies behind its camera, and kept with a parallax of >= ``min_parallax_deg``.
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
           "build_for_dataset", "dataset_sources", "merge_pools", "keep_pool", "intrinsics_matrix",
           "landmark_camera", "undistorted", "SOURCES", "TRIANGULATION", "choose_source", "DEFAULT_LANDMARKS",
           "DEFAULT_PQ_M", "DEFAULT_PQ_BITS", "medoid"]
__all__ += ["triangulation_tracks", "triangulation_pairs", "triangulate_views", "fundamental_matrix",
            "join_tracks", "extend_tracks"]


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


def _projections(cams, K) -> np.ndarray:
    """Projection matrices (T, 3, 4) ``K [R^T | -R^T c]`` of cameras ``(R, c)`` (:func:`_camera`)."""
    return np.stack([K @ np.column_stack([R.T, -R.T @ c]) for R, c in cams]) if len(cams) else np.zeros((0, 3, 4))


def medoid(rows) -> np.ndarray:
    """The row of ``rows`` (n, D) nearest (squared L2) to their mean: a landmark's
    descriptor among its observations' (ties: the first)."""
    return rows[np.argmin(((rows - rows.mean(0)) ** 2).sum(1))]


def _check_K(K) -> np.ndarray:
    K = np.asarray(K, float)
    if K.shape != (3, 3):
        raise ValueError(f"K must have shape (3, 3), got {K.shape}")
    return K


def landmarks_from_depth(features, depths, poses, K, *, max_edge: float = 0.05, camera=None):
    """World points from keypoints with depth.

    features: list of (keypoints (n_i, 2), descriptors (n_i, D)); depths: list of
    (h, w) depth maps in metres (NaN invalid); poses: (T, 7).  A keypoint is kept when
    the 3 x 3 depths around it are valid and within ``max_edge`` * z of each other.
    ``camera``: the frames' ``sasse._core.camera.Camera`` (K its pinhole part); with
    distortion, the depth is read where the keypoint was detected and the ray goes
    through its undistorted pixel (``Camera.undistort``; keypoints that do not undistort
    are dropped).  Returns (positions (N, 3), descriptors (N, D), frames (N,) int).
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
        pix = kp
        if camera is not None and camera.has_distortion:
            pix = np.full(kp.shape, np.nan)
            pix[ok] = camera.undistort(np.asarray(kp[ok], float))
            ok &= np.isfinite(pix).all(1)
        if not ok.any():
            continue
        rays = np.column_stack([pix[ok], np.ones(int(ok.sum()))]) @ Kinv.T
        R, c = _camera(pose)
        P.append((rays * zc[ok, None]) @ R.T + c)
        D.append(desc[ok])
        F.append(np.full(int(ok.sum()), f))
    if not P:
        d = features[0][1].shape[1] if features else 128
        return np.zeros((0, 3)), np.zeros((0, d), np.float32), np.zeros(0, int)
    return np.concatenate(P), np.concatenate(D), np.concatenate(F)


def _match(d1, d2, ratio, kp1=None, kp2=None, F=None, max_epipolar: float = 2.0):
    """(m, 2) indices of 2-NN ratio-test matches of d1 (n1, D) against d2 (n2, D).

    With a fundamental matrix F (``x2^T F x1 = 0``, pixels) and the keypoints, matching
    is guided: only keypoints of image 2 within ``max_epipolar`` pixels of the epipolar
    line of a keypoint of image 1 are candidates (the ratio test's second neighbour
    too), and a match must also be the nearest of its keypoint of image 2 among the
    candidates (mutual)."""
    if len(d1) < 2 or len(d2) < 2:
        return np.zeros((0, 2), int)
    if F is None:
        m = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2)
        pairs = [(a.queryIdx, a.trainIdx) for a, b in m if a.distance < ratio * b.distance]
        return np.array(pairs, int).reshape(-1, 2)
    a = np.asarray(d1, np.float32)
    b = np.asarray(d2, np.float32)
    lines = np.column_stack([kp1, np.ones(len(kp1))]) @ np.asarray(F, float).T   # epipolar lines in image 2
    lines /= np.maximum(np.hypot(lines[:, :1], lines[:, 1:2]), 1e-12)
    h2 = np.column_stack([kp2, np.ones(len(kp2))])
    r, c = np.nonzero(np.abs(lines.astype(np.float32) @ h2.T.astype(np.float32)) <= max_epipolar)
    if len(r) == 0:
        return np.zeros((0, 2), int)
    d = ((a[r] - b[c]) ** 2).sum(1)                              # squared distances of the candidates only
    o = np.lexsort((d, r))                                       # per row, nearest first
    first = o[np.r_[True, r[o][1:] != r[o][:-1]]]
    pos = np.searchsorted(r[o], r[first])
    second = np.full(len(first), np.inf, np.float32)
    has = (pos + 1 < len(o))
    has[has] = r[o][pos[has] + 1] == r[first][has]
    second[has] = d[o][pos[has] + 1]
    ok = d[first] < ratio * ratio * second
    oc = np.lexsort((d, c))                                      # per column, nearest first (mutual check)
    col_best = np.full(len(b), -1)
    head = oc[np.r_[True, c[oc][1:] != c[oc][:-1]]]
    col_best[c[head]] = r[head]
    ok &= col_best[c[first]] == r[first]
    return np.column_stack([r[first][ok], c[first][ok]])


def _find(parent, i):
    root = i
    while parent[root] != root:
        root = parent[root]
    while parent[i] != root:
        parent[i], i = root, parent[i]
    return root


def fundamental_matrix(pose_1, pose_2, K) -> np.ndarray:
    """F (3, 3) with ``x2^T F x1 = 0`` for pixels x1 of camera 1 and x2 of camera 2
    (library poses: camera-to-world quaternion, centre; K (3, 3) shared):
    ``F = K^-T [t]_x R K^-1`` with ``R = R_2^T R_1``, ``t = R_2^T (c_1 - c_2)``."""
    (R1, c1), (R2, c2) = _camera(pose_1), _camera(pose_2)
    R, t = R2.T @ R1, R2.T @ (c1 - c2)
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    Kinv = np.linalg.inv(_check_K(K))
    return Kinv.T @ tx @ R @ Kinv


def triangulation_pairs(poses, sequences, *, offsets=(1, 2, 4, 8), cross: int = 2,
                        max_view_angle_deg: float = 30.0, max_cross_distance=None) -> np.ndarray:
    """(m, 2) frame pairs (i < j) to match for triangulation: i and i + o of the same
    sequence for o in ``offsets``, and for each frame the ``cross`` nearest frames (camera
    centre distance) of *other* sequences whose optical axis is within
    ``max_view_angle_deg`` of its own and whose centre is within ``max_cross_distance``
    metres (overlapping views; None: the 90th percentile of the same-sequence pairs'
    baselines, so that no cross pair is wider than the pairs the sequences already trust:
    unbounded, the hall's cross pairs joined frames up to 17 m apart that look the same
    way, and the tracks over two sequences were its worst).  Ordered by offset first (short,
    reliable baselines build the tracks), then cross-sequence pairs."""
    poses = np.asarray(poses, float)
    seq = np.asarray(sequences)
    T = len(poses)
    pairs = []
    for o in offsets:
        if o < 1:
            raise ValueError(f"offsets must be >= 1 frames, got {o!r}")
        i = np.arange(max(T - int(o), 0))
        i = i[seq[i + o] == seq[i]]
        pairs.append(np.column_stack([i, i + o]))
    if max_cross_distance is not None and not (max_cross_distance > 0):
        raise ValueError(f"max_cross_distance must be > 0 metres or None, got {max_cross_distance!r}")
    if cross > 0 and T > 1:
        C = poses[:, 4:]
        if max_cross_distance is None:
            same = np.concatenate(pairs) if pairs else np.zeros((0, 2), int)
            base = np.linalg.norm(C[same[:, 0]] - C[same[:, 1]], axis=1)
            max_cross_distance = float(np.percentile(base, 90)) if len(base) else np.inf
        z = np.stack([_camera(p)[0][:, 2] for p in poses])
        cos_max = np.cos(np.radians(max_view_angle_deg))
        extra = []
        for i in range(T):
            cand = np.flatnonzero((seq != seq[i]) & (z @ z[i] >= cos_max)
                                  & (np.linalg.norm(C - C[i], axis=1) <= max_cross_distance))
            if len(cand) == 0:
                continue
            d = np.linalg.norm(C[cand] - C[i], axis=1)
            for j in cand[np.argsort(d, kind="stable")[:cross]]:
                extra.append((min(i, j), max(i, j)))
        if extra:
            pairs.append(np.array(sorted(set(extra)), int))
    pairs = np.concatenate(pairs) if pairs else np.zeros((0, 2), int)
    _, first = np.unique(pairs, axis=0, return_index=True)
    return pairs[np.sort(first)]


def join_tracks(frame_of, matches, *, return_conflicts: bool = False):
    """Track label (n,) of n observations: union-find over ``matches`` (an iterable of
    (m, 2) observation-index arrays, joined in order) that refuses a join putting two
    observations of one frame (``frame_of`` (n,)) in a track; labels are root indices.
    With ``return_conflicts``, also a bool (n,): the observation's track had such a join
    refused (a keypoint matched into two tracks: repeated texture)."""
    frame_of = np.asarray(frame_of).tolist()
    parent = list(range(len(frame_of)))
    frames_of_root = {}                                          # root -> frames, for tracks of >= 2
    refused = []
    for m in matches:
        for a, b in np.asarray(m, int).reshape(-1, 2).tolist():
            ra, rb = _find(parent, a), _find(parent, b)
            if ra == rb:
                continue
            fa = frames_of_root.get(ra) or {frame_of[ra]}
            fb = frames_of_root.get(rb) or {frame_of[rb]}
            if not fa.isdisjoint(fb):
                refused.append((a, b))
                continue
            if len(fa) < len(fb):                                # the smaller track joins the larger
                ra, rb, fa, fb = rb, ra, fb, fa
            parent[rb] = ra
            fa |= fb
            frames_of_root[ra] = fa
            frames_of_root.pop(rb, None)
    labels = np.array([_find(parent, i) for i in range(len(parent))], int)
    if not return_conflicts:
        return labels
    bad = np.zeros(len(labels), bool)
    if refused:
        bad[np.unique(labels[np.array(refused, int).ravel()])] = True
    return labels, bad[labels]


def _triangulate_batch(Ps, uv, w, iterations: int = 3) -> np.ndarray:
    """X (g, 3) of g points, each seen in v views with weights w (g, v) in {0, 1} (a view
    of weight 0 is ignored): Ps (g, v, 3, 4), uv (g, v, 2).  See :func:`triangulate_views`."""
    w2 = np.concatenate([w, w], 1)[..., None]
    A = np.concatenate([uv[..., :1] * Ps[:, :, 2] - Ps[:, :, 0], uv[..., 1:] * Ps[:, :, 2] - Ps[:, :, 1]], 1)
    A = w2 * A / np.maximum(np.linalg.norm(A, axis=2, keepdims=True), 1e-300)
    Xh = np.linalg.svd(A, full_matrices=False)[2][:, -1]
    with np.errstate(divide="ignore", invalid="ignore"):
        X = np.where(np.abs(Xh[:, 3:]) > 1e-12, Xh[:, :3] / Xh[:, 3:], np.nan)
    for _ in range(iterations):
        p = np.einsum("gvij,gj->gvi", Ps[..., :3], X) + Ps[..., 3]          # (g, v, 3)
        live = np.isfinite(X).all(1) & ((p[..., 2] > 0) | (w == 0)).all(1)
        if not live.any():
            break
        z = np.where(w > 0, p[..., 2], 1.0)[..., None]
        q = p[..., :2] / z
        r = ((q - uv) * w[..., None]).reshape(len(X), -1)
        # d(p_xy / p_z)/dX = (P_xy - (p_xy / p_z) P_z) / p_z
        J = (Ps[:, :, :2, :3] - q[..., None] * Ps[:, :, 2:3, :3]) / z[..., None] * w[..., None, None]
        J = J.reshape(len(X), -1, 3)
        H = np.einsum("gki,gkj->gij", J, J) + 1e-12 * np.eye(3)
        step = np.linalg.solve(H[live], -np.einsum("gki,gk->gi", J[live], r[live])[..., None])[..., 0]
        X[live] += step
    return X


def _uncertainty(Ps, X, w) -> np.ndarray:
    """Largest standard deviation (metres) of points X (g, 3) for 1 px of keypoint noise in
    each of their views of weight 1: ``sqrt(lambda_max((J^T J)^-1))``, J the Jacobian of
    the pixel reprojections (inf where J^T J is singular or a view is behind its camera)."""
    p = np.einsum("gvij,gj->gvi", Ps[..., :3], X) + Ps[..., 3]
    z = np.where(w > 0, p[..., 2], 1.0)[..., None]
    q = p[..., :2] / z
    J = ((Ps[:, :, :2, :3] - q[..., None] * Ps[:, :, 2:3, :3]) / z[..., None] * w[..., None, None]).reshape(len(X), -1, 3)
    lam = np.linalg.eigvalsh(np.einsum("gki,gkj->gij", J, J))[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        sd = 1.0 / np.sqrt(lam)
    return np.where((lam > 0) & ((p[..., 2] > 0) | (w == 0)).all(1) & np.isfinite(X).all(1), sd, np.inf)


def triangulate_views(Ps, uv, *, iterations: int = 3) -> np.ndarray:
    """X (3,) of one point seen in n >= 2 views: the linear N-view DLT (smallest right
    singular vector of the stacked ``u P_3 - P_1``, ``v P_3 - P_2`` rows, each row
    normalized), then ``iterations`` Gauss-Newton steps on the squared pixel
    reprojection error.  Ps: (n, 3, 4) projection matrices K [R^T | -R^T c]; uv (n, 2)."""
    Ps = np.asarray(Ps, float)
    uv = np.asarray(uv, float)
    return _triangulate_batch(Ps[None], uv[None], np.ones((1, len(Ps))), iterations)[0]


def _reprojection(Ps, X, uv, w):
    """Pixel errors (g, v) of points X (g, 3) in their views; inf behind a camera, 0 for a
    view of weight 0."""
    p = np.einsum("gvij,gj->gvi", Ps[..., :3], X) + Ps[..., 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.hypot(p[..., 0] / p[..., 2] - uv[..., 0], p[..., 1] / p[..., 2] - uv[..., 1])
    err = np.where((p[..., 2] > 0) & np.isfinite(err), err, np.inf)
    return np.where(w > 0, err, 0.0)


def triangulation_tracks(features, poses, sequences, K, *, offsets=(1, 2, 4, 8), cross: int = 2,
                         max_cross_distance=None, pairs=None, ratio: float = 0.8, max_epipolar: float = 2.0,
                         max_reprojection: float = 1.5, min_parallax_deg: float = 2.0, min_views: int = 3,
                         max_uncertainty: float = np.inf, max_dropped: float = 1.0,
                         drop_conflicted: bool = False, guided: bool = True):
    """Multi-view tracks of keypoints triangulated with known poses: (positions (N, 3),
    tracks: list of N (frames, keypoint indices) int arrays of the views kept).

    Frame pairs (:func:`triangulation_pairs`, or ``pairs`` (m, 2)) are matched with the
    epipolar constraint of their known poses (:func:`_match`, ratio ``ratio``, band
    ``max_epipolar`` px).  Matches join into tracks by union-find that never joins two
    keypoints of one frame (such a merge is refused, the track stays consistent).  Each
    track of >= ``min_views`` frames is triangulated (:func:`triangulate_views`); the
    view reprojecting worst is dropped while any exceeds ``max_reprojection`` px (or is
    behind its camera) and re-triangulated, down to ``min_views``; kept when its widest
    pair of rays spans >= ``min_parallax_deg`` and its position's largest standard
    deviation for 1 px of keypoint noise (:func:`_uncertainty`) is <= ``max_uncertainty``
    metres.  ``max_dropped``: the largest fraction of a track's views that the rejection
    may drop (0: every view must reproject; a track that needs more is a wrong merge and
    is dropped whole); ``drop_conflicted``: drop the tracks that had a join refused (a
    keypoint matched into two tracks, :func:`join_tracks`); ``guided`` False: a plain
    2-NN ratio test over all keypoints, without the epipolar band."""
    if not (0.0 <= max_dropped <= 1.0):
        raise ValueError(f"max_dropped must be a fraction in [0, 1], got {max_dropped!r}")
    K = _check_K(K)
    T = len(features)
    poses = np.asarray(poses, float)
    if len(poses) != T or len(sequences) != T:
        raise ValueError(f"features, poses and sequences must have the same length, got "
                         f"{T}, {len(poses)}, {len(sequences)}")
    if min_views < 2:
        raise ValueError(f"min_views must be >= 2, got {min_views!r}")
    if pairs is None:
        pairs = triangulation_pairs(poses, sequences, offsets=offsets, cross=cross,
                                    max_cross_distance=max_cross_distance)
    pairs = np.asarray(pairs, int).reshape(-1, 2)
    if len(pairs) and (pairs.min() < 0 or pairs.max() >= T or (pairs[:, 0] == pairs[:, 1]).any()):
        raise ValueError(f"pairs must be (m, 2) indices of two different frames in [0, {T}), got "
                         f"{pairs[(pairs.min(1) < 0) | (pairs.max(1) >= T) | (pairs[:, 0] == pairs[:, 1])][0].tolist()}")
    start = np.cumsum([0] + [len(f[0]) for f in features])
    frame_of = np.repeat(np.arange(T), np.diff(start))

    def matches():
        for i, j in pairs:
            if guided:
                F = fundamental_matrix(poses[i], poses[j], K)
                m = _match(features[i][1], features[j][1], ratio, features[i][0], features[j][0], F, max_epipolar)
            else:
                m = _match(features[i][1], features[j][1], ratio)
            yield np.column_stack([start[i] + m[:, 0], start[j] + m[:, 1]])

    roots, conflicted = join_tracks(frame_of, matches(), return_conflicts=True)
    if drop_conflicted:
        roots = np.where(conflicted, -1 - np.arange(len(roots)), roots)       # singletons: never triangulated
    cams = [_camera(p) for p in poses]
    Pm = _projections(cams, K)
    order = np.argsort(roots, kind="stable")
    groups = np.split(order, np.flatnonzero(np.diff(roots[order])) + 1) if len(order) else []
    kp_all = np.concatenate([np.asarray(f[0], float).reshape(-1, 2) for f in features]) if T else np.zeros((0, 2))
    groups = [g for g in groups if len(g) >= min_views]
    cos_min = np.cos(np.radians(min_parallax_deg))
    centres = np.array([c for _, c in cams]).reshape(-1, 3)
    out = []
    for v in np.unique([len(g) for g in groups]):
        idx = np.array([g for g in groups if len(g) == v])                   # (n, v) observations
        fr = frame_of[idx]
        uv = kp_all[idx]
        Ps = Pm[fr]
        w = np.ones(idx.shape)
        X = np.full((len(idx), 3), np.nan)
        err = np.full(idx.shape, np.inf)
        todo = np.arange(len(idx))
        while len(todo):
            X[todo] = _triangulate_batch(Ps[todo], uv[todo], w[todo])
            err[todo] = _reprojection(Ps[todo], X[todo], uv[todo], w[todo])
            worst = err[todo].argmax(1)
            bad = err[todo, worst] > max_reprojection
            todo, worst = todo[bad], worst[bad]
            more = (w[todo].sum(1) > min_views) & (w[todo].sum(1) - 1 >= (1.0 - max_dropped) * v - 1e-9)
            todo, worst = todo[more], worst[more]
            w[todo, worst] = 0.0                                               # drop the worst view, again
        ok = (err.max(1) <= max_reprojection) & np.isfinite(X).all(1)
        rays = X[:, None, :] - centres[fr]
        rays /= np.maximum(np.linalg.norm(rays, axis=2, keepdims=True), 1e-300)
        cos = np.einsum("gvi,gui->gvu", rays, rays)
        cos = np.where((w[:, :, None] > 0) & (w[:, None, :] > 0), cos, 1.0)
        ok &= cos.min((1, 2)) <= cos_min
        if np.isfinite(max_uncertainty) and ok.any():
            ok[ok] &= _uncertainty(Ps[ok], X[ok], w[ok]) <= max_uncertainty
        for k in np.flatnonzero(ok):
            keep = w[k] > 0
            out.append((idx[k, keep].min(), X[k], np.stack([fr[k, keep], idx[k, keep] - start[fr[k, keep]]])))
    out.sort(key=lambda t: t[0])                                              # deterministic: by first observation
    if not out:
        return np.zeros((0, 3)), []
    return np.array([x for _, x, _ in out]), [t for _, _, t in out]


def extend_tracks(X, tracks, features, poses, sequences, K, *, window: int = 12, radius: float = 3.0,
                  max_reprojection: float = 1.5):
    """Tracks continued into the frames their points were not matched in, then
    re-triangulated over every view (COLMAP's track continuation, with known poses):
    ``(positions (N, 3), tracks)``, the same landmarks in the same order.

    A track is offered each frame within ``window`` frames of one of its views in that
    view's sequence: its point is projected there, and the nearest keypoint within
    ``radius`` px that no track holds joins it when its descriptor is as close to the
    track's medoid as the track's own farthest view (a keypoint wanted by two tracks
    goes to the nearer projection).  The point is then triangulated from every view
    (:func:`triangulate_views`); the added view reprojecting worst is dropped while one
    exceeds ``max_reprojection`` px, and a track whose own views no longer all do keeps
    its former point and views.  Longer tracks span wider baselines: a triangulated
    point's error falls with its parallax and its number of views."""
    N = len(tracks)
    if N == 0 or window < 1:
        return X, tracks
    K = _check_K(K)
    X = np.asarray(X, float)
    seq = np.asarray(sequences)
    T = len(features)
    Pm = _projections([_camera(p) for p in np.asarray(poses, float)], K)
    medoids, reach = [], np.empty(N)
    for i, (fr, kp) in enumerate(tracks):
        d = np.stack([features[f][1][j] for f, j in zip(fr, kp)]).astype(np.float32)
        m = medoid(d)
        medoids.append(m)
        reach[i] = np.sqrt(((d - m) ** 2).sum(1).max())
    medoids = np.stack(medoids)
    # candidate (track, frame f): a view within the window of f, in f's sequence, and no
    # view at f yet; frame by frame, from the views sorted by frame
    lens = np.array([len(t[0]) for t in tracks])
    tk = np.repeat(np.arange(N), lens)
    g = np.concatenate([t[0] for t in tracks])
    by_frame = np.argsort(g, kind="stable")
    gs, ts = g[by_frame], tk[by_frame]
    starts = np.searchsorted(gs, np.arange(T + 1))
    held = set(zip(g.tolist(), np.concatenate([t[1] for t in tracks]).tolist()))
    from scipy.spatial import cKDTree

    add_k, add_f, add_j = [], [], []
    for f in range(T):
        kp, desc = features[f]
        lo, hi = starts[max(0, f - window)], starts[min(T, f + window + 1)]
        if len(kp) == 0 or lo == hi:
            continue
        cand = np.unique(ts[lo:hi][seq[gs[lo:hi]] == seq[f]])
        cand = cand[~np.isin(cand, ts[starts[f]:starts[f + 1]])]
        if not len(cand):
            continue
        p = X[cand] @ Pm[f, :, :3].T + Pm[f, :, 3]
        front = p[:, 2] > 1e-9
        cand, p = cand[front], p[front]
        if not len(cand):
            continue
        uv = p[:, :2] / p[:, 2:]
        dist, j = cKDTree(np.asarray(kp, float).reshape(-1, 2)).query(uv, distance_upper_bound=radius)
        hit = np.isfinite(dist)
        cand, dist, j = cand[hit], dist[hit], j[hit]
        if not len(cand):
            continue
        dd = np.sqrt(((np.asarray(desc, np.float32)[j] - medoids[cand]) ** 2).sum(1))
        good = (dd <= reach[cand] + 1e-6) & np.array([(f, int(x)) not in held for x in j], bool)
        cand, dist, j = cand[good], dist[good], j[good]
        o = np.lexsort((dist, j))                                    # one track per keypoint: the nearest
        first = o[np.r_[True, j[o][1:] != j[o][:-1]]] if len(o) else o
        add_k.append(cand[first])
        add_f.append(np.full(len(first), f))
        add_j.append(j[first])
    if not add_k:
        return X, tracks
    add_k, add_f, add_j = np.concatenate(add_k), np.concatenate(add_f), np.concatenate(add_j)
    # a track keeps one view per frame: an added frame is new to it by construction
    grown = np.unique(add_k)
    by = np.argsort(add_k, kind="stable")
    cuts = np.searchsorted(add_k[by], grown)
    ends = np.r_[cuts[1:], len(by)]
    new_tracks = [(np.r_[tracks[k][0], add_f[by[a:b]]], np.r_[tracks[k][1], add_j[by[a:b]]])
                  for k, a, b in zip(grown, cuts, ends)]
    X = X.copy()
    tracks = list(tracks)
    # re-triangulated per number of views (a padded batch of every track would hold the
    # longest track's length for each: gigabytes for a room's tracks of hundreds of views)
    lens = np.array([len(t[0]) for t in new_tracks])
    for v in np.unique(lens):
        sel = np.flatnonzero(lens == v)
        fr = np.stack([new_tracks[i][0] for i in sel])
        kpi = np.stack([new_tracks[i][1] for i in sel])
        uv = np.stack([np.stack([features[a][0][b] for a, b in zip(f_, k_)]) for f_, k_ in zip(fr, kpi)])
        Ps = Pm[fr]
        w = np.ones(fr.shape)
        is_own = np.arange(v)[None] < np.array([len(tracks[grown[i]][0]) for i in sel])[:, None]
        todo = np.arange(len(sel))
        Xn = np.full((len(sel), 3), np.nan)
        while len(todo):
            Xn[todo] = _triangulate_batch(Ps[todo], uv[todo], w[todo])
            err = _reprojection(Ps[todo], Xn[todo], uv[todo], w[todo])
            added_err = np.where(is_own[todo] | (w[todo] == 0), -1.0, err)
            worst = added_err.argmax(1)
            bad = added_err[np.arange(len(todo)), worst] > max_reprojection
            todo, worst = todo[bad], worst[bad]
            w[todo, worst] = 0.0
        err = _reprojection(Ps, Xn, uv, w)
        keep_new = np.isfinite(Xn).all(1) & (np.where(w > 0, err, 0.0).max(1) <= max_reprojection) \
            & ((w > 0) & ~is_own).any(1)
        for i in np.flatnonzero(keep_new):
            k = grown[sel[i]]
            m = w[i] > 0
            X[k] = Xn[i]
            tracks[k] = np.stack([fr[i, m], kpi[i, m]])
    return X, tracks


def landmarks_from_triangulation(features, poses, sequences, K, *, offsets=(1, 2, 4, 8), cross: int = 2,
                                 max_cross_distance=None, pairs=None, ratio: float = 0.8, max_epipolar: float = 2.0,
                                 max_reprojection: float = 1.5, min_parallax_deg: float = 2.0,
                                 min_views: int = 3, max_uncertainty: float = np.inf, max_dropped: float = 1.0,
                                 drop_conflicted: bool = False, guided: bool = True, extend: int = 0,
                                 extend_radius: float = 3.0):
    """World points triangulated from training frames with known poses
    (:func:`triangulation_tracks`, the same parameters), their tracks continued
    (:func:`extend_tracks`) into the frames within ``extend`` frames of a view (0: not
    continued), within ``extend_radius`` px.

    features: list of (keypoints, descriptors) in frame order; poses (T, 7); sequences
    (T,) labels.  Returns (positions (N, 3), descriptors (N, D) -- the medoid of the
    track's --, frames: list of N arrays of the frames that see each point).
    """
    P, tracks = triangulation_tracks(features, poses, sequences, K, offsets=offsets, cross=cross,
                                     max_cross_distance=max_cross_distance, pairs=pairs,
                                     ratio=ratio, max_epipolar=max_epipolar, max_reprojection=max_reprojection,
                                     min_parallax_deg=min_parallax_deg, min_views=min_views,
                                     max_uncertainty=max_uncertainty, max_dropped=max_dropped,
                                     drop_conflicted=drop_conflicted, guided=guided)
    if extend:
        P, tracks = extend_tracks(P, tracks, features, poses, sequences, K, window=extend, radius=extend_radius,
                                  max_reprojection=max_reprojection)
    d = features[0][1].shape[1] if features else 128
    if not tracks:
        return np.zeros((0, 3)), np.zeros((0, d), np.float32), []
    out_D = []
    for fr, k in tracks:
        out_D.append(medoid(np.stack([features[f][1][i] for f, i in zip(fr, k)])))
    return P, np.array(out_D, np.float32), [np.unique(fr) for fr, _ in tracks]


def voxel_dedupe(positions, descriptors, frames, voxel: float = 0.02, *, weights=None, counts: bool = False):
    """Merge observations per ``voxel`` cell (metres).  frames: (N,) int (one frame per
    observation) or a list of N frame arrays.  Returns (positions (M, 3) mean per cell,
    descriptors (M, D) medoid per cell, frames: list of M arrays of observing frames);
    cells in the order of their integer keys ``floor(position / voxel)``.  ``weights``
    (N,): the observations each row stands for (the rows of pools being merged,
    :func:`merge_pools`): the position is the weighted mean, the descriptor that of the
    row standing for the most observations (ties: the first).  ``counts``: also return
    the observations per cell (M,) int, the sum of the weights."""
    positions = np.asarray(positions, float)
    if not (voxel > 0):
        raise ValueError(f"voxel must be > 0 metres, got {voxel!r}")
    if len(positions) == 0:
        out = positions.reshape(0, 3), np.asarray(descriptors), []
        return out + (np.zeros(0, np.int64),) if counts else out
    frames = [np.atleast_1d(f) for f in frames]
    w = None if weights is None else np.asarray(weights, np.float64)
    keys = np.floor(positions / voxel).astype(np.int64)
    _, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.ravel()
    order = np.argsort(inv, kind="stable")
    cells = np.split(order, np.flatnonzero(np.diff(inv[order])) + 1)
    P = np.empty((len(cells), 3))
    D = np.empty((len(cells), descriptors.shape[1]), np.float32)
    C = np.empty(len(cells), np.int64)
    F = []
    for k, c in enumerate(cells):
        d = descriptors[c]
        if w is None:
            P[k] = positions[c].mean(0)
            D[k] = medoid(d)
            C[k] = len(c)
        else:
            wc = w[c]
            P[k] = (wc[:, None] * positions[c]).sum(0) / wc.sum()
            D[k] = d[np.argmax(wc)]
            C[k] = int(wc.sum())
        F.append(np.unique(np.concatenate([frames[i] for i in c])))
    return (P, D, F, C) if counts else (P, D, F)


def merge_pools(old, new, n_old_frames: int, voxel: float = 0.02):
    """The pool of old and new frames from two pools with their counts (:func:`landmark_pool`
    with ``counts=True``: positions, descriptors, frames, raw observations, counts), the
    new pool's frames numbered from 0 and shifted by ``n_old_frames``: their landmarks
    deduplicated together per ``voxel`` cell (:func:`voxel_dedupe` weighted by the counts,
    so a cell's position is the mean of all its observations, its frames the union, its
    descriptor the medoid of the side with more observations, ties the old).  For the
    depth source, whose observations do not depend on the other frames, this is the pool
    of every frame built at once, but for the descriptors of cells both sides observe
    (there the from-scratch medoid may be another observation)."""
    (P0, D0, F0, r0, C0), (P1, D1, F1, r1, C1) = old, new
    P = np.concatenate([np.asarray(P0, float).reshape(-1, 3), np.asarray(P1, float).reshape(-1, 3)])
    D = np.concatenate([np.asarray(D0, np.float32), np.asarray(D1, np.float32)])
    F = [np.asarray(f) for f in F0] + [np.asarray(f) + int(n_old_frames) for f in F1]
    P, D, F, C = voxel_dedupe(P, D, F, voxel, weights=np.concatenate([np.asarray(C0), np.asarray(C1)]),
                              counts=True)
    return P, D, F, int(r0) + int(r1), C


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
#: The builder's default map: landmarks, PQ sub-quantizers, bits per code
#: (:func:`map_from_pool`, :func:`build_map`, and a fixed configuration's map in
#: :func:`sasse.workflow.fixed_map`).
DEFAULT_LANDMARKS, DEFAULT_PQ_M, DEFAULT_PQ_BITS = 2000, 16, 6

#: The triangulation settings of the 'triangulate' source (:func:`landmark_pool`),
#: overrides of :func:`triangulation_tracks`' defaults chosen on the validation frames of
#: both built-in scenes (the one rule, ``sasse.selection.validation_split``: a training
#: sequence held out whole), at one map budget: ``bench/triangulation_gap.py``, the grid
#: in docs/results/triangulation/ and docs/results.md "Triangulated landmarks against
#: depth".  Frames i / i+3, i+6 (and cross-sequence pairs within the sequences' own
#: baselines), ratio 0.7, every view of a track within 1.5 px (no view dropped: a track
#: that needs one dropped is a wrong merge) and no track a keypoint was matched into
#: twice (repeated textures).  Tracks are then continued (:func:`extend_tracks`) into the
#: frames within 12 of a view: on the same validation frames (fit frames seq-01 and
#: seq-03, seq-02 held out, 200 frames, maps of two settings per scene) the share within
#: 5 cm / 5 deg ties at 99.5-100 %, and the tie goes (as fixed before the run) to the
#: share within 2 cm: hall 96.0 / 96.5 % against 94.0 / 94.0 % without, room 100 % for
#: all; windows 12 and 24 tie and the smaller is taken (``bench/triangulation_extend.py``,
#: docs/results/triangulation/extend-*.json).
TRIANGULATION = dict(offsets=(3, 6), ratio=0.7, max_dropped=0.0, drop_conflicted=True, extend=12)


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
                  sfm=None, voxel: float = 0.02, counts: bool = False):
    """Every candidate landmark of a source, deduplicated: (positions (N, 3),
    descriptors (N, D), frames: list of N arrays of observing frames, raw observation
    count).  features: :func:`rootsift` output per frame; 'depth' needs ``depths``
    (depth-PNG paths or (h, w) arrays in metres), 'sfm' a
    :class:`sasse.landmarks.sfm.SfmTracks` (``sfm``), 'triangulate' the poses only
    (its keypoints undistorted first, :func:`undistorted`).  K is the pinhole part of
    the intrinsics' validated camera; depth back-projection undistorts its rays with
    the whole camera, and the SfM source takes COLMAP's 3-D points as they are.
    ``counts``: also the observations merged into each landmark (N,), fifth (what
    :func:`merge_pools` weighs an update's pools by)."""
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
        P, D, F = landmarks_from_depth(features, zs, poses, K, camera=camera)
    elif source == "sfm":
        from sasse.landmarks.sfm import landmarks_from_sfm

        if sfm is None:
            raise ValueError("source 'sfm' needs the SfM tracks (sfm=)")
        P, D, F = landmarks_from_sfm(features, sfm)
    else:
        P, D, F = landmarks_from_triangulation(undistorted(features, camera), poses, np.asarray(sequences), K,
                                               **TRIANGULATION)
    raw = len(P)
    P, D, F, C = voxel_dedupe(P, D, F, voxel, counts=True)
    return (P, D, F, raw, C) if counts else (P, D, F, raw)


def map_from_pool(pool, n_frames: int, intrinsics: dict, *, n_landmarks: int = DEFAULT_LANDMARKS,
                  pq_m: int = DEFAULT_PQ_M, pq_bits: int = DEFAULT_PQ_BITS, min_per_frame: int = 20, max_features: int = 1000, seed: int = 0,
                  feature=None):
    """(:class:`~sasse.landmarks.mapfile.LandmarkMapData`, stats) of the coverage-first
    selection of ``n_landmarks`` from a :func:`landmark_pool`, PQ ``pq_m`` x ``pq_bits``.
    ``feature``: None (the map's RootSIFT) or a user's kind
    (:class:`sasse.features.hloc.UserKind`); a binary kind keeps its raw bits (D / 8
    bytes a landmark; ``pq_m`` and ``pq_bits`` unused)."""
    from sasse.landmarks.mapfile import LandmarkMapData
    from sasse.landmarks.pq import encode_pq, train_pq

    P, D, F, raw = pool[:4]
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
              n_landmarks: int = DEFAULT_LANDMARKS, pq_m: int = DEFAULT_PQ_M, pq_bits: int = DEFAULT_PQ_BITS,
              max_features: int = 1000, voxel: float = 0.02, min_per_frame: int = 20, seed: int = 0, features=None,
              feature=None, pool_out=None):
    """A :class:`~sasse.landmarks.mapfile.LandmarkMapData` from training frames.

    images: T paths or arrays; poses (T, 7); sequences (T,); intrinsics: fx, fy, cx, cy,
    width, height.  source 'depth' needs ``depths`` (T depth-PNG paths or (h, w) arrays
    in metres); 'sfm' the tracks of an SfM model (``sfm``, :mod:`sasse.landmarks.sfm`);
    'triangulate' uses the poses only.  ``features``: precomputed :func:`rootsift`
    output per frame (else extracted here), or with ``feature`` (a user's kind,
    :class:`sasse.features.hloc.UserKind`) the user's own (keypoints (n_i, 2) pixels,
    descriptors (n_i, D); binary as 0 / 1 bits: :func:`sasse.features.hloc.user_features`
    / :func:`~sasse.features.hloc.read_features`).  ``pool_out``: a dict that receives the
    pool and the settings of the selection (:func:`keep_pool`; the map's RootSIFT only).
    Returns (map, stats dict).
    """
    if source not in SOURCES:
        raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
    if feature is not None:
        feats = _user_features(features, feature, len(poses))
    else:
        feats = features if features is not None else [rootsift(im, max_features) for im in images]
    pool = landmark_pool(feats, poses, sequences, intrinsics, source=source, depths=depths, sfm=sfm, voxel=voxel,
                         counts=True)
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
    if feature is None:
        from sasse.landmarks.budget import map_bytes
        from sasse.model_io import sections_bytes

        keep_pool(pool_out, pool, len(poses), source=source, n_landmarks=n_landmarks, pq_m=pq_m, pq_bits=pq_bits,
                  min_per_frame=min_per_frame, max_features=max_features, seed=seed, voxel=voxel,
                  map_bytes=max(map_bytes(n_landmarks, pq_m, pq_bits), sections_bytes(data.sections())))
    return data, {"source": source, **stats}


def keep_pool(out, pool, n_frames: int, *, source, n_landmarks, pq_m, pq_bits, min_per_frame, max_features, seed,
              voxel, map_bytes) -> None:
    """Into the dict ``out`` (nothing when None): ``pool`` (a :func:`landmark_pool` with
    counts) and ``settings``, what a later selection from it needs to give a map of the
    same layout within ``map_bytes`` on disk (``sasse update``: the file's ``LMPL``
    section, sasse.scale.incremental)."""
    if out is None:
        return
    if len(pool) != 5:
        raise ValueError("keep_pool needs a pool with its counts (landmark_pool(..., counts=True))")
    out["pool"] = pool
    out["settings"] = {"n_frames": int(n_frames), "source": source, "n_landmarks": int(n_landmarks),
                        "pq_m": int(pq_m), "pq_bits": int(pq_bits), "min_per_frame": int(min_per_frame),
                        "max_features": int(max_features), "seed": int(seed), "voxel": float(voxel),
                        "map_bytes": int(map_bytes)}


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
    """:func:`build_map` on a dataset's training frames, the source resolved by
    :func:`choose_source` ('auto': depth, then a COLMAP model's points, then
    triangulation from the training poses); the choice and its reason are logged.
    Intrinsics are the dataset's.  Returns (map, stats); stats carry ``source`` and
    ``reason``.  ValueError when 'auto' finds no source (:func:`choose_source`)."""
    asked = source
    reason = choose_source(train, source)[1]
    source, inputs = dataset_sources(train, source)
    if asked == "auto":
        log(f"landmarks: {source} ({reason})")
    data, stats = build_map(train.image_paths, train.poses, train.sequences, train.intrinsics, source=source,
                            **inputs, **kwargs)
    log(f"landmarks ({source}): {stats['landmarks']} of {stats['deduped']} after dedupe, "
        f"{data.storage_bytes()['total']:,} bytes")
    return data, {**stats, "reason": reason}


def _points3d_count(model_dir) -> int:
    """Points in a COLMAP model folder's ``points3D.bin`` (its leading u64) or
    ``points3D.txt`` (its non-comment lines); 0 without either."""
    from pathlib import Path

    d = Path(model_dir)
    if (d / "points3D.bin").is_file():
        with open(d / "points3D.bin", "rb") as f:
            head = f.read(8)
        return int.from_bytes(head, "little") if len(head) == 8 else 0
    if (d / "points3D.txt").is_file():
        with open(d / "points3D.txt") as f:
            return sum(1 for line in f if line.strip() and not line.lstrip().startswith("#"))
    return 0


def choose_source(train, source: str = "auto") -> tuple:
    """``(source, reason)``: the landmark source of a dataset's training split and one
    line saying why, without reading any image.  ``source`` 'auto' takes, in order:
    'depth' when every training image has a 7-Scenes ``.depth.png`` beside it, 'sfm'
    when the dataset is a COLMAP model with points3D, 'triangulate' (from the known
    training poses) when there are at least two images of one camera, else None (no
    map: no images, as with external global descriptors, or no camera intrinsics).
    A named source is returned as asked, its reason saying so; ValueError for an
    unknown name."""
    from sasse.datasets.sevenscenes import depth_path

    if source not in ("auto",) + SOURCES:
        raise ValueError(f"landmarks must be one of {('auto',) + SOURCES}, got {source!r}")
    if source != "auto":
        return source, f"asked for (landmarks={source!r})"
    paths = list(getattr(train, "image_paths", None) or [])
    if not paths:
        return None, "no training images (external global descriptors): no local features to map"
    if not getattr(train, "intrinsics", None):
        return None, "no camera intrinsics shared by the training images: landmarks need a camera"
    n_depth = sum(depth_path(p) is not None for p in paths)
    if n_depth == len(paths):
        return "depth", f"{n_depth} depth images beside the colour"
    info = getattr(train, "info", None) or {}
    missing = f"{len(paths) - n_depth} of {len(paths)} depth images missing" if n_depth else "no depth images"
    if "model_dir" in info:
        n_pts = _points3d_count(info["model_dir"])
        if n_pts:
            return "sfm", f"{missing}; the COLMAP model's {n_pts} points3D"
        missing += " and no points3D"
    else:
        missing += " and no points3D"
    if len(paths) < 2:
        return None, f"{missing}, and one training image cannot be triangulated"
    return "triangulate", f"{missing}: triangulated from the {len(paths)} training poses"


def resolve_source(train, landmarks: str, log=print, *, need_map: bool = False) -> tuple:
    """``(source, metadata)`` of a training command: 'none' stays 'none'; otherwise the
    source :func:`choose_source` takes, logged in one line with its reason and returned
    with the file's ``landmark_source`` metadata, its camera checked before any
    extraction (:func:`landmark_camera`).  'auto' without a usable source (no images, no
    camera, a camera without a focal length) gives ``('none', {})`` and says so in one
    line: training proceeds without a map, unless ``need_map`` (``--map-budget`` was
    given), which makes it a ValueError naming the reason.  A named source whose camera
    is unusable raises ValueError."""
    if landmarks == "none":
        return "none", {}
    chosen, reason = choose_source(train, landmarks)
    if chosen is not None:
        try:
            landmark_camera(train)
        except ValueError as e:
            if landmarks != "auto":
                raise
            chosen, reason = None, str(e)
    if chosen is None:
        if need_map:
            raise ValueError(f"--map-budget needs a landmark map, and {getattr(train, 'name', 'the dataset')} has "
                             f"no landmark source: {reason}")
        log(f"landmarks: none ({reason}); training without a map")
        return "none", {}
    log(f"landmarks: {chosen} ({reason})")
    return chosen, {"landmark_source": {"source": chosen, "reason": reason}}


def dataset_sources(train, source: str = "auto") -> tuple:
    """(source, kwargs) that :func:`landmark_pool` needs for a dataset: the depth files,
    the SfM tracks or nothing; 'auto' resolved by :func:`choose_source` (ValueError
    naming the dataset and the reason when it finds none)."""
    from sasse.datasets.sevenscenes import depth_path

    chosen, reason = choose_source(train, source)
    if chosen is None:
        raise ValueError(f"{getattr(train, 'name', 'dataset')}: no landmark source: {reason}")
    source = chosen
    landmark_camera(train)
    depths = [depth_path(p) for p in train.image_paths]
    have_depth = all(d is not None for d in depths)
    if source == "depth" and not have_depth:
        raise ValueError(f"{train.name}: --landmarks depth needs a frame-XXXXXX.depth.png beside every "
                         f"training image; {sum(d is None for d in depths)} are missing")
    if source == "depth":
        return source, {"depths": depths}
    if source == "sfm":
        from sasse.landmarks.sfm import tracks_for_dataset

        return source, {"sfm": tracks_for_dataset(train)}
    return source, {}
