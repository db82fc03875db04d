"""Pose conventions, conversions and errors.

A pose is ``[qw, qx, qy, qz, tx, ty, tz]``: the unit quaternion of the
camera-to-world rotation and the camera centre in world coordinates (metres).
The canonical sign is ``qw >= 0`` (``q`` and ``-q`` are the same rotation and
must not give different labels); when ``qw == 0`` exactly, the first non-zero
component of ``(qx, qy, qz)`` is made positive.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "QUAT_NORM_TOL",
    "as_poses",
    "canonicalize",
    "matrix_to_pose",
    "pose_to_matrix",
    "poses_from_matrices",
    "quat_to_rotmat",
    "rotmat_to_quat",
    "rotation_error_deg",
    "translation_error",
    "mean_rotation",
    "nearest_rotation",
]

#: Quaternions whose norm is within this of 1 are renormalized; others are rejected
#: (a norm far from 1 means the column order or the data is wrong, not rounding).
QUAT_NORM_TOL = 1e-3
#: Tolerance of ``R^T R = I`` and ``det R = 1`` for rotation matrices given as input.
#: Real data is not exactly orthonormal: 7-Scenes' KinectFusion poses deviate by up to
#: 1.5e-4 (det 0.9998) in the shipped fixture.  Matrices within the tolerance are
#: projected onto the nearest rotation (SVD); a scaled matrix or a reflection is
#: rejected.
ROTATION_TOL = 1e-2


def canonicalize(q: np.ndarray) -> np.ndarray:
    """Return quaternions ``(..., 4)`` with the canonical sign (``qw >= 0``)."""
    q = np.array(q, dtype=np.float64, copy=True)
    flip = q[..., 0] < 0
    zero_w = q[..., 0] == 0
    if np.any(zero_w):
        v = q[..., 1:]
        first = np.take_along_axis(v, np.argmax(v != 0, axis=-1)[..., None], axis=-1)[..., 0]
        flip |= zero_w & (first < 0)
    q[flip] *= -1.0
    return q


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` ``[w, x, y, z]`` to rotation matrices ``(..., 3, 3)``."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def rotmat_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` to canonical unit quaternions ``(..., 4)``.

    Shepperd's method: the largest of ``4w^2, 4x^2, 4y^2, 4z^2`` (read off the
    diagonal) is taken as pivot, so no division by a small number happens.
    """
    R = np.asarray(R, dtype=np.float64)
    m = R.reshape(-1, 3, 3)
    m00, m11, m22 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    tr = m00 + m11 + m22
    piv = np.argmax(np.stack([tr, m00, m11, m22], axis=1), axis=1)
    s = 2.0 * np.sqrt(np.maximum(np.stack(
        [1 + tr, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22],
        axis=1)[np.arange(m.shape[0]), piv], 1e-300))
    a21_12, a02_20, a10_01 = m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]
    a01p, a02p, a12p = m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1]
    cand = np.stack([
        np.stack([0.25 * s, a21_12 / s, a02_20 / s, a10_01 / s], axis=1),
        np.stack([a21_12 / s, 0.25 * s, a01p / s, a02p / s], axis=1),
        np.stack([a02_20 / s, a01p / s, 0.25 * s, a12p / s], axis=1),
        np.stack([a10_01 / s, a02p / s, a12p / s, 0.25 * s], axis=1),
    ], axis=1)
    q = cand[np.arange(m.shape[0]), piv]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return canonicalize(q).reshape(R.shape[:-2] + (4,))


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The rotations nearest (Frobenius) to matrices ``(..., 3, 3)`` with positive determinant."""
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=np.float64))
    D = np.ones(U.shape[:-1])
    D[..., -1] = np.sign(np.linalg.det(U @ Vt))
    return (U * D[..., None, :]) @ Vt


def _check_rotations(R: np.ndarray, name: str) -> None:
    err = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    bad = np.flatnonzero((err > ROTATION_TOL) | (np.abs(det - 1.0) > ROTATION_TOL))
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"{name}[{i}] is not a rotation: max |R^T R - I| = {err[i]:.3g}, "
            f"det = {det[i]:.6g} (tolerance {ROTATION_TOL:g}); {bad.size} such matrices")


def matrix_to_pose(T: np.ndarray, *, name: str = "T") -> np.ndarray:
    """Camera-to-world matrices ``(n, 4, 4)`` (or ``(4, 4)``) to poses ``(n, 7)`` (or ``(7,)``).

    The rotation block is checked to be a rotation (tolerance ``ROTATION_TOL``) and
    the last row to be ``[0, 0, 0, 1]``; the pose takes the block's quaternion and the
    last column as the camera centre.
    """
    T = np.asarray(T, dtype=np.float64)
    single = T.ndim == 2
    T3 = T[None] if single else T
    if T3.ndim != 3 or T3.shape[1:] != (4, 4):
        raise ValueError(f"{name} must have shape (n, 4, 4) or (4, 4), got {T.shape}")
    if not np.all(np.isfinite(T3)):
        raise ValueError(f"{name} must be finite (found NaN or Inf)")
    last = np.abs(T3[:, 3, :] - np.array([0, 0, 0, 1.0])).max(axis=1)
    bad = np.flatnonzero(last > ROTATION_TOL)
    if bad.size:
        raise ValueError(f"{name}[{int(bad[0])}] last row must be [0, 0, 0, 1], "
                         f"got {T3[bad[0], 3].tolist()}")
    _check_rotations(T3[:, :3, :3], name)
    P = np.concatenate([rotmat_to_quat(nearest_rotation(T3[:, :3, :3])), T3[:, :3, 3]], axis=1)
    return P[0] if single else P


#: Documented helper name used by the estimator docs: ``SASSE().fit(X, poses_from_matrices(T))``.
poses_from_matrices = matrix_to_pose


def pose_to_matrix(P: np.ndarray) -> np.ndarray:
    """Poses ``(n, 7)`` (or ``(7,)``) to camera-to-world matrices ``(n, 4, 4)`` (or ``(4, 4)``)."""
    P = np.asarray(P, dtype=np.float64)
    single = P.ndim == 1
    P2 = P[None] if single else P
    if P2.ndim != 2 or P2.shape[1] != 7:
        raise ValueError(f"poses must have shape (n, 7) or (7,), got {P.shape}")
    q = P2[:, :4] / np.linalg.norm(P2[:, :4], axis=1, keepdims=True)
    T = np.zeros((P2.shape[0], 4, 4))
    T[:, :3, :3] = quat_to_rotmat(q)
    T[:, :3, 3] = P2[:, 4:]
    T[:, 3, 3] = 1.0
    return T[0] if single else T


def as_poses(poses, *, name: str = "poses") -> np.ndarray:
    """Validate poses given as ``(n, 7)`` or camera-to-world ``(n, 4, 4)``.

    Returns canonical ``(n, 7)`` float64 poses with unit quaternions.  Quaternions are
    renormalized when their norm is within ``QUAT_NORM_TOL`` of 1 and rejected with a
    ValueError naming the row otherwise.  NaN/Inf are rejected.
    """
    P = np.asarray(poses)
    if P.dtype == object or not np.issubdtype(P.dtype, np.number):
        raise ValueError(f"{name} must be numeric, got dtype {P.dtype}")
    P = P.astype(np.float64, copy=False)
    if P.ndim == 3 and P.shape[1:] == (4, 4):
        return matrix_to_pose(P, name=name)
    if P.ndim != 2 or P.shape[1] != 7:
        raise ValueError(
            f"{name} must have shape (n, 7) [qw qx qy qz tx ty tz] or (n, 4, 4) "
            f"camera-to-world matrices, got {P.shape}")
    if not np.all(np.isfinite(P)):
        row = int(np.flatnonzero(~np.all(np.isfinite(P), axis=1))[0])
        raise ValueError(f"{name} must be finite: row {row} holds NaN or Inf")
    norm = np.linalg.norm(P[:, :4], axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > QUAT_NORM_TOL)
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"{name}[{i}] quaternion has norm {norm[i]:.6g}; quaternions must be unit "
            f"(|norm - 1| <= {QUAT_NORM_TOL:g}; {bad.size} rows fail). Is the order "
            "[qw qx qy qz tx ty tz]?")
    out = P.copy()
    out[:, :4] = canonicalize(P[:, :4] / norm[:, None])
    return out


def rotation_error_deg(q_pred: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    """Angle of the relative rotation, ``2 acos(|<q1, q2>|)`` in degrees, for ``(..., 4)`` quaternions.

    Evaluated as ``4 atan2(||q1 - s q2||, ||q1 + s q2||)`` with ``s = sign(<q1, q2>)``,
    which is the same angle but keeps full precision for small errors, where acos
    near 1 loses half the digits.
    """
    q1 = np.asarray(q_pred, dtype=np.float64)
    q2 = np.asarray(q_true, dtype=np.float64)
    q1 = q1 / np.linalg.norm(q1, axis=-1, keepdims=True)
    q2 = q2 / np.linalg.norm(q2, axis=-1, keepdims=True)
    s = np.where(np.sum(q1 * q2, axis=-1) < 0, -1.0, 1.0)[..., None]
    a = np.linalg.norm(q1 - s * q2, axis=-1)
    b = np.linalg.norm(q1 + s * q2, axis=-1)
    return np.degrees(4.0 * np.arctan2(a, b))


def translation_error(t_pred: np.ndarray, t_true: np.ndarray) -> np.ndarray:
    """Euclidean distance between camera centres ``(..., 3)``, in the poses' unit (metres)."""
    return np.linalg.norm(np.asarray(t_pred, float) - np.asarray(t_true, float), axis=-1)


def mean_rotation(q: np.ndarray, weights=None) -> np.ndarray:
    """Chordal L2 mean of unit quaternions ``(n, 4)``: the top eigenvector of
    ``sum w_i q_i q_i^T`` (``weights`` >= 0, default all 1), canonical."""
    q = np.asarray(q, dtype=np.float64)
    if weights is not None:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != q.shape[:1] or not np.isfinite(w).all() or (w < 0).any() or w.sum() <= 0:
            raise ValueError(f"weights must be {q.shape[0]} finite non-negative values, not all zero")
        q = q * np.sqrt(w)[:, None]
    w, v = np.linalg.eigh(q.T @ q)
    m = v[:, np.argmax(w)]
    return canonicalize(m / np.linalg.norm(m))
