#include <Eigen/Dense>
#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <string>
#include <vector>

#include "bindings.hpp"
#include "pose_args.hpp"
#include "sasse/landmarks.hpp"
#include "struct_binding.hpp"

namespace {

using namespace pose_args;
using FArray = py::array_t<float, py::array::c_style | py::array::forcecast>;

FArray float_rows(const py::object& h, const std::string& name, py::ssize_t cols) {
  DArray checked = dense(h, name);  // dtype check and message
  FArray a = converted<FArray>(checked, "float32", name);
  if (a.ndim() != 2 || (cols >= 0 && a.shape(1) != cols))
    throw py::value_error(name + " must have shape (n, " +
                          (cols >= 0 ? std::to_string(cols) : std::string("d")) + "), got " +
                          shape_str(a));
  return a;
}

sasse::CodeMatrix codes_of(const py::object& h) {
  py::array raw = py::array::ensure(h);
  if (!raw || raw.dtype().kind() != 'u' || raw.itemsize() != 1)
    throw py::value_error("codes must be a uint8 array");
  if (raw.ndim() != 2) throw py::value_error("codes must have shape (n, m), got " + shape_str(raw));
  auto a = converted<py::array_t<std::uint8_t, py::array::c_style | py::array::forcecast>>(raw, "uint8", "codes");
  return Eigen::Map<const sasse::CodeMatrix>(a.data(), a.shape(0), a.shape(1));
}

std::vector<std::int64_t> candidates_of(const py::object& h) {
  if (h.is_none()) return {};
  py::array raw = py::array::ensure(h);
  if (!raw || (raw.dtype().kind() != 'i' && raw.dtype().kind() != 'u') || raw.ndim() != 1)
    throw py::value_error("candidates must be None or a 1-D integer array");
  auto a = converted<py::array_t<std::int64_t, py::array::c_style | py::array::forcecast>>(raw, "int64", "candidates");
  if (a.shape(0) == 0) throw py::value_error("candidates must not be empty (None searches all)");
  return std::vector<std::int64_t>(a.data(), a.data() + a.shape(0));
}

// Landmark positions (n, 3) of a search, or an empty matrix for None.
sasse::RowMatrixX3f positions_of(const py::object& positions) {
  if (positions.is_none()) return {};
  FArray p = float_rows(positions, "positions", 3);
  return Eigen::Map<const sasse::RowMatrixX3f>(p.data(), p.shape(0), 3);
}

sasse::PqCodebook make_codebook(const py::object& centroids) {
  DArray checked = dense(centroids, "centroids");
  FArray a = converted<FArray>(checked, "float32", "centroids");
  if (a.ndim() != 3)
    throw py::value_error("centroids must have shape (m, ks, dsub), got " + shape_str(a));
  const auto m = a.shape(0), ks = a.shape(1), dsub = a.shape(2);
  const Eigen::Map<const sasse::RowMatrixXf> C(a.data(), m * ks, dsub);
  return sasse::PqCodebook(static_cast<int>(m), static_cast<int>(ks), C);
}

}  // namespace

void bind_landmarks(py::module_& parent) {
  py::module_ m = parent.def_submodule(
      "landmarks", "Landmark map: PQ descriptors, ADC 2-NN matching, pose refinement");

  py::class_<sasse::PqCodebook>(m, "PqCodebook",
                                "Product quantizer: m sub-spaces of ks centroids over dsub dims.")
      .def(py::init(&make_codebook), py::arg("centroids"),
           "centroids: (m, ks, dsub), ks <= 256.")
      .def_property_readonly("m", &sasse::PqCodebook::m)
      .def_property_readonly("ks", &sasse::PqCodebook::ks)
      .def_property_readonly("dsub", &sasse::PqCodebook::dsub)
      .def_property_readonly("dim", &sasse::PqCodebook::dim)
      .def_property_readonly("centroids",
                             [](const sasse::PqCodebook& c) {
                               py::array_t<float> out({py::ssize_t(c.m()), py::ssize_t(c.ks()),
                                                       py::ssize_t(c.dsub())});
                               std::copy(c.centroids().data(),
                                         c.centroids().data() + c.centroids().size(),
                                         out.mutable_data());
                               return out;
                             })
      .def(
          "encode",
          [](const sasse::PqCodebook& c, const py::object& X) {
            FArray a = float_rows(X, "descriptors", c.dim());
            return c.encode(Eigen::Map<const sasse::RowMatrixXf>(a.data(), a.shape(0), a.shape(1)));
          },
          py::arg("descriptors"), "Codes (n, m) uint8 of descriptors (n, dim).");

  StructBinding<sasse::RansacOptions>(m, "RansacOptions", "LO-RANSAC absolute pose settings (sasse/absolute_pose.hpp).")
      .field("max_reprojection_error", &sasse::RansacOptions::max_reprojection_error, "inlier threshold (pixels)")
      .field("min_iterations", &sasse::RansacOptions::min_iterations, "minimal samples drawn at least")
      .field("max_iterations", &sasse::RansacOptions::max_iterations, "minimal samples drawn at most")
      .field("confidence", &sasse::RansacOptions::confidence, "stop when P(all-inlier sample drawn) reaches this")
      .field("local_optimization", &sasse::RansacOptions::local_optimization, "LO step on each new best")
      .field("refine_iterations", &sasse::RansacOptions::refine_iterations, "LM iterations of the final refinement")
      .field("seed", &sasse::RansacOptions::seed, "sampling is deterministic for a given seed")
      .field("ordered_sampling", &sasse::RansacOptions::ordered_sampling,
             "PROSAC with its early exit, the rows taken best match first")
      .finish();

  StructBinding<sasse::LandmarkQueryOptions>(m, "LandmarkQueryOptions",
                                             "Matching and RANSAC settings of a landmark query (sasse/landmarks.hpp).")
      .field("ratio", &sasse::LandmarkQueryOptions::ratio, "keep a match when d1 < ratio * d2")
      .field("separation", &sasse::LandmarkQueryOptions::separation,
             "metres: the ratio test's second neighbour is this far from the first")
      .field("restrict_to_prior", &sasse::LandmarkQueryOptions::restrict_to_prior,
             "match only landmarks visible from the prior")
      .field("retry_all", &sasse::LandmarkQueryOptions::retry_all,
             "a restricted query that falls back is matched again against every landmark")
      .field("visibility_margin", &sasse::LandmarkQueryOptions::visibility_margin,
             "image border margin, fraction of width / height")
      .field("max_depth", &sasse::LandmarkQueryOptions::max_depth, "metres; landmarks farther are skipped")
      .field("image_width", &sasse::LandmarkQueryOptions::image_width, "pixels (restrict_to_prior)")
      .field("image_height", &sasse::LandmarkQueryOptions::image_height, "pixels (restrict_to_prior)")
      .field("min_inliers", &sasse::LandmarkQueryOptions::min_inliers, "fewer: fall back to the prior")
      .field("ransac", &sasse::LandmarkQueryOptions::ransac, "RansacOptions")
      .finish();

  StructBinding<sasse::LandmarkQueryResult>(m, "LandmarkQueryResult", "A landmark query's answer.")
      .field("pose", &sasse::LandmarkQueryResult::pose, "(7,) refined pose, or the prior when not refined")
      .field("refined", &sasse::LandmarkQueryResult::refined, "False: too few inliers, the prior was kept")
      .field("retried_all", &sasse::LandmarkQueryResult::retried_all,
             "the restricted query fell back and all landmarks were tried")
      .field("num_candidates", &sasse::LandmarkQueryResult::num_candidates, "landmarks searched")
      .field("num_matches", &sasse::LandmarkQueryResult::num_matches, "matches passing the ratio test")
      .field("num_inliers", &sasse::LandmarkQueryResult::num_inliers, "RANSAC inliers")
      .field("inlier_ratio", &sasse::LandmarkQueryResult::inlier_ratio, "num_inliers / num_matches")
      .field("confidence", &sasse::LandmarkQueryResult::confidence,
             "(1 - exp(-num_inliers / 20)) * inlier_ratio; 0 when not refined")
      .field("seconds_matching", &sasse::LandmarkQueryResult::seconds_matching, "seconds")
      .field("seconds_ransac", &sasse::LandmarkQueryResult::seconds_ransac, "seconds")
      .finish();

  m.attr("DEFAULT_RATIO") = sasse::LandmarkQueryOptions{}.ratio;
  m.attr("DEFAULT_SEPARATION") = sasse::LandmarkQueryOptions{}.separation;
  m.attr("DISTINCT_NEIGHBOURS") = sasse::kDistinctNeighbours;

  m.def(
      "pq_search_2nn",
      [](const sasse::PqCodebook& cb, const py::object& codes, const py::object& Q,
         const py::object& candidates, const py::object& positions, float separation) {
        const sasse::CodeMatrix C = codes_of(codes);
        FArray q = float_rows(Q, "queries", cb.dim());
        const std::vector<std::int64_t> cand = candidates_of(candidates);
        const sasse::RowMatrixX3f P = positions_of(positions);
        sasse::NeighborPairs nn;
        {
          py::gil_scoped_release release;
          nn = sasse::pq_search_2nn(cb, C,
                                    Eigen::Map<const sasse::RowMatrixXf>(q.data(), q.shape(0), q.shape(1)),
                                    cand, positions.is_none() ? nullptr : &P, separation);
        }
        return py::make_tuple(nn.index, nn.sq_distance);
      },
      py::arg("codebook"), py::arg("codes"), py::arg("queries"), py::arg("candidates") = py::none(),
      py::kw_only(), py::arg("positions") = py::none(), py::arg("separation") = 0.0f,
      "ADC 2-NN: (index (q, 2) int64, squared distance (q, 2) float32) of queries among\n"
      "coded landmarks (n, m); candidates: None (all) or landmark indices.  Index -1 and\n"
      "distance inf when fewer than two candidates.  separation > 0 (metres, with the\n"
      "landmark positions (n, 3)): the second is the nearest landmark that far from the\n"
      "first, among the 8 nearest (the 8th stands in when none is).");

  m.def(
      "from_model",
      [](const sasse::Model& model) -> py::object {
        auto s = sasse::landmarks_from_model(model);
        if (!s) return py::none();
        py::dict d;
        d["K"] = Eigen::Vector4d(s->K.fx, s->K.fy, s->K.cx, s->K.cy);
        d["width"] = s->width;
        d["height"] = s->height;
        d["feature_kind"] = s->feature_kind;
        d["max_features"] = s->max_features;
        d["map"] = py::cast(std::move(s->map));
        d["camera"] = py::cast(*s->camera);
        return d;
      },
      py::arg("model"),
      "The model's landmark map parsed in C++ (sasse::landmarks_from_model): None without an\n"
      "LMKS section, else a dict map (LandmarkMap), K (4,) [fx, fy, cx, cy], width, height,\n"
      "feature_kind, max_features, camera (the whole mapping camera, sasse._core.camera.Camera).\n"
      "Raises ValueError naming the section and byte offset.");

  py::class_<sasse::LandmarkMap>(m, "LandmarkMap", "Landmark positions with PQ descriptor codes.")
      .def(py::init([](const py::object& positions, const py::object& codes,
                       const sasse::PqCodebook& cb) {
             FArray p = float_rows(positions, "positions", 3);
             return sasse::LandmarkMap(
                 Eigen::Map<const sasse::RowMatrixX3f>(p.data(), p.shape(0), 3), codes_of(codes), cb);
           }),
           py::arg("positions"), py::arg("codes"), py::arg("codebook"),
           "positions: (n, 3) world metres; codes: (n, m) uint8.")
      .def("__len__", &sasse::LandmarkMap::size)
      .def_property_readonly("positions", &sasse::LandmarkMap::positions)
      .def_property_readonly("codes", &sasse::LandmarkMap::codes)
      .def_property_readonly("codebook", &sasse::LandmarkMap::codebook)
      .def(
          "visible",
          [](const sasse::LandmarkMap& lm, const py::object& prior, const py::object& K, int width,
             int height, double margin, double max_depth) {
            const auto v = lm.visible(pose_of(prior), intrinsics(K), width, height, margin, max_depth);
            py::array_t<std::int64_t> out(static_cast<py::ssize_t>(v.size()));
            std::copy(v.begin(), v.end(), out.mutable_data());
            return out;
          },
          py::arg("prior"), py::arg("K"), py::arg("width"), py::arg("height"),
          py::arg("margin") = 0.5, py::arg("max_depth") = 50.0,
          "Indices of landmarks projecting within the image grown by margin*(width, height),\n"
          "at depth (0, max_depth] from the prior pose (7,).")
      .def(
          "localize",
          [](const sasse::LandmarkMap& lm, const py::object& kp_in, const py::object& desc_in,
             const py::object& K_in, const py::object& prior_in, const py::object& options) {
            DArray kp = rows_of(kp_in, "keypoints", 2);
            FArray desc = float_rows(desc_in, "descriptors", -1);
            const sasse::CameraIntrinsics K = intrinsics(K_in);
            const sasse::Pose prior = pose_of(prior_in);
            const sasse::LandmarkQueryOptions opt =
                options.is_none() ? sasse::LandmarkQueryOptions{} : options.cast<sasse::LandmarkQueryOptions>();
            const Eigen::Map<const sasse::RowMatrixX2d> u(kp.data(), kp.shape(0), 2);
            const Eigen::Map<const sasse::RowMatrixXf> D(desc.data(), desc.shape(0), desc.shape(1));
            py::gil_scoped_release release;
            return lm.localize(u, D, K, prior, opt);
          },
          py::arg("keypoints"), py::arg("descriptors"), py::arg("K"), py::arg("prior"),
          py::arg("options") = py::none(),
          "Refine the prior pose (7,) from keypoints (q, 2) pixels and descriptors (q, d):\n"
          "ADC 2-NN + ratio test, the second neighbour at least `separation` metres from the\n"
          "first, among the landmarks visible from the prior when options.restrict_to_prior\n"
          "(options.image_width / image_height are then required; with retry_all a restricted\n"
          "query that falls back is matched again against all of them), LO-RANSAC P3P, LM.\n"
          "options: a LandmarkQueryOptions (None: its defaults).  Returns a LandmarkQueryResult\n"
          "(pose is the prior when not refined).");
  // ---- binary descriptors: raw bits, Hamming 2-NN (cpp/src/binary_landmarks.cpp)
  auto lm_class = py::reinterpret_borrow<py::class_<sasse::LandmarkMap>>(m.attr("LandmarkMap"));
  lm_class
      .def_static(
          "binary",
          [](const py::object& positions, const py::object& bits) {
            FArray p = float_rows(positions, "positions", 3);
            return sasse::LandmarkMap::binary(Eigen::Map<const sasse::RowMatrixX3f>(p.data(), p.shape(0), 3),
                                              codes_of(bits));
          },
          py::arg("positions"), py::arg("bits"),
          "A map of binary descriptors: positions (n, 3) world metres, bits (n, m) uint8\n"
          "packed (numpy.packbits order).  Queries give the D = 8 m bits as 0 / 1 floats and\n"
          "are matched by Hamming 2-NN.")
      .def_property_readonly("is_binary", &sasse::LandmarkMap::is_binary)
      .def_property_readonly("dim", &sasse::LandmarkMap::dim);
  m.def(
      "pack_bits",
      [](const py::object& bits) {
        FArray b = float_rows(bits, "bits", -1);
        return sasse::pack_bits(Eigen::Map<const sasse::RowMatrixXf>(b.data(), b.shape(0), b.shape(1)));
      },
      py::arg("bits"), "Bits (n, D) of 0 / 1 packed to (n, D / 8) uint8, as numpy.packbits(axis=1).");
  m.def(
      "hamming_search_2nn",
      [](const py::object& codes, const py::object& Q, const py::object& candidates, const py::object& positions,
         float separation) {
        const sasse::CodeMatrix C = codes_of(codes);
        const sasse::CodeMatrix q = codes_of(Q);
        const std::vector<std::int64_t> cand = candidates_of(candidates);
        const sasse::RowMatrixX3f P = positions_of(positions);
        sasse::NeighborPairs nn;
        {
          py::gil_scoped_release release;
          nn = sasse::hamming_search_2nn(C, q, cand, positions.is_none() ? nullptr : &P, separation);
        }
        return py::make_tuple(nn.index, nn.sq_distance);
      },
      py::arg("codes"), py::arg("queries"), py::arg("candidates") = py::none(), py::kw_only(),
      py::arg("positions") = py::none(), py::arg("separation") = 0.0f,
      "Hamming 2-NN: (index (q, 2) int64, Hamming distance (q, 2) float32) of packed queries\n"
      "(q, m) uint8 among packed landmarks (n, m); candidates and separation as pq_search_2nn.");
}
