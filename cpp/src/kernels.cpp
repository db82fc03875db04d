#include "kernels.hpp"

#include "sasse/codec.hpp"

#if defined(SASSE_HAVE_AVX2_KERNELS) && (defined(__GNUC__) || defined(__clang__))
#include <cpuid.h>
#endif

namespace sasse::detail {

#if defined(SASSE_HAVE_AVX2_KERNELS)
const Kernels& avx2_kernel_table() noexcept;  // kernels_avx2.cpp
#endif

namespace {

void gemm_scalar(const float* B, std::size_t ldb, int n, int m, const float* X, std::size_t ldx,
                 int nq, const float* bias, float* out, std::size_t ldo) {
  for (int q = 0; q < nq; ++q) {
    const float* x = X + static_cast<std::size_t>(q) * ldx;
    float* o = out + static_cast<std::size_t>(q) * ldo;
    for (int j = 0; j < m; ++j) {
      float acc = 0.0f;
      for (int k = 0; k < n; ++k) acc += x[k] * B[static_cast<std::size_t>(k) * ldb + j];
      o[j] = (bias ? bias[j] : 0.0f) + acc;
    }
  }
}

void half_to_float_scalar(const std::uint16_t* in, float* out, std::size_t count) {
  for (std::size_t i = 0; i < count; ++i) out[i] = sasse::half_to_float(in[i]);
}

const Kernels kScalar{"scalar", gemm_scalar, half_to_float_scalar};

}  // namespace

const Kernels& scalar_kernels() noexcept { return kScalar; }

#if defined(SASSE_HAVE_AVX2_KERNELS) && (defined(__GNUC__) || defined(__clang__))
// F16C is CPUID leaf 1, ECX bit 29 (older clang has no "f16c" in __builtin_cpu_supports).
bool cpu_has_f16c() noexcept {
  unsigned eax = 0, ebx = 0, ecx = 0, edx = 0;
  if (!__get_cpuid(1, &eax, &ebx, &ecx, &edx)) return false;
  return (ecx >> 29) & 1u;
}
#endif

const Kernels* avx2_kernels() noexcept {
#if defined(SASSE_HAVE_AVX2_KERNELS) && (defined(__GNUC__) || defined(__clang__))
  static const bool ok =
      __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") && cpu_has_f16c();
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
