#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <limits>
#include <string>

#include "../src/thread_pool.hpp"
#include "bindings.hpp"
#include "sasse/model.hpp"

namespace {

using sasse::Encoding;
using sasse::WeightStorage;

Encoding parse_encoding(const std::string& s) {
  if (const sasse::EncodingInfo* e = sasse::find_encoding(s)) return e->code;
  throw py::value_error("encoding must be " + sasse::encoding_names_text() + ", got '" + s + "'");
}

sasse::Rotation parse_rotation(const std::string& s) {
  if (const sasse::RotationInfo* r = sasse::find_rotation(s)) return r->code;
  throw py::value_error("rotation must be " + sasse::rotation_names_text() + ", got '" + s + "'");
}

sasse::Decoder parse_decoder(const std::string& s) {
  if (s == "sign") return sasse::Decoder::sign;
  if (s == "range") return sasse::Decoder::range;
  throw py::value_error("decoder must be 'sign' or 'range', got '" + s + "'");
}

WeightStorage parse_storage(const std::string& s) {
  if (s == "float16") return WeightStorage::float16;
  if (s == "float32") return WeightStorage::float32;
  throw py::value_error("storage dtype must be 'float16' or 'float32', got '" + s + "'");
}

// The data of `out`, a writable C-contiguous float64 numpy array of shape (7,) (n < 0)
// or (n, 7); ValueError naming what is wrong otherwise.
double* checked_out(const py::object& out, py::ssize_t n) {
  const std::string want = n < 0 ? "(7,)" : "(" + std::to_string(n) + ", 7)";
  if (!py::isinstance<py::array>(out))
    throw py::value_error("out must be a numpy array of shape " + want + ", got " +
                          std::string(py::str(py::type::of(out).attr("__name__"))));
  auto a = py::reinterpret_borrow<py::array>(out);
  if (!py::dtype::of<double>().is(a.dtype()))
    throw py::value_error("out must have dtype float64, got " + std::string(py::str(a.dtype())));
  const bool shape_ok = n < 0 ? (a.ndim() == 1 && a.shape(0) == 7)
                              : (a.ndim() == 2 && a.shape(0) == n && a.shape(1) == 7);
  if (!shape_ok)
    throw py::value_error("out must have shape " + want + ", got " +
                          std::string(py::str(out.attr("shape"))));
  if (!(a.flags() & py::array::c_style)) throw py::value_error("out must be C-contiguous");
  if (!a.writeable()) throw py::value_error("out must be writable");
  return static_cast<double*>(a.mutable_data());
}

py::dict breakdown_dict(const sasse::StorageBreakdown& b) {
  py::dict d;
  d["W"] = b.W;
  d["Z"] = b.Z;
  d["router"] = b.router;
  d["biases"] = b.biases;
  d["bounds"] = b.bounds;
  d["total"] = b.total;
  return d;
}

}  // namespace

void bind_model(py::module_& m) {
  py::class_<sasse::Part>(m, "Part", "One part (cluster): scores = Z^T (W^T x + c) + mu.")
      .def(py::init([](sasse::RowMatrixXf W, Eigen::VectorXf c, sasse::RowMatrixXf Z,
                       Eigen::VectorXf mu, Eigen::VectorXd lo, Eigen::VectorXd hi, Eigen::VectorXd center) {
             return sasse::Part{std::move(W), std::move(c), std::move(Z), std::move(mu),
                                std::move(lo), std::move(hi), std::move(center)};
           }),
           py::arg("W"), py::arg("c"), py::arg("Z"), py::arg("mu"), py::arg("lo"), py::arg("hi"),
           py::arg("center"))
      .def_readonly("W", &sasse::Part::W)
      .def_readonly("c", &sasse::Part::c)
      .def_readonly("Z", &sasse::Part::Z)
      .def_readonly("mu", &sasse::Part::mu)
      .def_readonly("lo", &sasse::Part::lo)
      .def_readonly("hi", &sasse::Part::hi)
      .def_readonly("center", &sasse::Part::center);

  m.def("_usable_cpus", &sasse::detail::usable_cpus,
        "CPUs this process may use (affinity mask, cgroup CPU quota): the batch pool's size.");
  m.def("_batch_threads", &sasse::Model::batch_threads, py::arg("n"), py::arg("num_threads") = 0,
        "Threads predict_batch uses for n rows.");
  m.attr("_MIN_ROWS_PER_THREAD") = sasse::Model::kMinRowsPerThread;
  m.def("_set_min_rows_per_thread", &sasse::detail::set_min_rows_per_thread, py::arg("rows"),
        "Benchmarks only: rows per batch thread (default _MIN_ROWS_PER_THREAD); returns the old value.");

  py::class_<sasse::Model>(m, "Model", "A SASSE model ready for inference (thread-safe).")
      .def(py::init([](const std::string& encoding, int bits, int dim, const std::string& storage,
                       sasse::RowMatrixXf router, std::vector<sasse::Part> parts,
                       const std::string& decoder, const std::string& rotation) {
             sasse::ModelSpec s;
             s.encoding = parse_encoding(encoding);
             s.rotation = parse_rotation(rotation);
             s.decoder = parse_decoder(decoder);
             s.bits = bits;
             s.dim = dim;
             s.storage = parse_storage(storage);
             s.router = std::move(router);
             s.parts = std::move(parts);
             return sasse::Model(std::move(s));
           }),
           py::arg("encoding"), py::arg("bits"), py::arg("dim"), py::arg("storage"),
           py::arg("router"), py::arg("parts"), py::arg("decoder") = "sign",
           py::arg("rotation") = "quaternion")
      .def("__copy__", [](const sasse::Model& mo) { return sasse::Model(mo); },
           "A copy (the C++ copy constructor): the same weights, metadata and sections.")
      .def("__deepcopy__", [](const sasse::Model& mo, const py::dict&) { return sasse::Model(mo); },
           py::arg("memo"))
      .def_static("load",
                  [](const py::object& path) {
                    const std::string p = fs_encode(path);
                    py::gil_scoped_release release;
                    return sasse::Model::load(p);
                  },
                  py::arg("path"),
                  "Load a .sasse model file (str, bytes or os.PathLike path); raises FormatError "
                  "(a ValueError) for content, OSError (FileNotFoundError, PermissionError, ...) "
                  "for a path that cannot be opened.")
      .def_static("from_bytes",
                  [](const py::bytes& b, const std::string& source) {
                    // Read the bytes object in place: it is immutable and `b` keeps it
                    // alive for the whole call, so the GIL can be released.
                    char* data = nullptr;
                    Py_ssize_t size = 0;
                    if (PyBytes_AsStringAndSize(b.ptr(), &data, &size) != 0)
                      throw py::error_already_set();
                    py::gil_scoped_release release;
                    return sasse::Model::from_bytes(reinterpret_cast<const std::uint8_t*>(data),
                                                    static_cast<std::size_t>(size), source);
                  },
                  py::arg("data"), py::arg("source") = "<bytes>")
      .def_property_readonly("metadata_json", &sasse::Model::metadata_json)
      .def_property_readonly("metadata",
                             [](const sasse::Model& mo) -> py::object {
                               if (mo.metadata_json().empty()) return py::dict();
                               return py::module_::import("json").attr("loads")(mo.metadata_json());
                             })
      .def_property_readonly("descriptor_kind",
                             [](const sasse::Model& mo) {
                               switch (mo.descriptor_kind()) {
                                 case sasse::DescriptorKind::vlad: return "vlad";
                                 case sasse::DescriptorKind::fisher: return "fisher";
                                 default: return "external";
                               }
                             })
      .def_property_readonly("extra_sections",
                             [](const sasse::Model& mo) {
                               py::dict d;
                               for (const auto& s : mo.extra_sections())
                                 d[py::str(s.tag)] = py::bytes(reinterpret_cast<const char*>(s.body.data()), s.body.size());
                               return d;
                             })
      .def_property_readonly("dim", &sasse::Model::dim)
      .def_property_readonly("num_parts", &sasse::Model::num_parts)
      .def_property_readonly("bits", &sasse::Model::bits)
      .def_property_readonly("label_dim", &sasse::Model::label_dim)
      .def_property_readonly("encoding",
                             [](const sasse::Model& mo) { return encoding_name(mo.encoding()); })
      .def_property_readonly("rotation",
                             [](const sasse::Model& mo) {
                               return sasse::find_rotation(static_cast<std::uint8_t>(mo.rotation()))->name;
                             })
      .def_property_readonly("num_components", &sasse::Model::num_components)
      .def_property_readonly("storage",
                             [](const sasse::Model& mo) {
                               return mo.storage() == WeightStorage::float16 ? "float16"
                                                                             : "float32";
                             })
      .def_property_readonly("decoder",
                             [](const sasse::Model& mo) {
                               return mo.decoder() == sasse::Decoder::range ? "range" : "sign";
                             })
      .def_property_readonly("kernel", &sasse::Model::kernel_name)
      .def_property_readonly("router",
                             [](const sasse::Model& mo) { return mo.to_spec().router; })
      .def_property_readonly("parts", [](const sasse::Model& mo) { return mo.to_spec().parts; })
      .def("rank", &sasse::Model::rank, py::arg("part"), "r of a part.")
      .def("route", &sasse::Model::route, py::arg("x"))
      .def("scores", &sasse::Model::scores, py::arg("x"), py::arg("part"))
      .def("predict",
           // Takes a plain py::array: a float32 C-contiguous vector is read in place
           // (the Eigen caster and array_t's PyArray_FromAny cost about 1 us per call,
           // a quarter of a d = 1024 prediction); anything else is converted once.
           [](const sasse::Model& mo, const py::array& x, int num_threads,
              const py::object& out) -> py::array {
             if (x.ndim() != 1 && x.ndim() != 2)
               throw py::value_error("x must have shape (" + std::to_string(mo.dim()) + ",) or (n, " +
                                     std::to_string(mo.dim()) + "), got " + std::to_string(x.ndim()) +
                                     " dimensions");
             // The converted copy, if any (a py::object: a default array_t would allocate
             // an empty numpy array on every call).
             py::object conv;
             const float* data;
             if (py::dtype::of<float>().is(x.dtype()) && (x.flags() & py::array::c_style)) {
               data = static_cast<const float*>(x.data());
             } else {
               auto c = py::array_t<float, py::array::c_style | py::array::forcecast>::ensure(x);
               if (!c) throw py::value_error("x must be convertible to float32");
               data = c.data();
               conv = std::move(c);
             }
             if (x.ndim() == 2 && x.shape(1) != mo.dim())
               throw py::value_error("x must have shape (n, " + std::to_string(mo.dim()) + "), got (" +
                                     std::to_string(x.shape(0)) + ", " + std::to_string(x.shape(1)) + ")");
             const py::ssize_t n = x.ndim() == 1 ? 1 : x.shape(0);
             double* dst = nullptr;
             if (!out.is_none()) dst = checked_out(out, x.ndim() == 1 ? -1 : n);
             if (x.ndim() == 1) {
               const sasse::Pose p = mo.predict(data, static_cast<std::size_t>(x.shape(0)));
               if (dst) {
                 std::copy(p.data(), p.data() + 7, dst);
                 return py::reinterpret_borrow<py::array>(out);
               }
               py::array_t<double> res(7);
               std::copy(p.data(), p.data() + 7, res.mutable_data());
               return res;
             }
             const Eigen::Map<const sasse::RowMatrixXf> X(data, x.shape(0), x.shape(1));
             if (dst) {
               py::gil_scoped_release release;
               mo.predict_batch_into(X, dst, num_threads);
             } else {
               py::array_t<double> res({n, static_cast<py::ssize_t>(7)});
               dst = res.mutable_data();
               {
                 py::gil_scoped_release release;
                 mo.predict_batch_into(X, dst, num_threads);
               }
               return res;
             }
             return py::reinterpret_borrow<py::array>(out);
           },
           py::arg("x"), py::arg("num_threads") = 0, py::arg("out") = py::none(),
           "Pose [qw qx qy qz tx ty tz] (7,) of one descriptor x (d,), or poses (n, 7) of the\n"
           "rows of x (n, d); float32 (other dtypes are converted).  num_threads: batch threads,\n"
           "<= 0 for the CPUs this process may use (one thread for small batches).  out: a\n"
           "writable C-contiguous float64 array of the result's shape, (7,) or (n, 7), written\n"
           "and returned (no allocation per call).")
      .def("predict_with_confidence",
           [](const sasse::Model& mo, const Eigen::Ref<const Eigen::VectorXf>& x) {
             const sasse::Prediction p = mo.predict_with_confidence(x);
             return py::make_tuple(p.pose, p.confidence);
           },
           py::arg("x"), "(pose (7,), confidence in (0, 1]) of one descriptor x (d,).")
      .def("predict_batch_with_confidence",
           [](const sasse::Model& mo, const Eigen::Ref<const sasse::RowMatrixXf>& X, int num_threads) {
             Eigen::VectorXd conf;
             sasse::PoseMatrix poses;
             {
               py::gil_scoped_release release;
               poses = mo.predict_batch_with_confidence(X, conf, num_threads);
             }
             return py::make_tuple(poses, conf);
           },
           py::arg("X"), py::arg("num_threads") = 0,
           "(poses (n, 7), confidences (n,)) of the rows of X (n, d), float32, C-contiguous.")
      .def("confidence",
           [](const sasse::Model& mo, const Eigen::Ref<const Eigen::VectorXf>& s, int part,
              double router_margin) {
             if (s.size() != mo.label_dim())
               throw py::value_error("scores must have " + std::to_string(mo.label_dim()) +
                                     " entries, got " + std::to_string(s.size()));
             if (part < 0 || part >= mo.num_parts())
               throw py::value_error("part must be in [0, " + std::to_string(mo.num_parts()) + "), got " +
                                     std::to_string(part));
             if (!(router_margin >= 0.0))
               throw py::value_error("router_margin must be >= 0 (inf for one part), got " +
                                     std::to_string(router_margin));
             if (!s.allFinite()) throw py::value_error("scores must be finite");
             return mo.confidence(s.data(), part, router_margin);
           },
           py::arg("scores"), py::arg("part"), py::arg("router_margin") = std::numeric_limits<double>::infinity(),
           "Confidence of one score row (L,) of a part, given the router margin.")
      .def("predict_batch", &sasse::Model::predict_batch, py::arg("X"),
           py::arg("num_threads") = 0, py::call_guard<py::gil_scoped_release>(),
           "Poses (n, 7) of the rows of X (n, d), float32, C-contiguous.")
      .def("decision_batch",
           [](const sasse::Model& mo, const Eigen::Ref<const sasse::RowMatrixXf>& X) {
             Eigen::VectorXi parts;
             sasse::RowMatrixXf scores;
             {
               py::gil_scoped_release release;
               mo.decision_batch(X, parts, scores);
             }
             return py::make_tuple(parts, scores);
           },
           py::arg("X"), "(parts (n,), scores (n, L)) for every row of X.")
      .def("decode_scores",
           [](const sasse::Model& mo, const Eigen::Ref<const Eigen::VectorXf>& s, int part) {
             if (s.size() != mo.label_dim())
               throw py::value_error("scores must have " + std::to_string(mo.label_dim()) +
                                     " entries, got " + std::to_string(s.size()));
             if (part < 0 || part >= mo.num_parts())
               throw py::value_error("part out of range");
             return mo.decode_scores(s.data(), part);
           },
           py::arg("scores"), py::arg("part"))
      .def("storage_bytes",
           [](const sasse::Model& mo, bool as_float64) {
             return breakdown_dict(mo.storage_bytes(as_float64));
           },
           py::arg("as_float64") = false);
}
