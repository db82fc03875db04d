#include "sasse/p3p.hpp"

#include <Eigen/Dense>

#include <algorithm>
#include <array>
#include <cmath>

namespace sasse {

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

}  // namespace sasse
