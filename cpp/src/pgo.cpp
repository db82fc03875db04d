#include "sasse/pgo.hpp"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <Eigen/SparseCholesky>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numeric>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

namespace sasse {
namespace {

using Eigen::Index;
using Eigen::Matrix3d;
using Eigen::MatrixXd;
using Eigen::Vector3d;

// Pivots below this fraction of the largest diagonal entry of the normal matrix mean
// the system is singular up to rounding (an unconstrained direction).
constexpr double kSingularTol = 1e-12;
// The scale is unobservable when its Schur complement is below this fraction of
// sum_e m^T W m (the scale's own curvature): other unknowns can absorb it.
constexpr double kScaleTol = 1e-10;
// automatic solver: dense Cholesky up to this many frames for non-chain graphs.
constexpr Index kDenseMaxFrames = 32;

[[noreturn]] void fail(const std::string& msg) { throw std::invalid_argument(msg); }

std::string shape(Index r, Index c) {
  return "(" + std::to_string(r) + ", " + std::to_string(c) + ")";
}

std::string num(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.3g", v);
  return buf;
}

// Names an input in error messages ("R[3]"); the string is built only on failure.
struct Name {
  const char* base;
  Index index = -1;
  std::string str() const {
    return index < 0 ? std::string(base) : std::string(base) + "[" + std::to_string(index) + "]";
  }
};

void check_rotation(const Matrix3d& R, const Name& what) {
  if (!R.allFinite()) fail(what.str() + " must be finite (found NaN or Inf)");
  const double err = (R.transpose() * R - Matrix3d::Identity()).cwiseAbs().maxCoeff();
  const double det = R.determinant();
  if (err > kPgoRotationTol || std::abs(det - 1.0) > kPgoRotationTol)
    fail(what.str() + " is not a rotation: max |R^T R - I| = " + num(err) + ", det = " + num(det) +
         " (tolerance " + num(kPgoRotationTol) + ")");
}

// A validated symmetric PSD 3x3 information matrix.
Matrix3d information(const Matrix3d& W, const Name& what) {
  if (!W.allFinite()) fail(what.str() + " must be finite (found NaN or Inf)");
  const double scale = W.cwiseAbs().maxCoeff();
  if ((W - W.transpose()).cwiseAbs().maxCoeff() > 1e-9 * scale)
    fail(what.str() + " must be a symmetric 3x3 information matrix");
  if (scale > 0.0) {
    Eigen::SelfAdjointEigenSolver<Matrix3d> es;
    es.computeDirect(W, Eigen::EigenvaluesOnly);
    if (es.eigenvalues()(0) < -1e-9 * scale)
      fail(what.str() + " must be positive semidefinite, got smallest eigenvalue " +
           num(es.eigenvalues()(0)));
  }
  return 0.5 * (W + W.transpose());
}

void check_weight_shape(const Eigen::Ref<const WeightMatrix>& w, Index n, const char* name,
                        const char* count) {
  if (w.rows() == 0 && w.cols() <= 1) return;
  if (w.rows() != n || (w.cols() != 1 && w.cols() != 9))
    fail(std::string(name) + " must have shape (" + count + ",) or (" + count + ", 3, 3) " +
         "with " + count + " = " + std::to_string(n) + ", or be empty for unit weights; got " +
         shape(w.rows(), w.cols()));
}

Matrix3d weight_at(const Eigen::Ref<const WeightMatrix>& w, Index k, const char* name) {
  const Name what{name, k};
  if (w.rows() == 0) return Matrix3d::Identity();
  if (w.cols() == 1) {
    const double v = w(k, 0);
    if (!std::isfinite(v) || v < 0.0) fail(what.str() + " must be a finite weight >= 0, got " + num(v));
    return v * Matrix3d::Identity();
  }
  return information(Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(w.data() + k * w.outerStride()),
                     what);
}

// Every connected component of the graph of nonzero-information edges must hold a
// frame with nonzero prior information, else its position is free.
void check_constrained(int T, const std::vector<std::pair<int, int>>& links,
                       const std::vector<char>& has_prior) {
  std::vector<int> parent(T);
  std::iota(parent.begin(), parent.end(), 0);
  auto find = [&](int a) {
    while (parent[a] != a) a = parent[a] = parent[parent[a]];
    return a;
  };
  for (const auto& [i, j] : links) parent[find(i)] = find(j);
  std::vector<char> anchored(T, 0);
  for (int k = 0; k < T; ++k)
    if (has_prior[k]) anchored[find(k)] = 1;
  for (int k = 0; k < T; ++k)
    if (!anchored[find(k)])
      fail("frame " + std::to_string(k) + " of " + std::to_string(T) +
           " is unconstrained: it has no prior (nonzero prior weight) and no path of "
           "nonzero-weight edges to a frame that has one");
}

[[noreturn]] void fail_singular() {
  fail("the normal equations are singular: the information matrices leave a direction "
       "of some camera centre unconstrained (rank-deficient 3x3 weights?)");
}

// Block-tridiagonal Cholesky: A has diagonal blocks D[k] and A_{k,k+1} = B[k].
// Overwrites rhs (3T x m) with A^{-1} rhs.  Block Thomas recursion
//   S_0 = D_0,  G_k = S_{k-1}^{-1} B_{k-1},  S_k = D_k - B_{k-1}^T G_k.
void chain_solve(const std::vector<Matrix3d>& D, const std::vector<Matrix3d>& B,
                 Eigen::Ref<MatrixXd> rhs, double tol) {
  const Index T = static_cast<Index>(D.size());
  std::vector<Eigen::LLT<Matrix3d>> S(T);
  std::vector<Matrix3d> G(T);
  auto factor = [&](Index k, const Matrix3d& Sk) {
    S[k].compute(Sk);
    if (S[k].info() != Eigen::Success ||
        S[k].matrixLLT().diagonal().array().square().minCoeff() <= tol)
      fail_singular();
  };
  factor(0, D[0]);
  for (Index k = 1; k < T; ++k) {
    G[k] = S[k - 1].solve(B[k - 1]);
    factor(k, D[k] - B[k - 1].transpose() * G[k]);
  }
  // Fixed-size 3-vector segments per column: no dynamic-size products or temporaries.
  for (Index c = 0; c < rhs.cols(); ++c) {
    auto x = rhs.col(c);
    for (Index k = 1; k < T; ++k)
      x.segment<3>(3 * k) -= G[k].transpose() * Vector3d(x.segment<3>(3 * (k - 1)));
    x.segment<3>(3 * (T - 1)) = S[T - 1].solve(Vector3d(x.segment<3>(3 * (T - 1))));
    for (Index k = T - 2; k >= 0; --k)
      x.segment<3>(3 * k) = S[k].solve(Vector3d(x.segment<3>(3 * k))) -
                            G[k + 1] * Vector3d(x.segment<3>(3 * (k + 1)));
  }
}

struct EdgeTerm {
  int i, j;
  Matrix3d W;
  Vector3d Wm;    // W R_i t_ij
  int group = 0;  // scale group
};

void dense_solve(const std::vector<Matrix3d>& D, const std::vector<EdgeTerm>& edges,
                 Eigen::Ref<MatrixXd> rhs, double tol) {
  const Index n = 3 * static_cast<Index>(D.size());
  MatrixXd A = MatrixXd::Zero(n, n);
  for (Index k = 0; k < static_cast<Index>(D.size()); ++k) A.block<3, 3>(3 * k, 3 * k) = D[k];
  for (const EdgeTerm& e : edges) {
    A.block<3, 3>(3 * e.i, 3 * e.j) -= e.W;
    A.block<3, 3>(3 * e.j, 3 * e.i) -= e.W;
  }
  Eigen::LLT<MatrixXd> llt(A);
  if (llt.info() != Eigen::Success ||
      llt.matrixLLT().diagonal().array().square().minCoeff() <= tol)
    fail_singular();
  rhs = llt.solve(rhs);
}

// With G > 0 scale groups the unknowns are [t; s_0..s_{G-1}] and the matrix is bordered
// by H_{t, s_g} = -u_g, H_{s_g s_g} = c_g (the normal matrix of the joint problem).
void sparse_solve(const std::vector<Matrix3d>& D, const std::vector<EdgeTerm>& edges,
                  Eigen::Ref<MatrixXd> rhs, double tol, const std::vector<double>& c_group = {}) {
  const Index n3 = 3 * static_cast<Index>(D.size());
  const Index n = n3 + static_cast<Index>(c_group.size());
  std::vector<Eigen::Triplet<double>> trip;
  trip.reserve(9 * (D.size() + 2 * edges.size()) + (c_group.empty() ? 0 : 12 * edges.size()));
  auto block = [&](Index r, Index c, const Matrix3d& M) {
    for (int a = 0; a < 3; ++a)
      for (int b = 0; b < 3; ++b)
        if (M(a, b) != 0.0) trip.emplace_back(3 * r + a, 3 * c + b, M(a, b));
  };
  for (Index k = 0; k < static_cast<Index>(D.size()); ++k) block(k, k, D[k]);
  for (const EdgeTerm& e : edges) {
    block(e.i, e.j, -e.W);
    block(e.j, e.i, -e.W);
    if (c_group.empty()) continue;
    const Index col = n3 + e.group;
    for (int a = 0; a < 3; ++a) {
      for (const auto& [frame, v] : {std::pair<int, double>{e.j, -e.Wm(a)}, {e.i, e.Wm(a)}}) {
        trip.emplace_back(3 * frame + a, col, v);
        trip.emplace_back(col, 3 * frame + a, v);
      }
    }
  }
  for (std::size_t g = 0; g < c_group.size(); ++g)
    trip.emplace_back(n3 + static_cast<Index>(g), n3 + static_cast<Index>(g), c_group[g]);
  Eigen::SparseMatrix<double> A(n, n);
  A.setFromTriplets(trip.begin(), trip.end());
  Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> ldlt(A);
  if (ldlt.info() != Eigen::Success || ldlt.vectorD().minCoeff() <= tol) {
    if (!c_group.empty()) {
      // Which part is singular does not show in the pivots (they depend on the
      // ordering): if the translation block alone is regular, a scale is undetermined.
      MatrixXd probe = MatrixXd::Zero(n3, 1);
      sparse_solve(D, edges, probe, tol);
      fail("a scale of scale_groups is not observable: some group's edges can be matched "
           "by moving frames without a prior instead of scaling");
    }
    fail_singular();
  }
  rhs = ldlt.solve(rhs);
}

double max_diag(const std::vector<Matrix3d>& D) {
  double m = 0.0;
  for (const Matrix3d& d : D) m = std::max(m, d.diagonal().maxCoeff());
  return m;
}

}  // namespace

PgoResult refine_translations(const Eigen::Ref<const RowMatrixX9d>& R,
                              const Eigen::Ref<const RowMatrixX3d>& t_hat,
                              const Eigen::Ref<const EdgeMatrix>& edges,
                              const Eigen::Ref<const RowMatrixX3d>& t_rel,
                              const Eigen::Ref<const WeightMatrix>& prior_weights,
                              const Eigen::Ref<const WeightMatrix>& edge_weights,
                              const PgoOptions& options) {
  const Index T = R.rows();
  const Index E = edges.rows();
  if (T < 1) fail("R must hold at least one frame, got 0");
  if (T > (Index{1} << 28)) fail("too many frames: " + std::to_string(T));
  if (t_hat.rows() != T)
    fail("t_hat must have shape (T, 3) with T = " + std::to_string(T) + " (rows of R), got " +
         shape(t_hat.rows(), 3));
  if (t_rel.rows() != E)
    fail("t_rel must have shape (E, 3) with E = " + std::to_string(E) +
         " (rows of edges), got " + shape(t_rel.rows(), 3));
  check_weight_shape(prior_weights, T, "prior_weights", "T");
  check_weight_shape(edge_weights, E, "edge_weights", "E");
  if (!t_hat.allFinite()) fail("t_hat must be finite (found NaN or Inf)");
  if (!t_rel.allFinite()) fail("t_rel must be finite (found NaN or Inf)");

  const int Ti = static_cast<int>(T);
  std::vector<Matrix3d> D(Ti, Matrix3d::Zero());
  std::vector<Matrix3d> Rm(Ti);
  std::vector<char> has_prior(Ti, 0);
  Eigen::VectorXd g(3 * T), u = Eigen::VectorXd::Zero(3 * T);
  for (int k = 0; k < Ti; ++k) {
    Rm[k] = Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(R.row(k).data());
    check_rotation(Rm[k], Name{"R", k});
    const Matrix3d P = weight_at(prior_weights, k, "prior_weights");
    D[k] = P;
    has_prior[k] = !P.isZero(0.0);
    g.segment<3>(3 * k) = P * t_hat.row(k).transpose();
  }

  std::vector<EdgeTerm> terms;
  terms.reserve(E);
  std::vector<std::pair<int, int>> links;
  links.reserve(E);
  const bool grouped = !options.scale_groups.empty();
  int G = options.estimate_scale ? 1 : 0;
  if (grouped) {
    if (!options.estimate_scale) fail("scale_groups needs estimate_scale=True");
    if (static_cast<Index>(options.scale_groups.size()) != E)
      fail("scale_groups must have E = " + std::to_string(E) + " entries (rows of edges), got " +
           std::to_string(options.scale_groups.size()));
    for (std::size_t e = 0; e < options.scale_groups.size(); ++e) {
      // Ids >= E would leave a group without edges; bounding them bounds the allocation.
      if (options.scale_groups[e] < 0 || options.scale_groups[e] >= E)
        fail("scale_groups[" + std::to_string(e) + "] must be in [0, E) = [0, " +
             std::to_string(E) + "), got " + std::to_string(options.scale_groups[e]));
      G = std::max(G, options.scale_groups[e] + 1);
    }
  }
  std::vector<double> c_group(grouped ? G : 0, 0.0);
  bool is_chain = true;
  double c = 0.0;
  for (Index e = 0; e < E; ++e) {
    const std::int64_t i = edges(e, 0), j = edges(e, 1);
    const auto at = [e] { return "edges[" + std::to_string(e) + "]"; };
    if (i < 0 || i >= T || j < 0 || j >= T)
      fail(at() + " = (" + std::to_string(i) + ", " + std::to_string(j) +
           ") must index frames in [0, " + std::to_string(T) + ")");
    if (i == j) fail(at() + " joins frame " + std::to_string(i) + " to itself");
    const Matrix3d W = weight_at(edge_weights, e, "edge_weights");
    if (W.isZero(0.0)) continue;
    const int a = static_cast<int>(i), b = static_cast<int>(j);
    const Vector3d m = Rm[a] * t_rel.row(e).transpose();
    const Vector3d Wm = W * m;
    D[a] += W;
    D[b] += W;
    u.segment<3>(3 * b) += Wm;
    u.segment<3>(3 * a) -= Wm;
    c += m.dot(Wm);
    const int grp = grouped ? options.scale_groups[e] : 0;
    if (grouped) c_group[grp] += m.dot(Wm);
    terms.push_back({a, b, W, Wm, grp});
    links.emplace_back(a, b);
    is_chain = is_chain && std::abs(a - b) == 1;
  }
  check_constrained(Ti, links, has_prior);

  PgoSolver solver = options.solver;
  if (grouped) {
    for (int grp = 0; grp < G; ++grp)
      if (!(c_group[grp] > 0.0))
        fail("scale group " + std::to_string(grp) +
             " has no edge with nonzero weight and nonzero t_rel (groups are 0..G-1)");
    if (solver != PgoSolver::automatic && solver != PgoSolver::sparse)
      fail("scale_groups is solved as one bordered sparse system: solver must be 'auto' or "
           "'sparse'");
    Eigen::VectorXd x = Eigen::VectorXd::Zero(3 * T + G);
    x.head(3 * T) = g;
    sparse_solve(D, terms, x, kSingularTol * max_diag(D), c_group);
    PgoResult out;
    out.solver = PgoSolver::sparse;
    out.scales = x.tail(G);
    out.scale = out.scales(0);
    out.t = Eigen::Map<const RowMatrixX3d>(x.data(), T, 3);
    if (!out.t.allFinite() || !out.scales.allFinite())
      fail("the solution overflowed (inputs too large): result is not finite");
    return out;
  }
  if (solver == PgoSolver::automatic)
    solver = is_chain ? PgoSolver::chain : T <= kDenseMaxFrames ? PgoSolver::dense
                                                                : PgoSolver::sparse;
  if (solver == PgoSolver::chain && !is_chain)
    fail("solver 'chain' needs every edge to join consecutive frames (|i - j| = 1)");

  const int m_rhs = options.estimate_scale ? 2 : 1;
  MatrixXd rhs(3 * T, m_rhs);
  if (options.estimate_scale) {
    if (!(c > 0.0))
      fail("estimate_scale needs at least one edge with nonzero weight and nonzero t_rel");
    rhs.col(0) = g;
    rhs.col(1) = u;
  } else {
    rhs.col(0) = g + u;
  }
  const double tol = kSingularTol * max_diag(D);
  switch (solver) {
    case PgoSolver::chain: {
      std::vector<Matrix3d> B(Ti > 0 ? Ti - 1 : 0, Matrix3d::Zero());
      for (const EdgeTerm& e : terms) B[std::min(e.i, e.j)] -= e.W;
      chain_solve(D, B, rhs, tol);
      break;
    }
    case PgoSolver::dense: dense_solve(D, terms, rhs, tol); break;
    case PgoSolver::sparse: sparse_solve(D, terms, rhs, tol); break;
    default: fail("unknown solver " + std::to_string(static_cast<int>(solver)));
  }

  PgoResult out;
  out.solver = solver;
  if (options.estimate_scale) {
    // [A  -u; -u^T  c] [t; s] = [g; 0]  =>  s = u.A^-1 g / (c - u.A^-1 u), t = A^-1 (g + s u).
    const double schur = c - u.dot(rhs.col(1));
    if (!(schur > kScaleTol * c))
      fail("the scale is not observable: the relative translations can be matched by "
           "moving frames without a prior instead of scaling (Schur complement " +
           num(schur) + " of " + num(c) + ")");
    out.scale = u.dot(rhs.col(0)) / schur;
    out.scales = Eigen::VectorXd::Constant(1, out.scale);
    rhs.col(0) += out.scale * rhs.col(1);
  }
  out.t = Eigen::Map<const RowMatrixX3d>(rhs.col(0).data(), T, 3);
  if (!out.t.allFinite() || !std::isfinite(out.scale))
    fail("the solution overflowed (inputs too large): result is not finite");
  return out;
}

// ---- PoseSmoother -------------------------------------------------------------------

PoseSmoother::PoseSmoother(int window, bool estimate_scale)
    : window_(window), estimate_scale_(estimate_scale) {
  if (window < 1) fail("window must be >= 1 frame, got " + std::to_string(window));
  last_R_.setIdentity();
}

void PoseSmoother::reset() {
  frames_.clear();
  estimate_.resize(0, 3);
  scale_ = 1.0;
}

Vector3d PoseSmoother::push(const Matrix3d& R, const Vector3d& t_hat,
                            const std::optional<Vector3d>& t_rel, const Matrix3d& prior_info,
                            const Matrix3d& edge_info) {
  check_rotation(R, Name{"R"});
  if (!t_hat.allFinite()) fail("t_hat must be finite (found NaN or Inf)");
  Frame f;
  f.t_hat = t_hat;
  f.prior = information(prior_info, Name{"prior_info"});
  if (t_rel) {
    if (frames_.empty())
      fail("t_rel was given but there is no previous frame (first push after "
           "construction or reset()); pass None");
    if (!t_rel->allFinite()) fail("t_rel must be finite (found NaN or Inf)");
    f.edge_info = information(edge_info, Name{"edge_info"});
    f.has_edge = !f.edge_info.isZero(0.0);
    f.m = last_R_ * *t_rel;
  }

  // Candidate window: the last window-1 frames and f; committed only on success.
  const int n_old = std::min<int>(static_cast<int>(frames_.size()), window_ - 1);
  const int n = n_old + 1;
  const int first = static_cast<int>(frames_.size()) - n_old;
  auto frame = [&](int k) -> const Frame& { return k < n_old ? frames_[first + k] : f; };

  std::vector<Matrix3d> D(n), B(n - 1, Matrix3d::Zero());
  std::vector<char> has_prior(n);
  std::vector<std::pair<int, int>> links;
  Eigen::VectorXd g(3 * n), u = Eigen::VectorXd::Zero(3 * n);
  double c = 0.0;
  for (int k = 0; k < n; ++k) {
    const Frame& fk = frame(k);
    D[k] = fk.prior;
    has_prior[k] = !fk.prior.isZero(0.0);
    g.segment<3>(3 * k) = fk.prior * fk.t_hat;
  }
  for (int k = 1; k < n; ++k) {  // the oldest frame's link leaves the window
    const Frame& fk = frame(k);
    if (!fk.has_edge) continue;
    const Vector3d Wm = fk.edge_info * fk.m;
    D[k - 1] += fk.edge_info;
    D[k] += fk.edge_info;
    B[k - 1] -= fk.edge_info;
    u.segment<3>(3 * k) += Wm;
    u.segment<3>(3 * (k - 1)) -= Wm;
    c += fk.m.dot(Wm);
    links.emplace_back(k - 1, k);
  }
  check_constrained(n, links, has_prior);

  MatrixXd rhs(3 * n, estimate_scale_ ? 2 : 1);
  rhs.col(0) = g;
  if (estimate_scale_)
    rhs.col(1) = u;
  else
    rhs.col(0) += u;
  chain_solve(D, B, rhs, kSingularTol * max_diag(D));
  double s = 1.0;
  if (estimate_scale_) {
    s = scale_;
    const double schur = c - u.dot(rhs.col(1));
    if (c > 0.0 && schur > kScaleTol * c) s = u.dot(rhs.col(0)) / schur;
    rhs.col(0) += s * rhs.col(1);
  }
  RowMatrixX3d est = Eigen::Map<const RowMatrixX3d>(rhs.col(0).data(), n, 3);
  if (!est.allFinite() || !std::isfinite(s))
    fail("the solution overflowed (inputs too large): result is not finite");

  frames_.push_back(std::move(f));
  while (static_cast<int>(frames_.size()) > window_) frames_.pop_front();
  frames_.front().has_edge = false;
  last_R_ = R;
  scale_ = s;
  estimate_ = std::move(est);
  return estimate_.row(n - 1).transpose();
}

Pose PoseSmoother::push_pose(const Pose& pose, const std::optional<Vector3d>& t_rel,
                             const Matrix3d& prior_info, const Matrix3d& edge_info) {
  if (!pose.allFinite()) fail("pose must be finite (found NaN or Inf)");
  const double qn = pose.head<4>().norm();
  if (std::abs(qn - 1.0) > 1e-3)
    fail("pose quaternion must have unit norm (within 1e-3), got norm " + num(qn) +
         "; is the order [qw qx qy qz tx ty tz]?");
  const Eigen::Quaterniond q(pose(0) / qn, pose(1) / qn, pose(2) / qn, pose(3) / qn);
  Pose out = pose;
  out.head<4>() /= qn;
  out.tail<3>() = push(q.toRotationMatrix(), pose.tail<3>(), t_rel, prior_info, edge_info);
  return out;
}

}  // namespace sasse
