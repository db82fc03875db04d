#pragma once
// Translation-only pose-graph refinement (paper Sec. "Pose Correction with Pose Graph
// Optimization", Eq. pgo_translation).  SASSE's rotations are held fixed, so refining
// the camera centres from visual-odometry (VO) relative translations is a linear
// least-squares problem:
//   min_t  sum_e ||t_j - t_i - s R_i t_ij||^2_{W_e} + sum_i ||t_i - t^_i||^2_{P_i},
// with ||r||^2_W = r^T W r, W_e and P_i symmetric PSD 3x3 information matrices (a scalar
// weight w stands for w I) and s = 1 unless the VO scale is estimated (monocular VO).
#include <Eigen/Core>

#include <cstdint>
#include <deque>
#include <optional>
#include <vector>

#include "sasse/pose.hpp"

namespace sasse {

using RowMatrixX3d = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;
using RowMatrixX9d = Eigen::Matrix<double, Eigen::Dynamic, 9, Eigen::RowMajor>;
using WeightMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using EdgeMatrix = Eigen::Matrix<std::int64_t, Eigen::Dynamic, 2, Eigen::RowMajor>;

/// Linear solver of the 3T x 3T normal equations.  automatic: chain when every edge
/// joins consecutive frames (|i - j| = 1), else dense for T <= 32, else sparse.
enum class PgoSolver : std::uint8_t {
  automatic = 0,
  chain = 1,   ///< block-tridiagonal Cholesky, O(T); only for consecutive-frame edges
  dense = 2,   ///< dense Cholesky (Eigen LLT), O(T^3)
  sparse = 3,  ///< Eigen SimplicialLDLT with AMD ordering, any edges
};

struct PgoOptions {
  /// Estimate one scale s of all relative translations jointly with t (monocular VO);
  /// otherwise s = 1.  Still linear: a bordered system solved by a Schur complement.
  /// s is unconstrained (a negative value means VO and priors disagree in direction).
  bool estimate_scale = false;
  PgoSolver solver = PgoSolver::automatic;
  /// With estimate_scale: group g_e in [0, G) of each edge (E entries), one scale per
  /// group, e.g. per segment of a long monocular sequence whose VO scale drifts.  Every
  /// group needs an edge with nonzero motion.  Solved as one bordered sparse system.
  std::vector<int> scale_groups;
};

struct PgoResult {
  RowMatrixX3d t;        ///< T x 3 refined camera centres (metres)
  double scale = 1.0;    ///< estimated s (1 when not estimated; scales(0) with groups)
  Eigen::VectorXd scales;  ///< the G scales (one entry without scale_groups; empty if s = 1)
  PgoSolver solver = PgoSolver::automatic;  ///< the solver that ran
};

/// Tolerance of max |R^T R - I| and |det R - 1| (same as sasse.pose.ROTATION_TOL).
inline constexpr double kPgoRotationTol = 1e-4;

/// Eq. pgo_translation over one graph of T frames.  R: T x 9 (row-major 3x3
/// camera-to-world rotations), t_hat: T x 3 SASSE centres, edges: E x 2 frame indices
/// (i, j), i != j, any pair; t_rel: E x 3, t_ij in frame i (t_j - t_i ~ s R_i t_ij).
/// prior_weights: T x 1 (scalar), T x 9 (3x3 information) or 0 rows (all 1); same for
/// edge_weights with E rows.  Throws std::invalid_argument on bad shapes, NaN/Inf,
/// non-rotations, negative/non-PSD weights, a frame that nothing constrains, or (with
/// estimate_scale) an unobservable scale.  Use it on a whole sequence for batch mode.
PgoResult refine_translations(const Eigen::Ref<const RowMatrixX9d>& R,
                              const Eigen::Ref<const RowMatrixX3d>& t_hat,
                              const Eigen::Ref<const EdgeMatrix>& edges,
                              const Eigen::Ref<const RowMatrixX3d>& t_rel,
                              const Eigen::Ref<const WeightMatrix>& prior_weights,
                              const Eigen::Ref<const WeightMatrix>& edge_weights,
                              const PgoOptions& options = {});

/// Causal sliding-window refinement for a robot: each push adds frame n with its SASSE
/// pose and the VO translation from frame n-1, solves Eq. pgo_translation over the last
/// `window` frames (chain solver) and returns the refined centre of frame n.  With
/// estimate_scale, each window estimates its own VO scale; when a window does not
/// determine it (no motion, or no edges) the previous estimate is kept (initially 1).
class PoseSmoother {
 public:
  /// window: T >= 1 frames (the paper uses 5..10).
  explicit PoseSmoother(int window, bool estimate_scale = false);

  /// R: camera-to-world rotation, t_hat: SASSE centre (metres), t_rel: t_{n-1,n} in
  /// frame n-1 (nullopt: no VO link for this frame; must be nullopt on the first push
  /// after construction or reset()).  prior_info / edge_info: 3x3 symmetric PSD.  On an
  /// error (std::invalid_argument) the smoother is left unchanged.
  Eigen::Vector3d push(const Eigen::Matrix3d& R, const Eigen::Vector3d& t_hat,
                       const std::optional<Eigen::Vector3d>& t_rel = std::nullopt,
                       const Eigen::Matrix3d& prior_info = Eigen::Matrix3d::Identity(),
                       const Eigen::Matrix3d& edge_info = Eigen::Matrix3d::Identity());

  /// Same with a SASSE pose [qw qx qy qz tx ty tz] (quaternion renormalized; its norm
  /// must be within 1e-3 of 1); returns the pose with the refined centre.
  Pose push_pose(const Pose& pose, const std::optional<Eigen::Vector3d>& t_rel = std::nullopt,
                 const Eigen::Matrix3d& prior_info = Eigen::Matrix3d::Identity(),
                 const Eigen::Matrix3d& edge_info = Eigen::Matrix3d::Identity());

  /// Forget all frames (the scale estimate returns to 1).
  void reset();

  int window() const noexcept { return window_; }
  bool estimate_scale() const noexcept { return estimate_scale_; }
  /// Frames currently in the window (<= window()).
  int size() const noexcept { return static_cast<int>(frames_.size()); }
  /// Scale used by the last solve.
  double scale() const noexcept { return scale_; }
  /// Refined centres (size() x 3) of the frames in the window after the last push,
  /// oldest first; the last row is what push returned.
  const RowMatrixX3d& window_estimate() const noexcept { return estimate_; }

 private:
  struct Frame {
    Eigen::Vector3d t_hat;
    Eigen::Matrix3d prior;
    bool has_edge = false;       // link to the previous frame
    Eigen::Vector3d m;           // R_{n-1} t_rel: the world-frame displacement
    Eigen::Matrix3d edge_info;
  };
  int window_;
  bool estimate_scale_;
  double scale_ = 1.0;
  Eigen::Matrix3d last_R_;
  std::deque<Frame> frames_;
  RowMatrixX3d estimate_;
};

}  // namespace sasse
