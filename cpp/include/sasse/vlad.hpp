#pragma once
// VLAD aggregation of local image descriptors (Jegou et al. 2010; intra-normalization
// from Arandjelovic & Zisserman 2013), the global descriptor the SASSE paper evaluates
// (K = 8 codewords of SIFT, d = K * 128 = 1024).  The codebook is fitted in Python
// (sasse.features.VLAD) and stored in the model file's optional 'VLAD' section
// (docs/model-format.md), so an embedded user goes from local descriptors to a pose:
//   Model m = Model::load(path); VladEncoder v = VladEncoder::from_model(m);
//   Pose p = m.predict(v.encode(local_descriptors));
#include <Eigen/Core>

#include <cstddef>
#include <cstdint>
#include <vector>

#include "sasse/local_features.hpp"
#include "sasse/model.hpp"
#include "sasse/sections.hpp"

namespace sasse {

/// Four-byte tag of the VLAD section in a model file (from the section table).
inline constexpr const char* kVladSectionTag = section_tag(SectionId::vlad);

/// Post-processing steps of VLAD, applied in this order after residual aggregation.
struct VladOptions {
  bool intra_norm = true;  ///< L2-normalize each codeword's residual block
  bool power_norm = true;  ///< v <- sign(v) sqrt(|v|), elementwise
  bool l2_norm = true;     ///< v <- v / ||v||_2 (skipped for the zero vector)
};

/// VLAD of n local descriptors X (n x D, row-major) against K codewords C (K x D):
///   v_k = sum_{i : a(i) = k} (x_i - c_k),  a(i) = argmin_k ||x_i - c_k||^2 (lowest k on
///   ties), then the steps of `opt`.  out: K * D floats, block k at [k D, (k+1) D).
///   n = 0 (no keypoints) gives the zero vector.  Allocates only K floats.
void vlad_aggregate(const float* X, std::size_t n, const float* C, int K, int D,
                    const VladOptions& opt, float* out);

/// A codebook with its options; encode() is const and thread-safe.
class VladEncoder {
 public:
  /// codebook: K x D, finite, K >= 1, D >= 1; local (a code of the local-feature
  /// table, sasse/local_features.hpp), max_features (0 = no cap, at most 2^24) and
  /// orb_levels (1..32) describe the local features the codebook was trained on (for
  /// the caller's extractor; not used by encode).  Throws std::invalid_argument.
  VladEncoder(RowMatrixXf codebook, VladOptions options, std::uint32_t local = 0, int max_features = 0,
              int orb_levels = 8);

  /// The encoder of a parsed 'VLAD' section (parse_vlad, sasse/sections.hpp).
  explicit VladEncoder(const VladSection& section);
  /// Parse a 'VLAD' section body (docs/model-format.md) through the section table's
  /// parser.  Throws FormatError naming the field and its offset in the body.
  static VladEncoder from_section(const std::uint8_t* body, std::size_t size);
  /// The encoder stored in a loaded model; throws std::invalid_argument if the model
  /// has no 'VLAD' section (its K * D = d was checked at load).
  static VladEncoder from_model(const Model& model);
  /// The section body that from_section() reads.
  std::vector<std::uint8_t> to_section() const;

  int num_clusters() const noexcept { return static_cast<int>(codebook_.rows()); }
  int local_dim() const noexcept { return static_cast<int>(codebook_.cols()); }
  int dim() const noexcept { return num_clusters() * local_dim(); }
  const RowMatrixXf& codebook() const noexcept { return codebook_; }
  const VladOptions& options() const noexcept { return options_; }
  std::uint32_t local_kind() const noexcept { return local_; }
  int max_features() const noexcept { return max_features_; }
  int orb_levels() const noexcept { return orb_levels_; }

  /// VLAD (length K * D) of local descriptors X (n x D); see vlad_aggregate.
  Eigen::VectorXf encode(const Eigen::Ref<const RowMatrixXf>& X) const;
  /// Same into out (K * D floats).
  void encode(const float* X, std::size_t n, float* out) const;

 private:
  RowMatrixXf codebook_;
  Eigen::VectorXf half_norms_;   // -||c_k||^2 / 2
  void (*accumulate_)(const float*, std::size_t, const float*, const float*, int, int, float*) = nullptr;
  VladOptions options_;
  std::uint32_t local_;
  int max_features_;
  int orb_levels_;
};

}  // namespace sasse
