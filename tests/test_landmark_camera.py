"""The landmark builders take their camera from the camera table: K of a validated
camera, and triangulation from keypoints undistorted by it (a COLMAP SIMPLE_RADIAL or
OPENCV camera, as COLMAP estimates by default), against known 3-D points."""
import numpy as np
import pytest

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
