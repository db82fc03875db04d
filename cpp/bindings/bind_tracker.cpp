#include <Eigen/Dense>
#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <string>

#include "bindings.hpp"
#include "pose_args.hpp"
#include "sasse/tracker.hpp"
#include "struct_binding.hpp"

namespace {

using namespace pose_args;
using FArray = py::array_t<float, py::array::c_style | py::array::forcecast>;

FArray float_rows(const py::object& h, const std::string& name) {
  DArray checked = dense(h, name);
  FArray a = converted<FArray>(checked, "float32", name);
  if (a.ndim() != 2) throw py::value_error(name + " must have shape (n, D), got " + shape_str(a));
  return a;
}

}  // namespace

void bind_tracker(py::module_& m) {
  StructBinding<sasse::TrackerOptions>(m, "TrackerOptions", "How a sequence is tracked (sasse/tracker.hpp).")
      .field("localizer", &sasse::TrackerOptions::localizer,
             "LocalizerOptions of the global relocalization (and the matcher of tracked frames)")
      .field("visibility_margin", &sasse::TrackerOptions::visibility_margin,
             "image border margin of a tracked frame's candidates (fraction of width / height)")
      .field("min_inliers", &sasse::TrackerOptions::min_inliers, "fewer inliers while tracking: lost, relocalize")
      .field("max_step_m", &sasse::TrackerOptions::max_step_m, "a larger move from the previous pose: lost")
      .field("max_step_deg", &sasse::TrackerOptions::max_step_deg, "a larger rotation from the previous pose: lost")
      .finish();

  py::class_<sasse::Tracker>(m, "Tracker",
                             "Tracks one sequence (sasse::Tracker): the previous refined pose is the next\n"
                             "frame's prior; a frame that does not track is relocalized globally.")
      .def(py::init([](const sasse::Localizer& loc, const py::object& options) {
             sasse::TrackerOptions o = options.is_none() ? sasse::TrackerOptions{} : options.cast<sasse::TrackerOptions>();
             return sasse::Tracker(loc, o);
           }),
           py::arg("localizer"), py::arg("options") = py::none(), py::keep_alive<1, 2>(),
           "ValueError naming the field for bad options, or when the model has no landmark map.")
      .def(
          "track",
          [](sasse::Tracker& t, const py::object& kp_in, const py::object& desc_in, const py::object& camera,
             const py::object& x_in) {
            DArray kp = rows_of(kp_in, "keypoints", 2);
            FArray desc = float_rows(desc_in, "descriptors");
            const sasse::Camera* cam = camera.is_none() ? nullptr : &camera.cast<const sasse::Camera&>();
            const Eigen::Map<const sasse::RowMatrixX2d> u(kp.data(), kp.shape(0), 2);
            const Eigen::Map<const sasse::RowMatrixXf> D(desc.data(), desc.shape(0), desc.shape(1));
            if (!x_in.is_none()) {
              DArray xd = dense(x_in, "x");
              FArray x = converted<FArray>(xd, "float32", "x");
              if (x.ndim() != 1) throw py::value_error("x must have shape (d,), got " + shape_str(x));
              const Eigen::Map<const Eigen::VectorXf> xv(x.data(), x.shape(0));
              py::gil_scoped_release release;
              return t.track(xv, u, D, cam);
            }
            py::gil_scoped_release release;
            return t.track(u, D, cam);
          },
          py::arg("keypoints"), py::arg("descriptors"), py::kw_only(), py::arg("camera") = py::none(),
          py::arg("x") = py::none(),
          "The next frame's LocalizationResult (tracked True when the previous pose was its prior).")
      .def("reset", &sasse::Tracker::reset, "Forget the previous pose: the next frame is relocalized.")
      .def_property_readonly("tracking", &sasse::Tracker::tracking)
      .def_property_readonly("last_pose", [](const sasse::Tracker& t) { return sasse::Pose(t.last_pose()); })
      .def_property_readonly("options", &sasse::Tracker::options);
}
