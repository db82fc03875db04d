#include <Eigen/Dense>
#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <string>
#include <vector>

#include "bindings.hpp"
#include "pose_args.hpp"
#include "sasse/landmarks.hpp"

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

sasse::PqCodebook make_codebook(const py::object& centroids) {
  DArray checked = dense(centroids, "centroids");
  FArray a = converted<FArray>(checked, "float32", "centroids");
  if (a.ndim() != 3)
    throw py::value_error("centroids must have shape (m, ks, dsub), got " + shape_str(a));
  const auto m = a.shape(0), ks = a.shape(1), dsub = a.shape(2);
  const Eigen::Map<const sasse::RowMatrixXf> C(a.data(), m * ks, dsub);
  return sasse::PqCodebook(static_cast<int>(m), static_cast<int>(ks), C);
}

sasse::Pose pose_of(const py::object& h) {
  DArray a = dense(h, "prior");
  if (a.ndim() != 1 || a.shape(0) != 7)
    throw py::value_error("prior must have shape (7,) [qw qx qy qz tx ty tz], got " + shape_str(a));
  return Eigen::Map<const sasse::Pose>(a.data());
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
        sasse::RowMatrixX3f P;
        if (!positions.is_none()) {
          FArray p = float_rows(positions, "positions", 3);
          P = Eigen::Map<const sasse::RowMatrixX3f>(p.data(), p.shape(0), 3);
        }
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
             const py::object& K_in, const py::object& prior_in, float ratio, float separation,
             bool restrict_to_prior, bool retry_all, py::object image_size, double margin, double max_depth,
             int min_inliers, double threshold, int max_iterations, std::uint64_t seed) {
            DArray kp = rows_of(kp_in, "keypoints", 2);
            FArray desc = float_rows(desc_in, "descriptors", -1);
            const sasse::CameraIntrinsics K = intrinsics(K_in);
            const sasse::Pose prior = pose_of(prior_in);
            sasse::LandmarkQueryOptions opt;
            opt.ratio = ratio;
            opt.separation = separation;
            opt.restrict_to_prior = restrict_to_prior;
            opt.retry_all = retry_all;
            if (!image_size.is_none()) {
              const auto wh = image_size.cast<std::pair<int, int>>();
              opt.image_width = wh.first;
              opt.image_height = wh.second;
            }
            opt.visibility_margin = margin;
            opt.max_depth = max_depth;
            opt.min_inliers = min_inliers;
            opt.ransac.max_reprojection_error = threshold;
            opt.ransac.max_iterations = max_iterations;
            opt.ransac.min_iterations = std::min(opt.ransac.min_iterations, max_iterations);
            opt.ransac.seed = seed;
            sasse::LandmarkQueryResult r;
            {
              const Eigen::Map<const sasse::RowMatrixX2d> u(kp.data(), kp.shape(0), 2);
              const Eigen::Map<const sasse::RowMatrixXf> D(desc.data(), desc.shape(0), desc.shape(1));
              py::gil_scoped_release release;
              r = lm.localize(u, D, K, prior, opt);
            }
            py::dict d;
            d["pose"] = Eigen::VectorXd(r.pose);
            d["refined"] = r.refined;
            d["retried_all"] = r.retried_all;
            d["num_candidates"] = r.num_candidates;
            d["num_matches"] = r.num_matches;
            d["num_inliers"] = r.num_inliers;
            d["inlier_ratio"] = r.inlier_ratio;
            d["confidence"] = r.confidence;
            d["seconds_matching"] = r.seconds_matching;
            d["seconds_ransac"] = r.seconds_ransac;
            return d;
          },
          py::arg("keypoints"), py::arg("descriptors"), py::arg("K"), py::arg("prior"),
          py::kw_only(), py::arg("ratio") = sasse::LandmarkQueryOptions{}.ratio,
          py::arg("separation") = sasse::LandmarkQueryOptions{}.separation,
          py::arg("restrict_to_prior") = true, py::arg("retry_all") = sasse::LandmarkQueryOptions{}.retry_all,
          py::arg("image_size") = py::none(), py::arg("margin") = 0.5,
          py::arg("max_depth") = 50.0, py::arg("min_inliers") = 12, py::arg("threshold") = 4.0,
          py::arg("max_iterations") = 10000, py::arg("seed") = 0,
          "Refine the prior pose (7,) from keypoints (q, 2) pixels and descriptors (q, d):\n"
          "ADC 2-NN + ratio test, the second neighbour at least `separation` metres from the\n"
          "first, among the landmarks visible from the prior when restrict_to_prior\n"
          "(image_size = (width, height) is then required; with retry_all a restricted query\n"
          "that falls back is matched again against all of them), LO-RANSAC P3P, LM.\n"
          "Returns a dict: pose (the prior when not refined), refined, retried_all,\n"
          "num_candidates, num_matches, num_inliers, inlier_ratio, confidence,\n"
          "seconds_matching, seconds_ransac.");
}
