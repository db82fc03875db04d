#include "sasse/format.hpp"

#if defined(SASSE_HAVE_CLMUL_CRC)
#include "crc32_clmul.hpp"
#endif

#include <algorithm>
#include <array>
#include <cstdio>
#include <cctype>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <memory>
#include <system_error>
#include <utility>
#include <fstream>
#include <limits>

#include "kernels.hpp"
#include "sasse/codec.hpp"

namespace sasse {

FormatError::FormatError(const std::string& source, std::uint64_t offset, const std::string& what)
    : std::runtime_error(source + ": byte " + std::to_string(offset) + ": " + what),
      source_(source),
      offset_(offset) {}

namespace {

#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_BIG_ENDIAN__
constexpr bool kLittleEndianHost = false;
#else
constexpr bool kLittleEndianHost = true;
#endif

// Slicing-by-16 tables: t[0] is the classic byte table, t[k][i] advances t[k-1][i] by
// one more zero byte, so sixteen input bytes are folded per step.
using CrcTables = std::array<std::array<std::uint32_t, 256>, 16>;
CrcTables make_crc_tables() {
  CrcTables t{};
  for (std::uint32_t i = 0; i < 256; ++i) {
    std::uint32_t c = i;
    for (int k = 0; k < 8; ++k) c = (c & 1u) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
    t[0][i] = c;
  }
  for (std::uint32_t i = 0; i < 256; ++i)
    for (int k = 1; k < 16; ++k) t[k][i] = (t[k - 1][i] >> 8) ^ t[0][t[k - 1][i] & 0xffu];
  return t;
}

// The CRC register (not inverted) after `size` more bytes, slicing-by-16.
std::uint32_t crc32_tables(std::uint32_t crc, const std::uint8_t* data, std::size_t size) noexcept {
  static const CrcTables t = make_crc_tables();
  std::size_t i = 0;
  for (; i + 16 <= size; i += 16) {
    const std::uint8_t* b = data + i;
    const std::uint32_t lo = crc ^ (static_cast<std::uint32_t>(b[0]) | (static_cast<std::uint32_t>(b[1]) << 8) |
                                    (static_cast<std::uint32_t>(b[2]) << 16) |
                                    (static_cast<std::uint32_t>(b[3]) << 24));
    crc = t[15][lo & 0xffu] ^ t[14][(lo >> 8) & 0xffu] ^ t[13][(lo >> 16) & 0xffu] ^ t[12][lo >> 24] ^
          t[11][b[4]] ^ t[10][b[5]] ^ t[9][b[6]] ^ t[8][b[7]] ^ t[7][b[8]] ^ t[6][b[9]] ^
          t[5][b[10]] ^ t[4][b[11]] ^ t[3][b[12]] ^ t[2][b[13]] ^ t[1][b[14]] ^ t[0][b[15]];
  }
  for (; i < size; ++i) crc = t[0][(crc ^ data[i]) & 0xffu] ^ (crc >> 8);
  return crc;
}

#if defined(SASSE_HAVE_CLMUL_CRC)
bool cpu_has_clmul() noexcept {
  static const bool ok = __builtin_cpu_supports("pclmul") && __builtin_cpu_supports("sse4.1");
  return ok;
}
#endif

std::string hex32(std::uint32_t v) {
  char buf[11];
  std::snprintf(buf, sizeof buf, "0x%08x", v);
  return buf;
}

std::string printable_tag(const std::uint8_t* p) {
  std::string s;
  for (int i = 0; i < 4; ++i) {
    const char c = static_cast<char>(p[i]);
    if (c >= 32 && c < 127) {
      s += c;
    } else {
      char buf[5];
      std::snprintf(buf, sizeof buf, "\\x%02x", p[i]);
      s += buf;
    }
  }
  return s;
}

// Bounds-checked little-endian cursor over the input; every read names its offset.
class Reader {
 public:
  Reader(const std::uint8_t* data, std::size_t size, const std::string& source)
      : data_(data), size_(size), source_(source) {}

  [[noreturn]] void fail(std::uint64_t at, const std::string& what) const {
    throw FormatError(source_, at, what);
  }
  std::size_t pos() const noexcept { return pos_; }
  std::size_t remaining() const noexcept { return size_ - pos_; }
  // `what` is a literal: strings are built only on failure (the hot path reads
  // hundreds of thousands of weights).
  void need(std::uint64_t bytes, const char* what) const {
    if (bytes > remaining())
      fail(pos_, std::string("truncated ") + what + ": expected " + std::to_string(bytes) +
                     " bytes, found " + std::to_string(remaining()));
  }
  void seek(std::size_t p) { pos_ = p; }
  const std::uint8_t* here() const noexcept { return data_ + pos_; }

  template <class T>
  T get(const char* what) {
    need(sizeof(T), what);
    T v = 0;
    for (std::size_t i = 0; i < sizeof(T); ++i)
      v = static_cast<T>(v | (static_cast<T>(data_[pos_ + i]) << (8 * i)));
    pos_ += sizeof(T);
    return v;
  }
  float get_f32(const char* what) { return bits_to_float(get<std::uint32_t>(what)); }
  double get_f64(const char* what) { return bits_to_double(get<std::uint64_t>(what)); }

  // n float32 values (little-endian) into dst.
  void get_f32_array(float* dst, std::size_t n, const char* what) {
    need(static_cast<std::uint64_t>(n) * 4, what);
    if (kLittleEndianHost) {
      std::memcpy(dst, data_ + pos_, n * 4);
      pos_ += n * 4;
    } else {
      for (std::size_t i = 0; i < n; ++i) dst[i] = get_f32(what);
    }
  }

  // n weights of the storage type, widened to float32 (row-major into dst).
  void get_weights(WeightStorage st, float* dst, std::size_t n, const char* what) {
    if (st == WeightStorage::float32) return get_f32_array(dst, n, what);
    need(static_cast<std::uint64_t>(n) * 2, what);
    const auto widen = detail::best_kernels().half_to_float;  // F16C where available
    if (kLittleEndianHost && reinterpret_cast<std::uintptr_t>(data_ + pos_) % alignof(std::uint16_t) == 0) {
      // In place: the file's little-endian halves are the host's (the model reader
      // widens every row of W here, so no copy through a buffer).
      widen(reinterpret_cast<const std::uint16_t*>(data_ + pos_), dst, n);
      pos_ += n * 2;
      return;
    }
    // A big-endian host, or halves at an odd address (a caller's buffer may start
    // anywhere): through an aligned buffer, byte order fixed by get<>.
    std::uint16_t h[1024];
    for (std::size_t i0 = 0; i0 < n; i0 += 1024) {
      const std::size_t m = std::min<std::size_t>(1024, n - i0);
      if (kLittleEndianHost) {
        std::memcpy(h, data_ + pos_, m * 2);
        pos_ += m * 2;
      } else {
        for (std::size_t i = 0; i < m; ++i) h[i] = get<std::uint16_t>(what);
      }
      widen(h, dst + i0, m);
    }
  }

 private:
  const std::uint8_t* data_;
  std::size_t size_;
  std::string source_;
  std::size_t pos_ = 0;
};

// Offset of the first byte that breaks UTF-8 (size if none): overlong forms,
// surrogates and code points above U+10FFFF count as errors.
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

// Strict JSON (RFC 8259) validator: returns the offset of the first byte that breaks
// the grammar, or n when p[0, n) is one JSON object.  Nesting deeper than
// kMaxMetaDepth is an error (at the opening bracket); NaN / Infinity are not JSON.
// The input is already valid UTF-8, so strings only need their escapes checked.
class JsonCheck {
 public:
  JsonCheck(const std::uint8_t* p, std::size_t n) : p_(p), n_(n) {}
  // (offset, reason) of the first error; reason empty when valid.
  std::pair<std::size_t, const char*> run() {
    ws();
    if (i_ >= n_ || p_[i_] != '{') return {i_, "expected a JSON object"};
    if (!value(1)) return {i_, why_};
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
  bool number() {
    if (p_[i_] == '-') ++i_;
    if (i_ < n_ && p_[i_] == '0') {
      ++i_;
    } else if (!digits()) {
      return false;
    }
    if (i_ < n_ && p_[i_] == '.') { ++i_; if (!digits()) return false; }
    if (i_ < n_ && (p_[i_] == 'e' || p_[i_] == 'E')) {
      ++i_;
      if (i_ < n_ && (p_[i_] == '+' || p_[i_] == '-')) ++i_;
      if (!digits()) return false;
    }
    return true;
  }
  bool string() {
    ++i_;  // opening quote
    while (i_ < n_) {
      const std::uint8_t c = p_[i_];
      if (c == '"') { ++i_; return true; }
      if (c < 0x20) return fail("control character in a JSON string");
      if (c == '\\') {
        if (++i_ >= n_) break;
        const std::uint8_t e = p_[i_];
        if (e == 'u') {
          for (int k = 1; k <= 4; ++k)
            if (i_ + k >= n_ || !std::isxdigit(p_[i_ + k])) return fail("invalid \\u escape in a JSON string");
          i_ += 4;
        } else if (!std::strchr("\"\\/bfnrt", e) || e == 0) {
          return fail("invalid escape in a JSON string");
        }
      }
      ++i_;
    }
    return fail("unterminated JSON string");
  }
  bool value(int depth) {
    ws();
    if (i_ >= n_) return fail("truncated JSON");
    const std::uint8_t c = p_[i_];
    if (c == '{' || c == '[') {
      if (depth > kMaxMetaDepth) return fail("JSON nested deeper than the cap of 64 levels");
      const std::uint8_t close = c == '{' ? '}' : ']';
      ++i_;
      ws();
      if (i_ < n_ && p_[i_] == close) { ++i_; return true; }
      while (true) {
        if (c == '{') {
          ws();
          if (i_ >= n_ || p_[i_] != '"') return fail("expected a string key in a JSON object");
          if (!string()) return false;
          ws();
          if (i_ >= n_ || p_[i_] != ':') return fail("expected ':' in a JSON object");
          ++i_;
        }
        if (!value(depth + 1)) return false;
        ws();
        if (i_ < n_ && p_[i_] == ',') { ++i_; continue; }
        if (i_ < n_ && p_[i_] == close) { ++i_; return true; }
        return fail(c == '{' ? "expected ',' or '}' in a JSON object" : "expected ',' or ']' in a JSON array");
      }
    }
    if (c == '"') return string();
    if (c == '-' || (c >= '0' && c <= '9')) return number();
    if (c == 't') return lit("true");
    if (c == 'f') return lit("false");
    if (c == 'n') return lit("null");
    return fail("invalid JSON value");
  }

  const std::uint8_t* p_;
  std::size_t n_;
  std::size_t i_ = 0;
  const char* why_ = "";
};

bool printable_ascii_tag(const std::uint8_t* p) {
  for (int i = 0; i < 4; ++i)
    if (p[i] <= 0x20 || p[i] >= 0x7f) return false;
  return true;
}

}  // namespace

std::uint32_t crc32(const std::uint8_t* data, std::size_t size, std::uint32_t crc) noexcept {
  crc = ~crc;
#if defined(SASSE_HAVE_CLMUL_CRC)
  // Carry-less multiplication where the CPU has it (x86-64: PCLMULQDQ + SSE4.1),
  // 64 bytes and up, in multiples of 16 bytes; the tail by the tables.
  if (size >= 64 && cpu_has_clmul()) {
    const std::size_t head = size & ~static_cast<std::size_t>(15);
    crc = detail::crc32_clmul_raw(crc, data, head);
    data += head;
    size -= head;
  }
#endif
  return ~crc32_tables(crc, data, size);
}

namespace {

// The fixed header, every check that needs only its bytes and the file size done:
// size cap, magic, major version, header CRC, header size, payload size.  `data` holds
// the first `avail` bytes of a file of `size` bytes (avail = min(size, 64) when called
// on a file's first bytes, so a huge file is refused before its payload is read).
struct Header {
  std::uint16_t version_major, version_minor;
  std::uint32_t header_size, dim, parts, bits;
  std::uint8_t encoding, storage, descriptor, decoder, rotation;
  std::uint32_t num_sections;
  std::uint64_t payload_size;
  std::uint32_t payload_crc_stored;
};

Header parse_header(const std::uint8_t* data, std::size_t avail, std::uint64_t size,
                    const std::string& source) {
  Reader rd(data, avail, source);
  if (size == 0) rd.fail(0, "empty file: expected a " + std::to_string(kHeaderBytes) + "-byte header");
  if (size > kMaxModelBytes)
    rd.fail(0, "file of " + std::to_string(size) + " bytes exceeds the cap of " +
                   std::to_string(kMaxModelBytes) + " bytes");
  if (size < 4 || std::memcmp(data, "SASS", 4) != 0) {
    rd.need(4, "magic");
    rd.fail(0, "bad magic: expected \"SASS\", found \"" + printable_tag(data) + "\"");
  }
  rd.seek(4);
  const auto version_major = rd.get<std::uint16_t>("header (format version)");
  const auto version_minor = rd.get<std::uint16_t>("header (format version)");
  if (version_major != kFormatVersionMajor)
    rd.fail(4, "unsupported format version " + std::to_string(version_major) + "." +
                   std::to_string(version_minor) + ": this reader supports " +
                   std::to_string(kFormatVersionMajor) + ".x");
  rd.need(kHeaderBytes - rd.pos(), "header");
  const std::uint32_t header_crc_stored =
      static_cast<std::uint32_t>(data[60]) | (static_cast<std::uint32_t>(data[61]) << 8) |
      (static_cast<std::uint32_t>(data[62]) << 16) | (static_cast<std::uint32_t>(data[63]) << 24);
  const std::uint32_t header_crc = crc32(data, 60);
  if (header_crc != header_crc_stored)
    rd.fail(60, "header checksum mismatch: expected " + hex32(header_crc_stored) +
                    " (stored), computed " + hex32(header_crc));
  const auto header_size = rd.get<std::uint32_t>("header");
  const auto dim = rd.get<std::uint32_t>("header");
  const auto parts = rd.get<std::uint32_t>("header");
  const auto bits = rd.get<std::uint32_t>("header");
  const auto encoding = rd.get<std::uint8_t>("header");
  const auto storage = rd.get<std::uint8_t>("header");
  const auto descriptor = rd.get<std::uint8_t>("header");
  // Byte 27 was reserved (zero) in 1.0 and is the decoder from 1.1 on: a 1.0 file
  // reads as the sign decoder, which is what every 1.0 reader did.
  const auto decoder = rd.get<std::uint8_t>("header");
  const auto num_sections = rd.get<std::uint32_t>("header");
  const auto payload_size = rd.get<std::uint64_t>("header");
  const auto payload_crc_stored = rd.get<std::uint32_t>("header");
  // Byte 44 was reserved (zero) up to 1.1 and is the rotation from 1.2 on: an older
  // file reads as the canonical quaternion, which is what every older reader did.
  const auto rotation = rd.get<std::uint8_t>("header");

  if (header_size < kHeaderBytes || header_size > size)
    rd.fail(8, "header size: expected " + std::to_string(kHeaderBytes) + " <= size <= " +
                   std::to_string(size) + ", found " + std::to_string(header_size));
  if (payload_size != size - header_size)
    rd.fail(32, "payload size: header says " + std::to_string(payload_size) +
                    " bytes, file holds " + std::to_string(size - header_size) +
                    (payload_size > size - header_size ? " (truncated file)" : " (trailing bytes)"));
  return Header{version_major, version_minor, header_size, dim, parts, bits, encoding, storage,
                descriptor, decoder, rotation, num_sections, payload_size, payload_crc_stored};
}

}  // namespace

namespace {

// read_model, and with `w_at` the parts' W are not widened: their byte offsets in `data`
// are stored in (*w_at)[part] and spec W left 0 x 0 (Model::from_file widens them
// straight into the model's padded layout).
ModelFile read_model_impl(const std::uint8_t* data, std::size_t size, const std::string& source,
                          std::vector<std::size_t>* w_at) {
  const Header h = parse_header(data, size, size, source);
  Reader rd(data, size, source);
  ModelFile mf;
  mf.version_major = h.version_major;
  mf.version_minor = h.version_minor;
  const auto header_size = h.header_size;
  const auto dim = h.dim;
  const auto parts = h.parts;
  const auto bits = h.bits;
  const auto encoding = h.encoding;
  const auto storage = h.storage;
  const auto descriptor = h.descriptor;
  const auto decoder = h.decoder;
  const auto rotation = h.rotation;
  const auto num_sections = h.num_sections;
  const auto payload_crc_stored = h.payload_crc_stored;
  const std::uint32_t payload_crc = crc32(data + header_size, size - header_size);
  if (payload_crc != payload_crc_stored)
    rd.fail(40, "payload checksum mismatch: expected " + hex32(payload_crc_stored) +
                    " (stored), computed " + hex32(payload_crc));
  if (dim < 1 || dim > kMaxDim)
    rd.fail(12, "dim: expected 1 <= d <= " + std::to_string(kMaxDim) + ", found " + std::to_string(dim));
  if (parts < 1 || parts > kMaxParts)
    rd.fail(16, "num_parts: expected 1 <= k <= " + std::to_string(kMaxParts) + ", found " +
                    std::to_string(parts));
  const EncodingInfo* enc = find_encoding(encoding);
  if (!enc) rd.fail(24, "encoding: expected " + encoding_codes_text() + ", found " + std::to_string(encoding));
  if (storage > 1) rd.fail(25, "storage dtype: expected 0 (float16) or 1 (float32), found " + std::to_string(storage));
  if (descriptor > 2) rd.fail(26, "descriptor kind: expected 0, 1 or 2, found " + std::to_string(descriptor));
  if (decoder > 1) rd.fail(27, "decoder: expected 0 (sign) or 1 (range), found " + std::to_string(decoder));
  const RotationInfo* rot = find_rotation(rotation);
  if (!rot) rd.fail(44, "rotation: expected " + rotation_codes_text() + ", found " + std::to_string(rotation));
  ModelSpec& s = mf.spec;
  s.encoding = static_cast<Encoding>(encoding);
  s.storage = static_cast<WeightStorage>(storage);
  s.decoder = static_cast<Decoder>(decoder);
  s.rotation = rot->code;
  s.dim = static_cast<int>(dim);
  mf.descriptor = static_cast<DescriptorKind>(descriptor);
  if (!valid_bits(*enc, static_cast<int>(bits)))
    rd.fail(20, "bits: expected " + bits_rule_text(*enc, true) + " for this encoding, found " + std::to_string(bits));
  s.bits = static_cast<int>(bits);
  const int C = 3 + rot->components;  // pose components
  const std::uint64_t L = static_cast<std::uint64_t>(C) * enc->label_width(s.bits);
  const std::uint64_t wbytes = s.storage == WeightStorage::float16 ? 2 : 4;

  rd.seek(header_size);
  if (w_at) w_at->assign(parts, 0);
  bool have_router = false, have_meta = false;
  std::vector<bool> have_part(parts, false);
  s.parts.resize(parts);
  for (std::uint32_t i = 0; i < num_sections; ++i) {
    const std::size_t at = rd.pos();
    rd.need(16, "section header");
    const std::uint8_t* tag = rd.here();
    const std::string tname = printable_tag(tag);
    if (!printable_ascii_tag(tag))
      rd.fail(at, "section tag: expected 4 printable ASCII characters, found '" + tname + "'");
    rd.seek(at + 4);
    const auto flags = rd.get<std::uint32_t>("section header");
    const auto length = rd.get<std::uint64_t>("section header");
    const std::size_t body = rd.pos();
    if (length > rd.remaining())
      rd.fail(at + 8, "section '" + tname + "' length: expected at most " +
                          std::to_string(rd.remaining()) + " bytes, found " + std::to_string(length));
    const std::uint64_t padded_len = (length + 7) / 8 * 8;
    const std::size_t next = body + static_cast<std::size_t>(std::min<std::uint64_t>(padded_len, rd.remaining()));
    auto expect_len = [&](std::uint64_t want, const std::string& why) {
      if (length != want)
        rd.fail(at + 8, "section '" + tname + "' length: expected " + std::to_string(want) +
                            " bytes " + why + ", found " + std::to_string(length));
    };
    if (std::memcmp(tag, "ROUT", 4) == 0) {
      if (have_router) rd.fail(at, "duplicate 'ROUT' section");
      if (parts == 1) rd.fail(at, "'ROUT' section in a model with one part");
      const std::uint64_t n = static_cast<std::uint64_t>(parts - 1) * (dim + 1ull);
      expect_len(n * wbytes, "for (k-1) x (d+1) = " + std::to_string(parts - 1) + " x " +
                                 std::to_string(dim + 1ull) + " weights");
      s.router.resize(parts - 1, dim + 1);
      rd.get_weights(s.storage, s.router.data(), static_cast<std::size_t>(n), "router");
      have_router = true;
    } else if (std::memcmp(tag, "PART", 4) == 0) {
      rd.need(16, "'PART' section header");
      const auto index = rd.get<std::uint32_t>("part header");
      const auto r = rd.get<std::uint32_t>("part header");
      const auto l = rd.get<std::uint32_t>("part header");
      rd.get<std::uint32_t>("part header");  // reserved
      if (index >= parts) rd.fail(body, "part index: expected < " + std::to_string(parts) + ", found " + std::to_string(index));
      if (have_part[index]) rd.fail(body, "duplicate part " + std::to_string(index));
      if (l != L) rd.fail(body + 8, "part label dim: expected " + std::to_string(L) + ", found " + std::to_string(l));
      if (r < 1 || r > L) rd.fail(body + 4, "part r: expected 1 <= r <= " + std::to_string(L) + ", found " + std::to_string(r));
      const std::uint64_t want = 16 + (static_cast<std::uint64_t>(dim) * r + r * L) * wbytes +
                                 (r + L) * 4 + 3ull * C * 8;
      expect_len(want, "for d = " + std::to_string(dim) + ", r = " + std::to_string(r) +
                           ", L = " + std::to_string(L));
      Part& p = s.parts[index];
      const std::uint64_t wlen = static_cast<std::uint64_t>(dim) * r * wbytes;
      if (w_at) {
        rd.need(wlen, "W");
        (*w_at)[index] = rd.pos();
        rd.seek(rd.pos() + static_cast<std::size_t>(wlen));
      } else {
        p.W.resize(dim, r);
        rd.get_weights(s.storage, p.W.data(), static_cast<std::size_t>(dim) * r, "W");
      }
      p.Z.resize(r, static_cast<Eigen::Index>(L));
      rd.get_weights(s.storage, p.Z.data(), static_cast<std::size_t>(r * L), "Z");
      p.c.resize(r);
      rd.get_f32_array(p.c.data(), r, "c");
      p.mu.resize(static_cast<Eigen::Index>(L));
      rd.get_f32_array(p.mu.data(), static_cast<std::size_t>(L), "mu");
      p.lo.resize(C);
      p.hi.resize(C);
      p.center.resize(C);
      for (int j = 0; j < C; ++j) p.lo[j] = rd.get_f64("lo");
      for (int j = 0; j < C; ++j) p.hi[j] = rd.get_f64("hi");
      for (int j = 0; j < C; ++j) p.center[j] = rd.get_f64("center");
      have_part[index] = true;
    } else if (std::memcmp(tag, "META", 4) == 0) {
      if (have_meta) rd.fail(at, "duplicate 'META' section");
      const std::size_t bad = utf8_error(rd.here(), static_cast<std::size_t>(length));
      if (bad != static_cast<std::size_t>(length))
        rd.fail(body + bad, "'META' section: expected UTF-8 JSON, found an invalid UTF-8 byte");
      const auto [jat, jwhy] = JsonCheck(rd.here(), static_cast<std::size_t>(length)).run();
      if (jat != static_cast<std::size_t>(length) || *jwhy)
        rd.fail(body + jat, std::string("'META' section: expected a UTF-8 JSON object, found ") + jwhy);
      mf.metadata_json.assign(reinterpret_cast<const char*>(rd.here()), static_cast<std::size_t>(length));
      have_meta = true;
    } else if (flags & 1u) {
      rd.fail(at, "unknown required section '" + tname + "' (flags " + std::to_string(flags) +
                      "): written by a newer sasse");
    } else {
      for (const Section& seen : mf.extra)
        if (std::memcmp(seen.tag.data(), tag, 4) == 0) rd.fail(at, "duplicate '" + tname + "' section");
      Section sec;
      sec.tag.assign(reinterpret_cast<const char*>(tag), 4);
      sec.flags = flags;
      sec.body.assign(rd.here(), rd.here() + length);
      mf.extra.push_back(std::move(sec));
    }
    rd.seek(next);
  }
  if (rd.remaining() != 0)
    rd.fail(rd.pos(), "trailing bytes after " + std::to_string(num_sections) + " sections: found " +
                          std::to_string(rd.remaining()));
  if (parts > 1 && !have_router) rd.fail(rd.pos(), "missing 'ROUT' section for " + std::to_string(parts) + " parts");
  for (std::uint32_t j = 0; j < parts; ++j)
    if (!have_part[j]) rd.fail(rd.pos(), "missing 'PART' section for part " + std::to_string(j));
  return mf;
}

}  // namespace

ModelFile read_model(const std::uint8_t* data, std::size_t size, const std::string& source) {
  return read_model_impl(data, size, source, nullptr);
}

namespace {

const char* errno_name(int e) {
  switch (e) {
    case ENOENT: return "ENOENT";
    case EACCES: return "EACCES";
    case EPERM: return "EPERM";
    case ELOOP: return "ELOOP";
    case EISDIR: return "EISDIR";
    case ENOTDIR: return "ENOTDIR";
    case ENAMETOOLONG: return "ENAMETOOLONG";
    case EIO: return "EIO";
    case EMFILE: return "EMFILE";
    case ENFILE: return "ENFILE";
    case ENOMEM: return "ENOMEM";
    default: return nullptr;
  }
}

struct FileCloser {
  void operator()(std::FILE* f) const noexcept { std::fclose(f); }
};

}  // namespace

std::string describe_os_error(int error_code) {
  const char* name = errno_name(error_code);
  return std::string(std::strerror(error_code)) + " (" +
         (name ? name : "errno " + std::to_string(error_code)) + ")";
}

namespace {

// The bytes of a model file, its header checked on the first 64 bytes (FileError or
// FormatError as read_model_file documents).
std::unique_ptr<std::uint8_t[]> read_file_bytes(const std::string& path, std::size_t& size_out) {
  namespace fs = std::filesystem;
  const std::size_t nul = path.find('\0');
  if (nul != std::string::npos)
    throw FileError(path.substr(0, nul) + "\\0" + path.substr(nul + 1), 0,
                    "path holds a NUL byte at position " + std::to_string(nul));
  std::error_code ec;
  const fs::file_status st = fs::status(fs::path(path), ec);
  if (ec || !fs::exists(st)) {
    const int e = ec ? ec.value() : ENOENT;
    throw FileError(path, e, "cannot open: " + describe_os_error(e));
  }
  if (fs::is_directory(st)) throw FileError(path, EISDIR, "is a directory, expected a model file");
  if (!fs::is_regular_file(st)) {
    const char* kind = fs::is_fifo(st) ? "a FIFO" : fs::is_character_file(st) ? "a character device"
                       : fs::is_block_file(st) ? "a block device" : fs::is_socket(st) ? "a socket"
                                                                             : "not a file";
    throw FileError(path, 0, std::string("not a regular file (") + kind + "), expected a model file");
  }
  const std::uint64_t size = fs::file_size(fs::path(path), ec);
  if (ec) throw FileError(path, ec.value(), "cannot open: " + describe_os_error(ec.value()));
  errno = 0;
  std::unique_ptr<std::FILE, FileCloser> f(std::fopen(path.c_str(), "rb"));
  if (!f) {
    const int e = errno ? errno : EIO;
    throw FileError(path, e, "cannot open: " + describe_os_error(e));
  }
  // Header first: a huge or foreign file is refused after reading at most 64 bytes.
  const std::size_t head = static_cast<std::size_t>(std::min<std::uint64_t>(size, kHeaderBytes));
  std::uint8_t first[kHeaderBytes];
  if (std::fread(first, 1, head, f.get()) != head)
    throw FileError(path, EIO, "read failed: " + describe_os_error(errno ? errno : EIO));
  parse_header(first, head, size, path);
  // Not a std::vector: its zero-fill would write every byte once more before fread.
  std::unique_ptr<std::uint8_t[]> buf(new std::uint8_t[static_cast<std::size_t>(size)]);
  std::memcpy(buf.get(), first, head);
  const std::size_t rest = static_cast<std::size_t>(size) - head;
  const std::size_t got = rest ? std::fread(buf.get() + head, 1, rest, f.get()) : 0;
  if (got != rest)
    throw FormatError(path, head + got, "file shrank while being read: expected " + std::to_string(size) +
                                            " bytes, read " + std::to_string(head + got));
  size_out = static_cast<std::size_t>(size);
  return buf;
}

}  // namespace

ModelFile read_model_file(const std::string& path) {
  std::size_t size = 0;
  const auto buf = read_file_bytes(path, size);
  return read_model(buf.get(), size, path);
}


Model Model::from_file(ModelFile&& mf, const std::string& source, const std::uint8_t* data,
                       std::size_t size, const std::vector<std::size_t>& w_at) {
  const WeightStorage storage = mf.spec.storage;
  Model m = [&] {
    try {
      // Weights widened from binary16 are half-exact by construction: skip that check.
      return Model(std::move(mf.spec), /*check_half_exact=*/false, /*w_deferred=*/true);
    } catch (const std::invalid_argument& e) {
      // Well-formed sections whose values a model cannot hold (lo > hi, NaN weights, ...).
      throw FormatError(source, kHeaderBytes, std::string("invalid model content: ") + e.what());
    }
  }();
  // W straight from the file bytes into the padded rows, row by row, through the
  // reader's own widening (a row is checked for NaN and Inf while it is still in L1).
  const detail::Kernels& kern = detail::best_kernels();
  Reader rd(data, size, source);
  for (std::size_t p = 0; p < m.parts_.size(); ++p) {
    const int r = static_cast<int>(m.parts_[p].c.size());
    PaddedRows P = padded(m.dim_, r);
    rd.seek(w_at[p]);
    for (int i = 0; i < P.rows; ++i) {
      float* dst = row(P, i);
      rd.get_weights(storage, dst, static_cast<std::size_t>(r), "W");
      if (!kern.all_finite(dst, static_cast<std::size_t>(r)))
        throw FormatError(source, kHeaderBytes, "invalid model content: part " + std::to_string(p) +
                                                    ": W must be finite");
    }
    m.w_[p] = std::move(P);
  }
  m.metadata_json_ = std::move(mf.metadata_json);
  m.descriptor_ = mf.descriptor;
  m.extra_ = std::move(mf.extra);
  return m;
}

Model Model::load(const std::string& path) {
  std::size_t size = 0;
  const auto buf = read_file_bytes(path, size);
  return from_bytes(buf.get(), size, path);
}

Model Model::from_bytes(const std::uint8_t* data, std::size_t size, const std::string& source) {
  std::vector<std::size_t> w_at;
  ModelFile mf = read_model_impl(data, size, source, &w_at);
  return from_file(std::move(mf), source, data, size, w_at);
}

}  // namespace sasse
