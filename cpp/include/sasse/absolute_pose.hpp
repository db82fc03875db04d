#pragma once
// Absolute camera pose from 2D-3D correspondences (the landmark refinement of the
// SASSE pose), split as PoseLib splits it:
// - minimal solver: Lambda Twist P3P (sasse/p3p.hpp, src/p3p.cpp);
// - robust estimation: the LO-RANSAC template (sasse/ransac.hpp) around an
//   absolute-pose estimator (src/absolute_pose.cpp);
// - non-linear refinement: Levenberg-Marquardt on the reprojection error of the
//   inliers (src/pose_refinement.cpp).
// All in Eigen.  Frames: sasse/pose.hpp.  The solvers work in the world-to-camera
// frame (CameraPose), pixel = (fx x/z + cx, fy y/z + cy), z > 0 in front.
#include <Eigen/Core>

#include <cstdint>
#include <vector>

#include "sasse/p3p.hpp"
#include "sasse/pose.hpp"
#include "sasse/ransac.hpp"

namespace sasse {

using RowMatrixX2d = Eigen::Matrix<double, Eigen::Dynamic, 2, Eigen::RowMajor>;
using RowMatrixX3d = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;

/// Pinhole intrinsics in pixels (no distortion: undistort keypoints first).
struct CameraIntrinsics {
  double fx = 1.0, fy = 1.0, cx = 0.0, cy = 0.0;
};

struct RansacOptions {
  double max_reprojection_error = 4.0;  ///< inlier threshold (pixels)
  int min_iterations = 20;
  int max_iterations = 10000;
  double confidence = 0.9999;  ///< stop when P(all-inlier sample drawn) reaches this
  bool local_optimization = true;  ///< LO step: refine each new best on its inliers
  int refine_iterations = 30;      ///< LM iterations of the final refinement (0: none)
  std::uint64_t seed = 0;          ///< sampling is deterministic for a given seed
  /// PROSAC (sasse/ransac.hpp ProsacSampler and its early exit): the rows are taken
  /// as sorted best match first; false: uniform sampling, rows in any order.
  bool ordered_sampling = false;
  /// The settings of the RANSAC loop itself (sasse/ransac.hpp).
  RansacLoopOptions loop() const {
    return {min_iterations, max_iterations, confidence, local_optimization, seed};
  }
};

struct RansacResult {
  bool success = false;        ///< a pose with >= 4 inliers was found (else pose = identity)
  CameraPose pose;
  int num_inliers = 0;
  std::vector<std::uint8_t> inliers;  ///< n flags (1: reprojection error < threshold)
  int iterations = 0;                 ///< minimal samples drawn
  double rms_error = 0.0;             ///< RMS reprojection error of the inliers (pixels)
};

/// Throws std::invalid_argument naming the field unless max_reprojection_error is finite
/// and > 0, 0 <= min_iterations <= max_iterations, max_iterations >= 1, 0 < confidence
/// < 1 and refine_iterations >= 0.
void check_ransac_options(const RansacOptions& options);

/// LO-RANSAC absolute pose.  keypoints: n x 2 pixels; points: n x 3 world points
/// (metres).  The model with the lowest MSAC cost sum min(e^2, thr^2) wins; inliers
/// have e < thr and positive depth.  Throws std::invalid_argument on shape mismatch,
/// non-finite input, non-positive focal lengths or threshold, bad iteration counts.
/// n < 4 returns success = false.  With options.ordered_sampling the rows must come
/// best match first (LandmarkMap::localize sorts them by the ratio test's d1 / d2).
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
