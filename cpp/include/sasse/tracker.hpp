#pragma once
// Tracking a sequence: the previous frame's refined pose is the next frame's prior.
//
//   Localizer loc = Localizer::load("scene.sasse");
//   Tracker tracker(loc);
//   for (each frame) { LocalizationResult r = tracker.track(keypoints, descriptors); }
//
// While tracking, a frame is matched only against the landmarks visible from the
// previous refined pose (LandmarkQueryOptions::restrict_to_prior, with the tracking
// margin and no retry over all landmarks): no global descriptor and no SASSE prior are
// computed.  The frame is accepted when it refines with at least `min_inliers` inliers
// and its pose moved at most `max_step_m` / `max_step_deg` from the previous one;
// otherwise tracking is lost and the same frame is relocalized globally
// (Localizer::localize: VLAD, SASSE prior, the usual candidates), which starts tracking
// again when it refines.  A frame never returns a tracked pose that failed these checks:
// it returns the relocalization's answer, flagged as that one is.
#include "sasse/localizer.hpp"

namespace sasse {

struct TrackerOptions {
  /// The global relocalization's options (and the matcher's ratio, separation, RANSAC
  /// for tracked frames).
  LocalizerOptions localizer;
  /// Image border margin of the tracked frame's candidates, a fraction of the width and
  /// height (the previous pose is close: a tighter margin than relocalization's).
  double visibility_margin = 0.2;
  int min_inliers = 20;        ///< fewer inliers while tracking: lost, relocalize
  double max_step_m = 1.0;     ///< a larger move from the previous pose: lost, relocalize
  double max_step_deg = 30.0;  ///< a larger rotation from the previous pose: lost, relocalize
};

/// Validates the options; std::invalid_argument naming the field.
void check_tracker_options(const TrackerOptions& options);

/// Tracks one sequence through a Localizer (which must outlive it).  Not thread-safe:
/// one Tracker per sequence.
class Tracker {
 public:
  explicit Tracker(const Localizer& localizer, TrackerOptions options = {});

  /// The next frame: keypoints (n x 2, pixels of `camera`, or of the mapping camera
  /// when nullptr) and descriptors (n x D), as Localizer::localize.  The result's
  /// `tracked` says whether the previous pose was the prior (then `prior` is that pose
  /// and `prior_confidence` 0); otherwise it is Localizer::localize's answer.
  LocalizationResult track(const Eigen::Ref<const RowMatrixX2d>& keypoints,
                           const Eigen::Ref<const RowMatrixXf>& descriptors, const Camera* camera = nullptr);
  /// The same with the global descriptor x of the frame (used only to relocalize).
  LocalizationResult track(const Eigen::Ref<const Eigen::VectorXf>& x,
                           const Eigen::Ref<const RowMatrixX2d>& keypoints,
                           const Eigen::Ref<const RowMatrixXf>& descriptors, const Camera* camera = nullptr);

  /// Forget the previous pose: the next frame is relocalized.
  void reset() noexcept { tracking_ = false; }
  bool tracking() const noexcept { return tracking_; }
  /// The last accepted refined pose (meaningful while tracking()).
  const Pose& last_pose() const noexcept { return last_; }
  const TrackerOptions& options() const noexcept { return options_; }

 private:
  template <class Relocalize>
  LocalizationResult step(const Eigen::Ref<const RowMatrixX2d>& keypoints,
                          const Eigen::Ref<const RowMatrixXf>& descriptors, const Camera* camera,
                          Relocalize relocalize);
  const Localizer& localizer_;
  TrackerOptions options_;
  bool tracking_ = false;
  Pose last_ = Pose::Zero();
};

}  // namespace sasse
