// AVX2/FMA VLAD kernel (compiled with -mavx2 -mfma; reached only after a CPUID check).
// One local descriptor at a time against up to 8 codewords: each 8-float chunk of x
// is loaded once and feeds G independent FMA chains (8 chains cover the FMA latency).
#include <immintrin.h>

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

template <int G>
inline void dots(const float* x, const float* C, int D, float* s) {
  __m256 acc[8];
  for (int g = 0; g < 8; ++g) acc[g] = _mm256_setzero_ps();
  for (int j = 0; j < D; j += 8) {
    const __m256 xv = _mm256_loadu_ps(x + j);
    for (int g = 0; g < G; ++g)
      acc[g] = _mm256_fmadd_ps(xv, _mm256_loadu_ps(C + static_cast<std::size_t>(g) * D + j), acc[g]);
  }
  _mm256_storeu_ps(s, hsum8(acc));
}

void accumulate_avx2(const float* X, std::size_t n, const float* C, const float* hn, int K, int D,
                     float* out) {
  for (std::size_t i = 0; i < n; ++i) {
    const float* x = X + i * D;
    int best = 0;
    float best_s = 0.0f;
    for (int k0 = 0; k0 < K; k0 += 8) {
      alignas(32) float s[8];
      const float* Ck = C + static_cast<std::size_t>(k0) * D;
      switch (K - k0 >= 8 ? 8 : K - k0) {
        case 1: dots<1>(x, Ck, D, s); break;
        case 2: dots<2>(x, Ck, D, s); break;
        case 3: dots<3>(x, Ck, D, s); break;
        case 4: dots<4>(x, Ck, D, s); break;
        case 5: dots<5>(x, Ck, D, s); break;
        case 6: dots<6>(x, Ck, D, s); break;
        case 7: dots<7>(x, Ck, D, s); break;
        default: dots<8>(x, Ck, D, s); break;
      }
      const int g_end = K - k0 >= 8 ? 8 : K - k0;
      for (int g = 0; g < g_end; ++g) {
        const float v = s[g] + hn[k0 + g];
        if ((k0 == 0 && g == 0) || v > best_s) {
          best_s = v;
          best = k0 + g;
        }
      }
    }
    const float* c = C + static_cast<std::size_t>(best) * D;
    float* o = out + static_cast<std::size_t>(best) * D;
    for (int j = 0; j < D; j += 8)
      _mm256_storeu_ps(o + j, _mm256_add_ps(_mm256_loadu_ps(o + j),
                                            _mm256_sub_ps(_mm256_loadu_ps(x + j), _mm256_loadu_ps(c + j))));
  }
}

}  // namespace

VladAccumulateFn vlad_accumulate_avx2_impl() noexcept { return accumulate_avx2; }

}  // namespace sasse::detail
