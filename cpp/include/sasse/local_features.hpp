#pragma once
// The local-feature kinds a model file names (the VLAD / FISH field `local`, LOCF's
// `local`, LMKS's `feature`): one row per extractor *setting*, so that one code never
// means two extractors.  The pattern is the encoding table's (sasse/encoding.hpp):
// Python reads this table (sasse._core.local_features()) and keeps no copy.
//
// Adding a built-in kind takes a new code (never reuse one), a row here and the
// extractor in python/sasse/features/local.py.  A user's own feature is a
// LocalFeatureRow with a code >= kFirstUserFeatureCode, stored in the model file's
// 'LKND' section (docs/model-format.md), which the reader adds to this table for that file.
#include <cstdint>
#include <string>
#include <vector>

namespace sasse {

/// One built-in local-feature setting.  Binary kinds are their bits unpacked to {0, 1}
/// floats (dim = 8 x the packed bytes).
struct LocalFeatureInfo {
  std::uint32_t code;        ///< the file's code
  const char* name;          ///< Python / CLI name
  int dim;                   ///< descriptor length D
  bool binary;               ///< unpacked bits (Hamming metric) or real values
  double contrast_threshold; ///< OpenCV SIFT contrastThreshold of the SIFT-based rows, else 0
  int default_octaves;       ///< OpenCV's default scale levels (`octaves`); -1: none (ORB: orb_levels)
  int min_octaves, max_octaves;  ///< accepted `octaves` (LOCF); -1: none
  const char* contrast;      ///< grey-image normalisation before detection ("none", "clahe": features/local.py)
};

/// The built-in kinds.  rootsift (1) is the global descriptor's RootSIFT (OpenCV's
/// default contrast threshold 0.04); rootsift-map (5) is the landmark map's, which
/// detects at 0.01 for more, weaker keypoints.  A landmark section of version 1 wrote
/// code 1 for the map's setting: the reader reads it as 5.  rootsift-map-clahe (6) is
/// rootsift-map after OpenCV's CLAHE of the grey image (clip limit 2, 8 x 8 tiles),
/// robust to exposure; the other rows detect on the image as is.
inline constexpr LocalFeatureInfo kLocalFeatures[] = {
    {0, "sift", 128, false, 0.04, 3, 1, 8, "none"},
    {1, "rootsift", 128, false, 0.04, 3, 1, 8, "none"},
    {2, "orb", 256, true, 0.0, -1, -1, -1, "none"},
    {3, "akaze", 488, true, 0.0, 4, 1, 8, "none"},
    {4, "brisk", 512, true, 0.0, 3, 0, 8, "none"},
    {5, "rootsift-map", 128, false, 0.01, 3, 1, 8, "none"},
    {6, "rootsift-map-clahe", 128, false, 0.01, 3, 1, 8, "clahe"},
};

/// Codes from here on name a user's own feature (an 'LKND' row); below, built-in only.
inline constexpr std::uint32_t kFirstUserFeatureCode = 256;
/// Cap on a user feature's dimension and on its name's bytes.
inline constexpr int kMaxUserFeatureDim = 1 << 16;
inline constexpr std::size_t kMaxUserFeatureName = 64;

/// A row of a file's kind table: a built-in row, or a user's feature (name, dim,
/// binary; contrast_threshold 0, user true).
struct LocalFeatureRow {
  std::uint32_t code = 0;
  std::string name;
  int dim = 0;
  bool binary = false;
  double contrast_threshold = 0.0;
  bool user = false;
  std::string contrast = "none";  ///< the built-in row's normalisation; "none" for a user's feature
};

/// The built-in row of `code`, or nullptr.
const LocalFeatureInfo* find_local_feature(std::uint32_t code) noexcept;
/// The built-in row named `name`, or nullptr.
const LocalFeatureInfo* find_local_feature(const std::string& name) noexcept;
/// "0 (sift), 1 (rootsift), ..." for error messages.
std::string local_feature_codes_text();
/// The row of `code` among the built-in rows and `user` (a file's 'LKND' rows), or nullptr.
const LocalFeatureRow* find_local_feature(std::uint32_t code, const std::vector<LocalFeatureRow>& user);

/// Why the extractor settings of a descriptor section (VLAD / FISH head) do not fit
/// the kind `code`, or "" when they do: ORB (the kind without octaves, whose knob is
/// its pyramid levels) needs max_features >= 1; every other kind, a user's included,
/// has orb_levels 8.
std::string local_settings_error(std::uint32_t code, std::uint32_t max_features, std::uint32_t orb_levels);

/// The built-in rows as LocalFeatureRow values (the table Python reads).
std::vector<LocalFeatureRow> builtin_local_features();

}  // namespace sasse
