#include "sasse/pose.hpp"

#include <Eigen/Geometry>

namespace sasse {

Pose to_pose(const CameraPose& cam) {
  const Eigen::Matrix3d R_wc = cam.R.transpose();
  Eigen::Quaterniond q(R_wc);
  q.normalize();
  if (q.w() < 0) q.coeffs() *= -1.0;
  Pose p;
  p << q.w(), q.x(), q.y(), q.z(), -R_wc * cam.t;
  return p;
}

CameraPose from_pose(const Pose& pose) {
  Eigen::Quaterniond q(pose(0), pose(1), pose(2), pose(3));
  q.normalize();
  CameraPose cam;
  cam.R = q.toRotationMatrix().transpose();
  cam.t = -cam.R * pose.tail<3>();
  return cam;
}

}  // namespace sasse
