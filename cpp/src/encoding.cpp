#include "sasse/encoding.hpp"

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <Eigen/LU>
#include <Eigen/SVD>

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

#include "sasse/codec.hpp"

namespace sasse {

static_assert(kNumEncodings == 4, "kEncodings and the Encoding enumerators must agree");
static_assert(kEncodings[0].code == Encoding::ieee && kEncodings[1].code == Encoding::gray &&
                  kEncodings[2].code == Encoding::continuous && kEncodings[3].code == Encoding::thermometer,
              "kEncodings must be in code order");

static_assert(kNumRotations == 3 && kRotations[0].code == Rotation::quaternion &&
                  kRotations[1].code == Rotation::hemisphere && kRotations[2].code == Rotation::matrix,
              "kRotations must be in code order");

void nearest_rotation(const double* m, double* out) noexcept {
  using M3 = Eigen::Matrix<double, 3, 3, Eigen::RowMajor>;
  const Eigen::Map<const M3> M(m);
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(M, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Eigen::Matrix3d& U = svd.matrixU();
  const Eigen::Matrix3d& V = svd.matrixV();
  // det(U V^T) is +-1; flipping the direction of the smallest singular value turns a
  // reflection into the nearest rotation (the Kabsch / orthogonal Procrustes rule).
  Eigen::Vector3d d(1.0, 1.0, (U * V.transpose()).determinant() < 0.0 ? -1.0 : 1.0);
  Eigen::Map<M3> R(out);
  R = U * d.asDiagonal() * V.transpose();
}

namespace rows {
namespace {
// Weight of the quaternion term against the translation term of u (both relative to
// their range): 0.25 cost 0.006-0.045 translation-error AUC against translation alone
// and added 0.01-0.07 rotation-error AUC (docs/architecture.md).
constexpr double kRotationWeight = 0.25;

// E_c of a word encoding: the expected change of the safe value when each bit j flips
// with probability flip_probability(s_j); w is the decoded word.
template <double (*Value)(std::uint64_t, const ComponentContext&)>
double flip_term(const float* s, const ComponentContext& c) {
  const int b = c.bits;
  const std::uint64_t w = decode_component_word(s, c);
  const double base = safe_value(Value(w, c), c);
  double e = 0.0;
  for (int j = 0; j < b; ++j) {
    const double pf = flip_probability(s[j]);
    if (pf > 0.0) e += pf * std::abs(safe_value(Value(w ^ (std::uint64_t{1} << (b - 1 - j)), c), c) - base);
  }
  return e;
}
}  // namespace

int bit_width(int bits) { return bits; }
int one_value(int) { return 1; }

double ieee_word_value(std::uint64_t w, const ComponentContext& c) { return decode_ieee_word(w, c.bits); }
double gray_word_value(std::uint64_t w, const ComponentContext& c) {
  return decode_gray_word(w, c.bits, c.lo, c.hi);
}
double decode_ieee(const float* s, const ComponentContext& c) {
  return ieee_word_value(decode_component_word(s, c), c);
}
double decode_gray(const float* s, const ComponentContext& c) {
  return gray_word_value(decode_component_word(s, c), c);
}
double decode_count(const float* s, const ComponentContext& c) {
  return decode_thermometer(s, c.bits, c.lo, c.hi);
}
double decode_value(const float* s, const ComponentContext&) { return static_cast<double>(s[0]); }

double flip_term_ieee(const float* s, const ComponentContext& c) { return flip_term<&ieee_word_value>(s, c); }
double flip_term_gray(const float* s, const ComponentContext& c) { return flip_term<&gray_word_value>(s, c); }

// A thermometer code's scores fall from +1 to -1 along the thresholds; every rise
// s[j+1] > s[j] contradicts the code, and E = step * (sum of the rises).  Bit-flip
// expectations ranked errors inversely for this code: ambiguous bits at the
// transition are normal (docs/architecture.md).
double rises_term(const float* s, const ComponentContext& c) {
  double e = 0.0;
  for (int j = 0; j + 1 < c.bits; ++j) e += std::max(0.0, static_cast<double>(s[j + 1]) - s[j]);
  return e * ((c.hi - c.lo) / c.bits);
}

double excess_term(const float* s, const ComponentContext& c) {
  const double v = s[0];
  return std::abs(v - std::min(std::max(v, c.lo), c.hi));
}

double bit_change_uncertainty(const double* E, const double*, const RotationInfo& rot, double span) {
  double eq2 = 0.0, et2 = 0.0;
  const int n = rot.components + 3;
  for (int k = 0; k < n; ++k) (k < rot.components ? eq2 : et2) += E[k] * E[k];
  return std::sqrt(et2) / span + kRotationWeight * rot.change_scale * std::sqrt(eq2) / 2.0;
}

double range_excess_uncertainty(const double* E, const double* v, const RotationInfo& rot, double span) {
  double out2 = 0.0;
  for (int k = 0; k < rot.components + 3; ++k) out2 += E[k] * E[k];
  return rot.defect(v) + std::sqrt(out2) / span;
}

void quaternion_of_quaternion(const double* r, const double* fallback, double* q) {
  // The expression of the format 1.0/1.1 decode (a 7-vector's head), so that old
  // files decode bit for bit.
  Eigen::Matrix<double, 7, 1> v = Eigen::Matrix<double, 7, 1>::Zero();
  v.head<4>() = Eigen::Map<const Eigen::Vector4d>(r);
  const double n = v.head<4>().norm();
  // Divided, not multiplied by 1 / n: the decode of format 1.0/1.1 files, bit for bit.
  const bool degenerate = !(n >= 1e-6) || !std::isfinite(n);
  for (int i = 0; i < 4; ++i) q[i] = degenerate ? fallback[i] : r[i] / n;
  if (q[0] < 0.0)
    for (int i = 0; i < 4; ++i) q[i] = -q[i];
}

void quaternion_of_matrix(const double* r, const double* fallback, double* q) {
  double n2 = 0.0;
  for (int i = 0; i < 9; ++i) n2 += r[i] * r[i];
  double R[9];
  nearest_rotation(!(n2 >= 1e-12) || !std::isfinite(n2) ? fallback : r, R);
  const Eigen::Quaterniond e(Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(R).eval());
  const double sign = e.w() < 0.0 ? -1.0 : 1.0;
  const double n = e.norm();
  q[0] = sign * e.w() / n;
  q[1] = sign * e.x() / n;
  q[2] = sign * e.y() / n;
  q[3] = sign * e.z() / n;
}

double norm_defect(const double* r) {
  return std::abs(std::sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2] + r[3] * r[3]) - 1.0);
}

double so3_defect(const double* r) {
  double R[9];
  nearest_rotation(r, R);
  double e2 = 0.0;
  for (int i = 0; i < 9; ++i) e2 += (r[i] - R[i]) * (r[i] - R[i]);
  return std::sqrt(e2 / 3.0);
}
}  // namespace rows

namespace {
// The row of a code table (kRotations, kEncodings) with this code or name, or null.
template <class Row, std::size_t N>
const Row* row_by_code(const Row (&table)[N], std::uint8_t code) noexcept {
  for (const Row& r : table)
    if (static_cast<std::uint8_t>(r.code) == code) return &r;
  return nullptr;
}
template <class Row, std::size_t N>
const Row* row_by_name(const Row (&table)[N], const std::string& name) noexcept {
  for (const Row& r : table)
    if (name == r.name) return &r;
  return nullptr;
}
}  // namespace

const RotationInfo* find_rotation(std::uint8_t code) noexcept { return row_by_code(kRotations, code); }
const RotationInfo* find_rotation(const std::string& name) noexcept { return row_by_name(kRotations, name); }
const EncodingInfo* find_encoding(std::uint8_t code) noexcept { return row_by_code(kEncodings, code); }
const EncodingInfo* find_encoding(const std::string& name) noexcept { return row_by_name(kEncodings, name); }

const EncodingInfo& encoding_info(Encoding e) {
  if (const EncodingInfo* row = find_encoding(static_cast<std::uint8_t>(e))) return *row;
  throw std::invalid_argument("unknown encoding " + std::to_string(static_cast<int>(e)));
}

const char* encoding_name(Encoding e) noexcept {
  const EncodingInfo* row = find_encoding(static_cast<std::uint8_t>(e));
  return row ? row->name : "unknown";
}

bool valid_bits(const EncodingInfo& e, int bits) noexcept {
  if (e.bits.count == 0) return bits >= e.bits.min && bits <= e.bits.max;
  return std::find(e.bits.choices, e.bits.choices + e.bits.count, bits) != e.bits.choices + e.bits.count;
}

namespace {
// "a, b or c" (prose) / "a, b, c" of n items item(i).
template <class F>
std::string join(int n, F item, bool prose) {
  std::string out;
  for (int i = 0; i < n; ++i) {
    if (i > 0) out += (prose && i == n - 1) ? " or " : ", ";
    out += item(i);
  }
  return out;
}
}  // namespace

std::string bits_rule_text(const EncodingInfo& e, bool prose) {
  const BitsRule& r = e.bits;
  if (r.count == 0 && r.min == r.max) return prose ? std::to_string(r.min) : "{" + std::to_string(r.min) + "}";
  if (r.count == 0)
    return prose ? std::to_string(r.min) + ".." + std::to_string(r.max)
                 : "[" + std::to_string(r.min) + ", " + std::to_string(r.max) + "]";
  const std::string list = join(r.count, [&](int i) { return std::to_string(r.choices[i]); }, prose);
  return prose ? list : "{" + list + "}";
}

std::string encoding_names_text() {
  return join(kNumEncodings, [](int i) { return std::string("'") + kEncodings[i].name + "'"; }, true);
}

std::string encoding_codes_text() {
  return join(kNumEncodings, [](int i) { return std::to_string(static_cast<int>(kEncodings[i].code)); }, true);
}

std::string rotation_names_text() {
  return join(kNumRotations, [](int i) { return std::string("'") + kRotations[i].name + "'"; }, true);
}

std::string rotation_codes_text() {
  return join(kNumRotations, [](int i) { return std::to_string(static_cast<int>(kRotations[i].code)); }, true);
}

double confidence_from(double u, double margin) noexcept {
  // A query near the router's decision boundary may be in the wrong part: at most a
  // halving, gone by a margin of about 2 (router scores are SVM decision values).
  const double router = std::isinf(margin) ? 1.0 : 1.0 - 0.5 * std::exp(-2.0 * margin);
  const double c = std::exp(-u) * router;
  // exp(-u) is subnormal from u ~ 708 on and 0 from ~745 (descriptors far outside the
  // training distribution); NaN if the scores overflowed float32.  The floor keeps the
  // documented range (0, 1] and leaves every normal value, hence their order, as is.
  constexpr double kFloor = std::numeric_limits<double>::min();
  return c >= kFloor ? c : kFloor;
}

}  // namespace sasse
