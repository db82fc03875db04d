#pragma once
// Private to the model-file layer: UTF-8 validation and a small strict JSON (RFC 8259)
// parser with a nesting cap.  The 'META' section is checked with it (and kept verbatim);
// the 'STAT' section's header is parsed with it into a JsonValue.
#include <cstddef>
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

namespace sasse {
namespace detail {

/// Offset of the first byte of p[0, n) that breaks UTF-8 (n if none): overlong forms,
/// surrogates and code points above U+10FFFF count as errors.
std::size_t utf8_error(const std::uint8_t* p, std::size_t n);

/// A parsed JSON value.  Numbers keep their double and, when written without fraction
/// or exponent and within int64, their exact integer.
struct JsonValue {
  enum class Type { null, boolean, number, string, array, object };
  Type type = Type::null;
  bool boolean = false;
  double number = 0.0;
  bool is_integer = false;
  std::int64_t integer = 0;
  std::string text;                                    ///< string value (UTF-8)
  std::vector<JsonValue> items;                        ///< array
  std::vector<std::pair<std::string, JsonValue>> members;  ///< object, in file order
  /// The member named `key` (the last one when repeated, as Python's json), or nullptr.
  const JsonValue* find(const std::string& key) const;
};

/// (offset, reason) of the first error of p[0, n) as one JSON object (RFC 8259, no NaN
/// or Infinity, nothing after it, objects and arrays nested at most kMaxMetaDepth
/// levels); reason is "" when valid.  p must be valid UTF-8 (utf8_error).  With `out`,
/// the object is also built there.
std::pair<std::size_t, const char*> json_parse_object(const std::uint8_t* p, std::size_t n,
                                                      JsonValue* out = nullptr);

}  // namespace detail
}  // namespace sasse
