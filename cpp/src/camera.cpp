#include "sasse/camera.hpp"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <limits>
#include <sstream>

namespace sasse {

namespace camera_rows {

namespace {
// Radial-tangential distortion of OpenCV (k1, k2, p1, p2; COLMAP's OPENCV):
//   s = 1 + k1 r^2 + k2 r^4,
//   xd = x s + 2 p1 x y + p2 (r^2 + 2 x^2),  yd = y s + p1 (r^2 + 2 y^2) + 2 p2 x y.
void radial_tangential(double k1, double k2, double p1, double p2, double x, double y, double* out,
                       double* J) {
  const double r2 = x * x + y * y;
  const double s = 1.0 + r2 * (k1 + k2 * r2);
  out[0] = x * s + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
  out[1] = y * s + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
  if (J) {
    const double g = 2.0 * k1 + 4.0 * k2 * r2;  // ds/dx = g x, ds/dy = g y
    const double off = g * x * y + 2.0 * p1 * x + 2.0 * p2 * y;
    J[0] = s + g * x * x + 2.0 * p1 * y + 6.0 * p2 * x;
    J[1] = off;
    J[2] = off;
    J[3] = s + g * y * y + 6.0 * p1 * y + 2.0 * p2 * x;
  }
}
}  // namespace

void simple_radial(const double* k, double x, double y, double* out, double* J) {
  radial_tangential(k[0], 0.0, 0.0, 0.0, x, y, out, J);
}
void radial(const double* k, double x, double y, double* out, double* J) {
  radial_tangential(k[0], k[1], 0.0, 0.0, x, y, out, J);
}
void opencv(const double* k, double x, double y, double* out, double* J) {
  radial_tangential(k[0], k[1], k[2], k[3], x, y, out, J);
}

}  // namespace camera_rows

namespace {

std::string fmt(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return buf;
}

std::string short_fmt(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g", v);
  return buf;
}

// The i-th name of a params_info string "f, cx, cy, k".
std::string param_name(const CameraModelInfo& m, int i) {
  std::string info = m.params_info;
  std::size_t start = 0;
  for (int k = 0; k < i; ++k) start = info.find(", ", start) + 2;
  return info.substr(start, info.find(", ", start) - start);
}

const char* unsupported_name(int id) noexcept {
  for (const auto& u : kUnsupportedCameraModels)
    if (u.id == id) return u.name;
  return nullptr;
}

}  // namespace

const CameraModelInfo* find_camera_model(int id) noexcept {
  for (const auto& m : kCameraModels)
    if (static_cast<int>(m.id) == id) return &m;
  return nullptr;
}

const CameraModelInfo* find_camera_model(const std::string& name) noexcept {
  for (const auto& m : kCameraModels)
    if (name == m.name) return &m;
  return nullptr;
}

std::string camera_model_names_text() {
  std::string s;
  for (const auto& m : kCameraModels) s += (s.empty() ? "" : ", ") + std::string(m.name);
  return s;
}

const CameraModelInfo& camera_model(int id) {
  if (const CameraModelInfo* m = find_camera_model(id)) return *m;
  if (const char* name = unsupported_name(id))
    throw CameraError("model", std::string("camera model ") + name + " (COLMAP id " + std::to_string(id) +
                                   ") is not supported; supported: " + camera_model_names_text());
  throw CameraError("model", "camera model id " + std::to_string(id) +
                                 " is not a COLMAP camera model; supported: " + camera_model_names_text());
}

const CameraModelInfo& camera_model(const std::string& name) {
  if (const CameraModelInfo* m = find_camera_model(name)) return *m;
  for (const auto& u : kUnsupportedCameraModels)
    if (name == u.name)
      throw CameraError("model", "camera model " + name + " is not supported; supported: " +
                                     camera_model_names_text());
  throw CameraError("model", "camera model '" + name + "' is not a COLMAP camera model; supported: " +
                                 camera_model_names_text());
}

Camera::Camera(const std::string& model, std::int64_t width, std::int64_t height, std::vector<double> params)
    : Camera(camera_model(model), width, height, std::move(params)) {}

Camera Camera::from_model_id(int model_id, std::int64_t width, std::int64_t height, std::vector<double> params) {
  return Camera(camera_model(model_id), width, height, std::move(params));
}

Camera::Camera(const CameraModelInfo& model, std::int64_t width, std::int64_t height, std::vector<double> params)
    : model_(&model), width_(width), height_(height), params_(std::move(params)) {
  const std::string name = model.name;
  if (static_cast<int>(params_.size()) != model.num_params)
    throw CameraError("parameters", name + " needs " + std::to_string(model.num_params) + " parameters (" +
                                        model.params_info + "), got " + std::to_string(params_.size()));
  for (const auto& [side, v] : {std::pair<const char*, std::int64_t>{"width", width}, {"height", height}})
    if (v < 1 || v > kMaxCameraSide)
      throw CameraError(side, std::string(side) + " must be in [1, " + std::to_string(kMaxCameraSide) +
                                  "] pixels, got " + std::to_string(v));
  const double side = static_cast<double>(std::max(width, height));
  for (int i = 0; i < model.num_params; ++i) {
    const std::string p = param_name(model, i);
    const double v = params_[i];
    const bool focal = i == model.fx || i == model.fy;
    if (!std::isfinite(v))
      throw CameraError(p, name + " parameter " + p + " must be finite, got " + short_fmt(v));
    if (focal && !(v > 0))
      throw CameraError(p, name + " focal length " + p + " must be > 0, got " + short_fmt(v));
    if (focal && (v < kMinFocalRatio * side || v > kMaxFocalRatio * side))
      throw CameraError(p, name + " focal length " + p + " = " + short_fmt(v) + " is not plausible for a " +
                               std::to_string(width) + " x " + std::to_string(height) +
                               " image: expected " + short_fmt(kMinFocalRatio * side) + " to " +
                               short_fmt(kMaxFocalRatio * side) + " pixels (" + short_fmt(kMinFocalRatio) +
                               " to " + short_fmt(kMaxFocalRatio) + " times the larger side)");
  }
  // The principal point lies in the image: [0, width] x [0, height] holds both the
  // OpenCV (pixel centres at integers) and the COLMAP (centres at +0.5) conventions.
  for (const auto& [index, extent] : {std::pair<int, std::int64_t>{model.cx, width}, {model.cy, height}}) {
    const double v = params_[index];
    if (v < 0 || v > static_cast<double>(extent))
      throw CameraError(param_name(model, index),
                        name + " principal point " + param_name(model, index) + " = " + short_fmt(v) +
                            " lies outside the " + std::to_string(width) + " x " + std::to_string(height) +
                            " image: expected 0 to " + std::to_string(extent) + " pixels");
  }
}

Camera Camera::parse(const std::string& line) {
  std::istringstream in(line);
  std::vector<std::string> tok;
  for (std::string t; in >> t;) tok.push_back(t);
  if (tok.size() < 3)
    throw CameraError("line", "expected 'MODEL WIDTH HEIGHT PARAMS...', found '" + line + "'");
  const CameraModelInfo& m = camera_model(tok[0]);
  std::int64_t wh[2];
  for (int k = 0; k < 2; ++k) {
    const std::string& t = tok[1 + k];
    const char* end = t.data() + t.size();
    const auto r = std::from_chars(t.data(), end, wh[k]);
    const char* side = k ? "height" : "width";
    if (r.ec == std::errc::result_out_of_range)
      throw CameraError(side, std::string(side) + " must be in [1, " + std::to_string(kMaxCameraSide) +
                                  "] pixels, got " + t);
    if (r.ec != std::errc() || r.ptr != end)
      throw CameraError(side, std::string(side) + " must be an integer, got '" + t + "'");
  }
  std::vector<double> params;
  for (std::size_t k = 3; k < tok.size(); ++k) {
    const std::string& t = tok[k];
    double v = 0;
    // from_chars takes no leading '+'; COLMAP never writes one, a user may.
    const char* begin = t.data() + (t.size() > 1 && t[0] == '+' ? 1 : 0);
    const char* end = t.data() + t.size();
    const auto r = std::from_chars(begin, end, v);
    if (r.ec != std::errc() || r.ptr != end)
      throw CameraError("parameters", "camera parameter " + std::to_string(k - 2) + " is not a number: '" +
                                          t + "'");
    params.push_back(v);
  }
  return Camera(m, wh[0], wh[1], std::move(params));
}

Eigen::Matrix3d Camera::K() const {
  Eigen::Matrix3d K;
  K << fx(), 0.0, cx(), 0.0, fy(), cy(), 0.0, 0.0, 1.0;
  return K;
}

bool Camera::has_distortion() const noexcept {
  return std::any_of(params_.begin() + model_->first_distortion, params_.end(),
                     [](double v) { return v != 0.0; });
}

void Camera::distort(double x, double y, double* out, double* J) const {
  if (model_->distort) {
    model_->distort(params_.data() + model_->first_distortion, x, y, out, J);
    return;
  }
  out[0] = x;
  out[1] = y;
  if (J) J[0] = 1.0, J[1] = 0.0, J[2] = 0.0, J[3] = 1.0;
}

CameraPixels Camera::pixels_of_normalized(const Eigen::Ref<const CameraPixels>& normalized) const {
  CameraPixels out(normalized.rows(), 2);
  for (Eigen::Index i = 0; i < normalized.rows(); ++i) {
    double d[2];
    distort(normalized(i, 0), normalized(i, 1), d, nullptr);
    out(i, 0) = fx() * d[0] + cx();
    out(i, 1) = fy() * d[1] + cy();
  }
  return out;
}

CameraPixels Camera::project(const Eigen::Ref<const CameraPoints>& points) const {
  CameraPixels xy(points.rows(), 2);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  for (Eigen::Index i = 0; i < points.rows(); ++i) {
    const double z = points(i, 2);
    xy(i, 0) = z > 0 ? points(i, 0) / z : nan;
    xy(i, 1) = z > 0 ? points(i, 1) / z : nan;
  }
  return pixels_of_normalized(xy);
}

CameraPixels Camera::normalized_of_pixels(const Eigen::Ref<const CameraPixels>& pixels) const {
  CameraPixels out(pixels.rows(), 2);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  for (Eigen::Index i = 0; i < pixels.rows(); ++i) {
    const double tx = (pixels(i, 0) - cx()) / fx(), ty = (pixels(i, 1) - cy()) / fy();
    if (!model_->distort || !std::isfinite(tx) || !std::isfinite(ty)) {
      out(i, 0) = std::isfinite(ty) ? tx : nan;
      out(i, 1) = std::isfinite(tx) ? ty : nan;
      continue;
    }
    // Newton on d(x, y) = (tx, ty) from the distorted point.
    double x = tx, y = ty, d[2], J[4];
    bool converged = false;
    for (int it = 0; it < kUndistortIterations; ++it) {
      distort(x, y, d, J);
      const double ex = d[0] - tx, ey = d[1] - ty;
      if (std::hypot(ex, ey) <= kUndistortTolerance * (1.0 + std::hypot(tx, ty))) {
        // A root beyond the fold of the distortion (where it stops being invertible:
        // J no longer positive definite, e.g. r s(r) decreasing or s(r) < 0) is another
        // ray than the one imaged; it is no answer.
        converged = J[0] > 0 && J[0] * J[3] - J[1] * J[2] > 0;
        break;
      }
      const double det = J[0] * J[3] - J[1] * J[2];
      if (!(std::abs(det) > 1e-300)) break;
      x -= (J[3] * ex - J[1] * ey) / det;
      y -= (J[0] * ey - J[2] * ex) / det;
      if (!std::isfinite(x) || !std::isfinite(y)) break;
    }
    out(i, 0) = converged ? x : nan;
    out(i, 1) = converged ? y : nan;
  }
  return out;
}

CameraPixels Camera::undistort(const Eigen::Ref<const CameraPixels>& pixels) const {
  CameraPixels n = normalized_of_pixels(pixels);
  n.col(0) = n.col(0) * fx() + Eigen::VectorXd::Constant(n.rows(), cx());
  n.col(1) = n.col(1) * fy() + Eigen::VectorXd::Constant(n.rows(), cy());
  return n;
}

std::string Camera::to_string() const {
  std::string s = std::string(model_->name) + " " + std::to_string(width_) + " " + std::to_string(height_);
  for (double v : params_) s += " " + fmt(v);
  return s;
}

}  // namespace sasse
