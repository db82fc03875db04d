#pragma once
// Private to the model-file layer: the fixed header (container.cpp) and the bytes of a
// file (file_io.cpp), shared by the two.
#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>

namespace sasse {
namespace detail {

struct Header {
  std::uint16_t version_major, version_minor;
  std::uint32_t header_size, dim, parts, bits;
  std::uint8_t encoding, storage, descriptor, decoder, rotation;
  std::uint32_t num_sections;
  std::uint64_t payload_size;
  std::uint32_t payload_crc_stored;
};

// The fixed header, every check that needs only its bytes and the file size done:
// size cap, magic, major version, header CRC, header size, payload size.  `data` holds
// the first `avail` bytes of a file of `size` bytes (avail = min(size, 64) when called
// on a file's first bytes, so a huge file is refused before its payload is read).
Header parse_header(const std::uint8_t* data, std::size_t avail, std::uint64_t size, const std::string& source);

// The bytes of a model file, its header checked on the first 64 bytes (FileError or
// FormatError as read_model_file documents).
std::unique_ptr<std::uint8_t[]> read_file_bytes(const std::string& path, std::size_t& size_out);

}  // namespace detail
}  // namespace sasse
