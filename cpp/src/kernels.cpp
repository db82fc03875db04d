#include "kernels.hpp"

#include "sasse/codec.hpp"

namespace sasse::detail {

#if defined(SASSE_HAVE_AVX2_KERNELS)
const Kernels& avx2_kernel_table() noexcept;  // kernels_avx2.cpp
#endif

namespace {

void gemv_scalar(const float* A, std::size_t lda, int m, int n, const float* x,
                 const float* bias, float* out) {
  for (int i = 0; i < m; ++i) {
    const float* a = A + static_cast<std::size_t>(i) * lda;
    float acc = 0.0f;
    for (int k = 0; k < n; ++k) acc += a[k] * x[k];
    out[i] = (bias ? bias[i] : 0.0f) + acc;
  }
}

void gemm_nt_scalar(const float* A, std::size_t lda, int m, int n, const float* X,
                    std::size_t ldx, int nq, const float* bias, float* out, std::size_t ldo) {
  for (int q = 0; q < nq; ++q) {
    gemv_scalar(A, lda, m, n, X + static_cast<std::size_t>(q) * ldx, bias,
                out + static_cast<std::size_t>(q) * ldo);
  }
}

void half_to_float_scalar(const std::uint16_t* in, float* out, std::size_t count) {
  for (std::size_t i = 0; i < count; ++i) out[i] = sasse::half_to_float(in[i]);
}

const Kernels kScalar{"scalar", gemv_scalar, gemm_nt_scalar, half_to_float_scalar};

}  // namespace

const Kernels& scalar_kernels() noexcept { return kScalar; }

const Kernels* avx2_kernels() noexcept {
#if defined(SASSE_HAVE_AVX2_KERNELS) && (defined(__GNUC__) || defined(__clang__))
  static const bool ok = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") &&
                         __builtin_cpu_supports("f16c");
  return ok ? &avx2_kernel_table() : nullptr;
#else
  return nullptr;
#endif
}

const Kernels& best_kernels() noexcept {
  static const Kernels& k = avx2_kernels() ? *avx2_kernels() : scalar_kernels();
  return k;
}

}  // namespace sasse::detail
