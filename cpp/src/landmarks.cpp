#include "sasse/landmarks.hpp"

#include "sasse/codec.hpp"

#include <algorithm>
#include <array>
#include <cstdio>
#include <cstring>
#include <chrono>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

namespace sasse {
namespace {
std::string number(double v) {  // %g: -1e-09, not std::to_string's "-0.000000"
  char b[32];
  std::snprintf(b, sizeof b, "%g", v);
  return b;
}
}  // namespace

PqCodebook::PqCodebook(int m, int ks, const Eigen::Ref<const RowMatrixXf>& centroids)
    : m_(m), ks_(ks), dsub_(static_cast<int>(centroids.cols())), centroids_(centroids) {
  if (m < 1) throw std::invalid_argument("PQ: m must be >= 1, got " + std::to_string(m));
  if (ks < 1 || ks > 256)
    throw std::invalid_argument("PQ: ks must be in [1, 256], got " + std::to_string(ks));
  if (centroids.rows() != static_cast<Eigen::Index>(m) * ks || centroids.cols() < 1)
    throw std::invalid_argument("PQ: centroids must have shape (m*ks, dsub) = (" +
                                std::to_string(m * ks) + ", >=1), got (" +
                                std::to_string(centroids.rows()) + ", " +
                                std::to_string(centroids.cols()) + ")");
  if (!centroids.allFinite()) throw std::invalid_argument("PQ: centroids must be finite");
}

RowMatrixXf PqCodebook::distance_table(const float* x) const {
  RowMatrixXf T(m_, ks_);
  for (int j = 0; j < m_; ++j) {
    const Eigen::Map<const Eigen::RowVectorXf> xj(x + static_cast<std::ptrdiff_t>(j) * dsub_, dsub_);
    const auto C = centroids_.middleRows(static_cast<Eigen::Index>(j) * ks_, ks_);
    T.row(j) = (C.rowwise() - xj).rowwise().squaredNorm().transpose();
  }
  return T;
}

CodeMatrix PqCodebook::encode(const Eigen::Ref<const RowMatrixXf>& X) const {
  if (X.cols() != dim())
    throw std::invalid_argument("PQ encode: descriptors must have " + std::to_string(dim()) +
                                " columns, got " + std::to_string(X.cols()));
  if (!X.allFinite()) throw std::invalid_argument("PQ encode: descriptors must be finite");
  CodeMatrix codes(X.rows(), m_);
  for (Eigen::Index i = 0; i < X.rows(); ++i) {
    const RowMatrixXf T = distance_table(X.row(i).data());
    for (int j = 0; j < m_; ++j) {
      Eigen::Index c;
      T.row(j).minCoeff(&c);  // first minimum: ties keep the lower centroid
      codes(i, j) = static_cast<std::uint8_t>(c);
    }
  }
  return codes;
}

namespace {
// The (at most) K nearest candidates by ADC distance from table t (m x ks), sorted by
// (distance, index), into d and id; a candidate listed twice is one landmark, kept once.
// candidates empty: all n rows of codes.  Returns how many were found.
template <int K>
int nearest(const float* t, int ks, const Eigen::Ref<const CodeMatrix>& codes,
            const std::vector<std::int64_t>& candidates, Eigen::Index n, float* d, std::int64_t* id) {
  const bool all = candidates.empty();
  const auto m = codes.cols();
  int have = 0;
  for (Eigen::Index k = 0; k < n; ++k) {
    const std::int64_t i = all ? k : candidates[static_cast<std::size_t>(k)];
    const std::uint8_t* c = codes.row(i).data();
    float dist = 0;
    for (Eigen::Index j = 0; j < m; ++j) dist += t[j * ks + c[j]];
    if (have == K && !(dist < d[K - 1] || (dist == d[K - 1] && i < id[K - 1]))) continue;
    if (std::find(id, id + have, i) != id + have) continue;
    int at = have < K ? have++ : K - 1;
    while (at > 0 && (dist < d[at - 1] || (dist == d[at - 1] && i < id[at - 1]))) {
      d[at] = d[at - 1];
      id[at] = id[at - 1];
      --at;
    }
    d[at] = dist;
    id[at] = i;
  }
  return have;
}
}  // namespace

NeighborPairs pq_search_2nn(const PqCodebook& cb, const Eigen::Ref<const CodeMatrix>& codes,
                            const Eigen::Ref<const RowMatrixXf>& Q,
                            const std::vector<std::int64_t>& candidates,
                            const RowMatrixX3f* positions, float separation) {
  if (codes.cols() != cb.m())
    throw std::invalid_argument("PQ search: codes must have m = " + std::to_string(cb.m()) +
                                " columns, got " + std::to_string(codes.cols()));
  if (Q.cols() != cb.dim())
    throw std::invalid_argument("PQ search: queries must have " + std::to_string(cb.dim()) +
                                " columns, got " + std::to_string(Q.cols()));
  if (!Q.allFinite()) throw std::invalid_argument("PQ search: queries must be finite");
  for (Eigen::Index i = 0; i < codes.rows(); ++i)
    for (Eigen::Index j = 0; j < codes.cols(); ++j)
      if (codes(i, j) >= cb.ks())
        throw std::invalid_argument("PQ search: code (" + std::to_string(i) + ", " +
                                    std::to_string(j) + ") = " + std::to_string(codes(i, j)) +
                                    " >= ks = " + std::to_string(cb.ks()));
  for (std::int64_t c : candidates)
    if (c < 0 || c >= codes.rows())
      throw std::invalid_argument("PQ search: candidate " + std::to_string(c) +
                                  " out of range [0, " + std::to_string(codes.rows()) + ")");
  if (!(separation >= 0) || !std::isfinite(separation))
    throw std::invalid_argument("PQ search: separation must be finite and >= 0, got " + number(separation));
  if (separation > 0 && !positions)
    throw std::invalid_argument("PQ search: separation > 0 needs the positions (n, 3) of the " +
                                std::to_string(codes.rows()) + " landmarks, got none");
  if (positions && positions->rows() != codes.rows())
    throw std::invalid_argument("PQ search: positions must have one row per landmark (n = " +
                                std::to_string(codes.rows()) + "), got " +
                                std::to_string(positions->rows()) + " rows");
  if (positions && !positions->allFinite())
    throw std::invalid_argument("PQ search: positions must be finite");
  const Eigen::Index n = candidates.empty() ? codes.rows() : static_cast<Eigen::Index>(candidates.size());
  const int ks = cb.ks();
  NeighborPairs out;
  out.index.setConstant(Q.rows(), 2, -1);
  out.sq_distance.setConstant(Q.rows(), 2, std::numeric_limits<float>::infinity());
  const float sep2 = separation * separation;
  for (Eigen::Index q = 0; q < Q.rows(); ++q) {
    const RowMatrixXf T = cb.distance_table(Q.row(q).data());
    // The plain search needs the 2 nearest; the distinct second neighbour is looked for
    // among the kDistinctNeighbours nearest.
    constexpr int K = kDistinctNeighbours;
    std::array<float, K> d;
    std::array<std::int64_t, K> id;
    const int have = separation > 0 ? nearest<K>(T.data(), ks, codes, candidates, n, d.data(), id.data())
                                    : nearest<2>(T.data(), ks, codes, candidates, n, d.data(), id.data());
    if (have == 0) continue;
    int second = have > 1 ? 1 : -1;
    if (separation > 0) {
      const auto p0 = positions->row(id[0]);
      second = -1;
      for (int j = 1; j < have && second < 0; ++j)
        if ((positions->row(id[j]) - p0).squaredNorm() > sep2) second = j;
      if (second < 0 && have == K) second = K - 1;  // stand-in: a lower bound
    }
    out.index(q, 0) = id[0];
    out.sq_distance(q, 0) = d[0];
    if (second > 0) {
      out.index(q, 1) = id[second];
      out.sq_distance(q, 1) = d[second];
    }
  }
  return out;
}

LandmarkMap::LandmarkMap(RowMatrixX3f positions, CodeMatrix codes, PqCodebook codebook)
    : positions_(std::move(positions)), codes_(std::move(codes)), codebook_(std::move(codebook)) {
  if (positions_.rows() != codes_.rows())
    throw std::invalid_argument("landmarks: positions (n, 3) and codes (n, m) must have the same n, got " +
                                std::to_string(positions_.rows()) + " and " +
                                std::to_string(codes_.rows()));
  if (codes_.cols() != codebook_.m())
    throw std::invalid_argument("landmarks: codes must have m = " + std::to_string(codebook_.m()) +
                                " columns, got " + std::to_string(codes_.cols()));
  if (!positions_.allFinite()) throw std::invalid_argument("landmarks: positions must be finite");
  for (Eigen::Index i = 0; i < codes_.size(); ++i)
    if (codes_.data()[i] >= codebook_.ks())
      throw std::invalid_argument("landmarks: code " + std::to_string(codes_.data()[i]) +
                                  " at flat index " + std::to_string(i) + " >= ks = " +
                                  std::to_string(codebook_.ks()));
}

std::vector<std::int64_t> LandmarkMap::visible(const Pose& prior, const CameraIntrinsics& K,
                                               int width, int height, double margin,
                                               double max_depth) const {
  const CameraPose cam = from_pose(prior);
  const Eigen::Matrix3f R = cam.R.cast<float>();
  const Eigen::Vector3f t = cam.t.cast<float>();
  const double mx = margin * width, my = margin * height;
  std::vector<std::int64_t> out;
  for (Eigen::Index i = 0; i < positions_.rows(); ++i) {
    const Eigen::Vector3f P = R * positions_.row(i).transpose() + t;
    if (!(P(2) > 0) || P(2) > max_depth) continue;
    const double u = K.fx * P(0) / P(2) + K.cx, v = K.fy * P(1) / P(2) + K.cy;
    if (u >= -mx && u <= width + mx && v >= -my && v <= height + my) out.push_back(i);
  }
  return out;
}

LandmarkQueryResult LandmarkMap::localize(const Eigen::Ref<const RowMatrixX2d>& keypoints,
                                          const Eigen::Ref<const RowMatrixXf>& descriptors,
                                          const CameraIntrinsics& K, const Pose& prior,
                                          const LandmarkQueryOptions& opt) const {
  if (keypoints.rows() != descriptors.rows())
    throw std::invalid_argument("keypoints (q, 2) and descriptors (q, d) must have the same q, got " +
                                std::to_string(keypoints.rows()) + " and " +
                                std::to_string(descriptors.rows()));
  if (descriptors.cols() != codebook_.dim())
    throw std::invalid_argument("descriptors must have d = " + std::to_string(codebook_.dim()) +
                                " columns, got " + std::to_string(descriptors.cols()));
  if (!keypoints.allFinite()) throw std::invalid_argument("keypoints must be finite");
  if (!prior.allFinite() || prior.head<4>().norm() < 1e-6)
    throw std::invalid_argument("prior pose must be finite with a non-zero quaternion");
  if (!(opt.separation >= 0) || !std::isfinite(opt.separation))
    throw std::invalid_argument("separation must be finite and >= 0 metres, got " + number(opt.separation));
  if (!(opt.ratio > 0 && opt.ratio <= 1))
    throw std::invalid_argument("ratio must be in (0, 1], got " + std::to_string(opt.ratio));
  if (opt.min_inliers < 4)
    throw std::invalid_argument("min_inliers must be >= 4, got " + std::to_string(opt.min_inliers));
  if (opt.restrict_to_prior && (opt.image_width <= 0 || opt.image_height <= 0))
    throw std::invalid_argument("restrict_to_prior needs image_width and image_height > 0, got " +
                                std::to_string(opt.image_width) + " x " +
                                std::to_string(opt.image_height));
  if (!(opt.visibility_margin >= 0) || !(opt.max_depth > 0))
    throw std::invalid_argument("visibility_margin must be >= 0 and max_depth > 0");

  if (!opt.restrict_to_prior) return localize_once(keypoints, descriptors, K, prior, opt, false);
  LandmarkQueryResult res = localize_once(keypoints, descriptors, K, prior, opt, true);
  if (res.refined || !opt.retry_all) return res;
  LandmarkQueryResult all = localize_once(keypoints, descriptors, K, prior, opt, false);
  all.retried_all = true;
  all.seconds_matching += res.seconds_matching;
  all.seconds_ransac += res.seconds_ransac;
  return all;
}

LandmarkQueryResult LandmarkMap::localize_once(const Eigen::Ref<const RowMatrixX2d>& keypoints,
                                               const Eigen::Ref<const RowMatrixXf>& descriptors,
                                               const CameraIntrinsics& K, const Pose& prior,
                                               const LandmarkQueryOptions& opt, bool restrict) const {
  using clock = std::chrono::steady_clock;
  LandmarkQueryResult res;
  res.pose = prior;
  const auto t0 = clock::now();
  std::vector<std::int64_t> cand;
  if (restrict) {
    cand = visible(prior, K, opt.image_width, opt.image_height, opt.visibility_margin,
                   opt.max_depth);
    res.num_candidates = static_cast<int>(cand.size());
  } else {
    res.num_candidates = static_cast<int>(size());
  }
  std::vector<Eigen::Index> qi, li;
  if (res.num_candidates >= 2) {
    // An empty candidate list means "all"; only pass it when restricting.
    const NeighborPairs nn = pq_search_2nn(codebook_, codes_, descriptors, cand,
                                           opt.separation > 0 ? &positions_ : nullptr, opt.separation);
    const float r2 = opt.ratio * opt.ratio;
    for (Eigen::Index q = 0; q < nn.index.rows(); ++q)
      // No second neighbour (every candidate within `separation` of the first, fewer
      // than kDistinctNeighbours of them): the match is unambiguous and kept.
      if (nn.index(q, 0) >= 0 && (nn.index(q, 1) < 0 || nn.sq_distance(q, 0) < r2 * nn.sq_distance(q, 1))) {
        qi.push_back(q);
        li.push_back(static_cast<Eigen::Index>(nn.index(q, 0)));
      }
  }
  const auto t1 = clock::now();
  res.seconds_matching = std::chrono::duration<double>(t1 - t0).count();
  res.num_matches = static_cast<int>(qi.size());
  if (res.num_matches < opt.min_inliers) return res;
  RowMatrixX2d u(res.num_matches, 2);
  RowMatrixX3d X(res.num_matches, 3);
  for (int k = 0; k < res.num_matches; ++k) {
    u.row(k) = keypoints.row(qi[static_cast<std::size_t>(k)]);
    X.row(k) = positions_.row(li[static_cast<std::size_t>(k)]).cast<double>();
  }
  const RansacResult rr = estimate_absolute_pose(u, X, K, opt.ransac);
  res.seconds_ransac = std::chrono::duration<double>(clock::now() - t1).count();
  res.num_inliers = rr.num_inliers;
  res.inlier_ratio = static_cast<double>(rr.num_inliers) / res.num_matches;
  if (!rr.success || rr.num_inliers < opt.min_inliers) return res;
  res.refined = true;
  res.pose = to_pose(rr.pose);
  res.confidence = (1.0 - std::exp(-rr.num_inliers / 20.0)) * res.inlier_ratio;
  return res;
}

}  // namespace sasse

namespace sasse {
namespace {

std::uint32_t le_u32(const std::uint8_t* p) {
  return std::uint32_t{p[0]} | std::uint32_t{p[1]} << 8 | std::uint32_t{p[2]} << 16 |
         std::uint32_t{p[3]} << 24;
}
double le_f64(const std::uint8_t* p) {
  std::uint64_t u = 0;
  for (int i = 0; i < 8; ++i) u |= std::uint64_t{p[i]} << (8 * i);
  double d;
  std::memcpy(&d, &u, 8);
  return d;
}
float le_f16(const std::uint8_t* p) {
  return half_to_float(static_cast<std::uint16_t>(p[0] | p[1] << 8));
}

[[noreturn]] void section_error(const char* tag, std::size_t offset, const std::string& expected,
                                const std::string& found) {
  throw std::invalid_argument(std::string(tag) + " section, byte " + std::to_string(offset) +
                              ": expected " + expected + ", found " + found);
}

const Section* find_section(const Model& model, const char* tag) {
  for (const auto& s : model.extra_sections())
    if (s.tag == tag) return &s;
  return nullptr;
}

}  // namespace

std::optional<StoredLandmarkMap> landmarks_from_model(const Model& model) {
  const Section* lm = find_section(model, kLandmarksSectionTag);
  if (!lm) return std::nullopt;
  const Section* cam = find_section(model, kCameraSectionTag);
  const Section* pq = find_section(model, kCodebookSectionTag);
  if (!cam) section_error(kCameraSectionTag, 0, "a section (LMKS needs CAMK and LMPQ)", "none");
  if (!pq) section_error(kCodebookSectionTag, 0, "a section (LMKS needs CAMK and LMPQ)", "none");

  const auto& cb = cam->body;
  if (cb.size() != 40) section_error(kCameraSectionTag, 0, "40 bytes", std::to_string(cb.size()));
  const std::uint32_t w = le_u32(cb.data()), h = le_u32(cb.data() + 4);
  CameraIntrinsics K{le_f64(cb.data() + 8), le_f64(cb.data() + 16), le_f64(cb.data() + 24),
                     le_f64(cb.data() + 32)};
  if (!(w > 0 && h > 0 && w < (1u << 20) && h < (1u << 20) && K.fx > 0 && K.fy > 0 &&
        std::isfinite(K.fx) && std::isfinite(K.fy) && std::isfinite(K.cx) && std::isfinite(K.cy)))
    section_error(kCameraSectionTag, 0, "width, height, fx, fy > 0 and finite cx, cy", "other values");

  const auto& pb = pq->body;
  if (pb.size() < 16) section_error(kCodebookSectionTag, 0, ">= 16 bytes", std::to_string(pb.size()));
  const std::uint32_t ver = le_u32(pb.data()), m = le_u32(pb.data() + 4), ks = le_u32(pb.data() + 8),
                      dsub = le_u32(pb.data() + 12);
  if (ver != 1) section_error(kCodebookSectionTag, 0, "version 1", std::to_string(ver));
  if (!(m >= 1 && m <= 4096 && ks >= 1 && ks <= 256 && dsub >= 1 && dsub <= 4096))
    section_error(kCodebookSectionTag, 4, "m, dsub in [1, 4096] and ks in [1, 256]",
                  "m=" + std::to_string(m) + ", ks=" + std::to_string(ks) + ", dsub=" + std::to_string(dsub));
  const std::size_t ncent = std::size_t{m} * ks * dsub;
  if (pb.size() != 16 + 2 * ncent)
    section_error(kCodebookSectionTag, 16, std::to_string(16 + 2 * ncent) + " bytes in all",
                  std::to_string(pb.size()));
  RowMatrixXf C(static_cast<Eigen::Index>(m) * ks, dsub);
  for (std::size_t i = 0; i < ncent; ++i) {
    C.data()[i] = le_f16(pb.data() + 16 + 2 * i);
    if (!std::isfinite(C.data()[i]))
      section_error(kCodebookSectionTag, 16 + 2 * i, "a finite float16 centroid", "NaN or Inf");
  }

  const auto& lb = lm->body;
  constexpr std::size_t kHead = 44;
  if (lb.size() < kHead) section_error(kLandmarksSectionTag, 0, ">= 44 bytes", std::to_string(lb.size()));
  const std::uint32_t lver = le_u32(lb.data()), n = le_u32(lb.data() + 4), m2 = le_u32(lb.data() + 8),
                      kind = le_u32(lb.data() + 12), maxf = le_u32(lb.data() + 16);
  if (lver != 1) section_error(kLandmarksSectionTag, 0, "version 1", std::to_string(lver));
  if (m2 != m)
    section_error(kLandmarksSectionTag, 8, "m = " + std::to_string(m) + " (the LMPQ codebook's)",
                  std::to_string(m2));
  if (kind != 1) section_error(kLandmarksSectionTag, 12, "feature kind in [1]", std::to_string(kind));
  if (maxf > (1u << 24)) section_error(kLandmarksSectionTag, 16, "max_features <= 2^24", std::to_string(maxf));
  const std::size_t need = kHead + 6 * std::size_t{n} + std::size_t{m} * n;
  if (lb.size() != need)
    section_error(kLandmarksSectionTag, kHead,
                  std::to_string(need) + " bytes in all for n = " + std::to_string(n),
                  std::to_string(lb.size()));
  const Eigen::Vector3d centre(le_f64(lb.data() + 20), le_f64(lb.data() + 28), le_f64(lb.data() + 36));
  if (!centre.allFinite()) section_error(kLandmarksSectionTag, 20, "a finite centre", "NaN or Inf");
  RowMatrixX3f P(n, 3);
  for (std::size_t i = 0; i < n; ++i)
    for (int k = 0; k < 3; ++k) {
      const std::size_t off = kHead + 2 * (3 * i + static_cast<std::size_t>(k));
      const float v = le_f16(lb.data() + off);
      if (!std::isfinite(v)) section_error(kLandmarksSectionTag, off, "a finite position", "NaN or Inf");
      P(static_cast<Eigen::Index>(i), k) = static_cast<float>(centre(k) + v);
    }
  CodeMatrix codes(n, m);
  const std::uint8_t* cp = lb.data() + kHead + 6 * std::size_t{n};
  for (std::size_t i = 0; i < std::size_t{n} * m; ++i) {
    if (cp[i] >= ks)
      section_error(kLandmarksSectionTag, kHead + 6 * std::size_t{n} + i,
                    "a code < ks = " + std::to_string(ks), std::to_string(cp[i]));
    codes.data()[i] = cp[i];
  }
  return StoredLandmarkMap{LandmarkMap(std::move(P), std::move(codes),
                                       PqCodebook(static_cast<int>(m), static_cast<int>(ks), C)),
                           K, static_cast<int>(w), static_cast<int>(h), static_cast<int>(kind),
                           static_cast<int>(maxf)};
}

}  // namespace sasse
