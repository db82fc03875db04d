#pragma once
// Private dense kernels of the inference hot path.  Two implementations: portable
// scalar C++ (the reference) and AVX2/FMA/F16C (kernels_avx2.cpp, compiled with those
// flags and called only when CPUID reports them).  Tests compare the two.
#include <cstddef>
#include <cstdint>

namespace sasse::detail {

/// out[i] = bias[i] + sum_k A[i*lda + k] * x[k],  i < m, k < n.  bias may be null.
using GemvFn = void (*)(const float* A, std::size_t lda, int m, int n, const float* x,
                        const float* bias, float* out);
/// For q < nq: out[q*ldo + i] = bias[i] + sum_k A[i*lda + k] * X[q*ldx + k].
using GemmNtFn = void (*)(const float* A, std::size_t lda, int m, int n, const float* X,
                          std::size_t ldx, int nq, const float* bias, float* out,
                          std::size_t ldo);
/// out[i] = half_to_float(in[i]).
using HalfToFloatFn = void (*)(const std::uint16_t* in, float* out, std::size_t count);

struct Kernels {
  const char* name;
  GemvFn gemv;
  GemmNtFn gemm_nt;
  HalfToFloatFn half_to_float;
};

const Kernels& scalar_kernels() noexcept;
/// nullptr when the AVX2 kernels were not built or the CPU lacks AVX2/FMA/F16C.
const Kernels* avx2_kernels() noexcept;
/// The fastest available set (chosen once, thread-safe).
const Kernels& best_kernels() noexcept;

}  // namespace sasse::detail
