#pragma once
// Camera poses, in the two conventions the library uses, and the conversion between
// them.  Pure Eigen: what a header needs to take or return a pose without the
// regressor (sasse/model.hpp) or the solvers (sasse/absolute_pose.hpp).
//
// Frames.  The library's pose (Pose, [qw qx qy qz cx cy cz]) is camera-to-world: a
// unit quaternion of R_wc (qw >= 0) and the camera centre in world coordinates
// (metres).  The solvers work in the world-to-camera frame of computer vision
// (CameraPose):
//   X_cam = R X_world + t,  with x right, y down, z forward (OpenCV, 7-Scenes),
// so R_wc = R^T and c = -R^T t.  to_pose / from_pose convert between the two.
#include <Eigen/Core>

namespace sasse {

/// A camera pose [qw qx qy qz tx ty tz]: unit quaternion (camera-to-world rotation,
/// qw >= 0) and camera centre in world coordinates (metres).
using Pose = Eigen::Matrix<double, 7, 1>;
/// n poses, one per row (n x 7).
using PoseMatrix = Eigen::Matrix<double, Eigen::Dynamic, 7, Eigen::RowMajor>;

/// World-to-camera rigid motion X_cam = R X_world + t (R a rotation).
struct CameraPose {
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
};

/// Library pose [q(R^T), -R^T t] of a world-to-camera motion (qw >= 0).
Pose to_pose(const CameraPose& cam);
/// World-to-camera motion of a library pose (quaternion normalized).
CameraPose from_pose(const Pose& pose);

}  // namespace sasse
