#pragma once
// Decoders from label scores to words, beyond the paper's sign(), and the bit-margin
// confidence of a decoded word (docs/architecture.md, "Decoders and confidence").
//
// Scores s_j of one component are MSB first (s[0] scores the top bit).  The bit score
// of a b-bit word w is  sum_j s_j * (+1 if bit j of w is 1 else -1);  sign decoding
// (bit = s_j > 0) maximizes it over all 2^b words, range decoding over the words
// whose value lies in the part's training range.
#include <array>
#include <cstdint>

namespace sasse {

/// How scores become words (model-file header byte 27).
///  - sign:  bit j = 1 iff s_j > 0 (the paper), then the safe decode clamps the value.
///  - range: the word of highest bit score among those whose IEEE value lies in the
///           part's training range (ieee only).  For gray every word decodes into
///           [lo, hi], so range decoding equals sign decoding there by construction;
///           continuous has no bits.  Both encodings accept either decoder.
enum class Decoder : std::uint8_t { sign = 0, range = 1 };

/// Inclusive interval [first, last] of unsigned b-bit words, first <= last.
struct WordInterval {
  std::uint64_t first = 0;
  std::uint64_t last = 0;
};

/// The b-bit IEEE words whose value lies in [rd(lo), ru(hi)], rd / ru rounding lo down
/// and hi up to values of the format (so the training labels, rounded to nearest when
/// encoded, are inside); both zeros count as 0; NaN and +-Inf are never inside.  A
/// bound beyond the largest finite value is cut there.  Monotone key order makes the
/// set one interval of keys, i.e. at most two word intervals: negatives (words
/// decreasing in value) first, then non-negatives.
struct WordRange {
  int count = 0;
  std::array<WordInterval, 2> intervals{};
};

/// Range of ieee words for the finite bounds lo <= hi, bits in {16, 32, 64}.
/// Throws std::invalid_argument for another bits, lo > hi or a non-finite bound.
WordRange ieee_word_range(double lo, double hi, int bits);

/// Bit score of `word` (b low bits) for the b scores s (MSB first), summed in double
/// from the MSB down.
double word_score(const float* s, int bits, std::uint64_t word) noexcept;

/// Sign word: bit j = 1 iff s_j > 0 (a score of exactly 0 reads as 0).  Inline: it is
/// the whole decoder of the default path.
inline std::uint64_t sign_word(const float* s, int bits) noexcept {
  std::uint64_t w = 0;
  for (int j = 0; j < bits; ++j) w = (w << 1) | static_cast<std::uint64_t>(s[j] > 0.0f);
  return w;
}

/// argmax of word_score over the words of `iv` (1 <= bits <= 64), exact, O(b): below
/// the first bit where first and last differ, the best word either equals a bound or
/// leaves it at one bit (first: a 0 raised to 1, last: a 1 lowered to 0) and takes
/// the sign bits below.  Ties go to the smallest word.  `score` receives its score
/// computed as prefix + bit + suffix in double (mathematically word_score).
std::uint64_t best_word_in_interval(const float* s, int bits, WordInterval iv,
                                    double* score = nullptr) noexcept;

/// The range decoder: the sign word if it lies in `range`, else the best word of each
/// interval, the higher score winning (ties: the smaller word).  range.count >= 1.
std::uint64_t best_word_in_range(const float* s, int bits, const WordRange& range) noexcept;

/// Flip-probability proxy of a bit with score s (labels are +-1, which the scores
/// reconstruct):  p(s) = 0.5 * min(1, | |s| - 1 |).  0.5 at s = 0 (ambiguous) and
/// again from |s| = 2 on: a score far beyond +-1 is extrapolation, which heavy
/// descriptor noise produces; with max(0, 1 - |s|) / 2 alone such queries looked the
/// most certain (measured in docs/architecture.md).
double flip_probability(float s) noexcept;

}  // namespace sasse
