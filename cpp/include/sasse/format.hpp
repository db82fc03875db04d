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
inline constexpr std::uint16_t kFormatVersionMinor = 2;  ///< newer minors load (unknown optional sections skipped); 1.1 added the decoder byte, 1.2 the rotation byte
inline constexpr std::size_t kHeaderBytes = 64;
/// Documented cap on a model file; larger inputs are refused before reading them.
inline constexpr std::uint64_t kMaxModelBytes = std::uint64_t{1} << 30;
inline constexpr std::uint32_t kMaxDim = 1u << 20;    ///< cap on d
inline constexpr std::uint32_t kMaxParts = 1u << 16;  ///< cap on k
/// Cap on the nesting depth of the 'META' JSON (objects and arrays), so that no reader
/// of the metadata (Python's json module included) can exhaust its stack.
inline constexpr int kMaxMetaDepth = 64;

/// A corrupt, truncated, unsupported or unreadable model file.
class FormatError : public std::runtime_error {
 public:
  FormatError(const std::string& source, std::uint64_t offset, const std::string& what);
  const std::string& source() const noexcept { return source_; }
  std::uint64_t offset() const noexcept { return offset_; }

 protected:
  struct Whole {};  // `message` is the whole message (no "byte N:" part)
  FormatError(Whole, const std::string& source, const std::string& message)
      : std::runtime_error(message), source_(source), offset_(0) {}

 private:
  std::string source_;
  std::uint64_t offset_;
};

/// A model path that cannot be read as a file, before any content is looked at:
/// `error_code()` is the OS error (ENOENT, EACCES, ELOOP, EISDIR, ENOTDIR, ...) or 0
/// (not a regular file, NUL in the path).  Message "<path>: <what>", no byte offset.
/// Python raises the matching OSError subclass (errno, strerror, filename) for a
/// non-zero code, sasse.FormatError with offset None otherwise.
class FileError : public FormatError {
 public:
  FileError(const std::string& path, int error_code, const std::string& what)
      : FormatError(Whole{}, path, path + ": " + what), error_code_(error_code) {}
  int error_code() const noexcept { return error_code_; }

 private:
  int error_code_;
};

/// "No such file or directory (ENOENT)": strerror plus the symbolic errno name.
std::string describe_os_error(int error_code);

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
/// Read and parse a model file.  Throws FileError (NUL in the path, missing,
/// unreadable, a directory or another non-regular file), or FormatError (too large,
/// or any content error).  The size cap and the whole header (magic, version, header
/// CRC, payload size against the file size) are checked on the first 64 bytes, before
/// the payload is read.
ModelFile read_model_file(const std::string& path);

}  // namespace sasse
