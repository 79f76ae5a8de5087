#pragma once
// Camera models with COLMAP's model ids, names and parameter orders, so that our models
// are COLMAP models. Coordinates: a point in the camera frame (x, y, z) with z > 0 in
// front; `u = x/z, v = y/z` are normalised image coordinates; pixels have their origin at
// the top-left corner of the top-left pixel (COLMAP's convention: the centre of the first
// pixel is at (0.5, 0.5)).
//
// Each model is a struct with templated functions so the same code serves Ceres cost
// functions (with Jets) and plain doubles.

#include <Eigen/Core>

#include <array>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

namespace piazza {

enum class CameraModelId : int {
  kInvalid = -1,
  kSimplePinhole = 0,  // f, cx, cy
  kPinhole = 1,        // fx, fy, cx, cy
  kSimpleRadial = 2,   // f, cx, cy, k
  kRadial = 3,         // f, cx, cy, k1, k2
  kOpenCV = 4,         // fx, fy, cx, cy, k1, k2, p1, p2
};

// Distortion in normalised coordinates: returns the offsets (du, dv) so the distorted
// point is (u + du, v + dv).
struct SimplePinholeModel {
  static constexpr CameraModelId kId = CameraModelId::kSimplePinhole;
  static constexpr int kNumParams = 3;
  static constexpr const char* kName = "SIMPLE_PINHOLE";
  static constexpr const char* kParamsInfo = "f, cx, cy";
  static constexpr std::array<int, 1> kFocalIdxs = {0};
  static constexpr std::array<int, 2> kPrincipalPointIdxs = {1, 2};
  static constexpr std::array<int, 0> kExtraIdxs = {};

  template <typename T>
  static void ImgFromCam(const T* params, T u, T v, T* x, T* y) {
    *x = params[0] * u + params[1];
    *y = params[0] * v + params[2];
  }
};

struct PinholeModel {
  static constexpr CameraModelId kId = CameraModelId::kPinhole;
  static constexpr int kNumParams = 4;
  static constexpr const char* kName = "PINHOLE";
  static constexpr const char* kParamsInfo = "fx, fy, cx, cy";
  static constexpr std::array<int, 2> kFocalIdxs = {0, 1};
  static constexpr std::array<int, 2> kPrincipalPointIdxs = {2, 3};
  static constexpr std::array<int, 0> kExtraIdxs = {};

  template <typename T>
  static void ImgFromCam(const T* params, T u, T v, T* x, T* y) {
    *x = params[0] * u + params[2];
    *y = params[1] * v + params[3];
  }
};

struct SimpleRadialModel {
  static constexpr CameraModelId kId = CameraModelId::kSimpleRadial;
  static constexpr int kNumParams = 4;
  static constexpr const char* kName = "SIMPLE_RADIAL";
  static constexpr const char* kParamsInfo = "f, cx, cy, k";
  static constexpr std::array<int, 1> kFocalIdxs = {0};
  static constexpr std::array<int, 2> kPrincipalPointIdxs = {1, 2};
  static constexpr std::array<int, 1> kExtraIdxs = {3};

  template <typename T>
  static void ImgFromCam(const T* params, T u, T v, T* x, T* y) {
    const T radial = params[3] * (u * u + v * v);
    *x = params[0] * (u + u * radial) + params[1];
    *y = params[0] * (v + v * radial) + params[2];
  }
};

struct RadialModel {
  static constexpr CameraModelId kId = CameraModelId::kRadial;
  static constexpr int kNumParams = 5;
  static constexpr const char* kName = "RADIAL";
  static constexpr const char* kParamsInfo = "f, cx, cy, k1, k2";
  static constexpr std::array<int, 1> kFocalIdxs = {0};
  static constexpr std::array<int, 2> kPrincipalPointIdxs = {1, 2};
  static constexpr std::array<int, 2> kExtraIdxs = {3, 4};

  template <typename T>
  static void ImgFromCam(const T* params, T u, T v, T* x, T* y) {
    const T r2 = u * u + v * v;
    const T radial = params[3] * r2 + params[4] * r2 * r2;
    *x = params[0] * (u + u * radial) + params[1];
    *y = params[0] * (v + v * radial) + params[2];
  }
};

struct OpenCVModel {
  static constexpr CameraModelId kId = CameraModelId::kOpenCV;
  static constexpr int kNumParams = 8;
  static constexpr const char* kName = "OPENCV";
  static constexpr const char* kParamsInfo = "fx, fy, cx, cy, k1, k2, p1, p2";
  static constexpr std::array<int, 2> kFocalIdxs = {0, 1};
  static constexpr std::array<int, 2> kPrincipalPointIdxs = {2, 3};
  static constexpr std::array<int, 4> kExtraIdxs = {4, 5, 6, 7};

  template <typename T>
  static void ImgFromCam(const T* params, T u, T v, T* x, T* y) {
    const T k1 = params[4], k2 = params[5], p1 = params[6], p2 = params[7];
    const T u2 = u * u, v2 = v * v, uv = u * v, r2 = u2 + v2;
    const T radial = k1 * r2 + k2 * r2 * r2;
    const T du = u * radial + T(2) * p1 * uv + p2 * (r2 + T(2) * u2);
    const T dv = v * radial + T(2) * p2 * uv + p1 * (r2 + T(2) * v2);
    *x = params[0] * (u + du) + params[2];
    *y = params[1] * (v + dv) + params[3];
  }
};

// Calls `fn(Model{})` with the model struct for `id`; throws CheckError for an invalid id.
template <typename Fn>
decltype(auto) VisitCameraModel(CameraModelId id, Fn&& fn);

// Properties of a model by id. Invalid ids throw CheckError unless stated.
bool IsValidCameraModelId(int id);  // Does not throw.
int CameraModelNumParams(CameraModelId id);
std::string CameraModelName(CameraModelId id);
std::string CameraModelParamsInfo(CameraModelId id);
// Upper-case COLMAP name, e.g. "SIMPLE_RADIAL"; nullopt when unknown (does not throw).
std::optional<CameraModelId> CameraModelFromName(std::string_view name);
std::vector<int> CameraModelFocalIdxs(CameraModelId id);
std::vector<int> CameraModelPrincipalPointIdxs(CameraModelId id);
std::vector<int> CameraModelExtraIdxs(CameraModelId id);

// Parameters for a camera with the given focal length in pixels, the principal point at
// the image centre and no distortion.
std::vector<double> CameraModelInitialParams(CameraModelId id, double focal_px, size_t width,
                                             size_t height);

// Normalised camera coordinates -> pixel. `params` must have CameraModelNumParams(id) values.
Eigen::Vector2d CameraModelImgFromCam(CameraModelId id, std::span<const double> params,
                                      const Eigen::Vector2d& uv);
// Pixel -> normalised camera coordinates: the inverse of ImgFromCam, by Newton iterations on
// the distortion (converges for the distortion of real lenses inside the image).
Eigen::Vector2d CameraModelCamFromImg(CameraModelId id, std::span<const double> params,
                                      const Eigen::Vector2d& xy);

// ---------------------------------------------------------------------------------------
[[noreturn]] void ThrowInvalidCameraModel(CameraModelId id);

template <typename Fn>
decltype(auto) VisitCameraModel(CameraModelId id, Fn&& fn) {
  switch (id) {
    case CameraModelId::kSimplePinhole:
      return fn(SimplePinholeModel{});
    case CameraModelId::kPinhole:
      return fn(PinholeModel{});
    case CameraModelId::kSimpleRadial:
      return fn(SimpleRadialModel{});
    case CameraModelId::kRadial:
      return fn(RadialModel{});
    case CameraModelId::kOpenCV:
      return fn(OpenCVModel{});
    case CameraModelId::kInvalid:
      break;
  }
  ThrowInvalidCameraModel(id);
}

}  // namespace piazza
