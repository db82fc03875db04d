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
//   void inlier_flags(const Model& m, std::vector<std::uint8_t>& f) const;
//                                             // f[i] = 1 iff row i is an inlier of m
//                                             // (used by the ordered stopping rule)
//
// Sampler policy (S): `void draw(Sample<k>& rows)` fills k distinct indices in [0, n).
// ransac(estimator, options) draws with UniformSampler(n, options.seed);
// ransac(estimator, options, sampler) with the caller's sampler.  ProsacSampler
// (Chum & Matas, CVPR 2005) takes the rows as sorted by decreasing match quality and
// draws from the n best, n growing with the draws.  A sampler that declares
// `static constexpr bool kOrdered = true` also gets PROSAC's early exit: the loop stops
// once some prefix of the rows holds enough inliers that an all-inlier sample from it
// has been drawn with the requested confidence (prosac_iterations_needed), which, with
// good matches first, is long before the whole set's inlier ratio says so.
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

/// PROSAC's sampler: rows 0..N-1 sorted by decreasing quality.  Draw t takes its k rows
/// from the n_t best, n_t growing from k to N by the paper's growth function (T_N =
/// `growth_draws` draws to reach N): T_n = T_N prod_{i<k} (n - i) / (N - i),
/// T'_{n+1} = T'_n + ceil(T_{n+1} - T_n), T'_k = 1; while t <= T'_n the sample is row
/// n - 1 plus k - 1 distinct uniform rows of the n - 1 best, then k uniform rows of the
/// n best.  From n_t = N on it is uniform sampling.  Deterministic for a given seed.
/// k is the estimator's kSampleSize.  Throws std::invalid_argument unless 1 <= k <= N
/// and growth_draws >= 1.
class ProsacSampler {
 public:
  static constexpr bool kOrdered = true;
  ProsacSampler(std::size_t n, int k, std::uint64_t seed, double growth_draws = 200000)
      : N_(n), k_(k), rng_(seed) {
    if (k < 1 || n < static_cast<std::size_t>(k))
      throw std::invalid_argument("PROSAC: need 1 <= k <= n, got k = " + std::to_string(k) + ", n = " +
                                  std::to_string(n));
    if (!(growth_draws >= 1))
      throw std::invalid_argument("PROSAC: growth_draws must be >= 1, got " + std::to_string(growth_draws));
    Tn_ = growth_draws;
    for (int i = 0; i < k; ++i) Tn_ *= static_cast<double>(k - i) / static_cast<double>(n - i);
    n_ = static_cast<std::size_t>(k);
  }
  /// n_t: the draws so far come from the n_t best rows.
  std::size_t subset_size() const { return n_; }
  template <std::size_t K>
  void draw(std::array<Eigen::Index, K>& rows) {
    ++t_;
    if (t_ == Tnp_ && n_ < N_) {
      const double next = Tn_ * static_cast<double>(n_ + 1) / static_cast<double>(n_ + 1 - static_cast<std::size_t>(k_));
      Tnp_ += static_cast<std::int64_t>(std::max(1.0, std::ceil(next - Tn_)));
      Tn_ = next;
      ++n_;
    }
    const bool progressive = Tnp_ >= t_ && n_ > static_cast<std::size_t>(k_);
    const std::size_t pool = progressive ? n_ - 1 : n_;
    const std::size_t random = progressive ? K - 1 : K;
    for (std::size_t i = 0; i < random; ++i) {
      bool repeat;
      do {
        rows[i] = static_cast<Eigen::Index>(rng_() % pool);
        repeat = false;
        for (std::size_t j = 0; j < i; ++j) repeat = repeat || rows[j] == rows[i];
      } while (repeat);
    }
    if (progressive) rows[K - 1] = static_cast<Eigen::Index>(n_ - 1);
  }

 private:
  std::size_t N_;
  int k_;
  std::mt19937_64 rng_;
  double Tn_ = 1.0;
  std::int64_t Tnp_ = 1, t_ = 0;
  std::size_t n_ = 0;
};

/// PROSAC's stopping rule over inlier flags f (rows in quality order): the fewest
/// iterations_needed(I_n, n, k, ...) over the prefixes n whose inlier count I_n passes
/// the non-randomness test I_n >= k + (n - k) beta + 1.645 sqrt((n - k) beta (1 - beta))
/// (a one-sided 95 % normal bound on the inliers that a wrong model would collect if
/// each outlier agreed with it with probability beta = kProsacOutlierConsistency);
/// max_iterations when no prefix passes.  The last prefix (n = N) is the plain rule.
inline constexpr double kProsacOutlierConsistency = 0.05;
inline int prosac_iterations_needed(const std::vector<std::uint8_t>& flags, int k, double confidence,
                                    int max_iterations) {
  const double beta = kProsacOutlierConsistency;
  int best = max_iterations, inliers = 0;
  for (std::size_t n = 1; n <= flags.size(); ++n) {
    inliers += flags[n - 1] ? 1 : 0;
    if (n <= static_cast<std::size_t>(k)) continue;
    const double rest = static_cast<double>(n) - k;
    if (inliers < k + rest * beta + 1.645 * std::sqrt(rest * beta * (1 - beta))) continue;
    best = std::min(best, iterations_needed(inliers, n, k, confidence, max_iterations));
  }
  return best;
}

namespace detail {
template <class S, class = void>
struct is_ordered : std::false_type {};
template <class S>
struct is_ordered<S, std::enable_if_t<S::kOrdered>> : std::true_type {};
template <class E, class = void>
struct has_inlier_flags : std::false_type {};
template <class E>
struct has_inlier_flags<E, std::void_t<decltype(std::declval<const E&>().inlier_flags(
                               std::declval<const typename E::Model&>(),
                               std::declval<std::vector<std::uint8_t>&>()))>> : std::true_type {};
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
/// min_iterations) or max_iterations (with an ordered sampler and an estimator that
/// gives inlier flags, the smaller of iterations_needed and prosac_iterations_needed); every model whose cost beats the best is locally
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
  std::vector<std::uint8_t> flags;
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
      if constexpr (detail::is_ordered<S>::value && detail::has_inlier_flags<E>::value) {
        estimator.inlier_flags(m, flags);
        needed = std::min(needed, prosac_iterations_needed(flags, K, options.confidence, options.max_iterations));
      }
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
