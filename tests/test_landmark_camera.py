"""The landmark builders take their camera from the camera table: K of a validated
camera, triangulation from keypoints undistorted by it and depth back-projection along
their undistorted rays (a COLMAP SIMPLE_RADIAL or OPENCV camera, as COLMAP estimates by
default), against known 3-D points; the model file stores that whole camera (CAMK
version 2, hand-built bytes, offsets from the layout), and version 1 still reads."""
import math
import struct

import numpy as np
import pytest

import sasse
from sasse import _core
from sasse._core import camera as cam
from sasse.datasets.camera import camera_intrinsics
from sasse.landmarks.build import intrinsics_matrix, landmark_pool, landmarks_from_triangulation, undistorted
from sasse.pose import rotmat_to_quat


def _views(camera, rng, n_points=250, n_frames=10, noise=0.2):
    """Known points seen by a camera moving along x, looking along world +y; keypoints
    projected through the camera's distortion (sasse's Camera.project, which
    tests/test_camera.py checks against cv2.projectPoints)."""
    X = rng.uniform([-1, 3, -1], [1, 4, 1], size=(n_points, 3))
    D = rng.normal(size=(n_points, 32)).astype(np.float32)
    R_wc = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])    # camera x = world x, z = world y, y = -world z
    poses, feats = [], []
    for f in range(n_frames):
        C = np.array([-0.6 + 0.1 * f, 0.0, 0.05 * np.sin(f)])
        poses.append(np.r_[rotmat_to_quat(R_wc), C])
        uv = camera.project((X - C) @ R_wc)                   # X_cam = R_wc^T (X - C)
        vis = np.isfinite(uv).all(1) & (uv[:, 0] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] >= 0) \
            & (uv[:, 1] < camera.height)
        idx = rng.permutation(np.flatnonzero(vis))
        feats.append((uv[idx] + noise * rng.normal(size=(len(idx), 2)),
                      D[idx] + 0.02 * rng.normal(size=(len(idx), 32)).astype(np.float32)))
    return X, np.array(poses), feats


@pytest.mark.parametrize("model, params", [("SIMPLE_RADIAL", [500.0, 320.0, 240.0, -0.12]),
                                           ("OPENCV", [480.0, 520.0, 322.0, 241.0, -0.1, 0.02, 0.002, -0.001])])
def test_triangulation_undistorts_the_keypoints_of_a_distorted_camera(model, params):
    camera = cam.Camera(model, 640, 480, params)
    X, poses, feats = _views(camera, np.random.default_rng(4))
    intr = camera_intrinsics(camera)
    np.testing.assert_array_equal(intrinsics_matrix(intr), camera.K)
    seqs = np.zeros(len(poses))
    P, _, F = landmarks_from_triangulation(undistorted(feats, camera), poses, seqs, camera.K, offsets=(1, 2),
                                           min_parallax_deg=1.0)
    err = np.min(np.linalg.norm(P[:, None] - X[None], axis=2), axis=1)
    assert len(P) > 0.7 * len(X) and np.median(err) < 0.005 and err.max() < 0.05
    # the same keypoints read as pinhole ones: consistent enough to pass the 1.5 px
    # reprojection gate, but the points are several centimetres off
    P0 = landmarks_from_triangulation(feats, poses, seqs, camera.K, offsets=(1, 2), min_parallax_deg=1.0)[0]
    err0 = np.min(np.linalg.norm(P0[:, None] - X[None], axis=2), axis=1)
    assert np.median(err0) > 5 * np.median(err)
    # landmark_pool (what build_map and sasse train run) undistorts by the intrinsics' camera
    pinhole = {**intr, "model": "PINHOLE", "params": [intr["fx"], intr["fy"], intr["cx"], intr["cy"]]}
    for intrinsics, bound in ((intr, (0, 0.015)), (pinhole, (0.025, np.inf))):
        pool = landmark_pool(feats, poses, seqs, intrinsics, source="triangulate")[0]
        med = np.median(np.min(np.linalg.norm(pool[:, None] - X[None], axis=2), axis=1))
        assert len(pool) > 0.5 * len(X) and bound[0] < med < bound[1], (intrinsics["model"], med)


def test_undistorted_drops_keypoints_beyond_the_fold_and_keeps_a_pinhole_camera_as_is():
    strong = cam.Camera("SIMPLE_RADIAL", 640, 480, [100.0, 320.0, 240.0, -0.5])
    kp = np.array([[320 + 100 * 0.6, 240.0], [320 + 100 * 0.3, 240.0]])
    (u, d), = undistorted([(kp, np.arange(2))], strong)
    assert d.tolist() == [1] and u.shape == (1, 2)
    pin = cam.Camera("PINHOLE", 640, 480, [500.0, 500.0, 320.0, 240.0])
    feats = [(kp, np.arange(2))]
    assert undistorted(feats, pin) is feats
    with pytest.raises(ValueError, match=r"intrinsics: no camera model with a focal length \(model UNKNOWN_CAMERA\)"):
        intrinsics_matrix({"model": "UNKNOWN_CAMERA", "width": 16, "height": 12, "params": []})
    with pytest.raises(ValueError, match="intrinsics: PINHOLE focal length fx must be > 0, got -5"):
        intrinsics_matrix({"fx": -5.0, "fy": 5.0, "cx": 8.0, "cy": 6.0, "width": 16, "height": 12})


# ------------------------------------------------------------------ depth back-projection
def test_depth_back_projection_undistorts_the_rays_of_a_distorted_camera():
    """Points on a fronto-parallel wall (constant camera depth 3.5 m): the depth is read
    where the distorted keypoint lies and the ray goes through its undistorted pixel, so
    every point lands on the wall where it was; read as pinhole rays they do not."""
    from sasse.landmarks.build import landmarks_from_depth

    camera = cam.Camera("OPENCV", 640, 480, [500.0, 510.0, 321.0, 238.0, -0.25, 0.05, 0.001, -0.002])
    rng = np.random.default_rng(7)
    R_wc = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])           # looking along world +y
    C = np.array([0.2, 0.0, 0.1])
    X = np.column_stack([rng.uniform(-2.0, 2.4, 400), np.full(400, 3.5), rng.uniform(-1.6, 1.8, 400)])
    uv = camera.project((X - C) @ R_wc)
    keep = np.isfinite(uv).all(1) & (uv[:, 0] > 2) & (uv[:, 0] < 637) & (uv[:, 1] > 2) & (uv[:, 1] < 477)
    X, uv = X[keep], uv[keep]
    depth = np.full((480, 640), 3.5, np.float32)
    pose = np.r_[rotmat_to_quat(R_wc), C][None]
    feats = [(uv, np.arange(len(uv), dtype=np.float32)[:, None])]
    P, D, _ = landmarks_from_depth(feats, [depth], pose, camera.K, camera=camera)
    truth = X[D[:, 0].astype(int)]
    assert len(P) == len(X) and np.abs(P - truth).max() < 1e-9
    P0, D0, _ = landmarks_from_depth(feats, [depth], pose, camera.K)         # the pinhole approximation
    err0 = np.linalg.norm(P0 - X[D0[:, 0].astype(int)], axis=1)
    assert np.median(err0) > 0.03                                        # 7 cm here
    # landmark_pool, what build_map runs, takes the whole camera from the intrinsics
    pool = landmark_pool(feats, pose, np.zeros(1), camera_intrinsics(camera), source="depth", depths=[depth],
                         voxel=1e-6)          # no two points merged
    assert np.abs(pool[0] - X[pool[1][:, 0].astype(int)]).max() < 1e-9


# ------------------------------------------------------------------ CAMK: the stored camera
from test_section_table import bodies, est, lmks, lmpq, loads, plain, with_sections  # noqa: E402,F401

OPENCV = [525.0, 520.0, 319.5, 239.5, -0.25, 0.05, 0.001, -0.002]


def camk2(model_id=4, w=640, h=480, params=OPENCV, count=None, version=2):
    """A version-2 CAMK body as docs/model-format.md lays it out."""
    return struct.pack("<5I", version, model_id, w, h, len(params) if count is None else count) \
        + struct.pack(f"<{len(params)}d", *params)


def _with_map(plain, cam_body):
    return with_sections(plain, [(b"CAMK", cam_body), (b"LMPQ", lmpq()), (b"LMKS", lmks())])


def test_camk_version_2_stores_the_whole_camera(plain):
    from sasse.landmarks import LandmarkMapData

    m = loads(_with_map(plain, camk2()))
    want = cam.Camera("OPENCV", 640, 480, OPENCV)
    d = _core.landmark_sections(m)
    assert d["camera"] == want.to_string() and d["camera_version"] == 2
    assert (d["fx"], d["fy"], d["cx"], d["cy"], d["width"], d["height"]) == (525.0, 520.0, 319.5, 239.5, 640, 480)
    core = _core.landmarks.from_model(m)                      # the C++ user's StoredLandmarkMap
    assert core["camera"].model == "OPENCV" and core["camera"].params == OPENCV
    np.testing.assert_array_equal(core["K"], [525.0, 520.0, 319.5, 239.5])
    back = LandmarkMapData.from_model(m)
    assert back.camera.to_string() == want.to_string() and back.camera.has_distortion
    np.testing.assert_array_equal(back.K, want.K)
    # every supported model, with its own parameter count
    for row, params in zip(cam.models(), ([500.0, 320, 240], [500.0, 510, 320, 240], [500.0, 320, 240, 0.1],
                                          [500.0, 320, 240, 0.1, -0.01], OPENCV)):
        got = _core.landmark_sections(loads(_with_map(plain, camk2(row["id"], params=params))))["camera"]
        assert got == cam.Camera(row["name"], 640, 480, params).to_string()


def test_camk_version_1_still_reads_as_pinhole(plain):
    m = loads(_with_map(plain, struct.pack("<IIdddd", 640, 480, 525.0, 520.0, 319.5, 239.5)))
    d = _core.landmark_sections(m)
    assert d["camera"] == "PINHOLE 640 480 525 520 319.5 239.5" and d["camera_version"] == 1
    assert not _core.landmarks.from_model(m)["camera"].has_distortion


def test_the_writer_writes_version_2_with_the_dataset_camera(plain):
    from sasse.landmarks import LandmarkMapData
    from sasse.landmarks.pq import encode_pq, train_pq

    rng = np.random.default_rng(5)
    P, Dsc = rng.uniform(-3, 3, size=(50, 3)), rng.normal(size=(50, 16)).astype(np.float32)
    C = train_pq(Dsc, 4, 4)
    camera = cam.Camera("OPENCV", 640, 480, OPENCV)
    for given in (camera, camera.to_string(), camera_intrinsics(camera)):
        data = LandmarkMapData.from_arrays(P, encode_pq(C, Dsc), C, given)
        body = {t: b for t, b, _ in data.sections()}[b"CAMK"]
        assert struct.unpack("<5I", body[:20]) == (2, 4, 640, 480, 8)          # read with struct, not the reader
        assert struct.unpack("<8d", body[20:]) == tuple(OPENCV) and len(body) == 84
        back = LandmarkMapData.from_model(loads(with_sections(plain, [(t, b) for t, b, _ in data.sections()])))
        assert back.camera.to_string() == camera.to_string() and back.intrinsics == data.intrinsics
    with pytest.raises(ValueError, match=r"landmark map camera: OPENCV principal point cx = 700 lies outside the "
                                         r"640 x 480 image"):
        LandmarkMapData.from_arrays(P, encode_pq(C, Dsc), C, "OPENCV 640 480 525 525 700 240 0 0 0 0")
    with pytest.raises(TypeError, match="must be a Camera, a camera string or an intrinsics dict, got ndarray"):
        LandmarkMapData.from_arrays(P, encode_pq(C, Dsc), C, np.eye(3))


# (body offset, camk body, message after "'CAMK' section: "); offsets found from the layout
@pytest.mark.parametrize("at, body, msg", [
    (0, camk2(version=3), r"version: expected 2 <= version <= 2, found 3"),
    (4, camk2(model_id=17, params=OPENCV), r"camera model: camera model EQUIRECTANGULAR \(COLMAP id 17\) is not "
                                           r"supported; supported: SIMPLE_PINHOLE, PINHOLE"),
    (4, camk2(model_id=99), r"camera model: camera model id 99 is not a COLMAP camera model"),
    (4, camk2(model_id=2 ** 32 - 1), r"camera model: id 4294967295 is not a COLMAP camera model"),
    (8, camk2(w=0), r"width: expected 1 <= width <= 1048575, found 0"),
    (12, camk2(h=2 ** 20), r"height: expected 1 <= height <= 1048575, found 1048576"),
    (16, camk2(params=OPENCV[:7]), r"num_params: expected 8 \(OPENCV: fx, fy, cx, cy, k1, k2, p1, p2\), found 7"),
    (20, camk2(params=[-1.0] + OPENCV[1:]), r"camera fx: OPENCV focal length fx must be > 0, got -1"),
    (28, camk2(params=OPENCV[:1] + [1e9] + OPENCV[2:]), r"camera fy: OPENCV focal length fy = 1e\+09 is not plausible"),
    (36, camk2(params=OPENCV[:2] + [700.0] + OPENCV[3:]), r"camera cx: OPENCV principal point cx = 700 lies outside "
                                                          r"the 640 x 480 image: expected 0 to 640 pixels"),
    (44, camk2(params=OPENCV[:3] + [-3.0] + OPENCV[4:]), r"camera cy: OPENCV principal point cy = -3 lies outside"),
    (52, camk2(params=OPENCV[:4] + [math.nan] + OPENCV[5:]), r"camera k1: OPENCV parameter k1 must be finite, got nan"),
    (76, camk2(params=OPENCV[:7] + [math.inf]), r"camera p2: OPENCV parameter p2 must be finite, got inf"),
    (44, camk2(model_id=2, params=[500.0, 320, 240, math.inf]), r"camera k: SIMPLE_RADIAL parameter k must be "
                                                                r"finite"),
    (24, struct.pack("<IIdddd", 640, 480, 525.0, 525.0, 641.0, 239.5), r"camera cx: PINHOLE principal point cx = "
                                                                       r"641 lies outside the 640 x 480 image"),
    (8, struct.pack("<IIdddd", 640, 480, 1e7, 525.0, 319.5, 239.5), r"camera fx: PINHOLE focal length fx = 1e\+07 "
                                                                    r"is not plausible"),
], ids=["version", "unsupported-model", "unknown-model", "huge-model-id", "width", "height", "num-params", "fx",
        "fy", "cx", "cy", "k1", "p2", "simple-radial-k", "v1-cx", "v1-fx"])
def test_a_camk_camera_that_does_not_validate_is_a_format_error_naming_the_field(plain, at, body, msg):
    data = _with_map(plain, body)
    where = bodies(data)[b"CAMK"] + at
    with pytest.raises(sasse.FormatError, match=rf"^t: byte {where}: 'CAMK' section: {msg}") as e:
        loads(data)
    assert e.value.offset == where


def test_a_camk_of_the_wrong_length_is_refused_at_its_length_field(plain):
    for body, expected in ((camk2()[:-8], r"expected 20 \+ 8 num_params = 84 bytes, found 76"),
                           (camk2()[:12], r"expected 40 bytes \(version 1\) or 20 \+ 8 p bytes \(version 2\), found 12"),
                           (camk2() + b"\0" * 8, r"expected 20 \+ 8 num_params = 84 bytes, found 92")):
        data = _with_map(plain, body)
        with pytest.raises(sasse.FormatError, match=rf"byte {bodies(data)[b'CAMK'] - 8}: 'CAMK' section length: "
                                                    + expected):
            loads(data)


# ------------------------------------------------------------------ a distorted dataset, end to end
def _plane_distance(P, room):
    """Distance (metres) of each point to the nearest face of the room that it lies over."""
    best = np.full(len(P), np.inf)
    for pl in room.planes:
        n = np.cross(pl.U, pl.V)
        A = np.column_stack([pl.U, pl.V, n / np.linalg.norm(n)])
        uvw = np.linalg.solve(A, (P - pl.origin).T).T
        inside = (uvw[:, 0] > -0.01) & (uvw[:, 0] < 1.01) & (uvw[:, 1] > -0.01) & (uvw[:, 1] < 1.01)
        best = np.where(inside, np.minimum(best, np.abs(uvw[:, 2])), best)
    return best


@pytest.mark.slow
def test_a_dataset_of_a_distorted_camera_builds_a_map_on_the_true_surfaces(tmp_path):
    """The built-in room rendered through an OPENCV camera (k1 = -0.25) with its depth:
    the depth map of the dataset (``build_for_dataset``, what ``sasse train --landmarks``
    runs) has its landmarks on the room's true faces, and the model file stores that
    whole camera; built as if the camera were its pinhole part, they are centimetres off."""
    from sasse import Localizer
    from sasse.datasets import load_7scenes
    from sasse.datasets.render import make_room, render_dataset
    from sasse.estimator import SASSE
    from sasse.landmarks.build import build_for_dataset

    line = "OPENCV 320 240 262.5 262.5 159.5 119.5 -0.25 0.05 0 0"
    out = render_dataset(tmp_path / "s", n_sequences=2, frames_per_sequence=10, seed=0, camera=line, depth=True)
    train = load_7scenes(out).split("train")
    assert train.intrinsics["model"] == "OPENCV"
    kw = dict(n_landmarks=400, pq_m=8, pq_bits=4, max_features=400, log=lambda *a: None)
    data, _ = build_for_dataset(train, "depth", **kw)
    room = make_room(seed=0)
    d = _plane_distance(data.positions, room)
    assert len(data) > 200 and np.median(d) < 0.004 and np.mean(d < 0.02) > 0.95, (np.median(d), np.mean(d < 0.02))
    # the file keeps the dataset's camera, read back by the C++ reader
    loc = Localizer(SASSE(r=2, n_clusters=1, random_state=0).fit(np.random.default_rng(0).normal(size=(30, 8)),
                                                                  train.poses[:30].repeat(3, 0)[:30]))
    loc.set_landmarks(data)
    path = loc.save(tmp_path / "m.sasse")
    want = cam.Camera.parse(line).to_string()
    assert Localizer.load(path).landmarks.camera.to_string() == want
    # the query path's mapping camera, from C++ alone and through Python's parts
    assert _core.Localizer.load(str(path)).mapping_camera.to_string() == want
    assert sasse.load(path)._query_core().mapping_camera.to_string() == want
    # the same frames read through the pinhole part only
    train.intrinsics = {k: train.intrinsics[k] for k in ("fx", "fy", "cx", "cy", "width", "height")}
    flat, _ = build_for_dataset(train, "depth", **kw)
    d0 = _plane_distance(flat.positions, room)
    assert np.median(np.where(np.isfinite(d0), d0, 1.0)) > 3 * np.median(d)
