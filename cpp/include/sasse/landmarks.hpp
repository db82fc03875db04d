#pragma once
// Landmark map refinement of the SASSE pose.  A map holds n landmarks:
// world positions and local-feature descriptors product-quantized (PQ, Jegou et al.
// 2011) into m sub-space codes of one byte each.  A query matches its descriptors to
// the landmarks by asymmetric-distance (ADC) 2-NN search with Lowe's ratio test,
// optionally only against the landmarks visible from the SASSE prior pose, then runs
// LO-RANSAC P3P + LM (sasse/absolute_pose.hpp).  When too few inliers remain the
// prior is returned, flagged as not refined.
#include <Eigen/Core>

#include <cstdint>
#include <optional>
#include <vector>

#include "sasse/absolute_pose.hpp"
#include "sasse/model.hpp"
#include "sasse/sections.hpp"

namespace sasse {

using RowMatrixX3f = Eigen::Matrix<float, Eigen::Dynamic, 3, Eigen::RowMajor>;
using CodeMatrix = Eigen::Matrix<std::uint8_t, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

/// PQ codebook: m sub-quantizers of ks <= 256 centroids each over dsub = d / m
/// consecutive descriptor dimensions.  centroids: m*ks rows x dsub, row j*ks + c is
/// centroid c of sub-space j.
class PqCodebook {
 public:
  /// Throws std::invalid_argument unless m >= 1, 1 <= ks <= 256, centroids has m*ks
  /// rows and >= 1 column and is finite.
  PqCodebook(int m, int ks, const Eigen::Ref<const RowMatrixXf>& centroids);
  int m() const { return m_; }
  int ks() const { return ks_; }
  int dsub() const { return dsub_; }
  int dim() const { return m_ * dsub_; }
  const RowMatrixXf& centroids() const { return centroids_; }
  /// Codes (n x m) of descriptors X (n x dim): nearest centroid per sub-space.
  CodeMatrix encode(const Eigen::Ref<const RowMatrixXf>& X) const;
  /// ADC table (m x ks) of a descriptor x (dim): T(j, c) = ||x_j - centroid_jc||^2.
  RowMatrixXf distance_table(const float* x) const;

 private:
  int m_, ks_, dsub_;
  RowMatrixXf centroids_;
};

/// 2-NN result per query row: indices (-1 when fewer candidates) and squared ADC distances.
struct NeighborPairs {
  Eigen::Matrix<std::int64_t, Eigen::Dynamic, 2, Eigen::RowMajor> index;
  Eigen::Matrix<float, Eigen::Dynamic, 2, Eigen::RowMajor> sq_distance;
};

/// Nearest landmarks looked at for a spatially distinct second neighbour.
inline constexpr int kDistinctNeighbours = 8;

/// ADC 2-NN of queries Q (q x dim) among the coded landmarks (n x m) restricted to
/// `candidates` (indices into the codes; empty: all).  Ties keep the lower index.
///
/// With `positions` (n x 3) and `separation` > 0 (metres) the second neighbour is the
/// nearest landmark farther than `separation` from the first, so that landmarks of one
/// physical point (kept from several training views) do not veto each other in the
/// ratio test.  It is looked for among the kDistinctNeighbours nearest; when all of
/// those are within `separation` of the first, the last of them stands in (its distance
/// is a lower bound on the true one: a stricter ratio test).  When fewer candidates
/// exist and none is far enough, the second is -1 at infinite distance (the match is
/// unambiguous: LandmarkMap::localize keeps it).  A candidate listed twice counts once.
/// Throws std::invalid_argument unless separation is finite and >= 0, positions (when
/// given; required for separation > 0) have one finite row per landmark.
NeighborPairs pq_search_2nn(const PqCodebook& codebook, const Eigen::Ref<const CodeMatrix>& codes,
                            const Eigen::Ref<const RowMatrixXf>& Q,
                            const std::vector<std::int64_t>& candidates = {},
                            const RowMatrixX3f* positions = nullptr, float separation = 0.0f);

struct LandmarkQueryOptions {
  /// Keep a match when d1 < ratio * d2 (distances, not squared).  ratio and separation
  /// were chosen on validation frames of the built-in hall (bench/choose_matcher.py,
  /// docs/results.md): the best mean share within 5 cm / 5 deg over three PQ layouts,
  /// 0.71 against 0.49 for Lowe's 0.8 with the plain second neighbour.  Re-run at the
  /// final map budget, ratio 0.95 still ranks first (0.65-0.66 for every separation);
  /// the separation matters at ratios <= 0.9 (0.64 against 0.57 at 0.9).
  float ratio = 0.95f;
  /// Metres: the ratio test's second neighbour is the nearest landmark this far from
  /// the first (pq_search_2nn); 0: the plain second nearest.  0 by the tie rule on that
  /// committed grid (docs/results/choose-matcher-hall.json): at ratio 0.95 every
  /// separation of 0-0.5 m is within one standard error of the best (0.660 on 300
  /// frames, SE 0.027), so the simplest, none, is the default.
  float separation = 0.0f;
  bool restrict_to_prior = true;      ///< match only landmarks visible from the prior
  /// With restrict_to_prior: a query that falls back is matched again against every
  /// landmark (a prior off by more than the margin); stage times add up.
  bool retry_all = true;
  double visibility_margin = 0.5;     ///< image border margin, fraction of width/height
  double max_depth = 50.0;            ///< metres; landmarks farther from the prior are skipped
  int image_width = 0, image_height = 0;  ///< needed by restrict_to_prior (pixels)
  int min_inliers = 12;               ///< fewer: fall back to the prior
  /// A smaller share of the matches as inliers (num_inliers / num_matches): fall back.
  /// With min_inliers, the acceptance that a file's map search chose on validation
  /// (Localizer.default_options applies it); 0 accepts on the count alone.
  double min_inlier_ratio = 0.0;
  RansacOptions ransac;
};

struct LandmarkQueryResult {
  Pose pose;              ///< refined pose, or the prior when !refined
  bool refined = false;
  bool retried_all = false;  ///< the restricted query fell back and all landmarks were tried
  int num_candidates = 0;  ///< landmarks searched
  int num_matches = 0;     ///< matches passing the ratio test
  int num_inliers = 0;
  double inlier_ratio = 0.0;  ///< num_inliers / num_matches
  /// In [0, 1): (1 - exp(-num_inliers / 20)) * inlier_ratio; 0 when not refined.
  double confidence = 0.0;
  double seconds_matching = 0.0, seconds_ransac = 0.0;
};

/// Landmarks: positions (n x 3, metres, world) and their PQ codes (n x m), or for a
/// binary kind their raw bits (n x m bytes, LandmarkMap::binary).
class LandmarkMap {
 public:
  LandmarkMap(RowMatrixX3f positions, CodeMatrix codes, PqCodebook codebook);
  /// A map of binary descriptors: bits (n x m bytes, numpy.packbits order), matched by
  /// Hamming 2-NN (hamming_search_2nn); queries give the D = 8 m bits as 0 / 1 floats.
  static LandmarkMap binary(RowMatrixX3f positions, CodeMatrix bits);
  Eigen::Index size() const { return positions_.rows(); }
  const RowMatrixX3f& positions() const { return positions_; }
  const CodeMatrix& codes() const { return codes_; }
  bool is_binary() const { return !codebook_.has_value(); }
  /// Descriptor length D of the queries: the codebook's, or 8 m bits.
  int dim() const { return codebook_ ? codebook_->dim() : static_cast<int>(8 * codes_.cols()); }
  /// Throws std::invalid_argument for a binary map (it has none).
  const PqCodebook& codebook() const;

  /// Indices of landmarks that project within the image grown by margin*size on each
  /// side, in front of the camera at a depth in (0, max_depth], from `prior`.
  std::vector<std::int64_t> visible(const Pose& prior, const CameraIntrinsics& K, int width,
                                    int height, double margin, double max_depth) const;

  /// Refine `prior` from keypoints (q x 2 pixels) with descriptors (q x dim).  Throws
  /// std::invalid_argument on shape mismatch, non-finite input, bad options.
  LandmarkQueryResult localize(const Eigen::Ref<const RowMatrixX2d>& keypoints,
                               const Eigen::Ref<const RowMatrixXf>& descriptors,
                               const CameraIntrinsics& K, const Pose& prior,
                               const LandmarkQueryOptions& options = {}) const;

 private:
  LandmarkQueryResult localize_once(const Eigen::Ref<const RowMatrixX2d>& keypoints,
                                    const Eigen::Ref<const RowMatrixXf>& descriptors,
                                    const CameraIntrinsics& K, const Pose& prior,
                                    const LandmarkQueryOptions& options, bool restrict) const;
  LandmarkMap(RowMatrixX3f positions, CodeMatrix codes, std::optional<PqCodebook> codebook);
  // ADC (PQ) or Hamming (binary) 2-NN of the descriptors among `candidates`.
  NeighborPairs search_2nn(const Eigen::Ref<const RowMatrixXf>& descriptors,
                           const std::vector<std::int64_t>& candidates, float separation) const;
  RowMatrixX3f positions_;
  CodeMatrix codes_;
  std::optional<PqCodebook> codebook_;  ///< none: binary descriptors
};

// ---- binary descriptors (cpp/src/binary_landmarks.cpp)

/// Bits (n x D, each 0 or 1, D a multiple of 8) packed to n x D/8 bytes, most
/// significant bit first (numpy.packbits).  Throws std::invalid_argument otherwise.
CodeMatrix pack_bits(const Eigen::Ref<const RowMatrixXf>& bits);

/// Hamming 2-NN of packed queries Q (q x m bytes) among packed landmarks (n x m), with
/// the candidates, ties and spatially distinct second neighbour of pq_search_2nn.
/// sq_distance holds the Hamming distances: the squared Euclidean distances of the
/// unpacked bits, so LandmarkMap::localize's ratio test reads as for PQ.
NeighborPairs hamming_search_2nn(const Eigen::Ref<const CodeMatrix>& codes, const Eigen::Ref<const CodeMatrix>& Q,
                                 const std::vector<std::int64_t>& candidates = {},
                                 const RowMatrixX3f* positions = nullptr, float separation = 0.0f);

/// Section tags of the landmark map in a model file (from the section table).
inline constexpr const char* kCameraSectionTag = section_tag(SectionId::camera);
inline constexpr const char* kCodebookSectionTag = section_tag(SectionId::pq_codebook);
inline constexpr const char* kLandmarksSectionTag = section_tag(SectionId::landmarks);

/// A model file's landmark map: the map, the camera and the query features' settings.
struct StoredLandmarkMap {
  LandmarkMap map;
  CameraIntrinsics K;
  int width = 0, height = 0;
  int feature_kind = 5;  ///< a local-feature table code; 5: the map's RootSIFT
  int max_features = 0;
  /// The whole mapping camera of CAMK (model, size, distortion); K, width and height
  /// above are its pinhole part and size.  Always set by landmarks_from_model.
  std::optional<Camera> camera;
};

/// The landmark map of a model (its CAMK, LMPQ and LMKS sections, parsed by the section
/// table's parsers), or std::nullopt when it has no LMKS section.  Float16 positions
/// (relative to the stored centre) and centroids are decoded with half_to_float.  A
/// loaded model was validated at load; otherwise a malformed section throws FormatError
/// naming the tag, the field and its byte offset.
std::optional<StoredLandmarkMap> landmarks_from_model(const Model& model);

}  // namespace sasse
