#include "sasse/local_features.hpp"

namespace sasse {

const LocalFeatureInfo* find_local_feature(std::uint32_t code) noexcept {
  for (const auto& f : kLocalFeatures)
    if (f.code == code) return &f;
  return nullptr;
}

const LocalFeatureInfo* find_local_feature(const std::string& name) noexcept {
  for (const auto& f : kLocalFeatures)
    if (name == f.name) return &f;
  return nullptr;
}

std::string local_feature_codes_text() {
  std::string s;
  for (const auto& f : kLocalFeatures) {
    if (!s.empty()) s += ", ";
    s += std::to_string(f.code) + " (" + f.name + ")";
  }
  return s;
}

std::string local_settings_error(std::uint32_t code, std::uint32_t max_features, std::uint32_t orb_levels) {
  const LocalFeatureInfo* f = find_local_feature(code);
  const bool pyramid = f && f->default_octaves < 0;  // ORB: orb_levels instead of octaves
  const std::string name = f ? f->name : "user kind " + std::to_string(code);
  if (pyramid && max_features == 0) return "max_features: expected >= 1 for " + name + ", found 0";
  if (!pyramid && orb_levels != 8)
    return "orb_levels: expected 8 for " + name + " (it applies to orb only), found " + std::to_string(orb_levels);
  return "";
}

std::vector<LocalFeatureRow> builtin_local_features() {
  std::vector<LocalFeatureRow> rows;
  for (const auto& f : kLocalFeatures)
    rows.push_back({f.code, f.name, f.dim, f.binary, f.contrast_threshold, false, f.contrast});
  return rows;
}

const LocalFeatureRow* find_local_feature(std::uint32_t code, const std::vector<LocalFeatureRow>& user) {
  static const std::vector<LocalFeatureRow> builtin = builtin_local_features();
  for (const auto& r : builtin)
    if (r.code == code) return &r;
  for (const auto& r : user)
    if (r.code == code) return &r;
  return nullptr;
}

}  // namespace sasse
