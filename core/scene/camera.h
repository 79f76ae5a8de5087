#pragma once
// Intrinsics of one calibration group: a COLMAP camera (model, size, parameters).

#include <Eigen/Core>

#include <string>
#include <vector>

#include "core/geometry/camera_models.h"
#include "core/scene/types.h"

namespace piazza {

struct Camera {
  camera_t camera_id = kInvalidCameraId;
  CameraModelId model_id = CameraModelId::kInvalid;
  size_t width = 0;            // Pixels.
  size_t height = 0;           // Pixels.
  std::vector<double> params;  // In the model's order (see camera_models.h).

  // A camera with the given focal length (pixels), centred principal point, no distortion.
  static Camera Create(camera_t id, CameraModelId model, double focal_px, size_t width,
                       size_t height);

  std::string ModelName() const { return CameraModelName(model_id); }
  // Mean of the focal lengths of the model (fx and fy for two-focal models), pixels.
  double MeanFocalLength() const;
  // Sets every focal length of the model (fx and fy for two-focal models) to `focal_px`.
  void SetFocalLength(double focal_px);
  double PrincipalPointX() const;
  double PrincipalPointY() const;
  // The 3x3 calibration matrix of the pinhole part.
  Eigen::Matrix3d CalibrationMatrix() const;

  Eigen::Vector2d ImgFromCam(const Eigen::Vector2d& uv) const {
    return CameraModelImgFromCam(model_id, params, uv);
  }
  Eigen::Vector2d CamFromImg(const Eigen::Vector2d& xy) const {
    return CameraModelCamFromImg(model_id, params, xy);
  }

  // True if the parameter count matches the model and the size is non-zero.
  bool IsValid() const;
  bool operator==(const Camera&) const = default;
};

}  // namespace piazza
