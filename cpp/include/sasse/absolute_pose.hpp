#pragma once
// Absolute camera pose from 2D-3D correspondences (issue #16: the landmark refinement
// of the SASSE pose).  A minimal P3P solver (Lambda Twist, Persson & Nordberg, ECCV
// 2018), LO-RANSAC around it and a Levenberg-Marquardt refinement of the reprojection
// error on the inliers, all in Eigen.
//
// Frames.  The solvers work in the world-to-camera frame of computer vision:
//   X_cam = R X_world + t,  pixel = (fx x/z + cx, fy y/z + cy),  z > 0 in front,
// with x right, y down, z forward (OpenCV, 7-Scenes, the built-in renderer).  The
// library's pose (sasse::Pose, [qw qx qy qz cx cy cz]) is camera-to-world:
//   R_wc = R^T  (quaternion of R^T, qw >= 0),  centre c = -R^T t  (metres).
// to_pose / from_pose convert between the two.
#include <Eigen/Core>

#include <cstdint>
#include <vector>

#include "sasse/model.hpp"  // Pose

namespace sasse {

using RowMatrixX2d = Eigen::Matrix<double, Eigen::Dynamic, 2, Eigen::RowMajor>;
using RowMatrixX3d = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;

/// Pinhole intrinsics in pixels (no distortion: undistort keypoints first).
struct CameraIntrinsics {
  double fx = 1.0, fy = 1.0, cx = 0.0, cy = 0.0;
};

/// World-to-camera rigid motion X_cam = R X_world + t (R a rotation).
struct CameraPose {
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
};

/// Library pose [q(R^T), -R^T t] of a world-to-camera motion (qw >= 0).
Pose to_pose(const CameraPose& cam);
/// World-to-camera motion of a library pose (quaternion normalized).
CameraPose from_pose(const Pose& pose);

/// Lambda Twist P3P.  bearings: 3 x 3, column k the direction of observation k in the
/// camera frame (any positive scale); points: 3 x 3, column k its world point.  Returns
/// every pose (up to 4) with all three points in front of the camera whose
/// bearings match exactly (to rounding).  Degenerate input (collinear or repeated
/// points, parallel bearings) gives fewer or no solutions, never NaN.
std::vector<CameraPose> p3p(const Eigen::Matrix3d& bearings, const Eigen::Matrix3d& points);

struct RansacOptions {
  double max_reprojection_error = 4.0;  ///< inlier threshold (pixels)
  int min_iterations = 20;
  int max_iterations = 10000;
  double confidence = 0.9999;  ///< stop when P(all-inlier sample drawn) reaches this
  bool local_optimization = true;  ///< LO step: refine each new best on its inliers
  int refine_iterations = 30;      ///< LM iterations of the final refinement (0: none)
  std::uint64_t seed = 0;          ///< sampling is deterministic for a given seed
};

struct RansacResult {
  bool success = false;        ///< a pose with >= 4 inliers was found (else pose = identity)
  CameraPose pose;
  int num_inliers = 0;
  std::vector<std::uint8_t> inliers;  ///< n flags (1: reprojection error < threshold)
  int iterations = 0;                 ///< minimal samples drawn
  double rms_error = 0.0;             ///< RMS reprojection error of the inliers (pixels)
};

/// LO-RANSAC absolute pose.  keypoints: n x 2 pixels; points: n x 3 world points
/// (metres).  The model with the lowest MSAC cost sum min(e^2, thr^2) wins; inliers
/// have e < thr and positive depth.  Throws std::invalid_argument on shape mismatch,
/// non-finite input, non-positive focal lengths or threshold, bad iteration counts.
/// n < 4 returns success = false.
RansacResult estimate_absolute_pose(const Eigen::Ref<const RowMatrixX2d>& keypoints,
                                    const Eigen::Ref<const RowMatrixX3d>& points,
                                    const CameraIntrinsics& K, const RansacOptions& options = {});

/// Levenberg-Marquardt on sum ||pi(R X_i + t) - u_i||^2 (pixels) over all rows, from
/// `initial` (left-multiplicative rotation update).  Stops after `iterations` or when
/// the step is negligible.  Returns the refined motion; cost (if given) is the final
/// sum of squared errors.  Same errors as estimate_absolute_pose.
CameraPose refine_absolute_pose(const Eigen::Ref<const RowMatrixX2d>& keypoints,
                                const Eigen::Ref<const RowMatrixX3d>& points,
                                const CameraIntrinsics& K, const CameraPose& initial,
                                int iterations = 30, double* cost = nullptr);

}  // namespace sasse
