#include "sasse/vlad.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <stdexcept>
#include <string>
#include <utility>

#include "kernels.hpp"
#include "vlad_kernels.hpp"

namespace sasse {
namespace {

constexpr std::size_t kVladHeaderBytes = 24;
constexpr std::uint32_t kOptIntra = 1, kOptPower = 2, kOptL2 = 4;
void put_u32(std::vector<std::uint8_t>& out, std::uint32_t v) {
  for (int i = 0; i < 4; ++i) out.push_back(static_cast<std::uint8_t>(v >> (8 * i)));
}

// Residual aggregation through the kernel, then the normalization steps.
void aggregate(const float* X, std::size_t n, const float* C, const float* half_norms, int K, int D,
               const VladOptions& opt, float* out, detail::VladAccumulateFn accumulate) {
  const std::size_t KD = static_cast<std::size_t>(K) * D;
  std::fill(out, out + KD, 0.0f);
  if (n > 0) accumulate(X, n, C, half_norms, K, D, out);
  if (opt.intra_norm) {
    for (int k = 0; k < K; ++k) {
      float* v = out + static_cast<std::size_t>(k) * D;
      double ss = 0;
      for (int j = 0; j < D; ++j) ss += double(v[j]) * v[j];
      if (ss > 0) {
        const float inv = static_cast<float>(1.0 / std::sqrt(ss));
        for (int j = 0; j < D; ++j) v[j] *= inv;
      }
    }
  }
  if (opt.power_norm)
    for (std::size_t i = 0; i < KD; ++i) out[i] = std::copysign(std::sqrt(std::fabs(out[i])), out[i]);
  if (opt.l2_norm) {
    double ss = 0;
    for (std::size_t i = 0; i < KD; ++i) ss += double(out[i]) * out[i];
    if (ss > 0) {
      const float inv = static_cast<float>(1.0 / std::sqrt(ss));
      for (std::size_t i = 0; i < KD; ++i) out[i] *= inv;
    }
  }
}

Eigen::VectorXf half_norms_of(const Eigen::Ref<const RowMatrixXf>& C) {
  return -0.5f * C.rowwise().squaredNorm();
}

}  // namespace

void vlad_aggregate(const float* X, std::size_t n, const float* C, int K, int D,
                    const VladOptions& opt, float* out) {
  if (K < 1 || D < 1)
    throw std::invalid_argument("codebook must be K x D with K, D >= 1, got " + std::to_string(K) +
                                " x " + std::to_string(D));
  const Eigen::VectorXf hn = half_norms_of(Eigen::Map<const RowMatrixXf>(C, K, D));
  aggregate(X, n, C, hn.data(), K, D, opt, out, detail::vlad_accumulate_best(D));
}

VladEncoder::VladEncoder(RowMatrixXf codebook, VladOptions options, std::uint32_t local, int max_features,
                         int orb_levels)
    : codebook_(std::move(codebook)),
      options_(options),
      local_(local),
      max_features_(max_features),
      orb_levels_(orb_levels) {
  if (codebook_.rows() < 1 || codebook_.cols() < 1)
    throw std::invalid_argument("codebook must have shape (K, D) with K, D >= 1, got (" +
                                std::to_string(codebook_.rows()) + ", " +
                                std::to_string(codebook_.cols()) + ")");
  if (!codebook_.allFinite()) throw std::invalid_argument("codebook must be finite");
  if (!find_local_feature(local) && local < kFirstUserFeatureCode)
    throw std::invalid_argument("local feature kind must be one of " + local_feature_codes_text() +
                                " or a user code >= " + std::to_string(kFirstUserFeatureCode) + ", got " +
                                std::to_string(local));
  if (max_features < 0 || static_cast<std::uint32_t>(max_features) > kMaxFeatures)
    throw std::invalid_argument("max_features must be in [0, 2^24], got " + std::to_string(max_features));
  if (orb_levels < 1 || orb_levels > 32)
    throw std::invalid_argument("orb_levels must be in [1, 32], got " + std::to_string(orb_levels));
  const std::string why = local_settings_error(local, static_cast<std::uint32_t>(max_features),
                                               static_cast<std::uint32_t>(orb_levels));
  if (!why.empty()) throw std::invalid_argument(why);
  half_norms_ = half_norms_of(codebook_);
  accumulate_ = detail::vlad_accumulate_best(local_dim());
}

VladEncoder::VladEncoder(const VladSection& s)
    : VladEncoder(s.codebook, VladOptions{(s.head.options & kOptIntra) != 0, (s.head.options & kOptPower) != 0,
                                          (s.head.options & kOptL2) != 0},
                  s.head.local, static_cast<int>(s.head.max_features), static_cast<int>(s.head.orb_levels)) {}

VladEncoder VladEncoder::from_section(const std::uint8_t* body, std::size_t size) {
  return VladEncoder(parse_vlad(SectionView{body, size, 0, "<VLAD section>"}));
}

VladEncoder VladEncoder::from_model(const Model& model) {
  const Section* s = find_section(model.extra_sections(), kVladSectionTag);
  if (!s) throw std::invalid_argument("model has no VLAD section (descriptor kind is not vlad)");
  return VladEncoder(parse_vlad(view_of(*s), user_feature_kinds(model.extra_sections())));
}

std::vector<std::uint8_t> VladEncoder::to_section() const {
  std::vector<std::uint8_t> out;
  out.reserve(kVladHeaderBytes + 4 * static_cast<std::size_t>(dim()));
  put_u32(out, static_cast<std::uint32_t>(num_clusters()));
  put_u32(out, static_cast<std::uint32_t>(local_dim()));
  put_u32(out, (options_.intra_norm ? kOptIntra : 0) | (options_.power_norm ? kOptPower : 0) |
                   (options_.l2_norm ? kOptL2 : 0));
  put_u32(out, static_cast<std::uint32_t>(local_));
  put_u32(out, static_cast<std::uint32_t>(max_features_));
  put_u32(out, static_cast<std::uint32_t>(orb_levels_));
  for (Eigen::Index i = 0; i < codebook_.size(); ++i) {
    std::uint32_t u;
    std::memcpy(&u, codebook_.data() + i, 4);
    put_u32(out, u);
  }
  return out;
}

Eigen::VectorXf VladEncoder::encode(const Eigen::Ref<const RowMatrixXf>& X) const {
  if (X.rows() > 0 && X.cols() != local_dim())
    throw std::invalid_argument("local descriptors must have shape (n, " + std::to_string(local_dim()) +
                                "), got (" + std::to_string(X.rows()) + ", " +
                                std::to_string(X.cols()) + ")");
  Eigen::VectorXf out(dim());
  encode(X.data(), static_cast<std::size_t>(X.rows()), out.data());
  return out;
}

void VladEncoder::encode(const float* X, std::size_t n, float* out) const {
  aggregate(X, n, codebook_.data(), half_norms_.data(), num_clusters(), local_dim(), options_, out,
            accumulate_);
}

namespace detail {

void vlad_accumulate_scalar(const float* X, std::size_t n, const float* C, const float* hn, int K, int D,
                            float* out) {
  for (std::size_t i = 0; i < n; ++i) {
    const float* x = X + i * D;
    int best = 0;
    float best_s = 0.0f;
    for (int k = 0; k < K; ++k) {
      const float* c = C + static_cast<std::size_t>(k) * D;
      float s = 0.0f;
      for (int j = 0; j < D; ++j) s += x[j] * c[j];
      s += hn[k];
      if (k == 0 || s > best_s) {
        best_s = s;
        best = k;
      }
    }
    const float* c = C + static_cast<std::size_t>(best) * D;
    float* v = out + static_cast<std::size_t>(best) * D;
    // Residuals are summed directly (not sum(x) - n c, which would cancel).
    for (int j = 0; j < D; ++j) v[j] += x[j] - c[j];
  }
}

#ifdef SASSE_HAVE_AVX2_KERNELS
VladAccumulateFn vlad_accumulate_avx2_impl() noexcept;  // vlad_avx2.cpp
#endif

VladAccumulateFn vlad_accumulate_avx2() noexcept {
#ifdef SASSE_HAVE_AVX2_KERNELS
  // avx2_kernels() is non-null only when the CPU has AVX2, FMA and F16C.
  return avx2_kernels() ? vlad_accumulate_avx2_impl() : nullptr;
#else
  return nullptr;
#endif
}

VladAccumulateFn vlad_accumulate_best(int D) noexcept {
  const VladAccumulateFn f = vlad_accumulate_avx2();
  return (f && D % 8 == 0) ? f : vlad_accumulate_scalar;
}

}  // namespace detail
}  // namespace sasse
