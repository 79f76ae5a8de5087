#pragma once
// An image of the reconstruction: its pose, its keypoints and which 3D point each observes,
// and where it came from (device, acquisition session, capture time).

#include <Eigen/Core>

#include <string>
#include <vector>

#include "core/geometry/rigid3.h"
#include "core/scene/types.h"

namespace piazza {

struct Point2D {
  Eigen::Vector2d xy = Eigen::Vector2d::Zero();  // Pixels (COLMAP convention).
  point3D_t point3D_id = kInvalidPoint3DId;      // The observed 3D point, if any.

  bool HasPoint3D() const { return point3D_id != kInvalidPoint3DId; }
  bool operator==(const Point2D&) const = default;
};

struct Image {
  image_t image_id = kInvalidImageId;
  std::string name;  // Relative path of the image file, with '/' separators.
  camera_t camera_id = kInvalidCameraId;
  Rigid3d cam_from_world;
  bool registered = false;  // Has a valid pose in the model.
  std::vector<Point2D> points2D;

  // Provenance; not part of the COLMAP files (kept in the sidecar, see colmap_io.h).
  device_t device_id = kInvalidDeviceId;
  session_t session_id = kInvalidSessionId;
  double capture_time = 0.0;  // Seconds since the Unix epoch, or since the session start.

  Eigen::Vector3d ProjectionCenter() const { return piazza::ProjectionCenter(cam_from_world); }
  // Direction of the optical axis in the world frame.
  Eigen::Vector3d ViewingDirection() const {
    return cam_from_world.rotation.conjugate() * Eigen::Vector3d::UnitZ();
  }
  size_t NumPoints3D() const;
  // Pixel positions of all keypoints, in keypoint order.
  std::vector<Eigen::Vector2d> KeypointPositions() const;
};

}  // namespace piazza
