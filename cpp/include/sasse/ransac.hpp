#pragma once
// LO-RANSAC (Chum, Matas & Kittler, DAGM 2003) with MSAC scoring (Torr & Zisserman,
// 2000), templated on the estimator and the sampler, after PoseLib's
// robust/ransac_impl.h.  The absolute pose (sasse/absolute_pose.hpp) is one
// estimator; any model fitted from minimal samples plugs in the same way.
//
// Estimator concept (E, held by const reference; all calls are const):
//   using Model = ...;                        // copyable
//   static constexpr int kSampleSize;         // k, rows per minimal sample
//   std::size_t num_data() const;             // n rows to sample from
//   void solve(const Sample<k>& rows, std::vector<Model>& models) const;
//                                             // minimal solver: append 0..m models
//   RansacScore score(const Model& m) const;  // MSAC cost (lower wins), inlier count
// and, optionally (detected; absent means "skip this step"):
//   void local_optimize(Model& m, RansacScore& s) const;  // LO step on a new best
//   void refine(Model& m, RansacScore& s) const;          // once, on the winner
// Both may leave (m, s) unchanged; they must return the score of the model they leave.
//
// Sampler policy (S): `void draw(Sample<k>& rows)` fills k distinct indices in [0, n).
// ransac(estimator, options) draws with UniformSampler(n, options.seed);
// ransac(estimator, options, sampler) with the caller's sampler.  The sampler is a
// policy so that ordered sampling can replace it without touching the loop: a PROSAC
// sampler (Chum & Matas, CVPR 2005) draws from the m best rows by match quality, m
// growing with the draws, and is handed that ordering when the caller constructs it.
// The stopping rule is one function (iterations_needed), the place for PROSAC's
// non-randomness criterion and for an early exit.  Neither is implemented yet.
#include <Eigen/Core>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <random>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

namespace sasse {

/// k row indices of one minimal sample.
template <int K>
using Sample = std::array<Eigen::Index, K>;

/// MSAC score: cost = sum_i min(e_i^2, thr^2); inliers = #{e_i < thr}.
struct RansacScore {
  double cost = std::numeric_limits<double>::infinity();
  int inliers = 0;
};

/// The loop's own settings (thresholds belong to the estimator).
struct RansacLoopOptions {
  int min_iterations = 20;
  int max_iterations = 10000;
  double confidence = 0.9999;  ///< stop when P(an all-inlier sample was drawn) reaches this
  bool local_optimization = true;
  std::uint64_t seed = 0;
};

/// Throws std::invalid_argument unless 0 <= min_iterations <= max_iterations,
/// max_iterations >= 1 and 0 < confidence < 1.
inline void check_loop_options(const RansacLoopOptions& o) {
  if (o.min_iterations < 0 || o.max_iterations < 1 || o.min_iterations > o.max_iterations)
    throw std::invalid_argument("need 0 <= min_iterations <= max_iterations, max_iterations >= 1; got " +
                                std::to_string(o.min_iterations) + ", " + std::to_string(o.max_iterations));
  if (!(o.confidence > 0 && o.confidence < 1))
    throw std::invalid_argument("confidence must be in (0, 1), got " + std::to_string(o.confidence));
}

template <class Model>
struct RansacOutput {
  bool found = false;  ///< some sample gave a model with a finite cost
  Model model{};        ///< the winner (refined); meaningless when !found
  RansacScore score;    ///< its score
  int iterations = 0;  ///< minimal samples drawn
};

/// k distinct indices, each uniform in [0, n) (rejection of repeats, in draw order),
/// from std::mt19937_64 seeded with `seed`: deterministic for a given seed.
class UniformSampler {
 public:
  UniformSampler(std::size_t n, std::uint64_t seed)
      : rng_(seed), pick_(0, static_cast<Eigen::Index>(n) - 1) {}
  template <std::size_t K>
  void draw(std::array<Eigen::Index, K>& rows) {
    for (std::size_t i = 0; i < K; ++i) {
      bool repeat;
      do {
        rows[i] = pick_(rng_);
        repeat = false;
        for (std::size_t j = 0; j < i; ++j) repeat = repeat || rows[j] == rows[i];
      } while (repeat);
    }
  }

 private:
  std::mt19937_64 rng_;
  std::uniform_int_distribution<Eigen::Index> pick_;
};

/// Samples needed for P(at least one all-inlier sample) >= confidence at inlier ratio
/// w = inliers / n and sample size k: log(1 - confidence) / log(1 - w^k), rounded up,
/// at most max_iterations; 0 when w = 1.
inline int iterations_needed(int inliers, std::size_t n, int k, double confidence, int max_iterations) {
  const double w = static_cast<double>(inliers) / static_cast<double>(n);
  double wk = 1.0;
  for (int i = 0; i < k; ++i) wk *= w;
  const double pfail = 1.0 - wk;
  if (pfail <= 0) return 0;
  if (!(pfail < 1)) return max_iterations;
  const double m = std::log(1.0 - confidence) / std::log(pfail);
  return m < max_iterations ? static_cast<int>(std::ceil(m)) : max_iterations;
}

namespace detail {
template <class E, class = void>
struct has_local_optimize : std::false_type {};
template <class E>
struct has_local_optimize<E, std::void_t<decltype(std::declval<const E&>().local_optimize(
                                 std::declval<typename E::Model&>(), std::declval<RansacScore&>()))>>
    : std::true_type {};
template <class E, class = void>
struct has_refine : std::false_type {};
template <class E>
struct has_refine<E, std::void_t<decltype(std::declval<const E&>().refine(
                         std::declval<typename E::Model&>(), std::declval<RansacScore&>()))>>
    : std::true_type {};
}  // namespace detail

/// LO-RANSAC: draw minimal samples from `sampler` until max(iterations_needed,
/// min_iterations) or max_iterations; every model whose cost beats the best is locally
/// optimized (if options.local_optimization and E has local_optimize) and becomes the
/// best; the winner is refined once (if E has refine).  Needs num_data() >= kSampleSize
/// (the caller checks: the sampler could not draw otherwise).  options.seed is not used
/// here (it seeds the default sampler of the overload below).
template <class E, class S>
RansacOutput<typename E::Model> ransac(const E& estimator, const RansacLoopOptions& options, S& sampler) {
  constexpr int K = E::kSampleSize;
  using Model = typename E::Model;
  const std::size_t n = estimator.num_data();
  RansacOutput<Model> out;
  Sample<K> rows;
  std::vector<Model> models;
  int needed = options.max_iterations;
  int it = 0;
  for (; it < std::max(needed, options.min_iterations) && it < options.max_iterations; ++it) {
    sampler.draw(rows);
    models.clear();
    estimator.solve(rows, models);
    for (Model& m : models) {
      RansacScore s = estimator.score(m);
      if (!(s.cost < out.score.cost)) continue;
      if constexpr (detail::has_local_optimize<E>::value)
        if (options.local_optimization) estimator.local_optimize(m, s);
      out.found = true;
      out.model = m;
      out.score = s;
      needed = iterations_needed(s.inliers, n, K, options.confidence, options.max_iterations);
    }
  }
  out.iterations = it;
  if constexpr (detail::has_refine<E>::value)
    if (out.found) estimator.refine(out.model, out.score);
  return out;
}

/// The same with UniformSampler(num_data(), options.seed).
template <class E>
RansacOutput<typename E::Model> ransac(const E& estimator, const RansacLoopOptions& options) {
  UniformSampler sampler(estimator.num_data(), options.seed);
  return ransac(estimator, options, sampler);
}

}  // namespace sasse
