#include "sasse/tracker.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

namespace sasse {

namespace {

constexpr double kPi = 3.14159265358979323846;

std::string number(double v) { return std::to_string(v); }

/// Angle (degrees) between the rotations of two poses' quaternions.
double rotation_step_deg(const Pose& a, const Pose& b) {
  const Eigen::Vector4d qa = a.head<4>().normalized(), qb = b.head<4>().normalized();
  const double c = std::min(1.0, std::abs(qa.dot(qb)));
  return 2.0 * std::acos(c) * 180.0 / kPi;
}

}  // namespace

void check_tracker_options(const TrackerOptions& o) {
  if (!std::isfinite(o.visibility_margin) || o.visibility_margin < 0.0)
    throw std::invalid_argument("TrackerOptions.visibility_margin must be finite and >= 0, got " +
                                number(o.visibility_margin));
  if (o.min_inliers < 4)
    throw std::invalid_argument("TrackerOptions.min_inliers must be >= 4, got " + std::to_string(o.min_inliers));
  if (!(o.max_step_m > 0.0) || std::isnan(o.max_step_m))
    throw std::invalid_argument("TrackerOptions.max_step_m must be > 0, got " + number(o.max_step_m));
  if (!(o.max_step_deg > 0.0) || !(o.max_step_deg <= 180.0))
    throw std::invalid_argument("TrackerOptions.max_step_deg must be in (0, 180], got " + number(o.max_step_deg));
}

Tracker::Tracker(const Localizer& localizer, TrackerOptions options)
    : localizer_(localizer), options_(std::move(options)) {
  check_tracker_options(options_);
  if (!localizer_.landmarks())
    throw std::invalid_argument("tracking needs a landmark map: this model has none (train it with a map)");
}

template <class Relocalize>
LocalizationResult Tracker::step(const Eigen::Ref<const RowMatrixX2d>& keypoints,
                                 const Eigen::Ref<const RowMatrixXf>& descriptors, const Camera* camera,
                                 Relocalize relocalize) {
  // A tracking attempt that failed counts in the frame's matching and RANSAC time.
  double lost_matching = 0.0, lost_ransac = 0.0;
  if (tracking_ && options_.localizer.refine) {
    LocalizerOptions o = options_.localizer;
    o.landmarks.restrict_to_prior = true;
    o.landmarks.retry_all = false;
    o.landmarks.visibility_margin = options_.visibility_margin;
    LocalizationResult r = localizer_.localize_from_prior(last_, keypoints, descriptors, camera, o);
    const bool accepted = r.refined && r.num_inliers >= options_.min_inliers &&
                          (r.pose.tail<3>() - last_.tail<3>()).norm() <= options_.max_step_m &&
                          rotation_step_deg(r.pose, last_) <= options_.max_step_deg;
    if (accepted) {
      r.tracked = true;
      last_ = r.pose;
      return r;
    }
    lost_matching = r.seconds_matching;
    lost_ransac = r.seconds_ransac;
    tracking_ = false;
  }
  LocalizationResult r = relocalize();
  r.seconds_matching += lost_matching;
  r.seconds_ransac += lost_ransac;
  if (r.refined) {
    tracking_ = true;
    last_ = r.pose;
  }
  return r;
}

LocalizationResult Tracker::track(const Eigen::Ref<const RowMatrixX2d>& keypoints,
                                  const Eigen::Ref<const RowMatrixXf>& descriptors, const Camera* camera) {
  return step(keypoints, descriptors, camera,
              [&] { return localizer_.localize(keypoints, descriptors, camera, options_.localizer); });
}

LocalizationResult Tracker::track(const Eigen::Ref<const Eigen::VectorXf>& x,
                                  const Eigen::Ref<const RowMatrixX2d>& keypoints,
                                  const Eigen::Ref<const RowMatrixXf>& descriptors, const Camera* camera) {
  return step(keypoints, descriptors, camera,
              [&] { return localizer_.localize(x, keypoints, descriptors, camera, options_.localizer); });
}

}  // namespace sasse
