#include "sasse/absolute_pose.hpp"

#include <Eigen/Dense>

#include <cmath>
#include <cstddef>
#include <stdexcept>
#include <string>
#include <vector>

#include "pose_refinement.hpp"
#include "sasse/p3p.hpp"

namespace sasse {
namespace {

void check_inputs(const Eigen::Ref<const RowMatrixX2d>& keypoints,
                  const Eigen::Ref<const RowMatrixX3d>& points, const CameraIntrinsics& K) {
  if (keypoints.rows() != points.rows())
    throw std::invalid_argument("keypoints (n, 2) and points (n, 3) must have the same n, got " +
                                std::to_string(keypoints.rows()) + " and " +
                                std::to_string(points.rows()));
  if (!keypoints.allFinite()) throw std::invalid_argument("keypoints must be finite");
  if (!points.allFinite()) throw std::invalid_argument("points must be finite");
  if (!(K.fx > 0 && K.fy > 0 && std::isfinite(K.fx) && std::isfinite(K.fy) &&
        std::isfinite(K.cx) && std::isfinite(K.cy)))
    throw std::invalid_argument("intrinsics must be finite with fx, fy > 0, got fx=" +
                                std::to_string(K.fx) + " fy=" + std::to_string(K.fy));
}

// The RANSAC estimator (sasse/ransac.hpp) of a camera from pixels u (n x 2) and world
// points X (n x 3): P3P on 3 rows, MSAC on the reprojection error, LM for the LO step
// and the final refinement.
class AbsolutePoseEstimator {
 public:
  using Model = CameraPose;
  static constexpr int kSampleSize = 3;

  AbsolutePoseEstimator(const RowMatrixX2d& u, const RowMatrixX3d& X, const CameraIntrinsics& K,
                        double threshold, int refine_iterations)
      : u_(u), X_(X), K_(K), thr2_(threshold * threshold), refine_iterations_(refine_iterations),
        bearings_(u.rows(), 3) {
    for (Eigen::Index i = 0; i < u.rows(); ++i)
      bearings_.row(i) = Eigen::Vector3d((u(i, 0) - K.cx) / K.fx, (u(i, 1) - K.cy) / K.fy, 1.0)
                             .normalized()
                             .transpose();
  }

  std::size_t num_data() const { return static_cast<std::size_t>(u_.rows()); }

  void solve(const Sample<kSampleSize>& rows, std::vector<Model>& models) const {
    Eigen::Matrix3d B, P;
    for (int k = 0; k < kSampleSize; ++k) {
      B.col(k) = bearings_.row(rows[k]).transpose();
      P.col(k) = X_.row(rows[k]).transpose();
    }
    for (const CameraPose& cam : p3p(B, P)) models.push_back(cam);
  }

  // Inliers: e < threshold and in front of the camera.
  RansacScore score(const Model& cam) const {
    RansacScore s;
    s.cost = 0;
    for (Eigen::Index i = 0; i < u_.rows(); ++i) {
      const double e2 = error2(cam, i);
      if (e2 < thr2_) {
        s.cost += e2;
        ++s.inliers;
      } else {
        s.cost += thr2_;
      }
    }
    return s;
  }

  // LO (with >= 6 inliers): up to 4 rounds of 5 LM steps on the inliers, kept while
  // the MSAC cost falls.
  void local_optimize(Model& cam, RansacScore& s) const {
    if (s.inliers < 6) return;
    for (int lo = 0; lo < 4; ++lo) {
      inlier_rows(cam);
      const CameraPose r = detail::lm_refine(ui_, Xi_, K_, cam, 5, nullptr);
      const RansacScore s2 = score(r);
      if (!(s2.cost < s.cost)) break;
      cam = r;
      s = s2;
    }
  }

  // Up to 3 passes of refine_iterations LM steps on the current inliers (>= 4), kept
  // unless they lose inliers; stops once the inlier set is unchanged.
  void refine(Model& cam, RansacScore& s) const {
    if (refine_iterations_ <= 0) return;
    for (int pass = 0; pass < 3; ++pass) {
      inlier_rows(cam);
      if (ui_.rows() < 4) break;
      const CameraPose r = detail::lm_refine(ui_, Xi_, K_, cam, refine_iterations_, nullptr);
      const RansacScore sr = score(r);
      if (sr.inliers < s.inliers) break;
      const bool same = sr.inliers == s.inliers;
      cam = r;
      s = sr;
      if (same) break;
    }
  }

  void inlier_flags(const Model& cam, std::vector<std::uint8_t>& f) const {
    f.resize(static_cast<std::size_t>(u_.rows()));
    for (Eigen::Index i = 0; i < u_.rows(); ++i) f[static_cast<std::size_t>(i)] = error2(cam, i) < thr2_;
  }

  double error2(const CameraPose& cam, Eigen::Index i) const {
    return detail::sq_error(cam, K_, u_.row(i).data(), X_.row(i).data());
  }

 private:
  // The inlier rows of cam into ui_, Xi_ (scratch of the LO and refinement steps).
  void inlier_rows(const CameraPose& cam) const {
    std::vector<Eigen::Index> rows;
    for (Eigen::Index i = 0; i < u_.rows(); ++i)
      if (error2(cam, i) < thr2_) rows.push_back(i);
    ui_.resize(static_cast<Eigen::Index>(rows.size()), 2);
    Xi_.resize(static_cast<Eigen::Index>(rows.size()), 3);
    for (std::size_t k = 0; k < rows.size(); ++k) {
      ui_.row(static_cast<Eigen::Index>(k)) = u_.row(rows[k]);
      Xi_.row(static_cast<Eigen::Index>(k)) = X_.row(rows[k]);
    }
  }

  const RowMatrixX2d& u_;
  const RowMatrixX3d& X_;
  CameraIntrinsics K_;
  double thr2_;
  int refine_iterations_;
  RowMatrixX3d bearings_;  // unit bearing of each pixel
  mutable RowMatrixX2d ui_;
  mutable RowMatrixX3d Xi_;
};

}  // namespace

CameraPose refine_absolute_pose(const Eigen::Ref<const RowMatrixX2d>& keypoints,
                                const Eigen::Ref<const RowMatrixX3d>& points,
                                const CameraIntrinsics& K, const CameraPose& initial,
                                int iterations, double* cost) {
  check_inputs(keypoints, points, K);
  if (iterations < 0)
    throw std::invalid_argument("iterations must be >= 0, got " + std::to_string(iterations));
  if (!initial.R.allFinite() || !initial.t.allFinite())
    throw std::invalid_argument("initial pose must be finite");
  return detail::lm_refine(keypoints, points, K, initial, iterations, cost);
}

void check_ransac_options(const RansacOptions& opt) {
  if (!(opt.max_reprojection_error > 0) || !std::isfinite(opt.max_reprojection_error))
    throw std::invalid_argument("max_reprojection_error must be a finite value > 0 (pixels), got " +
                                std::to_string(opt.max_reprojection_error));
  check_loop_options(opt.loop());
  if (opt.refine_iterations < 0)
    throw std::invalid_argument("refine_iterations must be >= 0, got " +
                                std::to_string(opt.refine_iterations));
}

RansacResult estimate_absolute_pose(const Eigen::Ref<const RowMatrixX2d>& keypoints,
                                    const Eigen::Ref<const RowMatrixX3d>& points,
                                    const CameraIntrinsics& K, const RansacOptions& opt) {
  check_inputs(keypoints, points, K);
  check_ransac_options(opt);
  const Eigen::Index n = keypoints.rows();
  RansacResult res;
  res.inliers.assign(static_cast<std::size_t>(n), 0);
  if (n < 4) return res;
  const RowMatrixX2d u = keypoints;
  const RowMatrixX3d X = points;
  const AbsolutePoseEstimator est(u, X, K, opt.max_reprojection_error, opt.refine_iterations);
  RansacOutput<CameraPose> best;
  if (opt.ordered_sampling) {
    ProsacSampler sampler(static_cast<std::size_t>(n), AbsolutePoseEstimator::kSampleSize, opt.seed);
    best = ransac(est, opt.loop(), sampler);
  } else {
    best = ransac(est, opt.loop());
  }
  res.iterations = best.iterations;
  if (!best.found || best.score.inliers < 4) return res;
  const double thr2 = opt.max_reprojection_error * opt.max_reprojection_error;
  const CameraPose& cam = best.model;
  res.pose = cam;
  double se = 0;
  for (Eigen::Index i = 0; i < n; ++i) {
    const double e2 = est.error2(cam, i);
    if (e2 < thr2) {
      res.inliers[static_cast<std::size_t>(i)] = 1;
      ++res.num_inliers;
      se += e2;
    }
  }
  res.rms_error = res.num_inliers ? std::sqrt(se / res.num_inliers) : 0.0;
  res.success = res.num_inliers >= 4;
  return res;
}

}  // namespace sasse
