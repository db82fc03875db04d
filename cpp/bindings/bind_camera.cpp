#include <Eigen/Dense>
#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <string>
#include <vector>

#include "bindings.hpp"
#include "pose_args.hpp"
#include "sasse/camera.hpp"

namespace {

using namespace pose_args;

// A Python int as a width or height: one beyond int64 is a CameraError naming the side
// (the camera checks the rest), never a pybind11 TypeError.
std::int64_t side_of(const py::handle& h, const char* name) {
  if (!py::isinstance<py::int_>(h) || py::isinstance<py::bool_>(h))
    throw py::type_error(std::string(name) + " must be an int, got " +
                         std::string(py::str(py::type::of(h).attr("__name__"))));
  int overflow = 0;
  const long long v = PyLong_AsLongLongAndOverflow(h.ptr(), &overflow);
  if (overflow)
    throw sasse::CameraError(name, std::string(name) + " must be in [1, " + std::to_string(sasse::kMaxCameraSide) +
                                       "] pixels, got " + std::string(py::str(h)));
  return v;
}

std::vector<double> params_of(const py::object& h) {
  DArray a = dense(h, "params");
  if (a.ndim() != 1) throw py::value_error("params must be one-dimensional, got shape " + shape_str(a));
  return std::vector<double>(a.data(), a.data() + a.shape(0));
}

sasse::Camera make(const std::string& model, const py::handle& w, const py::handle& h, const py::object& p) {
  const std::int64_t width = side_of(w, "width"), height = side_of(h, "height");
  return sasse::Camera(model, width, height, params_of(p));
}

py::array_t<double> out_rows(const sasse::CameraPixels& m) {
  py::array_t<double> out({m.rows(), Eigen::Index(2)});
  std::copy(m.data(), m.data() + m.size(), out.mutable_data());
  return out;
}

using MapX2 = Eigen::Map<const sasse::CameraPixels>;
using MapX3 = Eigen::Map<const sasse::CameraPoints>;

py::dict row_dict(const sasse::CameraModelInfo& m) {
  py::dict d;
  d["id"] = static_cast<int>(m.id);
  d["name"] = m.name;
  d["num_params"] = m.num_params;
  d["params_info"] = m.params_info;
  return d;
}

}  // namespace

void bind_camera(py::module_& parent) {
  py::module_ m = parent.def_submodule(
      "camera", "Camera models (COLMAP's ids, names and parameters): validation, projection, undistortion");

  static const py::handle camera_error =
      py::exception<sasse::CameraError>(m, "CameraError", PyExc_ValueError).release();
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const sasse::CameraError& e) {
      py::object err = camera_error(e.what());
      err.attr("field") = e.field();
      PyErr_SetObject(camera_error.ptr(), err.ptr());
    }
  });

  m.attr("MAX_SIDE") = sasse::kMaxCameraSide;
  m.attr("MIN_FOCAL_RATIO") = sasse::kMinFocalRatio;
  m.attr("MAX_FOCAL_RATIO") = sasse::kMaxFocalRatio;

  m.def(
      "models",
      []() {
        py::list out;
        for (const auto& row : sasse::kCameraModels) out.append(row_dict(row));
        return out;
      },
      "The supported models in id order: dicts of id (COLMAP's), name, num_params, params_info.");
  m.def(
      "unsupported_models",
      []() {
        py::dict out;
        for (const auto& u : sasse::kUnsupportedCameraModels) out[py::int_(u.id)] = u.name;
        return out;
      },
      "COLMAP's other models, id -> name: known, refused by name.");
  m.def(
      "camera_model",
      [](const py::object& key) {
        if (py::isinstance<py::str>(key)) return row_dict(sasse::camera_model(key.cast<std::string>()));
        if (py::isinstance<py::int_>(key) && !py::isinstance<py::bool_>(key)) {
          int overflow = 0;
          const long long v = PyLong_AsLongLongAndOverflow(key.ptr(), &overflow);
          // an id outside int is no model: -1 stands for it (COLMAP's invalid id)
          return row_dict(sasse::camera_model(overflow || v != static_cast<int>(v) ? -1 : static_cast<int>(v)));
        }
        throw py::type_error("camera_model takes a model name (str) or COLMAP id (int)");
      },
      py::arg("model"),
      "The table row of a model name or COLMAP id; CameraError naming the model and the supported ones.");

  py::class_<sasse::Camera>(m, "Camera",
                            "A validated camera: model (COLMAP's name and parameter order), width, height.")
      .def(py::init(&make), py::arg("model"), py::arg("width"), py::arg("height"), py::arg("params"),
           "Camera of a model name and COLMAP's parameter list; CameraError (a ValueError, .field) "
           "naming what is wrong.")
      .def_static(
          "from_model_id",
          [](int model_id, const py::handle& w, const py::handle& h, const py::object& p) {
            return sasse::Camera::from_model_id(model_id, side_of(w, "width"), side_of(h, "height"),
                                                params_of(p));
          },
          py::arg("model_id"), py::arg("width"), py::arg("height"), py::arg("params"),
          "Camera of COLMAP's model id (cameras.bin).")
      .def_static("parse", &sasse::Camera::parse, py::arg("line"),
                  "Camera of one line 'MODEL WIDTH HEIGHT PARAMS...' (hloc query lists, cameras.txt "
                  "after CAMERA_ID).")
      .def_property_readonly("model", [](const sasse::Camera& c) { return std::string(c.model().name); })
      .def_property_readonly("model_id", [](const sasse::Camera& c) { return static_cast<int>(c.model().id); })
      .def_property_readonly("width", &sasse::Camera::width)
      .def_property_readonly("height", &sasse::Camera::height)
      .def_property_readonly("params", &sasse::Camera::params)
      .def_property_readonly("fx", &sasse::Camera::fx)
      .def_property_readonly("fy", &sasse::Camera::fy)
      .def_property_readonly("cx", &sasse::Camera::cx)
      .def_property_readonly("cy", &sasse::Camera::cy)
      .def_property_readonly("K", &sasse::Camera::K, "[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
      .def_property_readonly("has_distortion", &sasse::Camera::has_distortion)
      .def(
          "project",
          [](const sasse::Camera& c, const py::object& points) {
            DArray a = rows_of(points, "points", 3);
            return out_rows(c.project(MapX3(a.data(), a.shape(0), 3)));
          },
          py::arg("points"), "Pixels (n, 2) of camera-frame points (n, 3); NaN rows where Z <= 0.")
      .def(
          "pixels_of_normalized",
          [](const sasse::Camera& c, const py::object& xy) {
            DArray a = rows_of(xy, "normalized", 2);
            return out_rows(c.pixels_of_normalized(MapX2(a.data(), a.shape(0), 2)));
          },
          py::arg("normalized"), "Pixels (n, 2) of undistorted normalized coordinates (X/Z, Y/Z).")
      .def(
          "normalized_of_pixels",
          [](const sasse::Camera& c, const py::object& px) {
            DArray a = rows_of(px, "pixels", 2);
            return out_rows(c.normalized_of_pixels(MapX2(a.data(), a.shape(0), 2)));
          },
          py::arg("pixels"),
          "Undistorted normalized coordinates (n, 2) of pixels (n, 2), as cv2.undistortPoints; NaN rows "
          "where the inverse does not converge.")
      .def(
          "undistort",
          [](const sasse::Camera& c, const py::object& px) {
            DArray a = rows_of(px, "pixels", 2);
            return out_rows(c.undistort(MapX2(a.data(), a.shape(0), 2)));
          },
          py::arg("pixels"),
          "Pixels (n, 2) of the same camera without distortion, as cv2.undistortPoints(..., P=K).")
      .def("to_string", &sasse::Camera::to_string, "'MODEL WIDTH HEIGHT PARAMS...' (parse gives it back).")
      .def("__str__", &sasse::Camera::to_string)
      .def(py::pickle([](const sasse::Camera& c) { return c.to_string(); },      // exact: 17 digits
                      [](const std::string& line) { return sasse::Camera::parse(line); }))
      .def("__repr__", [](const sasse::Camera& c) { return "Camera.parse('" + c.to_string() + "')"; })
      .def("__eq__", [](const sasse::Camera& a, const sasse::Camera& b) {
        return a.model().id == b.model().id && a.width() == b.width() && a.height() == b.height() &&
               a.params() == b.params();
      });
}
