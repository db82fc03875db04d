#pragma once
// Camera models, one row each in a constexpr table: COLMAP's models (the pattern of
// src/colmap/sensor/models.h, without the macros), with COLMAP's model ids, names and
// parameter orders, so that a camera of cameras.txt / cameras.bin, of kapture's
// sensors.txt or of an hloc query list is read as it is written.  Parsing, validation,
// projection and undistortion all read the table; nothing else switches on the model.
//
// Conventions (COLMAP's and OpenCV's): camera axes x right, y down, z forward; a
// camera-frame point X projects to normalized coordinates (x, y) = (X/Z, Y/Z), which
// are distorted to (xd, yd) and mapped to pixels u = fx xd + cx, v = fy yd + cy (the
// centre of the top-left pixel is (0, 0), as in OpenCV; COLMAP's (0.5, 0.5) convention
// differs only in where cx, cy were measured from, not in these equations).
//
// Adding a model takes:
//   1. its COLMAP id as an enumerator of CameraModelId, and its removal from
//      kUnsupportedCameraModels;
//   2. its distortion (the distorted point and its 2 x 2 Jacobian) in camera.cpp and
//      one row in kCameraModels (name, parameter count and names as COLMAP's
//      params_info, the indices of fx fy cx cy and of the first distortion parameter);
//   3. in tests/test_camera.py, the OpenCV coefficients of its parameter names
//      (`cv_coefficients`), if OpenCV has the model; the tests then run on every row of
//      `_core.camera.models()` (pycolmap's ids, names and counts, OpenCV's projection
//      and undistortion, round trips, validation).
#include <Eigen/Core>

#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

namespace sasse {

/// The supported models; the value is COLMAP's model id (cameras.bin's model_id).
enum class CameraModelId : int { simple_pinhole = 0, pinhole = 1, simple_radial = 2, radial = 3, opencv = 4 };

/// Distorted normalized point d(x, y) into out[0..1] and, unless J is nullptr, its
/// Jacobian d(out)/d(x, y) row-major into J[0..3].  `extra`: the model's distortion
/// parameters (after fx fy cx cy).
using DistortFn = void (*)(const double* extra, double x, double y, double* out, double* J);

/// One camera model.
struct CameraModelInfo {
  CameraModelId id;
  const char* name;         ///< COLMAP's name
  int num_params;           ///< parameters in COLMAP's order
  const char* params_info;  ///< their names, COLMAP's params_info ("f, cx, cy, k")
  int fx, fy, cx, cy;       ///< indices of the focal lengths and principal point (fy == fx: one focal)
  int first_distortion;     ///< index of the first distortion parameter (num_params: none)
  DistortFn distort;        ///< nullptr: no distortion
};

/// Row functions of kCameraModels, defined in camera.cpp.
namespace camera_rows {
void simple_radial(const double* k, double x, double y, double* out, double* J);
void radial(const double* k, double x, double y, double* out, double* J);
void opencv(const double* k, double x, double y, double* out, double* J);
}  // namespace camera_rows

/// The table, in id order (kCameraModels[i].id == i).
inline constexpr CameraModelInfo kCameraModels[] = {
    {CameraModelId::simple_pinhole, "SIMPLE_PINHOLE", 3, "f, cx, cy", 0, 0, 1, 2, 3, nullptr},
    {CameraModelId::pinhole, "PINHOLE", 4, "fx, fy, cx, cy", 0, 1, 2, 3, 4, nullptr},
    {CameraModelId::simple_radial, "SIMPLE_RADIAL", 4, "f, cx, cy, k", 0, 0, 1, 2, 3, &camera_rows::simple_radial},
    {CameraModelId::radial, "RADIAL", 5, "f, cx, cy, k1, k2", 0, 0, 1, 2, 3, &camera_rows::radial},
    {CameraModelId::opencv, "OPENCV", 8, "fx, fy, cx, cy, k1, k2, p1, p2", 0, 1, 2, 3, 4, &camera_rows::opencv},
};
inline constexpr int kNumCameraModels = static_cast<int>(sizeof kCameraModels / sizeof kCameraModels[0]);

/// COLMAP's other models (id, name): known, so that a file using one is refused by
/// name, and not supported.
struct UnsupportedCameraModel {
  int id;
  const char* name;
};
inline constexpr UnsupportedCameraModel kUnsupportedCameraModels[] = {
    {5, "OPENCV_FISHEYE"}, {6, "FULL_OPENCV"},         {7, "FOV"},
    {8, "SIMPLE_RADIAL_FISHEYE"}, {9, "RADIAL_FISHEYE"}, {10, "THIN_PRISM_FISHEYE"},
    {11, "RAD_TAN_THIN_PRISM_FISHEYE"}, {12, "SIMPLE_DIVISION"}, {13, "DIVISION"},
    {14, "SIMPLE_FISHEYE"}, {15, "FISHEYE"},           {16, "EUCM"},
    {17, "EQUIRECTANGULAR"},
};

/// Largest width and height (pixels): 2^31 - 1.
inline constexpr std::int64_t kMaxCameraSide = 2147483647;
/// Focal lengths lie within [kMinFocalRatio, kMaxFocalRatio] times the larger image
/// side: a field of view between about 0.06 and 179.9 degrees.
inline constexpr double kMinFocalRatio = 1e-3;
inline constexpr double kMaxFocalRatio = 1e3;
/// Newton iterations of undistortion, and its tolerance on the normalized residual.
inline constexpr int kUndistortIterations = 100;
inline constexpr double kUndistortTolerance = 1e-13;

/// A camera that cannot be made: `field()` names what was wrong ("model",
/// "parameters", "width", "height", a parameter name such as "fx" or "k1", or "line").
/// Python: sasse._core.camera.CameraError, a ValueError with .field.
class CameraError : public std::invalid_argument {
 public:
  CameraError(std::string field, const std::string& message)
      : std::invalid_argument(message), field_(std::move(field)) {}
  const std::string& field() const noexcept { return field_; }

 private:
  std::string field_;
};

/// Row of a model id / name; nullptr for an unsupported or unknown one.
const CameraModelInfo* find_camera_model(int id) noexcept;
const CameraModelInfo* find_camera_model(const std::string& name) noexcept;
/// The row, or CameraError (field "model"): "camera model EQUIRECTANGULAR (COLMAP id
/// 17) is not supported; supported: SIMPLE_PINHOLE, PINHOLE, ..." (or "is not a COLMAP
/// camera model" for a name or id that COLMAP does not have).
const CameraModelInfo& camera_model(int id);
const CameraModelInfo& camera_model(const std::string& name);
/// "SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV".
std::string camera_model_names_text();

using CameraPixels = Eigen::Matrix<double, Eigen::Dynamic, 2, Eigen::RowMajor>;  ///< n x 2
using CameraPoints = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;  ///< n x 3

/// A validated camera: a supported model, width and height in [1, 2^31 - 1] pixels,
/// the model's parameter count, finite focal lengths > 0 within [1e-3, 1e3] times the
/// larger side, a principal point in the image ([0, width] x [0, height]) and finite
/// distortion parameters.  Every
/// constructor validates; a Camera that exists is valid.
class Camera {
 public:
  /// From a model name and COLMAP's parameter list; CameraError naming the field.
  Camera(const std::string& model, std::int64_t width, std::int64_t height, std::vector<double> params);
  /// From COLMAP's model id (cameras.bin).
  static Camera from_model_id(int model_id, std::int64_t width, std::int64_t height,
                              std::vector<double> params);
  /// From one line "MODEL WIDTH HEIGHT PARAMS..." (whitespace-separated; the camera
  /// part of an hloc query list line and of a cameras.txt line after CAMERA_ID).
  static Camera parse(const std::string& line);

  const CameraModelInfo& model() const noexcept { return *model_; }
  std::int64_t width() const noexcept { return width_; }
  std::int64_t height() const noexcept { return height_; }
  const std::vector<double>& params() const noexcept { return params_; }
  double fx() const noexcept { return params_[model_->fx]; }
  double fy() const noexcept { return params_[model_->fy]; }
  double cx() const noexcept { return params_[model_->cx]; }
  double cy() const noexcept { return params_[model_->cy]; }
  /// K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (the pinhole part).
  Eigen::Matrix3d K() const;
  /// True when the model has a distortion parameter that is not 0.
  bool has_distortion() const noexcept;

  /// Pixels (n x 2) of camera-frame points (n x 3, metres); NaN rows where Z <= 0.
  CameraPixels project(const Eigen::Ref<const CameraPoints>& points) const;
  /// Pixels (n x 2) of normalized, undistorted coordinates (x, y) = (X/Z, Y/Z).
  CameraPixels pixels_of_normalized(const Eigen::Ref<const CameraPixels>& normalized) const;
  /// Normalized undistorted coordinates (n x 2) of pixels (n x 2): the inverse of
  /// pixels_of_normalized, the distortion inverted by Newton's method from the
  /// distorted point (at most kUndistortIterations steps); NaN rows where it does not
  /// converge to kUndistortTolerance, where the root lies beyond the fold of a strong
  /// distortion (its Jacobian not positive definite), or the pixel is not finite.  As
  /// cv2.undistortPoints(pixels, K, coefficients) iterated to convergence.
  CameraPixels normalized_of_pixels(const Eigen::Ref<const CameraPixels>& pixels) const;
  /// Pixels of the same camera without distortion: K applied to normalized_of_pixels
  /// (as cv2.undistortPoints(pixels, K, coefficients, P=K)).
  CameraPixels undistort(const Eigen::Ref<const CameraPixels>& pixels) const;

  /// "MODEL WIDTH HEIGHT PARAMS..." with every parameter to 17 significant digits
  /// (parse(to_string()) gives the same camera).
  std::string to_string() const;

 private:
  Camera(const CameraModelInfo& model, std::int64_t width, std::int64_t height, std::vector<double> params);
  void distort(double x, double y, double* out, double* J) const;

  const CameraModelInfo* model_;
  std::int64_t width_, height_;
  std::vector<double> params_;
};

}  // namespace sasse
