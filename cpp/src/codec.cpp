#include "sasse/codec.hpp"

#include <cstring>
#include <stdexcept>
#include <string>

namespace sasse {

float bits_to_float(std::uint32_t u) noexcept {
  float f;
  std::memcpy(&f, &u, sizeof f);
  return f;
}

double bits_to_double(std::uint64_t u) noexcept {
  double f;
  std::memcpy(&f, &u, sizeof f);
  return f;
}

std::uint32_t float_to_bits(float f) noexcept {
  std::uint32_t u;
  std::memcpy(&u, &f, sizeof u);
  return u;
}

std::uint64_t double_to_bits(double f) noexcept {
  std::uint64_t u;
  std::memcpy(&u, &f, sizeof u);
  return u;
}

float half_to_float(std::uint16_t h) noexcept {
  const std::uint32_t sign = static_cast<std::uint32_t>(h & 0x8000u) << 16;
  const std::uint32_t exp = (h >> 10) & 0x1fu;
  std::uint32_t mant = h & 0x3ffu;
  std::uint32_t out;
  if (exp == 0x1fu) {
    // Inf (mant == 0) or NaN: payload moved to the top of the float mantissa; a NaN
    // is returned quiet (bit 22 set), matching the hardware converter.
    out = sign | 0x7f800000u | (mant << 13) | (mant ? 0x00400000u : 0u);
  } else if (exp != 0) {
    out = sign | ((exp + (127 - 15)) << 23) | (mant << 13);  // normal: rebias 15 -> 127
  } else if (mant == 0) {
    out = sign;  // +-0
  } else {
    // Subnormal half: value = mant * 2^-24.  Shift the leading 1 into the implicit bit
    // position; each shift lowers the exponent by one.  Result is a normal float.
    int e = -1;
    do {
      mant <<= 1;
      ++e;
    } while ((mant & 0x400u) == 0);
    mant &= 0x3ffu;
    out = sign | (static_cast<std::uint32_t>(127 - 15 - e) << 23) | (mant << 13);
  }
  return bits_to_float(out);
}

std::uint16_t float_to_half(float f) noexcept {
  const std::uint32_t u = float_to_bits(f);
  const std::uint16_t sign = static_cast<std::uint16_t>((u >> 16) & 0x8000u);
  const std::uint32_t exp = (u >> 23) & 0xffu;
  const std::uint32_t mant = u & 0x7fffffu;
  if (exp == 0xffu) {  // Inf or NaN (NaN kept quiet, top payload bits kept)
    return static_cast<std::uint16_t>(sign | 0x7c00u | (mant ? (0x200u | (mant >> 13)) : 0u));
  }
  const int e = static_cast<int>(exp) - 127 + 15;
  if (e >= 0x1f) return static_cast<std::uint16_t>(sign | 0x7c00u);  // overflow -> Inf
  if (e <= 0) {
    // Result is subnormal or zero: shift the full significand (with implicit 1) right,
    // rounding to nearest even on the bits shifted out.
    if (e < -10) return sign;
    const std::uint32_t full = mant | 0x800000u;
    const int shift = 14 - e;
    std::uint32_t v = full >> shift;
    const std::uint32_t rem = full & ((1u << shift) - 1u);
    const std::uint32_t half = 1u << (shift - 1);
    if (rem > half || (rem == half && (v & 1u))) ++v;
    return static_cast<std::uint16_t>(sign | v);
  }
  std::uint32_t v = (static_cast<std::uint32_t>(e) << 10) | (mant >> 13);
  const std::uint32_t rem = mant & 0x1fffu;
  if (rem > 0x1000u || (rem == 0x1000u && (v & 1u))) ++v;  // may carry into Inf: correct
  return static_cast<std::uint16_t>(sign | v);
}

FloatClass classify_half(std::uint16_t h) noexcept {
  const unsigned exp = (h >> 10) & 0x1fu;
  const unsigned mant = h & 0x3ffu;
  if (exp == 0x1fu) return mant ? FloatClass::nan : FloatClass::infinite;
  if (exp == 0) return mant ? FloatClass::subnormal : FloatClass::zero;
  return FloatClass::normal;
}

std::uint64_t binary_to_gray(std::uint64_t v) noexcept { return v ^ (v >> 1); }

std::uint64_t gray_to_binary(std::uint64_t g) noexcept {
  for (int s = 1; s < 64; s <<= 1) g ^= g >> s;
  return g;
}

double decode_ieee_word(std::uint64_t word, int bits) {
  switch (bits) {
    case 16: return static_cast<double>(half_to_float(static_cast<std::uint16_t>(word)));
    case 32: return static_cast<double>(bits_to_float(static_cast<std::uint32_t>(word)));
    case 64: return bits_to_double(word);
    default:
      throw std::invalid_argument("ieee precision must be 16, 32 or 64 bits, got " +
                                  std::to_string(bits));
  }
}

double decode_gray_word(std::uint64_t word, int bits, double lo, double hi) {
  if (bits < 1 || bits > 32) {
    throw std::invalid_argument("gray precision must be in [1, 32] bits, got " +
                                std::to_string(bits));
  }
  const std::uint64_t mask = (std::uint64_t{1} << bits) - 1;
  const std::uint64_t level = gray_to_binary(word & mask);
  return lo + (hi - lo) * (static_cast<double>(level) / static_cast<double>(mask));
}

double decode_thermometer(const float* scores, int bits, double lo, double hi) {
  if (bits < 1 || bits > 64)
    throw std::invalid_argument("thermometer precision must be in [1, 64] thresholds, got " +
                                std::to_string(bits));
  int count = 0;
  for (int j = 0; j < bits; ++j) count += scores[j] > 0.0f;
  return lo + (hi - lo) * (static_cast<double>(count) / bits);
}

}  // namespace sasse
