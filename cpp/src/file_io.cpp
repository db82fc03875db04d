// File IO of the model file: path checks (NUL, status, non-regular files), the OS
// error names, and reading the bytes with the header checked first.
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <memory>
#include <string>
#include <system_error>

#include "container.hpp"
#include "sasse/format.hpp"

namespace sasse {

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

namespace detail {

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

}  // namespace detail

ModelFile read_model_file(const std::string& path) {
  std::size_t size = 0;
  const auto buf = detail::read_file_bytes(path, size);
  return read_model(buf.get(), size, path);
}

Model Model::load(const std::string& path) {
  std::size_t size = 0;
  const auto buf = detail::read_file_bytes(path, size);
  return from_bytes(buf.get(), size, path);
}

}  // namespace sasse
