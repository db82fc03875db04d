#pragma once
#include <pybind11/pybind11.h>

namespace py = pybind11;

#include <string>

/// A::ensure(h), or the Python error of the conversion: ensure() clears it (a cast
/// that warns under warnings-as-errors, say), so numpy repeats the cast to raise it.
template <class A>
A converted(const py::handle& h, const char* dtype, const std::string& name) {
  A a = A::ensure(h);
  if (a) return a;
  py::module_::import("numpy").attr("ascontiguousarray")(h, dtype);  // raises the cast's error
  throw py::value_error(name + " must be convertible to " + dtype);
}

/// os.fsdecode of a path or message (surrogateescape: never fails on a non-UTF-8 path).
py::object fs_decode(const std::string& s);
/// os.fsencode of any str / bytes / os.PathLike path.
std::string fs_encode(const py::object& path);

void bind_codec(py::module_& m);
void bind_decode(py::module_& m);
void bind_format(py::module_& m);
void bind_model(py::module_& m);
void bind_vlad(py::module_& m);
void bind_pgo(py::module_& m);
void bind_pose(py::module_& m);
void bind_landmarks(py::module_& m);
void bind_camera(py::module_& m);
void bind_localizer(py::module_& m);
void bind_tracker(py::module_& m);
