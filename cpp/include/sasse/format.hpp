#pragma once
// The .sasse model file (docs/model-format.md): a 64-byte little-endian header, then
// tagged sections, with CRC-32 checksums of the header and of the payload.  Every
// length is bounded before anything is allocated; every failure is a FormatError that
// names the source, the byte offset, what was expected and what was found.
#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "sasse/model.hpp"

namespace sasse {

inline constexpr std::uint16_t kFormatVersionMajor = 1;  ///< a newer major is refused
inline constexpr std::uint16_t kFormatVersionMinor = 1;  ///< newer minors load (unknown optional sections skipped); 1.1 added the decoder byte
inline constexpr std::size_t kHeaderBytes = 64;
/// Documented cap on a model file; larger inputs are refused before reading them.
inline constexpr std::uint64_t kMaxModelBytes = std::uint64_t{1} << 30;
inline constexpr std::uint32_t kMaxDim = 1u << 20;    ///< cap on d
inline constexpr std::uint32_t kMaxParts = 1u << 16;  ///< cap on k

/// A corrupt, truncated, unsupported or unreadable model file.
class FormatError : public std::runtime_error {
 public:
  FormatError(const std::string& source, std::uint64_t offset, const std::string& what);
  const std::string& source() const noexcept { return source_; }
  std::uint64_t offset() const noexcept { return offset_; }

 private:
  std::string source_;
  std::uint64_t offset_;
};

/// Everything in a model file.
struct ModelFile {
  ModelSpec spec;
  DescriptorKind descriptor = DescriptorKind::external;
  std::uint16_t version_major = 0, version_minor = 0;
  std::string metadata_json;       ///< 'META' section, "" when absent
  std::vector<Section> extra;      ///< optional sections not interpreted here
};

/// CRC-32 (IEEE 802.3, reflected, as zlib.crc32), continuing from `crc`.
std::uint32_t crc32(const std::uint8_t* data, std::size_t size, std::uint32_t crc = 0) noexcept;

/// Parse a model from memory.  `source` names it in errors.  Throws FormatError.
ModelFile read_model(const std::uint8_t* data, std::size_t size,
                     const std::string& source = "<memory>");
/// Read and parse a model file.  Throws FormatError (missing file, directory, too
/// large, unreadable, or any content error).
ModelFile read_model_file(const std::string& path);

}  // namespace sasse
