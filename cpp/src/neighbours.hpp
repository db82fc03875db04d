#pragma once
// The 2-NN rule shared by the PQ (ADC) and the binary (Hamming) landmark search
// (sasse/landmarks.hpp, pq_search_2nn): the K nearest candidates, ties to the lower
// index, and the spatially distinct second neighbour.
#include <algorithm>
#include <array>
#include <cstdint>
#include <vector>

#include "sasse/landmarks.hpp"

namespace sasse::detail {

// Inserts (v, i) into the sorted (distance, index) list d, id of `have` <= K entries
// when it belongs there (ties to the lower index); a landmark already listed (a
// candidate given twice) is skipped.
template <int K, class T>
inline void insert_sorted(T v, std::int64_t i, int& have, T* d, std::int64_t* id) {
  if (have == K && !(v < d[K - 1] || (v == d[K - 1] && i < id[K - 1]))) return;
  if (std::find(id, id + have, i) != id + have) return;
  int at = have < K ? have++ : K - 1;
  while (at > 0 && (v < d[at - 1] || (v == d[at - 1] && i < id[at - 1]))) {
    d[at] = d[at - 1];
    id[at] = id[at - 1];
    --at;
  }
  d[at] = v;
  id[at] = i;
}

// The (at most) K nearest candidates by dist(i), sorted by (distance, index), into d and
// id; a candidate listed twice is one landmark, kept once.  candidates empty: rows 0..n-1.
template <int K, class T, class Dist>
int nearest_k(const std::vector<std::int64_t>& candidates, Eigen::Index n, const Dist& dist, T* d, std::int64_t* id) {
  const bool all = candidates.empty();
  int have = 0;
  for (Eigen::Index k = 0; k < n; ++k) {
    const std::int64_t i = all ? k : candidates[static_cast<std::size_t>(k)];
    insert_sorted<K>(dist(i), i, have, d, id);
  }
  return have;
}

// Row q of out from the `have` nearest (d, id, sorted): the first, and as the second the
// plain second nearest, or with separation > 0 the nearest of them farther than
// `separation` from the first (the last of kDistinctNeighbours standing in when none
// is; -1 when fewer and none is).
template <class T>
void set_pair(Eigen::Index q, int have, const T* d, const std::int64_t* id, const RowMatrixX3f* positions,
              float separation, NeighborPairs& out) {
  constexpr int K = kDistinctNeighbours;
  if (have == 0) return;
  int second = have > 1 ? 1 : -1;
  if (separation > 0) {
    const float sep2 = separation * separation;
    const auto p0 = positions->row(id[0]);
    second = -1;
    for (int j = 1; j < have && second < 0; ++j)
      if ((positions->row(id[j]) - p0).squaredNorm() > sep2) second = j;
    if (second < 0 && have == K) second = K - 1;  // stand-in: a lower bound
  }
  out.index(q, 0) = id[0];
  out.sq_distance(q, 0) = static_cast<float>(d[0]);
  if (second > 0) {
    out.index(q, 1) = id[second];
    out.sq_distance(q, 1) = static_cast<float>(d[second]);
  }
}

// Fills out (q x 2) for queries 0..q-1: distance_of(q) gives the callable i -> distance
// (a T) of query q; the pair as set_pair.
template <class T, class DistanceOf>
void search_2nn_rows(Eigen::Index q_rows, const std::vector<std::int64_t>& candidates, Eigen::Index n,
                     const RowMatrixX3f* positions, float separation, const DistanceOf& distance_of,
                     NeighborPairs& out) {
  constexpr int K = kDistinctNeighbours;
  for (Eigen::Index q = 0; q < q_rows; ++q) {
    const auto dist = distance_of(q);
    std::array<T, K> d;
    std::array<std::int64_t, K> id;
    const int have = separation > 0 ? nearest_k<K>(candidates, n, dist, d.data(), id.data())
                                    : nearest_k<2>(candidates, n, dist, d.data(), id.data());
    set_pair(q, have, d.data(), id.data(), positions, separation, out);
  }
}

}  // namespace sasse::detail
