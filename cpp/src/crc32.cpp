// CRC-32 of the model file (IEEE 802.3, reflected, as zlib.crc32): PCLMULQDQ folding
// where the CPU has it, slicing-by-16 tables for the tail and elsewhere.
#include <array>
#include <cstddef>
#include <cstdint>

#include "sasse/format.hpp"

#if defined(SASSE_HAVE_CLMUL_CRC)
#include "crc32_clmul.hpp"
#endif

namespace sasse {
namespace {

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

}  // namespace sasse
