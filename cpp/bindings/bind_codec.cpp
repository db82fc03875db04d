#include <pybind11/numpy.h>

#include <algorithm>
#include <string>
#include <vector>

#include "../src/kernels.hpp"
#include "bindings.hpp"
#include "sasse/codec.hpp"
#include "sasse/encoding.hpp"

namespace {

template <class In, class Out, class F>
py::array_t<Out> map_array(const py::array_t<In, py::array::c_style | py::array::forcecast>& a,
                           F f) {
  py::array_t<Out> out(a.request().shape);
  const In* src = a.data();
  Out* dst = out.mutable_data();
  const auto n = static_cast<std::size_t>(a.size());
  {
    py::gil_scoped_release release;
    for (std::size_t i = 0; i < n; ++i) dst[i] = f(src[i]);
  }
  return out;
}

const sasse::detail::Kernels& kernels_by_name(const std::string& name) {
  if (name == "portable") return sasse::detail::portable_kernels();
  if (name == "avx2") {
    if (const auto* k = sasse::detail::avx2_kernels()) return *k;
    throw py::value_error("kernel set 'avx2' is not available on this CPU/build");
  }
  if (name == "best") return sasse::detail::best_kernels();
  throw py::value_error("kernel must be 'portable', 'avx2' or 'best', got '" + name + "'");
}

}  // namespace

void bind_codec(py::module_& m) {
  m.def(
      "encodings",
      []() {
        py::list rows;
        for (const sasse::EncodingInfo& e : sasse::kEncodings) {
          py::list bits;
          py::dict widths;
          for (int b = e.bits.min; b <= e.bits.max; ++b)
            if (sasse::valid_bits(e, b)) {
              bits.append(b);
              widths[py::int_(b)] = e.label_width(b);
            }
          py::dict row;
          row["name"] = e.name;
          row["code"] = static_cast<int>(e.code);
          row["valid_bits"] = py::tuple(bits);
          row["bits_rule"] = sasse::bits_rule_text(e);
          row["label_width"] = widths;
          row["words"] = e.word_value != nullptr;
          row["range_decoder"] = e.word_range != nullptr;
          rows.append(row);
        }
        return rows;
      },
      "The encoding table (sasse/encoding.hpp), one dict per row in code order: name, code "
      "(the file's encoding byte), valid_bits, bits_rule, label_width (labels per component "
      "for each valid b), words (decodes b-bit words), range_decoder (range differs from sign).");
  m.def(
      "rotations",
      []() {
        py::list rows;
        for (const sasse::RotationInfo& r : sasse::kRotations) {
          py::dict row;
          row["name"] = r.name;
          row["code"] = static_cast<int>(r.code);
          row["components"] = r.components;
          rows.append(row);
        }
        return rows;
      },
      "The rotation table (sasse/encoding.hpp, kRotations), one dict per row in code order: "
      "name, code (the file's rotation byte), components (rotation values per pose; a pose "
      "has 3 more).");
  m.def(
      "decode_rotation",
      [](const std::string& name, const py::array_t<double, py::array::c_style | py::array::forcecast>& r,
         const py::array_t<double, py::array::c_style | py::array::forcecast>& fallback) {
        const sasse::RotationInfo* row = sasse::find_rotation(name);
        if (!row) throw py::value_error("rotation must be " + sasse::rotation_names_text() + ", got '" + name + "'");
        const py::ssize_t c = row->components;
        if (r.ndim() != 2 || r.shape(1) != c)
          throw py::value_error("r must have shape (n, " + std::to_string(c) + ")");
        if (fallback.ndim() != 1 || fallback.shape(0) != c)
          throw py::value_error("fallback must have shape (" + std::to_string(c) + ",)");
        py::array_t<double> out({r.shape(0), py::ssize_t{4}});
        double* o = out.mutable_data();
        for (py::ssize_t i = 0; i < r.shape(0); ++i) row->to_quaternion(r.data(i, 0), fallback.data(), o + 4 * i);
        return out;
      },
      py::arg("rotation"), py::arg("r"), py::arg("fallback"),
      "Unit quaternions (n, 4), qw >= 0, of rotation values r (n, components) as the model "
      "decodes them (renormalized, or projected onto SO(3)); fallback where r is degenerate.");
  m.def(
      "nearest_rotation",
      [](const py::array_t<double, py::array::c_style | py::array::forcecast>& M) {
        if (M.ndim() != 3 || M.shape(1) != 3 || M.shape(2) != 3)
          throw py::value_error("M must have shape (n, 3, 3)");
        py::array_t<double> out({M.shape(0), py::ssize_t{3}, py::ssize_t{3}});
        for (py::ssize_t i = 0; i < M.shape(0); ++i) sasse::nearest_rotation(M.data(i, 0, 0), out.mutable_data(i, 0, 0));
        return out;
      },
      py::arg("M"), "The rotations (n, 3, 3) nearest (Frobenius) to M, det +1 (3x3 JacobiSVD).");
  m.def("half_to_float",
        [](const py::array_t<std::uint16_t, py::array::c_style | py::array::forcecast>& a) {
          return map_array<std::uint16_t, float>(a, sasse::half_to_float);
        },
        py::arg("bits"), "binary16 bit patterns (uint16) -> float32, elementwise.");
  m.def("float_to_half",
        [](const py::array_t<float, py::array::c_style | py::array::forcecast>& a) {
          return map_array<float, std::uint16_t>(a, sasse::float_to_half);
        },
        py::arg("values"), "float32 -> binary16 bit patterns, round to nearest even.");
  m.def("bits_to_float",
        [](const py::array_t<std::uint32_t, py::array::c_style | py::array::forcecast>& a) {
          return map_array<std::uint32_t, float>(a, sasse::bits_to_float);
        },
        py::arg("bits"));
  m.def("bits_to_double",
        [](const py::array_t<std::uint64_t, py::array::c_style | py::array::forcecast>& a) {
          return map_array<std::uint64_t, double>(a, sasse::bits_to_double);
        },
        py::arg("bits"));
  m.def("classify_half",
        [](const py::array_t<std::uint16_t, py::array::c_style | py::array::forcecast>& a) {
          return map_array<std::uint16_t, std::uint8_t>(
              a, [](std::uint16_t h) { return static_cast<std::uint8_t>(sasse::classify_half(h)); });
        },
        py::arg("bits"), "0 zero, 1 subnormal, 2 normal, 3 infinite, 4 nan.");
  m.def("gray_to_binary",
        [](const py::array_t<std::uint64_t, py::array::c_style | py::array::forcecast>& a) {
          return map_array<std::uint64_t, std::uint64_t>(a, sasse::gray_to_binary);
        },
        py::arg("gray"));
  m.def("decode_ieee_word", &sasse::decode_ieee_word, py::arg("word"), py::arg("bits"));
  m.def("decode_gray_word", &sasse::decode_gray_word, py::arg("word"), py::arg("bits"),
        py::arg("lo"), py::arg("hi"));
  m.def(
      "decode_thermometer",
      [](const py::array_t<float, py::array::c_style | py::array::forcecast>& scores, int bits, double lo,
         double hi) {
        if (scores.ndim() != 1 || scores.shape(0) != bits)
          throw py::value_error("scores must have " + std::to_string(bits) + " entries (bits), got shape (" +
                                std::to_string(scores.ndim() ? scores.shape(0) : 0) + ")");
        return sasse::decode_thermometer(scores.data(), bits, lo, hi);
      },
      py::arg("scores"), py::arg("bits"), py::arg("lo"), py::arg("hi"),
      "lo + (hi - lo) * (number of scores > 0) / bits.");

  // Kernel access for tests: compare each kernel set with a float64 product.
  m.def("_kernel_names", []() {
    py::list names;
    names.append("portable");
    if (sasse::detail::avx2_kernels()) names.append("avx2");
    return names;
  });
  m.def("_kernel_gemm",
        [](const py::array_t<float, py::array::c_style | py::array::forcecast>& B,
           const py::array_t<float, py::array::c_style | py::array::forcecast>& X,
           const py::array_t<float, py::array::c_style | py::array::forcecast>& bias,
           const std::string& kernel) {
          if (B.ndim() != 2 || X.ndim() != 2 || bias.ndim() != 1 || X.shape(1) != B.shape(0) ||
              bias.shape(0) != B.shape(1))
            throw py::value_error("need B (n, m), X (q, n), bias (m,)");
          const auto& K = kernels_by_name(kernel);
          const int n = static_cast<int>(B.shape(0)), m_ = static_cast<int>(B.shape(1)),
                    q = static_cast<int>(X.shape(0));
          py::array_t<float> out({X.shape(0), B.shape(1)});
          K.gemm(B.data(), static_cast<std::size_t>(m_), n, m_, X.data(),
                 static_cast<std::size_t>(n), q, bias.data(), out.mutable_data(),
                 static_cast<std::size_t>(m_));
          return out;
        },
        py::arg("B"), py::arg("X"), py::arg("bias"), py::arg("kernel"),
        "X @ B + bias through one kernel set ('portable' or 'avx2'), for tests.");
  m.def("_kernel_dot",
        [](const py::array_t<float, py::array::c_style | py::array::forcecast>& A,
           const py::array_t<float, py::array::c_style | py::array::forcecast>& x,
           const py::array_t<float, py::array::c_style | py::array::forcecast>& bias,
           const std::string& kernel) {
          if (A.ndim() != 2 || x.ndim() != 1 || bias.ndim() != 1 || x.shape(0) != A.shape(1) ||
              bias.shape(0) != A.shape(0))
            throw py::value_error("need A (m, n), x (n,), bias (m,)");
          const auto& K = kernels_by_name(kernel);
          const int m_ = static_cast<int>(A.shape(0)), n = static_cast<int>(A.shape(1));
          py::array_t<float> out(A.shape(0));
          K.dot(A.data(), static_cast<std::size_t>(n), m_, n, x.data(), bias.data(), out.mutable_data());
          return out;
        },
        py::arg("A"), py::arg("x"), py::arg("bias"), py::arg("kernel"),
        "A @ x + bias (the router's dot products) through one kernel set, for tests.");
  m.def("_kernel_half_to_float",
        [](const py::array_t<std::uint16_t, py::array::c_style | py::array::forcecast>& a,
           const std::string& kernel) {
          const auto& K = kernels_by_name(kernel);
          py::array_t<float> out(a.request().shape);
          K.half_to_float(a.data(), out.mutable_data(), static_cast<std::size_t>(a.size()));
          return out;
        },
        py::arg("bits"), py::arg("kernel"));
}
