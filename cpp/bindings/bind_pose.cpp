#include <Eigen/Dense>
#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <string>
#include <utility>
#include <vector>

#include "bindings.hpp"
#include "pose_args.hpp"
#include "sasse/absolute_pose.hpp"
#include "sasse/ransac.hpp"

namespace {

using namespace pose_args;

Eigen::Matrix3d mat33(const py::object& h, const std::string& name) {
  DArray a = dense(h, name);
  if (a.ndim() != 2 || a.shape(0) != 3 || a.shape(1) != 3)
    throw py::value_error(name + " must have shape (3, 3), got " + shape_str(a));
  return Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(a.data());
}

Eigen::Vector3d vec3(const py::object& h, const std::string& name) {
  DArray a = dense(h, name);
  if (a.ndim() != 1 || a.shape(0) != 3)
    throw py::value_error(name + " must have shape (3,), got " + shape_str(a));
  return Eigen::Map<const Eigen::Vector3d>(a.data());
}

sasse::CameraPose camera(const py::object& R, const py::object& t) {
  sasse::CameraPose c;
  c.R = mat33(R, "R");
  c.t = vec3(t, "t");
  if (!c.R.allFinite() || !c.t.allFinite()) throw py::value_error("R and t must be finite");
  if ((c.R.transpose() * c.R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff() > 1e-6 ||
      c.R.determinant() < 0)
    throw py::value_error("R must be a rotation matrix (R^T R = I, det R = 1)");
  return c;
}

using MapX2 = Eigen::Map<const sasse::RowMatrixX2d>;
using MapX3 = Eigen::Map<const sasse::RowMatrixX3d>;

py::dict ransac(const py::object& kp_in, const py::object& X_in, const py::object& K_in,
                double threshold, int min_iterations, int max_iterations, double confidence,
                bool local_optimization, int refine_iterations, std::uint64_t seed, bool ordered_sampling) {
  DArray kp = rows_of(kp_in, "keypoints", 2);
  DArray X = rows_of(X_in, "points", 3);
  const sasse::CameraIntrinsics K = intrinsics(K_in);
  sasse::RansacOptions opt;
  opt.max_reprojection_error = threshold;
  opt.min_iterations = min_iterations;
  opt.max_iterations = max_iterations;
  opt.confidence = confidence;
  opt.local_optimization = local_optimization;
  opt.refine_iterations = refine_iterations;
  opt.seed = seed;
  opt.ordered_sampling = ordered_sampling;
  sasse::RansacResult r;
  {
    const MapX2 u(kp.data(), kp.shape(0), 2);
    const MapX3 P(X.data(), X.shape(0), 3);
    py::gil_scoped_release release;
    r = sasse::estimate_absolute_pose(u, P, K, opt);
  }
  py::array_t<bool> inl(static_cast<py::ssize_t>(r.inliers.size()));
  for (std::size_t i = 0; i < r.inliers.size(); ++i) inl.mutable_data()[i] = r.inliers[i] != 0;
  py::dict d;
  d["success"] = r.success;
  d["R"] = Eigen::Matrix3d(r.pose.R);
  d["t"] = Eigen::Vector3d(r.pose.t);
  d["pose"] = Eigen::VectorXd(sasse::to_pose(r.pose));
  d["inliers"] = inl;
  d["num_inliers"] = r.num_inliers;
  d["iterations"] = r.iterations;
  d["rms_error"] = r.rms_error;
  return d;
}

// Line y = a x + b through 2-D points (n x 2): the second estimator of the RANSAC
// template (sasse/ransac.hpp), which keeps the template independent of the absolute
// pose.  Residual |y - (a x + b)|; LO and refinement: least squares on the inliers,
// the refinement repeated until the inlier set is stable (at most 20 passes).
class LineEstimator {
 public:
  using Model = Eigen::Vector2d;  // (a, b)
  static constexpr int kSampleSize = 2;
  LineEstimator(const Eigen::Ref<const sasse::RowMatrixX2d>& p, double threshold)
      : p_(p), thr2_(threshold * threshold) {}
  std::size_t num_data() const { return static_cast<std::size_t>(p_.rows()); }
  void solve(const sasse::Sample<2>& rows, std::vector<Model>& models) const {
    const double dx = p_(rows[1], 0) - p_(rows[0], 0);
    if (dx == 0) return;  // vertical: not a line y = a x + b
    const double a = (p_(rows[1], 1) - p_(rows[0], 1)) / dx;
    models.emplace_back(a, p_(rows[0], 1) - a * p_(rows[0], 0));
  }
  double error2(const Model& m, Eigen::Index i) const {
    const double e = p_(i, 1) - (m(0) * p_(i, 0) + m(1));
    return e * e;
  }
  sasse::RansacScore score(const Model& m) const {
    sasse::RansacScore s;
    s.cost = 0;
    for (Eigen::Index i = 0; i < p_.rows(); ++i) {
      const double e2 = error2(m, i);
      s.cost += e2 < thr2_ ? e2 : thr2_;
      s.inliers += e2 < thr2_;
    }
    return s;
  }
  void local_optimize(Model& m, sasse::RansacScore& s) const {
    Model fit;
    if (!least_squares(m, fit)) return;
    const sasse::RansacScore s2 = score(fit);
    if (s2.cost < s.cost) {
      m = fit;
      s = s2;
    }
  }
  void refine(Model& m, sasse::RansacScore& s) const {
    for (int pass = 0; pass < 20; ++pass) {
      const std::vector<bool> before = inliers(m);
      Model fit;
      if (!least_squares(m, fit)) return;
      m = fit;
      s = score(m);
      if (inliers(m) == before) return;
    }
  }
  std::vector<bool> inliers(const Model& m) const {
    std::vector<bool> in(static_cast<std::size_t>(p_.rows()));
    for (Eigen::Index i = 0; i < p_.rows(); ++i) in[static_cast<std::size_t>(i)] = error2(m, i) < thr2_;
    return in;
  }

 private:
  // Least-squares line through the inliers of m; false if they do not fix one.
  bool least_squares(const Model& m, Model& fit) const {
    Eigen::MatrixXd A(p_.rows(), 2);
    Eigen::VectorXd y(p_.rows());
    Eigen::Index k = 0;
    for (Eigen::Index i = 0; i < p_.rows(); ++i)
      if (error2(m, i) < thr2_) {
        A.row(k) << p_(i, 0), 1.0;
        y(k++) = p_(i, 1);
      }
    if (k < 2) return false;
    const Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qr(A.topRows(k));
    if (qr.rank() < 2) return false;
    fit = qr.solve(y.head(k));
    return fit.allFinite();
  }

  Eigen::Ref<const sasse::RowMatrixX2d> p_;
  double thr2_;
};

// Draws the caller's samples in order, cycling (a sampler policy other than the
// uniform one, for tests of the template).
class ListSampler {
 public:
  explicit ListSampler(std::vector<sasse::Sample<2>> samples) : samples_(std::move(samples)) {}
  void draw(sasse::Sample<2>& rows) { rows = samples_[next_++ % samples_.size()]; }

 private:
  std::vector<sasse::Sample<2>> samples_;
  std::size_t next_ = 0;
};

py::dict fit_line(const py::object& points_in, double threshold, int min_iterations,
                  int max_iterations, double confidence, bool local_optimization, std::uint64_t seed,
                  const py::object& samples_in) {
  DArray a = rows_of(points_in, "points", 2);
  if (!(threshold > 0) || !std::isfinite(threshold))
    throw py::value_error("threshold must be a finite value > 0, got " + std::to_string(threshold));
  const sasse::RansacLoopOptions opt{min_iterations, max_iterations, confidence, local_optimization, seed};
  sasse::check_loop_options(opt);
  if (a.shape(0) < 2) throw py::value_error("points must have at least 2 rows, got " + shape_str(a));
  const MapX2 P(a.data(), a.shape(0), 2);
  if (!P.allFinite()) throw py::value_error("points must be finite");
  const LineEstimator est(P, threshold);
  std::vector<sasse::Sample<2>> samples;
  if (!samples_in.is_none()) {
    const auto S = converted<py::array_t<std::int64_t, py::array::c_style | py::array::forcecast>>(
        samples_in, "int64", "samples");
    if (S.ndim() != 2 || S.shape(1) != 2 || S.shape(0) < 1)
      throw py::value_error("samples must have shape (m, 2) with m >= 1, got " + shape_str(S));
    for (py::ssize_t i = 0; i < S.shape(0); ++i) {
      const std::int64_t a0 = S.at(i, 0), a1 = S.at(i, 1);
      if (a0 < 0 || a1 < 0 || a0 >= a.shape(0) || a1 >= a.shape(0) || a0 == a1)
        throw py::value_error("samples row " + std::to_string(i) + " must hold two distinct rows of points, got (" +
                              std::to_string(a0) + ", " + std::to_string(a1) + ")");
      samples.push_back({static_cast<Eigen::Index>(a0), static_cast<Eigen::Index>(a1)});
    }
  }
  sasse::RansacOutput<Eigen::Vector2d> r;
  if (samples.empty()) {
    r = sasse::ransac(est, opt);
  } else {
    ListSampler sampler(std::move(samples));
    r = sasse::ransac(est, opt, sampler);
  }
  const std::vector<bool> in = r.found ? est.inliers(r.model) : std::vector<bool>(a.shape(0), false);
  py::array_t<bool> inl(static_cast<py::ssize_t>(in.size()));
  for (std::size_t i = 0; i < in.size(); ++i) inl.mutable_data()[i] = in[i];
  py::dict d;
  d["found"] = r.found;
  d["line"] = r.found ? Eigen::Vector2d(r.model)
                      : Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN());
  d["inliers"] = inl;
  d["num_inliers"] = r.score.inliers;
  d["cost"] = r.score.cost;
  d["iterations"] = r.iterations;
  return d;
}

}  // namespace

void bind_pose(py::module_& parent) {
  py::module_ m = parent.def_submodule(
      "pose", "Absolute pose: Lambda Twist P3P, LO-RANSAC, LM refinement");

  m.def(
      "p3p",
      [](const py::object& bearings, const py::object& points) {
        const Eigen::Matrix3d B = mat33(bearings, "bearings").transpose();
        const Eigen::Matrix3d P = mat33(points, "points").transpose();
        py::list out;
        for (const sasse::CameraPose& c : sasse::p3p(B, P))
          out.append(py::make_tuple(Eigen::Matrix3d(c.R), Eigen::Vector3d(c.t)));
        return out;
      },
      py::arg("bearings"), py::arg("points"),
      "Lambda Twist P3P.  bearings: (3, 3), row k the camera-frame direction of point k;\n"
      "points: (3, 3) world points.  Returns a list (<= 4) of (R, t), world-to-camera\n"
      "X_cam = R X + t, with every point in front of the camera.");

  m.def("estimate_absolute_pose", &ransac, py::arg("keypoints"), py::arg("points"), py::arg("K"),
        py::kw_only(), py::arg("threshold") = 4.0, py::arg("min_iterations") = 20,
        py::arg("max_iterations") = 10000, py::arg("confidence") = 0.9999,
        py::arg("local_optimization") = true, py::arg("refine_iterations") = 30,
        py::arg("seed") = 0, py::arg("ordered_sampling") = false,
        "LO-RANSAC around P3P, then LM on the inliers.  keypoints: (n, 2) pixels; points:\n"
        "(n, 3) world (metres); K: (3, 3) or (4,) [fx, fy, cx, cy]; threshold in pixels.\n"
        "Returns a dict: success, R, t (world-to-camera), pose (7,) [q(R^T), -R^T t],\n"
        "inliers (n,) bool, num_inliers, iterations, rms_error (pixels).\n"
        "ordered_sampling: PROSAC with its early exit, the rows taken best match first.");

  m.def(
      "refine_absolute_pose",
      [](const py::object& kp_in, const py::object& X_in, const py::object& K_in,
         const py::object& R, const py::object& t, int iterations) {
        DArray kp = rows_of(kp_in, "keypoints", 2);
        DArray X = rows_of(X_in, "points", 3);
        const sasse::CameraIntrinsics K = intrinsics(K_in);
        const sasse::CameraPose c0 = camera(R, t);
        double cost = 0;
        const sasse::CameraPose c = sasse::refine_absolute_pose(
            MapX2(kp.data(), kp.shape(0), 2), MapX3(X.data(), X.shape(0), 3), K, c0, iterations,
            &cost);
        return py::make_tuple(Eigen::Matrix3d(c.R), Eigen::Vector3d(c.t), cost);
      },
      py::arg("keypoints"), py::arg("points"), py::arg("K"), py::arg("R"), py::arg("t"),
      py::arg("iterations") = 30,
      "Levenberg-Marquardt on the squared reprojection error (pixels) of all rows from\n"
      "(R, t).  Returns (R, t, cost).");

  m.def("fit_line_ransac", &fit_line, py::arg("points"), py::kw_only(), py::arg("threshold"),
        py::arg("min_iterations") = 20, py::arg("max_iterations") = 10000,
        py::arg("confidence") = 0.9999, py::arg("local_optimization") = true,
        py::arg("seed") = 0, py::arg("samples") = py::none(),
        "Line y = a x + b through points (n, 2) by the LO-RANSAC template (sasse/ransac.hpp)\n"
        "with a 2-point solver, residual |y - (a x + b)| < threshold, least squares on the\n"
        "inliers for LO and refinement; the second estimator that tests the template.\n"
        "samples: None (uniform sampling from seed) or (m, 2) row pairs drawn in order,\n"
        "cycling (a second sampler policy).\n"
        "Returns a dict: found, line (2,) [a, b] (NaN if not found), inliers (n,) bool, num_inliers, cost (MSAC),\n"
        "iterations.");

  m.def(
      "to_pose", [](const py::object& R, const py::object& t) {
        return Eigen::VectorXd(sasse::to_pose(camera(R, t)));
      },
      py::arg("R"), py::arg("t"),
      "Library pose (7,) [qw qx qy qz c] of world-to-camera (R, t): q of R^T, c = -R^T t.");
  m.def(
      "from_pose",
      [](const py::object& pose) {
        DArray a = dense(pose, "pose");
        if (a.ndim() != 1 || a.shape(0) != 7)
          throw py::value_error("pose must have shape (7,), got " + shape_str(a));
        const sasse::Pose p = Eigen::Map<const sasse::Pose>(a.data());
        if (!p.allFinite() || p.head<4>().norm() < 1e-6)
          throw py::value_error("pose must be finite with a non-zero quaternion");
        const sasse::CameraPose c = sasse::from_pose(p);
        return py::make_tuple(Eigen::Matrix3d(c.R), Eigen::Vector3d(c.t));
      },
      py::arg("pose"), "World-to-camera (R, t) of a library pose (7,).");
}
