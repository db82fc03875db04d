#include <Eigen/Dense>
#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <string>

#include "bindings.hpp"
#include "pose_args.hpp"
#include "sasse/localizer.hpp"
#include "struct_binding.hpp"

namespace {

using namespace pose_args;
using FArray = py::array_t<float, py::array::c_style | py::array::forcecast>;

FArray float_array(const py::object& h, const std::string& name) {
  DArray checked = dense(h, name);  // dtype check and message
  return converted<FArray>(checked, "float32", name);
}

FArray descriptor_rows(const py::object& h) {
  FArray a = float_array(h, "descriptors");
  if (a.ndim() != 2) throw py::value_error("descriptors must have shape (n, D), got " + shape_str(a));
  return a;
}

FArray global_descriptor(const py::object& h, int d) {
  FArray a = float_array(h, "x");
  if (a.ndim() != 1 || a.shape(0) != d)
    throw py::value_error("x must have shape (" + std::to_string(d) + ",), got " + shape_str(a));
  return a;
}

sasse::LocalizerOptions options_of(const py::object& h) {
  return h.is_none() ? sasse::LocalizerOptions{} : h.cast<sasse::LocalizerOptions>();
}

const sasse::Camera* camera_of(const py::object& h) {
  return h.is_none() ? nullptr : &h.cast<const sasse::Camera&>();
}

}  // namespace

void bind_localizer(py::module_& m) {
  StructBinding<sasse::LocalizerOptions>(m, "LocalizerOptions", "What a query does (sasse/localizer.hpp).")
      .field("refine", &sasse::LocalizerOptions::refine, "refine with the landmark map when the file has one")
      .field("landmarks", &sasse::LocalizerOptions::landmarks,
             "LandmarkQueryOptions; image_width / image_height 0: the mapping camera's size")
      .finish();

  StructBinding<sasse::LocalizationResult>(m, "LocalizationResult",
                                           "One query's answer; poses (7,) [qw qx qy qz tx ty tz] camera-to-world.")
      .field("pose", &sasse::LocalizationResult::pose, "(7,) refined pose, or the prior when not refined")
      .field("prior", &sasse::LocalizationResult::prior, "(7,) SASSE's pose")
      .field("prior_confidence", &sasse::LocalizationResult::prior_confidence, "SASSE's confidence in (0, 1]")
      .field("refined", &sasse::LocalizationResult::refined, "False: no map, refine off, or too few inliers")
      .field("retried_all", &sasse::LocalizationResult::retried_all,
             "the prior-restricted match fell back and all landmarks were tried")
      .field("num_candidates", &sasse::LocalizationResult::num_candidates, "landmarks searched")
      .field("num_matches", &sasse::LocalizationResult::num_matches, "matches passing the ratio test")
      .field("num_inliers", &sasse::LocalizationResult::num_inliers, "RANSAC inliers")
      .field("inlier_ratio", &sasse::LocalizationResult::inlier_ratio, "num_inliers / num_matches")
      .field("confidence", &sasse::LocalizationResult::confidence, "the refinement's confidence; 0 when not refined")
      .field("tracked", &sasse::LocalizationResult::tracked,
             "Tracker.track: the prior was the previous frame's refined pose (no SASSE prior)")
      .field("seconds_features", &sasse::LocalizationResult::seconds_features,
             "local features: extraction and the keypoints' camera mapping")
      .field("seconds_descriptor", &sasse::LocalizationResult::seconds_descriptor, "global descriptor")
      .field("seconds_prior", &sasse::LocalizationResult::seconds_prior, "SASSE prior")
      .field("seconds_matching", &sasse::LocalizationResult::seconds_matching, "landmark matching")
      .field("seconds_ransac", &sasse::LocalizationResult::seconds_ransac, "RANSAC and refinement")
      .finish()
      .def_property_readonly("seconds_total", &sasse::LocalizationResult::seconds_total, "sum of the stages");

  py::class_<sasse::Localizer>(m, "Localizer",
                               "A model file ready to localize (sasse::Localizer): local features -> global "
                               "descriptor -> SASSE prior -> landmark refinement.")
      .def(py::init([](const sasse::Model& model) { return sasse::Localizer(model); }), py::arg("model"),
           "From a loaded Model (its VLAD section and landmark map, if any).")
      .def_static(
          "from_parts",
          [](const sasse::Model& model, std::optional<sasse::VladEncoder> vlad, const py::object& lm) {
            std::optional<sasse::StoredLandmarkMap> map;
            if (!lm.is_none()) {
              const py::dict d = lm.cast<py::dict>();
              const sasse::CameraIntrinsics K = intrinsics(d["K"]);
              map = sasse::StoredLandmarkMap{d["map"].cast<sasse::LandmarkMap>(), K, d["width"].cast<int>(),
                                             d["height"].cast<int>(), d["feature_kind"].cast<int>(),
                                             d["max_features"].cast<int>()};
              if (d.contains("camera") && !d["camera"].is_none()) map->camera = d["camera"].cast<sasse::Camera>();
            }
            return sasse::Localizer(model, std::move(vlad), std::move(map));
          },
          py::arg("model"), py::arg("vlad"), py::arg("landmarks"),
          "From the parts: a Model, a VladEncoder or None, and None or a landmark dict as\n"
          "landmarks.from_model gives it (map, K, width, height, feature_kind, max_features and\n"
          "optionally camera, the whole mapping camera).")
      .def_static(
          "load", [](const py::object& path) { return sasse::Localizer::load(fs_encode(path)); }, py::arg("path"),
          "Load a model file; FormatError / OSError as Model.load.")
      .def_property_readonly("model", &sasse::Localizer::model, py::return_value_policy::reference_internal)
      .def_property_readonly("has_vlad", [](const sasse::Localizer& l) { return l.vlad() != nullptr; })
      .def_property_readonly("has_landmarks", [](const sasse::Localizer& l) { return l.landmarks() != nullptr; })
      .def_property_readonly("mapping_camera", &sasse::Localizer::mapping_camera,
                             "The landmark map's camera (the file's whole CAMK camera), or None without a map.")
      .def(
          "localize",
          [](const sasse::Localizer& loc, const py::object& kp_in, const py::object& desc_in,
             const py::object& camera, const py::object& options, const py::object& x_in) {
            DArray kp = rows_of(kp_in, "keypoints", 2);
            FArray desc = descriptor_rows(desc_in);
            const sasse::LocalizerOptions opt = options_of(options);
            const sasse::Camera* cam = camera_of(camera);
            const Eigen::Map<const sasse::RowMatrixX2d> u(kp.data(), kp.shape(0), 2);
            const Eigen::Map<const sasse::RowMatrixXf> D(desc.data(), desc.shape(0), desc.shape(1));
            if (!x_in.is_none()) {
              FArray x = global_descriptor(x_in, loc.model().dim());
              const Eigen::Map<const Eigen::VectorXf> xv(x.data(), x.shape(0));
              py::gil_scoped_release release;
              return loc.localize(xv, u, D, cam, opt);
            }
            py::gil_scoped_release release;
            return loc.localize(u, D, cam, opt);
          },
          py::arg("keypoints"), py::arg("descriptors"), py::kw_only(), py::arg("camera") = py::none(),
          py::arg("options") = py::none(), py::arg("x") = py::none(),
          "The whole query: keypoints (n, 2) pixels of `camera` (None: the mapping camera) and\n"
          "descriptors (n, D).  Without x, the VLAD of the descriptors is the global descriptor;\n"
          "with x (d,), that one is (a Fisher vector, or a VLAD of other local features), and\n"
          "the features are the map's.  Returns a LocalizationResult.")
      .def(
          "localize_from_prior",
          [](const sasse::Localizer& loc, const py::object& prior_in, const py::object& kp_in,
             const py::object& desc_in, const py::object& camera, const py::object& options) {
            const sasse::Pose prior = pose_of(prior_in);
            DArray kp = rows_of(kp_in, "keypoints", 2);
            FArray desc = descriptor_rows(desc_in);
            const sasse::LocalizerOptions opt = options_of(options);
            const sasse::Camera* cam = camera_of(camera);
            const Eigen::Map<const sasse::RowMatrixX2d> u(kp.data(), kp.shape(0), 2);
            const Eigen::Map<const sasse::RowMatrixXf> D(desc.data(), desc.shape(0), desc.shape(1));
            py::gil_scoped_release release;
            return loc.localize_from_prior(prior, u, D, cam, opt);
          },
          py::arg("prior"), py::arg("keypoints"), py::arg("descriptors"), py::kw_only(),
          py::arg("camera") = py::none(), py::arg("options") = py::none(),
          "The refinement alone from a given prior (7,), e.g. the previous frame's pose: no\n"
          "global descriptor or SASSE prior is computed.  A LocalizationResult.")
      .def(
          "localize_descriptor",
          [](const sasse::Localizer& loc, const py::object& x_in) {
            FArray x = global_descriptor(x_in, loc.model().dim());
            return loc.localize_descriptor(Eigen::Map<const Eigen::VectorXf>(x.data(), x.shape(0)));
          },
          py::arg("x"), "SASSE's prior alone of a global descriptor x (d,): a LocalizationResult, refined False.")
      .def(
          "to_mapping_pixels",
          [](const sasse::Localizer& loc, const py::object& kp_in, const sasse::Camera& camera) {
            DArray kp = rows_of(kp_in, "keypoints", 2);
            std::vector<Eigen::Index> kept;
            const sasse::RowMatrixX2d u =
                loc.to_mapping_pixels(Eigen::Map<const sasse::RowMatrixX2d>(kp.data(), kp.shape(0), 2), &camera, &kept);
            py::array_t<std::int64_t> rows(static_cast<py::ssize_t>(kept.size()));
            std::copy(kept.begin(), kept.end(), rows.mutable_data());
            return py::make_tuple(sasse::RowMatrixX2d(u), rows);
          },
          py::arg("keypoints"), py::arg("camera"),
          "(pixels (m, 2) of the mapping camera, rows (m,) kept) of keypoints (n, 2) of `camera`:\n"
          "undistorted, re-projected with the map's K; rows that do not undistort are dropped.");
}
