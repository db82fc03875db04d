#pragma once
// Non-linear refinement of a world-to-camera motion on 2D-3D correspondences
// (Levenberg-Marquardt on the reprojection error), and the error it minimizes.
// Private: refine_absolute_pose (sasse/absolute_pose.hpp) is the checked entry point;
// the absolute-pose RANSAC calls these on inputs it has already checked.
#include <Eigen/Core>

#include <limits>

#include "sasse/absolute_pose.hpp"

namespace sasse::detail {

/// Squared reprojection error (pixels^2) of world point X (3) against pixel u (2);
/// +inf when X is not in front of the camera (z <= 0).
inline double sq_error(const CameraPose& cam, const CameraIntrinsics& K, const double* u,
                       const double* X) {
  const Eigen::Vector3d P = cam.R * Eigen::Map<const Eigen::Vector3d>(X) + cam.t;
  if (!(P(2) > 0)) return std::numeric_limits<double>::infinity();
  const double ex = K.fx * P(0) / P(2) + K.cx - u[0];
  const double ey = K.fy * P(1) / P(2) + K.cy - u[1];
  return ex * ex + ey * ey;
}

/// Levenberg-Marquardt on sum_i ||pi(R X_i + t) - u_i||^2 over the rows of u (n x 2)
/// and X (n x 3), from cam (left-multiplicative rotation update exp([w]x) R, t + dt).
/// At most `iterations` steps; stops early when a step gains < 1e-12 relatively or is
/// shorter than 1e-12.  cost_out (if given): the final sum of squared errors.
CameraPose lm_refine(const RowMatrixX2d& u, const RowMatrixX3d& X, const CameraIntrinsics& K,
                     CameraPose cam, int iterations, double* cost_out);

}  // namespace sasse::detail
