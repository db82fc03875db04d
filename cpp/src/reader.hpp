#pragma once
// Private to the model-file layer: a bounds-checked little-endian cursor over a byte
// buffer whose every failure is a FormatError naming the source and the byte offset,
// and the small formatting helpers of its messages.
#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <string>

#include "kernels.hpp"
#include "sasse/codec.hpp"
#include "sasse/format.hpp"
#include "sasse/model.hpp"

namespace sasse {
namespace detail {

#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_BIG_ENDIAN__
constexpr bool kLittleEndianHost = false;
#else
constexpr bool kLittleEndianHost = true;
#endif

inline std::string hex32(std::uint32_t v) {
  char buf[11];
  std::snprintf(buf, sizeof buf, "0x%08x", v);
  return buf;
}

// A four-byte tag as text, non-printable bytes as \xNN.
inline std::string printable_tag(const std::uint8_t* p) {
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

inline bool printable_ascii_tag(const std::uint8_t* p) {
  for (int i = 0; i < 4; ++i)
    if (p[i] <= 0x20 || p[i] >= 0x7f) return false;
  return true;
}

// Bounds-checked little-endian cursor over the input; every read names its offset.
class Reader {
 public:
  // `base`: the absolute offset of data[0] in its file, added to every offset named.
  Reader(const std::uint8_t* data, std::size_t size, const std::string& source, std::uint64_t base = 0)
      : data_(data), size_(size), source_(source), base_(base) {}

  [[noreturn]] void fail(std::uint64_t at, const std::string& what) const {
    throw FormatError(source_, base_ + at, what);
  }
  std::uint64_t base() const noexcept { return base_; }
  const std::string& source() const noexcept { return source_; }
  std::size_t size() const noexcept { return size_; }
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
  float get_f16(const char* what) { return half_to_float(get<std::uint16_t>(what)); }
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
  std::uint64_t base_ = 0;
  std::size_t pos_ = 0;
};

}  // namespace detail
}  // namespace sasse
