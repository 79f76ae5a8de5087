#include "core/geometry/camera_models.h"

#include <Eigen/LU>

#include <cmath>

#include "core/util/check.h"

namespace piazza {
namespace {

template <typename Array>
std::vector<int> ToVector(const Array& array) {
  return std::vector<int>(array.begin(), array.end());
}

}  // namespace

void ThrowInvalidCameraModel(CameraModelId id) {
  throw CheckError("invalid camera model id " + std::to_string(static_cast<int>(id)));
}

bool IsValidCameraModelId(int id) { return id >= 0 && id <= 4; }

int CameraModelNumParams(CameraModelId id) {
  return VisitCameraModel(id, [](auto model) { return decltype(model)::kNumParams; });
}

std::string CameraModelName(CameraModelId id) {
  return VisitCameraModel(id, [](auto model) { return std::string(decltype(model)::kName); });
}

std::string CameraModelParamsInfo(CameraModelId id) {
  return VisitCameraModel(id, [](auto model) { return std::string(decltype(model)::kParamsInfo); });
}

std::optional<CameraModelId> CameraModelFromName(std::string_view name) {
  for (int id = 0; IsValidCameraModelId(id); ++id) {
    if (CameraModelName(static_cast<CameraModelId>(id)) == name) {
      return static_cast<CameraModelId>(id);
    }
  }
  return std::nullopt;
}

std::vector<int> CameraModelFocalIdxs(CameraModelId id) {
  return VisitCameraModel(id, [](auto model) { return ToVector(decltype(model)::kFocalIdxs); });
}

std::vector<int> CameraModelPrincipalPointIdxs(CameraModelId id) {
  return VisitCameraModel(
      id, [](auto model) { return ToVector(decltype(model)::kPrincipalPointIdxs); });
}

std::vector<int> CameraModelExtraIdxs(CameraModelId id) {
  return VisitCameraModel(id, [](auto model) { return ToVector(decltype(model)::kExtraIdxs); });
}

std::vector<double> CameraModelInitialParams(CameraModelId id, double focal_px, size_t width,
                                             size_t height) {
  std::vector<double> params(CameraModelNumParams(id), 0.0);
  for (int idx : CameraModelFocalIdxs(id)) params[idx] = focal_px;
  const std::vector<int> pp = CameraModelPrincipalPointIdxs(id);
  params[pp[0]] = 0.5 * static_cast<double>(width);
  params[pp[1]] = 0.5 * static_cast<double>(height);
  return params;
}

Eigen::Vector2d CameraModelImgFromCam(CameraModelId id, std::span<const double> params,
                                      const Eigen::Vector2d& uv) {
  return VisitCameraModel(id, [&](auto model) {
    using Model = decltype(model);
    PZ_CHECK_EQ(params.size(), static_cast<size_t>(Model::kNumParams));
    Eigen::Vector2d xy;
    Model::ImgFromCam(params.data(), uv.x(), uv.y(), &xy.x(), &xy.y());
    return xy;
  });
}

Eigen::Vector2d CameraModelCamFromImg(CameraModelId id, std::span<const double> params,
                                      const Eigen::Vector2d& xy) {
  return VisitCameraModel(id, [&](auto model) {
    using Model = decltype(model);
    PZ_CHECK_EQ(params.size(), static_cast<size_t>(Model::kNumParams));
    // Start from the pinhole inverse, then solve ImgFromCam(uv) = xy by Newton's method with
    // a central-difference Jacobian (the models are smooth and cheap to evaluate).
    const std::vector<int> f = ToVector(Model::kFocalIdxs);
    const std::vector<int> c = ToVector(Model::kPrincipalPointIdxs);
    const double fx = params[f[0]];
    const double fy = params[f.size() > 1 ? f[1] : f[0]];
    Eigen::Vector2d uv((xy.x() - params[c[0]]) / fx, (xy.y() - params[c[1]]) / fy);
    if constexpr (Model::kExtraIdxs.size() == 0) {
      return uv;
    }
    auto project = [&](const Eigen::Vector2d& p) {
      Eigen::Vector2d out;
      Model::ImgFromCam(params.data(), p.x(), p.y(), &out.x(), &out.y());
      return out;
    };
    constexpr int kMaxIterations = 100;
    constexpr double kStep = 1e-7;
    for (int iteration = 0; iteration < kMaxIterations; ++iteration) {
      const Eigen::Vector2d residual = project(uv) - xy;
      if (residual.squaredNorm() < 1e-20) break;
      Eigen::Matrix2d jacobian;
      for (int k = 0; k < 2; ++k) {
        Eigen::Vector2d delta = Eigen::Vector2d::Zero();
        delta[k] = kStep;
        jacobian.col(k) = (project(uv + delta) - project(uv - delta)) / (2.0 * kStep);
      }
      const Eigen::Vector2d step = jacobian.partialPivLu().solve(residual);
      uv -= step;
      if (step.squaredNorm() < 1e-24) break;
    }
    return uv;
  });
}

}  // namespace piazza
