"""Export a rendered 7-Scenes-layout scene as a COLMAP model or a kapture dataset.

    python bench/export_scene.py SCENE OUT --format colmap [--no-points] [--text]
    python bench/export_scene.py SCENE OUT --format kapture

``colmap``: a COLMAP workspace written by pycolmap (``pycolmap.Reconstruction``):
``OUT/images/`` (hard links of the colour images, names ``seq-XX/frame-XXXXXX.color.png``),
``OUT/sparse/0/`` (cameras, images, points3D; binary, or text with ``--text``; pycolmap
also writes its rigs and frames) and ``OUT/test_list.txt``, the test split as an hloc
query list (``name PINHOLE W H fx fy cx cy``).  Every image is registered with its pose
(COLMAP's world-to-camera).  The 3-D points are what a user's SfM of the training
images gives, made without matching: SIFT keypoints of every training frame (OpenCV,
COLMAP's default peak threshold) back-projected with the rendered depth and merged into
tracks by their 3-D position (a voxel grid), each observation a detected keypoint, one
per image and track (the nearest to the track's mean), tracks of two images or more;
the point is the mean of its observations.  Test images are registered without
keypoints (their SfM would not use them).  ``--no-points`` writes an empty points3D (sasse's ``auto`` then triangulates).

``kapture``: kapture-localization's layout written by the kapture package
(``kapture.io.csv.kapture_to_dir``, records linked by ``kapture.io.records``):
``OUT/mapping/`` (the training sequences) and ``OUT/query/`` (the test sequences), each
with one PINHOLE camera ``cam0``, a world-to-camera trajectory and the colour images
under ``sensors/records_data/seq-XX/`` (symbolic links, kapture's default transfer), and
timestamps in sequence and frame order, as kapture's own 7-Scenes importer numbers them.

Intrinsics are the scene's (``intrinsics.txt``, sasse's convention: the centre of the
top-left pixel at (0, 0)), written unchanged; keypoints are OpenCV's, written unchanged.
A model made by COLMAP itself measures both from the pixel corner (+0.5 px); this
export does so only with ``--colmap-pixels``, so that by default its files differ from
the source in format only (sasse's loaders read cameras and keypoints as written).
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

#: SIFT of the SfM points: OpenCV's contrast threshold for COLMAP's default peak
#: threshold (0.02 / 3 layers per octave = OpenCV's contrastThreshold / nOctaveLayers).
SIFT_CONTRAST = 0.02
SIFT_FEATURES = 2000
#: Voxel (metres) within which back-projected keypoints form one track.
TRACK_VOXEL = 0.02


def _c2w(pose):
    from sasse.pose import quat_to_rotmat

    return quat_to_rotmat(pose[:4]), np.asarray(pose[4:], float)


def _pinhole(ds):
    i = ds.intrinsics
    return np.array([[i["fx"], 0, i["cx"]], [0, i["fy"], i["cy"]], [0, 0, 1.0]]), int(i["width"]), int(i["height"])


def _name(p: Path) -> str:
    return f"{p.parent.name}/{p.name}"


def detect(paths, max_features: int = SIFT_FEATURES):
    """Per image ``(keypoints (n, 2) float64 px, colours (n, 3) uint8)`` of OpenCV SIFT."""
    import cv2

    sift = cv2.SIFT_create(nfeatures=max_features, contrastThreshold=SIFT_CONTRAST)
    out = []
    for p in paths:
        bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
        kps = sift.detect(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), None)
        uv = np.array([k.pt for k in kps], float).reshape(-1, 2)
        ij = np.clip(np.round(uv).astype(int), 0, [bgr.shape[1] - 1, bgr.shape[0] - 1])
        out.append((uv, bgr[ij[:, 1], ij[:, 0], ::-1].copy()))
    return out


def sfm_points(features, depths, poses, K, *, voxel: float = TRACK_VOXEL, min_views: int = 2):
    """3-D points and tracks from keypoints back-projected with depth, vectorised.

    features: per frame (keypoints (n_f, 2), colours (n_f, 3)); depths: per frame
    (H, W) metres, 0 where none; poses: (F, 7) camera-to-world.  Each keypoint with
    depth gives a world point; points in one ``voxel`` form a candidate track, which
    keeps per frame the observation nearest to the track's mean and is kept with
    ``min_views`` frames or more.  Returns ``xyz (N, 3)``, ``rgb (N, 3) uint8`` and
    ``obs (M, 3)`` int rows ``(point, frame, keypoint index)`` sorted by point."""
    Kinv = np.linalg.inv(K)
    X, F, J, C = [], [], [], []
    for f, ((uv, rgb), z, pose) in enumerate(zip(features, depths, poses)):
        if len(uv) == 0:
            continue
        ij = np.round(uv).astype(int)
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < z.shape[1]) & (ij[:, 1] >= 0) & (ij[:, 1] < z.shape[0])
        j = np.flatnonzero(inside)
        d = z[ij[j, 1], ij[j, 0]]
        j, d = j[d > 0], d[d > 0]
        R, c = _c2w(pose)
        rays = np.column_stack([uv[j], np.ones(len(j))]) @ Kinv.T
        X.append((rays * d[:, None]) @ R.T + c)
        F.append(np.full(len(j), f))
        J.append(j)
        C.append(rgb[j])
    if not X:
        return np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros((0, 3), int)
    X, F, J, C = np.concatenate(X), np.concatenate(F), np.concatenate(J), np.concatenate(C)
    _, g = np.unique(np.floor(X / voxel).astype(np.int64), axis=0, return_inverse=True)
    g = g.ravel()
    n_g = g.max() + 1
    mean = np.stack([np.bincount(g, X[:, k], n_g) for k in range(3)], 1) / np.bincount(g, minlength=n_g)[:, None]
    dist = np.linalg.norm(X - mean[g], axis=1)
    order = np.lexsort((dist, F, g))                       # by track, frame, then nearest first
    first = np.r_[True, (np.diff(g[order]) != 0) | (np.diff(F[order]) != 0)]
    keep = order[first]                                    # one observation per (track, frame)
    views = np.bincount(g[keep], minlength=n_g)
    keep = keep[views[g[keep]] >= min_views]
    new = np.full(n_g, -1)
    kept_groups = np.unique(g[keep])
    new[kept_groups] = np.arange(len(kept_groups))
    pt = new[g[keep]]
    n = len(kept_groups)
    cnt = np.bincount(pt, minlength=n)[:, None]
    xyz = np.stack([np.bincount(pt, X[keep, k], n) for k in range(3)], 1) / cnt
    rgb = np.round(np.stack([np.bincount(pt, C[keep, k].astype(float), n) for k in range(3)], 1) / cnt)
    obs = np.column_stack([pt, F[keep], J[keep]])
    return xyz, rgb.astype(np.uint8), obs[np.lexsort((obs[:, 1], obs[:, 0]))]


def _read_depth(p: Path) -> np.ndarray:
    """Metres of a 7-Scenes ``.depth.png`` (uint16 mm), 0 where none (0 or 65535)."""
    import cv2

    d = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    return np.where(d == 65535, 0, d).astype(float) / 1000.0


def _link(src: Path, dst: Path):
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def write_colmap(scene, out, *, points: bool = True, binary: bool = True, colmap_pixels: bool = False) -> Path:
    """The COLMAP workspace ``out`` of a 7-Scenes-layout scene (module docstring); returns
    the model folder.  ``points`` needs the scene's depth images.  ``colmap_pixels``:
    principal point and keypoints measured from the corner of the top-left pixel, as
    COLMAP's own files are (+0.5 px each; the scene's are from its centre)."""
    import pycolmap

    from sasse.datasets import load_7scenes
    from sasse.datasets.sevenscenes import depth_path

    ds = load_7scenes(scene)
    K, w, h = _pinhole(ds)
    shift = 0.5 if colmap_pixels else 0.0
    out = Path(out)
    model_dir = out / "sparse" / "0"
    model_dir.mkdir(parents=True)
    for p in ds.image_paths:
        _link(p, out / "images" / _name(p))
    train = np.flatnonzero(ds.splits == "train")
    feats = [(np.zeros((0, 2)), None)] * len(ds)
    obs = np.zeros((0, 3), int)
    if points:
        missing = [ds.image_paths[i] for i in train if depth_path(ds.image_paths[i]) is None]
        if missing:
            raise FileNotFoundError(f"{missing[0]}: no depth image beside it; the SfM points need depth "
                                    "(or export --no-points)")
        for i, f in zip(train, detect([ds.image_paths[i] for i in train])):
            feats[i] = f
        xyz, rgb, obs = sfm_points([feats[i] for i in train], [_read_depth(depth_path(ds.image_paths[i]))
                                                               for i in train], ds.poses[train], K)
        obs[:, 1] = train[obs[:, 1]]                        # training frame -> dataset row
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(pycolmap.Camera(model="PINHOLE", width=w, height=h,
                                                    params=[K[0, 0], K[1, 1], K[0, 2] + shift, K[1, 2] + shift],
                                                    camera_id=1))
    for i, (p, pose) in enumerate(zip(ds.image_paths, ds.poses)):
        R, c = _c2w(pose)
        img = pycolmap.Image(name=_name(p), keypoints=feats[i][0] + shift, camera_id=1, image_id=i + 1)
        rec.add_image_with_trivial_frame(img, pycolmap.Rigid3d(pycolmap.Rotation3d(R.T), -R.T @ c))
    if points:
        starts = np.r_[0, np.flatnonzero(np.diff(obs[:, 0])) + 1, len(obs)]
        for k in range(len(xyz)):
            rows = obs[starts[k]:starts[k + 1]]
            track = pycolmap.Track([pycolmap.TrackElement(int(f) + 1, int(j)) for _, f, j in rows])
            rec.add_point3D(xyz[k], track, rgb[k])
        rec.update_point_3d_errors()
    (rec.write_binary if binary else rec.write_text)(str(model_dir))
    i = ds.intrinsics
    cam = f"PINHOLE {w} {h} {i['fx']:.17g} {i['fy']:.17g} {i['cx'] + shift:.17g} {i['cy'] + shift:.17g}"
    (out / "test_list.txt").write_text("".join(f"{_name(p)} {cam}\n" for p, s in zip(ds.image_paths, ds.splits)
                                               if s == "test"))
    return model_dir


def write_kapture(scene, out) -> Path:
    """``out/mapping`` and ``out/query`` kaptures of a 7-Scenes-layout scene (module
    docstring), written by the kapture package; returns ``out``."""
    import kapture
    import kapture.io.csv as kcsv
    from kapture.io.records import TransferAction, import_record_data_from_dir_auto

    from sasse.datasets import load_7scenes

    ds = load_7scenes(scene)
    K, w, h = _pinhole(ds)
    out = Path(out)
    order = np.lexsort((ds.frames, ds.sequences))
    for part, split in (("mapping", "train"), ("query", "test")):
        rows = [r for r in order if ds.splits[r] == split]
        sensors = kapture.Sensors()
        sensors["cam0"] = kapture.Camera(kapture.CameraType.PINHOLE, [w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
        traj, records = kapture.Trajectories(), kapture.RecordsCamera()
        for ts, r in enumerate(rows):
            R, c = _c2w(ds.poses[r])
            traj[(ts, "cam0")] = kapture.PoseTransform(r=ds.poses[r][:4], t=c).inverse()
            records[(ts, "cam0")] = _name(ds.image_paths[r])
        root = out / part
        root.mkdir(parents=True)
        import_record_data_from_dir_auto(str(Path(scene).resolve()), str(root), [f for _, _, f in kapture.flatten(records)],
                                         TransferAction.link_absolute)
        kcsv.kapture_to_dir(str(root), kapture.Kapture(sensors=sensors, trajectories=traj, records_camera=records))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("scene", help="a 7-Scenes-layout scene (sasse render OUT)")
    ap.add_argument("out", help="the folder to write (must not exist)")
    ap.add_argument("--format", required=True, choices=("colmap", "kapture"))
    ap.add_argument("--no-points", action="store_true", help="colmap: an empty points3D")
    ap.add_argument("--text", action="store_true", help="colmap: text files instead of binary")
    ap.add_argument("--colmap-pixels", action="store_true",
                    help="colmap: principal point and keypoints from the pixel corner (+0.5 px), as COLMAP writes them")
    args = ap.parse_args(argv)
    out = Path(args.out)
    if out.exists():
        ap.error(f"{out} exists")
    t0 = time.perf_counter()
    if args.format == "colmap":
        d = write_colmap(args.scene, out, points=not args.no_points, binary=not args.text,
                         colmap_pixels=args.colmap_pixels)
        import pycolmap

        rec = pycolmap.Reconstruction(str(d))
        print(f"{d}: {rec.num_reg_images()} images, {rec.num_points3D()} points3D, "
              f"mean track length {rec.compute_mean_track_length() if rec.num_points3D() else 0:.2f}, "
              f"{time.perf_counter() - t0:.1f} s")
    else:
        write_kapture(args.scene, out)
        print(f"{out}: mapping/ and query/ kaptures, {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
