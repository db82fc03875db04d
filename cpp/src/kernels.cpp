#include "kernels.hpp"

#include <Eigen/Core>
#include <cstdlib>
#include <cstring>
#include <stdexcept>
#include <string>

#include "sasse/codec.hpp"

#if defined(SASSE_HAVE_AVX2_KERNELS) && (defined(__GNUC__) || defined(__clang__))
#include <cpuid.h>
#endif

namespace sasse::detail {

#if defined(SASSE_HAVE_AVX2_KERNELS)
const Kernels& avx2_kernel_table() noexcept;  // kernels_avx2.cpp
#endif

namespace {

using RowMajorF = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using ConstStrided = Eigen::Map<const RowMajorF, Eigen::Unaligned, Eigen::OuterStride<>>;
using Strided = Eigen::Map<RowMajorF, Eigen::Unaligned, Eigen::OuterStride<>>;

// out = X B (+ bias) through Eigen: one GEMV per query row.  Not a blocked GEMM for a
// batch: its summation order differs from the GEMV's, so a query's pose would depend on
// the batch it came in (scores near 0 flip bits; measured), and with B (d x r, at most
// a few hundred KB) in cache a GEMV per row is no slower (2000 x 1024 x 50: 17-24 ms,
// GEMM 26-31 ms; docs/architecture.md).  The maps read exactly the n x m block of B and the
// n columns of each X row.
void gemm_portable(const float* B, std::size_t ldb, int n, int m, const float* X, std::size_t ldx,
                   int nq, const float* bias, float* out, std::size_t ldo) {
  if (nq <= 0 || m <= 0) return;
  Strided O(out, nq, m, Eigen::OuterStride<>(static_cast<Eigen::Index>(ldo)));
  if (n <= 0) {
    O.setZero();
  } else {
    const ConstStrided Bm(B, n, m, Eigen::OuterStride<>(static_cast<Eigen::Index>(ldb)));
    const ConstStrided Xm(X, nq, n, Eigen::OuterStride<>(static_cast<Eigen::Index>(ldx)));
    for (int q = 0; q < nq; ++q) O.row(q).noalias() = Xm.row(q) * Bm;
  }
  if (bias) O.rowwise() += Eigen::Map<const Eigen::RowVectorXf>(bias, m);
}

// The rows of A times x through Eigen's GEMV (row-major A: one dot product per row).
void dot_portable(const float* A, std::size_t lda, int m, int n, const float* x, const float* bias,
                  float* out) {
  if (m <= 0) return;
  Eigen::Map<Eigen::VectorXf> o(out, m);
  if (n <= 0) {
    o.setZero();
  } else {
    const ConstStrided Am(A, m, n, Eigen::OuterStride<>(static_cast<Eigen::Index>(lda)));
    o.noalias() = Am * Eigen::Map<const Eigen::VectorXf>(x, n);
  }
  if (bias) o += Eigen::Map<const Eigen::VectorXf>(bias, m);
}

// Exponent bits all ones <=> NaN or Inf; an OR over the whole vector (no early exit, so
// the compiler vectorizes it; Eigen's allFinite took 0.45 us for d = 1024 here).
bool all_finite_portable(const float* x, std::size_t n) {
  std::uint32_t bad = 0;
  for (std::size_t i = 0; i < n; ++i) {
    std::uint32_t b;
    std::memcpy(&b, x + i, 4);
    bad |= static_cast<std::uint32_t>((b & 0x7f800000u) == 0x7f800000u);
  }
  return bad == 0;
}

void half_to_float_scalar(const std::uint16_t* in, float* out, std::size_t count) {
  for (std::size_t i = 0; i < count; ++i) out[i] = sasse::half_to_float(in[i]);
}

const Kernels kPortable{"portable", gemm_portable, dot_portable, all_finite_portable, half_to_float_scalar};

const Kernels& choose_kernels() {
  const char* env = std::getenv("SASSE_KERNEL");
  const std::string want = env ? env : "";
  if (want.empty() || want == "auto") return avx2_kernels() ? *avx2_kernels() : kPortable;
  if (want == "portable") return kPortable;
  if (want == "avx2") {
    if (const Kernels* k = avx2_kernels()) return *k;
    throw std::invalid_argument(
        "SASSE_KERNEL=avx2, but the AVX2 kernels are not available on this CPU/build");
  }
  throw std::invalid_argument("SASSE_KERNEL must be 'auto', 'portable' or 'avx2', got '" + want + "'");
}

}  // namespace

const Kernels& portable_kernels() noexcept { return kPortable; }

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

const Kernels& best_kernels() {
  // A static initialized by a throwing call is initialized again at the next call.
  static const Kernels& k = choose_kernels();
  return k;
}

}  // namespace sasse::detail
