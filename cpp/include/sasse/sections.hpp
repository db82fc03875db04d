#pragma once
// The section table of the .sasse model file (docs/model-format.md): one row per
// section the reader knows, with its tag, layout version and parser.  It is the one
// place that knows the tags; the container (Model::load, read_model) looks every
// section up here, parses ROUT / PART / META itself and validates every other known
// section with its row's parser, so a file the reader accepts is valid in every known
// section.  Each parser throws FormatError naming the source, the section tag, the
// field and the absolute byte offset.
//
// Adding a section takes an id, a row of kSections, a parsed type and its parser here,
// and the cross-section rules (if any) in validate_sections.
#include <Eigen/Core>

#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "sasse/camera.hpp"
#include "sasse/format.hpp"
#include "sasse/local_features.hpp"
#include "sasse/model.hpp"

namespace sasse {

enum class SectionId {
  router, part, meta, vlad, fisher, local_scales, feature_kinds, camera, pq_codebook, landmarks, stats, landmark_pool
};

/// A row of the section table.  `version`: the layout version this reader writes
/// (0: the body has no version field; its layout is fixed by the format version).
struct SectionInfo {
  SectionId id;
  char tag[5];
  std::uint32_t version;
  bool required;        ///< flag bit 0 as written: readers that do not know it must refuse
  const char* what;
};

inline constexpr SectionInfo kSections[] = {
    {SectionId::router, "ROUT", 0, true, "router"},
    {SectionId::part, "PART", 0, true, "part"},
    {SectionId::meta, "META", 0, false, "metadata JSON"},
    {SectionId::vlad, "VLAD", 0, false, "VLAD codebook"},
    {SectionId::fisher, "FISH", 0, false, "Fisher-vector GMM"},
    {SectionId::local_scales, "LOCF", 1, false, "local-feature scale settings"},
    {SectionId::feature_kinds, "LKND", 1, false, "user local-feature kinds"},
    {SectionId::camera, "CAMK", 2, false, "landmark-map camera"},
    {SectionId::pq_codebook, "LMPQ", 1, false, "landmark PQ codebook"},
    {SectionId::landmarks, "LMKS", 2, false, "landmarks"},
    {SectionId::stats, "STAT", 1, false, "training statistics"},
    {SectionId::landmark_pool, "LMPL", 1, false, "landmark pool"},
};

/// The row of a 4-byte tag, or nullptr for a tag this reader does not know.
const SectionInfo* find_section_info(const char* tag4) noexcept;
/// The row of an id.
constexpr const SectionInfo& section_info(SectionId id) {
  for (const auto& s : kSections)
    if (s.id == id) return s;
  return kSections[0];  // not reached: every id has a row
}
constexpr const char* section_tag(SectionId id) { return section_info(id).tag; }

/// A section body in its file: bytes, the file's name and the body's absolute offset.
struct SectionView {
  const std::uint8_t* body = nullptr;
  std::size_t size = 0;
  std::uint64_t offset = 0;
  std::string source = "<memory>";
};
/// The view of a model's optional section (offset as read; source "<model>").
SectionView view_of(const Section& s, const std::string& source = "<model>");

/// The 24-byte head that VLAD and FISH share.
struct AggregatorHead {
  std::uint32_t K = 0, D = 0, options = 0, local = 0, max_features = 0, orb_levels = 8;
};
/// Cap on the keypoints per image of every section (max_features).
inline constexpr std::uint32_t kMaxFeatures = 1u << 24;

struct VladSection {
  AggregatorHead head;  ///< options: bit 0 intra, bit 1 power, bit 2 L2
  RowMatrixXf codebook; ///< K x D
};
struct FisherSection {
  AggregatorHead head;  ///< options: bit 0 power, bit 1 L2
  Eigen::VectorXf weights;   ///< K, > 0
  RowMatrixXf means, variances;  ///< K x D; variances > 0
};
/// 'LOCF': the local features' scale settings.
struct LocalScaleSection {
  std::uint32_t local = 0;
  std::uint32_t octaves = 0xFFFFFFFFu;  ///< 0xFFFFFFFF: OpenCV's default
  std::uint32_t downscale = 1;          ///< 1, 2 or 4
};
inline constexpr std::uint32_t kDefaultOctaves = 0xFFFFFFFFu;
/// 'CAMK': the landmark map's mapping camera, validated by the camera table (camera.hpp).
/// Version 2 (written): COLMAP model id, width, height, the model's parameters.  Version 1
/// (40 bytes, no version field: width, height, fx, fy, cx, cy) reads as PINHOLE.
/// fx fy cx cy: the camera's pinhole part (what the matcher's K holds).
struct CameraSection {
  std::uint32_t version = 2;
  std::uint32_t width = 0, height = 0;
  double fx = 0, fy = 0, cx = 0, cy = 0;
  std::optional<Camera> camera;  ///< always set by parse_camera
};
/// Body length of a version-1 'CAMK'; a version-2 body is 20 + 8 p bytes, never this.
inline constexpr std::size_t kCameraSectionV1Bytes = 40;
/// Cap on CAMK's width and height (pixels): below 2^20.
inline constexpr std::uint32_t kMaxImageSide = (1u << 20) - 1;
/// 'LMPQ': the PQ codebook, float16 bits as stored.
struct PqSection {
  std::uint32_t m = 0, ks = 0, dsub = 0;
  std::vector<std::uint16_t> centroids;  ///< m * ks * dsub, [j, c, :] = centroid c of sub-space j
};
/// 'LMKS': the landmarks, float16 bits as stored.
struct LandmarksSection {
  std::uint32_t version = 0, n = 0, m = 0;
  std::uint32_t feature = 0;  ///< a kind-table code (version 1's code 1 is read as rootsift-map, 5)
  std::uint32_t max_features = 0;
  double centre[3] = {0, 0, 0};
  std::vector<std::uint16_t> positions;  ///< n x 3, metres relative to the centre
  std::vector<std::uint8_t> codes;       ///< n x m
};
/// One array of a 'STAT' or 'LMPL' section (the same framing: a JSON header, then arrays).
struct StatArray {
  std::string name, dtype;           ///< dtype "<f8", "<f2", "<u2" or "<u4" (the section's own subset)
  std::vector<std::uint64_t> shape;
  std::size_t offset = 0, bytes = 0; ///< in the body
};
/// 'STAT': the training statistics; header_json is the validated JSON header verbatim.
struct StatSection {
  std::string header_json;
  std::uint32_t k = 0, d = 0, L = 0;
  std::vector<StatArray> arrays;
};
/// 'LMPL': the landmark pool a map was selected from, kept for `sasse update` beside
/// STAT (docs/model-format.md).  The framing of STAT; arrays positions (n, 3) <f8,
/// descriptors (n, dim) <f2, counts (n) <u4 (observations merged into each), frame_offsets
/// (n + 1) <u4 and frames <u4 (CSR: landmark i is seen by frames[offsets[i], offsets[i+1]),
/// strictly increasing, each below n_frames).
struct LandmarkPoolSection {
  std::string header_json;
  std::uint32_t n = 0, dim = 0, n_frames = 0, pq_m = 0, pq_bits = 0;
  std::vector<StatArray> arrays;
};

VladSection parse_vlad(const SectionView& v, const std::vector<LocalFeatureRow>& user_kinds = {});
FisherSection parse_fisher(const SectionView& v, const std::vector<LocalFeatureRow>& user_kinds = {});
LocalScaleSection parse_local_scales(const SectionView& v);
std::vector<LocalFeatureRow> parse_feature_kinds(const SectionView& v);
CameraSection parse_camera(const SectionView& v);
PqSection parse_pq_codebook(const SectionView& v);
/// Needs the codebook (m, ks: codes below ks, dimension of the feature).
LandmarksSection parse_landmarks(const SectionView& v, const PqSection& pq,
                                 const std::vector<LocalFeatureRow>& user_kinds = {});
/// The same with the codebook optional: a binary kind's landmarks are their raw bits
/// (no 'LMPQ': pq must be nullptr, m = dim / 8, every byte valid); a real-valued kind
/// needs the codebook.
LandmarksSection parse_landmarks(const SectionView& v, const PqSection* pq,
                                 const std::vector<LocalFeatureRow>& user_kinds = {});
StatSection parse_stats(const SectionView& v);
LandmarkPoolSection parse_landmark_pool(const SectionView& v);

/// Every known optional section of `sections` parsed and checked against the others
/// and the header: at most one of VLAD / FISH, matching the descriptor kind, K D (2 K D
/// for FISH) = dim; LOCF's kind = the descriptor's; LMKS needs CAMK and LMPQ; STAT's
/// k and d = the model's; LMPL needs LMKS and LMPQ, its dim their m dsub.  dim = 0 or parts = 0 skips the checks against the header.
/// Throws FormatError.
void validate_sections(const std::vector<Section>& sections, const std::string& source, std::uint32_t dim,
                       std::uint32_t parts, DescriptorKind descriptor);

/// The section of `tag` in a model's optional sections, or nullptr.
const Section* find_section(const std::vector<Section>& sections, const char* tag);
/// The rows of a model's 'LKND' section ({} without one).
std::vector<LocalFeatureRow> user_feature_kinds(const std::vector<Section>& sections,
                                                const std::string& source = "<model>");

/// One section of a file as the container walks it.
struct SectionEntry {
  std::string tag;
  std::uint32_t flags = 0;
  std::uint64_t offset = 0;  ///< of its 16-byte header
  std::uint64_t length = 0;  ///< of its body (padding not counted)
};
/// The sections of a model file in file order, after the file is read and validated
/// as Model::from_bytes does.  Throws FormatError.
std::vector<SectionEntry> list_sections(const std::uint8_t* data, std::size_t size,
                                        const std::string& source = "<memory>");
/// The file's bytes without the sections whose tags are in `drop` (optional sections
/// only: ROUT, PART and required sections are refused), header counts and CRCs
/// rewritten; every other byte kept.  The input is validated as a load does, but for the
/// dropped sections, which are only framed (header, tag, length, padding): a body that
/// its parser would refuse is removed all the same.  The result is validated by a full
/// load (Model::from_bytes) before it is returned.  Throws FormatError (the input's, or
/// the result's), std::invalid_argument for a tag that cannot be dropped.
std::vector<std::uint8_t> without_sections(const std::uint8_t* data, std::size_t size,
                                           const std::vector<std::string>& drop,
                                           const std::string& source = "<memory>");

}  // namespace sasse
