#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <string>
#include <vector>

#include "bindings.hpp"
#include "sasse/decode.hpp"

namespace {

using FloatArray = py::array_t<float, py::array::c_style | py::array::forcecast>;

// One component's scores: a 1-D float32 array of exactly `bits` entries.
const float* component_scores(const FloatArray& s, int bits) {
  if (bits < 1 || bits > 64) throw py::value_error("bits must be in [1, 64], got " + std::to_string(bits));
  if (s.ndim() != 1 || s.shape(0) != bits)
    throw py::value_error("scores must have shape (" + std::to_string(bits) + ",), got " +
                          std::to_string(s.ndim()) + "-D array of " + std::to_string(s.size()) + " entries");
  return s.data();
}

std::uint64_t check_word(std::uint64_t w, int bits, const char* name) {
  if (bits < 64 && (w >> bits) != 0)
    throw py::value_error(std::string(name) + " must fit in " + std::to_string(bits) + " bits, got " +
                          std::to_string(w));
  return w;
}

}  // namespace

void bind_decode(py::module_& m) {
  m.def("ieee_word_range",
        [](double lo, double hi, int bits) {
          const sasse::WordRange r = sasse::ieee_word_range(lo, hi, bits);
          std::vector<std::pair<std::uint64_t, std::uint64_t>> out;
          for (int i = 0; i < r.count; ++i) out.emplace_back(r.intervals[i].first, r.intervals[i].last);
          return out;
        },
        py::arg("lo"), py::arg("hi"), py::arg("bits"),
        "Word intervals [(first, last), ...] (1 or 2) of the b-bit IEEE words with a value "
        "in [lo, hi] rounded outward.");
  m.def("word_score",
        [](const FloatArray& s, int bits, std::uint64_t word) {
          const float* p = component_scores(s, bits);
          return sasse::word_score(p, bits, check_word(word, bits, "word"));
        },
        py::arg("scores"), py::arg("bits"), py::arg("word"));
  m.def("best_word_in_interval",
        [](const FloatArray& s, int bits, std::uint64_t first, std::uint64_t last) {
          const float* p = component_scores(s, bits);
          check_word(first, bits, "first");
          check_word(last, bits, "last");
          if (first > last)
            throw py::value_error("interval needs first <= last, got [" + std::to_string(first) + ", " +
                                  std::to_string(last) + "]");
          double score = 0.0;
          const std::uint64_t w = sasse::best_word_in_interval(p, bits, {first, last}, &score);
          return py::make_tuple(w, score);
        },
        py::arg("scores"), py::arg("bits"), py::arg("first"), py::arg("last"),
        "(word, score): the word of highest bit score in [first, last], ties to the smallest.");
  m.def("best_word_in_range",
        [](const FloatArray& s, double lo, double hi, int bits) {
          const sasse::WordRange r = sasse::ieee_word_range(lo, hi, bits);
          return sasse::best_word_in_range(component_scores(s, bits), bits, r);
        },
        py::arg("scores"), py::arg("lo"), py::arg("hi"), py::arg("bits"),
        "The range decoder's word for one ieee component with training range [lo, hi].");
}
