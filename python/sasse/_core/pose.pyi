"""
Absolute pose: Lambda Twist P3P, LO-RANSAC, LM refinement
"""
from __future__ import annotations
import numpy
import numpy.typing
import typing
__all__: list[str] = ['estimate_absolute_pose', 'fit_line_ransac', 'from_pose', 'p3p', 'refine_absolute_pose', 'to_pose']
def estimate_absolute_pose(keypoints: typing.Any, points: typing.Any, K: typing.Any, *, threshold: typing.SupportsFloat | typing.SupportsIndex = 4.0, min_iterations: typing.SupportsInt | typing.SupportsIndex = 20, max_iterations: typing.SupportsInt | typing.SupportsIndex = 10000, confidence: typing.SupportsFloat | typing.SupportsIndex = 0.9999, local_optimization: bool = True, refine_iterations: typing.SupportsInt | typing.SupportsIndex = 30, seed: typing.SupportsInt | typing.SupportsIndex = 0, ordered_sampling: bool = False) -> dict:
    """
    LO-RANSAC around P3P, then LM on the inliers.  keypoints: (n, 2) pixels; points:
    (n, 3) world (metres); K: (3, 3) or (4,) [fx, fy, cx, cy]; threshold in pixels.
    Returns a dict: success, R, t (world-to-camera), pose (7,) [q(R^T), -R^T t],
    inliers (n,) bool, num_inliers, iterations, rms_error (pixels).
    ordered_sampling: PROSAC with its early exit, the rows taken best match first.
    """
def fit_line_ransac(points: typing.Any, *, threshold: typing.SupportsFloat | typing.SupportsIndex, min_iterations: typing.SupportsInt | typing.SupportsIndex = 20, max_iterations: typing.SupportsInt | typing.SupportsIndex = 10000, confidence: typing.SupportsFloat | typing.SupportsIndex = 0.9999, local_optimization: bool = True, seed: typing.SupportsInt | typing.SupportsIndex = 0, samples: typing.Any = None) -> dict:
    """
    Line y = a x + b through points (n, 2) by the LO-RANSAC template (sasse/ransac.hpp)
    with a 2-point solver, residual |y - (a x + b)| < threshold, least squares on the
    inliers for LO and refinement; the second estimator that tests the template.
    samples: None (uniform sampling from seed) or (m, 2) row pairs drawn in order,
    cycling (a second sampler policy).
    Returns a dict: found, line (2,) [a, b] (NaN if not found), inliers (n,) bool, num_inliers, cost (MSAC),
    iterations.
    """
def from_pose(pose: typing.Any) -> tuple[typing.Annotated[numpy.typing.NDArray[numpy.float64], "[3, 3]"], typing.Annotated[numpy.typing.NDArray[numpy.float64], "[3, 1]"]]:
    """
    World-to-camera (R, t) of a library pose (7,).
    """
def p3p(bearings: typing.Any, points: typing.Any) -> list:
    """
    Lambda Twist P3P.  bearings: (3, 3), row k the camera-frame direction of point k;
    points: (3, 3) world points.  Returns a list (<= 4) of (R, t), world-to-camera
    X_cam = R X + t, with every point in front of the camera.
    """
def refine_absolute_pose(keypoints: typing.Any, points: typing.Any, K: typing.Any, R: typing.Any, t: typing.Any, iterations: typing.SupportsInt | typing.SupportsIndex = 30) -> tuple[typing.Annotated[numpy.typing.NDArray[numpy.float64], "[3, 3]"], typing.Annotated[numpy.typing.NDArray[numpy.float64], "[3, 1]"], float]:
    """
    Levenberg-Marquardt on the squared reprojection error (pixels) of all rows from
    (R, t).  Returns (R, t, cost).
    """
def to_pose(R: typing.Any, t: typing.Any) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"]:
    """
    Library pose (7,) [qw qx qy qz c] of world-to-camera (R, t): q of R^T, c = -R^T t.
    """
