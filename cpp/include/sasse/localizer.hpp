#pragma once
// The one query path: a model file (SASSE regressor, its VLAD descriptor, and the
// landmark map when it has one) turns a query's local features into a pose.
//
//   Localizer loc = Localizer::load("scene.sasse");
//   LocalizationResult r = loc.localize(keypoints, descriptors);        // pixels, n x D
//   // r.pose: [qw qx qy qz tx ty tz] camera-to-world (sasse/pose.hpp); r.refined
//
// Steps: the VLAD of the same local descriptors (VladEncoder::encode) gives the global
// descriptor, Model::predict_with_confidence the SASSE prior, and LandmarkMap::localize
// refines it (ADC 2-NN, LO-RANSAC P3P, LM).  A refinement that fails returns the prior,
// flagged refined = false.  A query camera other than the mapping camera has its
// keypoints undistorted (Camera::normalized_of_pixels) and re-projected with the
// mapping camera's pinhole K before matching; rows that do not undistort are dropped.
#include <Eigen/Core>

#include <optional>
#include <string>
#include <vector>

#include "sasse/camera.hpp"
#include "sasse/landmarks.hpp"
#include "sasse/model.hpp"
#include "sasse/vlad.hpp"

namespace sasse {

/// What a query does.  The defaults exist here only (the bindings read them).
struct LocalizerOptions {
  bool refine = true;  ///< refine with the landmark map when the file has one
  /// Matching and RANSAC; image_width / image_height 0: the mapping camera's size.
  LandmarkQueryOptions landmarks;
};

/// One query's answer.  Poses are [qw qx qy qz tx ty tz], camera-to-world, metres.
struct LocalizationResult {
  Pose pose = Pose::Zero();   ///< refined pose, or the prior when !refined
  Pose prior = Pose::Zero();  ///< SASSE's pose
  double prior_confidence = 0.0;  ///< Model::predict_with_confidence, in (0, 1]
  bool refined = false;           ///< false: no map, refine off, or too few inliers
  bool retried_all = false;       ///< the prior-restricted match fell back; all were tried
  int num_candidates = 0;         ///< landmarks searched
  int num_matches = 0;            ///< matches passing the ratio test
  int num_inliers = 0;
  double inlier_ratio = 0.0;      ///< num_inliers / num_matches
  double confidence = 0.0;        ///< LandmarkQueryResult::confidence; 0 when !refined
  /// Tracker::track: the prior was the previous frame's refined pose (no SASSE prior).
  bool tracked = false;
  /// Per-stage seconds: local features (Python's extraction, plus the keypoints'
  /// camera mapping here), global descriptor, SASSE prior, matching, RANSAC.
  double seconds_features = 0.0, seconds_descriptor = 0.0, seconds_prior = 0.0;
  double seconds_matching = 0.0, seconds_ransac = 0.0;
  double seconds_total() const noexcept {
    return seconds_features + seconds_descriptor + seconds_prior + seconds_matching + seconds_ransac;
  }
};

/// A loaded model file ready to localize.  All const members are safe to call
/// concurrently.
class Localizer {
 public:
  /// Model::load, then its VLAD section (if the descriptor is VLAD) and landmark map (if
  /// any).  Throws FormatError / FileError as Model::load does.
  static Localizer load(const std::string& path);
  /// From a loaded model (its sections were validated at load).
  explicit Localizer(Model model);
  /// From the parts (a model assembled in memory): the global descriptor's VLAD
  /// (std::nullopt: Fisher or external descriptors) and the landmark map (or none).
  /// Throws std::invalid_argument unless the VLAD's dimension is the model's d.
  Localizer(Model model, std::optional<VladEncoder> vlad, std::optional<StoredLandmarkMap> map);

  const Model& model() const noexcept { return model_; }
  /// The VLAD encoder, or nullptr when the descriptor is not VLAD (Fisher, external).
  const VladEncoder* vlad() const noexcept { return vlad_ ? &*vlad_ : nullptr; }
  /// The landmark map, or nullptr when the file has none.
  const StoredLandmarkMap* landmarks() const noexcept { return map_ ? &*map_ : nullptr; }
  /// The camera the map was built with (the file's whole CAMK camera, distortion
  /// included; a version-1 CAMK's PINHOLE), or std::nullopt without a map.
  std::optional<Camera> mapping_camera() const;

  /// The whole query from local features: keypoints (n x 2, pixels of `camera`, or of
  /// the mapping camera when nullptr) and descriptors (n x D, the VLAD's local
  /// features).  Throws std::invalid_argument unless the descriptor is VLAD, D is its
  /// local dimension, the rows agree and are finite, and the options are valid.
  LocalizationResult localize(const Eigen::Ref<const RowMatrixX2d>& keypoints,
                              const Eigen::Ref<const RowMatrixXf>& descriptors,
                              const Camera* camera = nullptr, const LocalizerOptions& options = {}) const;
  /// The same with the global descriptor x (length d) computed by the caller (a Fisher
  /// vector, or a VLAD of other local features than the map's); keypoints and
  /// descriptors are the map's features (D = the map's dimension).
  LocalizationResult localize(const Eigen::Ref<const Eigen::VectorXf>& x,
                              const Eigen::Ref<const RowMatrixX2d>& keypoints,
                              const Eigen::Ref<const RowMatrixXf>& descriptors,
                              const Camera* camera = nullptr, const LocalizerOptions& options = {}) const;
  /// The refinement alone from a given prior (a tracked frame: the previous refined
  /// pose): keypoints and descriptors are the map's features; no global descriptor or
  /// SASSE prior is computed (`prior` is the given one, prior_confidence 0).  Throws
  /// std::invalid_argument as localize, or unless the prior is finite.
  LocalizationResult localize_from_prior(const Pose& prior, const Eigen::Ref<const RowMatrixX2d>& keypoints,
                                         const Eigen::Ref<const RowMatrixXf>& descriptors,
                                         const Camera* camera = nullptr, const LocalizerOptions& options = {}) const;
  /// SASSE's prior alone from a global descriptor x (length d): refined = false.
  LocalizationResult localize_descriptor(const Eigen::Ref<const Eigen::VectorXf>& x) const;

  /// Keypoints (n x 2) of `camera` moved to the mapping camera's pixels (undistorted,
  /// re-projected with its K); `kept` receives the row of each output (rows whose
  /// undistortion fails are dropped).  Without a map or a camera: unchanged.
  RowMatrixX2d to_mapping_pixels(const Eigen::Ref<const RowMatrixX2d>& keypoints, const Camera* camera,
                                 std::vector<Eigen::Index>* kept = nullptr) const;

 private:
  LocalizationResult refine(LocalizationResult res, const Eigen::Ref<const RowMatrixX2d>& keypoints,
                            const Eigen::Ref<const RowMatrixXf>& descriptors, const Camera* camera,
                            const LocalizerOptions& options) const;
  Model model_;
  std::optional<VladEncoder> vlad_;
  std::optional<StoredLandmarkMap> map_;
};

}  // namespace sasse
