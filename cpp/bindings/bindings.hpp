#pragma once
#include <pybind11/pybind11.h>

namespace py = pybind11;

void bind_codec(py::module_& m);
void bind_decode(py::module_& m);
void bind_format(py::module_& m);
void bind_model(py::module_& m);
void bind_vlad(py::module_& m);
void bind_pgo(py::module_& m);
void bind_pose(py::module_& m);
void bind_landmarks(py::module_& m);
