#pragma once
// Private dense kernels of the inference hot path.  Two implementations: portable
// (Eigen's GEMM/GEMV, vectorized by Eigen for the target: SSE2 on any x86-64, NEON on
// arm64) and AVX2/FMA/F16C (kernels_avx2.cpp, compiled with those flags and called
// only when CPUID reports them).  Tests compare each with a float64 numpy product.
#include <cstddef>
#include <cstdint>

namespace sasse::detail {

/// out[q*ldo + j] = bias[j] + sum_k X[q*ldx + k] * B[k*ldb + j],  q < nq, j < m, k < n.
/// B is n x m row-major with row stride ldb >= m; nothing outside the n x m block is read
/// (the last partial vector of a row is a masked load).  bias may be null.  "axpy"
/// order: each x[k] scales one row of B, so there are no horizontal sums and the rows
/// of B stream contiguously.
using GemmFn = void (*)(const float* B, std::size_t ldb, int n, int m, const float* X,
                        std::size_t ldx, int nq, const float* bias, float* out, std::size_t ldo);
/// out[j] = bias[j] + sum_k A[j*lda + k] * x[k],  j < m, k < n: m dot products of the
/// rows of A (row-major, stride lda >= n) with one x; nothing outside the m x n block or
/// past x[n-1] is read.  bias may be null.  The summation order depends only on n, so a
/// row's result does not depend on the other rows (the router of a single query and of a
/// batch row give the same part).
using DotFn = void (*)(const float* A, std::size_t lda, int m, int n, const float* x,
                       const float* bias, float* out);
/// True iff none of x[0..n) is NaN or +-Inf (exponent bits not all ones).
using AllFiniteFn = bool (*)(const float* x, std::size_t n);
/// out[i] = half_to_float(in[i]).
using HalfToFloatFn = void (*)(const std::uint16_t* in, float* out, std::size_t count);

struct Kernels {
  const char* name;
  GemmFn gemm;
  DotFn dot;
  AllFiniteFn all_finite;
  HalfToFloatFn half_to_float;
};

/// Eigen GEMM/GEMV and the scalar fp16 decoder: every platform.
const Kernels& portable_kernels() noexcept;
/// nullptr when the AVX2 kernels were not built or the CPU lacks AVX2/FMA/F16C.
const Kernels* avx2_kernels() noexcept;
/// The set every Model uses, chosen once (thread-safe): the environment variable
/// SASSE_KERNEL = "auto" (or unset: avx2 when available, else portable), "portable" or
/// "avx2".  A build with -DSASSE_PORTABLE_KERNEL=ON has only the portable set.  Throws
/// std::invalid_argument for any other value, or "avx2" where it is not available
/// (the choice is retried at the next call, so a Model constructor reports it).
const Kernels& best_kernels();

}  // namespace sasse::detail
