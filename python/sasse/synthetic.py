"""Synthetic descriptor scenes: descriptors that are a smooth nonlinear function of pose.

Used by the tests, the benchmarks and the experiments to see how the method
behaves without images.  Poses are handheld-like: camera centres uniform in one or
several box-shaped rooms, any yaw, small pitch and roll.  A descriptor is a random
Fourier feature map of the pose (an approximation of a Gaussian kernel on
``[t / length_t, vec(R) / length_r]``) plus isotropic noise:

    x = sqrt(2 / d) cos(Omega^T phi(p) + beta) + noise * N(0, I / d)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sasse.pose import quat_to_rotmat, rotmat_to_quat

__all__ = ["SyntheticScene", "make_scene", "sift_like_locals", "textured_canvas", "crop", "write_crops"]


@dataclass
class SyntheticScene:
    X_train: np.ndarray
    poses_train: np.ndarray
    X_test: np.ndarray
    poses_test: np.ndarray
    region_train: np.ndarray
    region_test: np.ndarray


def _euler_to_R(yaw, pitch, roll):
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    Rz = np.zeros(yaw.shape + (3, 3)); Rz[..., 0, 0] = cy; Rz[..., 0, 1] = -sy; Rz[..., 1, 0] = sy; Rz[..., 1, 1] = cy; Rz[..., 2, 2] = 1
    Ry = np.zeros(yaw.shape + (3, 3)); Ry[..., 0, 0] = cp; Ry[..., 0, 2] = sp; Ry[..., 2, 0] = -sp; Ry[..., 2, 2] = cp; Ry[..., 1, 1] = 1
    Rx = np.zeros(yaw.shape + (3, 3)); Rx[..., 1, 1] = cr; Rx[..., 1, 2] = -sr; Rx[..., 2, 1] = sr; Rx[..., 2, 2] = cr; Rx[..., 0, 0] = 1
    return Rz @ Ry @ Rx


def _sample_poses(rng, n, room, n_regions, spacing, yaw_range, tilt):
    region = rng.integers(0, n_regions, size=n)
    offset = np.stack([region * spacing, np.zeros(n), np.zeros(n)], axis=1)
    t = rng.uniform([-room / 2, -room / 2, 1.0], [room / 2, room / 2, 2.0], size=(n, 3)) + offset
    yaw = rng.uniform(-yaw_range / 2, yaw_range / 2, size=n)
    pitch = np.radians(tilt) * rng.standard_normal(n)
    roll = np.radians(tilt) * rng.standard_normal(n)
    R = _euler_to_R(yaw, pitch, roll)
    return np.concatenate([rotmat_to_quat(R), t], axis=1), region


def make_scene(n_train: int, n_test: int, d: int = 256, *, room: float = 4.0,
               n_regions: int = 1, region_spacing: float = 10.0, yaw_range: float = 2 * np.pi,
               tilt_deg: float = 5.0, length_t: float = 1.0, length_r: float = 0.7,
               noise: float = 0.1, seed: int = 0) -> SyntheticScene:
    """Train and test descriptors/poses from one random feature map.

    ``room`` is the side of each room in metres; ``n_regions`` rooms are placed
    ``region_spacing`` metres apart along x.  ``noise`` is relative to the signal's
    per-entry scale.
    """
    rng = np.random.default_rng(seed)
    omega = rng.standard_normal((12, d))
    beta = rng.uniform(0, 2 * np.pi, size=d)

    def feats(P):
        R = quat_to_rotmat(P[:, :4]).reshape(-1, 9)
        phi = np.concatenate([P[:, 4:] / length_t, R / length_r], axis=1)
        x = np.sqrt(2.0 / d) * np.cos(phi @ omega + beta)
        return x + noise * np.sqrt(1.0 / d) * rng.standard_normal(x.shape)

    Ptr, rtr = _sample_poses(rng, n_train, room, n_regions, region_spacing, yaw_range, tilt_deg)
    Pte, rte = _sample_poses(rng, n_test, room, n_regions, region_spacing, yaw_range, tilt_deg)
    return SyntheticScene(feats(Ptr), Ptr, feats(Pte), Pte, rtr, rte)


def sift_like_locals(n: int, seed: int = 0, n_centres: int = 8, dim: int = 128):
    """``(X, C)``: n SIFT-like local descriptors (float32 in [0, 255]) drawn around
    ``n_centres`` random centres ``C`` (uniform in [0, 60)) with noise sigma 15, for VLAD
    and Fisher tests and benchmarks."""
    rng = np.random.default_rng(seed)
    C = (rng.random((n_centres, dim)) * 60).astype(np.float32)
    X = (C[rng.integers(0, n_centres, n)] + rng.normal(0, 15, (n, dim))).clip(0, 255).astype(np.float32)
    return X, C


def textured_canvas(seed: int = 0, h: int = 360, w: int = 480) -> np.ndarray:
    """A textured grayscale picture ``(h, w)`` uint8 drawn with OpenCV: random filled
    rectangles, circles and lines, many corners (images for feature tests; nothing is
    read from disk)."""
    import cv2

    rng = np.random.default_rng(seed)
    img = np.full((h, w), 128, np.uint8)
    for _ in range(260):
        c = int(rng.integers(0, 256))
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        s = int(rng.integers(4, 30))
        kind = rng.integers(0, 3)
        if kind == 0:
            cv2.rectangle(img, (x, y), (x + s, y + int(rng.integers(4, 30))), c, -1)
        elif kind == 1:
            cv2.circle(img, (x, y), s // 2 + 2, c, -1)
        else:
            cv2.line(img, (x, y), (x + int(rng.integers(-40, 40)), y + int(rng.integers(-40, 40))), c, 2)
    return img


def crop(canvas: np.ndarray, x: int, y: int, h: int = 120, w: int = 160) -> np.ndarray:
    """The ``h x w`` window of ``canvas`` at column ``x``, row ``y`` (contiguous)."""
    return np.ascontiguousarray(canvas[y:y + h, x:x + w])


def write_crops(folder, canvas: np.ndarray, n: int = 12, dx: int = 20, dy: int = 10, prefix: str = "im") -> list:
    """Write ``n`` PNG crops of ``canvas``, the i-th at ``(dx i, dy i)``, as
    ``folder/<prefix>NN.png``; returns their paths (str)."""
    import cv2
    from pathlib import Path

    paths = []
    for i in range(n):
        p = Path(folder) / f"{prefix}{i:02d}.png"
        if not cv2.imwrite(str(p), crop(canvas, dx * i, dy * i)):
            raise OSError(f"{p}: cannot write the image")
        paths.append(str(p))
    return paths
