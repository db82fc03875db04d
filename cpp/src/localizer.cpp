#include "sasse/localizer.hpp"

#include <chrono>
#include <cmath>
#include <stdexcept>
#include <string>
#include <utility>

namespace sasse {

namespace {

using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

}  // namespace

Localizer::Localizer(Model model) : model_(std::move(model)) {
  if (model_.descriptor_kind() == DescriptorKind::vlad) vlad_.emplace(VladEncoder::from_model(model_));
  map_ = landmarks_from_model(model_);
}

Localizer::Localizer(Model model, std::optional<VladEncoder> vlad, std::optional<StoredLandmarkMap> map)
    : model_(std::move(model)), vlad_(std::move(vlad)), map_(std::move(map)) {
  if (vlad_ && vlad_->dim() != model_.dim())
    throw std::invalid_argument("VLAD dimension must equal the model's d = " + std::to_string(model_.dim()) +
                                ", got " + std::to_string(vlad_->dim()));
}

Localizer Localizer::load(const std::string& path) { return Localizer(Model::load(path)); }

std::optional<Camera> Localizer::mapping_camera() const {
  if (!map_) return std::nullopt;
  if (map_->camera) return map_->camera;  // the file's whole camera (CAMK), distortion included
  return Camera("PINHOLE", map_->width, map_->height, {map_->K.fx, map_->K.fy, map_->K.cx, map_->K.cy});
}

RowMatrixX2d Localizer::to_mapping_pixels(const Eigen::Ref<const RowMatrixX2d>& keypoints, const Camera* camera,
                                          std::vector<Eigen::Index>* kept) const {
  const Eigen::Index n = keypoints.rows();
  if (kept) {
    kept->resize(static_cast<std::size_t>(n));
    for (Eigen::Index i = 0; i < n; ++i) (*kept)[static_cast<std::size_t>(i)] = i;
  }
  if (!map_ || !camera) return keypoints;
  const CameraIntrinsics& K = map_->K;
  if (!camera->has_distortion() && camera->fx() == K.fx && camera->fy() == K.fy && camera->cx() == K.cx &&
      camera->cy() == K.cy)
    return keypoints;  // the mapping camera's pixels already (its size may differ: a crop)
  const CameraPixels xy = camera->normalized_of_pixels(keypoints);
  RowMatrixX2d out(n, 2);
  Eigen::Index m = 0;
  if (kept) kept->clear();
  for (Eigen::Index i = 0; i < n; ++i) {
    if (!std::isfinite(xy(i, 0)) || !std::isfinite(xy(i, 1))) continue;
    out(m, 0) = K.fx * xy(i, 0) + K.cx;
    out(m, 1) = K.fy * xy(i, 1) + K.cy;
    if (kept) kept->push_back(i);
    ++m;
  }
  out.conservativeResize(m, 2);
  return out;
}

LocalizationResult Localizer::localize_descriptor(const Eigen::Ref<const Eigen::VectorXf>& x) const {
  if (x.size() != model_.dim())
    throw std::invalid_argument("global descriptor must have d = " + std::to_string(model_.dim()) +
                                " values, got " + std::to_string(x.size()));
  LocalizationResult res;
  const auto t0 = Clock::now();
  const Prediction p = model_.predict_with_confidence(x);
  res.seconds_prior = seconds_since(t0);
  res.prior = res.pose = p.pose;
  res.prior_confidence = p.confidence;
  return res;
}

LocalizationResult Localizer::localize(const Eigen::Ref<const RowMatrixX2d>& keypoints,
                                       const Eigen::Ref<const RowMatrixXf>& descriptors, const Camera* camera,
                                       const LocalizerOptions& options) const {
  if (!vlad_)
    throw std::invalid_argument(
        "this model's global descriptor is not VLAD: compute it and pass it to localize(x, keypoints, "
        "descriptors, ...)");
  if (descriptors.cols() != vlad_->local_dim())
    throw std::invalid_argument("descriptors must have D = " + std::to_string(vlad_->local_dim()) +
                                " columns (the model's local features), got " +
                                std::to_string(descriptors.cols()));
  if (keypoints.rows() != descriptors.rows())
    throw std::invalid_argument("keypoints (n, 2) and descriptors (n, D) must have the same n, got " +
                                std::to_string(keypoints.rows()) + " and " + std::to_string(descriptors.rows()));
  if (!descriptors.allFinite()) throw std::invalid_argument("descriptors must be finite");
  const auto t0 = Clock::now();
  const Eigen::VectorXf x = vlad_->encode(descriptors);
  const double seconds_descriptor = seconds_since(t0);
  LocalizationResult res = localize_descriptor(x);
  res.seconds_descriptor = seconds_descriptor;
  return refine(std::move(res), keypoints, descriptors, camera, options);
}

LocalizationResult Localizer::localize(const Eigen::Ref<const Eigen::VectorXf>& x,
                                       const Eigen::Ref<const RowMatrixX2d>& keypoints,
                                       const Eigen::Ref<const RowMatrixXf>& descriptors, const Camera* camera,
                                       const LocalizerOptions& options) const {
  if (keypoints.rows() != descriptors.rows())
    throw std::invalid_argument("keypoints (n, 2) and descriptors (n, D) must have the same n, got " +
                                std::to_string(keypoints.rows()) + " and " + std::to_string(descriptors.rows()));
  return refine(localize_descriptor(x), keypoints, descriptors, camera, options);
}

LocalizationResult Localizer::localize_from_prior(const Pose& prior, const Eigen::Ref<const RowMatrixX2d>& keypoints,
                                                  const Eigen::Ref<const RowMatrixXf>& descriptors,
                                                  const Camera* camera, const LocalizerOptions& options) const {
  if (!prior.allFinite()) throw std::invalid_argument("prior must be finite");
  if (keypoints.rows() != descriptors.rows())
    throw std::invalid_argument("keypoints (n, 2) and descriptors (n, D) must have the same n, got " +
                                std::to_string(keypoints.rows()) + " and " + std::to_string(descriptors.rows()));
  if (!descriptors.allFinite()) throw std::invalid_argument("descriptors must be finite");
  LocalizationResult res;
  res.prior = res.pose = prior;
  return refine(std::move(res), keypoints, descriptors, camera, options);
}

LocalizationResult Localizer::refine(LocalizationResult res, const Eigen::Ref<const RowMatrixX2d>& keypoints,
                                     const Eigen::Ref<const RowMatrixXf>& descriptors, const Camera* camera,
                                     const LocalizerOptions& options) const {
  if (!keypoints.allFinite()) throw std::invalid_argument("keypoints must be finite");
  if (!options.refine || !map_) return res;
  const auto t0 = Clock::now();
  std::vector<Eigen::Index> kept;
  const RowMatrixX2d u = to_mapping_pixels(keypoints, camera, &kept);
  RowMatrixXf D;
  const bool all_kept = static_cast<Eigen::Index>(kept.size()) == keypoints.rows();
  if (!all_kept) {
    D.resize(static_cast<Eigen::Index>(kept.size()), descriptors.cols());
    for (std::size_t i = 0; i < kept.size(); ++i) D.row(static_cast<Eigen::Index>(i)) = descriptors.row(kept[i]);
  }
  res.seconds_features += seconds_since(t0);
  LandmarkQueryOptions o = options.landmarks;
  if (o.image_width == 0 && o.image_height == 0) {
    o.image_width = map_->width;
    o.image_height = map_->height;
  }
  const LandmarkQueryResult r =
      all_kept ? map_->map.localize(u, descriptors, map_->K, res.prior, o) : map_->map.localize(u, D, map_->K, res.prior, o);
  res.pose = r.pose;
  res.refined = r.refined;
  res.retried_all = r.retried_all;
  res.num_candidates = r.num_candidates;
  res.num_matches = r.num_matches;
  res.num_inliers = r.num_inliers;
  res.inlier_ratio = r.inlier_ratio;
  res.confidence = r.confidence;
  res.seconds_matching = r.seconds_matching;
  res.seconds_ransac = r.seconds_ransac;
  return res;
}

}  // namespace sasse
