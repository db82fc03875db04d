#include "pose_refinement.hpp"

#include <Eigen/Dense>
#include <Eigen/Geometry>

#include <algorithm>
#include <cmath>

namespace sasse::detail {
namespace {

Eigen::Matrix3d skew(const Eigen::Vector3d& w) {
  Eigen::Matrix3d S;
  S << 0, -w(2), w(1), w(2), 0, -w(0), -w(1), w(0), 0;
  return S;
}

double total_cost(const CameraPose& cam, const CameraIntrinsics& K, const RowMatrixX2d& u,
                  const RowMatrixX3d& X) {
  double c = 0;
  for (Eigen::Index i = 0; i < u.rows(); ++i) c += sq_error(cam, K, u.row(i).data(), X.row(i).data());
  return c;
}

}  // namespace

CameraPose lm_refine(const RowMatrixX2d& u, const RowMatrixX3d& X, const CameraIntrinsics& K,
                     CameraPose cam, int iterations, double* cost_out) {
  double cost = total_cost(cam, K, u, X);
  double mu = 1e-3;
  for (int it = 0; it < iterations && std::isfinite(cost); ++it) {
    Eigen::Matrix<double, 6, 6> H = Eigen::Matrix<double, 6, 6>::Zero();
    Eigen::Matrix<double, 6, 1> g = Eigen::Matrix<double, 6, 1>::Zero();
    for (Eigen::Index i = 0; i < u.rows(); ++i) {
      const Eigen::Vector3d RX = cam.R * X.row(i).transpose();
      const Eigen::Vector3d P = RX + cam.t;
      const double iz = 1.0 / P(2);
      const Eigen::Vector2d r(K.fx * P(0) * iz + K.cx - u(i, 0), K.fy * P(1) * iz + K.cy - u(i, 1));
      Eigen::Matrix<double, 2, 3> dpi;
      dpi << K.fx * iz, 0, -K.fx * P(0) * iz * iz, 0, K.fy * iz, -K.fy * P(1) * iz * iz;
      // P(w, dt) = exp([w]x) R X + t + dt:  dP/dw = -[R X]x, dP/dt = I.
      Eigen::Matrix<double, 2, 6> J;
      J.leftCols<3>() = -dpi * skew(RX);
      J.rightCols<3>() = dpi;
      H.noalias() += J.transpose() * J;
      g.noalias() += J.transpose() * r;
    }
    bool improved = false;
    for (int tries = 0; tries < 10 && !improved; ++tries) {
      Eigen::Matrix<double, 6, 6> Hd = H;
      Hd.diagonal() += mu * (H.diagonal().array() + 1e-9).matrix();
      const Eigen::Matrix<double, 6, 1> step = -Hd.ldlt().solve(g);
      if (!step.allFinite()) break;
      CameraPose next;
      const Eigen::Vector3d w = step.head<3>();
      const double th = w.norm();
      const Eigen::Matrix3d dR =
          th > 0 ? Eigen::AngleAxisd(th, w / th).toRotationMatrix() : Eigen::Matrix3d::Identity();
      next.R = dR * cam.R;
      next.t = cam.t + step.tail<3>();
      const double nc = total_cost(next, K, u, X);
      if (nc < cost) {
        const double rel = (cost - nc) / std::max(cost, 1e-300);
        cam = next;
        cost = nc;
        mu = std::max(mu * 0.3, 1e-9);
        improved = true;
        if (rel < 1e-12 || step.norm() < 1e-12) it = iterations;
      } else {
        mu *= 10;
      }
    }
    if (!improved) break;
  }
  if (cost_out) *cost_out = cost;
  return cam;
}

}  // namespace sasse::detail
