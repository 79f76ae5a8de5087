#include "core/scene/reconstruction.h"

#include <cmath>
#include <limits>
#include <set>
#include <sstream>

#include "core/util/check.h"

namespace piazza {

size_t Image::NumPoints3D() const {
  size_t count = 0;
  for (const Point2D& point : points2D) count += point.HasPoint3D() ? 1 : 0;
  return count;
}

std::vector<Eigen::Vector2d> Image::KeypointPositions() const {
  std::vector<Eigen::Vector2d> positions;
  positions.reserve(points2D.size());
  for (const Point2D& point : points2D) positions.push_back(point.xy);
  return positions;
}

std::string FormatStatistics(const ModelStatistics& stats) {
  std::ostringstream out;
  out.setf(std::ios::fixed);
  out.precision(6);
  out << "Cameras: " << stats.num_cameras << "\n"
      << "Images: " << stats.num_images << "\n"
      << "Registered images: " << stats.num_registered_images << "\n"
      << "Points: " << stats.num_points3D << "\n"
      << "Observations: " << stats.num_observations << "\n"
      << "Mean track length: " << stats.mean_track_length << "\n"
      << "Mean observations per image: " << stats.mean_observations_per_image << "\n"
      << "Mean reprojection error: " << stats.mean_reprojection_error << "px\n";
  return out.str();
}

void Reconstruction::AddCamera(Camera camera) {
  PZ_CHECK(camera.IsValid()) << "invalid camera " << camera.camera_id;
  const camera_t id = camera.camera_id;
  PZ_CHECK(cameras_.emplace(id, std::move(camera)).second) << "duplicate camera id " << id;
}

void Reconstruction::AddDevice(Device device) {
  const device_t id = device.device_id;
  PZ_CHECK(devices_.emplace(id, std::move(device)).second) << "duplicate device id " << id;
}

void Reconstruction::AddImage(Image image) {
  PZ_CHECK(ExistsCamera(image.camera_id))
      << "image " << image.image_id << " refers to missing camera " << image.camera_id;
  const image_t id = image.image_id;
  PZ_CHECK(images_.emplace(id, std::move(image)).second) << "duplicate image id " << id;
}

camera_t Reconstruction::NextCameraId() const {
  return cameras_.empty() ? 1 : cameras_.rbegin()->first + 1;
}

image_t Reconstruction::NextImageId() const {
  return images_.empty() ? 1 : images_.rbegin()->first + 1;
}

device_t Reconstruction::NextDeviceId() const {
  return devices_.empty() ? 1 : devices_.rbegin()->first + 1;
}

#define PZ_GETTER(Type, Name, map, id_type)                            \
  const Type& Reconstruction::Get##Name(id_type id) const {            \
    const auto it = map.find(id);                                      \
    PZ_CHECK(it != map.end()) << #Name " " << id << " does not exist"; \
    return it->second;                                                 \
  }
PZ_GETTER(Camera, Camera, cameras_, camera_t)
PZ_GETTER(Image, Image, images_, image_t)
PZ_GETTER(Point3D, Point3D, points3D_, point3D_t)
PZ_GETTER(Device, Device, devices_, device_t)
#undef PZ_GETTER

Camera& Reconstruction::GetCamera(camera_t id) {
  return const_cast<Camera&>(std::as_const(*this).GetCamera(id));
}
Image& Reconstruction::GetImage(image_t id) {
  return const_cast<Image&>(std::as_const(*this).GetImage(id));
}
Point3D& Reconstruction::GetPoint3D(point3D_t id) {
  return const_cast<Point3D&>(std::as_const(*this).GetPoint3D(id));
}

point3D_t Reconstruction::AddPoint3D(const Eigen::Vector3d& xyz, std::vector<TrackElement> track,
                                     const std::array<uint8_t, 3>& color) {
  const point3D_t id = next_point3D_id_;
  for (const TrackElement& element : track) {
    Image& image = GetImage(element.image_id);
    PZ_CHECK_LT(element.point2D_idx, image.points2D.size());
    PZ_CHECK(!image.points2D[element.point2D_idx].HasPoint3D())
        << "keypoint " << element.point2D_idx << " of image " << element.image_id
        << " already observes a point";
  }
  for (const TrackElement& element : track) {
    GetImage(element.image_id).points2D[element.point2D_idx].point3D_id = id;
  }
  Point3D point;
  point.xyz = xyz;
  point.color = color;
  point.track = std::move(track);
  points3D_.emplace(id, std::move(point));
  next_point3D_id_ = id + 1;
  return id;
}

void Reconstruction::InsertPoint3D(point3D_t id, Point3D point) {
  PZ_CHECK_NE(id, kInvalidPoint3DId);
  PZ_CHECK(points3D_.emplace(id, std::move(point)).second) << "duplicate point id " << id;
  next_point3D_id_ = std::max(next_point3D_id_, id + 1);
}

void Reconstruction::AddObservation(point3D_t point3D_id, const TrackElement& element) {
  Point3D& point = GetPoint3D(point3D_id);
  Image& image = GetImage(element.image_id);
  PZ_CHECK_LT(element.point2D_idx, image.points2D.size());
  Point2D& keypoint = image.points2D[element.point2D_idx];
  PZ_CHECK(!keypoint.HasPoint3D()) << "keypoint already observes point " << keypoint.point3D_id;
  keypoint.point3D_id = point3D_id;
  point.track.push_back(element);
}

void Reconstruction::DeleteObservation(image_t image_id, point2D_t point2D_idx) {
  Image& image = GetImage(image_id);
  PZ_CHECK_LT(point2D_idx, image.points2D.size());
  const point3D_t point3D_id = image.points2D[point2D_idx].point3D_id;
  PZ_CHECK(point3D_id != kInvalidPoint3DId) << "keypoint observes no point";
  Point3D& point = GetPoint3D(point3D_id);
  if (point.track.size() <= 2) {
    DeletePoint3D(point3D_id);
    return;
  }
  std::erase(point.track, TrackElement{image_id, point2D_idx});
  image.points2D[point2D_idx].point3D_id = kInvalidPoint3DId;
}

void Reconstruction::DeletePoint3D(point3D_t point3D_id) {
  const Point3D& point = GetPoint3D(point3D_id);
  for (const TrackElement& element : point.track) {
    GetImage(element.image_id).points2D.at(element.point2D_idx).point3D_id = kInvalidPoint3DId;
  }
  points3D_.erase(point3D_id);
}

void Reconstruction::Transform(const Sim3d& new_from_old) {
  for (auto& [id, point] : points3D_) point.xyz = new_from_old * point.xyz;
  for (auto& [id, image] : images_) {
    if (image.registered) image.cam_from_world = TransformPose(new_from_old, image.cam_from_world);
  }
}

double Reconstruction::ReprojectionError(point3D_t point3D_id, const TrackElement& element) const {
  const Image& image = GetImage(element.image_id);
  const Camera& camera = GetCamera(image.camera_id);
  const Eigen::Vector3d in_cam = image.cam_from_world * GetPoint3D(point3D_id).xyz;
  if (in_cam.z() <= 0) return std::numeric_limits<double>::infinity();
  const Eigen::Vector2d projected = camera.ImgFromCam(in_cam.hnormalized());
  return (projected - image.points2D.at(element.point2D_idx).xy).norm();
}

void Reconstruction::UpdatePointErrors() {
  for (auto& [id, point] : points3D_) {
    double sum = 0.0;
    for (const TrackElement& element : point.track) sum += ReprojectionError(id, element);
    point.error = point.track.empty() ? -1.0 : sum / static_cast<double>(point.track.size());
  }
}

ModelStatistics Reconstruction::Statistics() const {
  ModelStatistics stats;
  stats.num_cameras = cameras_.size();
  stats.num_images = images_.size();
  for (const auto& [id, image] : images_) {
    stats.num_registered_images += image.registered ? 1 : 0;
    stats.num_points2D += image.points2D.size();
  }
  stats.num_points3D = points3D_.size();
  double error_sum = 0.0;
  size_t num_errors = 0;
  for (const auto& [id, point] : points3D_) {
    stats.num_observations += point.track.size();
    if (point.HasError()) {
      error_sum += point.error;
      ++num_errors;
    }
  }
  if (stats.num_points3D > 0) {
    stats.mean_track_length =
        static_cast<double>(stats.num_observations) / static_cast<double>(stats.num_points3D);
  }
  if (stats.num_registered_images > 0) {
    stats.mean_observations_per_image = static_cast<double>(stats.num_observations) /
                                        static_cast<double>(stats.num_registered_images);
  }
  if (num_errors > 0) stats.mean_reprojection_error = error_sum / static_cast<double>(num_errors);
  return stats;
}

void Reconstruction::CheckConsistency() const {
  for (const auto& [image_id, image] : images_) {
    PZ_CHECK(ExistsCamera(image.camera_id))
        << "image " << image_id << " refers to missing camera " << image.camera_id;
    for (size_t idx = 0; idx < image.points2D.size(); ++idx) {
      const point3D_t point3D_id = image.points2D[idx].point3D_id;
      if (point3D_id == kInvalidPoint3DId) continue;
      const auto it = points3D_.find(point3D_id);
      PZ_CHECK(it != points3D_.end()) << "keypoint " << idx << " of image " << image_id
                                      << " refers to missing point " << point3D_id;
      const TrackElement element{image_id, static_cast<point2D_t>(idx)};
      PZ_CHECK(std::find(it->second.track.begin(), it->second.track.end(), element) !=
               it->second.track.end())
          << "point " << point3D_id << " does not list keypoint " << idx << " of image "
          << image_id;
    }
  }
  for (const auto& [point3D_id, point] : points3D_) {
    std::set<std::pair<image_t, point2D_t>> seen;
    for (const TrackElement& element : point.track) {
      const auto it = images_.find(element.image_id);
      PZ_CHECK(it != images_.end())
          << "point " << point3D_id << " refers to missing image " << element.image_id;
      PZ_CHECK_LT(element.point2D_idx, it->second.points2D.size())
          << "point " << point3D_id << " refers to a missing keypoint of image "
          << element.image_id;
      PZ_CHECK_EQ(it->second.points2D[element.point2D_idx].point3D_id, point3D_id)
          << "keypoint " << element.point2D_idx << " of image " << element.image_id
          << " does not refer back to point";
      PZ_CHECK(seen.insert({element.image_id, element.point2D_idx}).second)
          << "point " << point3D_id << " lists an observation twice";
    }
  }
}

}  // namespace piazza
