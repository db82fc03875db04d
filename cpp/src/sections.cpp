#include "sasse/sections.hpp"

#include <algorithm>
#include <cfloat>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <string>

#include "json.hpp"
#include "reader.hpp"

namespace sasse {

using detail::Reader;

const SectionInfo* find_section_info(const char* tag4) noexcept {
  for (const auto& s : kSections)
    if (std::memcmp(s.tag, tag4, 4) == 0) return &s;
  return nullptr;
}

SectionView view_of(const Section& s, const std::string& source) {
  return SectionView{s.body.data(), s.body.size(), s.offset, source};
}

const Section* find_section(const std::vector<Section>& sections, const char* tag) {
  for (const auto& s : sections)
    if (s.tag.size() == 4 && std::memcmp(s.tag.data(), tag, 4) == 0) return &s;
  return nullptr;
}

namespace {

// A cursor over a section body whose errors read "'TAG' section: <what>" at the
// absolute offset.
class BodyReader : public Reader {
 public:
  BodyReader(const SectionView& v, const char* tag)
      : Reader(v.body, v.size, v.source, v.offset), tag_(tag) {}
  [[noreturn]] void bad(std::uint64_t at, const std::string& what) const {
    fail(at, std::string("'") + tag_ + "' section: " + what);
  }
  // The length field sits 8 bytes before the body in the section header.
  [[noreturn]] void bad_length(const std::string& expected) const {
    throw FormatError(source(), base() >= 8 ? base() - 8 : base(),
                      std::string("'") + tag_ + "' section length: expected " + expected + ", found " +
                          std::to_string(size()));
  }
  void at_least(std::size_t n) const {
    if (size() < n) bad_length("at least " + std::to_string(n) + " bytes");
  }
  std::uint32_t u32_in(const char* field, std::uint64_t lo, std::uint64_t hi) {
    const std::size_t at = pos();
    const auto v = get<std::uint32_t>(field);
    if (v < lo || v > hi)
      bad(at, std::string(field) + ": expected " + std::to_string(lo) + " <= " + field + " <= " +
                  std::to_string(hi) + ", found " + std::to_string(v));
    return v;
  }
  std::uint32_t version(std::uint32_t lo, std::uint32_t hi) { return u32_in("version", lo, hi); }
  double f64_finite(const char* field, bool positive) {
    const std::size_t at = pos();
    const double v = get_f64(field);
    if (!std::isfinite(v) || (positive && !(v > 0)))
      bad(at, std::string(field) + ": expected a finite" + (positive ? " positive" : "") + " value, found " +
                  number(v));
    return v;
  }
  // The shortest %g form that reads back as v (1e+39, not 9.9999999999999994e+38).
  static std::string number(double v) {
    char buf[32];
    for (int prec = 1; prec <= 17; ++prec) {
      std::snprintf(buf, sizeof buf, "%.*g", prec, v);
      if (!std::isfinite(v) || std::strtod(buf, nullptr) == v) break;
    }
    return buf;
  }
  const char* tag() const { return tag_; }

 private:
  const char* tag_;
};

const char* tag_of(SectionId id) { return section_info(id).tag; }

std::uint32_t local_kind(BodyReader& rd, const std::vector<LocalFeatureRow>& user) {
  const std::size_t at = rd.pos();
  const auto v = rd.get<std::uint32_t>("local");
  if (!find_local_feature(v, user))
    rd.bad(at, "local feature kind: expected " + local_feature_codes_text() +
                   (user.empty() ? "" : " or a code of the 'LKND' section") + ", found " + std::to_string(v));
  return v;
}

AggregatorHead aggregator_head(BodyReader& rd, std::uint32_t option_mask, const std::vector<LocalFeatureRow>& user) {
  rd.at_least(24);
  AggregatorHead h;
  h.K = rd.u32_in("K", 1, 65536);
  h.D = rd.u32_in("D", 1, 65536);
  const std::size_t at = rd.pos();
  h.options = rd.get<std::uint32_t>("options");
  if (h.options & ~option_mask)
    rd.bad(at, "options: expected a subset of the bits " + detail::hex32(option_mask) + ", found " +
                   detail::hex32(h.options));
  h.local = local_kind(rd, user);
  const LocalFeatureRow* row = find_local_feature(h.local, user);
  if (static_cast<std::uint32_t>(row->dim) != h.D)
    rd.bad(4, "D: expected " + std::to_string(row->dim) + " (the length of local feature " + row->name +
                  "), found " + std::to_string(h.D));
  const std::size_t mat = rd.pos();
  h.max_features = rd.u32_in("max_features", 0, kMaxFeatures);
  h.orb_levels = rd.u32_in("orb_levels", 1, 32);
  const std::string why = local_settings_error(h.local, h.max_features, h.orb_levels);
  if (!why.empty()) rd.bad(why[0] == 'm' ? mat : mat + 4, why);
  return h;
}

// n float32 values, each finite (and > 0 when `positive`), into dst.
void finite_f32(BodyReader& rd, float* dst, std::size_t n, const char* what, bool positive) {
  for (std::size_t i = 0; i < n; ++i) {
    const std::size_t at = rd.pos();
    const float v = rd.get_f32(what);
    if (!std::isfinite(v) || (positive && !(v > 0)))
      rd.bad(at, std::string(what) + " " + std::to_string(i) + ": expected a finite" +
                     (positive ? " positive" : "") + " float32, found " + BodyReader::number(v));
    dst[i] = v;
  }
}

}  // namespace

VladSection parse_vlad(const SectionView& v, const std::vector<LocalFeatureRow>& user) {
  BodyReader rd(v, tag_of(SectionId::vlad));
  VladSection s;
  s.head = aggregator_head(rd, 0x7u, user);
  const std::uint64_t want = 24 + 4ull * s.head.K * s.head.D;
  if (v.size != want) rd.bad_length("24 + 4 K D = " + std::to_string(want) + " bytes");
  s.codebook.resize(s.head.K, s.head.D);
  finite_f32(rd, s.codebook.data(), static_cast<std::size_t>(s.codebook.size()), "codebook value", false);
  return s;
}

FisherSection parse_fisher(const SectionView& v, const std::vector<LocalFeatureRow>& user) {
  BodyReader rd(v, tag_of(SectionId::fisher));
  FisherSection s;
  s.head = aggregator_head(rd, 0x3u, user);
  const std::uint64_t K = s.head.K, D = s.head.D;
  const std::uint64_t want = 24 + 4 * K * (1 + 2 * D);
  if (v.size != want) rd.bad_length("24 + 4 K (1 + 2 D) = " + std::to_string(want) + " bytes");
  s.weights.resize(static_cast<Eigen::Index>(K));
  s.means.resize(static_cast<Eigen::Index>(K), static_cast<Eigen::Index>(D));
  s.variances.resize(static_cast<Eigen::Index>(K), static_cast<Eigen::Index>(D));
  finite_f32(rd, s.weights.data(), K, "weight", true);
  finite_f32(rd, s.means.data(), K * D, "mean", false);
  finite_f32(rd, s.variances.data(), K * D, "variance", true);
  return s;
}

LocalScaleSection parse_local_scales(const SectionView& v) {
  BodyReader rd(v, tag_of(SectionId::local_scales));
  if (v.size != 16) rd.bad_length("16 bytes");
  rd.version(1, 1);
  LocalScaleSection s;
  s.local = local_kind(rd, {});
  const LocalFeatureInfo* f = find_local_feature(s.local);
  const std::size_t at = rd.pos();
  s.octaves = rd.get<std::uint32_t>("octaves");
  if (s.octaves != kDefaultOctaves) {
    if (f->min_octaves < 0)
      rd.bad(at, std::string("octaves: expected 0xffffffff (") + f->name + " has no octaves), found " +
                     std::to_string(s.octaves));
    if (s.octaves < static_cast<std::uint32_t>(f->min_octaves) || s.octaves > static_cast<std::uint32_t>(f->max_octaves))
      rd.bad(at, "octaves: expected " + std::to_string(f->min_octaves) + " <= octaves <= " +
                     std::to_string(f->max_octaves) + " for " + f->name + " or 0xffffffff, found " +
                     std::to_string(s.octaves));
  }
  const std::size_t at2 = rd.pos();
  s.downscale = rd.get<std::uint32_t>("downscale");
  if (s.downscale != 1 && s.downscale != 2 && s.downscale != 4)
    rd.bad(at2, "downscale: expected 1, 2 or 4, found " + std::to_string(s.downscale));
  return s;
}

std::vector<LocalFeatureRow> parse_feature_kinds(const SectionView& v) {
  BodyReader rd(v, tag_of(SectionId::feature_kinds));
  rd.at_least(8);
  rd.version(1, 1);
  const std::uint32_t count = rd.u32_in("count", 1, 256);
  std::vector<LocalFeatureRow> rows;
  for (std::uint32_t i = 0; i < count; ++i) {
    LocalFeatureRow r;
    r.user = true;
    const std::size_t at = rd.pos();
    r.code = rd.get<std::uint32_t>("row");
    if (r.code < kFirstUserFeatureCode)
      rd.bad(at, "code: expected >= " + std::to_string(kFirstUserFeatureCode) + " (below: built-in kinds), found " +
                     std::to_string(r.code));
    for (const auto& o : rows)
      if (o.code == r.code) rd.bad(at, "code: expected each code once, found " + std::to_string(r.code) + " twice");
    r.dim = static_cast<int>(rd.u32_in("dim", 1, kMaxUserFeatureDim));
    const std::size_t fat = rd.pos();
    const auto flags = rd.get<std::uint32_t>("row");
    if (flags > 1) rd.bad(fat, "flags: expected 0 or 1 (binary), found " + std::to_string(flags));
    r.binary = flags == 1;
    const auto len = rd.u32_in("name length", 1, kMaxUserFeatureName);
    rd.need(len, "name");
    const std::size_t nat = rd.pos();
    r.name.assign(reinterpret_cast<const char*>(rd.here()), len);
    for (char c : r.name)
      if (!((c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '-' || c == '_'))
        rd.bad(nat, "name: expected lower-case letters, digits, '-' or '_', found '" + r.name + "'");
    if (find_local_feature(r.name)) rd.bad(nat, "name: expected a name no built-in kind has, found '" + r.name + "'");
    for (const auto& o : rows)
      if (o.name == r.name) rd.bad(nat, "name: expected each name once, found '" + r.name + "' twice");
    rd.seek(nat + (len + 3) / 4 * 4);
    if (rd.pos() > v.size) rd.bad_length("the rows' bytes with their padding");
    rows.push_back(std::move(r));
  }
  if (rd.pos() != v.size) rd.bad_length(std::to_string(rd.pos()) + " bytes for " + std::to_string(count) + " rows");
  return rows;
}

namespace {

// Where a 'CAMK' body holds each field a CameraError can name.
struct CameraOffsets {
  std::size_t model, width, height, count, params;
};

// A camera the table refuses, as a FormatError at the offset of the field it names.
[[noreturn]] void bad_camera(BodyReader& rd, const CameraError& e, const CameraModelInfo& model,
                             const CameraOffsets& at) {
  const std::string& f = e.field();
  std::size_t where = f == "model" ? at.model : f == "width" ? at.width : f == "height" ? at.height : at.count;
  const std::string info = model.params_info;
  for (std::size_t start = 0, i = 0; f != "parameters"; ++i) {
    const std::size_t end = info.find(", ", start);
    if (info.compare(start, end == std::string::npos ? std::string::npos : end - start, f) == 0) {
      where = at.params + 8 * i;
      break;
    }
    if (end == std::string::npos) break;
    start = end + 2;
  }
  rd.bad(where, "camera " + f + ": " + e.what());
}

}  // namespace

CameraSection parse_camera(const SectionView& v) {
  BodyReader rd(v, tag_of(SectionId::camera));
  CameraSection c;
  if (v.size == kCameraSectionV1Bytes) {
    // Version 1: width, height, fx, fy, cx, cy (a PINHOLE camera), no version field.
    c.version = 1;
    c.width = rd.u32_in("width", 1, kMaxImageSide);
    c.height = rd.u32_in("height", 1, kMaxImageSide);
    c.fx = rd.f64_finite("fx", true);
    c.fy = rd.f64_finite("fy", true);
    c.cx = rd.f64_finite("cx", false);
    c.cy = rd.f64_finite("cy", false);
    try {
      c.camera.emplace("PINHOLE", c.width, c.height, std::vector<double>{c.fx, c.fy, c.cx, c.cy});
    } catch (const CameraError& e) {
      bad_camera(rd, e, *find_camera_model("PINHOLE"), CameraOffsets{0, 0, 4, 8, 8});
    }
    return c;
  }
  // Neither 40 bytes nor 20 + 8 p with a version field: a length error, not a version one.
  const std::uint32_t newest = section_info(SectionId::camera).version;
  std::uint32_t first = 0;
  for (int b = 0; b < 4 && v.size >= 4; ++b) first |= std::uint32_t{v.body[b]} << (8 * b);
  if (v.size < 20 || ((v.size - 20) % 8 != 0 && (first < 2 || first > newest)))
    rd.bad_length("40 bytes (version 1) or 20 + 8 p bytes (version 2)");
  c.version = rd.version(2, newest);
  const std::size_t mat = rd.pos();
  const auto id = rd.get<std::uint32_t>("model");
  const CameraModelInfo* model =
      id <= static_cast<std::uint32_t>(INT32_MAX) ? find_camera_model(static_cast<int>(id)) : nullptr;
  c.width = rd.u32_in("width", 1, kMaxImageSide);
  c.height = rd.u32_in("height", 1, kMaxImageSide);
  const std::size_t pat = rd.pos();
  const auto p = rd.get<std::uint32_t>("num_params");
  if (!model) {
    try {
      if (id <= static_cast<std::uint32_t>(INT32_MAX)) camera_model(static_cast<int>(id));
    } catch (const CameraError& e) {
      rd.bad(mat, std::string("camera model: ") + e.what());
    }
    rd.bad(mat, "camera model: id " + std::to_string(id) + " is not a COLMAP camera model; supported: " +
                    camera_model_names_text());
  }
  if (p != static_cast<std::uint32_t>(model->num_params))
    rd.bad(pat, std::string("num_params: expected ") + std::to_string(model->num_params) + " (" + model->name +
                    ": " + model->params_info + "), found " + std::to_string(p));
  if (v.size != 20 + 8 * std::size_t{p})
    rd.bad_length("20 + 8 num_params = " + std::to_string(20 + 8 * std::size_t{p}) + " bytes");
  std::vector<double> params(p);
  for (auto& x : params) x = rd.get_f64("params");
  try {
    c.camera.emplace(Camera::from_model_id(static_cast<int>(id), c.width, c.height, std::move(params)));
  } catch (const CameraError& e) {
    bad_camera(rd, e, *model, CameraOffsets{4, 8, 12, 16, 20});
  }
  c.fx = c.camera->fx();
  c.fy = c.camera->fy();
  c.cx = c.camera->cx();
  c.cy = c.camera->cy();
  return c;
}

PqSection parse_pq_codebook(const SectionView& v) {
  BodyReader rd(v, tag_of(SectionId::pq_codebook));
  rd.at_least(16);
  rd.version(1, 1);
  PqSection s;
  s.m = rd.u32_in("m", 1, 4096);
  s.ks = rd.u32_in("ks", 1, 256);
  s.dsub = rd.u32_in("dsub", 1, 4096);
  const std::uint64_t n = std::uint64_t{s.m} * s.ks * s.dsub;
  if (v.size != 16 + 2 * n) rd.bad_length("16 + 2 m ks dsub = " + std::to_string(16 + 2 * n) + " bytes");
  s.centroids.resize(static_cast<std::size_t>(n));
  for (std::size_t i = 0; i < n; ++i) {
    const std::size_t at = rd.pos();
    s.centroids[i] = rd.get<std::uint16_t>("centroid");
    if (!std::isfinite(half_to_float(s.centroids[i])))
      rd.bad(at, "centroid value " + std::to_string(i) + ": expected a finite float16, found NaN or Inf");
  }
  return s;
}

LandmarksSection parse_landmarks(const SectionView& v, const PqSection& pq, const std::vector<LocalFeatureRow>& user) {
  return parse_landmarks(v, &pq, user);
}

LandmarksSection parse_landmarks(const SectionView& v, const PqSection* pq, const std::vector<LocalFeatureRow>& user) {
  BodyReader rd(v, tag_of(SectionId::landmarks));
  rd.at_least(44);
  LandmarksSection s;
  s.version = rd.version(1, section_info(SectionId::landmarks).version);
  s.n = rd.get<std::uint32_t>("n");
  const std::size_t mat = rd.pos();
  s.m = rd.get<std::uint32_t>("m");
  const std::size_t fat = rd.pos();
  s.feature = rd.get<std::uint32_t>("feature");
  const LocalFeatureRow* f = s.version == 1 ? nullptr : find_local_feature(s.feature, user);
  // A binary kind stores raw bits (no codebook); every other kind, PQ codes of 'LMPQ'.
  if (s.version == 1) {
    // Version 1 wrote 1 for the map's RootSIFT (contrast threshold 0.01), now its own row.
    if (s.feature != 1) rd.bad(fat, "feature: expected 1 (RootSIFT) in a version-1 section, found " + std::to_string(s.feature));
    s.feature = 5;
  } else if (pq && (!f || f->binary)) {
    rd.bad(fat, "feature: expected a real-valued kind of " + local_feature_codes_text() +
                    " or the 'LKND' section beside the 'LMPQ' codebook, found " + std::to_string(s.feature) +
                    (f ? " (binary " + f->name + ": its landmarks are raw bits, without 'LMPQ')" : ""));
  } else if (!pq && !f) {
    rd.bad(fat, "feature: expected a binary kind of " + local_feature_codes_text() +
                    " or the 'LKND' section (no 'LMPQ' codebook), found " + std::to_string(s.feature));
  }
  const bool binary = f && f->binary;
  if (!binary && !pq)
    throw FormatError(v.source, v.offset >= 16 ? v.offset - 16 : v.offset,
                      "'LMKS' section: expected an 'LMPQ' section beside it, found none");
  if (binary && std::uint64_t{s.m} * 8 != static_cast<std::uint64_t>(f->dim))
    rd.bad(mat, "m: expected " + std::to_string(f->dim / 8) + " (the bytes of binary kind " + f->name + ", D = " +
                    std::to_string(f->dim) + "), found " + std::to_string(s.m));
  if (!binary && s.m != pq->m)
    rd.bad(mat, "m: expected " + std::to_string(pq->m) + " (the 'LMPQ' codebook's), found " + std::to_string(s.m));
  s.max_features = rd.u32_in("max_features", 1, kMaxFeatures);
  const std::uint64_t want = 44 + 6ull * s.n + std::uint64_t{s.m} * s.n;
  if (v.size != want)
    rd.bad_length("44 + 6 n + m n = " + std::to_string(want) + " bytes for n = " + std::to_string(s.n));
  const char* axes[3] = {"centre x", "centre y", "centre z"};
  for (int k = 0; k < 3; ++k) {
    const std::size_t at = rd.pos();
    s.centre[k] = rd.f64_finite(axes[k], false);
    // Positions are held as float32 (centre + offset): the centre must leave room for them.
    if (std::fabs(s.centre[k]) > static_cast<double>(FLT_MAX) - 65504.0)
      rd.bad(at, std::string(axes[k]) + ": expected |centre| within float32's range, found " +
                     BodyReader::number(s.centre[k]));
  }
  s.positions.resize(3 * std::size_t{s.n});
  for (std::size_t i = 0; i < s.positions.size(); ++i) {
    const std::size_t at = rd.pos();
    s.positions[i] = rd.get<std::uint16_t>("positions");
    if (!std::isfinite(half_to_float(s.positions[i])))
      rd.bad(at, "position " + std::to_string(i / 3) + ": expected a finite float16, found NaN or Inf");
  }
  s.codes.resize(std::size_t{s.n} * s.m);
  for (std::size_t i = 0; i < s.codes.size(); ++i) {
    const std::size_t at = rd.pos();
    s.codes[i] = rd.get<std::uint8_t>("codes");
    if (pq && s.codes[i] >= pq->ks)
      rd.bad(at, "code of landmark " + std::to_string(i / s.m) + ": expected a code < ks = " +
                     std::to_string(pq->ks) + ", found " + std::to_string(s.codes[i]));
  }
  return s;
}

namespace {

const detail::JsonValue* stat_member(BodyReader& rd, const detail::JsonValue& head, const char* key,
                                     detail::JsonValue::Type type) {
  const detail::JsonValue* v = head.find(key);
  if (!v || v->type != type)
    rd.bad(16, std::string("JSON header: expected a member '") + key + "' of type " +
                   (type == detail::JsonValue::Type::array    ? "array"
                    : type == detail::JsonValue::Type::object ? "object"
                    : type == detail::JsonValue::Type::string ? "string"
                                                              : "number") +
                   ", found " + (v ? "another type" : "none"));
  return v;
}

std::uint32_t stat_int(BodyReader& rd, const detail::JsonValue& head, const char* key, std::uint64_t lo,
                       std::uint64_t hi) {
  const auto* v = stat_member(rd, head, key, detail::JsonValue::Type::number);
  if (!v->is_integer || v->integer < 0 || static_cast<std::uint64_t>(v->integer) < lo ||
      static_cast<std::uint64_t>(v->integer) > hi)
    rd.bad(16, std::string("JSON header: ") + key + ": expected an integer in [" + std::to_string(lo) + ", " +
                   std::to_string(hi) + "], found " + BodyReader::number(v->number));
  return static_cast<std::uint32_t>(v->integer);
}

std::uint32_t stat_count(BodyReader& rd, const detail::JsonValue& head, const char* key, std::uint64_t hi) {
  return stat_int(rd, head, key, 1, hi);
}

// The framing STAT and LMPL share: u32 version | u32 zero | u64 J | J bytes of a JSON
// object | zero padding to 8 | the arrays its "arrays" member lists ([name, dtype,
// shape]), each zero-padded to 8, the last's padding ending the body.  `dtypes`: the
// section's own.
struct ArrayBody {
  detail::JsonValue head;
  std::string json;
  std::vector<StatArray> arrays;
};

ArrayBody parse_array_body(BodyReader& rd, const SectionView& v, const std::vector<std::string>& dtypes) {
  rd.at_least(16);
  rd.version(1, 1);
  const std::size_t zat = rd.pos();
  if (rd.get<std::uint32_t>("reserved") != 0) rd.bad(zat, "reserved: expected 0, found another value");
  const auto J = rd.get<std::uint64_t>("JSON length");
  if (J > v.size - 16)
    rd.bad(8, "JSON length: expected at most " + std::to_string(v.size - 16) + " bytes, found " + std::to_string(J));
  const std::size_t jn = static_cast<std::size_t>(J);
  const std::size_t bad_utf8 = detail::utf8_error(v.body + 16, jn);
  if (bad_utf8 != jn) rd.bad(16 + bad_utf8, "JSON header: expected UTF-8, found an invalid UTF-8 byte");
  ArrayBody s;
  const auto [jat, jwhy] = detail::json_parse_object(v.body + 16, jn, &s.head);
  if (*jwhy) rd.bad(16 + jat, std::string("JSON header: expected a JSON object, found ") + jwhy);
  s.json.assign(reinterpret_cast<const char*>(v.body + 16), jn);
  const auto* arrays = stat_member(rd, s.head, "arrays", detail::JsonValue::Type::array);
  std::string allowed;
  for (std::size_t i = 0; i < dtypes.size(); ++i)
    allowed += (i == 0 ? "" : i + 1 == dtypes.size() ? " or " : ", ") + dtypes[i];
  // The padding to 8 after the JSON and after each array, the last's included, is
  // there and zero: an array list that does not match the body (two arrays swapped in
  // it) then fails here instead of loading other bytes as the arrays.
  auto padding = [&](std::uint64_t from, const std::string& after) {
    const std::uint64_t to = from + (-from & 7u);
    if (to > v.size)
      rd.bad(from, "padding after " + after + ": expected " + std::to_string(to - from) +
                       " zero bytes to the next multiple of 8, found " + std::to_string(v.size - from));
    for (std::uint64_t b = from; b < to; ++b)
      if (v.body[b] != 0)
        rd.bad(b, "padding byte after " + after + ": expected 0, found " + std::to_string(v.body[b]));
    return to;
  };
  std::uint64_t off = padding(16 + J, "the JSON header");
  for (const auto& a : arrays->items) {
    using T = detail::JsonValue::Type;
    if (a.type != T::array || a.items.size() != 3 || a.items[0].type != T::string || a.items[1].type != T::string ||
        a.items[2].type != T::array)
      rd.bad(16, "JSON header: arrays: expected [name, dtype, shape] entries");
    StatArray sa;
    sa.name = a.items[0].text;
    sa.dtype = a.items[1].text;
    const bool known = std::find(dtypes.begin(), dtypes.end(), sa.dtype) != dtypes.end();
    const std::uint64_t item = !known ? 0 : sa.dtype == "<f8" ? 8 : sa.dtype == "<u4" ? 4 : 2;
    if (!item) rd.bad(16, "JSON header: array " + sa.name + ": expected dtype " + allowed + ", found " + sa.dtype);
    std::uint64_t count = 1;
    for (const auto& e : a.items[2].items) {
      if (e.type != T::number || !e.is_integer || e.integer < 0 || e.integer > (std::int64_t{1} << 40))
        rd.bad(16, "JSON header: array " + sa.name + ": expected a shape of non-negative integers");
      sa.shape.push_back(static_cast<std::uint64_t>(e.integer));
      if (e.integer && count > (std::uint64_t{1} << 40) / static_cast<std::uint64_t>(e.integer))
        rd.bad(16, "JSON header: array " + sa.name + ": shape too large");
      count *= static_cast<std::uint64_t>(e.integer);
    }
    const std::uint64_t bytes = count * item;
    if (off > v.size || bytes > v.size - off)
      rd.bad(std::min<std::uint64_t>(off, v.size), "array " + sa.name + ": expected " + std::to_string(bytes) +
                                                       " bytes, found " + std::to_string(off > v.size ? 0 : v.size - off));
    sa.offset = static_cast<std::size_t>(off);
    sa.bytes = static_cast<std::size_t>(bytes);
    for (const auto& o : s.arrays)
      if (o.name == sa.name) rd.bad(16, "JSON header: array " + sa.name + ": expected each name once");
    off = padding(off + bytes, "array " + sa.name);
    s.arrays.push_back(std::move(sa));
  }
  if (off != v.size) rd.bad(off, "trailing bytes after the arrays: found " + std::to_string(v.size - off));
  return s;
}

// The array `name` of a parsed body with this shape (empty: any) and, if given, dtype.
const StatArray& need_array(BodyReader& rd, const std::vector<StatArray>& arrays, const std::string& name,
                            const std::vector<std::uint64_t>& shape, const char* dtype = nullptr) {
  for (const auto& a : arrays)
    if (a.name == name) {
      if (!shape.empty() && a.shape != shape) {
        std::string want, got;
        for (auto e : shape) want += (want.empty() ? "" : ", ") + std::to_string(e);
        for (auto e : a.shape) got += (got.empty() ? "" : ", ") + std::to_string(e);
        rd.bad(16, "JSON header: array " + name + ": expected shape (" + want + "), found (" + got + ")");
      }
      if (dtype && a.dtype != dtype)
        rd.bad(16, "JSON header: array " + name + ": expected dtype " + dtype + ", found " + a.dtype);
      return a;
    }
  rd.bad(16, "JSON header: arrays: expected an array '" + name + "', found none");
}

}  // namespace

StatSection parse_stats(const SectionView& v) {
  BodyReader rd(v, tag_of(SectionId::stats));
  ArrayBody body = parse_array_body(rd, v, {"<f8", "<u4", "<u2"});
  const detail::JsonValue& head = body.head;
  StatSection s;
  s.header_json = std::move(body.json);
  s.k = stat_count(rd, head, "k", kMaxParts);
  s.d = stat_count(rd, head, "d", kMaxDim);
  s.L = stat_count(rd, head, "L", 1u << 20);
  const auto* n = stat_member(rd, head, "n", detail::JsonValue::Type::array);
  if (n->items.size() != s.k)
    rd.bad(16, "JSON header: n: expected " + std::to_string(s.k) + " counts, found " + std::to_string(n->items.size()));
  for (const auto& x : n->items)
    if (x.type != detail::JsonValue::Type::number || !x.is_integer || x.integer < 0)
      rd.bad(16, "JSON header: n: expected non-negative integers");
  stat_member(rd, head, "params", detail::JsonValue::Type::object);
  stat_member(rd, head, "part_seeds", detail::JsonValue::Type::array);
  s.arrays = std::move(body.arrays);
  // The arrays the update needs, with their shapes (an empty shape: any), then their
  // values: float64 statistics finite, labels below k.
  const std::uint64_t d = s.d, L = s.L;
  need_array(rd, s.arrays, "centers", {});
  need_array(rd, s.arrays, "router", {});
  need_array(rd, s.arrays, "labels", {});
  for (std::uint32_t j = 0; j < s.k; ++j) {
    const std::string p = std::to_string(j) + ".";
    need_array(rd, s.arrays, p + "mean_x", {d});
    need_array(rd, s.arrays, p + "mean_y", {L});
    need_array(rd, s.arrays, p + "Sxx", {d * (d + 1) / 2});
    need_array(rd, s.arrays, p + "Sxy", {d, L});
    need_array(rd, s.arrays, p + "Syy", {L * (L + 1) / 2});
    need_array(rd, s.arrays, p + "lo", {});
    need_array(rd, s.arrays, p + "hi", {});
    need_array(rd, s.arrays, p + "qq", {4, 4});
    need_array(rd, s.arrays, p + "tsum", {3});
  }
  for (const auto& a : s.arrays) {
    rd.seek(a.offset);
    if (a.dtype == "<f8") {
      for (std::size_t i = 0; i < a.bytes / 8; ++i) {
        const std::size_t at = rd.pos();
        if (!std::isfinite(rd.get_f64("array")))
          rd.bad(at, "array " + a.name + " value " + std::to_string(i) + ": expected a finite float64");
      }
    } else if (a.name == "labels") {
      for (std::size_t i = 0; i < a.bytes / (a.dtype == "<u2" ? 2 : 4); ++i) {
        const std::size_t at = rd.pos();
        const std::uint32_t v = a.dtype == "<u2" ? rd.get<std::uint16_t>("labels") : rd.get<std::uint32_t>("labels");
        if (v >= s.k)
          rd.bad(at, "label " + std::to_string(i) + ": expected a part < k = " + std::to_string(s.k) + ", found " +
                         std::to_string(v));
      }
    }
  }
  return s;
}

LandmarkPoolSection parse_landmark_pool(const SectionView& v) {
  BodyReader rd(v, tag_of(SectionId::landmark_pool));
  ArrayBody body = parse_array_body(rd, v, {"<f8", "<f2", "<u4"});
  const detail::JsonValue& head = body.head;
  LandmarkPoolSection s;
  s.header_json = std::move(body.json);
  s.n = stat_int(rd, head, "n", 0, 0xFFFFFFFFu);
  s.dim = stat_count(rd, head, "dim", kMaxUserFeatureDim);
  s.n_frames = stat_count(rd, head, "n_frames", 0xFFFFFFFFu);
  stat_count(rd, head, "n_landmarks", 0xFFFFFFFFu);
  s.pq_m = stat_count(rd, head, "pq_m", 4096);
  s.pq_bits = stat_count(rd, head, "pq_bits", 8);
  stat_int(rd, head, "min_per_frame", 0, 0xFFFFFFFFu);
  stat_count(rd, head, "max_features", kMaxFeatures);
  stat_int(rd, head, "seed", 0, 0xFFFFFFFFu);
  stat_int(rd, head, "observations", 0, std::uint64_t{1} << 53);
  stat_count(rd, head, "map_bytes", std::uint64_t{1} << 40);
  const auto* voxel = stat_member(rd, head, "voxel", detail::JsonValue::Type::number);
  if (!(voxel->number > 0) || !std::isfinite(voxel->number))
    rd.bad(16, "JSON header: voxel: expected a positive number of metres, found " + BodyReader::number(voxel->number));
  const auto* source = stat_member(rd, head, "source", detail::JsonValue::Type::string);
  if (source->text != "depth" && source->text != "sfm" && source->text != "triangulate")
    rd.bad(16, "JSON header: source: expected depth, sfm or triangulate, found " + source->text);
  s.arrays = std::move(body.arrays);
  const std::uint64_t n = s.n;
  const StatArray& pos = need_array(rd, s.arrays, "positions", {n, 3}, "<f8");
  const StatArray& desc = need_array(rd, s.arrays, "descriptors", {n, s.dim}, "<f2");
  const StatArray& counts = need_array(rd, s.arrays, "counts", {n}, "<u4");
  const StatArray& offsets = need_array(rd, s.arrays, "frame_offsets", {n + 1}, "<u4");
  const StatArray& frames = need_array(rd, s.arrays, "frames", {}, "<u4");
  if (frames.shape.size() != 1) rd.bad(16, "JSON header: array frames: expected one dimension");
  rd.seek(pos.offset);
  for (std::size_t i = 0; i < pos.bytes / 8; ++i) {
    const std::size_t at = rd.pos();
    if (!std::isfinite(rd.get_f64("positions")))
      rd.bad(at, "position " + std::to_string(i / 3) + ": expected finite metres");
  }
  rd.seek(desc.offset);
  for (std::size_t i = 0; i < desc.bytes / 2; ++i) {
    const std::size_t at = rd.pos();
    if (!std::isfinite(rd.get_f16("descriptors")))
      rd.bad(at, "descriptor of landmark " + std::to_string(i / s.dim) + ": expected a finite float16");
  }
  rd.seek(counts.offset);
  for (std::size_t i = 0; i < n; ++i) {
    const std::size_t at = rd.pos();
    if (rd.get<std::uint32_t>("counts") == 0)
      rd.bad(at, "count of landmark " + std::to_string(i) + ": expected >= 1 observation, found 0");
  }
  // CSR: offsets from 0, increasing (every landmark seen by a frame), ending at the
  // frames' length; each landmark's frames strictly increasing and below n_frames.
  const std::uint64_t nnz = frames.shape[0];
  std::vector<std::uint32_t> off(n + 1);
  rd.seek(offsets.offset);
  for (std::size_t i = 0; i <= n; ++i) {
    const std::size_t at = rd.pos();
    off[i] = rd.get<std::uint32_t>("frame_offsets");
    const bool ok = i == 0 ? off[0] == 0 : off[i] > off[i - 1];
    if (!ok || off[i] > nnz || (i == n && off[i] != nnz))
      rd.bad(at, "frame offset " + std::to_string(i) + ": expected " +
                     (i == 0 ? std::string("0") : i == n ? std::to_string(nnz) + " (the frames' length)"
                                                        : "more than " + std::to_string(off[i - 1]) +
                                                              " and at most " + std::to_string(nnz)) +
                     ", found " + std::to_string(off[i]));
  }
  rd.seek(frames.offset);
  for (std::size_t i = 0; i < n; ++i) {
    std::uint32_t prev = 0;
    for (std::uint32_t j = off[i]; j < off[i + 1]; ++j) {
      const std::size_t at = rd.pos();
      const std::uint32_t f = rd.get<std::uint32_t>("frames");
      if (f >= s.n_frames || (j > off[i] && f <= prev))
        rd.bad(at, "frame " + std::to_string(j - off[i]) + " of landmark " + std::to_string(i) + ": expected " +
                       (f >= s.n_frames ? "a frame < n_frames = " + std::to_string(s.n_frames)
                                        : "frames in increasing order, after " + std::to_string(prev)) +
                       ", found " + std::to_string(f));
      prev = f;
    }
  }
  return s;
}

std::vector<LocalFeatureRow> user_feature_kinds(const std::vector<Section>& sections, const std::string& source) {
  const Section* s = find_section(sections, tag_of(SectionId::feature_kinds));
  return s ? parse_feature_kinds(view_of(*s, source)) : std::vector<LocalFeatureRow>{};
}

void validate_sections(const std::vector<Section>& sections, const std::string& source, std::uint32_t dim,
                       std::uint32_t parts, DescriptorKind descriptor) {
  const std::vector<LocalFeatureRow> user = user_feature_kinds(sections, source);
  const Section* vlad = find_section(sections, tag_of(SectionId::vlad));
  const Section* fish = find_section(sections, tag_of(SectionId::fisher));
  const bool check_header = dim != 0 && parts != 0;
  // At the section's header (the section as a whole), or at a field of its body.
  auto fail = [&](const Section* s, const std::string& what) {
    throw FormatError(source, s->offset >= 16 ? s->offset - 16 : s->offset, "'" + s->tag + "' section: " + what);
  };
  auto fail_field = [&](const Section* s, std::uint64_t at, const std::string& what) {
    throw FormatError(source, s->offset + at, "'" + s->tag + "' section: " + what);
  };
  if (vlad && fish) fail(fish, "expected one descriptor section, found 'VLAD' too");
  std::optional<std::uint32_t> local;
  if (vlad) {
    const VladSection v = parse_vlad(view_of(*vlad, source), user);
    local = v.head.local;
    if (check_header && std::uint64_t{v.head.K} * v.head.D != dim)
      fail_field(vlad, 0, "K D: expected the model's d = " + std::to_string(dim) + ", found " +
                     std::to_string(std::uint64_t{v.head.K} * v.head.D));
  }
  if (fish) {
    const FisherSection f = parse_fisher(view_of(*fish, source), user);
    local = f.head.local;
    if (check_header && 2ull * f.head.K * f.head.D != dim)
      fail_field(fish, 0, "2 K D: expected the model's d = " + std::to_string(dim) + ", found " +
                     std::to_string(2ull * f.head.K * f.head.D));
  }
  if (check_header && descriptor != DescriptorKind::external) {
    const bool is_vlad = descriptor == DescriptorKind::vlad;
    if (!(is_vlad ? vlad : fish))
      throw FormatError(source, 26, std::string("descriptor kind: expected a '") + (is_vlad ? "VLAD" : "FISH") +
                                        "' section for kind " + (is_vlad ? "1 (vlad)" : "2 (fisher)") + ", found none");
  }
  if (const Section* s = find_section(sections, tag_of(SectionId::local_scales))) {
    const LocalScaleSection l = parse_local_scales(view_of(*s, source));
    if (!local) fail(s, "expected a 'VLAD' or 'FISH' section beside it, found none");
    if (l.local != *local)
      fail_field(s, 4, "local: expected the descriptor section's kind " + std::to_string(*local) + ", found " +
                  std::to_string(l.local));
  }
  const Section* cam = find_section(sections, tag_of(SectionId::camera));
  const Section* pq = find_section(sections, tag_of(SectionId::pq_codebook));
  const Section* lm = find_section(sections, tag_of(SectionId::landmarks));
  if (cam) parse_camera(view_of(*cam, source));
  std::optional<PqSection> codebook;
  if (pq) codebook = parse_pq_codebook(view_of(*pq, source));
  if (lm) {
    if (!cam) fail(lm, "expected a 'CAMK' section beside it, found none");
    parse_landmarks(view_of(*lm, source), codebook ? &*codebook : nullptr, user);
  }
  if (const Section* s = find_section(sections, tag_of(SectionId::stats))) {
    const StatSection st = parse_stats(view_of(*s, source));
    if (check_header && (st.k != parts || st.d != dim))
      fail_field(s, 16, "k, d: expected the model's " + std::to_string(parts) + ", " + std::to_string(dim) + ", found " +
                  std::to_string(st.k) + ", " + std::to_string(st.d));
  }
  if (const Section* s = find_section(sections, tag_of(SectionId::landmark_pool))) {
    const LandmarkPoolSection p = parse_landmark_pool(view_of(*s, source));
    if (!lm || !codebook) fail(s, "expected the landmark map it was selected for ('LMKS' and 'LMPQ') beside it, found none");
    if (std::uint64_t{codebook->m} * codebook->dsub != p.dim)
      fail_field(s, 16, "dim: expected the map's m dsub = " + std::to_string(std::uint64_t{codebook->m} * codebook->dsub) +
                            ", found " + std::to_string(p.dim));
    if (p.pq_m != codebook->m || (std::uint64_t{1} << p.pq_bits) != codebook->ks)
      fail_field(s, 16, "pq_m, pq_bits: expected the map's " + std::to_string(codebook->m) + ", 2^bits = " +
                            std::to_string(codebook->ks) + ", found " + std::to_string(p.pq_m) + ", " +
                            std::to_string(p.pq_bits));
  }
}

}  // namespace sasse
