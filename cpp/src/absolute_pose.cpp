#include "sasse/absolute_pose.hpp"

#include <Eigen/Dense>
#include <Eigen/Geometry>

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <random>
#include <stdexcept>
#include <string>

namespace sasse {

Pose to_pose(const CameraPose& cam) {
  const Eigen::Matrix3d R_wc = cam.R.transpose();
  Eigen::Quaterniond q(R_wc);
  q.normalize();
  if (q.w() < 0) q.coeffs() *= -1.0;
  Pose p;
  p << q.w(), q.x(), q.y(), q.z(), -R_wc * cam.t;
  return p;
}

CameraPose from_pose(const Pose& pose) {
  Eigen::Quaterniond q(pose(0), pose(1), pose(2), pose(3));
  q.normalize();
  CameraPose cam;
  cam.R = q.toRotationMatrix().transpose();
  cam.t = -cam.R * pose.tail<3>();
  return cam;
}

namespace {

// Adjugate of a 3x3 matrix (rows = cross products of the other two columns), defined
// for singular matrices too: adj(A) A = det(A) I.
Eigen::Matrix3d adjugate(const Eigen::Matrix3d& A) {
  Eigen::Matrix3d adj;
  adj.row(0) = A.col(1).cross(A.col(2)).transpose();
  adj.row(1) = A.col(2).cross(A.col(0)).transpose();
  adj.row(2) = A.col(0).cross(A.col(1)).transpose();
  return adj;
}

// Real roots of c3 x^3 + c2 x^2 + c1 x + c0 (a quadratic or linear when leading terms vanish),
// polished by Newton steps on the original polynomial.
int real_roots_cubic(double c3, double c2, double c1, double c0, std::array<double, 3>& r) {
  const double scale = std::max({std::abs(c3), std::abs(c2), std::abs(c1), std::abs(c0)});
  if (!(scale > 0) || !std::isfinite(scale)) return 0;
  int n = 0;
  if (std::abs(c3) < 1e-12 * scale) {
    if (std::abs(c2) < 1e-12 * scale) {
      if (std::abs(c1) < 1e-12 * scale) return 0;
      r[0] = -c0 / c1;
      return 1;
    }
    const double disc = c1 * c1 - 4 * c2 * c0;
    if (disc < 0) return 0;
    const double s = std::sqrt(disc);
    const double qq = -0.5 * (c1 + (c1 >= 0 ? s : -s));  // stable quadratic formula
    r[n++] = qq / c2;
    if (qq != 0) r[n++] = c0 / qq;
    return n;
  }
  const double a = c2 / c3, b = c1 / c3, c = c0 / c3;
  // Depressed cubic x = y - a/3: y^3 + p y + q = 0.
  const double p = b - a * a / 3.0;
  const double q = 2.0 * a * a * a / 27.0 - a * b / 3.0 + c;
  const double disc = q * q / 4.0 + p * p * p / 27.0;
  if (disc > 0) {
    const double s = std::sqrt(disc);
    r[n++] = std::cbrt(-q / 2.0 + s) + std::cbrt(-q / 2.0 - s) - a / 3.0;
  } else {
    const double m = 2.0 * std::sqrt(std::max(-p / 3.0, 0.0));
    const double arg = m > 0 ? std::clamp(3.0 * q / (p * m), -1.0, 1.0) : 0.0;
    const double th = std::acos(arg) / 3.0;
    for (int k = 0; k < 3; ++k) r[n++] = m * std::cos(th - 2.0 * M_PI * k / 3.0) - a / 3.0;
  }
  for (int k = 0; k < n; ++k) {
    for (int it = 0; it < 3; ++it) {
      const double x = r[k];
      const double f = ((x + a) * x + b) * x + c;
      const double df = (3 * x + 2 * a) * x + b;
      if (df == 0) break;
      r[k] = x - f / df;
    }
  }
  return n;
}

// Newton steps on the three distance equations Lambda^T M_k Lambda = a_k.
void refine_depths(Eigen::Vector3d& L, const std::array<Eigen::Matrix3d, 3>& M,
                   const Eigen::Vector3d& a) {
  for (int it = 0; it < 5; ++it) {
    Eigen::Vector3d F;
    Eigen::Matrix3d J;
    for (int k = 0; k < 3; ++k) {
      const Eigen::Vector3d ML = M[k] * L;
      F(k) = L.dot(ML) - a(k);
      J.row(k) = 2.0 * ML.transpose();
    }
    if (F.cwiseAbs().maxCoeff() < 1e-15 * a.maxCoeff()) return;
    const Eigen::Vector3d step = J.partialPivLu().solve(F);
    if (!step.allFinite()) return;
    L -= step;
  }
}

}  // namespace

std::vector<CameraPose> p3p(const Eigen::Matrix3d& bearings, const Eigen::Matrix3d& points) {
  std::vector<CameraPose> out;
  if (!bearings.allFinite() || !points.allFinite()) return out;
  Eigen::Matrix3d y;
  for (int k = 0; k < 3; ++k) {
    const double nrm = bearings.col(k).norm();
    if (!(nrm > 0)) return out;
    y.col(k) = bearings.col(k) / nrm;
  }
  const Eigen::Vector3d& x1 = points.col(0);
  const Eigen::Vector3d& x2 = points.col(1);
  const Eigen::Vector3d& x3 = points.col(2);
  // |lambda_i y_i - lambda_j y_j|^2 = a_ij  <=>  Lambda^T M_ij Lambda = a_ij.
  const Eigen::Vector3d a((x1 - x2).squaredNorm(), (x1 - x3).squaredNorm(),
                          (x2 - x3).squaredNorm());
  const double b12 = -y.col(0).dot(y.col(1));
  const double b13 = -y.col(0).dot(y.col(2));
  const double b23 = -y.col(1).dot(y.col(2));
  std::array<Eigen::Matrix3d, 3> M;
  M[0] << 1, b12, 0, b12, 1, 0, 0, 0, 0;
  M[1] << 1, 0, b13, 0, 0, 0, b13, 0, 1;
  M[2] << 0, 0, 0, 0, 1, b23, 0, b23, 1;
  if (!(a.minCoeff() > 1e-12 * a.maxCoeff())) return out;  // repeated points
  // Two homogeneous quadrics Lambda^T D Lambda = 0 (the a_ij eliminated).
  const Eigen::Matrix3d D1 = M[0] * a(2) - M[2] * a(0);
  const Eigen::Matrix3d D2 = M[1] * a(2) - M[2] * a(1);
  // gamma with det(D1 + gamma D2) = 0 (the cubic of Lambda Twist, Sec. 3.2).
  const double c3 = D2.determinant();
  const double c2 = (D1 * adjugate(D2)).trace();
  const double c1 = (adjugate(D1) * D2).trace();
  const double c0 = D1.determinant();
  std::array<double, 3> roots{};
  const int nroots = real_roots_cubic(c3, c2, c1, c0, roots);

  const Eigen::Vector3d dX1 = x1 - x2, dX2 = x1 - x3;
  Eigen::Matrix3d X;
  X << dX1, dX2, dX1.cross(dX2);
  const double detX = X.determinant();
  if (!(std::abs(detX) > 1e-12 * std::pow(a.maxCoeff(), 1.5))) return out;  // collinear
  const Eigen::Matrix3d Xinv = X.inverse();

  for (int ri = 0; ri < nroots; ++ri) {
    const double gamma = roots[ri];
    const Eigen::Matrix3d D0 = D1 + gamma * D2;
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es;
    es.computeDirect(D0);
    // Order the eigenvalues by magnitude: the smallest is the (numerical) null space.
    std::array<int, 3> idx{0, 1, 2};
    const Eigen::Vector3d ev = es.eigenvalues();
    std::sort(idx.begin(), idx.end(),
              [&](int i, int j) { return std::abs(ev(i)) > std::abs(ev(j)); });
    double sp = ev(idx[0]), sn = ev(idx[1]);
    Eigen::Vector3d ep = es.eigenvectors().col(idx[0]), en = es.eigenvectors().col(idx[1]);
    if (sp < 0) {
      std::swap(sp, sn);
      std::swap(ep, en);
    }
    if (!(sp > 0 && sn < 0)) continue;  // not a pair of real planes: try the next root
    // D0 = sp ep ep^T + sn en en^T: Lambda^T D0 Lambda = 0 on the planes
    // (sqrt(sp) ep -+ sqrt(-sn) en) . Lambda = 0, which hold every solution.
    const Eigen::Matrix3d& Q = std::abs(gamma) > 1.0 ? D1 : D2;  // better conditioned on the plane
    for (int sign = -1; sign <= 1; sign += 2) {
      const Eigen::Vector3d nrm = std::sqrt(sp) * ep + sign * std::sqrt(-sn) * en;
      int kk;
      nrm.cwiseAbs().maxCoeff(&kk);
      const int ii = (kk + 1) % 3, jj = (kk + 2) % 3;
      // Lambda = l_i u + l_j v on the plane (l_k eliminated).
      Eigen::Vector3d u = Eigen::Vector3d::Zero(), v = Eigen::Vector3d::Zero();
      u(ii) = 1.0;
      u(kk) = -nrm(ii) / nrm(kk);
      v(jj) = 1.0;
      v(kk) = -nrm(jj) / nrm(kk);
      const double A = u.dot(Q * u), B = u.dot(Q * v), C = v.dot(Q * v);
      // A tau^2 + 2 B tau + C = 0, tau = l_i / l_j.
      std::array<double, 2> taus{};
      int ntau = 0;
      if (std::abs(A) < 1e-14 * (std::abs(B) + std::abs(C))) {
        if (B != 0) taus[ntau++] = -C / (2 * B);
      } else {
        const double disc = B * B - A * C;
        if (disc < 0) continue;
        const double s = std::sqrt(disc);
        const double qq = -(B + (B >= 0 ? s : -s));
        taus[ntau++] = qq / A;
        if (qq != 0) taus[ntau++] = C / qq;
      }
      for (int ti = 0; ti < ntau; ++ti) {
        const Eigen::Vector3d dir = taus[ti] * u + v;
        double qsum = 0;
        for (int k = 0; k < 3; ++k) qsum += dir.dot(M[k] * dir);
        if (!(qsum > 0)) continue;
        Eigen::Vector3d L = dir * std::sqrt(a.sum() / qsum);
        if (L.sum() < 0) L = -L;
        if (!(L.minCoeff() > 0)) continue;
        refine_depths(L, M, a);
        if (!(L.minCoeff() > 0) || !L.allFinite()) continue;
        // Reject spurious roots: all three distance equations must hold.
        double worst = 0;
        for (int k = 0; k < 3; ++k) worst = std::max(worst, std::abs(L.dot(M[k] * L) - a(k)));
        if (worst > 1e-6 * a.maxCoeff()) continue;
        const Eigen::Vector3d p1 = L(0) * y.col(0), p2 = L(1) * y.col(1), p3 = L(2) * y.col(2);
        const Eigen::Vector3d dY1 = p1 - p2, dY2 = p1 - p3;
        Eigen::Matrix3d Y;
        Y << dY1, dY2, dY1.cross(dY2);
        CameraPose cam;
        // R maps the world triad (x1-x2, x1-x3, cross) onto the camera one.
        const Eigen::JacobiSVD<Eigen::Matrix3d> svd(Y * Xinv,
                                                    Eigen::ComputeFullU | Eigen::ComputeFullV);
        cam.R = svd.matrixU() * svd.matrixV().transpose();
        if (cam.R.determinant() < 0) continue;
        cam.t = p1 - cam.R * x1;
        bool dup = false;
        for (const CameraPose& o : out)
          if ((o.R - cam.R).norm() < 1e-9 && (o.t - cam.t).norm() < 1e-9 * (1 + o.t.norm()))
            dup = true;
        if (!dup) out.push_back(cam);
      }
    }
    break;  // one degenerate D0 gives all solutions
  }
  return out;
}

namespace {

void check_inputs(const Eigen::Ref<const RowMatrixX2d>& keypoints,
                  const Eigen::Ref<const RowMatrixX3d>& points, const CameraIntrinsics& K) {
  if (keypoints.rows() != points.rows())
    throw std::invalid_argument("keypoints (n, 2) and points (n, 3) must have the same n, got " +
                                std::to_string(keypoints.rows()) + " and " +
                                std::to_string(points.rows()));
  if (!keypoints.allFinite()) throw std::invalid_argument("keypoints must be finite");
  if (!points.allFinite()) throw std::invalid_argument("points must be finite");
  if (!(K.fx > 0 && K.fy > 0 && std::isfinite(K.fx) && std::isfinite(K.fy) &&
        std::isfinite(K.cx) && std::isfinite(K.cy)))
    throw std::invalid_argument("intrinsics must be finite with fx, fy > 0, got fx=" +
                                std::to_string(K.fx) + " fy=" + std::to_string(K.fy));
}

// Squared reprojection error (pixels^2); +inf behind the camera.
inline double sq_error(const CameraPose& cam, const CameraIntrinsics& K, const double* u,
                       const double* X) {
  const Eigen::Vector3d P = cam.R * Eigen::Map<const Eigen::Vector3d>(X) + cam.t;
  if (!(P(2) > 0)) return std::numeric_limits<double>::infinity();
  const double ex = K.fx * P(0) / P(2) + K.cx - u[0];
  const double ey = K.fy * P(1) / P(2) + K.cy - u[1];
  return ex * ex + ey * ey;
}

struct Score {
  double msac = std::numeric_limits<double>::infinity();
  int inliers = 0;
};

Score score_of(const CameraPose& cam, const CameraIntrinsics& K, const RowMatrixX2d& u,
               const RowMatrixX3d& X, double thr2) {
  Score s;
  s.msac = 0;
  for (Eigen::Index i = 0; i < u.rows(); ++i) {
    const double e2 = sq_error(cam, K, u.row(i).data(), X.row(i).data());
    if (e2 < thr2) {
      s.msac += e2;
      ++s.inliers;
    } else {
      s.msac += thr2;
    }
  }
  return s;
}

void inlier_rows(const CameraPose& cam, const CameraIntrinsics& K, const RowMatrixX2d& u,
                 const RowMatrixX3d& X, double thr2, RowMatrixX2d& ui, RowMatrixX3d& Xi) {
  std::vector<Eigen::Index> rows;
  for (Eigen::Index i = 0; i < u.rows(); ++i)
    if (sq_error(cam, K, u.row(i).data(), X.row(i).data()) < thr2) rows.push_back(i);
  ui.resize(static_cast<Eigen::Index>(rows.size()), 2);
  Xi.resize(static_cast<Eigen::Index>(rows.size()), 3);
  for (std::size_t k = 0; k < rows.size(); ++k) {
    ui.row(static_cast<Eigen::Index>(k)) = u.row(rows[k]);
    Xi.row(static_cast<Eigen::Index>(k)) = X.row(rows[k]);
  }
}

Eigen::Matrix3d skew(const Eigen::Vector3d& w) {
  Eigen::Matrix3d S;
  S << 0, -w(2), w(1), w(2), 0, -w(0), -w(1), w(0), 0;
  return S;
}

double total_cost(const CameraPose& cam, const CameraIntrinsics& K, const RowMatrixX2d& u,
                  const RowMatrixX3d& X) {
  double c = 0;
  for (Eigen::Index i = 0; i < u.rows(); ++i) c += sq_error(cam, K, u.row(i).data(), X.row(i).data());
  return c;
}

CameraPose lm(const RowMatrixX2d& u, const RowMatrixX3d& X, const CameraIntrinsics& K,
              CameraPose cam, int iterations, double* cost_out) {
  double cost = total_cost(cam, K, u, X);
  double mu = 1e-3;
  for (int it = 0; it < iterations && std::isfinite(cost); ++it) {
    Eigen::Matrix<double, 6, 6> H = Eigen::Matrix<double, 6, 6>::Zero();
    Eigen::Matrix<double, 6, 1> g = Eigen::Matrix<double, 6, 1>::Zero();
    for (Eigen::Index i = 0; i < u.rows(); ++i) {
      const Eigen::Vector3d RX = cam.R * X.row(i).transpose();
      const Eigen::Vector3d P = RX + cam.t;
      const double iz = 1.0 / P(2);
      const Eigen::Vector2d r(K.fx * P(0) * iz + K.cx - u(i, 0), K.fy * P(1) * iz + K.cy - u(i, 1));
      Eigen::Matrix<double, 2, 3> dpi;
      dpi << K.fx * iz, 0, -K.fx * P(0) * iz * iz, 0, K.fy * iz, -K.fy * P(1) * iz * iz;
      // P(w, dt) = exp([w]x) R X + t + dt:  dP/dw = -[R X]x, dP/dt = I.
      Eigen::Matrix<double, 2, 6> J;
      J.leftCols<3>() = -dpi * skew(RX);
      J.rightCols<3>() = dpi;
      H.noalias() += J.transpose() * J;
      g.noalias() += J.transpose() * r;
    }
    bool improved = false;
    for (int tries = 0; tries < 10 && !improved; ++tries) {
      Eigen::Matrix<double, 6, 6> Hd = H;
      Hd.diagonal() += mu * (H.diagonal().array() + 1e-9).matrix();
      const Eigen::Matrix<double, 6, 1> step = -Hd.ldlt().solve(g);
      if (!step.allFinite()) break;
      CameraPose next;
      const Eigen::Vector3d w = step.head<3>();
      const double th = w.norm();
      const Eigen::Matrix3d dR =
          th > 0 ? Eigen::AngleAxisd(th, w / th).toRotationMatrix() : Eigen::Matrix3d::Identity();
      next.R = dR * cam.R;
      next.t = cam.t + step.tail<3>();
      const double nc = total_cost(next, K, u, X);
      if (nc < cost) {
        const double rel = (cost - nc) / std::max(cost, 1e-300);
        cam = next;
        cost = nc;
        mu = std::max(mu * 0.3, 1e-9);
        improved = true;
        if (rel < 1e-12 || step.norm() < 1e-12) it = iterations;
      } else {
        mu *= 10;
      }
    }
    if (!improved) break;
  }
  if (cost_out) *cost_out = cost;
  return cam;
}

}  // namespace

CameraPose refine_absolute_pose(const Eigen::Ref<const RowMatrixX2d>& keypoints,
                                const Eigen::Ref<const RowMatrixX3d>& points,
                                const CameraIntrinsics& K, const CameraPose& initial,
                                int iterations, double* cost) {
  check_inputs(keypoints, points, K);
  if (iterations < 0)
    throw std::invalid_argument("iterations must be >= 0, got " + std::to_string(iterations));
  if (!initial.R.allFinite() || !initial.t.allFinite())
    throw std::invalid_argument("initial pose must be finite");
  return lm(keypoints, points, K, initial, iterations, cost);
}

RansacResult estimate_absolute_pose(const Eigen::Ref<const RowMatrixX2d>& keypoints,
                                    const Eigen::Ref<const RowMatrixX3d>& points,
                                    const CameraIntrinsics& K, const RansacOptions& opt) {
  check_inputs(keypoints, points, K);
  if (!(opt.max_reprojection_error > 0) || !std::isfinite(opt.max_reprojection_error))
    throw std::invalid_argument("max_reprojection_error must be a finite value > 0 (pixels), got " +
                                std::to_string(opt.max_reprojection_error));
  if (opt.min_iterations < 0 || opt.max_iterations < 1 || opt.min_iterations > opt.max_iterations)
    throw std::invalid_argument("need 0 <= min_iterations <= max_iterations, max_iterations >= 1; got " +
                                std::to_string(opt.min_iterations) + ", " +
                                std::to_string(opt.max_iterations));
  if (!(opt.confidence > 0 && opt.confidence < 1))
    throw std::invalid_argument("confidence must be in (0, 1), got " + std::to_string(opt.confidence));
  if (opt.refine_iterations < 0)
    throw std::invalid_argument("refine_iterations must be >= 0, got " +
                                std::to_string(opt.refine_iterations));
  const Eigen::Index n = keypoints.rows();
  RansacResult res;
  res.inliers.assign(static_cast<std::size_t>(n), 0);
  if (n < 4) return res;
  const RowMatrixX2d u = keypoints;
  const RowMatrixX3d X = points;
  RowMatrixX3d bear(n, 3);
  for (Eigen::Index i = 0; i < n; ++i)
    bear.row(i) = Eigen::Vector3d((u(i, 0) - K.cx) / K.fx, (u(i, 1) - K.cy) / K.fy, 1.0)
                      .normalized()
                      .transpose();
  const double thr2 = opt.max_reprojection_error * opt.max_reprojection_error;
  std::mt19937_64 rng(opt.seed);
  std::uniform_int_distribution<Eigen::Index> pick(0, n - 1);

  Score best;
  CameraPose best_cam;
  int needed = opt.max_iterations;
  int it = 0;
  RowMatrixX2d ui;
  RowMatrixX3d Xi;
  for (; it < std::max(needed, opt.min_iterations) && it < opt.max_iterations; ++it) {
    Eigen::Index s[3];
    s[0] = pick(rng);
    do s[1] = pick(rng); while (s[1] == s[0]);
    do s[2] = pick(rng); while (s[2] == s[0] || s[2] == s[1]);
    Eigen::Matrix3d B, P;
    for (int k = 0; k < 3; ++k) {
      B.col(k) = bear.row(s[k]).transpose();
      P.col(k) = X.row(s[k]).transpose();
    }
    for (const CameraPose& cam : p3p(B, P)) {
      Score sc = score_of(cam, K, u, X, thr2);
      if (!(sc.msac < best.msac)) continue;
      CameraPose c = cam;
      if (opt.local_optimization && sc.inliers >= 6) {
        // LO: re-fit on the inliers while the MSAC cost improves.
        for (int lo = 0; lo < 4; ++lo) {
          inlier_rows(c, K, u, X, thr2, ui, Xi);
          const CameraPose r = lm(ui, Xi, K, c, 5, nullptr);
          const Score s2 = score_of(r, K, u, X, thr2);
          if (!(s2.msac < sc.msac)) break;
          c = r;
          sc = s2;
        }
      }
      best = sc;
      best_cam = c;
      const double w = static_cast<double>(best.inliers) / static_cast<double>(n);
      const double pfail = 1.0 - w * w * w;
      if (pfail <= 0) {
        needed = 0;
      } else if (pfail < 1) {
        const double k = std::log(1.0 - opt.confidence) / std::log(pfail);
        needed = k < opt.max_iterations ? static_cast<int>(std::ceil(k)) : opt.max_iterations;
      }
    }
  }
  res.iterations = it;
  if (best.inliers < 4) return res;
  CameraPose cam = best_cam;
  if (opt.refine_iterations > 0) {
    for (int pass = 0; pass < 3; ++pass) {
      inlier_rows(cam, K, u, X, thr2, ui, Xi);
      if (ui.rows() < 4) break;
      const CameraPose r = lm(ui, Xi, K, cam, opt.refine_iterations, nullptr);
      const Score sr = score_of(r, K, u, X, thr2);
      if (sr.inliers < best.inliers) break;
      const bool same = sr.inliers == best.inliers;
      cam = r;
      best = sr;
      if (same) break;
    }
  }
  res.success = true;
  res.pose = cam;
  double se = 0;
  for (Eigen::Index i = 0; i < n; ++i) {
    const double e2 = sq_error(cam, K, u.row(i).data(), X.row(i).data());
    if (e2 < thr2) {
      res.inliers[static_cast<std::size_t>(i)] = 1;
      ++res.num_inliers;
      se += e2;
    }
  }
  res.rms_error = res.num_inliers ? std::sqrt(se / res.num_inliers) : 0.0;
  res.success = res.num_inliers >= 4;
  return res;
}

}  // namespace sasse
