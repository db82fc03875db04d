// AVX2/FMA VLAD kernel (compiled with -mavx2 -mfma; reached only after a CPUID check).
// K <= 8: two descriptors at a time against groups of 4 codewords (8 FMA chains);
// K > 8: one descriptor against groups of 8 codewords.
#include <immintrin.h>

#include <limits>

#include "vlad_kernels.hpp"

namespace sasse::detail {
namespace {

// Sums of the 8 lanes of each of a[0..7] as one vector [sum a0, ..., sum a7].
inline __m256 hsum8(const __m256* a) {
  const __m256 t0 = _mm256_hadd_ps(a[0], a[1]), t1 = _mm256_hadd_ps(a[2], a[3]);
  const __m256 t2 = _mm256_hadd_ps(a[4], a[5]), t3 = _mm256_hadd_ps(a[6], a[7]);
  const __m256 u0 = _mm256_hadd_ps(t0, t1), u1 = _mm256_hadd_ps(t2, t3);
  return _mm256_add_ps(_mm256_permute2f128_ps(u0, u1, 0x20), _mm256_permute2f128_ps(u0, u1, 0x31));
}

// Index of the first maximum of the first g lanes of v (g <= 8), without branches:
// a wrongly predicted data-dependent branch per descriptor costs more than this.
inline int argmax8(__m256 v, int g) {
  const __m256i lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
  const __m256 valid = _mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32(g), lane));
  v = _mm256_blendv_ps(_mm256_set1_ps(-std::numeric_limits<float>::infinity()), v, valid);
  __m256 m = _mm256_max_ps(v, _mm256_permute2f128_ps(v, v, 0x01));
  m = _mm256_max_ps(m, _mm256_permute_ps(m, 0x4E));
  m = _mm256_max_ps(m, _mm256_permute_ps(m, 0xB1));
  const int mask = _mm256_movemask_ps(_mm256_and_ps(_mm256_cmp_ps(v, m, _CMP_EQ_OQ), valid));
  return mask ? __builtin_ctz(static_cast<unsigned>(mask)) : 0;
}

template <int G>
inline __m256 dots(const float* x, const float* C, int D) {
  __m256 acc[8];
  for (int g = 0; g < 8; ++g) acc[g] = _mm256_setzero_ps();
  for (int j = 0; j < D; j += 8) {
    const __m256 xv = _mm256_loadu_ps(x + j);
    for (int g = 0; g < G; ++g)
      acc[g] = _mm256_fmadd_ps(xv, _mm256_loadu_ps(C + static_cast<std::size_t>(g) * D + j), acc[g]);
  }
  return hsum8(acc);
}

// acc[r][k0 + g] += x_r . c_{k0+g} for R rows and G <= 4 codewords.  Two rows share
// each codeword load: one row against 8 codewords needs 9 loads per 8 FMAs, which on
// Zen 1 (256-bit ops split in two) bounds the loop by loads, not FMAs.
template <int R, int G>
inline void dots_rows(const float* x0, std::size_t ldx, const float* C, int D, int k0, __m256 (*acc)[8]) {
  __m256 a[R][G];
  for (int r = 0; r < R; ++r)
    for (int g = 0; g < G; ++g) a[r][g] = _mm256_setzero_ps();
  const float* Ck = C + static_cast<std::size_t>(k0) * D;
  for (int j = 0; j < D; j += 8) {
    __m256 xv[R];
    for (int r = 0; r < R; ++r) xv[r] = _mm256_loadu_ps(x0 + r * ldx + j);
    for (int g = 0; g < G; ++g) {
      const __m256 cv = _mm256_loadu_ps(Ck + static_cast<std::size_t>(g) * D + j);
      for (int r = 0; r < R; ++r) a[r][g] = _mm256_fmadd_ps(xv[r], cv, a[r][g]);
    }
  }
  for (int r = 0; r < R; ++r)
    for (int g = 0; g < G; ++g) acc[r][k0 + g] = a[r][g];
}

template <int R>
inline void scores_small_k(const float* x0, std::size_t ldx, const float* C, int K, int D, __m256 (*acc)[8]) {
  for (int r = 0; r < R; ++r)
    for (int k = 0; k < 8; ++k) acc[r][k] = _mm256_setzero_ps();
  for (int k0 = 0; k0 < K; k0 += 4) {
    switch (K - k0 >= 4 ? 4 : K - k0) {
      case 1: dots_rows<R, 1>(x0, ldx, C, D, k0, acc); break;
      case 2: dots_rows<R, 2>(x0, ldx, C, D, k0, acc); break;
      case 3: dots_rows<R, 3>(x0, ldx, C, D, k0, acc); break;
      default: dots_rows<R, 4>(x0, ldx, C, D, k0, acc); break;
    }
  }
}

inline void add_residual(const float* x, const float* c, float* o, int D) {
  for (int j = 0; j < D; j += 8)
    _mm256_storeu_ps(o + j, _mm256_add_ps(_mm256_loadu_ps(o + j),
                                          _mm256_sub_ps(_mm256_loadu_ps(x + j), _mm256_loadu_ps(c + j))));
}

// K <= 8 (the paper: K = 8): rows in pairs, branch-free argmax.
void accumulate_small_k(const float* X, std::size_t n, const float* C, const float* hn, int K, int D,
                        float* out) {
  alignas(32) float hn_pad[8] = {0, 0, 0, 0, 0, 0, 0, 0};
  for (int k = 0; k < K; ++k) hn_pad[k] = hn[k];
  const __m256 hn0 = _mm256_load_ps(hn_pad);
  __m256 acc[2][8];
  std::size_t i = 0;
  for (; i + 2 <= n; i += 2) {
    const float* x = X + i * D;
    scores_small_k<2>(x, D, C, K, D, acc);
    const int b0 = argmax8(_mm256_add_ps(hsum8(acc[0]), hn0), K);
    const int b1 = argmax8(_mm256_add_ps(hsum8(acc[1]), hn0), K);
    add_residual(x, C + static_cast<std::size_t>(b0) * D, out + static_cast<std::size_t>(b0) * D, D);
    add_residual(x + D, C + static_cast<std::size_t>(b1) * D, out + static_cast<std::size_t>(b1) * D, D);
  }
  if (i < n) {
    const float* x = X + i * D;
    scores_small_k<1>(x, D, C, K, D, acc);
    const int b = argmax8(_mm256_add_ps(hsum8(acc[0]), hn0), K);
    add_residual(x, C + static_cast<std::size_t>(b) * D, out + static_cast<std::size_t>(b) * D, D);
  }
}

void accumulate_avx2(const float* X, std::size_t n, const float* C, const float* hn, int K, int D,
                     float* out) {
  if (K <= 8) return accumulate_small_k(X, n, C, hn, K, D, out);
  for (std::size_t i = 0; i < n; ++i) {
    const float* x = X + i * D;
    int best = 0;
    float best_s = 0.0f;
    for (int k0 = 0; k0 < K; k0 += 8) {
      const float* Ck = C + static_cast<std::size_t>(k0) * D;
      const int g_end = K - k0 >= 8 ? 8 : K - k0;
      __m256 s;
      switch (g_end) {
        case 1: s = dots<1>(x, Ck, D); break;
        case 2: s = dots<2>(x, Ck, D); break;
        case 3: s = dots<3>(x, Ck, D); break;
        case 4: s = dots<4>(x, Ck, D); break;
        case 5: s = dots<5>(x, Ck, D); break;
        case 6: s = dots<6>(x, Ck, D); break;
        case 7: s = dots<7>(x, Ck, D); break;
        default: s = dots<8>(x, Ck, D); break;
      }
      alignas(32) float sv[8];
      _mm256_store_ps(sv, s);
      for (int g = 0; g < g_end; ++g) {
        const float v = sv[g] + hn[k0 + g];
        if ((k0 == 0 && g == 0) || v > best_s) {
          best_s = v;
          best = k0 + g;
        }
      }
    }
    add_residual(x, C + static_cast<std::size_t>(best) * D, out + static_cast<std::size_t>(best) * D, D);
  }
}

}  // namespace

VladAccumulateFn vlad_accumulate_avx2_impl() noexcept { return accumulate_avx2; }

}  // namespace sasse::detail
