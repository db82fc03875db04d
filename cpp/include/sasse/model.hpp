#pragma once
// SASSE inference (paper Sec. "6-DOF Camera Pose Prediction" and "Partition of
// Training Data").  A model is k parts, each a ridge regressor into r selected label
// columns plus the projection Z back to all L label columns, and a linear router that
// picks the part.  Training happens in Python; this is the embedded, allocation-free
// (per query) prediction path.
#include <Eigen/Core>

#include <array>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "sasse/codec.hpp"
#include "sasse/decode.hpp"
#include "sasse/encoding.hpp"
#include "sasse/pose.hpp"

namespace sasse {

struct ModelFile;  // sasse/format.hpp

using RowMatrixXf = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using RowMatrixXd = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

/// How weights (W, Z, router) are stored.  Computation is always float32.
enum class WeightStorage : std::uint8_t { float16 = 0, float32 = 1 };

/// Values of one pose in the model's rotation representation (sasse/encoding.hpp,
/// kRotations): 7 (quaternion, hemisphere: [q t]) or 12 (matrix: [R row-major, t]).
using PoseComponents = Eigen::VectorXd;

/// One part (cluster).  With C pose components (7, or 12 for the matrix rotation) and
/// L label columns (C b for ieee/gray/thermometer, C for continuous):
///   scores(x) = Z^T (W^T x + c) + mu,      W: d x r, c: r, Z: r x L, mu: L.
/// mu is the part's mean label row and c = -mean_x^T W, i.e. the unregularized
/// intercept of a ridge fit on centred data; constant label columns have zero Z columns
/// and come back exactly from mu.  lo/hi are the per-component training range (decode
/// clamp, and the fixed-point range of the gray code); center is the fallback pose.
struct Part {
  RowMatrixXf W;
  Eigen::VectorXf c;
  RowMatrixXf Z;
  Eigen::VectorXf mu;
  PoseComponents lo;      ///< C
  PoseComponents hi;      ///< C
  PoseComponents center;  ///< C
};

/// Everything a Model is made of.  Weights must already hold values of `storage`
/// (for float16: exactly representable in binary16).
struct ModelSpec {
  Encoding encoding = Encoding::ieee;
  Rotation rotation = Rotation::quaternion;  ///< what the components are (kRotations)
  int bits = 16;         ///< b, valid as the encoding's row says (sasse/encoding.hpp)
  Decoder decoder = Decoder::sign;  ///< scores -> words (sasse/decode.hpp)
  int dim = 0;           ///< d, descriptor length
  WeightStorage storage = WeightStorage::float32;
  /// (k-1) x (d+1).  Router score of part j < k-1 is router.row(j) . [x; 1]; part k-1
  /// scores 0.  The argmax (first on ties) equals one-vs-rest LinearSVC's argmax, since
  /// the rows are the OvR hyperplanes minus the last one.  Empty when k = 1.
  RowMatrixXf router;
  std::vector<Part> parts;
};

/// Descriptor the model expects (model-file header byte 26).  Parameters of
/// non-external kinds live in optional sections (e.g. a VLAD codebook).
enum class DescriptorKind : std::uint8_t { external = 0, vlad = 1, fisher = 2 };

/// A model-file section that the core does not interpret (optional, kept verbatim).
struct Section {
  std::string tag;  ///< four ASCII characters
  std::uint32_t flags = 0;
  std::vector<std::uint8_t> body;
  std::uint64_t offset = 0;  ///< absolute byte offset of the body in its file (0: not from a file)
};

/// Storage of a model in bytes.  weights_total = W + Z + router is the quantity of the
/// paper's Eq. final_storage, S = 8 (k r (d + 7b) + (k - 1)(d + 1)), when counted as
/// float64 (7b is L: 12b for the matrix rotation); biases (c, mu: float32) and bounds
/// (lo, hi, center: C float64 each) come on top.
struct StorageBreakdown {
  std::size_t W = 0, Z = 0, router = 0, biases = 0, bounds = 0, total = 0;
};

/// A pose with its confidence in (0, 1] (higher = more trustworthy; see
/// Model::confidence) and the part that predicted it.
struct Prediction {
  Pose pose;
  double confidence = 1.0;
  int part = 0;
};

/// A loaded model.  Weights are held as float32 whatever their storage type (float16
/// values widen exactly; on the machines measured, float32 kernels were twice as fast
/// as widening on every load).  All const members are safe to call concurrently.
namespace detail {
/// std::allocator whose value-initialization (vector::resize) leaves floats
/// uninitialized: buffers that are written whole right after (the padded weights the
/// file reader widens into) are then written once, not twice.
template <class T>
struct NoInitAllocator : std::allocator<T> {
  template <class U>
  struct rebind {
    using other = NoInitAllocator<U>;
  };
  NoInitAllocator() = default;
  template <class U>
  NoInitAllocator(const NoInitAllocator<U>&) noexcept {}
  template <class U>
  void construct(U* p) noexcept {
    ::new (static_cast<void*>(p)) U;
  }
  template <class U, class... A>
  void construct(U* p, A&&... a) {
    ::new (static_cast<void*>(p)) U(std::forward<A>(a)...);
  }
};
}  // namespace detail

class Model {
 public:
  /// Validates every shape and value; throws std::invalid_argument naming the field.
  /// The weights are moved in (pass std::move(spec) to avoid a copy).
  explicit Model(ModelSpec spec);

  /// Load a .sasse file (docs/model-format.md).  Throws sasse::FormatError naming the
  /// file, the byte offset, and what was expected vs found (sasse/format.hpp).
  static Model load(const std::string& path);
  /// Parse a model held in memory; `source` names it in errors.
  static Model from_bytes(const std::uint8_t* data, std::size_t size,
                          const std::string& source = "<memory>");

  /// JSON metadata of the file ("" if none), descriptor kind, uninterpreted sections.
  const std::string& metadata_json() const noexcept { return metadata_json_; }
  DescriptorKind descriptor_kind() const noexcept { return descriptor_; }
  const std::vector<Section>& extra_sections() const noexcept { return extra_; }

  int dim() const noexcept { return dim_; }
  int num_parts() const noexcept { return static_cast<int>(parts_.size()); }
  int bits() const noexcept { return bits_; }
  int label_dim() const noexcept { return label_dim_; }
  /// r of part p (columns kept by the embedding).
  int rank(int part) const;
  Encoding encoding() const noexcept { return encoding_; }
  Rotation rotation() const noexcept { return rotation_; }
  /// C, the pose components of the rotation representation (7 or 12).
  int num_components() const noexcept { return num_components_; }
  Decoder decoder() const noexcept { return decoder_; }
  WeightStorage storage() const noexcept { return storage_; }
  /// The model's arrays back in ModelSpec form (weights widened to float32).
  ModelSpec to_spec() const;
  /// Name of the kernel set in use ("avx2" or "portable"; env SASSE_KERNEL, kernels.hpp).
  const char* kernel_name() const noexcept;

  /// Part index for descriptor x (length d).  0 when k = 1.
  int route(const Eigen::Ref<const Eigen::VectorXf>& x) const;
  /// Label scores of x in part `part` (length L); bit j is 1 iff score j > 0.
  Eigen::VectorXf scores(const Eigen::Ref<const Eigen::VectorXf>& x, int part) const;
  /// Pose of descriptor x (length d, finite).  Never NaN: see decode_scores.
  Pose predict(const Eigen::Ref<const Eigen::VectorXf>& x) const;
  /// Same, from a raw pointer to `size` floats (size must equal dim()).
  Pose predict(const float* x, std::size_t size) const;
  /// Poses of the n rows of X (n x d).  Threads: min(num_threads or, if <= 0, the CPUs
  /// this process may use (affinity, cgroup quota), n / kMinRowsPerThread), from one
  /// persistent pool; one thread below 2 kMinRowsPerThread rows.
  PoseMatrix predict_batch(const Eigen::Ref<const RowMatrixXf>& X, int num_threads = 0) const;
  /// Same, written to out (n x 7 row-major, contiguous; the caller's buffer).
  void predict_batch_into(const Eigen::Ref<const RowMatrixXf>& X, double* out,
                          int num_threads = 0) const;
  /// Threads predict_batch uses for n rows (see there).
  static int batch_threads(Eigen::Index n, int num_threads);
  /// Rows a batch thread must have before a second thread is used (measured:
  /// docs/architecture.md, "Performance").
  static constexpr int kMinRowsPerThread = 64;
  /// Pose and confidence of descriptor x (length d, finite).
  Prediction predict_with_confidence(const Eigen::Ref<const Eigen::VectorXf>& x) const;
  Prediction predict_with_confidence(const float* x, std::size_t size) const;
  /// Poses (n x 7) of the rows of X, their confidences into `confidence` (n).
  PoseMatrix predict_batch_with_confidence(const Eigen::Ref<const RowMatrixXf>& X,
                                           Eigen::VectorXd& confidence, int num_threads = 0) const;
  /// Confidence in (0, 1] of a score row (length L) of part `part`:
  ///   confidence_from(u, m) = exp(-u) * (1 - exp(-2 m) / 2), floored at the smallest
  ///   normal double; m = router_margin (>= 0; +Inf when k = 1).  u is the encoding
  ///   row's uncertainty of its per-component terms (sasse/encoding.hpp):
  /// ieee / gray:  E_c = sum_j p(s_j) |g(w ^ bit_j) - g(w)|, the expected change of
  ///   component c if its bits flip with p(s) = flip_probability(s) (decode.hpp), w
  ///   the decoded word, g the safe value (NaN -> center, clamped to [lo, hi]);
  ///   thermometer: E_c = step * (sum of the rises of the scores);
  ///   u = |E_t| / span + 0.25 |E_q| / 2, plus for ieee / gray the score overshoot
  ///   sqrt(mean_j max(0, |s_j| - 2)^2) (the flip term is bounded; far-off descriptors
  ///   overshoot the +-1 labels by their scale).
  /// continuous:  u = defect(v_rot) + |v - clamp(v, lo, hi)| / span  (raw scores v;
  ///   defect = | |q| - 1 |, or ||M - proj(M)||_F / sqrt(3) for the matrix rotation).
  /// For the matrix rotation E_rot is scaled by 1 / (2 sqrt 2) (a quaternion change).
  /// span = |hi_t - lo_t| (at least 1e-6 m); a row with a non-finite score (float32
  /// overflow) has u = +Inf.  Measured in docs/architecture.md.
  double confidence(const float* scores, int part, double router_margin) const;
  /// Top router score minus the runner-up (the last part's implicit 0 included) for
  /// router scores of length k-1; +Inf when k = 1.
  double router_margin(const float* router_scores) const;

  /// Route and score every row: parts (n) and scores (n x L), for testing and analysis.
  void decision_batch(const Eigen::Ref<const RowMatrixXf>& X, Eigen::VectorXi& parts,
                      RowMatrixXf& scores) const;
  /// Safe decode of one score row (length L) of part `part`: decoder -> words ->
  /// values; NaN becomes center, +-Inf and out-of-range values are clamped into
  /// [lo, hi]; then the rotation row's to_quaternion: the quaternion renormalized, or
  /// the 9 matrix entries projected onto SO(3) (SVD, det +1) and converted (center's
  /// rotation if the norm is below 1e-6); qw >= 0.
  Pose decode_scores(const float* scores, int part) const;
  /// Word of component c (0..C-1) of a score row of part `part` under the model's
  /// decoder (encodings that decode words: ieee, gray; 0 for the others).
  std::uint64_t decode_word(const float* scores, int part, int c) const;
  /// Safe value of word w of component c (ieee/gray): decoded, NaN -> center, clamped
  /// into [lo, hi].  Throws std::invalid_argument for an encoding without words.
  double safe_word_value(std::uint64_t w, int part, int c) const;

  /// Bytes of each stored array; as_float64 counts W, Z and router at 8 bytes each.
  StorageBreakdown storage_bytes(bool as_float64 = false) const;

 private:
  /// check_half_exact: float16 storage requires half-exact W, Z and router.
  /// w_deferred: the parts' W are absent (0 x 0); the caller fills w_ (the file reader
  /// widens them straight into the padded layout, format.cpp).
  Model(ModelSpec spec, bool check_half_exact, bool w_deferred = false);
  /// A model from a parsed file whose parts' W were left in `data` (`size` bytes) at
  /// byte offsets `w_at` (one per part; widened and checked here).
  static Model from_file(ModelFile&& file, const std::string& source, const std::uint8_t* data,
                         std::size_t size, const std::vector<std::size_t>& w_at);

  /// A row-major matrix whose rows start 32-byte aligned (row stride a multiple of 8
  /// floats): no load of the kernels splits a cache line.  data() is recomputed from the
  /// buffer, so copies stay aligned.
  struct PaddedRows {
    std::vector<float, detail::NoInitAllocator<float>> buf;
    int rows = 0, cols = 0, ld = 0;
    const float* data() const noexcept;
    PaddedRows() = default;
    PaddedRows(PaddedRows&&) noexcept = default;  // the buffer moves: data() keeps its offset
    PaddedRows& operator=(PaddedRows&&) noexcept = default;
    /// A copy lays the rows out again from the new buffer's own 32-byte boundary (an
    /// element-wise copy of buf would shift them when the two buffers' alignments differ).
    PaddedRows(const PaddedRows& other);
    PaddedRows& operator=(const PaddedRows& other);
  };
  static PaddedRows pad(const Eigen::Ref<const RowMatrixXf>& W);
  /// rows x cols, uninitialized but for the padding columns (zero).
  static PaddedRows padded(int rows, int cols);
  static float* row(PaddedRows& P, int i) noexcept {
    return const_cast<float*>(P.data()) + static_cast<std::size_t>(i) * P.ld;
  }
  /// out = bias + X B for nq rows of X (B row-major: the kernels' layout).
  static void product(const RowMatrixXf& B, const float* X, std::size_t ldx, int nq,
                      const float* bias, float* out, std::size_t ldo);
  static void product(const PaddedRows& B, const float* X, std::size_t ldx, int nq,
                      const float* bias, float* out, std::size_t ldo);
  void score_into(const float* x, int part, float* y_scratch, float* s_out) const;
  int route_ptr(const float* x, double* margin = nullptr) const;
  PoseMatrix predict_rows(const Eigen::Ref<const RowMatrixXf>& X, double* confidence,
                          int num_threads) const;
  // X checked; out n x 7 row-major, confidence n or null.
  void predict_rows_into(const Eigen::Ref<const RowMatrixXf>& X, double* out, double* confidence,
                         int num_threads) const;
  int argmax_route(const float* router_scores) const;
  /// What the encoding row's functions see of component c of part `part`.
  ComponentContext context(int part, int c) const;

  Encoding encoding_ = Encoding::ieee;
  const EncodingInfo* info_ = nullptr;  // the row of encoding_
  Rotation rotation_ = Rotation::quaternion;
  const RotationInfo* rot_ = nullptr;  // the row of rotation_
  int num_components_ = 7;
  Decoder decoder_ = Decoder::sign;
  // Range decoder of an encoding with a word_range: the admissible words of each
  // part's C components.
  std::vector<std::array<WordRange, kMaxComponents>> ranges_;
  int bits_ = 0, dim_ = 0, label_dim_ = 0;
  WeightStorage storage_ = WeightStorage::float32;
  std::vector<Part> parts_;     // W moved into w_ (empty here; to_spec puts it back)
  std::vector<PaddedRows> w_;   // W of each part, padded rows (measured: d = 1024, r = 50,
                                // 1.8 instead of 2.6 us for W^T x, docs/architecture.md)
  PaddedRows router_;         // (k-1) x d: router hyperplanes (dot products per query)
  Eigen::VectorXf router_b_;  // k-1
  std::string metadata_json_;
  DescriptorKind descriptor_ = DescriptorKind::external;
  std::vector<Section> extra_;
};

/// Upper bound of L, the label columns of one part: 12 components * 64.
inline constexpr int kMaxLabelDim = kMaxComponents * 64;

}  // namespace sasse
