// AVX2/FMA/F16C kernels.  This file is compiled with -mavx2 -mfma -mf16c and its
// functions are reached only through avx2_kernels() after a CPUID check.  To keep
// AVX code out of the rest of the library it uses intrinsics and file-local code
// only: no Eigen and no std templates, whose instantiations the linker could share
// with the baseline translation units.
#include <immintrin.h>

#include "kernels.hpp"

namespace sasse::detail {
namespace {

inline float hsum(__m256 v) {
  __m128 lo = _mm256_castps256_ps128(v);
  __m128 hi = _mm256_extractf128_ps(v, 1);
  lo = _mm_add_ps(lo, hi);
  __m128 sh = _mm_movehdup_ps(lo);
  __m128 s = _mm_add_ps(lo, sh);
  sh = _mm_movehl_ps(sh, s);
  s = _mm_add_ss(s, sh);
  return _mm_cvtss_f32(s);
}

inline __m256i tail_mask(int rem) {
  const __m256i idx = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
  return _mm256_cmpgt_epi32(_mm256_set1_epi32(rem), idx);
}

// res[a*NX + q] = dot(A[a], X[q]) over n floats, for a < NA, q < NX.
template <int NA, int NX>
inline void dot_block(const float* A, std::size_t lda, const float* X, std::size_t ldx, int n,
                      float* res) {
  __m256 acc[NA][NX];
  for (int a = 0; a < NA; ++a)
    for (int q = 0; q < NX; ++q) acc[a][q] = _mm256_setzero_ps();
  int k = 0;
  for (; k + 8 <= n; k += 8) {
    __m256 xv[NX];
    for (int q = 0; q < NX; ++q) xv[q] = _mm256_loadu_ps(X + q * ldx + k);
    for (int a = 0; a < NA; ++a) {
      const __m256 av = _mm256_loadu_ps(A + a * lda + k);
      for (int q = 0; q < NX; ++q) acc[a][q] = _mm256_fmadd_ps(av, xv[q], acc[a][q]);
    }
  }
  if (k < n) {
    const __m256i m = tail_mask(n - k);
    __m256 xv[NX];
    for (int q = 0; q < NX; ++q) xv[q] = _mm256_maskload_ps(X + q * ldx + k, m);
    for (int a = 0; a < NA; ++a) {
      const __m256 av = _mm256_maskload_ps(A + a * lda + k, m);
      for (int q = 0; q < NX; ++q) acc[a][q] = _mm256_fmadd_ps(av, xv[q], acc[a][q]);
    }
  }
  for (int a = 0; a < NA; ++a)
    for (int q = 0; q < NX; ++q) res[a * NX + q] = hsum(acc[a][q]);
}

// Rows of A in groups of four (x reused four times per load), two accumulators'
// worth of independent FMA chains per group; remainder rows one at a time.
void gemv_avx2(const float* A, std::size_t lda, int m, int n, const float* x,
               const float* bias, float* out) {
  float r[4];
  int i = 0;
  for (; i + 4 <= m; i += 4) {
    dot_block<4, 1>(A + i * lda, lda, x, 0, n, r);
    for (int a = 0; a < 4; ++a) out[i + a] = (bias ? bias[i + a] : 0.0f) + r[a];
  }
  for (; i < m; ++i) {
    dot_block<1, 1>(A + i * lda, lda, x, 0, n, r);
    out[i] = (bias ? bias[i] : 0.0f) + r[0];
  }
}

// Register block of 2 rows of A x 4 queries: 6 loads feed 8 FMAs.
void gemm_nt_avx2(const float* A, std::size_t lda, int m, int n, const float* X,
                  std::size_t ldx, int nq, const float* bias, float* out, std::size_t ldo) {
  float r[8];
  int q = 0;
  for (; q + 4 <= nq; q += 4) {
    const float* xq = X + q * ldx;
    int i = 0;
    for (; i + 2 <= m; i += 2) {
      dot_block<2, 4>(A + i * lda, lda, xq, ldx, n, r);
      for (int a = 0; a < 2; ++a)
        for (int b = 0; b < 4; ++b)
          out[(q + b) * ldo + i + a] = (bias ? bias[i + a] : 0.0f) + r[a * 4 + b];
    }
    for (; i < m; ++i) {
      dot_block<1, 4>(A + i * lda, lda, xq, ldx, n, r);
      for (int b = 0; b < 4; ++b) out[(q + b) * ldo + i] = (bias ? bias[i] : 0.0f) + r[b];
    }
  }
  for (; q < nq; ++q) gemv_avx2(A, lda, m, n, X + q * ldx, bias, out + q * ldo);
}

void half_to_float_f16c(const std::uint16_t* in, float* out, std::size_t count) {
  std::size_t i = 0;
  for (; i + 8 <= count; i += 8) {
    const __m128i h = _mm_loadu_si128(reinterpret_cast<const __m128i*>(in + i));
    _mm256_storeu_ps(out + i, _mm256_cvtph_ps(h));
  }
  for (; i < count; ++i) out[i] = _cvtsh_ss(in[i]);
}

const Kernels kAvx2{"avx2", gemv_avx2, gemm_nt_avx2, half_to_float_f16c};

}  // namespace

const Kernels& avx2_kernel_table() noexcept { return kAvx2; }

}  // namespace sasse::detail
