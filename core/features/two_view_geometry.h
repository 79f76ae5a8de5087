#pragma once
// Geometric verification of the matches between two images: the essential matrix (known
// intrinsics) or the fundamental matrix (unknown intrinsics), and a homography to detect
// planar scenes and pure rotations, each fitted robustly (RANSAC, Fischler & Bolles 1981, and
// its MAGSAC++ variant), following COLMAP's two-view geometry (Schoenberger & Frahm,
// "Structure-from-Motion Revisited", CVPR 2016).

#include <Eigen/Core>

#include <vector>

#include "core/features/matching.h"
#include "core/geometry/rigid3.h"
#include "core/scene/camera.h"

namespace piazza {

struct TwoViewOptions {
  // RANSAC threshold, pixels (for E it is divided by the mean focal length of the cameras).
  double max_error_px = 4.0;
  // Probability, in (0, 1), that RANSAC draws at least one outlier-free sample.
  double confidence = 0.9999;
  int max_iterations = 2000;  // RANSAC iterations, at most.
  int min_num_inliers = 15;   // Fewer inliers of E (or F): kDegenerate.
  // Homography inliers / E (or F) inliers above this: a planar scene or a pure rotation.
  double max_homography_ratio = 0.8;
  bool Check() const;
};

struct TwoViewGeometry {
  enum class Config {
    kDegenerate,        // Too few inliers: no geometry.
    kCalibrated,        // E and the relative pose with enough parallax-consistent inliers.
    kUncalibrated,      // F only (intrinsics unknown).
    kPlanarOrPanoramic  // A homography explains (almost) all inliers.
  };
  Config config = Config::kDegenerate;
  // The inliers: a subset of the input matches in their input order. For kCalibrated the
  // inliers of E in front of both cameras; for kUncalibrated those of F; for
  // kPlanarOrPanoramic the larger of the E (or F) and the homography inlier sets.
  std::vector<FeatureMatch> inlier_matches;
  // Relative pose (unit translation) from E and the cheirality test, when the input was
  // calibrated (kCalibrated, and kPlanarOrPanoramic from calibrated input: there the
  // rotation holds, the translation direction is arbitrary for a pure rotation); identity
  // otherwise.
  Rigid3d cam2_from_cam1;
  // x2_norm^T E x1_norm = 0 on normalised (undistorted) coordinates (calibrated input).
  Eigen::Matrix3d E = Eigen::Matrix3d::Zero();
  // x2^T F x1 = 0 on pixels, COLMAP convention (uncalibrated input).
  Eigen::Matrix3d F = Eigen::Matrix3d::Zero();
  // x2 ~ H x1: on pixels for uncalibrated input; for calibrated input on undistorted pixels
  // f_mean * (u, v) of each camera (principal point at the origin).
  Eigen::Matrix3d H = Eigen::Matrix3d::Zero();
  size_t num_homography_inliers = 0;
  // Candidate rotations cam2_from_cam1 for pose checks (calibrated input): E's; for
  // kPlanarOrPanoramic also those of the homography's physically valid decompositions
  // (Malis & Vargas 2007), since E of a (nearly) planar scene can be wrong while one of
  // the homography's solutions holds the true rotation.
  std::vector<Eigen::Quaterniond> relative_rotations;
  // Median angle between the rays of the inliers triangulated with cam2_from_cam1, degrees
  // (calibrated input only; 0 otherwise).
  double median_triangulation_angle_deg = 0.0;
  // kPlanarOrPanoramic from calibrated input: the homography's physically valid
  // decompositions with a translation, as relative poses (unit translation). A plane seen
  // from two views leaves two of them (Malis & Vargas 2007); a third view tells which.
  struct PlanarPose {
    Rigid3d cam2_from_cam1;
    double median_triangulation_angle_deg = 0.0;  // Of the homography inliers in front.
    size_t num_in_front = 0;                      // Homography inliers in front of both.
  };
  std::vector<PlanarPose> planar_poses;
  bool IsValid() const { return config != Config::kDegenerate; }
};

// Verifies `matches` between `keypoints1` (of camera1) and `keypoints2` (of camera2), all
// keypoints in pixels (COLMAP convention).
// Calibrated: keypoints are undistorted to normalised coordinates with Camera::CamFromImg;
// the essential matrix (five-point solver, Nister, PAMI 2004) by cv::findEssentialMat with
// MAGSAC++ (Barath, Noskova, Ivashechkin & Matas, CVPR 2020; cv::USAC_MAGSAC) at threshold
// max_error_px / mean focal length; the pose and the cheirality inliers (points closer than
// 1000 baselines in front of both cameras) by cv::recoverPose. Uncalibrated: the fundamental
// matrix by cv::findFundamentalMat (cv::USAC_MAGSAC: seven-point samples) on pixels. Both:
// a homography by cv::findHomography (cv::RANSAC, same pixel threshold) for the planar /
// rotation test: more than max_homography_ratio of the E (or F) inliers gives
// kPlanarOrPanoramic; a pure rotation then has a median triangulation angle near zero, a
// plane seen with parallax does not.
// Deterministic (OpenCV's thread-local RNG is seeded inside and restored after). Fewer than
// options.min_num_inliers inliers gives kDegenerate with everything else empty (an expected
// outcome, not an error). Throws CheckError for invalid options, a match index out of range
// or, when calibrated, an invalid camera. The cameras are not read when uncalibrated.
TwoViewGeometry EstimateTwoViewGeometry(const Camera& camera1,
                                        const std::vector<Eigen::Vector2d>& keypoints1,
                                        const Camera& camera2,
                                        const std::vector<Eigen::Vector2d>& keypoints2,
                                        const std::vector<FeatureMatch>& matches, bool calibrated,
                                        const TwoViewOptions& options = {});

}  // namespace piazza
