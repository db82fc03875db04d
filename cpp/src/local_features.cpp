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

std::vector<LocalFeatureRow> builtin_local_features() {
  std::vector<LocalFeatureRow> rows;
  for (const auto& f : kLocalFeatures) rows.push_back({f.code, f.name, f.dim, f.binary, f.contrast_threshold, false});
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
