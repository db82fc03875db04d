#include "sasse/model.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <stdexcept>
#include <string>
#include <thread>

#include "kernels.hpp"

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

void check_pose_field(const Pose& p, const std::string& name) {
  if (!p.allFinite()) fail(name + " must be finite");
}

}  // namespace

Model::Model(ModelSpec spec) : spec_(std::move(spec)) {
  const ModelSpec& s = spec_;
  const std::string enc = s.encoding == Encoding::ieee   ? "ieee"
                          : s.encoding == Encoding::gray ? "gray"
                                                         : "continuous";
  switch (s.encoding) {
    case Encoding::ieee:
      if (s.bits != 16 && s.bits != 32 && s.bits != 64)
        fail("ieee encoding needs bits in {16, 32, 64}, got " + std::to_string(s.bits));
      label_dim_ = 7 * s.bits;
      break;
    case Encoding::gray:
      if (s.bits < 1 || s.bits > 32)
        fail("gray encoding needs bits in [1, 32], got " + std::to_string(s.bits));
      label_dim_ = 7 * s.bits;
      break;
    case Encoding::continuous:
      if (s.bits != 0) fail("continuous encoding has no bits: bits must be 0, got " +
                            std::to_string(s.bits));
      label_dim_ = 7;
      break;
    default:
      fail("unknown encoding " + std::to_string(static_cast<int>(s.encoding)));
  }
  if (s.dim < 1) fail("dim must be >= 1, got " + std::to_string(s.dim));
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
  const bool half = s.storage == WeightStorage::float16;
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
    const Eigen::Index r = part.W.cols();
    if (part.W.rows() != s.dim || r < 1 || r > label_dim_)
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
    check_storage(part.W, at + "W");
    check_storage(part.Z, at + "Z");
    if (!all_finite(part.c) || !all_finite(part.mu)) fail(at + "c and mu must be finite");
    check_pose_field(part.lo, at + "lo");
    check_pose_field(part.hi, at + "hi");
    check_pose_field(part.center, at + "center");
    if ((part.lo.array() > part.hi.array()).any()) fail(at + "lo must be <= hi");
    if (std::abs(part.center.head<4>().norm() - 1.0) > 1e-6)
      fail(at + "center quaternion must have unit norm");
  }

  // Kernel layout: output-major rows.
  packed_.reserve(k);
  for (const Part& part : s.parts) packed_.push_back({part.W.transpose(), part.Z.transpose()});
  if (k > 1) {
    router_w_ = s.router.leftCols(s.dim);
    router_b_ = s.router.col(s.dim);
  }
}

const char* Model::kernel_name() const noexcept { return detail::best_kernels().name; }

int Model::route_ptr(const float* x) const {
  const int km1 = num_parts() - 1;
  if (km1 == 0) return 0;
  std::array<float, 64> small{};
  std::vector<float> big;
  float* sc = small.data();
  if (km1 > static_cast<int>(small.size())) {
    big.resize(km1);
    sc = big.data();
  }
  detail::best_kernels().gemv(router_w_.data(), router_w_.cols(), km1, spec_.dim, x,
                              router_b_.data(), sc);
  int best = km1;  // implicit last part, score 0
  float best_s = 0.0f;
  for (int j = 0; j < km1; ++j) {
    if (sc[j] > best_s || (sc[j] == best_s && j < best)) {
      best = j;
      best_s = sc[j];
    }
  }
  return best;
}

void Model::score_into(const float* x, int part, float* y, float* s_out) const {
  const Part& p = spec_.parts[part];
  const Packed& pk = packed_[part];
  const auto& K = detail::best_kernels();
  const int r = static_cast<int>(pk.Wt.rows());
  K.gemv(pk.Wt.data(), pk.Wt.cols(), r, spec_.dim, x, p.c.data(), y);
  K.gemv(pk.Zt.data(), pk.Zt.cols(), label_dim_, r, y, p.mu.data(), s_out);
}

namespace {
void check_vector(const Eigen::Ref<const Eigen::VectorXf>& x, int d) {
  if (x.size() != d)
    fail("x must have " + std::to_string(d) + " elements, got " + std::to_string(x.size()));
  if (!x.allFinite()) fail("x must be finite (found NaN or Inf)");
}
void check_batch(const Eigen::Ref<const RowMatrixXf>& X, int d) {
  if (X.cols() != d)
    fail("X must have shape (n, " + std::to_string(d) + "), got " + shape(X.rows(), X.cols()));
  for (Eigen::Index i = 0; i < X.rows(); ++i)
    if (!X.row(i).allFinite())
      fail("X must be finite: row " + std::to_string(i) + " holds NaN or Inf");
}
}  // namespace

int Model::route(const Eigen::Ref<const Eigen::VectorXf>& x) const {
  check_vector(x, spec_.dim);
  return route_ptr(x.data());
}

Eigen::VectorXf Model::scores(const Eigen::Ref<const Eigen::VectorXf>& x, int part) const {
  check_vector(x, spec_.dim);
  if (part < 0 || part >= num_parts())
    fail("part must be in [0, " + std::to_string(num_parts()) + "), got " +
         std::to_string(part));
  std::array<float, kMaxLabelDim> y;
  Eigen::VectorXf s(label_dim_);
  score_into(x.data(), part, y.data(), s.data());
  return s;
}

Pose Model::predict(const Eigen::Ref<const Eigen::VectorXf>& x) const {
  check_vector(x, spec_.dim);
  const int part = route_ptr(x.data());
  std::array<float, kMaxLabelDim> y;
  std::array<float, kMaxLabelDim> s;
  score_into(x.data(), part, y.data(), s.data());
  return decode_scores(s.data(), part);
}

Pose Model::decode_scores(const float* s, int part) const {
  const Part& p = spec_.parts[part];
  Pose v;
  const int b = spec_.bits;
  for (int c = 0; c < 7; ++c) {
    double val;
    if (spec_.encoding == Encoding::continuous) {
      val = static_cast<double>(s[c]);
    } else {
      // Label convention: bit = 1 iff score > 0 (labels are +-1, threshold 0; a score of
      // exactly 0 reads as bit 0).  Bits are MSB first within each component.
      std::uint64_t word = 0;
      const float* sc = s + c * b;
      for (int j = 0; j < b; ++j) word = (word << 1) | static_cast<std::uint64_t>(sc[j] > 0.0f);
      val = spec_.encoding == Encoding::ieee ? decode_ieee_word(word, b)
                                             : decode_gray_word(word, b, p.lo[c], p.hi[c]);
    }
    // Safe decode: a bit pattern may spell NaN, Inf, or a huge/tiny exponent.  NaN has
    // no order, so it takes the part's fallback value; everything else is clamped into
    // the range this part saw in training.
    if (std::isnan(val)) val = p.center[c];
    v[c] = std::min(std::max(val, p.lo[c]), p.hi[c]);
  }
  const double n = v.head<4>().norm();
  if (n < 1e-6) {
    v.head<4>() = p.center.head<4>();
  } else {
    v.head<4>() /= n;
  }
  if (v[0] < 0.0) v.head<4>() = -v.head<4>();
  return v;
}

void Model::decision_batch(const Eigen::Ref<const RowMatrixXf>& X, Eigen::VectorXi& parts,
                           RowMatrixXf& scores) const {
  check_batch(X, spec_.dim);
  parts.resize(X.rows());
  scores.resize(X.rows(), label_dim_);
  std::array<float, kMaxLabelDim> y;
  for (Eigen::Index i = 0; i < X.rows(); ++i) {
    parts[i] = route_ptr(X.row(i).data());
    score_into(X.row(i).data(), parts[i], y.data(), scores.row(i).data());
  }
}

PoseMatrix Model::predict_batch(const Eigen::Ref<const RowMatrixXf>& X, int num_threads) const {
  check_batch(X, spec_.dim);
  const Eigen::Index n = X.rows();
  PoseMatrix out(n, 7);
  if (n == 0) return out;
  const auto& K = detail::best_kernels();
  const int k = num_parts();
  const int d = spec_.dim;
  const Eigen::Index ldx = X.outerStride();

  // Rows are processed in blocks: route the block, gather each part's rows into a
  // contiguous buffer, then two register-blocked GEMMs (W then Z) and the decode.
  constexpr int kBlock = 64;
  auto work = [&](Eigen::Index begin, Eigen::Index end) {
    RowMatrixXf gathered(k > 1 ? kBlock : 0, d);
    RowMatrixXf ybuf(kBlock, kMaxLabelDim);
    RowMatrixXf sbuf(kBlock, label_dim_);
    std::vector<float> rsc(static_cast<std::size_t>(kBlock) * std::max(k - 1, 1));
    std::vector<int> part_of(kBlock), rows(kBlock);
    for (Eigen::Index b0 = begin; b0 < end; b0 += kBlock) {
      const int nb = static_cast<int>(std::min<Eigen::Index>(kBlock, end - b0));
      const float* xb = X.data() + b0 * ldx;
      if (k > 1) {
        K.gemm_nt(router_w_.data(), router_w_.cols(), k - 1, d, xb, ldx, nb, router_b_.data(),
                  rsc.data(), k - 1);
        for (int i = 0; i < nb; ++i) {
          const float* sc = rsc.data() + static_cast<std::size_t>(i) * (k - 1);
          int best = k - 1;
          float best_s = 0.0f;
          for (int j = 0; j < k - 1; ++j)
            if (sc[j] > best_s || (sc[j] == best_s && j < best)) {
              best = j;
              best_s = sc[j];
            }
          part_of[i] = best;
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
        if (k > 1) {
          for (int t = 0; t < m; ++t)
            std::copy(xb + rows[t] * ldx, xb + rows[t] * ldx + d, gathered.row(t).data());
          src = gathered.data();
          ld = gathered.outerStride();
        }
        const Packed& pk = packed_[p];
        const Part& part = spec_.parts[p];
        const int r = static_cast<int>(pk.Wt.rows());
        K.gemm_nt(pk.Wt.data(), pk.Wt.cols(), r, d, src, ld, m, part.c.data(), ybuf.data(),
                  ybuf.outerStride());
        K.gemm_nt(pk.Zt.data(), pk.Zt.cols(), label_dim_, r, ybuf.data(), ybuf.outerStride(),
                  m, part.mu.data(), sbuf.data(), sbuf.outerStride());
        for (int t = 0; t < m; ++t) out.row(b0 + rows[t]) = decode_scores(sbuf.row(t).data(), p);
      }
    }
  };

  int threads = num_threads > 0 ? num_threads
                                : static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  // A thread is worth starting only for a few blocks of work.
  threads = static_cast<int>(std::min<Eigen::Index>(threads, (n + 4 * kBlock - 1) / (4 * kBlock)));
  if (threads <= 1) {
    work(0, n);
    return out;
  }
  std::vector<std::thread> pool;
  const Eigen::Index chunk = (n + threads - 1) / threads;
  for (int t = 1; t < threads; ++t) {
    const Eigen::Index b = t * chunk, e = std::min(n, b + chunk);
    if (b < e) pool.emplace_back(work, b, e);
  }
  work(0, std::min(n, chunk));
  for (auto& th : pool) th.join();
  return out;
}

StorageBreakdown Model::storage_bytes(bool as_float64) const {
  StorageBreakdown b;
  const std::size_t w = as_float64 ? 8 : (spec_.storage == WeightStorage::float16 ? 2 : 4);
  for (const Part& p : spec_.parts) {
    b.W += static_cast<std::size_t>(p.W.size()) * w;
    b.Z += static_cast<std::size_t>(p.Z.size()) * w;
    b.biases += static_cast<std::size_t>(p.c.size() + p.mu.size()) * sizeof(float);
    b.bounds += 3 * 7 * sizeof(double);
  }
  b.router = static_cast<std::size_t>(spec_.router.size()) * w;
  b.total = b.W + b.Z + b.router + b.biases + b.bounds;
  return b;
}

}  // namespace sasse
