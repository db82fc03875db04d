#include "sasse/model.hpp"

#include <Eigen/LU>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <exception>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

#include "kernels.hpp"
#include "thread_pool.hpp"

namespace sasse {
namespace {

std::string shape(Eigen::Index r, Eigen::Index c) {
  return "(" + std::to_string(r) + ", " + std::to_string(c) + ")";
}

[[noreturn]] void fail(const std::string& msg) { throw std::invalid_argument(msg); }

template <class M>
bool all_finite(const M& m) {
  return m.allFinite();
}

bool is_half_exact(float v) { return half_to_float(float_to_half(v)) == v || std::isnan(v); }

void check_pose_field(const PoseComponents& p, int n, const std::string& name) {
  if (p.size() != n) fail(name + " must have " + std::to_string(n) + " entries, got " + std::to_string(p.size()));
  if (!p.allFinite()) fail(name + " must be finite");
}

}  // namespace

Model::Model(ModelSpec spec) : Model(std::move(spec), true) {}

Model::Model(ModelSpec s, bool check_half_exact, bool w_deferred)
    : encoding_(s.encoding), rotation_(s.rotation), decoder_(s.decoder), bits_(s.bits), dim_(s.dim),
      storage_(s.storage) {
  detail::best_kernels();  // a bad SASSE_KERNEL value is reported here, not at predict
  info_ = find_encoding(static_cast<std::uint8_t>(s.encoding));
  if (!info_) fail("unknown encoding " + std::to_string(static_cast<int>(s.encoding)));
  if (!valid_bits(*info_, s.bits))
    fail(std::string(info_->name) + " encoding needs bits in " + bits_rule_text(*info_) + ", got " +
         std::to_string(s.bits));
  rot_ = find_rotation(static_cast<std::uint8_t>(s.rotation));
  if (!rot_) fail("unknown rotation " + std::to_string(static_cast<int>(s.rotation)));
  num_components_ = 3 + rot_->components;
  const int nr = rot_->components, nc = num_components_;
  label_dim_ = nc * info_->label_width(s.bits);
  if (s.dim < 1 || s.dim > (1 << 24))
    fail("dim must be in [1, 2^24], got " + std::to_string(s.dim));
  if (s.decoder != Decoder::sign && s.decoder != Decoder::range)
    fail("unknown decoder " + std::to_string(static_cast<int>(s.decoder)));
  if (s.storage != WeightStorage::float16 && s.storage != WeightStorage::float32)
    fail("unknown weight storage " + std::to_string(static_cast<int>(s.storage)));
  const int k = static_cast<int>(s.parts.size());
  if (k < 1) fail("a model needs at least one part, got 0");
  const Eigen::Index want_rows = k - 1;
  if (k == 1 ? s.router.size() != 0
             : (s.router.rows() != want_rows || s.router.cols() != s.dim + 1))
    fail("router must have shape " + shape(want_rows, k == 1 ? 0 : s.dim + 1) + " for " +
         std::to_string(k) + " parts, got " + shape(s.router.rows(), s.router.cols()));
  if (!all_finite(s.router)) fail("router must be finite");
  const bool half = check_half_exact && s.storage == WeightStorage::float16;
  auto check_storage = [&](const RowMatrixXf& m, const std::string& name) {
    if (!all_finite(m)) fail(name + " must be finite");
    if (half && !m.unaryExpr([](float v) { return is_half_exact(v) ? 0.0f : 1.0f; })
                    .isZero())
      fail(name + " holds values that are not float16 while storage is float16");
  };
  check_storage(s.router, "router");

  for (int p = 0; p < k; ++p) {
    const Part& part = s.parts[p];
    const std::string at = "part " + std::to_string(p) + ": ";
    // A deferred W (the file reader's) has r = c.size() columns by construction.
    const Eigen::Index r = w_deferred ? part.c.size() : part.W.cols();
    if (w_deferred ? (part.W.size() != 0 || r < 1 || r > label_dim_)
                   : (part.W.rows() != s.dim || r < 1 || r > label_dim_))
      fail(at + "W must have shape (" + std::to_string(s.dim) + ", r) with 1 <= r <= " +
           std::to_string(label_dim_) + ", got " + shape(part.W.rows(), part.W.cols()));
    if (part.c.size() != r)
      fail(at + "c must have " + std::to_string(r) + " entries, got " +
           std::to_string(part.c.size()));
    if (part.Z.rows() != r || part.Z.cols() != label_dim_)
      fail(at + "Z must have shape " + shape(r, label_dim_) + ", got " +
           shape(part.Z.rows(), part.Z.cols()));
    if (part.mu.size() != label_dim_)
      fail(at + "mu must have " + std::to_string(label_dim_) + " entries, got " +
           std::to_string(part.mu.size()));
    if (!w_deferred) check_storage(part.W, at + "W");
    check_storage(part.Z, at + "Z");
    if (!all_finite(part.c) || !all_finite(part.mu)) fail(at + "c and mu must be finite");
    check_pose_field(part.lo, nc, at + "lo");
    check_pose_field(part.hi, nc, at + "hi");
    check_pose_field(part.center, nc, at + "center");
    if ((part.lo.array() > part.hi.array()).any()) fail(at + "lo must be <= hi");
    // Entries of unit quaternions and of rotation matrices lie in [-1, 1]; wider bounds
    // could only come from a corrupt file and would let the clamped rotation overflow.
    const std::string rb = "[0:" + std::to_string(nr) + "]";
    if ((part.lo.head(nr).array() < -1.0 - 1e-6).any() || (part.hi.head(nr).array() > 1.0 + 1e-6).any())
      fail(at + "rotation bounds lo" + rb + ", hi" + rb + " must lie in [-1, 1]");
    if (nr == 4 && std::abs(part.center.head<4>().norm() - 1.0) > 1e-6)
      fail(at + "center quaternion must have unit norm");
    if (nr == 9) {
      const Eigen::Matrix<double, 3, 3, Eigen::RowMajor> R(part.center.head<9>().data());
      if (!(((R.transpose() * R) - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff() <= 1e-6) ||
          !(R.determinant() > 0.0))
        fail(at + "center rotation matrix must be a rotation (R^T R = I, det R = 1)");
    }
  }

  if (k > 1) {
    router_ = pad(s.router.leftCols(s.dim));
    router_b_ = s.router.col(s.dim);
  }
  parts_ = std::move(s.parts);
  w_.resize(parts_.size());
  if (!w_deferred)
    for (std::size_t p = 0; p < parts_.size(); ++p) {
      w_[p] = pad(parts_[p].W);
      parts_[p].W.resize(0, 0);
    }
  // Only encodings with a word_range need the admissible words (ieee): every gray word
  // decodes into [lo, hi], so range decoding is sign decoding there.
  if (info_->word_range && decoder_ == Decoder::range) {
    ranges_.resize(parts_.size());
    for (std::size_t p = 0; p < parts_.size(); ++p)
      for (int c = 0; c < num_components_; ++c)
        ranges_[p][c] = info_->word_range(parts_[p].lo[c], parts_[p].hi[c], bits_);
  }
}

void Model::product(const RowMatrixXf& B, const float* X, std::size_t ldx, int nq,
                    const float* bias, float* out, std::size_t ldo) {
  detail::best_kernels().gemm(B.data(), static_cast<std::size_t>(B.cols()),
                              static_cast<int>(B.rows()), static_cast<int>(B.cols()), X, ldx, nq,
                              bias, out, ldo);
}

Model::PaddedRows Model::padded(int rows, int cols) {
  PaddedRows P;
  P.rows = rows;
  P.cols = cols;
  P.ld = (cols + 7) / 8 * 8;
  P.buf.resize(static_cast<std::size_t>(rows) * P.ld + 8);  // uninitialized (NoInitAllocator)
  if (P.ld != cols)
    for (int i = 0; i < rows; ++i) std::fill(row(P, i) + cols, row(P, i) + P.ld, 0.0f);
  return P;
}

Model::PaddedRows Model::pad(const Eigen::Ref<const RowMatrixXf>& W) {
  PaddedRows P = padded(static_cast<int>(W.rows()), static_cast<int>(W.cols()));
  for (int i = 0; i < P.rows; ++i)
    for (int j = 0; j < P.cols; ++j) row(P, i)[j] = W(i, j);
  return P;
}

Model::PaddedRows::PaddedRows(const PaddedRows& other)
    : rows(other.rows), cols(other.cols), ld(other.ld) {
  buf.resize(other.buf.size());
  const std::size_t n = static_cast<std::size_t>(rows) * ld;  // rows, padding included
  if (n) std::copy(other.data(), other.data() + n, const_cast<float*>(data()));
}

Model::PaddedRows& Model::PaddedRows::operator=(const PaddedRows& other) {
  if (this != &other) *this = PaddedRows(other);
  return *this;
}

const float* Model::PaddedRows::data() const noexcept {
  // std::vector's storage is at least 4-byte aligned: step to the next 32-byte boundary
  // (buf holds 8 floats of slack).
  const auto a = reinterpret_cast<std::uintptr_t>(buf.data());
  return buf.data() + ((32 - a % 32) % 32) / sizeof(float);
}

void Model::product(const PaddedRows& B, const float* X, std::size_t ldx, int nq,
                    const float* bias, float* out, std::size_t ldo) {
  detail::best_kernels().gemm(B.data(), static_cast<std::size_t>(B.ld), B.rows, B.cols, X, ldx, nq,
                              bias, out, ldo);
}

int Model::rank(int part) const {
  if (part < 0 || part >= num_parts())
    fail("part must be in [0, " + std::to_string(num_parts()) + "), got " + std::to_string(part));
  return w_[part].cols;
}

ModelSpec Model::to_spec() const {
  ModelSpec s;
  s.encoding = encoding_;
  s.rotation = rotation_;
  s.bits = bits_;
  s.decoder = decoder_;
  s.dim = dim_;
  s.storage = storage_;
  if (num_parts() > 1) {
    s.router.resize(num_parts() - 1, dim_ + 1);
    for (int j = 0; j < num_parts() - 1; ++j)
      for (int i = 0; i < dim_; ++i) s.router(j, i) = router_.data()[static_cast<std::size_t>(j) * router_.ld + i];
    s.router.col(dim_) = router_b_;
  }
  s.parts = parts_;
  for (std::size_t p = 0; p < parts_.size(); ++p) {
    const PaddedRows& P = w_[p];
    s.parts[p].W.resize(P.rows, P.cols);
    for (int i = 0; i < P.rows; ++i)
      std::copy(P.data() + i * P.ld, P.data() + i * P.ld + P.cols, s.parts[p].W.row(i).data());
  }
  return s;
}

const char* Model::kernel_name() const noexcept { return detail::best_kernels().name; }

int Model::argmax_route(const float* sc) const {
  const int km1 = num_parts() - 1;
  int best = km1;  // implicit last part, score 0; first index wins ties
  float best_s = 0.0f;
  for (int j = 0; j < km1; ++j) {
    if (sc[j] > best_s || (sc[j] == best_s && j < best)) {
      best = j;
      best_s = sc[j];
    }
  }
  return best;
}

double Model::router_margin(const float* sc) const {
  const int km1 = num_parts() - 1;
  if (km1 == 0) return std::numeric_limits<double>::infinity();
  double top = 0.0, second = -std::numeric_limits<double>::infinity();  // implicit last part: 0
  for (int j = 0; j < km1; ++j) {
    const double v = sc[j];
    if (v > top) {
      second = top;
      top = v;
    } else if (v > second) {
      second = v;
    }
  }
  return top - second;
}

int Model::route_ptr(const float* x, double* margin) const {
  const int km1 = num_parts() - 1;
  if (km1 == 0) {
    if (margin) *margin = std::numeric_limits<double>::infinity();
    return 0;
  }
  std::array<float, 64> small;
  std::vector<float> big;
  float* sc = small.data();
  if (km1 > static_cast<int>(small.size())) {
    big.resize(km1);
    sc = big.data();
  }
  detail::best_kernels().dot(router_.data(), static_cast<std::size_t>(router_.ld), km1, dim_, x,
                             router_b_.data(), sc);
  if (margin) *margin = router_margin(sc);
  return argmax_route(sc);
}

void Model::score_into(const float* x, int part, float* y, float* s_out) const {
  const Part& p = parts_[part];
  product(w_[part], x, 0, 1, p.c.data(), y, 0);
  product(p.Z, y, 0, 1, p.mu.data(), s_out, 0);
}

namespace {
void check_vector(const float* x, std::size_t size, int d) {
  if (size != static_cast<std::size_t>(d))
    fail("x must have " + std::to_string(d) + " elements, got " + std::to_string(size));
  if (!detail::best_kernels().all_finite(x, size)) fail("x must be finite (found NaN or Inf)");
}
void check_vector(const Eigen::Ref<const Eigen::VectorXf>& x, int d) {
  check_vector(x.data(), static_cast<std::size_t>(x.size()), d);
}
void check_batch(const Eigen::Ref<const RowMatrixXf>& X, int d) {
  if (X.cols() != d)
    fail("X must have shape (n, " + std::to_string(d) + "), got " + shape(X.rows(), X.cols()));
  const auto finite = detail::best_kernels().all_finite;
  for (Eigen::Index i = 0; i < X.rows(); ++i)
    if (!finite(X.row(i).data(), static_cast<std::size_t>(d)))
      fail("X must be finite: row " + std::to_string(i) + " holds NaN or Inf");
}
}  // namespace

int Model::route(const Eigen::Ref<const Eigen::VectorXf>& x) const {
  check_vector(x, dim_);
  return route_ptr(x.data());
}

Eigen::VectorXf Model::scores(const Eigen::Ref<const Eigen::VectorXf>& x, int part) const {
  check_vector(x, dim_);
  if (part < 0 || part >= num_parts())
    fail("part must be in [0, " + std::to_string(num_parts()) + "), got " +
         std::to_string(part));
  std::array<float, kMaxLabelDim> y;
  Eigen::VectorXf s(label_dim_);
  score_into(x.data(), part, y.data(), s.data());
  return s;
}

Pose Model::predict(const Eigen::Ref<const Eigen::VectorXf>& x) const {
  return predict(x.data(), static_cast<std::size_t>(x.size()));
}

Pose Model::predict(const float* x, std::size_t size) const {
  check_vector(x, size, dim_);
  const int part = route_ptr(x);
  std::array<float, kMaxLabelDim> y;
  std::array<float, kMaxLabelDim> s;
  score_into(x, part, y.data(), s.data());
  return decode_scores(s.data(), part);
}

Prediction Model::predict_with_confidence(const Eigen::Ref<const Eigen::VectorXf>& x) const {
  return predict_with_confidence(x.data(), static_cast<std::size_t>(x.size()));
}

Prediction Model::predict_with_confidence(const float* x, std::size_t size) const {
  check_vector(x, size, dim_);
  double margin;
  Prediction out;
  out.part = route_ptr(x, &margin);
  std::array<float, kMaxLabelDim> y;
  std::array<float, kMaxLabelDim> s;
  score_into(x, out.part, y.data(), s.data());
  out.pose = decode_scores(s.data(), out.part);
  out.confidence = confidence(s.data(), out.part, margin);
  return out;
}

namespace {
constexpr double kMinSpan = 1e-6;  // metres: a part trained on one position
constexpr double kInf = std::numeric_limits<double>::infinity();
// |s| at which flip_probability reaches its cap of 1/2 as scores overshoot the labels
// (+-1): beyond it the flip term of a word encoding grows no more.
constexpr double kFlipSaturation = 2.0;

// RMS over the L scores of max(0, |s_j| - 2): how far a word encoding's scores
// extrapolate past the point where its flip term saturates.  0 for 97-99 % of
// ordinary queries (docs/architecture.md, "Decoders and confidence").
double score_overshoot(const float* s, int L) {
  double e2 = 0.0;
  for (int j = 0; j < L; ++j) {
    const double e = std::fabs(static_cast<double>(s[j])) - kFlipSaturation;
    if (e > 0.0) e2 += e * e;
  }
  return std::sqrt(e2 / L);
}
}  // namespace

ComponentContext Model::context(int part, int c) const {
  const Part& p = parts_[part];
  return {bits_, p.lo[c], p.hi[c], p.center[c], ranges_.empty() ? nullptr : &ranges_[part][c]};
}

double Model::confidence(const float* s, int part, double margin) const {
  const Part& p = parts_[part];
  const double span = std::max((p.hi.tail<3>() - p.lo.tail<3>()).norm(), kMinSpan);
  // Scores that overflowed float32 (descriptors ~1e37) carry no information: the
  // least confidence, whatever the encoding's terms would make of NaN.
  if (!Eigen::Map<const Eigen::VectorXf>(s, label_dim_).allFinite()) return confidence_from(kInf, margin);
  const int w = label_dim_ / num_components_;
  double E[kMaxComponents], v[kMaxComponents];
  for (int c = 0; c < num_components_; ++c) {
    const ComponentContext ctx = context(part, c);
    E[c] = info_->confidence_term(s + c * w, ctx);
    v[c] = info_->decode(s + c * w, ctx);
  }
  double u = info_->uncertainty(E, v, *rot_, span);
  // The flip term of a word encoding is bounded (p <= 1/2, changes clamped into
  // [lo, hi]), so far-off descriptors, whose scores grow with their scale, would
  // otherwise look as certain as ambiguous ordinary ones.
  if (info_->word_value) u += score_overshoot(s, label_dim_);
  return confidence_from(u, margin);
}

std::uint64_t Model::decode_word(const float* s, int part, int c) const {
  if (!info_->word_value) return 0;
  return decode_component_word(s + c * bits_, context(part, c));
}

double Model::safe_word_value(std::uint64_t w, int part, int c) const {
  if (!info_->word_value) fail(std::string(info_->name) + " encoding decodes no words");
  const ComponentContext ctx = context(part, c);
  return safe_value(info_->word_value(w, ctx), ctx);
}

Pose Model::decode_scores(const float* s, int part) const {
  const Part& p = parts_[part];
  double v[kMaxComponents];
  const int w = label_dim_ / num_components_;
  for (int c = 0; c < num_components_; ++c) {
    const ComponentContext ctx = context(part, c);
    v[c] = safe_value(info_->decode(s + c * w, ctx), ctx);
  }
  Pose out;
  rot_->to_quaternion(v, p.center.data(), out.data());
  for (int c = 0; c < 3; ++c) out[4 + c] = v[rot_->components + c];
  return out;
}

void Model::decision_batch(const Eigen::Ref<const RowMatrixXf>& X, Eigen::VectorXi& parts,
                           RowMatrixXf& scores) const {
  check_batch(X, dim_);
  parts.resize(X.rows());
  scores.resize(X.rows(), label_dim_);
  std::array<float, kMaxLabelDim> y;
  for (Eigen::Index i = 0; i < X.rows(); ++i) {
    parts[i] = route_ptr(X.row(i).data());
    score_into(X.row(i).data(), parts[i], y.data(), scores.row(i).data());
  }
}

PoseMatrix Model::predict_batch(const Eigen::Ref<const RowMatrixXf>& X, int num_threads) const {
  return predict_rows(X, nullptr, num_threads);
}

PoseMatrix Model::predict_batch_with_confidence(const Eigen::Ref<const RowMatrixXf>& X,
                                                Eigen::VectorXd& confidence, int num_threads) const {
  confidence.resize(X.rows());
  return predict_rows(X, confidence.data(), num_threads);
}

PoseMatrix Model::predict_rows(const Eigen::Ref<const RowMatrixXf>& X, double* conf,
                               int num_threads) const {
  check_batch(X, dim_);
  PoseMatrix out(X.rows(), 7);
  predict_rows_into(X, out.data(), conf, num_threads);
  return out;
}

void Model::predict_batch_into(const Eigen::Ref<const RowMatrixXf>& X, double* out,
                               int num_threads) const {
  check_batch(X, dim_);
  predict_rows_into(X, out, nullptr, num_threads);
}

int Model::batch_threads(Eigen::Index n, int num_threads) {
  const int cap = detail::usable_cpus();
  const int want = num_threads > 0 ? std::min(num_threads, cap) : cap;
  return static_cast<int>(std::max<Eigen::Index>(
      1, std::min<Eigen::Index>(want, n / detail::min_rows_per_thread())));
}

void Model::predict_rows_into(const Eigen::Ref<const RowMatrixXf>& X, double* out, double* conf,
                              int num_threads) const {
  const Eigen::Index n = X.rows();
  if (n == 0) return;
  const int k = num_parts();
  const int d = dim_;
  const Eigen::Index ldx = X.outerStride();
  const auto& K = detail::best_kernels();

  // Rows are processed in blocks: route each row (the single query's dot products, so a
  // row is routed as predict(x) routes it), gather each part's rows into a contiguous
  // buffer, then two register-blocked GEMMs (W then Z) and the decode.
  constexpr int kBlock = 64;
  auto work = [&](Eigen::Index begin, Eigen::Index end) {
    const int cap = static_cast<int>(std::min<Eigen::Index>(kBlock, end - begin));
    RowMatrixXf gathered(k > 1 ? cap : 0, d);
    RowMatrixXf ybuf(cap, kMaxLabelDim);
    RowMatrixXf sbuf(cap, label_dim_);
    std::vector<float> rsc(static_cast<std::size_t>(std::max(k - 1, 1)));
    std::vector<int> part_of(cap), rows(cap);
    std::vector<double> margin(cap, std::numeric_limits<double>::infinity());
    for (Eigen::Index b0 = begin; b0 < end; b0 += kBlock) {
      const int nb = static_cast<int>(std::min<Eigen::Index>(kBlock, end - b0));
      const float* xb = X.data() + b0 * ldx;
      if (k > 1) {
        for (int i = 0; i < nb; ++i) {
          K.dot(router_.data(), static_cast<std::size_t>(router_.ld), k - 1, d, xb + i * ldx,
                router_b_.data(), rsc.data());
          part_of[i] = argmax_route(rsc.data());
          if (conf) margin[i] = router_margin(rsc.data());
        }
      } else {
        std::fill(part_of.begin(), part_of.begin() + nb, 0);
      }
      for (int p = 0; p < k; ++p) {
        int m = 0;
        for (int i = 0; i < nb; ++i)
          if (part_of[i] == p) rows[m++] = i;
        if (m == 0) continue;
        const float* src = xb;
        Eigen::Index ld = ldx;
        if (k > 1 && m == 1) {
          src = xb + rows[0] * ldx;
        } else if (k > 1) {
          for (int t = 0; t < m; ++t)
            std::copy(xb + rows[t] * ldx, xb + rows[t] * ldx + d, gathered.row(t).data());
          src = gathered.data();
          ld = gathered.outerStride();
        }
        const Part& part = parts_[p];
        product(w_[p], src, ld, m, part.c.data(), ybuf.data(), ybuf.outerStride());
        product(part.Z, ybuf.data(), ybuf.outerStride(), m, part.mu.data(), sbuf.data(),
                sbuf.outerStride());
        for (int t = 0; t < m; ++t) {
          const Pose pose = decode_scores(sbuf.row(t).data(), p);
          std::copy(pose.data(), pose.data() + 7, out + (b0 + rows[t]) * 7);
          if (conf) conf[b0 + rows[t]] = confidence(sbuf.row(t).data(), p, margin[rows[t]]);
        }
      }
    }
  };

  const int threads = batch_threads(n, num_threads);
  if (threads <= 1) {
    work(0, n);
    return;
  }
  // A few tasks per thread, whole blocks each, so that a thread slowed by other load
  // on a shared machine does not hold up the batch.
  const Eigen::Index per = std::max<Eigen::Index>(
      kBlock, (n + 4 * threads - 1) / (4 * threads) / kBlock * kBlock);
  const int tasks = static_cast<int>((n + per - 1) / per);
  detail::parallel_for(tasks, threads, [&](int t) {
    const Eigen::Index b = t * per;
    work(b, std::min(n, b + per));
  });
}

StorageBreakdown Model::storage_bytes(bool as_float64) const {
  StorageBreakdown b;
  const std::size_t w = as_float64 ? 8 : (storage_ == WeightStorage::float16 ? 2 : 4);
  auto count = [](const RowMatrixXf& m) { return static_cast<std::size_t>(m.size()); };
  for (std::size_t i = 0; i < parts_.size(); ++i) {
    const Part& p = parts_[i];
    b.W += static_cast<std::size_t>(w_[i].rows) * w_[i].cols * w;
    b.Z += count(p.Z) * w;
    b.biases += static_cast<std::size_t>(p.c.size() + p.mu.size()) * sizeof(float);
    b.bounds += 3 * static_cast<std::size_t>(num_components_) * sizeof(double);
  }
  // The router's bias column is part of its (k-1) x (d+1) stored matrix.
  b.router = (static_cast<std::size_t>(router_.rows) * router_.cols +
              static_cast<std::size_t>(router_b_.size())) * w;
  b.total = b.W + b.Z + b.router + b.biases + b.bounds;
  return b;
}

}  // namespace sasse
