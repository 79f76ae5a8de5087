#include "core/features/two_view_geometry.h"

#include <opencv2/calib3d.hpp>
#include <opencv2/core/eigen.hpp>

#include <algorithm>
#include <cmath>

#include "core/geometry/triangulation.h"
#include "core/util/check.h"

namespace piazza {
namespace {

constexpr uint64_t kRansacSeed = 0x7770'0001ULL;
// recoverPose drops points farther than this many baselines as if at infinity (COLMAP's
// cheirality test uses the same bound).
constexpr double kMaxDepthInBaselines = 1000.0;

// E and F by MAGSAC++ in OpenCV's USAC framework. On a pair dominated by one plane the
// classic cv::RANSAC path picks a wrong E among the planar ambiguities (8 degrees of rotation
// error on the synthetic single-facade pair of the tests, against 0.16 with MAGSAC++).
constexpr int kRobustMethod = cv::USAC_MAGSAC;

// Seeds OpenCV's thread-local RNG and gives the caller its state back.
class ScopedRngSeed {
 public:
  explicit ScopedRngSeed(uint64_t seed) : saved_(cv::theRNG().state) { cv::theRNG().state = seed; }
  ~ScopedRngSeed() { cv::theRNG().state = saved_; }
  ScopedRngSeed(const ScopedRngSeed&) = delete;
  ScopedRngSeed& operator=(const ScopedRngSeed&) = delete;

 private:
  uint64_t saved_;
};

Eigen::Matrix3d ToEigen3x3(const cv::Mat& mat) {
  Eigen::Matrix3d result;
  cv::Mat top;
  mat.rowRange(0, 3).convertTo(top, CV_64F);
  cv::cv2eigen(top, result);
  return result;
}

std::vector<size_t> MaskIndices(const cv::Mat& mask, size_t count) {
  std::vector<size_t> indices;
  if (mask.empty()) return indices;
  PZ_CHECK_EQ(mask.total(), count);
  PZ_CHECK_EQ(mask.depth(), CV_8U);
  const cv::Mat bytes = mask.reshape(1, 1);
  for (size_t i = 0; i < count; ++i) {
    if (bytes.at<uchar>(0, static_cast<int>(i)) != 0) indices.push_back(i);
  }
  return indices;
}

// Homography inliers between two point sets (threshold in their units).
std::vector<size_t> FitHomography(const std::vector<cv::Point2d>& points1,
                                  const std::vector<cv::Point2d>& points2, double threshold,
                                  const TwoViewOptions& options, Eigen::Matrix3d* h) {
  cv::Mat mask;
  const cv::Mat homography = cv::findHomography(points1, points2, cv::RANSAC, threshold, mask,
                                                options.max_iterations, options.confidence);
  if (homography.rows < 3) return {};
  *h = ToEigen3x3(homography);
  return MaskIndices(mask, points1.size());
}

double Median(std::vector<double> values);

// Appends the rotations of the physically valid decompositions of `h` (fitted on undistorted
// pixels f * (u, v) of each camera): those in front of which the homography's inliers lie;
// and those with a translation as planar poses.
void AddHomographyRotations(const Eigen::Matrix3d& h, double focal1, double focal2,
                            const std::vector<Eigen::Vector2d>& keypoints1,
                            const std::vector<Eigen::Vector2d>& keypoints2,
                            const std::vector<FeatureMatch>& matches,
                            const std::vector<size_t>& homography_inliers, const Camera& camera1,
                            const Camera& camera2, std::vector<Eigen::Quaterniond>* rotations,
                            std::vector<TwoViewGeometry::PlanarPose>* poses) {
  if (h.isZero() || homography_inliers.size() < 4) return;
  // On normalised coordinates: H_n = K2^-1 H K1 with K = diag(f, f, 1).
  const Eigen::Matrix3d normalised = Eigen::Vector3d(1.0 / focal2, 1.0 / focal2, 1.0).asDiagonal() *
                                     h * Eigen::Vector3d(focal1, focal1, 1.0).asDiagonal();
  cv::Mat h_cv;
  cv::eigen2cv(normalised, h_cv);
  std::vector<cv::Mat> cv_rotations, translations, normals;
  const int count = cv::decomposeHomographyMat(h_cv, cv::Mat::eye(3, 3, CV_64F), cv_rotations,
                                               translations, normals);
  if (count <= 0) return;
  std::vector<cv::Point2f> before, after;
  for (const size_t i : homography_inliers) {
    const Eigen::Vector2d uv1 = camera1.CamFromImg(keypoints1[matches[i].idx1]);
    const Eigen::Vector2d uv2 = camera2.CamFromImg(keypoints2[matches[i].idx2]);
    before.emplace_back(static_cast<float>(uv1.x()), static_cast<float>(uv1.y()));
    after.emplace_back(static_cast<float>(uv2.x()), static_cast<float>(uv2.y()));
  }
  std::vector<int> valid;
  cv::filterHomographyDecompByVisibleRefpoints(cv_rotations, normals, before, after, valid);
  const Matrix3x4d cam1 = Rigid3d().ToMatrix();
  for (const int index : valid) {
    Eigen::Matrix3d r;
    Eigen::Vector3d t;
    cv::cv2eigen(cv_rotations[index], r);
    cv::cv2eigen(translations[index], t);
    rotations->push_back(Eigen::Quaterniond(r).normalized());
    if (t.norm() < 1e-9) continue;  // A pure rotation: no pose to start a model from.
    TwoViewGeometry::PlanarPose pose;
    pose.cam2_from_cam1 = Rigid3d(rotations->back(), t.normalized());
    const Matrix3x4d cam2 = pose.cam2_from_cam1.ToMatrix();
    const Eigen::Vector3d center2 = ProjectionCenter(pose.cam2_from_cam1);
    std::vector<double> angles;
    for (size_t k = 0; k < before.size(); ++k) {
      const std::optional<Eigen::Vector3d> point =
          TriangulatePoint(cam1, cam2, {before[k].x, before[k].y}, {after[k].x, after[k].y});
      if (!point || !HasPositiveDepth(cam1, *point) || !HasPositiveDepth(cam2, *point)) continue;
      angles.push_back(TriangulationAngle(Eigen::Vector3d::Zero(), center2, *point) * 180.0 / M_PI);
    }
    pose.num_in_front = angles.size();
    pose.median_triangulation_angle_deg = Median(std::move(angles));
    poses->push_back(pose);
  }
}

double Median(std::vector<double> values) {
  if (values.empty()) return 0.0;
  const auto middle = values.begin() + values.size() / 2;
  std::nth_element(values.begin(), middle, values.end());
  return *middle;
}

}  // namespace

bool TwoViewOptions::Check() const {
  return max_error_px > 0 && confidence > 0 && confidence < 1 && max_iterations >= 1 &&
         min_num_inliers >= 1 && max_homography_ratio > 0;
}

TwoViewGeometry EstimateTwoViewGeometry(const Camera& camera1,
                                        const std::vector<Eigen::Vector2d>& keypoints1,
                                        const Camera& camera2,
                                        const std::vector<Eigen::Vector2d>& keypoints2,
                                        const std::vector<FeatureMatch>& matches, bool calibrated,
                                        const TwoViewOptions& options) {
  PZ_CHECK(options.Check()) << "invalid two-view options";
  PZ_CHECK(!calibrated || (camera1.IsValid() && camera2.IsValid())) << "invalid camera";
  for (const FeatureMatch& match : matches) {
    PZ_CHECK_LT(match.idx1, keypoints1.size()) << "match index out of range";
    PZ_CHECK_LT(match.idx2, keypoints2.size()) << "match index out of range";
  }
  TwoViewGeometry geometry;
  // The minimal samples: five points for E, seven for F (eight for the refinement).
  const size_t min_matches =
      std::max<size_t>(static_cast<size_t>(options.min_num_inliers), calibrated ? 5 : 8);
  if (matches.size() < min_matches) return {};

  const ScopedRngSeed seed(kRansacSeed);
  const size_t n = matches.size();
  std::vector<size_t> inliers;        // Of E (in front of both cameras) or F.
  std::vector<size_t> model_inliers;  // Of E or F, for the homography ratio.
  std::vector<size_t> homography_inliers;

  if (calibrated) {
    std::vector<cv::Point2d> normalised1(n), normalised2(n), undistorted1(n), undistorted2(n);
    const double focal1 = camera1.MeanFocalLength();
    const double focal2 = camera2.MeanFocalLength();
    for (size_t i = 0; i < n; ++i) {
      const Eigen::Vector2d uv1 = camera1.CamFromImg(keypoints1[matches[i].idx1]);
      const Eigen::Vector2d uv2 = camera2.CamFromImg(keypoints2[matches[i].idx2]);
      normalised1[i] = {uv1.x(), uv1.y()};
      normalised2[i] = {uv2.x(), uv2.y()};
      undistorted1[i] = {focal1 * uv1.x(), focal1 * uv1.y()};
      undistorted2[i] = {focal2 * uv2.x(), focal2 * uv2.y()};
    }
    const double threshold = options.max_error_px / (0.5 * (focal1 + focal2));
    const cv::Mat identity = cv::Mat::eye(3, 3, CV_64F);
    cv::Mat mask;
    const cv::Mat essential =
        cv::findEssentialMat(normalised1, normalised2, identity, kRobustMethod, options.confidence,
                             threshold, options.max_iterations, mask);
    if (essential.rows < 3 || essential.cols != 3) return {};
    model_inliers = MaskIndices(mask, n);
    if (model_inliers.size() < static_cast<size_t>(options.min_num_inliers)) return {};
    geometry.E = ToEigen3x3(essential);

    cv::Mat rotation, translation;
    cv::Mat pose_mask = mask.clone();
    cv::recoverPose(essential.rowRange(0, 3), normalised1, normalised2, identity, rotation,
                    translation, kMaxDepthInBaselines, pose_mask);
    inliers = MaskIndices(pose_mask, n);
    Eigen::Matrix3d r;
    Eigen::Vector3d t;
    cv::cv2eigen(rotation, r);
    cv::cv2eigen(translation, t);
    geometry.cam2_from_cam1 = Rigid3d(Eigen::Quaterniond(r).normalized(), t.normalized());

    homography_inliers =
        FitHomography(undistorted1, undistorted2, options.max_error_px, options, &geometry.H);

    // Triangulation angles of the pose inliers.
    const Matrix3x4d cam1 = Rigid3d().ToMatrix();
    const Matrix3x4d cam2 = geometry.cam2_from_cam1.ToMatrix();
    const Eigen::Vector3d center2 = ProjectionCenter(geometry.cam2_from_cam1);
    std::vector<double> angles;
    for (const size_t i : inliers) {
      const std::optional<Eigen::Vector3d> point = TriangulatePoint(
          cam1, cam2, {normalised1[i].x, normalised1[i].y}, {normalised2[i].x, normalised2[i].y});
      if (!point || !HasPositiveDepth(cam1, *point) || !HasPositiveDepth(cam2, *point)) continue;
      angles.push_back(TriangulationAngle(Eigen::Vector3d::Zero(), center2, *point) * 180.0 / M_PI);
    }
    geometry.median_triangulation_angle_deg = Median(std::move(angles));
  } else {
    std::vector<cv::Point2d> pixels1(n), pixels2(n);
    for (size_t i = 0; i < n; ++i) {
      const Eigen::Vector2d& x1 = keypoints1[matches[i].idx1];
      const Eigen::Vector2d& x2 = keypoints2[matches[i].idx2];
      pixels1[i] = {x1.x(), x1.y()};
      pixels2[i] = {x2.x(), x2.y()};
    }
    cv::Mat mask;
    const cv::Mat fundamental =
        cv::findFundamentalMat(pixels1, pixels2, kRobustMethod, options.max_error_px,
                               options.confidence, options.max_iterations, mask);
    if (fundamental.rows < 3 || fundamental.cols != 3) return {};
    model_inliers = MaskIndices(mask, n);
    inliers = model_inliers;
    // The pixels are in COLMAP's convention, so F is too.
    geometry.F = ToEigen3x3(fundamental);
    homography_inliers =
        FitHomography(pixels1, pixels2, options.max_error_px, options, &geometry.H);
  }

  geometry.num_homography_inliers = homography_inliers.size();
  if (model_inliers.size() < static_cast<size_t>(options.min_num_inliers)) return {};
  const double homography_ratio =
      static_cast<double>(homography_inliers.size()) / static_cast<double>(model_inliers.size());
  if (homography_ratio > options.max_homography_ratio) {
    geometry.config = TwoViewGeometry::Config::kPlanarOrPanoramic;
    if (homography_inliers.size() > inliers.size()) inliers = homography_inliers;
  } else if (inliers.size() >= static_cast<size_t>(options.min_num_inliers)) {
    geometry.config =
        calibrated ? TwoViewGeometry::Config::kCalibrated : TwoViewGeometry::Config::kUncalibrated;
  } else {
    return {};
  }
  if (calibrated) {
    geometry.relative_rotations.push_back(geometry.cam2_from_cam1.rotation);
    if (geometry.config == TwoViewGeometry::Config::kPlanarOrPanoramic) {
      AddHomographyRotations(geometry.H, camera1.MeanFocalLength(), camera2.MeanFocalLength(),
                             keypoints1, keypoints2, matches, homography_inliers, camera1, camera2,
                             &geometry.relative_rotations, &geometry.planar_poses);
    }
  }
  geometry.inlier_matches.reserve(inliers.size());
  for (const size_t i : inliers) geometry.inlier_matches.push_back(matches[i]);
  return geometry;
}

}  // namespace piazza
