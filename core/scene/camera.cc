#include "core/scene/camera.h"

#include "core/util/check.h"

namespace piazza {

Camera Camera::Create(camera_t id, CameraModelId model, double focal_px, size_t width,
                      size_t height) {
  Camera camera;
  camera.camera_id = id;
  camera.model_id = model;
  camera.width = width;
  camera.height = height;
  camera.params = CameraModelInitialParams(model, focal_px, width, height);
  return camera;
}

double Camera::MeanFocalLength() const {
  const std::vector<int> idxs = CameraModelFocalIdxs(model_id);
  double sum = 0.0;
  for (int idx : idxs) sum += params.at(idx);
  return sum / static_cast<double>(idxs.size());
}

void Camera::SetFocalLength(double focal_px) {
  for (const int idx : CameraModelFocalIdxs(model_id)) params.at(idx) = focal_px;
}

double Camera::PrincipalPointX() const {
  return params.at(CameraModelPrincipalPointIdxs(model_id)[0]);
}

double Camera::PrincipalPointY() const {
  return params.at(CameraModelPrincipalPointIdxs(model_id)[1]);
}

Eigen::Matrix3d Camera::CalibrationMatrix() const {
  const std::vector<int> f = CameraModelFocalIdxs(model_id);
  Eigen::Matrix3d k = Eigen::Matrix3d::Identity();
  k(0, 0) = params.at(f[0]);
  k(1, 1) = params.at(f.size() > 1 ? f[1] : f[0]);
  k(0, 2) = PrincipalPointX();
  k(1, 2) = PrincipalPointY();
  return k;
}

bool Camera::IsValid() const {
  return IsValidCameraModelId(static_cast<int>(model_id)) &&
         params.size() == static_cast<size_t>(CameraModelNumParams(model_id)) && width > 0 &&
         height > 0;
}

}  // namespace piazza
