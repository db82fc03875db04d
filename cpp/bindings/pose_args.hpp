#pragma once
// Argument conversion shared by bind_pose.cpp and bind_landmarks.cpp: numeric arrays
// with their shapes checked, and pinhole intrinsics.
#include <pybind11/numpy.h>

#include <string>

#include "bindings.hpp"
#include "sasse/absolute_pose.hpp"

namespace pose_args {

using DArray = py::array_t<double, py::array::c_style | py::array::forcecast>;

inline std::string shape_str(const py::array& a) {
  std::string s = "(";
  for (py::ssize_t k = 0; k < a.ndim(); ++k) s += (k ? ", " : "") + std::to_string(a.shape(k));
  return s + (a.ndim() == 1 ? ",)" : ")");
}

inline DArray dense(const py::object& h, const std::string& name) {
  py::array raw = py::array::ensure(h);
  if (!raw) throw py::value_error(name + " must be array-like");
  const char kind = raw.dtype().kind();
  if (kind != 'f' && kind != 'i' && kind != 'u')
    throw py::value_error(name + " must be numeric, got dtype " + std::string(py::str(raw.dtype())));
  return converted<DArray>(raw, "float64", name);
}

inline DArray rows_of(const py::object& h, const std::string& name, py::ssize_t cols) {
  DArray a = dense(h, name);
  if (a.ndim() != 2 || a.shape(1) != cols)
    throw py::value_error(name + " must have shape (n, " + std::to_string(cols) + "), got " +
                          shape_str(a));
  return a;
}

// K: (3, 3) pinhole matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] or (4,) [fx, fy, cx, cy].
/// A prior pose (7,) [qw qx qy qz tx ty tz]; ValueError naming the shape.
inline sasse::Pose pose_of(const py::object& h) {
  DArray a = dense(h, "prior");
  if (a.ndim() != 1 || a.shape(0) != 7)
    throw py::value_error("prior must have shape (7,) [qw qx qy qz tx ty tz], got " + shape_str(a));
  return Eigen::Map<const sasse::Pose>(a.data());
}

inline sasse::CameraIntrinsics intrinsics(const py::object& h) {
  DArray a = dense(h, "K");
  sasse::CameraIntrinsics K;
  const double* d = a.data();
  if (a.ndim() == 2 && a.shape(0) == 3 && a.shape(1) == 3) {
    if (d[1] != 0 || d[3] != 0 || d[6] != 0 || d[7] != 0 || d[8] != 1)
      throw py::value_error("K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)");
    K = {d[0], d[4], d[2], d[5]};
  } else if (a.ndim() == 1 && a.shape(0) == 4) {
    K = {d[0], d[1], d[2], d[3]};
  } else {
    throw py::value_error("K must have shape (3, 3) or (4,) [fx, fy, cx, cy], got " + shape_str(a));
  }
  return K;
}

}  // namespace pose_args
