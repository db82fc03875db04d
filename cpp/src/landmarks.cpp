#include "sasse/landmarks.hpp"

#include "sasse/codec.hpp"

#include "neighbours.hpp"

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
// The (at most) K nearest of the n coded rows `codes` (n x m, row-major, contiguous;
// row k is landmark index[k], or k when index is null) by ADC distance from table t
// (m x ks), sorted by (distance, index), into d and id.  Returns how many were found.
//
// Rows go in blocks of kBlock: one sub-space at a time for the whole block, so the
// kBlock sums are independent chains of additions (one row's sum is a chain of m
// dependent adds, whose latency, not the table loads, bounded the one-row-at-a-time
// loop).  Each sum is still accumulated in the order j = 0..m-1, so every distance is
// bit-identical to the plain loop's.  Partial-distance pruning: once K are held, a block
// stops as soon as every partial sum in it (checked every kStep sub-spaces) exceeds the
// K-th distance; exact, since the terms are >= 0 and adding a term >= 0 never decreases
// a float sum.
template <int K>
int nearest(const float* t, int ks, const std::uint8_t* codes, int m, Eigen::Index n,
            const std::int64_t* index, float* d, std::int64_t* id) {
  constexpr int kBlock = 8, kStep = 4;
  int have = 0;
  Eigen::Index k = 0;
  for (; k + kBlock <= n; k += kBlock) {
    const std::uint8_t* c = codes + k * m;
    float dist[kBlock] = {};
    const float bound = have == K ? d[K - 1] : std::numeric_limits<float>::infinity();
    bool alive = true;
    int j = 0;
    while (j < m && alive) {
      const int stop = std::min(m, j + kStep);
      for (; j < stop; ++j) {
        const float* tj = t + static_cast<std::ptrdiff_t>(j) * ks;
        for (int b = 0; b < kBlock; ++b) dist[b] += tj[c[b * m + j]];
      }
      alive = false;
      for (int b = 0; b < kBlock; ++b) alive = alive || !(dist[b] > bound);
    }
    if (!alive) continue;
    for (int b = 0; b < kBlock; ++b)
      if (!(dist[b] > bound))
        detail::insert_sorted<K>(dist[b], index ? index[k + b] : static_cast<std::int64_t>(k + b), have, d, id);
  }
  for (; k < n; ++k) {
    const std::uint8_t* c = codes + k * m;
    float dist = 0;
    for (int j = 0; j < m; ++j) dist += t[static_cast<std::ptrdiff_t>(j) * ks + c[j]];
    detail::insert_sorted<K>(dist, index ? index[k] : static_cast<std::int64_t>(k), have, d, id);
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
  const int ks = cb.ks(), m = cb.m();
  NeighborPairs out;
  out.index.setConstant(Q.rows(), 2, -1);
  out.sq_distance.setConstant(Q.rows(), 2, std::numeric_limits<float>::infinity());
  // The scanned codes as one contiguous n x m block (the candidates gathered once, not
  // once per query).
  CodeMatrix gathered;
  const std::uint8_t* block = codes.data();
  if (!candidates.empty() || codes.outerStride() != m) {
    gathered.resize(n, m);
    for (Eigen::Index k = 0; k < n; ++k)
      gathered.row(k) = codes.row(candidates.empty() ? k : candidates[static_cast<std::size_t>(k)]);
    block = gathered.data();
  }
  const std::int64_t* index = candidates.empty() ? nullptr : candidates.data();
  for (Eigen::Index q = 0; q < Q.rows(); ++q) {
    const RowMatrixXf T = cb.distance_table(Q.row(q).data());
    // The plain search needs the 2 nearest; the distinct second neighbour is looked for
    // among the kDistinctNeighbours nearest.
    constexpr int K = kDistinctNeighbours;
    std::array<float, K> d;
    std::array<std::int64_t, K> id;
    const int have = separation > 0 ? nearest<K>(T.data(), ks, block, m, n, index, d.data(), id.data())
                                    : nearest<2>(T.data(), ks, block, m, n, index, d.data(), id.data());
    detail::set_pair(q, have, d.data(), id.data(), positions, separation, out);
  }
  return out;
}

LandmarkMap::LandmarkMap(RowMatrixX3f positions, CodeMatrix codes, PqCodebook codebook)
    : LandmarkMap(std::move(positions), std::move(codes), std::optional<PqCodebook>(std::move(codebook))) {}

LandmarkMap::LandmarkMap(RowMatrixX3f positions, CodeMatrix codes, std::optional<PqCodebook> codebook)
    : positions_(std::move(positions)), codes_(std::move(codes)), codebook_(std::move(codebook)) {
  if (positions_.rows() != codes_.rows())
    throw std::invalid_argument("landmarks: positions (n, 3) and codes (n, m) must have the same n, got " +
                                std::to_string(positions_.rows()) + " and " +
                                std::to_string(codes_.rows()));
  if (!positions_.allFinite()) throw std::invalid_argument("landmarks: positions must be finite");
  if (!codebook_) return;  // binary: every byte is valid
  if (codes_.cols() != codebook_->m())
    throw std::invalid_argument("landmarks: codes must have m = " + std::to_string(codebook_->m()) +
                                " columns, got " + std::to_string(codes_.cols()));
  for (Eigen::Index i = 0; i < codes_.size(); ++i)
    if (codes_.data()[i] >= codebook_->ks())
      throw std::invalid_argument("landmarks: code " + std::to_string(codes_.data()[i]) +
                                  " at flat index " + std::to_string(i) + " >= ks = " +
                                  std::to_string(codebook_->ks()));
}

const PqCodebook& LandmarkMap::codebook() const {
  if (!codebook_) throw std::invalid_argument("landmarks: a binary map has no PQ codebook");
  return *codebook_;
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
  if (descriptors.cols() != dim())
    throw std::invalid_argument("descriptors must have d = " + std::to_string(dim()) +
                                (is_binary() ? " columns (bits of the binary map), got " : " columns, got ") +
                                std::to_string(descriptors.cols()));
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
  check_ransac_options(opt.ransac);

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
  std::vector<float> score;  // d1^2 / d2^2 of each match (0: no second neighbour)
  if (res.num_candidates >= 2) {
    // An empty candidate list means "all"; only pass it when restricting.
    const NeighborPairs nn = search_2nn(descriptors, cand, opt.separation);
    const float r2 = opt.ratio * opt.ratio;
    for (Eigen::Index q = 0; q < nn.index.rows(); ++q)
      // No second neighbour (every candidate within `separation` of the first, fewer
      // than kDistinctNeighbours of them): the match is unambiguous and kept.
      if (nn.index(q, 0) >= 0 && (nn.index(q, 1) < 0 || nn.sq_distance(q, 0) < r2 * nn.sq_distance(q, 1))) {
        qi.push_back(q);
        li.push_back(static_cast<Eigen::Index>(nn.index(q, 0)));
        score.push_back(nn.index(q, 1) < 0 ? 0.0f : nn.sq_distance(q, 0) / nn.sq_distance(q, 1));
      }
  }
  // Ordered sampling takes the matches best first: by the ratio test's score, ties in
  // query order.
  std::vector<std::size_t> order(qi.size());
  for (std::size_t k = 0; k < order.size(); ++k) order[k] = k;
  if (opt.ransac.ordered_sampling)
    std::stable_sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) { return score[a] < score[b]; });
  const auto t1 = clock::now();
  res.seconds_matching = std::chrono::duration<double>(t1 - t0).count();
  res.num_matches = static_cast<int>(qi.size());
  if (res.num_matches < opt.min_inliers) return res;
  RowMatrixX2d u(res.num_matches, 2);
  RowMatrixX3d X(res.num_matches, 3);
  for (int k = 0; k < res.num_matches; ++k) {
    const std::size_t o = order[static_cast<std::size_t>(k)];
    u.row(k) = keypoints.row(qi[o]);
    X.row(k) = positions_.row(li[o]).cast<double>();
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

std::optional<StoredLandmarkMap> landmarks_from_model(const Model& model) {
  const auto& sections = model.extra_sections();
  const Section* lm = find_section(sections, kLandmarksSectionTag);
  if (!lm) return std::nullopt;
  const Section* cam = find_section(sections, kCameraSectionTag);
  const Section* pq = find_section(sections, kCodebookSectionTag);
  if (!cam)
    throw FormatError("<model>", lm->offset, "'LMKS' section: expected the 'CAMK' section beside it, found none");
  const CameraSection c = parse_camera(view_of(*cam));
  const std::optional<PqSection> q = pq ? std::optional<PqSection>(parse_pq_codebook(view_of(*pq))) : std::nullopt;
  // Without 'LMPQ' the kind must be binary (raw bits): parse_landmarks says so.
  const LandmarksSection l = parse_landmarks(view_of(*lm), q ? &*q : nullptr, user_feature_kinds(sections));
  RowMatrixX3f P(l.n, 3);
  for (std::size_t i = 0; i < l.n; ++i)
    for (int k = 0; k < 3; ++k)
      P(static_cast<Eigen::Index>(i), k) = static_cast<float>(l.centre[k] + half_to_float(l.positions[3 * i + k]));
  CodeMatrix codes(l.n, l.m);
  std::copy(l.codes.begin(), l.codes.end(), codes.data());
  auto map_of = [&]() {
    if (!q) return LandmarkMap::binary(std::move(P), std::move(codes));
    RowMatrixXf C(static_cast<Eigen::Index>(q->m) * q->ks, q->dsub);
    for (std::size_t i = 0; i < q->centroids.size(); ++i) C.data()[i] = half_to_float(q->centroids[i]);
    return LandmarkMap(std::move(P), std::move(codes), PqCodebook(static_cast<int>(q->m), static_cast<int>(q->ks), C));
  };
  return StoredLandmarkMap{map_of(),
                           CameraIntrinsics{c.fx, c.fy, c.cx, c.cy}, static_cast<int>(c.width),
                           static_cast<int>(c.height), static_cast<int>(l.feature), static_cast<int>(l.max_features),
                           c.camera};
}

}  // namespace sasse
