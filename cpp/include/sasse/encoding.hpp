#pragma once
// The label encodings of a pose component, one row each in a constexpr table
// (docs/architecture.md, "Encodings"; the pattern of COLMAP's camera models, without
// the macros).  The model (decode, confidence), the file reader (encoding byte and
// bits validation), the bindings (names, `_core.encodings()`) and Python's parameter
// validation all read this table; nothing else switches on the encoding.
//
// Adding an encoding takes:
//   1. an enumerator in `Encoding`: its model-file byte (never reuse one);
//   2. its functions in encoding.cpp (decode; a confidence term; word_value and
//      word_range if it decodes b-bit words) and one row in kEncodings;
//   3. its encoder in python/sasse/codec.py (`_ENCODERS`: training is Python);
//   4. its numpy mirror in python/sasse/_reference (decode and confidence term);
//   5. its documented bits rule and a b to fit with in tests/test_encodings.py, whose
//      tests then run on every row of `_core.encodings()` (validation by the model,
//      the reader and Python; C++ = numpy decode; far-off confidence);
//   6. its byte in docs/model-format.md.
// The rotation representation is a second table of the same kind,
// kRotations below: it says how many components a pose has (3 + 4 or 3 + 9) and how
// the rotation components become a quaternion; the encoding rows stay per component.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <string>

#include "sasse/decode.hpp"

namespace sasse {

/// Label encodings supported by the model; the value is the file's encoding byte.
///  - ieee:       the paper's h(p): IEEE-754 bit pattern of each component, b in {16, 32, 64}.
///  - gray:       b-bit fixed point over the part's training range [lo, hi], Gray-coded,
///                1 <= b <= 32.  Never decodes to NaN; one flipped bit moves the value by a
///                bounded amount.
///  - continuous: no bits: the 7 pose components are regressed directly (ablation).
///  - thermometer: b thresholds evenly spaced over the part's training range; bit j of a
///                component is 1 iff its level round((v - lo) / (hi - lo) b) exceeds j,
///                1 <= b <= 64.  Decoded by counting ones (decode_thermometer).  Not in
///                the paper: each bit is a half-space of the value, which the linear
///                regressor can learn.
enum class Encoding : std::uint8_t { ieee = 0, gray = 1, continuous = 2, thermometer = 3 };

/// Rotation representations of the regressed pose; the value is the file's rotation
/// byte (header byte 44, since format 1.2).  A pose has 3 + components values, the
/// rotation first, then the camera centre [tx ty tz]:
///  - quaternion: [qw qx qy qz], canonical sign qw >= 0 (the paper).
///  - hemisphere: [qw qx qy qz] with the sign of each training pose taken nearest the
///                part's mean rotation (q . q_mean >= 0): no sign flip inside a part.
///                Decoded as quaternion (renormalized, qw >= 0 at output).
///  - matrix:     the 9 entries of the rotation matrix, row-major, each in [-1, 1];
///                decoded by projection onto SO(3) (3x3 SVD, det fixed to +1).
/// Adding one: an enumerator, a row in kRotations (functions in encoding.cpp), its
/// targets in python/sasse/codec.py (`pose_components`), its numpy decode in
/// python/sasse/_reference/model.py, and its byte in docs/model-format.md.
enum class Rotation : std::uint8_t { quaternion = 0, hemisphere = 1, matrix = 2 };

/// Most components of a pose of any rotation row (3 + 9).
inline constexpr int kMaxComponents = 12;

/// One rotation representation.
struct RotationInfo {
  Rotation code;
  const char* name;
  int components;  ///< rotation values per pose (4 or 9); a pose has 3 + components
  /// Unit quaternion q (qw >= 0) of the `components` safe rotation values r; the
  /// quaternion of `fallback` (the part's centre, same layout) where r is degenerate
  /// (norm below 1e-6).
  void (*to_quaternion)(const double* r, const double* fallback, double* q);
  /// Distance >= 0 of raw rotation values from the rotation manifold, in units of a
  /// quaternion's norm defect (continuous confidence): | |q| - 1 |, or
  /// ||M - proj(M)||_F / sqrt(3) (so (1 + e) R and (1 + e) q both give |e|).
  double (*defect)(const double* r);
  /// Factor that turns a change of the rotation values into a change of a unit
  /// quaternion (bit-encodings' confidence): 1, or 1 / (2 sqrt 2) for matrix entries
  /// (||dR||_F ~ 2 sqrt(2) ||dq|| for small rotations).
  double change_scale;
};

/// Row functions of kRotations, defined in encoding.cpp.
namespace rows {
void quaternion_of_quaternion(const double* r, const double* fallback, double* q);
void quaternion_of_matrix(const double* r, const double* fallback, double* q);
double norm_defect(const double* r);
double so3_defect(const double* r);
}  // namespace rows

/// The table, in code order (kRotations[i].code == i).
inline constexpr RotationInfo kRotations[] = {
    {Rotation::quaternion, "quaternion", 4, &rows::quaternion_of_quaternion, &rows::norm_defect, 1.0},
    {Rotation::hemisphere, "hemisphere", 4, &rows::quaternion_of_quaternion, &rows::norm_defect, 1.0},
    {Rotation::matrix, "matrix", 9, &rows::quaternion_of_matrix, &rows::so3_defect, 0.35355339059327373},
};
inline constexpr int kNumRotations = static_cast<int>(sizeof kRotations / sizeof kRotations[0]);

/// Row of a rotation byte / name, nullptr for an unknown one.
const RotationInfo* find_rotation(std::uint8_t code) noexcept;
const RotationInfo* find_rotation(const std::string& name) noexcept;
/// "'quaternion', 'hemisphere' or 'matrix'" and "0, 1 or 2".
std::string rotation_names_text();
std::string rotation_codes_text();
/// The rotation nearest (Frobenius) to the row-major 3x3 matrix m with det +1
/// (SVD: U diag(1, 1, det(U V^T)) V^T), row-major into out.
void nearest_rotation(const double* m, double* out) noexcept;

/// One component of one part, as the row functions see it.  Scores s of the component
/// are its label_width(bits) entries, MSB first.
struct ComponentContext {
  int bits = 0;                      ///< b
  double lo = 0.0, hi = 0.0;         ///< the part's training range of this component
  double center = 0.0;               ///< its fallback value (NaN decodes to it)
  const WordRange* range = nullptr;  ///< admissible words of the range decoder; nullptr: sign
};

/// Valid b: the `count` values of `choices` if count > 0, else the interval [min, max].
struct BitsRule {
  int min = 0, max = 0;
  int choices[3] = {0, 0, 0};
  int count = 0;
};

/// One encoding.  Function pointers that an encoding does not need are nullptr.
struct EncodingInfo {
  Encoding code;
  const char* name;
  BitsRule bits;
  /// Label columns per pose component for b bits (L = components label_width(b)).
  int (*label_width)(int bits);
  /// Raw component value of the scores s (may be NaN or out of range; the caller
  /// applies safe_value).
  double (*decode)(const float* s, const ComponentContext& c);
  /// The component's confidence term E_c >= 0 (docs/architecture.md, "Confidence"):
  /// the expected value change under bit flips (ieee, gray), step times the rises of
  /// the scores (thermometer), the distance outside [lo, hi] (continuous).
  double (*confidence_term)(const float* s, const ComponentContext& c);
  /// u >= 0 of a whole pose from its 3 + rot.components terms E and raw values v
  /// (rotation first), span = translation range (>= 1 um).  confidence = exp(-u)
  /// times the router factor.
  double (*uncertainty)(const double* E, const double* v, const RotationInfo& rot, double span);
  /// Value of one b-bit word (encodings that decode words; may be NaN for ieee).
  double (*word_value)(std::uint64_t word, const ComponentContext& c);
  /// The words of value in [lo, hi] for the range decoder; nullptr: every word is in
  /// range (or there are no words), so range decoding is sign decoding.
  WordRange (*word_range)(double lo, double hi, int bits);
};

/// Row functions, defined in encoding.cpp (named here so that the table is constexpr).
namespace rows {
int bit_width(int bits);   // b labels per component
int one_value(int bits);   // 1 label per component (the value itself)
double decode_ieee(const float* s, const ComponentContext& c);
double decode_gray(const float* s, const ComponentContext& c);
double decode_count(const float* s, const ComponentContext& c);
double decode_value(const float* s, const ComponentContext& c);
double ieee_word_value(std::uint64_t w, const ComponentContext& c);
double gray_word_value(std::uint64_t w, const ComponentContext& c);
double flip_term_ieee(const float* s, const ComponentContext& c);
double flip_term_gray(const float* s, const ComponentContext& c);
double rises_term(const float* s, const ComponentContext& c);
double excess_term(const float* s, const ComponentContext& c);
/// Bit encodings: u = |E_t| / span + 0.25 change_scale |E_rot| / 2.
double bit_change_uncertainty(const double* E, const double* v, const RotationInfo& rot, double span);
/// Regressed values: u = defect(v_rot) + |E| / span.
double range_excess_uncertainty(const double* E, const double* v, const RotationInfo& rot, double span);
}  // namespace rows

/// The table, in code order (kEncodings[i].code == i).
inline constexpr EncodingInfo kEncodings[] = {
    {Encoding::ieee, "ieee", {16, 64, {16, 32, 64}, 3}, &rows::bit_width, &rows::decode_ieee,
     &rows::flip_term_ieee, &rows::bit_change_uncertainty, &rows::ieee_word_value, &ieee_word_range},
    {Encoding::gray, "gray", {1, 32, {}, 0}, &rows::bit_width, &rows::decode_gray, &rows::flip_term_gray,
     &rows::bit_change_uncertainty, &rows::gray_word_value, nullptr},
    {Encoding::continuous, "continuous", {0, 0, {}, 0}, &rows::one_value, &rows::decode_value,
     &rows::excess_term, &rows::range_excess_uncertainty, nullptr, nullptr},
    {Encoding::thermometer, "thermometer", {1, 64, {}, 0}, &rows::bit_width, &rows::decode_count,
     &rows::rises_term, &rows::bit_change_uncertainty, nullptr, nullptr},
};
inline constexpr int kNumEncodings = static_cast<int>(sizeof kEncodings / sizeof kEncodings[0]);

/// Row of an encoding byte, nullptr for an unknown one.
const EncodingInfo* find_encoding(std::uint8_t code) noexcept;
/// Row of a name; nullptr for an unknown one.
const EncodingInfo* find_encoding(const std::string& name) noexcept;
/// Row of an encoding; throws std::invalid_argument for a value not in the table.
const EncodingInfo& encoding_info(Encoding e);

/// Name of an encoding ("ieee", "gray", "continuous", "thermometer"; "unknown").
const char* encoding_name(Encoding e) noexcept;

/// Whether b is valid for the row.
bool valid_bits(const EncodingInfo& e, int bits) noexcept;
/// The rule as text: braces "{16, 32, 64}" / "[1, 32]" / "{0}", or prose
/// "16, 32 or 64" / "1..32" / "0" (the reader's messages).
std::string bits_rule_text(const EncodingInfo& e, bool prose = false);
/// "'ieee', 'gray', 'continuous' or 'thermometer'" and "0, 1, 2 or 3".
std::string encoding_names_text();
std::string encoding_codes_text();

/// Safe value of a raw component value: NaN -> center, then clamped into [lo, hi].
inline double safe_value(double v, const ComponentContext& c) noexcept {
  if (std::isnan(v)) v = c.center;
  return std::min(std::max(v, c.lo), c.hi);
}

/// Word of a component's scores: sign decoding, or the range decoder when c.range is set.
inline std::uint64_t decode_component_word(const float* s, const ComponentContext& c) noexcept {
  return c.range ? best_word_in_range(s, c.bits, *c.range) : sign_word(s, c.bits);
}

/// Confidence in (0, 1] from u >= 0 and the router margin m >= 0 (+Inf when k = 1):
/// exp(-u) (1 - exp(-2 m) / 2), floored at the smallest positive normal double where
/// that underflows (far-off queries) or is NaN (scores that overflowed float32), so
/// it never reaches 0 and the ranking of every non-underflowing pair is unchanged.
double confidence_from(double u, double router_margin) noexcept;

}  // namespace sasse
