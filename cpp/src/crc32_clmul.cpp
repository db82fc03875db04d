// CRC-32 (reflected, polynomial 0xEDB88320, as zlib.crc32) by carry-less multiplication:
// four 128-bit lanes folded 64 bytes at a time, folded into one lane, reduced to 64 and
// then 32 bits, Barrett reduction (Gopal et al., "Fast CRC Computation for Generic
// Polynomials Using PCLMULQDQ Instruction", Intel, 2009).  Compiled with -msse4.1
// -mpclmul and reached only through crc32() in format.cpp after a CPUID check.
//
// The constants are x^n mod P for the fold distances, bit-reflected and shifted left by
// one (the reflected domain): k1, k2 fold 512 bits, k3, k4 128 bits, k5 64 bits; P' is
// the reflected polynomial and mu = floor(x^64 / P) reflected.
#include <immintrin.h>

#include <cstddef>
#include <cstdint>

#include "crc32_clmul.hpp"

namespace sasse::detail {

std::uint32_t crc32_clmul_raw(std::uint32_t crc, const std::uint8_t* p, std::size_t len) noexcept {
  // len >= 64 and a multiple of 16 (crc32_clmul_bytes).
  const __m128i k1k2 = _mm_set_epi64x(0x1c6e41596, 0x154442bd4);
  const __m128i k3k4 = _mm_set_epi64x(0x0ccaa009e, 0x1751997d0);
  const __m128i k5 = _mm_set_epi64x(0, 0x163cd6124);
  const __m128i poly_mu = _mm_set_epi64x(0x1f7011641, 0x1db710641);
  const __m128i mask32 = _mm_set_epi32(0, 0, 0, -1);
  auto load = [](const std::uint8_t* q) { return _mm_loadu_si128(reinterpret_cast<const __m128i*>(q)); };
  // fold(a, k) = a.lo * k.lo ^ a.hi * k.hi
  auto fold = [](__m128i a, __m128i k) {
    return _mm_xor_si128(_mm_clmulepi64_si128(a, k, 0x00), _mm_clmulepi64_si128(a, k, 0x11));
  };

  __m128i x0 = _mm_xor_si128(load(p), _mm_cvtsi32_si128(static_cast<int>(crc)));
  __m128i x1 = load(p + 16), x2 = load(p + 32), x3 = load(p + 48);
  p += 64;
  len -= 64;
  for (; len >= 64; p += 64, len -= 64) {
    x0 = _mm_xor_si128(fold(x0, k1k2), load(p));
    x1 = _mm_xor_si128(fold(x1, k1k2), load(p + 16));
    x2 = _mm_xor_si128(fold(x2, k1k2), load(p + 32));
    x3 = _mm_xor_si128(fold(x3, k1k2), load(p + 48));
  }
  x0 = _mm_xor_si128(fold(x0, k3k4), x1);
  x0 = _mm_xor_si128(fold(x0, k3k4), x2);
  x0 = _mm_xor_si128(fold(x0, k3k4), x3);
  for (; len >= 16; p += 16, len -= 16) x0 = _mm_xor_si128(fold(x0, k3k4), load(p));

  // 128 -> 64 bits: the low half times k4, added to the high half.
  x0 = _mm_xor_si128(_mm_clmulepi64_si128(x0, k3k4, 0x10), _mm_srli_si128(x0, 8));
  // 64 -> 32 bits.
  x0 = _mm_xor_si128(_mm_clmulepi64_si128(_mm_and_si128(x0, mask32), k5, 0x00),
                     _mm_srli_si128(x0, 4));
  // Barrett reduction.
  __m128i t = _mm_clmulepi64_si128(_mm_and_si128(x0, mask32), poly_mu, 0x10);
  t = _mm_clmulepi64_si128(_mm_and_si128(t, mask32), poly_mu, 0x00);
  return static_cast<std::uint32_t>(_mm_extract_epi32(_mm_xor_si128(t, x0), 1));
}

}  // namespace sasse::detail
