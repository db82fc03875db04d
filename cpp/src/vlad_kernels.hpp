#pragma once
// Private kernels of VLAD assignment + residual accumulation: portable scalar C++ (the
// reference) and AVX2/FMA (vlad_avx2.cpp, built with those flags, called only when
// CPUID reports them through detail::avx2_kernels()).  Tests compare the two.
#include <cstddef>

namespace sasse::detail {

/// For each row x of X (n x D): a = argmax_k (x . c_k + hn[k]) (first k on ties;
/// hn = -||c_k||^2 / 2, so a is the nearest codeword), then out[a D .. a D + D) += x - c_a.
/// C: K x D row-major.  out (K x D) must be zeroed by the caller.
using VladAccumulateFn = void (*)(const float* X, std::size_t n, const float* C, const float* hn, int K,
                                  int D, float* out);

void vlad_accumulate_scalar(const float* X, std::size_t n, const float* C, const float* hn, int K, int D,
                            float* out);
/// nullptr when not built or the CPU lacks AVX2/FMA.  Requires D % 8 == 0.
VladAccumulateFn vlad_accumulate_avx2() noexcept;
/// The fastest kernel applicable to D.
VladAccumulateFn vlad_accumulate_best(int D) noexcept;

}  // namespace sasse::detail
