// Binary descriptors of the landmark map: raw bits, Hamming 2-NN (sasse/landmarks.hpp).
#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <limits>
#include <stdexcept>
#include <string>

#include "neighbours.hpp"
#include "sasse/landmarks.hpp"

namespace sasse {

CodeMatrix pack_bits(const Eigen::Ref<const RowMatrixXf>& bits) {
  if (bits.cols() % 8 != 0)
    throw std::invalid_argument("binary descriptors must have D a multiple of 8 bits, got D = " +
                                std::to_string(bits.cols()));
  CodeMatrix out = CodeMatrix::Zero(bits.rows(), bits.cols() / 8);
  for (Eigen::Index i = 0; i < bits.rows(); ++i)
    for (Eigen::Index j = 0; j < bits.cols(); ++j) {
      const float b = bits(i, j);
      if (b != 0.0f && b != 1.0f)
        throw std::invalid_argument("binary descriptors must hold bits 0 or 1, found " + std::to_string(b) +
                                    " at (" + std::to_string(i) + ", " + std::to_string(j) + ")");
      if (b == 1.0f) out(i, j / 8) |= static_cast<std::uint8_t>(0x80u >> (j % 8));  // numpy.packbits' order
    }
  return out;
}

namespace {

// Hamming distance of two m-byte strings: 8 bytes at a time through popcount.
inline int hamming(const std::uint8_t* a, const std::uint8_t* b, Eigen::Index m) {
  int d = 0;
  Eigen::Index j = 0;
  for (; j + 8 <= m; j += 8) {
    std::uint64_t x, y;
    std::memcpy(&x, a + j, 8);
    std::memcpy(&y, b + j, 8);
    d += __builtin_popcountll(x ^ y);
  }
  for (; j < m; ++j) d += __builtin_popcount(static_cast<unsigned>(a[j] ^ b[j]));
  return d;
}

}  // namespace

NeighborPairs hamming_search_2nn(const Eigen::Ref<const CodeMatrix>& codes, const Eigen::Ref<const CodeMatrix>& Q,
                                 const std::vector<std::int64_t>& candidates, const RowMatrixX3f* positions,
                                 float separation) {
  if (Q.cols() != codes.cols())
    throw std::invalid_argument("Hamming search: queries must have " + std::to_string(codes.cols()) +
                                " bytes (the landmarks'), got " + std::to_string(Q.cols()));
  for (std::int64_t c : candidates)
    if (c < 0 || c >= codes.rows())
      throw std::invalid_argument("Hamming search: candidate " + std::to_string(c) + " out of range [0, " +
                                  std::to_string(codes.rows()) + ")");
  if (!(separation >= 0) || !std::isfinite(separation))
    throw std::invalid_argument("Hamming search: separation must be finite and >= 0, got " +
                                std::to_string(separation));
  if (separation > 0 && !positions)
    throw std::invalid_argument("Hamming search: separation > 0 needs the positions (n, 3) of the " +
                                std::to_string(codes.rows()) + " landmarks, got none");
  if (positions && positions->rows() != codes.rows())
    throw std::invalid_argument("Hamming search: positions must have one row per landmark (n = " +
                                std::to_string(codes.rows()) + "), got " + std::to_string(positions->rows()) +
                                " rows");
  if (positions && !positions->allFinite()) throw std::invalid_argument("Hamming search: positions must be finite");
  const Eigen::Index n = candidates.empty() ? codes.rows() : static_cast<Eigen::Index>(candidates.size());
  NeighborPairs out;
  out.index.setConstant(Q.rows(), 2, -1);
  out.sq_distance.setConstant(Q.rows(), 2, std::numeric_limits<float>::infinity());
  const std::uint8_t* base = codes.data();
  const Eigen::Index m = codes.cols(), stride = codes.outerStride();
  detail::search_2nn_rows<int>(Q.rows(), candidates, n, positions, separation, [&](Eigen::Index q) {
    return [qr = Q.row(q).data(), base, m, stride](std::int64_t i) { return hamming(qr, base + i * stride, m); };
  }, out);
  return out;
}

LandmarkMap LandmarkMap::binary(RowMatrixX3f positions, CodeMatrix bits) {
  if (bits.cols() < 1)
    throw std::invalid_argument("landmarks: binary descriptors must have >= 1 byte, got 0 columns");
  return LandmarkMap(std::move(positions), std::move(bits), std::nullopt);
}

NeighborPairs LandmarkMap::search_2nn(const Eigen::Ref<const RowMatrixXf>& descriptors,
                                      const std::vector<std::int64_t>& candidates, float separation) const {
  const RowMatrixX3f* P = separation > 0 ? &positions_ : nullptr;
  if (!codebook_) return hamming_search_2nn(codes_, pack_bits(descriptors), candidates, P, separation);
  return pq_search_2nn(*codebook_, codes_, descriptors, candidates, P, separation);
}

}  // namespace sasse
