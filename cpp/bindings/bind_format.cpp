#include <pybind11/stl.h>

#include <string>

#include "bindings.hpp"
#include "sasse/format.hpp"

py::object fs_decode(const std::string& s) {
  PyObject* o = PyUnicode_DecodeFSDefaultAndSize(s.data(), static_cast<Py_ssize_t>(s.size()));
  if (!o) throw py::error_already_set();
  return py::reinterpret_steal<py::object>(o);
}

std::string fs_encode(const py::object& path) {
  // Any str, bytes or os.PathLike, as the os module takes paths (a NUL is refused by
  // the reader, which names it).
  return py::module_::import("os").attr("fsencode")(path).cast<py::bytes>();
}

void bind_format(py::module_& m) {
  // sasse.FormatError is a ValueError: a corrupt file is bad input.
  // The type lives as long as the interpreter (a deliberately kept reference), and the
  // raised instance carries .source (file name) and .offset (byte offset).
  static const py::handle format_error =
      py::exception<sasse::FormatError>(m, "FormatError", PyExc_ValueError).release();
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const sasse::FileError& e) {
      // Paths are bytes: decoded as os.fsdecode does (surrogateescape), never refused.
      py::object source = fs_decode(e.source());
      if (e.error_code() != 0) {
        // OSError(errno, strerror, filename) is built as its subclass
        // (FileNotFoundError, PermissionError, IsADirectoryError, ...).
        py::object err = py::reinterpret_borrow<py::object>(PyExc_OSError)(
            e.error_code(), sasse::describe_os_error(e.error_code()), source);
        PyErr_SetObject(reinterpret_cast<PyObject*>(Py_TYPE(err.ptr())), err.ptr());
        return;
      }
      py::object err = format_error(fs_decode(e.what()));
      err.attr("source") = source;
      err.attr("offset") = py::none();
      PyErr_SetObject(format_error.ptr(), err.ptr());
    } catch (const sasse::FormatError& e) {
      py::object err = format_error(fs_decode(e.what()));
      err.attr("source") = fs_decode(e.source());
      err.attr("offset") = e.offset();
      PyErr_SetObject(format_error.ptr(), err.ptr());
    }
  });
  m.attr("FORMAT_VERSION") = py::make_tuple(sasse::kFormatVersionMajor, sasse::kFormatVersionMinor);
  m.attr("MAX_MODEL_BYTES") = sasse::kMaxModelBytes;
  m.attr("MAX_DIM") = sasse::kMaxDim;
  m.attr("MAX_PARTS") = sasse::kMaxParts;
  m.attr("MAX_META_DEPTH") = sasse::kMaxMetaDepth;
  m.def("crc32",
        [](const py::object& obj, std::uint32_t value) {
          // Any object with the buffer protocol (py::object, not py::buffer, so that the
          // stubs need no typing_extensions.Buffer); a non-buffer raises TypeError here.
          // Read in place (any alignment: memoryview slices test the unaligned heads).
          const py::buffer_info info = py::reinterpret_borrow<py::buffer>(obj).request();
          if (!PyBuffer_IsContiguous(info.view(), 'C'))
            throw py::value_error("crc32 needs a C-contiguous buffer");
          const auto* data = static_cast<const std::uint8_t*>(info.ptr);
          const auto size = static_cast<std::size_t>(info.size * info.itemsize);
          py::gil_scoped_release release;
          return sasse::crc32(data, size, value);
        },
        py::arg("data"), py::arg("value") = 0,
        "CRC-32 as zlib.crc32(data, value) of a bytes-like object (used by the model file).");
}
