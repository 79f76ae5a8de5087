#include "core/dense/undistortion.h"

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>

#include "core/util/check.h"

namespace piazza::dense {

Camera UndistortedCamera(const Camera& camera, int max_image_size) {
  PZ_CHECK(camera.IsValid());
  const double longer = static_cast<double>(std::max(camera.width, camera.height));
  const double scale =
      max_image_size > 0 && longer > max_image_size ? max_image_size / longer : 1.0;
  Camera pinhole;
  pinhole.camera_id = camera.camera_id;
  pinhole.model_id = CameraModelId::kPinhole;
  pinhole.width = std::max<size_t>(1, static_cast<size_t>(std::lround(camera.width * scale)));
  pinhole.height = std::max<size_t>(1, static_cast<size_t>(std::lround(camera.height * scale)));
  // Scale about the image corner so pixel centres map onto pixel centres of the resized grid.
  const double sx = static_cast<double>(pinhole.width) / camera.width;
  const double sy = static_cast<double>(pinhole.height) / camera.height;
  const Eigen::Matrix3d k = camera.CalibrationMatrix();
  pinhole.params = {k(0, 0) * sx, k(1, 1) * sy, k(0, 2) * sx, k(1, 2) * sy};
  return pinhole;
}

cv::Mat UndistortImage(const cv::Mat& image, const Camera& camera, const Camera& pinhole) {
  PZ_CHECK_EQ(static_cast<size_t>(image.cols), camera.width);
  PZ_CHECK_EQ(static_cast<size_t>(image.rows), camera.height);
  PZ_CHECK(pinhole.model_id == CameraModelId::kPinhole && pinhole.IsValid());
  // Shrinking by bilinear sampling alone aliases; average areas down to about the target
  // size first and sample in that image.
  cv::Mat source = image;
  double shrink = 1.0;
  const double ratio = static_cast<double>(camera.width) / pinhole.width;
  if (ratio > 1.5) {
    shrink = 1.0 / ratio;
    cv::resize(image, source,
               cv::Size(std::max(1, static_cast<int>(std::lround(image.cols * shrink))),
                        std::max(1, static_cast<int>(std::lround(image.rows * shrink)))),
               0, 0, cv::INTER_AREA);
  }
  const double sx = static_cast<double>(source.cols) / image.cols;
  const double sy = static_cast<double>(source.rows) / image.rows;
  cv::Mat map_x(static_cast<int>(pinhole.height), static_cast<int>(pinhole.width), CV_32FC1);
  cv::Mat map_y(map_x.size(), CV_32FC1);
  const double fx = pinhole.params[0], fy = pinhole.params[1];
  const double cx = pinhole.params[2], cy = pinhole.params[3];
  for (int row = 0; row < map_x.rows; ++row) {
    for (int col = 0; col < map_x.cols; ++col) {
      const Eigen::Vector2d uv((col + 0.5 - cx) / fx, (row + 0.5 - cy) / fy);
      const Eigen::Vector2d xy = camera.ImgFromCam(uv);
      // COLMAP pixels have their centre at +0.5; OpenCV's at the integer.
      map_x.at<float>(row, col) = static_cast<float>(xy.x() * sx - 0.5);
      map_y.at<float>(row, col) = static_cast<float>(xy.y() * sy - 0.5);
    }
  }
  cv::Mat undistorted;
  cv::remap(source, undistorted, map_x, map_y, cv::INTER_LINEAR, cv::BORDER_CONSTANT,
            cv::Scalar::all(0));
  return undistorted;
}

Reconstruction UndistortReconstruction(const Reconstruction& model, int max_image_size) {
  Reconstruction result;
  for (const auto& [id, device] : model.Devices()) result.AddDevice(device);
  for (const auto& [id, camera] : model.Cameras()) {
    result.AddCamera(UndistortedCamera(camera, max_image_size));
  }
  for (const auto& [id, image] : model.Images()) {
    if (!image.registered) continue;
    const Camera& camera = model.GetCamera(image.camera_id);
    const Camera& pinhole = result.GetCamera(image.camera_id);
    Image copy = image;
    for (Point2D& point : copy.points2D) {
      point.xy = pinhole.ImgFromCam(camera.CamFromImg(point.xy));
      point.point3D_id = kInvalidPoint3DId;
    }
    result.AddImage(std::move(copy));
  }
  for (const auto& [id, point] : model.Points3D()) {
    std::vector<TrackElement> track;
    for (const TrackElement& element : point.track) {
      if (result.ExistsImage(element.image_id)) track.push_back(element);
    }
    if (track.size() < 2) continue;
    const point3D_t new_id = result.AddPoint3D(point.xyz, std::move(track), point.color);
    result.GetPoint3D(new_id).error = point.error;
  }
  return result;
}

}  // namespace piazza::dense
