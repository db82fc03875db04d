#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <cmath>
#include <optional>
#include <vector>
#include <string>

#include "bindings.hpp"
#include "sasse/pgo.hpp"

namespace {

using DArray = py::array_t<double, py::array::c_style | py::array::forcecast>;
using IArray = py::array_t<std::int64_t, py::array::c_style | py::array::forcecast>;

// Releasing the GIL costs more than a window solve; only sequences are "heavy work".
constexpr py::ssize_t kReleaseGilFrames = 256;

std::string shape_of(const py::array& a) {
  std::string s = "(";
  for (py::ssize_t k = 0; k < a.ndim(); ++k)
    s += (k ? ", " : "") + std::to_string(a.shape(k));
  return s + (a.ndim() == 1 ? ",)" : ")");
}

py::array as_array(const py::handle& h, const std::string& name) {
  py::array a = py::array::ensure(h);
  if (!a) throw py::value_error(name + " must be array-like");
  const char kind = a.dtype().kind();
  if (kind != 'f' && kind != 'i' && kind != 'u')
    throw py::value_error(name + " must be numeric (float or int), got dtype " +
                          std::string(py::str(a.dtype())));
  return a;
}

DArray as_double(const py::handle& h, const std::string& name) {
  if (DArray::check_(h)) return py::reinterpret_borrow<DArray>(h);  // float64, C order
  return converted<DArray>(as_array(h, name), "float64", name);
}

bool is_shape(const py::array& a, std::initializer_list<py::ssize_t> s) {
  if (a.ndim() != static_cast<py::ssize_t>(s.size())) return false;
  py::ssize_t k = 0;
  for (py::ssize_t v : s) {
    if (v >= 0 && a.shape(k) != v) return false;
    ++k;
  }
  return true;
}

DArray rows3(const py::handle& h, const std::string& name, const char* count) {
  DArray a = as_double(h, name);
  if (!is_shape(a, {-1, 3}))
    throw py::value_error(name + " must have shape (" + count + ", 3), got " + shape_of(a));
  return a;
}

// A read-only row-major view of an input (rows x cols), kept alive by `keep`.
struct View {
  py::object keep;
  std::vector<double> own;
  const double* data = nullptr;
  py::ssize_t rows = 0, cols = 0;
};

View view_of(DArray a, py::ssize_t rows, py::ssize_t cols) {
  View v;
  v.data = a.data();
  v.rows = rows;
  v.cols = cols;
  v.keep = std::move(a);
  return v;
}

// Weights: None (unit), a scalar (broadcast), (n,) scalars, (n, 3, 3) or (n, 9) matrices.
// Viewed as (0, 0), (n, 1) or (n, 9).
View weights(const py::object& h, const std::string& name, const char* count, py::ssize_t n) {
  if (h.is_none()) return View{};
  DArray a = as_double(h, name);
  if (a.ndim() == 0) {
    View v;
    v.own.assign(static_cast<std::size_t>(n), *a.data());
    v.data = v.own.data();
    v.rows = n;
    v.cols = 1;
    return v;
  }
  if (a.ndim() == 1) return view_of(a, a.shape(0), 1);
  if ((a.ndim() == 3 && a.shape(1) == 3 && a.shape(2) == 3) || is_shape(a, {-1, 9}))
    return view_of(a, a.shape(0), 9);
  throw py::value_error(name + " must be None, a scalar, or have shape (" + count + ",) or (" +
                        count + ", 3, 3), got " + shape_of(a));
}

sasse::PgoSolver parse_solver(const std::string& s) {
  if (s == "auto") return sasse::PgoSolver::automatic;
  if (s == "chain") return sasse::PgoSolver::chain;
  if (s == "dense") return sasse::PgoSolver::dense;
  if (s == "sparse") return sasse::PgoSolver::sparse;
  throw py::value_error("solver must be 'auto', 'chain', 'dense' or 'sparse', got '" + s + "'");
}

Eigen::Matrix3d mat3(const py::handle& h, const std::string& name) {
  DArray a = as_double(h, name);
  if (!is_shape(a, {3, 3}) && !is_shape(a, {9}))
    throw py::value_error(name + " must have shape (3, 3), got " + shape_of(a));
  return Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(a.data());
}

Eigen::Vector3d vec3(const py::handle& h, const std::string& name) {
  DArray a = as_double(h, name);
  if (!is_shape(a, {3})) throw py::value_error(name + " must have shape (3,), got " + shape_of(a));
  return Eigen::Map<const Eigen::Vector3d>(a.data());
}

// A scalar weight w (-> w I) or a (3, 3) information matrix.
Eigen::Matrix3d info3(const py::handle& h, const std::string& name) {
  if (PyFloat_Check(h.ptr()) || PyLong_Check(h.ptr())) {
    const double w = h.cast<double>();
    if (!(w >= 0.0) || !std::isfinite(w))
      throw py::value_error(name + " must be a finite weight >= 0, got " + std::to_string(w));
    return w * Eigen::Matrix3d::Identity();
  }
  DArray a = as_double(h, name);
  if (a.ndim() == 0) {
    const double w = *a.data();
    if (!(w >= 0.0) || !std::isfinite(w))
      throw py::value_error(name + " must be a finite weight >= 0, got " + std::to_string(w));
    return w * Eigen::Matrix3d::Identity();
  }
  if (!is_shape(a, {3, 3}))
    throw py::value_error(name + " must be a scalar or have shape (3, 3), got " + shape_of(a));
  return Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(a.data());
}

std::optional<Eigen::Vector3d> opt_vec3(const py::object& h, const std::string& name) {
  if (h.is_none()) return std::nullopt;
  return vec3(h, name);
}

py::object refine(const py::object& R_in, const py::object& t_hat_in, const py::object& edges_in,
                  const py::object& t_rel_in, const py::object& prior_in,
                  const py::object& edge_w_in, bool estimate_scale, const std::string& solver,
                  const py::object& groups_in) {
  DArray R = as_double(R_in, "R");
  if (!(R.ndim() == 3 && R.shape(1) == 3 && R.shape(2) == 3) && !is_shape(R, {-1, 9}))
    throw py::value_error("R must have shape (T, 3, 3) or (T, 9), got " + shape_of(R));
  const py::ssize_t T = R.shape(0);
  DArray t_hat = rows3(t_hat_in, "t_hat", "T");
  py::ssize_t E = 0;
  IArray edges = [&]() -> IArray {
    if (IArray::check_(edges_in)) return py::reinterpret_borrow<IArray>(edges_in);
    py::array e_raw = as_array(edges_in, "edges");
    if (e_raw.size() != 0 && e_raw.dtype().kind() == 'f')
      throw py::value_error("edges must be an integer array, got dtype " +
                            std::string(py::str(e_raw.dtype())));
    IArray a = IArray::ensure(e_raw);
    if (!a) throw py::value_error("edges must be convertible to int64");
    return a;
  }();
  if (edges.size() != 0) {
    if (!is_shape(edges, {-1, 2}))
      throw py::value_error("edges must have shape (E, 2), got " + shape_of(edges));
    E = edges.shape(0);
  }
  DArray t_rel = as_double(t_rel_in, "t_rel");
  py::ssize_t E_rel = 0;
  if (t_rel.size() != 0) {
    if (!is_shape(t_rel, {-1, 3}))
      throw py::value_error("t_rel must have shape (E, 3), got " + shape_of(t_rel));
    E_rel = t_rel.shape(0);
  }
  const View pw = weights(prior_in, "prior_weights", "T", T);
  const View ew = weights(edge_w_in, "edge_weights", "E", E);

  sasse::PgoOptions opt;
  opt.estimate_scale = estimate_scale;
  opt.solver = parse_solver(solver);
  if (!groups_in.is_none()) {
    py::array g_raw = as_array(groups_in, "scale_groups");
    if (g_raw.size() != 0 && g_raw.dtype().kind() == 'f')
      throw py::value_error("scale_groups must be an integer array, got dtype " +
                            std::string(py::str(g_raw.dtype())));
    IArray g = IArray::ensure(g_raw);
    if (!g || g.ndim() != 1)
      throw py::value_error("scale_groups must have shape (E,), got " + shape_of(g_raw));
    opt.scale_groups.resize(static_cast<std::size_t>(g.shape(0)));
    for (py::ssize_t e = 0; e < g.shape(0); ++e) {
      const std::int64_t v = g.data()[e];
      if (v < 0 || v > (1 << 30))
        throw py::value_error("scale_groups[" + std::to_string(e) + "] must be in [0, 2^30], got " +
                              std::to_string(v));
      opt.scale_groups[static_cast<std::size_t>(e)] = static_cast<int>(v);
    }
    if (opt.scale_groups.empty() && E > 0)
      throw py::value_error("scale_groups must have E = " + std::to_string(E) + " entries, got 0");
  }
  using WM = Eigen::Map<const sasse::WeightMatrix>;
  const Eigen::Map<const sasse::RowMatrixX9d> Rm(R.data(), T, 9);
  const Eigen::Map<const sasse::RowMatrixX3d> th(t_hat.data(), t_hat.shape(0), 3);
  const Eigen::Map<const sasse::EdgeMatrix> em(E ? edges.data() : nullptr, E, 2);
  const Eigen::Map<const sasse::RowMatrixX3d> tr(E_rel ? t_rel.data() : nullptr, E_rel, 3);
  const WM pm(pw.data, pw.rows, pw.cols);
  const WM ewm(ew.data, ew.rows, ew.cols);
  sasse::PgoResult res;
  {
    std::optional<py::gil_scoped_release> release;
    if (T >= kReleaseGilFrames) release.emplace();
    res = sasse::refine_translations(Rm, th, em, tr, pm, ewm, opt);
  }
  py::array_t<double> t({T, py::ssize_t{3}});
  std::copy(res.t.data(), res.t.data() + res.t.size(), t.mutable_data());
  if (!groups_in.is_none()) return py::make_tuple(t, py::cast(res.scales));
  if (estimate_scale) return py::make_tuple(t, res.scale);
  return t;
}

}  // namespace

void bind_pgo(py::module_& parent) {
  py::module_ m = parent.def_submodule(
      "pgo", "Translation-only pose-graph refinement (paper Eq. pgo_translation)");

  m.def("refine_translations", &refine, py::arg("R"), py::arg("t_hat"), py::arg("edges"),
        py::arg("t_rel"), py::arg("prior_weights") = py::none(),
        py::arg("edge_weights") = py::none(), py::kw_only(), py::arg("estimate_scale") = false,
        py::arg("solver") = "auto", py::arg("scale_groups") = py::none(),
        "Refined centres t (T, 3) minimizing sum_e ||t_j - t_i - s R_i t_ij||^2_We +\n"
        "sum_i ||t_i - t^_i||^2_Pi with R fixed.  R: (T, 3, 3) or (T, 9); t_hat: (T, 3);\n"
        "edges: (E, 2) int; t_rel: (E, 3), t_ij in frame i; weights: None (1), scalar,\n"
        "(n,) or (n, 3, 3) information.  estimate_scale=True returns (t, s); with\n"
        "scale_groups (E,) int (one scale per group) it returns (t, s (G,)).\n"
        "solver: 'auto' | 'chain' | 'dense' | 'sparse'.  Raises ValueError on bad input.");

  py::class_<sasse::PoseSmoother>(m, "PoseSmoother",
                                  "Causal sliding-window translation refinement (online PGO).")
      .def(py::init<int, bool>(), py::arg("window"), py::kw_only(),
           py::arg("estimate_scale") = false)
      .def("push",
           [](sasse::PoseSmoother& s, const py::object& R, const py::object& t_hat,
              const py::object& t_rel, const py::object& prior_weight,
              const py::object& edge_weight) {
             return s.push(mat3(R, "R"), vec3(t_hat, "t_hat"), opt_vec3(t_rel, "t_rel"),
                           info3(prior_weight, "prior_weight"), info3(edge_weight, "edge_weight"));
           },
           py::arg("R"), py::arg("t_hat"), py::arg("t_rel") = py::none(),
           py::arg("prior_weight") = 1.0, py::arg("edge_weight") = 1.0,
           "Add a frame: R (3, 3), t_hat (3,), t_rel (3,) = t_{n-1,n} in frame n-1 or None;\n"
           "weights scalar or (3, 3).  Returns the refined centre (3,) of this frame.")
      .def("push_pose",
           [](sasse::PoseSmoother& s, const py::object& pose, const py::object& t_rel,
              const py::object& prior_weight, const py::object& edge_weight) {
             DArray a = as_double(pose, "pose");
             if (!is_shape(a, {7}))
               throw py::value_error("pose must have shape (7,) [qw qx qy qz tx ty tz], got " +
                                     shape_of(a));
             return s.push_pose(Eigen::Map<const sasse::Pose>(a.data()), opt_vec3(t_rel, "t_rel"),
                                info3(prior_weight, "prior_weight"),
                                info3(edge_weight, "edge_weight"));
           },
           py::arg("pose"), py::arg("t_rel") = py::none(), py::arg("prior_weight") = 1.0,
           py::arg("edge_weight") = 1.0,
           "push() with a pose (7,); returns the pose with the refined centre.")
      .def("reset", &sasse::PoseSmoother::reset)
      .def_property_readonly("window", &sasse::PoseSmoother::window)
      .def_property_readonly("estimate_scale", &sasse::PoseSmoother::estimate_scale)
      .def_property_readonly("size", &sasse::PoseSmoother::size)
      .def_property_readonly("scale", &sasse::PoseSmoother::scale)
      .def_property_readonly("window_estimate", &sasse::PoseSmoother::window_estimate);
}
