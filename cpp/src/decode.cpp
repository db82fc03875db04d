#include "sasse/decode.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

#include "sasse/codec.hpp"

namespace sasse {
namespace {

std::uint64_t low_mask(int n) noexcept { return n >= 64 ? ~std::uint64_t{0} : (std::uint64_t{1} << n) - 1; }

// Keys order IEEE words by value: non-negative words get the sign bit set (their
// order is the value order), negative words are complemented (their order is
// reversed).  -0 and +0 are neighbours (keys S-1 and S); NaNs sit beyond +-Inf.
std::uint64_t word_to_key(std::uint64_t w, int b) noexcept {
  const std::uint64_t S = std::uint64_t{1} << (b - 1);
  return (w & S) ? (~w & low_mask(b)) : (w | S);
}
std::uint64_t key_to_word(std::uint64_t k, int b) noexcept {
  const std::uint64_t S = std::uint64_t{1} << (b - 1);
  return (k & S) ? (k ^ S) : (~k & low_mask(b));
}

// Word of the largest finite positive value: the Inf pattern minus one.
std::uint64_t max_finite_word(int b) noexcept {
  return b == 16 ? 0x7BFFu : b == 32 ? 0x7F7FFFFFu : 0x7FEFFFFFFFFFFFFFull;
}

double key_value(std::uint64_t k, int b) { return decode_ieee_word(key_to_word(k, b), b); }

// Key of v rounded to nearest in the format (a start for the exact searches below).
std::uint64_t nearest_key(double v, int b) noexcept {
  std::uint64_t w;
  if (b == 16) w = float_to_half(static_cast<float>(v));
  else if (b == 32) w = float_to_bits(static_cast<float>(v));
  else w = double_to_bits(v);
  return word_to_key(w, b);
}

}  // namespace

WordRange ieee_word_range(double lo, double hi, int bits) {
  if (bits != 16 && bits != 32 && bits != 64)
    throw std::invalid_argument("ieee precision must be 16, 32 or 64 bits, got " + std::to_string(bits));
  if (!std::isfinite(lo) || !std::isfinite(hi))
    throw std::invalid_argument("range bounds must be finite, got [" + std::to_string(lo) + ", " +
                                std::to_string(hi) + "]");
  if (lo > hi)
    throw std::invalid_argument("range needs lo <= hi, got [" + std::to_string(lo) + ", " +
                                std::to_string(hi) + "]");
  const int b = bits;
  const std::uint64_t S = std::uint64_t{1} << (b - 1);
  const std::uint64_t kmax = word_to_key(max_finite_word(b), b);
  const std::uint64_t kmin = word_to_key(max_finite_word(b) | S, b);
  auto clamp_key = [&](std::uint64_t k) { return std::min(std::max(k, kmin), kmax); };
  // kL: the largest key whose value is <= lo (rd(lo)), then down over an equal value
  // (-0 below +0).  The start is within an ulp or two, so the loops are short.
  std::uint64_t kL = clamp_key(nearest_key(lo, b));
  while (kL > kmin && key_value(kL, b) > lo) --kL;
  while (kL < kmax && key_value(kL + 1, b) <= lo) ++kL;
  while (kL > kmin && key_value(kL - 1, b) == key_value(kL, b)) --kL;
  // kH: the smallest key whose value is >= hi (ru(hi)), then up over an equal value.
  std::uint64_t kH = clamp_key(nearest_key(hi, b));
  while (kH < kmax && key_value(kH, b) < hi) ++kH;
  while (kH > kmin && key_value(kH - 1, b) >= hi) --kH;
  while (kH < kmax && key_value(kH + 1, b) == key_value(kH, b)) ++kH;

  WordRange r;
  if (kL < S) {  // negative values: words run backwards
    const std::uint64_t top = std::min(kH, S - 1);
    r.intervals[r.count++] = {key_to_word(top, b), key_to_word(kL, b)};
  }
  if (kH >= S) r.intervals[r.count++] = {key_to_word(std::max(kL, S), b), key_to_word(kH, b)};
  return r;
}

double word_score(const float* s, int bits, std::uint64_t word) noexcept {
  double t = 0.0;
  for (int j = 0; j < bits; ++j) {
    const double v = s[j];
    t += ((word >> (bits - 1 - j)) & 1u) ? v : -v;
  }
  return t;
}

std::uint64_t best_word_in_interval(const float* s, int bits, WordInterval iv, double* score) noexcept {
  const int b = bits;
  const std::uint64_t A = iv.first, B = iv.last, free = sign_word(s, b);
  // suffix[j] = sum_{i >= j} |s_i| (summed from the LSB up): the best the bits j.. can
  // add when unconstrained; pa / pb: running scores of the bounds' own bits.
  double suffix[65];
  suffix[b] = 0.0;
  for (int j = b - 1; j >= 0; --j) suffix[j] = suffix[j + 1] + std::fabs(static_cast<double>(s[j]));
  double best = 0.0;
  std::uint64_t best_w = 0;
  bool have = false;
  auto offer = [&](double sc, std::uint64_t w) {
    if (!have || sc > best || (sc == best && w < best_w)) {
      best = sc;
      best_w = w;
      have = true;
    }
  };
  // Bits above and at the first difference of A and B are fixed by the interval (at
  // the difference, 0 keeps x >= A tight, 1 keeps x <= B tight).  pdiff is that bit's
  // position (-1 when A == B: then only A).
  const std::uint64_t diff = A ^ B;
  int pdiff = -1;
  for (int p = b - 1; p >= 0; --p)
    if ((diff >> p) & 1u) {
      pdiff = p;
      break;
    }
  double pa = 0.0, pb = 0.0;
  for (int j = 0; j < b; ++j) {
    const int pos = b - 1 - j;
    const double v = s[j];
    const bool a = (A >> pos) & 1u, bb = (B >> pos) & 1u;
    if (pos < pdiff) {
      const std::uint64_t high = ~low_mask(pos + 1), below = low_mask(pos);
      // Leave A upwards here (its 0 becomes 1): everything below is free.
      if (!a) offer((pa + v) + suffix[j + 1], (A & high) | (std::uint64_t{1} << pos) | (free & below));
      // Leave B downwards here (its 1 becomes 0).
      if (bb) offer((pb - v) + suffix[j + 1], (B & high) | (free & below));
    }
    pa += a ? v : -v;
    pb += bb ? v : -v;
  }
  offer(pa, A);
  offer(pb, B);
  if (score) *score = best;
  return best_w;
}

std::uint64_t best_word_in_range(const float* s, int bits, const WordRange& range) noexcept {
  const std::uint64_t w = sign_word(s, bits);
  for (int i = 0; i < range.count; ++i)
    if (w >= range.intervals[i].first && w <= range.intervals[i].last) return w;
  double best = 0.0;
  std::uint64_t best_w = 0;
  for (int i = 0; i < range.count; ++i) {
    double sc;
    const std::uint64_t c = best_word_in_interval(s, bits, range.intervals[i], &sc);
    if (i == 0 || sc > best || (sc == best && c < best_w)) {
      best = sc;
      best_w = c;
    }
  }
  return best_w;
}

double flip_probability(float s) noexcept {
  return 0.5 * std::min(1.0, std::fabs(std::fabs(static_cast<double>(s)) - 1.0));
}

}  // namespace sasse
