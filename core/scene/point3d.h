#pragma once

#include <Eigen/Core>

#include <array>
#include <cstdint>
#include <vector>

#include "core/scene/types.h"

namespace piazza {

// One observation of a 3D point: keypoint `point2D_idx` of image `image_id`.
struct TrackElement {
  image_t image_id = kInvalidImageId;
  point2D_t point2D_idx = kInvalidPoint2DIdx;
  bool operator==(const TrackElement&) const = default;
};

struct Point3D {
  Eigen::Vector3d xyz = Eigen::Vector3d::Zero();  // World frame.
  std::array<uint8_t, 3> color = {0, 0, 0};       // RGB.
  double error = -1.0;  // Mean reprojection error in pixels; negative when unknown.
  std::vector<TrackElement> track;

  bool HasError() const { return error >= 0.0; }
};

}  // namespace piazza
