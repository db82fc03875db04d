#pragma once
// Private: the carry-less multiplication CRC-32 (crc32_clmul.cpp), x86-64 builds with
// SASSE_HAVE_CLMUL_CRC only.
#include <cstddef>
#include <cstdint>

namespace sasse::detail {

/// The CRC register (not inverted) after `len` more bytes at p; len >= 64 and a
/// multiple of 16.  Call only where CPUID reports PCLMULQDQ and SSE4.1.
std::uint32_t crc32_clmul_raw(std::uint32_t crc, const std::uint8_t* p, std::size_t len) noexcept;

}  // namespace sasse::detail
