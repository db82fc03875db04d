// AVX2/FMA/F16C kernels.  This file is compiled with -mavx2 -mfma -mf16c and its
// functions are reached only through avx2_kernels() after a CPUID check.  To keep
// AVX code out of the rest of the library it uses intrinsics and file-local code
// only (an anonymous namespace): no Eigen and no std templates, whose instantiations
// the linker could share with the baseline translation units.
//
// Weights are float32 in memory even when the model file stores float16: measured on
// this project's 2-core AMD EPYC (Zen 1), widening float16 on every load (vcvtph2ps)
// made a 50 x 1024 product 2x slower than float32.
#include <immintrin.h>

#include "kernels.hpp"

namespace sasse::detail {
namespace {

inline __m256i tail_mask(int lanes) {
  return _mm256_cmpgt_epi32(_mm256_set1_epi32(lanes), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7));
}

// res[q][v*8 + l] = sum_k X[q][k] * B[k][v*8 + l] for q < QB, v < NV-1; the last
// vector is read at column offset `last` instead of 8 (NV-1), so that a partial last
// vector can end exactly at the row's end (an overlapping full load: no byte past the
// block is read and no mask is needed).  Only rows narrower than 8 columns need the
// Masked variant.  With few accumulators the FMA latency, not throughput, would bound
// the loop, so small blocks keep S = 2 independent sets and add them at the end.
template <int QB, int NV, bool Masked>
inline void micro(const float* B, std::size_t ldb, int n, const float* X, std::size_t ldx,
                  int last, __m256i mask, float* res) {
  constexpr int S = (QB * NV >= 6) ? 1 : 2;
  __m256 acc[S][QB][NV];
  for (int s = 0; s < S; ++s)
    for (int q = 0; q < QB; ++q)
      for (int v = 0; v < NV; ++v) acc[s][q][v] = _mm256_setzero_ps();
  auto load_row = [&](const float* b, __m256* bv) {
    for (int v = 0; v < NV - 1; ++v) bv[v] = _mm256_loadu_ps(b + 8 * v);
    bv[NV - 1] = Masked ? _mm256_maskload_ps(b + last, mask) : _mm256_loadu_ps(b + last);
  };
  int k = 0;
  for (; k + S <= n; k += S) {
    for (int s = 0; s < S; ++s) {
      __m256 bv[NV];
      load_row(B + static_cast<std::size_t>(k + s) * ldb, bv);
      for (int q = 0; q < QB; ++q) {
        const __m256 xb = _mm256_broadcast_ss(X + q * ldx + k + s);
        for (int v = 0; v < NV; ++v) acc[s][q][v] = _mm256_fmadd_ps(bv[v], xb, acc[s][q][v]);
      }
    }
  }
  for (; k < n; ++k) {
    __m256 bv[NV];
    load_row(B + static_cast<std::size_t>(k) * ldb, bv);
    for (int q = 0; q < QB; ++q) {
      const __m256 xb = _mm256_broadcast_ss(X + q * ldx + k);
      for (int v = 0; v < NV; ++v) acc[0][q][v] = _mm256_fmadd_ps(bv[v], xb, acc[0][q][v]);
    }
  }
  for (int q = 0; q < QB; ++q)
    for (int v = 0; v < NV; ++v) {
      __m256 a = acc[0][q][v];
      if (S == 2) a = _mm256_add_ps(a, acc[S - 1][q][v]);
      _mm256_storeu_ps(res + (q * NV + v) * 8, a);
    }
}

// out[q][col0 + j] (+)= bias + res for the cols = min(m - col0, 8 NV) columns of this
// block, over the n rows of B given; `accumulate` adds to what out already holds
// (k-blocked products), otherwise bias is added.
template <int QB, int NV>
inline void block(const float* B, std::size_t ldb, int n, int m, int col0, const float* X,
                  std::size_t ldx, const float* bias, float* out, std::size_t ldo,
                  bool accumulate) {
  float res[QB * NV * 8];
  const int cols = (m - col0 < NV * 8) ? m - col0 : NV * 8;
  const int tail = cols - 8 * (NV - 1);  // 1..8 valid columns in the last vector
  const int shift = (tail < 8 && m >= 8) ? 8 - tail : 0;
  if (tail < 8 && m < 8) {
    micro<QB, NV, true>(B + col0, ldb, n, X, ldx, 8 * (NV - 1), tail_mask(tail), res);
  } else {
    micro<QB, NV, false>(B + col0, ldb, n, X, ldx, 8 * (NV - 1) - shift, _mm256_setzero_si256(), res);
  }
  for (int q = 0; q < QB; ++q) {
    float* o = out + q * ldo + col0;
    const float* rq = res + q * NV * 8;
    for (int j = 0; j < cols; ++j) {
      // Columns of the last vector sit `shift` lanes further on in res.
      const float v = rq[j < 8 * (NV - 1) ? j : j + shift];
      if (accumulate) o[j] += v;
      else o[j] = (bias ? bias[col0 + j] : 0.0f) + v;
    }
  }
}

// One query: up to 8 vectors (64 columns) of accumulators over all n rows.
void one_query(const float* B, std::size_t ldb, int n, int m, const float* x, const float* bias,
               float* out) {
  const int nvec = (m + 7) / 8;
  for (int v0 = 0; v0 < nvec; v0 += 8) {
    const int c = v0 * 8;
    switch (nvec - v0 >= 8 ? 8 : nvec - v0) {
      case 1: block<1, 1>(B, ldb, n, m, c, x, 0, bias, out, 0, false); break;
      case 2: block<1, 2>(B, ldb, n, m, c, x, 0, bias, out, 0, false); break;
      case 3: block<1, 3>(B, ldb, n, m, c, x, 0, bias, out, 0, false); break;
      case 4: block<1, 4>(B, ldb, n, m, c, x, 0, bias, out, 0, false); break;
      case 5: block<1, 5>(B, ldb, n, m, c, x, 0, bias, out, 0, false); break;
      case 6: block<1, 6>(B, ldb, n, m, c, x, 0, bias, out, 0, false); break;
      case 7: block<1, 7>(B, ldb, n, m, c, x, 0, bias, out, 0, false); break;
      default: block<1, 8>(B, ldb, n, m, c, x, 0, bias, out, 0, false); break;
    }
  }
}

// Several queries: the rows of B are taken in blocks that fit the L1 cache (about
// 24 KB), and every block of four queries x three vectors (12 accumulators, each
// loaded row of B feeding 4 FMAs) runs over that block before the next is loaded.
void gemm_avx2(const float* B, std::size_t ldb, int n, int m, const float* X, std::size_t ldx,
               int nq, const float* bias, float* out, std::size_t ldo) {
  const int nvec = (m + 7) / 8;
  const int q4 = nq / 4 * 4;
  int kb = static_cast<int>(24 * 1024 / (sizeof(float) * (ldb ? ldb : 1)));
  kb = kb < 8 ? 8 : kb;
  for (int k0 = 0; k0 < n && q4 > 0; k0 += kb) {
    const int nk = (n - k0 < kb) ? n - k0 : kb;
    const float* Bk = B + static_cast<std::size_t>(k0) * ldb;
    const bool acc = k0 > 0;
    for (int q = 0; q < q4; q += 4) {
      const float* xq = X + static_cast<std::size_t>(q) * ldx + k0;
      float* oq = out + static_cast<std::size_t>(q) * ldo;
      for (int v0 = 0; v0 < nvec; v0 += 3) {
        const int c = v0 * 8;
        switch (nvec - v0 >= 3 ? 3 : nvec - v0) {
          case 1: block<4, 1>(Bk, ldb, nk, m, c, xq, ldx, bias, oq, ldo, acc); break;
          case 2: block<4, 2>(Bk, ldb, nk, m, c, xq, ldx, bias, oq, ldo, acc); break;
          default: block<4, 3>(Bk, ldb, nk, m, c, xq, ldx, bias, oq, ldo, acc); break;
        }
      }
    }
  }
  for (int q = q4; q < nq; ++q)
    one_query(B, ldb, n, m, X + static_cast<std::size_t>(q) * ldx, bias,
              out + static_cast<std::size_t>(q) * ldo);
}

inline float hsum(__m256 v) {
  __m128 s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
  s = _mm_add_ps(s, _mm_movehl_ps(s, s));
  s = _mm_add_ss(s, _mm_movehdup_ps(s));
  return _mm_cvtss_f32(s);
}

// RB rows of A against x, two accumulators per row (16 floats a step), the last n % 8
// elements by a masked load (nothing past the row is read).  The order of the sums
// depends only on n.
template <int RB>
inline void dot_rows(const float* A, std::size_t lda, int n, const float* x, const float* bias,
                     float* out) {
  __m256 a0[RB], a1[RB];
  for (int r = 0; r < RB; ++r) a0[r] = a1[r] = _mm256_setzero_ps();
  int k = 0;
  for (; k + 16 <= n; k += 16) {
    const __m256 x0 = _mm256_loadu_ps(x + k), x1 = _mm256_loadu_ps(x + k + 8);
    for (int r = 0; r < RB; ++r) {
      const float* a = A + r * lda + k;
      a0[r] = _mm256_fmadd_ps(_mm256_loadu_ps(a), x0, a0[r]);
      a1[r] = _mm256_fmadd_ps(_mm256_loadu_ps(a + 8), x1, a1[r]);
    }
  }
  if (k + 8 <= n) {
    const __m256 x0 = _mm256_loadu_ps(x + k);
    for (int r = 0; r < RB; ++r) a0[r] = _mm256_fmadd_ps(_mm256_loadu_ps(A + r * lda + k), x0, a0[r]);
    k += 8;
  }
  if (k < n) {
    const __m256i mask = tail_mask(n - k);
    const __m256 x0 = _mm256_maskload_ps(x + k, mask);
    for (int r = 0; r < RB; ++r)
      a1[r] = _mm256_fmadd_ps(_mm256_maskload_ps(A + r * lda + k, mask), x0, a1[r]);
  }
  for (int r = 0; r < RB; ++r) out[r] = (bias ? bias[r] : 0.0f) + hsum(_mm256_add_ps(a0[r], a1[r]));
}

void dot_avx2(const float* A, std::size_t lda, int m, int n, const float* x, const float* bias,
              float* out) {
  int j = 0;
  for (; j + 4 <= m; j += 4) dot_rows<4>(A + j * lda, lda, n, x, bias ? bias + j : nullptr, out + j);
  switch (m - j) {
    case 1: dot_rows<1>(A + j * lda, lda, n, x, bias ? bias + j : nullptr, out + j); break;
    case 2: dot_rows<2>(A + j * lda, lda, n, x, bias ? bias + j : nullptr, out + j); break;
    case 3: dot_rows<3>(A + j * lda, lda, n, x, bias ? bias + j : nullptr, out + j); break;
    default: break;
  }
}

bool all_finite_avx2(const float* x, std::size_t n) {
  const __m256i e = _mm256_set1_epi32(0x7f800000);
  __m256i bad = _mm256_setzero_si256();
  std::size_t i = 0;
  for (; i + 8 <= n; i += 8) {
    const __m256i v = _mm256_and_si256(_mm256_castps_si256(_mm256_loadu_ps(x + i)), e);
    bad = _mm256_or_si256(bad, _mm256_cmpeq_epi32(v, e));
  }
  if (i < n) {
    const __m256i mask = tail_mask(static_cast<int>(n - i));
    const __m256i v = _mm256_and_si256(_mm256_castps_si256(_mm256_maskload_ps(x + i, mask)), e);
    bad = _mm256_or_si256(bad, _mm256_cmpeq_epi32(v, e));  // masked-off lanes read 0
  }
  return _mm256_testz_si256(bad, bad) != 0;
}

void half_to_float_f16c(const std::uint16_t* in, float* out, std::size_t count) {
  std::size_t i = 0;
  for (; i + 8 <= count; i += 8) {
    const __m128i h = _mm_loadu_si128(reinterpret_cast<const __m128i*>(in + i));
    _mm256_storeu_ps(out + i, _mm256_cvtph_ps(h));
  }
  for (; i < count; ++i) out[i] = _cvtsh_ss(in[i]);
}

const Kernels kAvx2{"avx2", gemm_avx2, dot_avx2, all_finite_avx2, half_to_float_f16c};

}  // namespace

const Kernels& avx2_kernel_table() noexcept { return kAvx2; }

}  // namespace sasse::detail
