// sasse._bench: yardsticks for bench/ only, never imported by the library.
//
// A separate extension module, compiled with the flags of the AVX2 kernel translation
// unit (-O3 -mavx2 -mfma -mf16c where the build has them): its Eigen instantiations then
// cannot be shared by the linker with the baseline code of sasse._core.  bench/ imports
// it only where _core chose the avx2 kernels (CPUID: AVX2, FMA, F16C).
//
//   Floor:    the plain Eigen float32 query, y = W^T x + c, s = Z^T y + mu, sign decode
//             of 7 ieee half (b = 16) or single (b = 32) words; no routing, no finiteness
//             check, no safe decode: the floor a single query cannot go below.
//   ResidentGemv: W^T x + c with W resident as float32 or float16 (widened by F16C in
//             the loop), the same register-blocked axpy loop, to compare the two.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <Eigen/Core>
#include <chrono>
#include <cstdint>
#include <cstring>
#include <string>
#include <vector>

#if defined(__AVX2__) && defined(__FMA__) && defined(__F16C__)
#include <immintrin.h>
#define SASSE_BENCH_AVX2 1
#endif

namespace py = pybind11;

namespace {

using RowMatrixXf = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using FArray = py::array_t<float, py::array::c_style | py::array::forcecast>;

float half_bits_to_float(std::uint16_t h) {
  const std::uint32_t sign = static_cast<std::uint32_t>(h & 0x8000u) << 16;
  std::uint32_t exp = (h >> 10) & 0x1fu, man = h & 0x3ffu, bits;
  if (exp == 0x1f) {
    bits = sign | 0x7f800000u | (man << 13);  // Inf / NaN
  } else if (exp != 0) {
    bits = sign | ((exp + 112) << 23) | (man << 13);
  } else if (man == 0) {
    bits = sign;
  } else {  // subnormal: normalize
    int e = -1;
    do {
      ++e;
      man <<= 1;
    } while (!(man & 0x400u));
    bits = sign | static_cast<std::uint32_t>(112 - e) << 23 | ((man & 0x3ffu) << 13);
  }
  float f;
  std::memcpy(&f, &bits, 4);
  return f;
}

const float* vector_of(const py::array& x, Eigen::Index n, const char* name) {
  if (!py::dtype::of<float>().is(x.dtype()) || !(x.flags() & py::array::c_style) || x.ndim() != 1 ||
      x.shape(0) != n)
    throw py::value_error(std::string(name) + " must be a C-contiguous float32 vector of " +
                          std::to_string(n) + " elements");
  return static_cast<const float*>(x.data());
}

class Floor {
 public:
  Floor(const FArray& W, const FArray& c, const FArray& Z, const FArray& mu, int bits)
      : bits_(bits) {
    if (W.ndim() != 2 || Z.ndim() != 2 || c.ndim() != 1 || mu.ndim() != 1 || c.shape(0) != W.shape(1) ||
        Z.shape(0) != W.shape(1) || mu.shape(0) != Z.shape(1) || (bits != 16 && bits != 32) ||
        Z.shape(1) != 7 * bits)
      throw py::value_error("need W (d, r), c (r,), Z (r, 7 bits), mu (7 bits,), bits 16 or 32");
    Wt_ = Eigen::Map<const RowMatrixXf>(W.data(), W.shape(0), W.shape(1)).transpose();
    Zt_ = Eigen::Map<const RowMatrixXf>(Z.data(), Z.shape(0), Z.shape(1)).transpose();
    c_ = Eigen::Map<const Eigen::VectorXf>(c.data(), c.shape(0));
    mu_ = Eigen::Map<const Eigen::VectorXf>(mu.data(), mu.shape(0));
    y_.resize(c_.size());
    s_.resize(mu_.size());
  }
  Eigen::Index dim() const { return Wt_.cols(); }

  void run(const float* x, double* pose) {
    y_.noalias() = Wt_ * Eigen::Map<const Eigen::VectorXf>(x, dim());
    y_ += c_;
    s_.noalias() = Zt_ * y_;
    s_ += mu_;
    for (int comp = 0; comp < 7; ++comp) {
      std::uint32_t w = 0;
      const float* sc = s_.data() + comp * bits_;
      for (int j = 0; j < bits_; ++j) w = (w << 1) | (sc[j] > 0.0f ? 1u : 0u);  // MSB first
      if (bits_ == 16) {
        pose[comp] = half_bits_to_float(static_cast<std::uint16_t>(w));
      } else {
        float f;
        std::memcpy(&f, &w, 4);
        pose[comp] = f;
      }
    }
  }

 private:
  int bits_;
  RowMatrixXf Wt_, Zt_;  // r x d and L x r, row-major: the products are dot products
  Eigen::VectorXf c_, mu_, y_, s_;
};

#if defined(SASSE_BENCH_AVX2)
// out = W^T x + c for W (d x r, row-major) resident as float32 or as float16 bits:
// up to 8 vectors of 8 accumulators, one broadcast of x[k] per row (the library's
// single-query loop, kernels_avx2.cpp), loads widened by vcvtph2ps for float16.
template <bool Half, int NV>
void gemv_block(const void* Wv, int d, int ld, int col0, const float* x, __m256* acc) {
  for (int v = 0; v < NV; ++v) acc[v] = _mm256_setzero_ps();
  for (int k = 0; k < d; ++k) {
    const __m256 xb = _mm256_broadcast_ss(x + k);
    for (int v = 0; v < NV; ++v) {
      const int col = col0 + v * 8;  // rows padded with zeros to ld >= 8 ceil(r / 8)
      __m256 w;
      if (Half) {
        const auto* W = static_cast<const std::uint16_t*>(Wv) + static_cast<std::size_t>(k) * ld;
        w = _mm256_cvtph_ps(_mm_load_si128(reinterpret_cast<const __m128i*>(W + col)));
      } else {
        const auto* W = static_cast<const float*>(Wv) + static_cast<std::size_t>(k) * ld;
        w = _mm256_load_ps(W + col);
      }
      acc[v] = _mm256_fmadd_ps(w, xb, acc[v]);
    }
  }
}

// out = W^T x + c, W (d x r, rows padded to ld) resident as float32 or float16 bits:
// blocks of up to 8 vectors of accumulators (compile-time counts, so they stay in
// registers), one broadcast of x[k] per row (the library's single-query loop,
// kernels_avx2.cpp), loads widened by vcvtph2ps for float16.
template <bool Half>
void gemv(const void* Wv, int d, int r, int ld, const float* x, const float* c, float* out) {
  const int nvec = (r + 7) / 8;
  for (int v0 = 0; v0 < nvec; v0 += 8) {
    const int nv = nvec - v0 < 8 ? nvec - v0 : 8;
    __m256 acc[8];
    switch (nv) {
      case 1: gemv_block<Half, 1>(Wv, d, ld, v0 * 8, x, acc); break;
      case 2: gemv_block<Half, 2>(Wv, d, ld, v0 * 8, x, acc); break;
      case 3: gemv_block<Half, 3>(Wv, d, ld, v0 * 8, x, acc); break;
      case 4: gemv_block<Half, 4>(Wv, d, ld, v0 * 8, x, acc); break;
      case 5: gemv_block<Half, 5>(Wv, d, ld, v0 * 8, x, acc); break;
      case 6: gemv_block<Half, 6>(Wv, d, ld, v0 * 8, x, acc); break;
      case 7: gemv_block<Half, 7>(Wv, d, ld, v0 * 8, x, acc); break;
      default: gemv_block<Half, 8>(Wv, d, ld, v0 * 8, x, acc); break;
    }
    for (int v = 0; v < nv; ++v) {
      float tmp[8];
      _mm256_storeu_ps(tmp, acc[v]);
      const int col = (v0 + v) * 8;
      for (int l = 0; l < 8 && col + l < r; ++l) out[col + l] = c[col + l] + tmp[l];
    }
  }
}

// W (d x r) held as float32 or as float16 bits, rows padded with zeros to a multiple of 8
// and 32-byte aligned (the layout of the library's W), and W^T x + c through gemv<>.
class ResidentGemv {
 public:
  ResidentGemv(const FArray& W, const FArray& c, bool half) : half_(half) {
    if (W.ndim() != 2 || c.ndim() != 1 || c.shape(0) != W.shape(1))
      throw py::value_error("need W (d, r) and c (r,)");
    d_ = static_cast<int>(W.shape(0));
    r_ = static_cast<int>(W.shape(1));
    ld_ = (r_ + 7) / 8 * 8;
    c_.assign(c.data(), c.data() + r_);
    const std::size_t n = static_cast<std::size_t>(d_) * ld_;
    if (half) {
      h_.assign(n + 16, 0);
      for (int k = 0; k < d_; ++k)
        for (int j = 0; j < r_; ++j)
          hp()[static_cast<std::size_t>(k) * ld_ + j] =
              static_cast<std::uint16_t>(_cvtss_sh(W.data()[static_cast<std::size_t>(k) * r_ + j], 0));
    } else {
      f_.assign(n + 8, 0.0f);
      for (int k = 0; k < d_; ++k)
        for (int j = 0; j < r_; ++j) fp()[static_cast<std::size_t>(k) * ld_ + j] = W.data()[static_cast<std::size_t>(k) * r_ + j];
    }
    out_.resize(r_);
  }
  int dim() const { return d_; }
  const float* run(const float* x) {
    if (half_) gemv<true>(hp(), d_, r_, ld_, x, c_.data(), out_.data());
    else gemv<false>(fp(), d_, r_, ld_, x, c_.data(), out_.data());
    return out_.data();
  }
  int rank() const { return r_; }

 private:
  template <class T>
  static T* aligned32(std::vector<T>& v) {
    const auto a = reinterpret_cast<std::uintptr_t>(v.data());
    return v.data() + ((32 - a % 32) % 32) / sizeof(T);
  }
  float* fp() { return aligned32(f_); }
  std::uint16_t* hp() { return aligned32(h_); }
  bool half_;
  int d_ = 0, r_ = 0, ld_ = 0;
  std::vector<float> f_, c_, out_;
  std::vector<std::uint16_t> h_;
};
#endif

}  // namespace

// Seconds per call of run(x) inside C++, cycling through the rows of X (n, dim); the
// results are summed into a volatile so that the calls cannot be optimized away.
template <class Run>
double seconds_per_call(const FArray& X, Eigen::Index dim, int calls, Run&& run) {
  if (X.ndim() != 2 || X.shape(1) != dim || calls < 1) throw py::value_error("need X (n, d) and calls >= 1");
  float sink = 0;
  const auto t0 = std::chrono::steady_clock::now();
  for (int i = 0; i < calls; ++i) sink += run(X.data() + static_cast<std::size_t>(i % X.shape(0)) * dim);
  const auto t1 = std::chrono::steady_clock::now();
  volatile float keep = sink;
  (void)keep;
  return std::chrono::duration<double>(t1 - t0).count() / calls;
}

PYBIND11_MODULE(_bench, m) {
  m.doc() = "Benchmark yardsticks (bench/ only): the plain Eigen floor of a single query, float16 vs float32 GEMV";
#if defined(SASSE_BENCH_AVX2)
  m.attr("flags") = "avx2";
#else
  m.attr("flags") = "baseline";
#endif
  py::class_<Floor>(m, "Floor")
      .def(py::init<const FArray&, const FArray&, const FArray&, const FArray&, int>(), py::arg("W"),
           py::arg("c"), py::arg("Z"), py::arg("mu"), py::arg("bits"))
      .def("predict",
           [](Floor& f, const py::array& x) {
             const float* xp = vector_of(x, f.dim(), "x");
             py::array_t<double> out(7);
             f.run(xp, out.mutable_data());
             return out;
           },
           py::arg("x"), "The 7 sign-decoded words of one descriptor x (d,), float32, C-contiguous.")
      .def("time_loop",
           [](Floor& f, const FArray& X, int calls) {
             double pose[7];
             return seconds_per_call(X, f.dim(), calls, [&](const float* x) {
               f.run(x, pose);
               return static_cast<float>(pose[0]);
             });
           },
           py::arg("X"), py::arg("calls"),
           "Seconds per query measured inside C++, cycling through the rows of X.");
#if defined(SASSE_BENCH_AVX2)
  py::class_<ResidentGemv>(m, "ResidentGemv")
      .def(py::init<const FArray&, const FArray&, bool>(), py::arg("W"), py::arg("c"), py::arg("half"))
      .def("__call__",
           [](ResidentGemv& g, const py::array& x) {
             const float* r = g.run(vector_of(x, g.dim(), "x"));
             py::array_t<float> out(g.rank());
             std::copy(r, r + g.rank(), out.mutable_data());
             return out;
           },
           py::arg("x"), "W^T x + c (r,) of one x (d,), float32, C-contiguous.")
      .def("time_loop",
           [](ResidentGemv& g, const FArray& X, int calls) {
             return seconds_per_call(X, g.dim(), calls, [&](const float* x) { return g.run(x)[0]; });
           },
           py::arg("X"), py::arg("calls"), "Seconds per W^T x + c inside C++, cycling the rows of X.");
#endif
}
