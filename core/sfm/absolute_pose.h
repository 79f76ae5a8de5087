#pragma once
// Absolute pose from 2D-3D correspondences: P3P (OpenCV's AP3P, Ke & Roumeliotis 2017) in
// RANSAC with an explicit seed, then Levenberg-Marquardt refinement on the inliers.
// OpenCV's solvePnPRansac draws its samples from a generator of its own that
// cv::setRNGSeed does not reach; here the caller's seed decides, so a registration is
// repeatable whatever ran before it.

#include <opencv2/core.hpp>

#include <cstdint>
#include <optional>
#include <vector>

#include "core/geometry/rigid3.h"

namespace piazza {

struct AbsolutePoseRansacOptions {
  double max_error = 0.01;  // Inlier threshold in normalised image units (pixels / focal).
  int max_iterations = 2000;
  double confidence = 0.9999;  // Stops once a better model is this unlikely.
  uint64_t seed = 0;
  bool Check() const {
    return max_error > 0 && max_iterations > 0 && confidence > 0 && confidence < 1;
  }
};

struct AbsolutePoseRansacResult {
  Rigid3d cam_from_world;
  std::vector<int> inliers;  // Indices into the correspondences, ascending.
  int num_iterations = 0;
};

// OpenCV's rotation vector and translation to and from a pose (cam_from_world).
Rigid3d PoseFromRodrigues(const cv::Mat& rvec, const cv::Mat& tvec);
void PoseToRodrigues(const Rigid3d& pose, cv::Mat* rvec, cv::Mat* tvec);

// `points` in the world, `image_points` normalised (undistorted, divided by the focal
// length). nullopt with fewer than 4 correspondences or when no sample gives 4 inliers.
std::optional<AbsolutePoseRansacResult> EstimateAbsolutePoseRansac(
    const std::vector<cv::Point3d>& points, const std::vector<cv::Point2d>& image_points,
    const AbsolutePoseRansacOptions& options);

}  // namespace piazza
