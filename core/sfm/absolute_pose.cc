#include "core/sfm/absolute_pose.h"

#include <opencv2/calib3d.hpp>
#include <opencv2/core/eigen.hpp>

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>

#include "core/util/check.h"

namespace piazza {
namespace {

// Inliers of a pose (points in front, reprojection within the threshold) and their summed
// squared error, for tie-breaking.
std::vector<int> InliersOf(const Rigid3d& cam_from_world, const std::vector<cv::Point3d>& points,
                           const std::vector<cv::Point2d>& image_points, double max_error,
                           double* cost) {
  const Eigen::Matrix3d rotation = cam_from_world.rotation.toRotationMatrix();
  const double max_squared = max_error * max_error;
  std::vector<int> inliers;
  *cost = 0.0;
  for (size_t i = 0; i < points.size(); ++i) {
    const Eigen::Vector3d in_cam =
        rotation * Eigen::Vector3d(points[i].x, points[i].y, points[i].z) +
        cam_from_world.translation;
    if (in_cam.z() <= std::numeric_limits<double>::epsilon()) {
      *cost += max_squared;
      continue;
    }
    const double dx = in_cam.x() / in_cam.z() - image_points[i].x;
    const double dy = in_cam.y() / in_cam.z() - image_points[i].y;
    const double squared = dx * dx + dy * dy;
    if (squared <= max_squared) {
      inliers.push_back(static_cast<int>(i));
      *cost += squared;
    } else {
      *cost += max_squared;
    }
  }
  return inliers;
}

}  // namespace

Rigid3d PoseFromRodrigues(const cv::Mat& rvec, const cv::Mat& tvec) {
  cv::Mat rotation_cv;
  cv::Rodrigues(rvec, rotation_cv);
  Eigen::Matrix3d rotation;
  cv::cv2eigen(rotation_cv, rotation);
  return Rigid3d(Eigen::Quaterniond(rotation).normalized(),
                 Eigen::Vector3d(tvec.at<double>(0), tvec.at<double>(1), tvec.at<double>(2)));
}

void PoseToRodrigues(const Rigid3d& pose, cv::Mat* rvec, cv::Mat* tvec) {
  cv::Mat rotation_cv;
  cv::eigen2cv(Eigen::Matrix3d(pose.rotation.toRotationMatrix()), rotation_cv);
  cv::Rodrigues(rotation_cv, *rvec);
  *tvec =
      (cv::Mat_<double>(3, 1) << pose.translation.x(), pose.translation.y(), pose.translation.z());
}

std::optional<AbsolutePoseRansacResult> EstimateAbsolutePoseRansac(
    const std::vector<cv::Point3d>& points, const std::vector<cv::Point2d>& image_points,
    const AbsolutePoseRansacOptions& options) {
  PZ_CHECK(options.Check()) << "invalid absolute pose RANSAC options";
  PZ_CHECK_EQ(points.size(), image_points.size());
  const size_t n = points.size();
  if (n < 4) return std::nullopt;
  const cv::Mat identity = cv::Mat::eye(3, 3, CV_64F);
  std::mt19937_64 rng(options.seed);
  std::uniform_int_distribution<size_t> pick(0, n - 1);

  std::optional<AbsolutePoseRansacResult> best;
  double best_cost = std::numeric_limits<double>::infinity();
  int needed = options.max_iterations;
  int iteration = 0;
  std::vector<cv::Point3d> sample_points(3);
  std::vector<cv::Point2d> sample_image(3);
  for (; iteration < std::min(needed, options.max_iterations); ++iteration) {
    size_t sample[3];
    sample[0] = pick(rng);
    do sample[1] = pick(rng);
    while (sample[1] == sample[0]);
    do sample[2] = pick(rng);
    while (sample[2] == sample[0] || sample[2] == sample[1]);
    for (int k = 0; k < 3; ++k) {
      sample_points[k] = points[sample[k]];
      sample_image[k] = image_points[sample[k]];
    }
    std::vector<cv::Mat> rvecs, tvecs;
    int found = 0;
    try {
      found = cv::solveP3P(sample_points, sample_image, identity, cv::noArray(), rvecs, tvecs,
                           cv::SOLVEPNP_AP3P);
    } catch (const cv::Exception&) {
      continue;  // A degenerate sample (collinear points).
    }
    for (int s = 0; s < found; ++s) {
      const Rigid3d pose = PoseFromRodrigues(rvecs[s], tvecs[s]);
      if (!pose.rotation.coeffs().allFinite() || !pose.translation.allFinite()) continue;
      double cost = 0.0;
      std::vector<int> inliers = InliersOf(pose, points, image_points, options.max_error, &cost);
      if (inliers.size() < 4) continue;
      if (best && (inliers.size() < best->inliers.size() ||
                   (inliers.size() == best->inliers.size() && cost >= best_cost))) {
        continue;
      }
      best = AbsolutePoseRansacResult{pose, std::move(inliers), 0};
      best_cost = cost;
      // Iterations for `confidence` that some all-inlier sample was drawn.
      const double ratio = static_cast<double>(best->inliers.size()) / static_cast<double>(n);
      const double all_inliers = std::pow(ratio, 3.0);
      needed = all_inliers >= 1.0 ? 1
                                  : static_cast<int>(std::ceil(std::log(1.0 - options.confidence) /
                                                               std::log(1.0 - all_inliers)));
    }
  }
  if (!best) return std::nullopt;
  best->num_iterations = iteration;
  // Local optimisation: a pose from all the inliers (EPnP, Lepetit et al. 2009; kept when it
  // explains them better than the minimal sample's), refined by Levenberg-Marquardt on the
  // reprojection error to convergence (the focal-length / distance trade-off of a narrow view
  // is a long, flat valley), then the refined pose's inliers, and again while that keeps at
  // least as many.
  const cv::TermCriteria converged(cv::TermCriteria::COUNT + cv::TermCriteria::EPS, 100, 1e-12);
  for (int round = 0; round < 3; ++round) {
    std::vector<cv::Point3d> inlier_points;
    std::vector<cv::Point2d> inlier_image;
    for (const int i : best->inliers) {
      inlier_points.push_back(points[i]);
      inlier_image.push_back(image_points[i]);
    }
    cv::Mat rvec, tvec;
    PoseToRodrigues(best->cam_from_world, &rvec, &tvec);
    if (round == 0) {
      cv::Mat epnp_rvec, epnp_tvec;
      if (cv::solvePnP(inlier_points, inlier_image, identity, cv::noArray(), epnp_rvec, epnp_tvec,
                       false, cv::SOLVEPNP_EPNP)) {
        const Rigid3d epnp = PoseFromRodrigues(epnp_rvec, epnp_tvec);
        double epnp_cost = 0.0, sample_cost = 0.0;
        InliersOf(epnp, inlier_points, inlier_image, options.max_error, &epnp_cost);
        InliersOf(best->cam_from_world, inlier_points, inlier_image, options.max_error,
                  &sample_cost);
        if (epnp.translation.allFinite() && epnp_cost < sample_cost) {
          rvec = epnp_rvec;
          tvec = epnp_tvec;
        }
      }
    }
    cv::solvePnPRefineLM(inlier_points, inlier_image, identity, cv::noArray(), rvec, tvec,
                         converged);
    const Rigid3d refined = PoseFromRodrigues(rvec, tvec);
    double cost = 0.0;
    std::vector<int> refined_inliers =
        InliersOf(refined, points, image_points, options.max_error, &cost);
    if (!refined.translation.allFinite() || refined_inliers.size() < best->inliers.size()) break;
    const bool same = refined_inliers == best->inliers;
    best->cam_from_world = refined;
    best->inliers = std::move(refined_inliers);
    if (same) break;
  }
  return best;
}

}  // namespace piazza
