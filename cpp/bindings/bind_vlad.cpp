#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <string>

#include "bindings.hpp"
#include "sasse/vlad.hpp"
#include "../src/vlad_kernels.hpp"

namespace {

using sasse::RowMatrixXf;

void check_local(const Eigen::Ref<const RowMatrixXf>& X, int D) {
  if (X.rows() > 0 && X.cols() != D)
    throw py::value_error("local descriptors must have shape (n, " + std::to_string(D) + "), got (" +
                          std::to_string(X.rows()) + ", " + std::to_string(X.cols()) + ")");
}

}  // namespace

void bind_vlad(py::module_& m) {
  py::class_<sasse::VladOptions>(m, "VladOptions", "VLAD post-processing steps (in this order).")
      .def(py::init([](bool intra, bool power, bool l2) { return sasse::VladOptions{intra, power, l2}; }),
           py::arg("intra_norm") = true, py::arg("power_norm") = true, py::arg("l2_norm") = true)
      .def_readonly("intra_norm", &sasse::VladOptions::intra_norm)
      .def_readonly("power_norm", &sasse::VladOptions::power_norm)
      .def_readonly("l2_norm", &sasse::VladOptions::l2_norm);

  m.def("vlad_aggregate",
        [](const Eigen::Ref<const RowMatrixXf>& X, const Eigen::Ref<const RowMatrixXf>& C,
           bool intra_norm, bool power_norm, bool l2_norm) {
          if (C.rows() < 1 || C.cols() < 1)
            throw py::value_error("codebook must have shape (K, D) with K, D >= 1, got (" +
                                  std::to_string(C.rows()) + ", " + std::to_string(C.cols()) + ")");
          check_local(X, static_cast<int>(C.cols()));
          Eigen::VectorXf out(C.size());
          {
            py::gil_scoped_release release;
            sasse::vlad_aggregate(X.data(), static_cast<std::size_t>(X.rows()), C.data(),
                                  static_cast<int>(C.rows()), static_cast<int>(C.cols()),
                                  {intra_norm, power_norm, l2_norm}, out.data());
          }
          return out;
        },
        py::arg("X"), py::arg("codebook"), py::arg("intra_norm") = true, py::arg("power_norm") = true,
        py::arg("l2_norm") = true,
        "VLAD (K*D,) of local descriptors X (n, D) against codebook (K, D), float32 C-contiguous.");

  // Kernel access for tests: the AVX2 kernel against the scalar reference.
  m.def("_vlad_kernels", []() {
    py::list names;
    names.append("scalar");
    if (sasse::detail::vlad_accumulate_avx2()) names.append("avx2");
    return names;
  });
  m.def("_vlad_accumulate",
        [](const std::string& kernel, const Eigen::Ref<const RowMatrixXf>& X,
           const Eigen::Ref<const RowMatrixXf>& C) {
          sasse::detail::VladAccumulateFn f = sasse::detail::vlad_accumulate_scalar;
          if (kernel == "avx2") {
            f = sasse::detail::vlad_accumulate_avx2();
            if (!f) throw py::value_error("the avx2 VLAD kernel is not available here");
            if (C.cols() % 8) throw py::value_error("the avx2 VLAD kernel needs D % 8 == 0, got D = " +
                                                    std::to_string(C.cols()));
          } else if (kernel != "scalar") {
            throw py::value_error("kernel must be 'scalar' or 'avx2', got '" + kernel + "'");
          }
          check_local(X, static_cast<int>(C.cols()));
          const Eigen::VectorXf hn = -0.5f * C.rowwise().squaredNorm();
          RowMatrixXf out = RowMatrixXf::Zero(C.rows(), C.cols());
          f(X.data(), static_cast<std::size_t>(X.rows()), C.data(), hn.data(), static_cast<int>(C.rows()),
            static_cast<int>(C.cols()), out.data());
          return out;
        },
        py::arg("kernel"), py::arg("X"), py::arg("codebook"),
        "Unnormalized residual sums (K, D) through one kernel, for tests.");

  py::class_<sasse::VladEncoder>(m, "VladEncoder", "A VLAD codebook with its options (thread-safe).")
      .def(py::init([](RowMatrixXf C, bool intra, bool power, bool l2, std::uint32_t local, int max_features,
                       int orb_levels) {
             return sasse::VladEncoder(std::move(C), {intra, power, l2}, local, max_features, orb_levels);
           }),
           py::arg("codebook"), py::arg("intra_norm") = true, py::arg("power_norm") = true,
           py::arg("l2_norm") = true, py::arg("local") = 0, py::arg("max_features") = 0,
           py::arg("orb_levels") = 8)
      .def_static("from_section",
                  [](const py::bytes& b) {
                    const std::string s = b;
                    return sasse::VladEncoder::from_section(
                        reinterpret_cast<const std::uint8_t*>(s.data()), s.size());
                  },
                  py::arg("body"))
      .def_static("from_model", &sasse::VladEncoder::from_model, py::arg("model"))
      .def("to_section",
           [](const sasse::VladEncoder& e) {
             const auto v = e.to_section();
             return py::bytes(reinterpret_cast<const char*>(v.data()), v.size());
           })
      .def_property_readonly("codebook", &sasse::VladEncoder::codebook)
      .def_property_readonly("num_clusters", &sasse::VladEncoder::num_clusters)
      .def_property_readonly("local_dim", &sasse::VladEncoder::local_dim)
      .def_property_readonly("dim", &sasse::VladEncoder::dim)
      .def_property_readonly("intra_norm", [](const sasse::VladEncoder& e) { return e.options().intra_norm; })
      .def_property_readonly("power_norm", [](const sasse::VladEncoder& e) { return e.options().power_norm; })
      .def_property_readonly("l2_norm", [](const sasse::VladEncoder& e) { return e.options().l2_norm; })
      .def_property_readonly("local", [](const sasse::VladEncoder& e) { return static_cast<int>(e.local_kind()); })
      .def_property_readonly("max_features", &sasse::VladEncoder::max_features)
      .def_property_readonly("orb_levels", &sasse::VladEncoder::orb_levels)
      .def("encode",
           [](const sasse::VladEncoder& e, const Eigen::Ref<const RowMatrixXf>& X) {
             check_local(X, e.local_dim());
             Eigen::VectorXf out(e.dim());
             // Small inputs (one image) are faster without the GIL round trip.
             if (X.rows() >= 4096) {
               py::gil_scoped_release release;
               e.encode(X.data(), static_cast<std::size_t>(X.rows()), out.data());
             } else {
               e.encode(X.data(), static_cast<std::size_t>(X.rows()), out.data());
             }
             return out;
           },
           py::arg("X"), "VLAD (K*D,) of local descriptors X (n, D), float32 C-contiguous.");
}
