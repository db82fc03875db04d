// The container of the model file: the fixed header, the section walk (every tag
// looked up in the section table, sasse/sections.hpp), ROUT / PART / META parsed here,
// every other known section validated by its table parser, and the rewrite of a file
// without some sections.
#include <algorithm>
#include <cstring>
#include <string>
#include <utility>
#include <vector>

#include "container.hpp"
#include "kernels.hpp"
#include "json.hpp"
#include "reader.hpp"
#include "sasse/codec.hpp"
#include "sasse/format.hpp"
#include "sasse/sections.hpp"

namespace sasse {

using detail::hex32;
using detail::printable_ascii_tag;
using detail::printable_tag;
using detail::Reader;

FormatError::FormatError(const std::string& source, std::uint64_t offset, const std::string& what)
    : std::runtime_error(source + ": byte " + std::to_string(offset) + ": " + what),
      source_(source),
      offset_(offset) {}

namespace detail {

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

}  // namespace detail

namespace {

// read_model, and with `w_at` the parts' W are not widened: their byte offsets in `data`
// are stored in (*w_at)[part] and spec W left 0 x 0 (Model::from_file widens them
// straight into the model's padded layout).  The optional sections whose tags are in
// `unparsed` are framed (header, tag, length, padding) and listed, nothing more: their
// bodies are neither parsed nor seen by the rules between sections (without_sections).
ModelFile read_model_impl(const std::uint8_t* data, std::size_t size, const std::string& source,
                          std::vector<std::size_t>* w_at, std::vector<SectionEntry>* entries,
                          const std::vector<std::string>* unparsed = nullptr) {
  const detail::Header h = detail::parse_header(data, size, size, source);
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
  // Reserved bytes are zero up to the file's own minor: 27 in 1.0 (the decoder from 1.1
  // on), 44 up to 1.1 (the rotation from 1.2 on), 45..59 up to this reader's 1.2.  A
  // newer minor may use 45..59 and loads.
  const bool reserved_zero = h.version_minor <= kFormatVersionMinor;
  auto reserved = [&](std::size_t b) {
    if (data[b] != 0)
      rd.fail(b, "reserved header byte " + std::to_string(b) + ": expected 0 in format " +
                     std::to_string(h.version_major) + "." + std::to_string(h.version_minor) + ", found " +
                     std::to_string(data[b]));
  };
  if (h.version_minor == 0) reserved(27);
  if (h.version_minor <= 1) reserved(44);
  if (reserved_zero)
    for (std::size_t b = 45; b < 60; ++b) reserved(b);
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
    const SectionInfo* info = find_section_info(reinterpret_cast<const char*>(tag));
    const SectionId id = info ? info->id : SectionId::meta;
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
    if (entries) entries->push_back({tname, flags, at, length});
    const bool framed_only = unparsed && std::find(unparsed->begin(), unparsed->end(), tname) != unparsed->end();
    if (info && id == SectionId::router) {
      if (have_router) rd.fail(at, "duplicate 'ROUT' section");
      if (parts == 1) rd.fail(at, "'ROUT' section in a model with one part");
      const std::uint64_t n = static_cast<std::uint64_t>(parts - 1) * (dim + 1ull);
      expect_len(n * wbytes, "for (k-1) x (d+1) = " + std::to_string(parts - 1) + " x " +
                                 std::to_string(dim + 1ull) + " weights");
      s.router.resize(parts - 1, dim + 1);
      rd.get_weights(s.storage, s.router.data(), static_cast<std::size_t>(n), "router");
      have_router = true;
    } else if (info && id == SectionId::part) {
      rd.need(16, "'PART' section header");
      const auto index = rd.get<std::uint32_t>("part header");
      const auto r = rd.get<std::uint32_t>("part header");
      const auto l = rd.get<std::uint32_t>("part header");
      const auto reserved = rd.get<std::uint32_t>("part header");
      if (index >= parts) rd.fail(body, "part index: expected < " + std::to_string(parts) + ", found " + std::to_string(index));
      if (have_part[index]) rd.fail(body, "duplicate part " + std::to_string(index));
      if (l != L) rd.fail(body + 8, "part label dim: expected " + std::to_string(L) + ", found " + std::to_string(l));
      if (r < 1 || r > L) rd.fail(body + 4, "part r: expected 1 <= r <= " + std::to_string(L) + ", found " + std::to_string(r));
      if (reserved_zero && reserved != 0)
        rd.fail(body + 12, "part reserved field: expected 0 in format " + std::to_string(h.version_major) + "." +
                               std::to_string(h.version_minor) + ", found " + std::to_string(reserved));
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
    } else if (!info && (flags & 1u)) {
      rd.fail(at, "unknown required section '" + tname + "' (flags " + std::to_string(flags) +
                      "): written by a newer sasse");
    } else if (framed_only) {
      // dropped by without_sections: its body is not read
    } else if (info && id == SectionId::meta) {
      if (have_meta) rd.fail(at, "duplicate 'META' section");
      const std::size_t bad = detail::utf8_error(rd.here(), static_cast<std::size_t>(length));
      if (bad != static_cast<std::size_t>(length))
        rd.fail(body + bad, "'META' section: expected UTF-8 JSON, found an invalid UTF-8 byte");
      const auto [jat, jwhy] = detail::json_parse_object(rd.here(), static_cast<std::size_t>(length));
      if (jat != static_cast<std::size_t>(length) || *jwhy)
        rd.fail(body + jat, std::string("'META' section: expected a UTF-8 JSON object, found ") + jwhy);
      mf.metadata_json.assign(reinterpret_cast<const char*>(rd.here()), static_cast<std::size_t>(length));
      have_meta = true;
    } else {
      for (const Section& seen : mf.extra)
        if (std::memcmp(seen.tag.data(), tag, 4) == 0) rd.fail(at, "duplicate '" + tname + "' section");
      Section sec;
      sec.tag.assign(reinterpret_cast<const char*>(tag), 4);
      sec.flags = flags;
      sec.body.assign(rd.here(), rd.here() + length);
      sec.offset = body;
      mf.extra.push_back(std::move(sec));
    }
    // Padding to the next multiple of 8 is zero and present, up to this reader's minor.
    if (reserved_zero) {
      if (padded_len > size - body)
        rd.fail(body + length, "section '" + tname + "' padding: expected " + std::to_string(padded_len - length) +
                                   " zero bytes to the next multiple of 8, found " + std::to_string(size - body - length));
      for (std::size_t b = body + static_cast<std::size_t>(length); b < next; ++b)
        if (data[b] != 0)
          rd.fail(b, "section '" + tname + "' padding byte: expected 0, found " + std::to_string(data[b]));
    }
    rd.seek(next);
  }
  if (rd.remaining() != 0)
    rd.fail(rd.pos(), "trailing bytes after " + std::to_string(num_sections) + " sections: found " +
                          std::to_string(rd.remaining()));
  if (parts > 1 && !have_router) rd.fail(rd.pos(), "missing 'ROUT' section for " + std::to_string(parts) + " parts");
  for (std::uint32_t j = 0; j < parts; ++j)
    if (!have_part[j]) rd.fail(rd.pos(), "missing 'PART' section for part " + std::to_string(j));
  validate_sections(mf.extra, source, dim, parts, mf.descriptor);
  return mf;
}

}  // namespace

ModelFile read_model(const std::uint8_t* data, std::size_t size, const std::string& source) {
  return read_model_impl(data, size, source, nullptr, nullptr);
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

Model Model::from_bytes(const std::uint8_t* data, std::size_t size, const std::string& source) {
  std::vector<std::size_t> w_at;
  ModelFile mf = read_model_impl(data, size, source, &w_at, nullptr);
  return from_file(std::move(mf), source, data, size, w_at);
}

std::vector<SectionEntry> list_sections(const std::uint8_t* data, std::size_t size, const std::string& source) {
  std::vector<SectionEntry> entries;
  read_model_impl(data, size, source, nullptr, &entries);
  return entries;
}

std::vector<std::uint8_t> without_sections(const std::uint8_t* data, std::size_t size,
                                           const std::vector<std::string>& drop, const std::string& source) {
  for (const auto& t : drop) {
    const SectionInfo* info = t.size() == 4 ? find_section_info(t.c_str()) : nullptr;
    if (t.size() != 4 || (info && (info->id == SectionId::router || info->id == SectionId::part)))
      throw std::invalid_argument("cannot drop section '" + t + "': expected the tag of an optional section");
  }
  // Every kept section is read and checked as a load does (the same errors, at the
  // input's offsets); the dropped ones only framed, so a damaged STAT or LMPL body does
  // not stop its own removal.  The result is then loaded whole before it is returned.
  std::vector<SectionEntry> entries;
  read_model_impl(data, size, source, nullptr, &entries, &drop);
  const std::uint32_t header_size = static_cast<std::uint32_t>(data[8]) | static_cast<std::uint32_t>(data[9]) << 8 |
                                    static_cast<std::uint32_t>(data[10]) << 16 | static_cast<std::uint32_t>(data[11]) << 24;
  std::vector<std::uint8_t> out(data, data + header_size);
  std::uint32_t kept = 0;
  for (std::size_t i = 0; i < entries.size(); ++i) {
    const SectionEntry& e = entries[i];
    if (std::find(drop.begin(), drop.end(), e.tag) != drop.end()) {
      if (e.flags & 1u)
        throw std::invalid_argument("cannot drop section '" + e.tag + "': it has the required flag");
      continue;
    }
    const std::uint64_t end = i + 1 < entries.size() ? entries[i + 1].offset : size;
    out.insert(out.end(), data + e.offset, data + end);
    ++kept;
  }
  auto put = [&](std::size_t at, std::uint64_t v, int bytes) {
    for (int b = 0; b < bytes; ++b) out[at + b] = static_cast<std::uint8_t>(v >> (8 * b));
  };
  put(28, kept, 4);
  put(32, out.size() - header_size, 8);
  put(40, crc32(out.data() + header_size, out.size() - header_size), 4);
  put(60, crc32(out.data(), 60), 4);
  Model::from_bytes(out.data(), out.size(), source);
  return out;
}

}  // namespace sasse
