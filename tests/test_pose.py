import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sasse import pose


def test_quaternion_matrix_conversions_match_scipy():
    R = Rotation.random(2000, random_state=3)
    q = pose.rotmat_to_quat(R.as_matrix())
    ref = R.as_quat()[:, [3, 0, 1, 2]]   # scalar first (no scalar_first= before scipy 1.14)
    ref[ref[:, 0] < 0] *= -1
    np.testing.assert_allclose(q, ref, atol=1e-12)
    np.testing.assert_allclose(pose.quat_to_rotmat(q), R.as_matrix(), atol=1e-12)


def test_matrix_pose_roundtrip(rng):
    R = Rotation.random(50, random_state=4).as_matrix()
    T = np.tile(np.eye(4), (50, 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = rng.uniform(-5, 5, (50, 3))
    P = pose.matrix_to_pose(T)
    assert P.shape == (50, 7) and np.all(P[:, 0] >= 0)
    np.testing.assert_allclose(pose.pose_to_matrix(P), T, atol=1e-12)
    np.testing.assert_allclose(pose.matrix_to_pose(T[0]), P[0])


def test_canonical_sign():
    q = np.array([[-0.5, 0.5, -0.5, 0.5], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, -1.0]])
    c = pose.canonicalize(q)
    np.testing.assert_array_equal(c, [[0.5, -0.5, 0.5, -0.5], [0, 1, 0, 0], [0, 0, 0, 1]])


def test_as_poses_normalizes_small_deviation_and_canonicalizes():
    P = np.array([[-1.0005, 0, 0, 0, 1, 2, 3]])
    out = pose.as_poses(P)
    np.testing.assert_allclose(out, [[1, 0, 0, 0, 1, 2, 3]])


@pytest.mark.parametrize("P,msg", [
    (np.zeros((3, 6)), r"shape \(n, 7\).*got \(3, 6\)"),
    (np.zeros((3, 3, 3)), r"got \(3, 3, 3\)"),
    (np.array([[1.0, 0, 0, 0, np.nan, 0, 0]]), "row 0 holds NaN"),
    (np.array([[1.0, 0, 0, 0, 0, 0, 0], [2.0, 0, 0, 0, 0, 0, 0]]), r"poses\[1\] quaternion has norm 2"),
    (np.array([[0.0, 0, 0, 0, 0, 0, 0]]), r"norm 0"),
    (np.array([["a"] * 7]), "numeric"),
])
def test_as_poses_rejects_bad_input(P, msg):
    with pytest.raises(ValueError, match=msg):
        pose.as_poses(P)


def test_slightly_non_orthonormal_matrices_are_projected(rng):
    # Like real 7-Scenes poses: |R^T R - I| ~ 1.5e-4, det ~ 0.9998.
    R = Rotation.random(20, random_state=8).as_matrix()
    noisy = R + 1e-4 * rng.standard_normal(R.shape)
    T = np.tile(np.eye(4), (20, 1, 1))
    T[:, :3, :3] = noisy
    P = pose.matrix_to_pose(T)
    assert np.all(pose.rotation_error_deg(P[:, :4], pose.rotmat_to_quat(R)) < 0.05)
    Rn = pose.nearest_rotation(noisy)
    np.testing.assert_allclose(np.einsum("nji,njk->nik", Rn, Rn), np.tile(np.eye(3), (20, 1, 1)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(Rn), 1.0)


def test_matrix_input_validation():
    T = np.tile(np.eye(4), (3, 1, 1))
    T[1, :3, :3] *= 1.1
    with pytest.raises(ValueError, match=r"T\[1\] is not a rotation"):
        pose.matrix_to_pose(T)
    T = np.tile(np.eye(4), (2, 1, 1))
    T[1, 3, 0] = 1.0
    with pytest.raises(ValueError, match=r"T\[1\] last row"):
        pose.matrix_to_pose(T)
    T = np.tile(np.eye(4), (2, 1, 1))
    T[0, :3, :3] = np.diag([1, 1, -1.0])   # a reflection, det = -1
    with pytest.raises(ValueError, match=r"T\[0\] is not a rotation.*det = -1"):
        pose.matrix_to_pose(T)


def test_rotation_error_equals_matrix_angle():
    R1 = Rotation.random(500, random_state=5)
    R2 = Rotation.random(500, random_state=6)
    q1 = pose.rotmat_to_quat(R1.as_matrix())
    q2 = pose.rotmat_to_quat(R2.as_matrix())
    rel = np.einsum("nji,njk->nik", R1.as_matrix(), R2.as_matrix())
    angle = np.degrees(np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    np.testing.assert_allclose(pose.rotation_error_deg(q1, q2), angle, atol=1e-6)
    # the sign of q does not matter; a 90 degree turn is 90 (not 45) degrees
    np.testing.assert_allclose(pose.rotation_error_deg(q1, -q1), 0, atol=1e-12)
    # small angles keep their precision (acos would give ~1e-6 deg of noise here)
    tiny = pose.rotmat_to_quat(Rotation.from_euler("z", 1e-5, degrees=True).as_matrix())
    assert pose.rotation_error_deg(tiny, [1, 0, 0, 0]) == pytest.approx(1e-5, rel=1e-6)
    # and the formula is 2 acos(|<q1, q2>|) (not acos: a factor some peers dropped)
    np.testing.assert_allclose(pose.rotation_error_deg(q1, q2),
                               np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(q1 * q2, 1)), 0, 1))), atol=1e-5)
    q90 = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    assert pose.rotation_error_deg(q90, [1, 0, 0, 0]) == pytest.approx(90.0)


def test_translation_error():
    assert pose.translation_error([0, 0, 0], [3, 4, 0]) == pytest.approx(5.0)


def test_mean_rotation_of_symmetric_spread():
    R0 = Rotation.from_euler("z", 30, degrees=True)
    spread = Rotation.from_euler("x", [[-10], [10]], degrees=True)
    qs = pose.rotmat_to_quat((R0 * spread).as_matrix())
    m = pose.mean_rotation(np.concatenate([qs, -qs]))   # sign flips must not matter
    assert pose.rotation_error_deg(m, pose.rotmat_to_quat(R0.as_matrix())) < 1e-6
