#pragma once
// Bit-level codecs of the SASSE pose labels (paper Sec. "Binary Representation of
// a Pose Vector").  A pose component is written as b bits, most significant bit
// first; these functions turn such a word back into a real value.
#include <cstdint>

namespace sasse {

// The encodings themselves (names, file bytes, valid bits) are the table of
// sasse/encoding.hpp; these are the word decoders its rows use.

/// Class of an IEEE-754 value, identical in meaning to std::fpclassify.
enum class FloatClass : std::uint8_t { zero, subnormal, normal, infinite, nan };

/// binary16 -> binary32.  Exact for every one of the 65,536 patterns: every half value,
/// subnormals and +-0 included, is representable in float.  NaN keeps its sign and
/// payload and gets the quiet bit set (as F16C's vcvtph2ps does).
float half_to_float(std::uint16_t h) noexcept;

/// binary32 -> binary16, round to nearest even; overflow gives +-Inf, NaN stays NaN.
std::uint16_t float_to_half(float f) noexcept;

/// Reinterpret a bit pattern (std::memcpy, no aliasing UB).
float bits_to_float(std::uint32_t u) noexcept;
double bits_to_double(std::uint64_t u) noexcept;
std::uint32_t float_to_bits(float f) noexcept;
std::uint64_t double_to_bits(double f) noexcept;

/// Classification of a half pattern without converting it.
FloatClass classify_half(std::uint16_t h) noexcept;

/// Reflected binary Gray code and its inverse, on the low 64 bits.
std::uint64_t binary_to_gray(std::uint64_t v) noexcept;
std::uint64_t gray_to_binary(std::uint64_t g) noexcept;

/// Decode one b-bit IEEE word (b in {16, 32, 64}) to double; the value may be NaN or Inf
/// (the caller decides what to do with it, see Model's safe decode).
/// Throws std::invalid_argument for another b.
double decode_ieee_word(std::uint64_t word, int bits);

/// Decode one b-bit Gray word to lo + (hi - lo) * level / (2^b - 1), 1 <= b <= 32.
/// Always finite when lo and hi are.  Throws std::invalid_argument for b out of range.
double decode_gray_word(std::uint64_t word, int bits, double lo, double hi);

/// Decode b thermometer bits given as their scores (bit j = 1 iff scores[j] > 0) to
/// lo + (hi - lo) count / b, where count is the number of ones.  Counting (rather than
/// finding the first zero) makes a non-monotone pattern decode too, each wrong bit
/// moving the value by one step.  Throws std::invalid_argument for b outside [1, 64].
double decode_thermometer(const float* scores, int bits, double lo, double hi);

}  // namespace sasse
