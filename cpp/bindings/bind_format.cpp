#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <optional>
#include <string>
#include <vector>

#include "../src/json.hpp"
#include "bindings.hpp"
#include "sasse/format.hpp"
#include "sasse/local_features.hpp"
#include "sasse/sections.hpp"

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

namespace {

std::string bytes_of(const py::bytes& b) { return std::string(b); }
const std::uint8_t* u8(const std::string& s) { return reinterpret_cast<const std::uint8_t*>(s.data()); }

py::object from_json(const sasse::detail::JsonValue& v) {
  using T = sasse::detail::JsonValue::Type;
  switch (v.type) {
    case T::null: return py::none();
    case T::boolean: return py::bool_(v.boolean);
    case T::number: return v.is_integer ? py::object(py::int_(v.integer)) : py::object(py::float_(v.number));
    case T::string: return py::str(v.text);
    case T::array: {
      py::list l;
      for (const auto& x : v.items) l.append(from_json(x));
      return l;
    }
    case T::object: {
      py::dict d;
      for (const auto& kv : v.members) d[py::str(kv.first)] = from_json(kv.second);
      return d;
    }
  }
  return py::none();
}

// {header: the JSON header as Python objects, arrays: {name: ndarray copied from the
// body}} of a section in the STAT framing (STAT, LMPL), parsed by its parser first.
py::dict array_section(const sasse::Section& s, const std::string& header_json,
                       const std::vector<sasse::StatArray>& arrays) {
  sasse::detail::JsonValue head;
  sasse::detail::json_parse_object(reinterpret_cast<const std::uint8_t*>(header_json.data()), header_json.size(),
                                   &head);
  py::dict out;
  for (const auto& a : arrays) {
    std::vector<py::ssize_t> shape(a.shape.begin(), a.shape.end());
    out[py::str(a.name)] = py::array(py::dtype(a.dtype), shape, s.body.data() + a.offset);
  }
  py::dict d;
  d["header"] = from_json(head);
  d["arrays"] = out;
  return d;
}

py::array half_array(const std::vector<std::uint16_t>& bits, std::vector<py::ssize_t> shape) {
  return py::array(py::dtype("float16"), shape, bits.data());
}

py::dict kind_row(const sasse::LocalFeatureRow& r) {
  py::dict d;
  d["code"] = r.code;
  d["name"] = r.name;
  d["dim"] = r.dim;
  d["binary"] = r.binary;
  d["contrast_threshold"] = r.contrast_threshold;
  d["user"] = r.user;
  d["contrast"] = r.contrast;
  const sasse::LocalFeatureInfo* f = sasse::find_local_feature(r.code);
  d["default_octaves"] = f && f->default_octaves >= 0 ? py::object(py::int_(f->default_octaves)) : py::none();
  d["octave_range"] = f && f->min_octaves >= 0 ? py::object(py::make_tuple(f->min_octaves, f->max_octaves))
                                               : py::none();
  return d;
}

py::dict head_dict(const sasse::AggregatorHead& h) {
  py::dict d;
  d["K"] = h.K;
  d["D"] = h.D;
  d["options"] = h.options;
  d["local"] = h.local;
  d["max_features"] = h.max_features;
  d["orb_levels"] = h.orb_levels;
  return d;
}

void bind_sections(py::module_& m) {
  m.def("section_table", []() {
    py::list l;
    for (const auto& s : sasse::kSections) {
      py::dict d;
      d["tag"] = std::string(s.tag);
      d["version"] = s.version;
      d["required"] = s.required;
      d["what"] = std::string(s.what);
      l.append(d);
    }
    return l;
  }, "The model file's section table: one dict (tag, version, required, what) per known section.");
  m.def("local_features", [](const py::object& model) {
    py::list l;
    for (const auto& r : sasse::builtin_local_features()) l.append(kind_row(r));
    if (!model.is_none())
      for (const auto& r : sasse::user_feature_kinds(model.cast<const sasse::Model&>().extra_sections()))
        l.append(kind_row(r));
    return l;
  }, py::arg("model") = py::none(),
     "The local-feature kind table (sasse/local_features.hpp): one dict (code, name, dim, binary,\n"
     "contrast_threshold, user, contrast, default_octaves, octave_range) per row; with a model, its 'LKND' rows too.");
  m.def("list_sections", [](const py::bytes& data, const py::object& source) {
    const std::string b = bytes_of(data);
    py::list l;
    for (const auto& e : sasse::list_sections(u8(b), b.size(), fs_encode(source)))
      l.append(py::make_tuple(e.tag, e.flags, e.offset, e.length));
    return l;
  }, py::arg("data"), py::arg("source") = "<memory>",
     "(tag, flags, offset of the section header, body length) of every section of a model file's\n"
     "bytes, in file order, after the file is validated as Model.from_bytes does.");
  m.def("without_sections", [](const py::bytes& data, const std::vector<std::string>& tags, const py::object& source) {
    const std::string b = bytes_of(data);
    const auto out = sasse::without_sections(u8(b), b.size(), tags, fs_encode(source));
    return py::bytes(reinterpret_cast<const char*>(out.data()), out.size());
  }, py::arg("data"), py::arg("tags"), py::arg("source") = "<memory>",
     "The model file's bytes without the optional sections of these tags (every other byte kept,\n"
     "header counts and CRCs rewritten).  The input is validated as a load does but for those\n"
     "sections, which are only framed (a damaged body is removed all the same); the result is\n"
     "loaded whole before it is returned.  Raises sasse.FormatError.");
  m.def("validate_sections",
        [](const py::dict& sections, std::uint32_t dim, std::uint32_t parts, int descriptor, const py::object& source) {
          std::vector<sasse::Section> secs;
          for (const auto& kv : sections) {
            sasse::Section s;
            s.tag = kv.first.cast<std::string>();
            const std::string b = kv.second.cast<py::bytes>();
            s.body.assign(u8(b), u8(b) + b.size());
            secs.push_back(std::move(s));
          }
          if (descriptor < 0 || descriptor > 2) throw py::value_error("descriptor must be 0, 1 or 2");
          sasse::validate_sections(secs, fs_encode(source), dim, parts, static_cast<sasse::DescriptorKind>(descriptor));
        },
        py::arg("sections"), py::arg("dim") = 0, py::arg("parts") = 0, py::arg("descriptor") = 0,
        py::arg("source") = "<sections>",
        "Validate optional sections {tag: body} as the reader does at load (offsets within each\n"
        "body); dim = 0 skips the checks against a model.  Raises sasse.FormatError.");
  m.def("descriptor_section", [](const py::object& obj) -> py::object {
    const sasse::Model& model = obj.cast<const sasse::Model&>();  // registered later (bind_model)
    const auto& secs = model.extra_sections();
    const auto user = sasse::user_feature_kinds(secs);
    py::dict d;
    if (const sasse::Section* s = sasse::find_section(secs, sasse::section_tag(sasse::SectionId::vlad))) {
      const sasse::VladSection v = sasse::parse_vlad(sasse::view_of(*s), user);
      d = head_dict(v.head);
      d["kind"] = "vlad";
      d["codebook"] = v.codebook;
    } else if (const sasse::Section* f = sasse::find_section(secs, sasse::section_tag(sasse::SectionId::fisher))) {
      const sasse::FisherSection v = sasse::parse_fisher(sasse::view_of(*f), user);
      d = head_dict(v.head);
      d["kind"] = "fisher";
      d["weights"] = v.weights;
      d["means"] = v.means;
      d["variances"] = v.variances;
    } else {
      return py::none();
    }
    d["octaves"] = py::none();
    d["downscale"] = 1;
    if (const sasse::Section* l = sasse::find_section(secs, sasse::section_tag(sasse::SectionId::local_scales))) {
      const sasse::LocalScaleSection ls = sasse::parse_local_scales(sasse::view_of(*l));
      if (ls.octaves != sasse::kDefaultOctaves) d["octaves"] = ls.octaves;
      d["downscale"] = ls.downscale;
    }
    return d;
  }, py::arg("model"),
     "The model's descriptor sections (VLAD or FISH, and LOCF) parsed in C++: None without one, else\n"
     "a dict kind, K, D, options, local, max_features, orb_levels, octaves (None: default), downscale\n"
     "and codebook (K, D) or weights (K,), means, variances (K, D), float32.");
  m.def("landmark_sections", [](const py::object& obj) -> py::object {
    const sasse::Model& model = obj.cast<const sasse::Model&>();  // registered later (bind_model)
    const auto& secs = model.extra_sections();
    const sasse::Section* lm = sasse::find_section(secs, sasse::section_tag(sasse::SectionId::landmarks));
    if (!lm) return py::none();
    const sasse::Section* cam = sasse::find_section(secs, sasse::section_tag(sasse::SectionId::camera));
    const sasse::Section* pq = sasse::find_section(secs, sasse::section_tag(sasse::SectionId::pq_codebook));
    if (!cam) throw sasse::FormatError("<model>", lm->offset, "'LMKS' section: expected 'CAMK' beside it");
    const auto c = sasse::parse_camera(sasse::view_of(*cam));
    // No 'LMPQ': a binary kind's raw bits (parse_landmarks refuses any other kind).
    const std::optional<sasse::PqSection> q =
        pq ? std::optional<sasse::PqSection>(sasse::parse_pq_codebook(sasse::view_of(*pq))) : std::nullopt;
    const auto l = sasse::parse_landmarks(sasse::view_of(*lm), q ? &*q : nullptr, sasse::user_feature_kinds(secs));
    py::dict d;
    d["width"] = c.width;
    d["height"] = c.height;
    d["fx"] = c.fx;
    d["fy"] = c.fy;
    d["cx"] = c.cx;
    d["cy"] = c.cy;
    d["camera"] = c.camera->to_string();
    d["camera_version"] = c.version;
    if (q)
      d["codebook"] = half_array(q->centroids, {static_cast<py::ssize_t>(q->m), static_cast<py::ssize_t>(q->ks),
                                                static_cast<py::ssize_t>(q->dsub)});
    else
      d["codebook"] = py::none();
    d["version"] = l.version;
    d["feature"] = l.feature;
    d["max_features"] = l.max_features;
    d["centre"] = py::make_tuple(l.centre[0], l.centre[1], l.centre[2]);
    d["positions16"] = half_array(l.positions, {static_cast<py::ssize_t>(l.n), 3});
    d["codes"] = py::array(py::dtype("uint8"), std::vector<py::ssize_t>{static_cast<py::ssize_t>(l.n),
                                                                        static_cast<py::ssize_t>(l.m)},
                           l.codes.data());
    return d;
  }, py::arg("model"),
     "The model's landmark-map sections (CAMK, LMPQ, LMKS) parsed in C++: None without LMKS, else a\n"
     "dict width, height, fx, fy, cx, cy (the pinhole part), camera (the whole camera, 'MODEL W H\n"
     "PARAMS...'), camera_version (CAMK's layout, 1 or 2), codebook (m, ks, dsub) float16 (None: binary\n"
     "bits), version, feature (a kind\n"
     "code), max_features, centre (3,), positions16 (n, 3) float16, codes (n, m) uint8.");
  m.def("stat_section", [](const py::object& obj) -> py::object {
    const sasse::Model& model = obj.cast<const sasse::Model&>();  // registered later (bind_model)
    const sasse::Section* s = sasse::find_section(model.extra_sections(), sasse::section_tag(sasse::SectionId::stats));
    if (!s) return py::none();
    const sasse::StatSection st = sasse::parse_stats(sasse::view_of(*s));
    return array_section(*s, st.header_json, st.arrays);
  }, py::arg("model"),
     "The model's STAT section parsed in C++: None without one, else a dict header (the JSON header\n"
     "as Python objects) and arrays {name: ndarray (copied, little-endian dtype as stored)}.");
  m.def("landmark_pool_section", [](const py::object& obj) -> py::object {
    const sasse::Model& model = obj.cast<const sasse::Model&>();
    const sasse::Section* s =
        sasse::find_section(model.extra_sections(), sasse::section_tag(sasse::SectionId::landmark_pool));
    if (!s) return py::none();
    const sasse::LandmarkPoolSection p = sasse::parse_landmark_pool(sasse::view_of(*s));
    return array_section(*s, p.header_json, p.arrays);
  }, py::arg("model"),
     "The model's LMPL section (the landmark pool kept for updates) parsed in C++: None without one,\n"
     "else a dict header (the JSON header as Python objects) and arrays {name: ndarray (copied):\n"
     "positions (n, 3) <f8, descriptors (n, dim) <f2, counts (n,) <u4, frame_offsets (n + 1,) <u4,\n"
     "frames <u4}.");
}

}  // namespace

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
  bind_sections(m);
}
