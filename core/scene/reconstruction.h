#pragma once
// A sparse reconstruction: cameras (intrinsics of calibration groups), images with poses and
// keypoints, 3D points with tracks, and the devices that took the images. The mutating
// verbs keep tracks and observations consistent: a track element (image, idx) exists
// exactly when keypoint idx of that image refers back to the point.
//
// Not thread-safe; the mapper owns one and publishes immutable snapshots to readers.

#include <algorithm>
#include <map>
#include <string>
#include <vector>

#include "core/geometry/rigid3.h"
#include "core/scene/camera.h"
#include "core/scene/device.h"
#include "core/scene/image.h"
#include "core/scene/point3d.h"

namespace piazza {

// The figures `colmap model_analyzer` prints.
struct ModelStatistics {
  size_t num_cameras = 0;
  size_t num_images = 0;
  size_t num_registered_images = 0;
  size_t num_points3D = 0;
  size_t num_observations = 0;  // Sum of track lengths.
  size_t num_points2D = 0;      // All keypoints of all images.
  double mean_track_length = 0.0;
  double mean_observations_per_image = 0.0;  // Per registered image.
  double mean_reprojection_error = 0.0;      // Mean of the points' stored errors, pixels.
};

// Multi-line text in the layout of `colmap model_analyzer`.
std::string FormatStatistics(const ModelStatistics& stats);

class Reconstruction {
 public:
  // --- cameras, devices, images ---------------------------------------------------------
  // Each Add* throws CheckError if the id is taken or a referenced id is missing.
  void AddCamera(Camera camera);
  void AddDevice(Device device);
  // The image's points2D may already refer to 3D points (as when reading a file); those
  // links are checked by CheckConsistency(), not here.
  void AddImage(Image image);

  camera_t NextCameraId() const;
  image_t NextImageId() const;
  device_t NextDeviceId() const;
  point3D_t NextPoint3DId() const { return next_point3D_id_; }
  // New points get ids from `next` on at least (ids held elsewhere are never reused).
  void ReservePoint3DIds(point3D_t next) { next_point3D_id_ = std::max(next_point3D_id_, next); }

  bool ExistsCamera(camera_t id) const { return cameras_.count(id) > 0; }
  bool ExistsImage(image_t id) const { return images_.count(id) > 0; }
  bool ExistsPoint3D(point3D_t id) const { return points3D_.count(id) > 0; }
  bool ExistsDevice(device_t id) const { return devices_.count(id) > 0; }

  const Camera& GetCamera(camera_t id) const;
  Camera& GetCamera(camera_t id);
  const Image& GetImage(image_t id) const;
  Image& GetImage(image_t id);
  const Point3D& GetPoint3D(point3D_t id) const;
  Point3D& GetPoint3D(point3D_t id);
  const Device& GetDevice(device_t id) const;

  const std::map<camera_t, Camera>& Cameras() const { return cameras_; }
  const std::map<image_t, Image>& Images() const { return images_; }
  const std::map<point3D_t, Point3D>& Points3D() const { return points3D_; }
  const std::map<device_t, Device>& Devices() const { return devices_; }

  // --- 3D points and tracks ---------------------------------------------------------------
  // Adds a point and links every track element's keypoint to it. The keypoints must exist
  // and not observe another point. Returns the new id.
  point3D_t AddPoint3D(const Eigen::Vector3d& xyz, std::vector<TrackElement> track,
                       const std::array<uint8_t, 3>& color = {0, 0, 0});
  // Inserts a point with a given id without touching the images (for readers; see
  // CheckConsistency()).
  void InsertPoint3D(point3D_t id, Point3D point);
  // Adds one observation to an existing point.
  void AddObservation(point3D_t point3D_id, const TrackElement& element);
  // Removes one observation; deletes the point when fewer than two observations remain.
  void DeleteObservation(image_t image_id, point2D_t point2D_idx);
  // Removes the point and unlinks its keypoints.
  void DeletePoint3D(point3D_t point3D_id);

  // --- whole-model operations -------------------------------------------------------------
  // Applies new_from_old to every point and registered pose.
  void Transform(const Sim3d& new_from_old);
  // Recomputes every point's error as the mean reprojection error over its track, in pixels.
  void UpdatePointErrors();
  // Reprojection error of one observation, pixels; +inf when behind the camera.
  double ReprojectionError(point3D_t point3D_id, const TrackElement& element) const;

  ModelStatistics Statistics() const;

  // Throws CheckError describing the first inconsistency: an image whose camera is missing,
  // a keypoint referring to a missing point or to a point whose track does not list it, a
  // track element referring to a missing image or keypoint, or duplicate track elements.
  void CheckConsistency() const;

 private:
  std::map<camera_t, Camera> cameras_;
  std::map<image_t, Image> images_;
  std::map<point3D_t, Point3D> points3D_;
  std::map<device_t, Device> devices_;
  point3D_t next_point3D_id_ = 1;
};

}  // namespace piazza
