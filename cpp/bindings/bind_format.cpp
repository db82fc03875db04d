#include <pybind11/stl.h>

#include <string>

#include "bindings.hpp"
#include "sasse/format.hpp"

void bind_format(py::module_& m) {
  // sasse.FormatError is a ValueError: a corrupt file is bad input.
  // The type lives as long as the interpreter (a deliberately kept reference), and the
  // raised instance carries .source (file name) and .offset (byte offset).
  static const py::handle format_error =
      py::exception<sasse::FormatError>(m, "FormatError", PyExc_ValueError).release();
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const sasse::FormatError& e) {
      py::object err = format_error(py::str(e.what()));
      err.attr("source") = e.source();
      err.attr("offset") = e.offset();
      PyErr_SetObject(format_error.ptr(), err.ptr());
    }
  });
  m.attr("FORMAT_VERSION") = py::make_tuple(sasse::kFormatVersionMajor, sasse::kFormatVersionMinor);
  m.attr("MAX_MODEL_BYTES") = sasse::kMaxModelBytes;
  m.attr("MAX_DIM") = sasse::kMaxDim;
  m.attr("MAX_PARTS") = sasse::kMaxParts;
  m.def("crc32",
        [](const py::bytes& b) {
          const std::string s = b;
          return sasse::crc32(reinterpret_cast<const std::uint8_t*>(s.data()), s.size());
        },
        py::arg("data"), "CRC-32 as zlib.crc32 (used by the model file).");
}
