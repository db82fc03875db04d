#pragma once
// Minimal absolute pose solvers.  Lambda Twist P3P (Persson & Nordberg, ECCV 2018):
// the camera from three 2D-3D correspondences, in the world-to-camera frame of
// sasse/pose.hpp.
#include <Eigen/Core>

#include <vector>

#include "sasse/pose.hpp"

namespace sasse {

/// Lambda Twist P3P.  bearings: 3 x 3, column k the direction of observation k in the
/// camera frame (any positive scale); points: 3 x 3, column k its world point.  Returns
/// every pose (up to 4) with all three points in front of the camera whose
/// bearings match exactly (to rounding).  Degenerate input (collinear or repeated
/// points, parallel bearings) gives fewer or no solutions, never NaN.
std::vector<CameraPose> p3p(const Eigen::Matrix3d& bearings, const Eigen::Matrix3d& points);

}  // namespace sasse
