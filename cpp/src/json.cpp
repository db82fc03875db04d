#include "json.hpp"

#include <cctype>
#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <limits>

#include "sasse/format.hpp"

namespace sasse {
namespace detail {

std::size_t utf8_error(const std::uint8_t* p, std::size_t n) {
  std::size_t i = 0;
  while (i < n) {
    const std::uint8_t c = p[i];
    std::size_t len;
    std::uint32_t cp;
    if (c < 0x80) { ++i; continue; }
    if ((c & 0xE0) == 0xC0) { len = 2; cp = c & 0x1Fu; }
    else if ((c & 0xF0) == 0xE0) { len = 3; cp = c & 0x0Fu; }
    else if ((c & 0xF8) == 0xF0) { len = 4; cp = c & 0x07u; }
    else return i;
    if (i + len > n) return i;
    for (std::size_t k = 1; k < len; ++k) {
      if ((p[i + k] & 0xC0) != 0x80) return i;
      cp = (cp << 6) | (p[i + k] & 0x3Fu);
    }
    const std::uint32_t min_cp = len == 2 ? 0x80 : len == 3 ? 0x800 : 0x10000;
    if (cp < min_cp || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF)) return i;
    i += len;
  }
  return n;
}

const JsonValue* JsonValue::find(const std::string& key) const {
  const JsonValue* hit = nullptr;
  for (const auto& kv : members)
    if (kv.first == key) hit = &kv.second;
  return hit;
}

namespace {

// Recursive descent over the RFC 8259 grammar; builds the value when `out` is given.
// Nesting deeper than kMaxMetaDepth is an error at the opening bracket.
class JsonParser {
 public:
  JsonParser(const std::uint8_t* p, std::size_t n) : p_(p), n_(n) {}
  std::pair<std::size_t, const char*> run(JsonValue* out) {
    ws();
    if (i_ >= n_ || p_[i_] != '{') return {i_, "expected a JSON object"};
    if (!value(1, out)) return {i_, why_};
    ws();
    if (i_ != n_) return {i_, "trailing characters after the JSON object"};
    return {n_, ""};
  }

 private:
  bool fail(const char* why) { why_ = why; return false; }
  void ws() {
    while (i_ < n_ && (p_[i_] == ' ' || p_[i_] == '\t' || p_[i_] == '\n' || p_[i_] == '\r')) ++i_;
  }
  bool lit(const char* w) {
    const std::size_t len = std::strlen(w);
    if (n_ - i_ < len || std::memcmp(p_ + i_, w, len) != 0) return fail("invalid JSON value");
    i_ += len;
    return true;
  }
  bool digits() {
    const std::size_t s = i_;
    while (i_ < n_ && p_[i_] >= '0' && p_[i_] <= '9') ++i_;
    return i_ > s || fail("invalid JSON number");
  }
  bool number(JsonValue* out) {
    const std::size_t start = i_;
    bool integral = true;
    if (p_[i_] == '-') ++i_;
    if (i_ < n_ && p_[i_] == '0') {
      ++i_;
    } else if (!digits()) {
      return false;
    }
    if (i_ < n_ && p_[i_] == '.') { integral = false; ++i_; if (!digits()) return false; }
    if (i_ < n_ && (p_[i_] == 'e' || p_[i_] == 'E')) {
      integral = false;
      ++i_;
      if (i_ < n_ && (p_[i_] == '+' || p_[i_] == '-')) ++i_;
      if (!digits()) return false;
    }
    if (out) {
      const std::string t(reinterpret_cast<const char*>(p_ + start), i_ - start);
      out->type = JsonValue::Type::number;
      out->number = std::strtod(t.c_str(), nullptr);  // the grammar above is strtod's subset
      if (integral) {
        errno = 0;
        const long long v = std::strtoll(t.c_str(), nullptr, 10);
        out->is_integer = errno != ERANGE;
        out->integer = v;
      }
    }
    return true;
  }
  static int hex(std::uint8_t c) {
    return c <= '9' ? c - '0' : (c | 0x20) - 'a' + 10;
  }
  static void put_utf8(std::string& s, std::uint32_t cp) {
    if (cp < 0x80) {
      s += static_cast<char>(cp);
    } else if (cp < 0x800) {
      s += static_cast<char>(0xC0 | (cp >> 6));
      s += static_cast<char>(0x80 | (cp & 0x3F));
    } else if (cp < 0x10000) {
      s += static_cast<char>(0xE0 | (cp >> 12));
      s += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
      s += static_cast<char>(0x80 | (cp & 0x3F));
    } else {
      s += static_cast<char>(0xF0 | (cp >> 18));
      s += static_cast<char>(0x80 | ((cp >> 12) & 0x3F));
      s += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
      s += static_cast<char>(0x80 | (cp & 0x3F));
    }
  }
  // The input is already valid UTF-8, so strings only need their escapes checked.
  bool string(std::string* out) {
    ++i_;  // opening quote
    std::uint32_t high = 0;  // a pending high surrogate of a \u pair
    while (i_ < n_) {
      const std::uint8_t c = p_[i_];
      if (c == '"') {
        if (out && high) put_utf8(*out, 0xFFFD);
        ++i_;
        return true;
      }
      if (c < 0x20) return fail("control character in a JSON string");
      if (c == '\\') {
        if (++i_ >= n_) break;
        const std::uint8_t e = p_[i_];
        if (e == 'u') {
          for (int k = 1; k <= 4; ++k)
            if (i_ + k >= n_ || !std::isxdigit(p_[i_ + k])) return fail("invalid \\u escape in a JSON string");
          if (out) {
            std::uint32_t u = 0;
            for (int k = 1; k <= 4; ++k) u = u << 4 | static_cast<std::uint32_t>(hex(p_[i_ + k]));
            if (high && u >= 0xDC00 && u <= 0xDFFF) {
              put_utf8(*out, 0x10000 + ((high - 0xD800) << 10) + (u - 0xDC00));
              high = 0;
            } else {
              if (high) put_utf8(*out, 0xFFFD);  // a lone surrogate has no UTF-8 form
              high = 0;
              if (u >= 0xD800 && u <= 0xDBFF) high = u;
              else put_utf8(*out, (u >= 0xDC00 && u <= 0xDFFF) ? 0xFFFD : u);
            }
          }
          i_ += 4;
        } else if (!std::strchr("\"\\/bfnrt", e) || e == 0) {
          return fail("invalid escape in a JSON string");
        } else if (out) {
          if (high) { put_utf8(*out, 0xFFFD); high = 0; }
          const char* from = "\"\\/bfnrt";
          const char* to = "\"\\/\b\f\n\r\t";
          *out += to[std::strchr(from, e) - from];
        }
      } else if (out) {
        if (high) { put_utf8(*out, 0xFFFD); high = 0; }
        *out += static_cast<char>(c);
      }
      ++i_;
    }
    return fail("unterminated JSON string");
  }
  bool value(int depth, JsonValue* out) {
    ws();
    if (i_ >= n_) return fail("truncated JSON");
    const std::uint8_t c = p_[i_];
    if (c == '{' || c == '[') {
      if (depth > kMaxMetaDepth) return fail("JSON nested deeper than the cap of 64 levels");
      const std::uint8_t close = c == '{' ? '}' : ']';
      if (out) out->type = c == '{' ? JsonValue::Type::object : JsonValue::Type::array;
      ++i_;
      ws();
      if (i_ < n_ && p_[i_] == close) { ++i_; return true; }
      while (true) {
        JsonValue* slot = nullptr;
        if (c == '{') {
          ws();
          if (i_ >= n_ || p_[i_] != '"') return fail("expected a string key in a JSON object");
          std::string key;
          if (!string(out ? &key : nullptr)) return false;
          ws();
          if (i_ >= n_ || p_[i_] != ':') return fail("expected ':' in a JSON object");
          ++i_;
          if (out) {
            out->members.emplace_back(std::move(key), JsonValue{});
            slot = &out->members.back().second;
          }
        } else if (out) {
          out->items.emplace_back();
          slot = &out->items.back();
        }
        if (!value(depth + 1, slot)) return false;
        ws();
        if (i_ < n_ && p_[i_] == ',') { ++i_; continue; }
        if (i_ < n_ && p_[i_] == close) { ++i_; return true; }
        return fail(c == '{' ? "expected ',' or '}' in a JSON object" : "expected ',' or ']' in a JSON array");
      }
    }
    if (c == '"') {
      if (out) out->type = JsonValue::Type::string;
      return string(out ? &out->text : nullptr);
    }
    if (c == '-' || (c >= '0' && c <= '9')) return number(out);
    if (c == 't' || c == 'f') {
      if (out) { out->type = JsonValue::Type::boolean; out->boolean = c == 't'; }
      return lit(c == 't' ? "true" : "false");
    }
    if (c == 'n') return lit("null");
    return fail("invalid JSON value");
  }

  const std::uint8_t* p_;
  std::size_t n_;
  std::size_t i_ = 0;
  const char* why_ = "";
};

}  // namespace

std::pair<std::size_t, const char*> json_parse_object(const std::uint8_t* p, std::size_t n, JsonValue* out) {
  return JsonParser(p, n).run(out);
}

}  // namespace detail
}  // namespace sasse
