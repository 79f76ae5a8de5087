#include "core/sfm/incremental_mapper.h"

#include <opencv2/calib3d.hpp>

#include <Eigen/Eigenvalues>

#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <random>
#include <tuple>
#include <unordered_map>

#include <spdlog/spdlog.h>

#include "core/features/matching.h"
#include "core/geometry/similarity.h"
#include "core/geometry/triangulation.h"
#include "core/sfm/absolute_pose.h"
#include "core/util/check.h"

namespace piazza {
namespace {

constexpr double kDegToRad = M_PI / 180.0;

// Reprojection error of a world point seen from a pose, pixels (+inf behind the camera).
double ReprojectionErrorPx(const Rigid3d& cam_from_world, const Camera& camera,
                           const Eigen::Vector3d& xyz, const Eigen::Vector2d& observed) {
  const Eigen::Vector3d in_cam = cam_from_world * xyz;
  if (in_cam.z() <= std::numeric_limits<double>::epsilon()) {
    return std::numeric_limits<double>::infinity();
  }
  return (camera.ImgFromCam(in_cam.hnormalized()) - observed).norm();
}

double ReprojectionErrorPx(const Image& image, const Camera& camera, const Eigen::Vector3d& xyz,
                           const Eigen::Vector2d& observed) {
  return ReprojectionErrorPx(image.cam_from_world, camera, xyz, observed);
}

}  // namespace

bool MapperOptions::Check() const {
  return init_min_num_inliers > 0 && init_min_tri_angle_deg > 0 && abs_pose_max_error_px > 0 &&
         abs_pose_min_num_inliers >= 4 && tri_min_angle_deg > 0 && tri_max_error_px > 0 &&
         complete_max_error_px > 0 && merge_tracks_max_error_px > 0 && filter_max_error_px > 0 &&
         projection_min_track_length >= 2 && projection_max_error_px > 0 &&
         projection_max_view_angle_deg > 0 && projection_max_view_angle_deg < 180 &&
         projection_max_descriptor_distance > 0 && projection_max_hamming_distance > 0 &&
         projection_max_ratio > 0 && projection_max_ratio <= 1 && local_ba_num_images >= 1 &&
         merge_min_num_points >= 3 && merge_min_inlier_ratio > 0 && merge_min_inlier_ratio <= 1 &&
         merge_max_relative_error > 0 && focal_search_min_factor > 0 &&
         focal_search_max_factor > focal_search_min_factor && focal_search_steps >= 2 &&
         focal_search_min_correspondences >= abs_pose_min_num_inliers &&
         abs_pose_max_epipolar_error_px > 0 && abs_pose_max_pair_contradiction >= 0 &&
         abs_pose_max_pair_contradiction <= 1 && abs_pose_max_contradicting_share >= 0 &&
         abs_pose_max_contradicting_share <= 1 && temporal_neighbour_max_seconds >= 0 &&
         abs_pose_ambiguity_ratio > 0 && relative_rotation_min_images_of_camera >= 2 &&
         relative_rotation_max_neighbours >= 2;
}

model_t IncrementalMapper::ModelOf(image_t image_id) const {
  const auto it = model_of_.find(image_id);
  return it == model_of_.end() ? kNoModel : it->second;
}

model_t IncrementalMapper::ModelOfPoint(point3D_t point3D_id) const {
  return ModelOf(reconstruction_->GetPoint3D(point3D_id).track.front().image_id);
}

std::map<model_t, size_t> IncrementalMapper::ModelSizes() const {
  std::map<model_t, size_t> sizes;
  for (const auto& [image_id, model] : model_of_) ++sizes[model];
  return sizes;
}

std::pair<image_t, image_t> IncrementalMapper::GaugeImages(model_t model) const {
  std::vector<image_t> chosen;
  if (const auto it = initial_pairs_.find(model); it != initial_pairs_.end()) {
    for (const image_t id : {it->second.first, it->second.second}) {
      if (ModelOf(id) == model) chosen.push_back(id);
    }
  }
  for (auto it = model_of_.begin(); it != model_of_.end() && chosen.size() < 2; ++it) {
    if (it->second == model && (chosen.empty() || chosen.front() != it->first)) {
      chosen.push_back(it->first);
    }
  }
  PZ_CHECK_EQ(chosen.size(), 2u) << "model " << model << " has fewer than two images";
  return {chosen[0], chosen[1]};
}

std::optional<std::pair<image_t, image_t>> IncrementalMapper::FindInitialPair(
    const MapperOptions& options, const TwoViewOptions& two_view_options,
    const std::set<image_t>& candidates) const {
  auto pairs = graph_->Pairs();
  std::sort(pairs.begin(), pairs.end(),
            [](const auto& a, const auto& b) { return a.second > b.second; });
  int tried = 0;
  std::optional<std::pair<image_t, image_t>> best;
  std::pair<std::pair<image_t, image_t>, double> best_general{{}, 0.0}, best_planar{{}, 0.0};
  for (const auto& [key, num_matches] : pairs) {
    if (static_cast<int>(num_matches) < options.init_min_num_inliers) break;
    if (!candidates.count(key.first) || !candidates.count(key.second)) continue;
    const Image& image1 = reconstruction_->GetImage(key.first);
    const Image& image2 = reconstruction_->GetImage(key.second);
    if (image1.registered || image2.registered) continue;
    if (++tried > options.init_max_pairs_tried) break;
    const TwoViewGeometry geometry = EstimateTwoViewGeometry(
        reconstruction_->GetCamera(image1.camera_id), image1.KeypointPositions(),
        reconstruction_->GetCamera(image2.camera_id), image2.KeypointPositions(),
        graph_->Matches(key.first, key.second), true, two_view_options);
    spdlog::trace("initial pair {} {}: config {}, {} inliers, {} homography inliers, {:.1f} deg",
                  image1.name, image2.name, static_cast<int>(geometry.config),
                  geometry.inlier_matches.size(), geometry.num_homography_inliers,
                  geometry.median_triangulation_angle_deg);
    const bool planar = geometry.config == TwoViewGeometry::Config::kPlanarOrPanoramic;
    if (!planar && geometry.config != TwoViewGeometry::Config::kCalibrated) continue;
    if (static_cast<int>(geometry.inlier_matches.size()) < options.init_min_num_inliers) continue;
    double angle = geometry.median_triangulation_angle_deg;
    if (planar) {
      // The essential matrix of a plane is ambiguous: the angle is that of the homography's
      // best pose with (nearly) every inlier in front; a pure rotation has none.
      angle = 0.0;
      for (const TwoViewGeometry::PlanarPose& pose : geometry.planar_poses) {
        if (pose.num_in_front >= 0.9 * geometry.num_homography_inliers) {
          angle = std::max(angle, pose.median_triangulation_angle_deg);
        }
      }
    } else if (geometry.num_homography_inliers >
               options.init_max_homography_ratio * geometry.inlier_matches.size()) {
      continue;
    }
    if (angle < options.init_min_tri_angle_deg) continue;
    // Many inliers and a wide baseline both make a stable start.
    const double score =
        static_cast<double>(geometry.inlier_matches.size()) * std::min(angle, 15.0);
    auto& [best_key, best_value] = planar ? best_planar : best_general;
    if (score > best_value) {
      best_value = score;
      best_key = key;
    }
  }
  if (best_general.second > 0) best = best_general.first;
  if (!best && best_planar.second > 0) best = best_planar.first;
  return best;
}

bool IncrementalMapper::InitializeFromPair(image_t image1_id, image_t image2_id,
                                           const MapperOptions& options,
                                           const TwoViewOptions& two_view_options) {
  Image& image1 = reconstruction_->GetImage(image1_id);
  Image& image2 = reconstruction_->GetImage(image2_id);
  PZ_CHECK(!image1.registered && !image2.registered);
  const Camera& camera1 = reconstruction_->GetCamera(image1.camera_id);
  const Camera& camera2 = reconstruction_->GetCamera(image2.camera_id);
  const TwoViewGeometry geometry = EstimateTwoViewGeometry(
      camera1, image1.KeypointPositions(), camera2, image2.KeypointPositions(),
      graph_->Matches(image1_id, image2_id), true, two_view_options);
  std::vector<std::pair<Eigen::Vector3d, FeatureMatch>> points;
  Rigid3d cam2_from_cam1;
  if (geometry.config == TwoViewGeometry::Config::kCalibrated) {
    if (geometry.median_triangulation_angle_deg < options.init_min_tri_angle_deg) return false;
    cam2_from_cam1 = geometry.cam2_from_cam1;
    points =
        TriangulatePair(image1_id, image2_id, cam2_from_cam1, geometry.inlier_matches, options);
  } else if (geometry.config == TwoViewGeometry::Config::kPlanarOrPanoramic) {
    // A plane: each of the homography's poses explains the pair; a third view decides.
    size_t best = 0, second = 0;
    for (const TwoViewGeometry::PlanarPose& pose : geometry.planar_poses) {
      if (pose.num_in_front < 0.9 * geometry.num_homography_inliers ||
          pose.median_triangulation_angle_deg < options.init_min_tri_angle_deg) {
        continue;
      }
      auto candidate = TriangulatePair(image1_id, image2_id, pose.cam2_from_cam1,
                                       geometry.inlier_matches, options);
      const size_t support = ThirdViewSupport(image1_id, image2_id, candidate, options);
      spdlog::trace("planar start {} {}: pose with {:.1f} deg, {} points, third view {} inliers",
                    image1.name, image2.name, pose.median_triangulation_angle_deg, candidate.size(),
                    support);
      if (support > best) {
        second = best;
        best = support;
        cam2_from_cam1 = pose.cam2_from_cam1;
        points = std::move(candidate);
      } else {
        second = std::max(second, support);
      }
    }
    // The third view must see the chosen structure and clearly prefer it.
    if (static_cast<int>(best) < options.abs_pose_min_num_inliers ||
        best < options.abs_pose_planar_ambiguity_ratio * second) {
      spdlog::debug("planar start {} {} deferred: third view support {} vs {}", image1.name,
                    image2.name, best, second);
      return false;
    }
  } else {
    return false;
  }
  if (static_cast<int>(points.size()) < options.init_min_num_inliers / 2) return false;
  image1.cam_from_world = Rigid3d();
  image2.cam_from_world = cam2_from_cam1;
  image1.registered = true;
  image2.registered = true;
  for (const auto& [xyz, match] : points) {
    reconstruction_->AddPoint3D(xyz, {{image1_id, match.idx1}, {image2_id, match.idx2}});
  }
  const model_t model = next_model_++;
  MarkRegistered(image1_id, model);
  MarkRegistered(image2_id, model);
  initial_pairs_[model] = {image1_id, image2_id};
  return true;
}

std::vector<std::pair<Eigen::Vector3d, FeatureMatch>> IncrementalMapper::TriangulatePair(
    image_t image1_id, image_t image2_id, const Rigid3d& cam2_from_cam1,
    const std::vector<FeatureMatch>& matches, const MapperOptions& options) const {
  const Image& image1 = reconstruction_->GetImage(image1_id);
  const Image& image2 = reconstruction_->GetImage(image2_id);
  const Camera& camera1 = reconstruction_->GetCamera(image1.camera_id);
  const Camera& camera2 = reconstruction_->GetCamera(image2.camera_id);
  const Matrix3x4d pose1 = Rigid3d().ToMatrix();
  const Matrix3x4d pose2 = cam2_from_cam1.ToMatrix();
  const Eigen::Vector3d center1 = Eigen::Vector3d::Zero();
  const Eigen::Vector3d center2 = ProjectionCenter(cam2_from_cam1);
  const auto error_px = [](const Camera& camera, const Matrix3x4d& pose, const Eigen::Vector3d& xyz,
                           const Eigen::Vector2d& observed) {
    const Eigen::Vector3d in_camera = pose * xyz.homogeneous();
    return (camera.ImgFromCam(in_camera.hnormalized()) - observed).norm();
  };
  std::vector<std::pair<Eigen::Vector3d, FeatureMatch>> points;
  for (const FeatureMatch& match : matches) {
    const Eigen::Vector2d& xy1 = image1.points2D[match.idx1].xy;
    const Eigen::Vector2d& xy2 = image2.points2D[match.idx2].xy;
    const std::optional<Eigen::Vector3d> xyz =
        TriangulatePoint(pose1, pose2, camera1.CamFromImg(xy1), camera2.CamFromImg(xy2));
    if (!xyz || !HasPositiveDepth(pose1, *xyz) || !HasPositiveDepth(pose2, *xyz)) continue;
    if (TriangulationAngle(center1, center2, *xyz) < options.tri_min_angle_deg * kDegToRad)
      continue;
    if (error_px(camera1, pose1, *xyz, xy1) > options.tri_max_error_px ||
        error_px(camera2, pose2, *xyz, xy2) > options.tri_max_error_px) {
      continue;
    }
    points.emplace_back(*xyz, match);
  }
  return points;
}

size_t IncrementalMapper::ThirdViewSupport(
    image_t image1_id, image_t image2_id,
    const std::vector<std::pair<Eigen::Vector3d, FeatureMatch>>& points,
    const MapperOptions& options) const {
  image_t third = kInvalidImageId;
  size_t most = 0;
  for (const auto& [other, count] : graph_->Neighbours(image1_id)) {
    if (other == image2_id || reconstruction_->GetImage(other).registered) continue;
    if (count > most) {
      most = count;
      third = other;
    }
  }
  if (third == kInvalidImageId) return 0;
  std::map<point2D_t, Eigen::Vector3d> xyz_of;
  for (const auto& [xyz, match] : points) xyz_of.emplace(match.idx1, xyz);
  const Image& image = reconstruction_->GetImage(third);
  const Camera& camera = reconstruction_->GetCamera(image.camera_id);
  std::vector<cv::Point3d> object_points;
  std::vector<cv::Point2d> image_points;
  for (const FeatureMatch& match : graph_->Matches(image1_id, third)) {
    const auto it = xyz_of.find(match.idx1);
    if (it == xyz_of.end()) continue;
    const Eigen::Vector2d uv = camera.CamFromImg(image.points2D[match.idx2].xy);
    object_points.emplace_back(it->second.x(), it->second.y(), it->second.z());
    image_points.emplace_back(uv.x(), uv.y());
  }
  if (static_cast<int>(object_points.size()) < options.abs_pose_min_num_inliers) return 0;
  // A tight threshold: the wrong plane is nearly right for a short baseline.
  AbsolutePoseRansacOptions ransac;
  ransac.max_error = 0.5 * options.abs_pose_max_error_px / camera.MeanFocalLength();
  ransac.max_iterations = 1000;
  ransac.seed = third;
  const auto solved = EstimateAbsolutePoseRansac(object_points, image_points, ransac);
  return solved ? solved->inliers.size() : 0;
}

size_t IncrementalMapper::NumVisibleCorrespondences(image_t image_id) const {
  const Image& image = reconstruction_->GetImage(image_id);
  size_t count = 0;
  for (point2D_t idx = 0; idx < image.points2D.size(); ++idx) {
    for (const Correspondence& c : graph_->FindCorrespondences(image_id, idx)) {
      const Image& other = reconstruction_->GetImage(c.image_id);
      if (other.registered && other.points2D[c.point2D_idx].HasPoint3D()) {
        ++count;
        break;
      }
    }
  }
  return count;
}

void IncrementalMapper::CorrespondencePoints(
    const Image& image, const Camera& camera,
    const std::vector<std::pair<point2D_t, point3D_t>>& pairs,
    std::vector<cv::Point3d>* object_points, std::vector<cv::Point2d>* image_points) const {
  object_points->clear();
  image_points->clear();
  for (const auto& [idx, point3D_id] : pairs) {
    const Eigen::Vector3d& xyz = reconstruction_->GetPoint3D(point3D_id).xyz;
    const Eigen::Vector2d uv = camera.CamFromImg(image.points2D[idx].xy);
    object_points->emplace_back(xyz.x(), xyz.y(), xyz.z());
    image_points->emplace_back(uv.x(), uv.y());
  }
}

IncrementalMapper::AbsolutePose IncrementalMapper::SolveAbsolutePose(
    image_t image_id, const std::vector<std::pair<point2D_t, point3D_t>>& pairs,
    const MapperOptions& options) const {
  AbsolutePose result;
  const Image& image = reconstruction_->GetImage(image_id);
  const Camera& camera = reconstruction_->GetCamera(image.camera_id);
  // PnP in RANSAC on normalised coordinates (the current intrinsics undistort).
  std::vector<cv::Point3d> object_points;
  std::vector<cv::Point2d> image_points;
  CorrespondencePoints(image, camera, pairs, &object_points, &image_points);
  AbsolutePoseRansacOptions ransac;
  ransac.max_error = options.abs_pose_max_error_px / camera.MeanFocalLength();
  ransac.seed = image_id;
  const auto solved = EstimateAbsolutePoseRansac(object_points, image_points, ransac);
  const size_t num_inliers = solved ? solved->inliers.size() : 0;
  if (static_cast<int>(num_inliers) < options.abs_pose_min_num_inliers ||
      num_inliers < options.abs_pose_min_inlier_ratio * pairs.size()) {
    result.reason =
        "PnP found " + std::to_string(num_inliers) + " inliers of " + std::to_string(pairs.size());
    return result;
  }
  Rigid3d pose = solved->cam_from_world;
  // Points on one plane (a facade) admit two poses that explain them almost equally well
  // (the planar pose ambiguity; Schweighofer & Pinz, PAMI 2006). Solve with IPPE (Collins &
  // Bartoli 2014), which returns both, keep the better, and defer when they are too close.
  {
    std::vector<cv::Point3d> inlier_objects;
    std::vector<cv::Point2d> inlier_images;
    Eigen::Vector3d mean = Eigen::Vector3d::Zero();
    for (int i : solved->inliers) {
      inlier_objects.push_back(object_points[i]);
      inlier_images.push_back(image_points[i]);
      mean += Eigen::Vector3d(object_points[i].x, object_points[i].y, object_points[i].z);
    }
    mean /= static_cast<double>(solved->inliers.size());
    Eigen::Matrix3d covariance = Eigen::Matrix3d::Zero();
    for (const cv::Point3d& p : inlier_objects) {
      const Eigen::Vector3d d = Eigen::Vector3d(p.x, p.y, p.z) - mean;
      covariance += d * d.transpose();
    }
    const Eigen::Vector3d eigenvalues =
        Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(covariance).eigenvalues();
    if (eigenvalues(0) < options.abs_pose_planarity * eigenvalues(2)) {
      std::vector<cv::Mat> rvecs, tvecs;
      cv::Mat errors;
      const int found = cv::solvePnPGeneric(
          inlier_objects, inlier_images, cv::Mat::eye(3, 3, CV_64F), cv::noArray(), rvecs, tvecs,
          false, cv::SOLVEPNP_IPPE, cv::noArray(), cv::noArray(), errors);
      if (found >= 1) pose = PoseFromRodrigues(rvecs[0], tvecs[0]);
      if (found >= 2 &&
          errors.at<double>(1) < options.abs_pose_planar_ambiguity_ratio * errors.at<double>(0)) {
        result.reason = "ambiguous pose: its points lie on one plane";
        return result;
      }
    }
  }
  result.pose = pose;
  result.inliers = solved->inliers;
  return result;
}

void IncrementalMapper::SetState(State state) {
  model_of_ = std::move(state.model_of);
  initial_pairs_ = std::move(state.initial_pairs);
  next_model_ = state.next_model;
  registered_of_camera_.clear();
  for (const auto& [id, model] : model_of_) {
    ++registered_of_camera_[reconstruction_->GetImage(id).camera_id];
  }
}

void IncrementalMapper::MarkRegistered(image_t image_id, model_t model) {
  if (model_of_.insert_or_assign(image_id, model).second) {
    ++registered_of_camera_[reconstruction_->GetImage(image_id).camera_id];
  }
}

void IncrementalMapper::MarkUnregistered(image_t image_id) {
  if (model_of_.erase(image_id) == 0) return;
  const auto it = registered_of_camera_.find(reconstruction_->GetImage(image_id).camera_id);
  PZ_CHECK(it != registered_of_camera_.end() && it->second > 0)
      << "no registered image counted for the camera of image " << image_id;
  if (--it->second == 0) registered_of_camera_.erase(it);
}

bool IncrementalMapper::IsCameraChecked(camera_t camera_id, size_t min_images,
                                        image_t except) const {
  return IsFocalLengthKnown(camera_id) || NumRegisteredImagesOf(camera_id, except) >= min_images;
}

std::set<model_t> IncrementalMapper::CheckedModels(size_t min_images) const {
  std::set<model_t> checked;
  for (const auto& [id, model] : model_of_) {
    if (IsCameraChecked(reconstruction_->GetImage(id).camera_id, min_images)) {
      checked.insert(model);
    }
  }
  return checked;
}

std::optional<double> IncrementalMapper::SearchFocalLength(
    image_t image_id, const std::vector<std::pair<point2D_t, point3D_t>>& pairs,
    const MapperOptions& options) const {
  const Image& image = reconstruction_->GetImage(image_id);
  Camera camera = reconstruction_->GetCamera(image.camera_id);
  std::vector<cv::Point3d> object_points;
  std::vector<cv::Point2d> image_points;
  // Scored by MSAC (Torr & Zisserman 2000) at a threshold tighter than registration's: the
  // sum over all correspondences of min(e^2, t^2), e the reprojection error in pixels at
  // that focal length. At registration's generous threshold a narrow view explains its
  // points over a wide range of focal lengths (the "dolly zoom"); a tight one narrows it.
  const double threshold = 0.25 * options.abs_pose_max_error_px;
  auto cost_at = [&](double focal, size_t* num_inliers) {
    camera.SetFocalLength(focal);
    CorrespondencePoints(image, camera, pairs, &object_points, &image_points);
    // OpenCV's RANSAC here (deterministic: it seeds a generator of its own, which
    // cv::setRNGSeed does not reach). Its 4-point samples and final EPnP on the consensus
    // give a sharper cost curve over the focal length than the registration's P3P RANSAC
    // (2.3 % against 6.4 % off for a 2.2 x lens in the focal search test), so the search keeps
    // it; every correspondence is scored below.
    cv::Mat rvec, tvec;
    std::vector<int> inliers;
    *num_inliers = 0;
    const bool solved = cv::solvePnPRansac(object_points, image_points, cv::Mat::eye(3, 3, CV_64F),
                                           cv::noArray(), rvec, tvec, false, 500, threshold / focal,
                                           0.999, inliers, cv::SOLVEPNP_AP3P);
    if (!solved || inliers.size() < 4) return std::numeric_limits<double>::infinity();
    std::vector<cv::Point3d> inlier_objects;
    std::vector<cv::Point2d> inlier_images;
    for (const int i : inliers) {
      inlier_objects.push_back(object_points[i]);
      inlier_images.push_back(image_points[i]);
    }
    cv::solvePnPRefineLM(inlier_objects, inlier_images, cv::Mat::eye(3, 3, CV_64F), cv::noArray(),
                         rvec, tvec);
    std::vector<cv::Point2d> projected;
    cv::projectPoints(object_points, rvec, tvec, cv::Mat::eye(3, 3, CV_64F), cv::noArray(),
                      projected);
    double cost = 0.0;
    for (size_t i = 0; i < projected.size(); ++i) {
      const double error = focal * cv::norm(projected[i] - image_points[i]);
      cost += std::min(error * error, threshold * threshold);
      *num_inliers += error < threshold ? 1 : 0;
    }
    return cost;
  };
  const double longer = static_cast<double>(std::max(camera.width, camera.height));
  const double step = std::pow(options.focal_search_max_factor / options.focal_search_min_factor,
                               1.0 / (options.focal_search_steps - 1));
  double best_focal = 0.0;
  double best_cost = std::numeric_limits<double>::infinity();
  size_t best_inliers = 0;
  auto offer = [&](double focal) {
    size_t inliers = 0;
    const double cost = cost_at(focal, &inliers);
    if (cost < best_cost) {
      best_cost = cost;
      best_focal = focal;
      best_inliers = inliers;
    }
  };
  for (int k = 0; k < options.focal_search_steps; ++k) {
    offer(longer * options.focal_search_min_factor * std::pow(step, k));
  }
  if (!std::isfinite(best_cost)) return std::nullopt;
  // Finer passes around the best: eighth steps either side, then sixty-fourths.
  for (const double fraction : {0.125, 0.015625}) {
    const double centre = best_focal;
    for (int k = -7; k <= 7; ++k) {
      if (k != 0) offer(centre * std::pow(step, fraction * k));
    }
  }
  spdlog::debug(
      "focal search for {}: {:.1f} px ({:.2f} x the longer side), {} PnP inliers of {}, RMS "
      "{:.2f} px",
      image.name, best_focal, best_focal / longer, best_inliers, pairs.size(),
      std::sqrt(best_cost / static_cast<double>(pairs.size())));
  if (static_cast<int>(best_inliers) < options.abs_pose_min_num_inliers) return std::nullopt;
  return best_focal;
}

std::string IncrementalMapper::TryPose(image_t image_id, const Rigid3d& cam_from_world,
                                       const std::vector<std::pair<point2D_t, point3D_t>>& pairs,
                                       const std::vector<int>& inliers, model_t model,
                                       bool ambiguous, const MapperOptions& options,
                                       const BundleAdjustmentOptions& ba_options,
                                       size_t* num_inliers) {
  Image& image = reconstruction_->GetImage(image_id);
  const Camera& camera = reconstruction_->GetCamera(image.camera_id);
  image.cam_from_world = cam_from_world;

  // Keep the inlier observations (one per 3D point) and register.
  std::map<point3D_t, std::pair<double, point2D_t>> best_per_point;
  image.registered = true;
  MarkRegistered(image_id, model);
  for (int i : inliers) {
    const auto [idx, point3D_id] = pairs[i];
    const double error = ReprojectionErrorPx(
        image, camera, reconstruction_->GetPoint3D(point3D_id).xyz, image.points2D[idx].xy);
    auto it = best_per_point.find(point3D_id);
    if (it == best_per_point.end() || error < it->second.first) {
      best_per_point[point3D_id] = {error, idx};
    }
  }
  std::set<point2D_t> used;
  for (const auto& [point3D_id, entry] : best_per_point) {
    if (!used.insert(entry.second).second) continue;
    // The point may already be seen in this image through another keypoint.
    bool seen = false;
    for (const TrackElement& e : reconstruction_->GetPoint3D(point3D_id).track) {
      seen |= e.image_id == image_id;
    }
    if (!seen) reconstruction_->AddObservation(point3D_id, {image_id, entry.second});
  }

  // Refine the pose with the points and intrinsics fixed: refining intrinsics here is
  // ill-posed (focal length and distance trade off, the "dolly zoom"); bundle adjustment
  // refines them over several images.
  BundleAdjustmentConfig pose_only;
  pose_only.AddImage(image_id);
  pose_only.SetConstantIntrinsics(camera.camera_id);
  for (const auto& [point3D_id, entry] : best_per_point) pose_only.AddConstantPoint(point3D_id);
  RunBundleAdjustment(ba_options, pose_only, reconstruction_);

  // Drop observations that the refined pose does not explain.
  size_t kept = 0;
  for (point2D_t idx = 0; idx < image.points2D.size(); ++idx) {
    if (!image.points2D[idx].HasPoint3D()) continue;
    const point3D_t point3D_id = image.points2D[idx].point3D_id;
    const double error = ReprojectionErrorPx(
        image, camera, reconstruction_->GetPoint3D(point3D_id).xyz, image.points2D[idx].xy);
    if (error > options.abs_pose_max_error_px) {
      reconstruction_->DeleteObservation(image_id, idx);
    } else {
      ++kept;
    }
  }
  *num_inliers = kept;
  std::string rejection;
  if (static_cast<int>(kept) < options.abs_pose_min_num_inliers ||
      kept < options.abs_pose_min_inlier_ratio * pairs.size()) {
    // Few of the correspondences agree with the refined pose: a pose from repeated structure
    // or wrong matches (the RANSAC consensus did not survive refinement).
    rejection = "only " + std::to_string(kept) + " of " + std::to_string(pairs.size()) +
                " correspondences agree after refinement";
  } else if (const NeighbourVerdict verdict = options.guard_repeated_structure
                                                  ? CheckPoseAgainstNeighbours(image_id, options)
                                                  : NeighbourVerdict{};
             !verdict.refusal.empty()) {
    rejection = kRefusedByNeighbours + verdict.refusal;
  } else if (ambiguous && !verdict.by_neighbour_in_time) {
    rejection = std::string(kRefusedByNeighbours) +
                "ambiguous: another pose fits a comparable share of its correspondences "
                "(repeated structure?) and no neighbour in time tells them apart";
  } else if (!verdict.by_neighbour_in_time) {
    const std::optional<double> disagreement = RelativeRotationDisagreementDeg(image_id, options);
    if (disagreement && *disagreement > options.abs_pose_max_relative_rotation_deg) {
      rejection =
          "pose disagrees with the two-view rotations by " + std::to_string(*disagreement) + " deg";
    }
  } else if (const std::optional<double> disagreement =
                 PairRotationDisagreementDeg(image_id, verdict.neighbour_in_time, options);
             disagreement && *disagreement > options.abs_pose_max_relative_rotation_deg) {
    // Under the guard a neighbour in time decides: the two-view rotations of pairs through
    // repeated structure disagree with a right pose, its own pair's does not. Its epipolar
    // agreement alone is a weak test (a narrow lens's pose 23 deg off explained 92 % of the
    // matches within 8 px), so its pair's rotation must agree too.
    rejection = std::string(kRefusedByNeighbours) + kRefusedByNeighbourInTime +
                reconstruction_->GetImage(verdict.neighbour_in_time).name +
                " gives a two-view rotation " + std::to_string(*disagreement) + " deg off";
  }
  if (!rejection.empty()) DeregisterImage(image_id);
  return rejection;
}

RegistrationResult IncrementalMapper::RegisterImage(image_t image_id, const MapperOptions& options,
                                                    const BundleAdjustmentOptions& ba_options) {
  RegistrationResult result;
  Image& image = reconstruction_->GetImage(image_id);
  PZ_CHECK(!image.registered) << "image " << image_id << " is already registered";
  Camera& camera = reconstruction_->GetCamera(image.camera_id);

  // 2D-3D correspondences through the verified matches to registered images, with the
  // model of each point; the image joins the model it has most of.
  std::vector<std::tuple<point2D_t, point3D_t, model_t>> all_pairs;
  std::map<model_t, size_t> per_model;
  for (point2D_t idx = 0; idx < image.points2D.size(); ++idx) {
    std::set<point3D_t> seen;
    for (const Correspondence& c : graph_->FindCorrespondences(image_id, idx)) {
      const Image& other = reconstruction_->GetImage(c.image_id);
      if (!other.registered) continue;
      const point3D_t point3D_id = other.points2D[c.point2D_idx].point3D_id;
      if (point3D_id == kInvalidPoint3DId || !seen.insert(point3D_id).second) continue;
      const model_t model = ModelOf(c.image_id);
      all_pairs.emplace_back(idx, point3D_id, model);
      ++per_model[model];
    }
  }
  const auto best_model =
      std::max_element(per_model.begin(), per_model.end(),
                       [](const auto& a, const auto& b) { return a.second < b.second; });
  const model_t model = best_model == per_model.end() ? kNoModel : best_model->first;
  std::vector<std::pair<point2D_t, point3D_t>> pairs;
  for (const auto& [idx, point3D_id, point_model] : all_pairs) {
    if (point_model == model) pairs.emplace_back(idx, point3D_id);
  }
  result.num_correspondences = pairs.size();
  if (static_cast<int>(pairs.size()) < options.abs_pose_min_num_inliers) {
    result.reason = "too few 2D-3D correspondences (" + std::to_string(pairs.size()) + ")";
    return result;
  }

  // The first image of a camera with a guessed focal length searches for it; bundle
  // adjustment refines it from there with the later images of the group.
  // A failed registration gives the guess back (the next attempt searches again).
  const std::vector<double> params_before = camera.params;
  bool searched = false;
  if (focal_unknown_.count(camera.camera_id) &&
      static_cast<int>(pairs.size()) >= options.focal_search_min_correspondences &&
      !HasRegisteredImageOf(camera.camera_id)) {
    if (const std::optional<double> focal = SearchFocalLength(image_id, pairs, options)) {
      camera.SetFocalLength(*focal);
      searched = true;
    }
  }
  // Repeated structure (identical walls, windows, tiles) offers more than one consensus:
  // the first pose, a second one among the correspondences the first does not explain, and,
  // for a frame of a sequence, one tracked from the points its neighbours in time see. The
  // image's neighbour in time decides between them; without one, a second consensus of
  // comparable strength makes the image ambiguous and it waits.
  const AbsolutePose first = SolveAbsolutePose(image_id, pairs, options);
  std::string rejection;
  if (!first.pose) rejection = first.reason;
  std::vector<std::pair<point2D_t, point3D_t>> unexplained;
  AbsolutePose second;
  bool ambiguous = false;
  if (first.pose) {
    std::vector<bool> explained(pairs.size(), false);
    for (const int i : first.inliers) explained[i] = true;
    for (size_t i = 0; i < pairs.size(); ++i) {
      if (!explained[i]) unexplained.push_back(pairs[i]);
    }
    const size_t needed = std::max<size_t>(
        options.abs_pose_min_num_inliers,
        static_cast<size_t>(options.abs_pose_ambiguity_ratio * first.inliers.size()));
    if (options.guard_repeated_structure && unexplained.size() >= needed) {
      second = SolveAbsolutePose(image_id, unexplained, options);
      ambiguous = second.pose && second.inliers.size() >= needed;
      if (ambiguous) {
        spdlog::debug("{}: two poses fit, {} and {} of {} correspondences", image.name,
                      first.inliers.size(), second.inliers.size(), pairs.size());
      }
    }
    rejection = TryPose(image_id, *first.pose, pairs, first.inliers, model, ambiguous, options,
                        ba_options, &result.num_inliers);
  }
  const auto refused_by_neighbours = [&] {
    return !rejection.empty() && rejection.rfind(kRefusedByNeighbours, 0) == 0;
  };
  if (refused_by_neighbours() && ambiguous) {
    spdlog::debug("{}: first pose refused: {}", image.name, rejection);
    rejection = TryPose(image_id, *second.pose, unexplained, second.inliers, model, ambiguous,
                        options, ba_options, &result.num_inliers);
  }
  if (refused_by_neighbours()) {
    // Tracking: the points its verified matches with the frames just before and after it
    // reach directly.
    std::vector<std::pair<point2D_t, point3D_t>> tracked;
    std::set<std::pair<point2D_t, point3D_t>> taken;
    for (const image_t near : RegisteredNearInTime(image_id, options)) {
      const Image& other = reconstruction_->GetImage(near);
      if (ModelOf(near) != model) continue;
      for (const FeatureMatch& match : graph_->Matches(image_id, near)) {
        const point3D_t point3D_id = other.points2D[match.idx2].point3D_id;
        if (point3D_id != kInvalidPoint3DId && taken.insert({match.idx1, point3D_id}).second) {
          tracked.emplace_back(match.idx1, point3D_id);
        }
      }
    }
    if (static_cast<int>(tracked.size()) >= options.abs_pose_min_num_inliers) {
      const AbsolutePose from_track = SolveAbsolutePose(image_id, tracked, options);
      if (from_track.pose) {
        spdlog::debug("{}: pose refused: {}; tracking from {} correspondences", image.name,
                      rejection, tracked.size());
        rejection = TryPose(image_id, *from_track.pose, tracked, from_track.inliers, model,
                            ambiguous, options, ba_options, &result.num_inliers);
      }
    }
  }
  if (!rejection.empty()) {
    if (searched) camera.params = params_before;
    result.reason = rejection;
    return result;
  }
  result.success = true;
  if (spdlog::should_log(spdlog::level::debug)) {
    // Which registered images the inlier points come from (the strongest few).
    std::map<image_t, size_t> sources;
    for (const Point2D& point2D : image.points2D) {
      if (!point2D.HasPoint3D()) continue;
      for (const TrackElement& e : reconstruction_->GetPoint3D(point2D.point3D_id).track) {
        if (e.image_id != image_id) ++sources[e.image_id];
      }
    }
    std::vector<std::pair<size_t, image_t>> ranked;
    for (const auto& [id, count] : sources) ranked.emplace_back(count, id);
    std::sort(ranked.rbegin(), ranked.rend());
    std::string list;
    for (size_t i = 0; i < std::min<size_t>(4, ranked.size()); ++i) {
      list += " " + reconstruction_->GetImage(ranked[i].second).name + ":" +
              std::to_string(ranked[i].first);
    }
    spdlog::debug("registered {} with {} of {} correspondences; points from{}", image.name,
                  result.num_inliers, pairs.size(), list);
  }
  return result;
}

double IncrementalMapper::PairAgreement(image_t image1_id, image_t image2_id,
                                        double max_error_px) const {
  return PairAgreement(image1_id, reconstruction_->GetImage(image1_id).cam_from_world, image2_id,
                       reconstruction_->GetImage(image2_id).cam_from_world, max_error_px);
}

double IncrementalMapper::PairAgreement(image_t image1_id, const Rigid3d& cam1_from_world,
                                        image_t image2_id, const Rigid3d& cam2_from_world,
                                        double max_error_px) const {
  const Image& image1 = reconstruction_->GetImage(image1_id);
  const Image& image2 = reconstruction_->GetImage(image2_id);
  const Camera& camera1 = reconstruction_->GetCamera(image1.camera_id);
  const Camera& camera2 = reconstruction_->GetCamera(image2.camera_id);
  const std::vector<FeatureMatch> matches = graph_->Matches(image1_id, image2_id);
  if (matches.empty()) return 0.0;
  // The essential matrix the poses imply, on undistorted normalised coordinates; the Sampson
  // distance is scaled to pixels by the cameras' mean focal length.
  const Rigid3d cam2_from_cam1 = cam2_from_world * cam1_from_world.Inverse();
  const Eigen::Vector3d t = cam2_from_cam1.translation;
  if (t.norm() < 1e-12) return 0.0;  // No baseline: the epipolar geometry is undefined.
  Eigen::Matrix3d t_cross;
  t_cross << 0, -t.z(), t.y(), t.z(), 0, -t.x(), -t.y(), t.x(), 0;
  const Eigen::Matrix3d essential = t_cross * cam2_from_cam1.rotation.toRotationMatrix();
  const double focal = 0.5 * (camera1.MeanFocalLength() + camera2.MeanFocalLength());
  const double threshold = max_error_px / focal;
  size_t agreeing = 0;
  for (const FeatureMatch& match : matches) {
    const Eigen::Vector3d x1 = camera1.CamFromImg(image1.points2D[match.idx1].xy).homogeneous();
    const Eigen::Vector3d x2 = camera2.CamFromImg(image2.points2D[match.idx2].xy).homogeneous();
    const Eigen::Vector3d ex1 = essential * x1;
    const Eigen::Vector3d etx2 = essential.transpose() * x2;
    const double numerator = x2.dot(ex1);
    const double denominator = ex1.head<2>().squaredNorm() + etx2.head<2>().squaredNorm();
    if (denominator <= 0) continue;
    // Points behind either camera satisfy the epipolar constraint too; the constraint alone
    // is what is checked here (cheirality is the PnP's business).
    if (numerator * numerator / denominator < threshold * threshold) ++agreeing;
  }
  return static_cast<double>(agreeing) / static_cast<double>(matches.size());
}

std::set<image_t> IncrementalMapper::RegisteredNearInTime(image_t image_id,
                                                          const MapperOptions& options) const {
  // The nearest registered frame of the same device and session before it and after it.
  const Image& image = reconstruction_->GetImage(image_id);
  std::optional<std::pair<double, image_t>> before, after;
  for (const auto& [other_id, model] : model_of_) {
    if (other_id == image_id) continue;
    const Image& other = reconstruction_->GetImage(other_id);
    const double dt = other.capture_time - image.capture_time;
    if (other.device_id != image.device_id || other.session_id != image.session_id ||
        std::abs(dt) > options.temporal_neighbour_max_seconds) {
      continue;
    }
    auto& side = dt <= 0 ? before : after;
    if (!side || std::abs(dt) < side->first) side = std::make_pair(std::abs(dt), other_id);
  }
  std::set<image_t> near;
  if (before) near.insert(before->second);
  if (after) near.insert(after->second);
  return near;
}

IncrementalMapper::NeighbourVerdict IncrementalMapper::CheckPoseAgainstNeighbours(
    image_t image_id, const MapperOptions& options) const {
  const Image& image = reconstruction_->GetImage(image_id);
  const model_t model = ModelOf(image_id);
  size_t total = 0, contradicting = 0;
  const Image* temporal = NeighbourInTime(image_id, options);
  double temporal_agreement = 0.0;
  std::string worst;
  double worst_agreement = 1.0;
  for (const auto& [other_id, count] : graph_->Neighbours(image_id)) {
    const Image& other = reconstruction_->GetImage(other_id);
    if (!other.registered || ModelOf(other_id) != model) continue;
    const double agreement =
        PairAgreement(image_id, other_id, options.abs_pose_max_epipolar_error_px);
    total += count;
    spdlog::trace("{} vs {}: {} matches, {:.0f} % explained", image.name, other.name, count,
                  100.0 * agreement);
    if (agreement < options.abs_pose_max_pair_contradiction) contradicting += count;
    if (agreement < worst_agreement) {
      worst_agreement = agreement;
      worst = other.name;
    }
    if (temporal && other_id == temporal->image_id) temporal_agreement = agreement;
  }
  char text[256];
  if (temporal) {
    if (temporal_agreement >= options.abs_pose_max_pair_contradiction) {
      return {{}, true, temporal->image_id};
    }
    std::snprintf(text, sizeof(text), "%s%s explains %.0f %% of their matches",
                  kRefusedByNeighbourInTime, temporal->name.c_str(), 100.0 * temporal_agreement);
    return {text, true, temporal->image_id};
  }
  for (const image_t other_id : continuity_breaks_) {
    if (other_id == image_id) continue;
    const Image& other = reconstruction_->GetImage(other_id);
    if (other.device_id == image.device_id && other.session_id == image.session_id &&
        std::abs(other.capture_time - image.capture_time) <=
            options.temporal_neighbour_max_seconds) {
      std::snprintf(text, sizeof(text),
                    "%s, and %s next to it in time was refused (repeated structure?)",
                    kUnconfirmedNearBreak, other.name.c_str());
      return {text, false};
    }
  }
  if (total == 0 ||
      static_cast<double>(contradicting) <= options.abs_pose_max_contradicting_share * total) {
    return {};
  }
  std::snprintf(text, sizeof(text),
                "neighbours holding %.0f %% of its matches contradict it (%s explains %.0f %%)",
                100.0 * contradicting / total, worst.c_str(), 100.0 * worst_agreement);
  return {text, false};
}

size_t IncrementalMapper::NumRegisteredImagesOf(camera_t camera_id, image_t except) const {
  const auto it = registered_of_camera_.find(camera_id);
  size_t count = it == registered_of_camera_.end() ? 0 : it->second;
  if (except != kInvalidImageId && model_of_.count(except) &&
      reconstruction_->GetImage(except).camera_id == camera_id) {
    --count;
  }
  return count;
}

std::vector<Eigen::Quaterniond> IncrementalMapper::ComputedRelativeRotations(
    image_t other_id, image_t image_id, const MapperOptions& options) const {
  // A pair verified without intrinsics (no focal length was given) has a fundamental matrix
  // only. Once the cameras' intrinsics have been adjusted over several images, the pair's
  // inlier matches give its essential matrix with them, and so its rotation.
  const Image& image = reconstruction_->GetImage(image_id);
  const Image& other = reconstruction_->GetImage(other_id);
  const Camera& other_camera = reconstruction_->GetCamera(other.camera_id);
  const Camera& camera = reconstruction_->GetCamera(image.camera_id);
  if (!other_camera.IsValid() || !camera.IsValid()) return {};
  // Computed with each focal length snapped to a 2 % grid and kept per unordered pair and
  // grid cell: one RANSAC per pair while the focal lengths stay in their cells (the checks
  // run after every registration over the new frame's neighbourhood and after every global
  // adjustment over the model), and the same rotations whichever focal length in the cell
  // the run passed through (a resumed run, whose cache starts empty, checks as the
  // uninterrupted one did).
  const bool flipped = other_id > image_id;
  const image_t first = flipped ? image_id : other_id;
  const image_t second = flipped ? other_id : image_id;
  const auto cell = [](double focal) {
    return static_cast<int>(std::lround(std::log(focal) / std::log(1.02)));
  };
  const int cell_first = cell((flipped ? camera : other_camera).MeanFocalLength());
  const int cell_second = cell((flipped ? other_camera : camera).MeanFocalLength());
  const auto orient = [flipped](std::vector<Eigen::Quaterniond> rotations) {
    if (flipped) {
      for (Eigen::Quaterniond& r : rotations) r = r.conjugate();
    }
    return rotations;  // Cam of `image_id` from cam of `other_id`.
  };
  const auto key = std::make_pair(first, second);
  if (const auto it = computed_rotations_.find(key); it != computed_rotations_.end() &&
                                                     it->second.cell1 == cell_first &&
                                                     it->second.cell2 == cell_second) {
    return orient(it->second.rotations);
  }
  // Still the guess for a camera with few images (the image being tried counts itself
  // registered): an essential matrix from it would mislead.
  for (const image_t id : {image_id, other_id}) {
    if (!IsCameraChecked(reconstruction_->GetImage(id).camera_id,
                         static_cast<size_t>(options.relative_rotation_min_images_of_camera),
                         image_id)) {
      return {};
    }
  }
  const Image& image_first = reconstruction_->GetImage(first);
  const Image& image_second = reconstruction_->GetImage(second);
  Camera camera_first = reconstruction_->GetCamera(image_first.camera_id);
  Camera camera_second = reconstruction_->GetCamera(image_second.camera_id);
  camera_first.SetFocalLength(std::pow(1.02, cell_first));
  camera_second.SetFocalLength(std::pow(1.02, cell_second));
  const TwoViewGeometry geometry =
      EstimateTwoViewGeometry(camera_first, image_first.KeypointPositions(), camera_second,
                              image_second.KeypointPositions(), graph_->Matches(first, second),
                              /*calibrated=*/true, TwoViewOptions());
  ++num_computed_rotations_;
  std::vector<Eigen::Quaterniond> rotations;
  // As for the stored ones: only with parallax (a pure rotation's essential matrix is
  // meaningless).
  if (geometry.IsValid() && geometry.median_triangulation_angle_deg > 1.0) {
    rotations = geometry.relative_rotations;  // Cam of `second` from cam of `first`.
  }
  computed_rotations_[key] = {cell_first, cell_second, rotations};
  return orient(std::move(rotations));
}

std::optional<double> IncrementalMapper::PairRotationDisagreementDeg(image_t image_id,
                                                                     image_t other_id,
                                                                     const MapperOptions& options,
                                                                     int* computations_left) const {
  std::vector<Eigen::Quaterniond> relative = graph_->RelativeRotations(other_id, image_id);
  if (relative.empty() && options.relative_rotations_from_current_intrinsics &&
      (!computations_left || *computations_left > 0)) {
    if (computations_left) --*computations_left;
    relative = ComputedRelativeRotations(other_id, image_id, options);
  }
  if (relative.empty()) return std::nullopt;
  const Image& image = reconstruction_->GetImage(image_id);
  const Image& other = reconstruction_->GetImage(other_id);
  const Eigen::Quaterniond from_poses =
      image.cam_from_world.rotation * other.cam_from_world.rotation.conjugate();
  double disagreement = std::numeric_limits<double>::infinity();
  for (const Eigen::Quaterniond& r : relative) {
    disagreement = std::min(disagreement, RotationAngleDeg(from_poses, r));
  }
  return disagreement;
}

const Image* IncrementalMapper::NeighbourInTime(image_t image_id,
                                                const MapperOptions& options) const {
  const Image& image = reconstruction_->GetImage(image_id);
  const model_t model = ModelOf(image_id);
  const Image* anchor = nullptr;
  double anchor_dt = 0.0;
  for (const auto& [other_id, count] : graph_->Neighbours(image_id)) {
    const Image& other = reconstruction_->GetImage(other_id);
    if (!other.registered || ModelOf(other_id) != model || other.device_id != image.device_id ||
        other.session_id != image.session_id) {
      continue;
    }
    const double dt = other.capture_time - image.capture_time;
    if (std::abs(dt) > options.temporal_neighbour_max_seconds) continue;
    // Earlier frames first, then the nearest.
    const bool better = !anchor || (dt < 0 && anchor_dt >= 0) ||
                        ((dt < 0) == (anchor_dt < 0) && std::abs(dt) < std::abs(anchor_dt));
    if (better) {
      anchor = &other;
      anchor_dt = dt;
    }
  }
  return anchor;
}

std::optional<double> IncrementalMapper::RelativeRotationDisagreementDeg(
    image_t image_id, const MapperOptions& options) const {
  const Image& image = reconstruction_->GetImage(image_id);
  // Every pair with stored rotations counts (as always for captures with known focal
  // lengths); pairs verified without intrinsics get theirs computed, for at most
  // `relative_rotation_max_neighbours` of them, those with the most matches first.
  std::vector<std::pair<size_t, image_t>> neighbours;
  for (const auto& [other_id, count] : graph_->Neighbours(image_id)) {
    const Image& other = reconstruction_->GetImage(other_id);
    if (!other.registered || ModelOf(other_id) != ModelOf(image_id)) continue;
    neighbours.emplace_back(count, other_id);
  }
  std::sort(neighbours.rbegin(), neighbours.rend());
  int computations_left = options.relative_rotation_max_neighbours;
  std::vector<std::pair<double, size_t>> disagreements;  // Degrees, the pair's matches.
  size_t total_matches = 0;
  for (const auto& [count, other_id] : neighbours) {
    const std::optional<double> disagreement =
        PairRotationDisagreementDeg(image_id, other_id, options, &computations_left);
    if (!disagreement) continue;
    spdlog::trace("{} vs {}: two-view rotation {:.2f} deg from the poses' ({} matches)", image.name,
                  reconstruction_->GetImage(other_id).name, *disagreement, count);
    disagreements.emplace_back(*disagreement, count);
    total_matches += count;
  }
  // One pair's essential matrix can be wrong (repeated structure); judge on two or more.
  if (disagreements.size() < 2) return std::nullopt;
  // The median weighted by the pairs' matches: the disagreement at which half of all the
  // neighbours' matches is reached, smallest first. Each pair's vote counts as much as the
  // evidence behind it: on the self-calibrated Middlebury temple a view's pair with its ring
  // neighbour (430 matches) agreed with its right pose within 3.6 deg, while two other pairs
  // (346 and 26 matches), whose essential matrices on that narrow lens are 21 deg off, made
  // the plain median of the three refuse the pose.
  std::sort(disagreements.begin(), disagreements.end());
  size_t cumulative = 0;
  for (const auto& [degrees, count] : disagreements) {
    cumulative += count;
    if (2 * cumulative >= total_matches) return degrees;
  }
  return disagreements.back().first;
}

std::vector<image_t> IncrementalMapper::DeregisterImage(image_t image_id) {
  Image& image = reconstruction_->GetImage(image_id);
  for (point2D_t idx = 0; idx < image.points2D.size(); ++idx) {
    if (image.points2D[idx].HasPoint3D()) reconstruction_->DeleteObservation(image_id, idx);
  }
  image.registered = false;
  std::vector<image_t> removed{image_id};
  const model_t model = ModelOf(image_id);
  MarkUnregistered(image_id);
  // A model of one image has no frame left: its last image goes back too.
  const std::map<model_t, size_t> sizes = ModelSizes();
  if (model != kNoModel && !sizes.count(model)) initial_pairs_.erase(model);
  if (const auto it = sizes.find(model); it != sizes.end() && it->second == 1) {
    for (const auto& [other, other_model] : model_of_) {
      if (other_model == model) {
        for (image_t id : DeregisterImage(other)) removed.push_back(id);
        break;
      }
    }
  }
  return removed;
}

std::vector<IncrementalMapper::Inconsistency> IncrementalMapper::FindInconsistentImages(
    const MapperOptions& options, const std::set<image_t>& among) const {
  std::vector<Inconsistency> inconsistent;
  for (const auto& [id, image] : reconstruction_->Images()) {
    if (!image.registered || (!among.empty() && !among.count(id))) continue;
    if (options.guard_repeated_structure) {
      // The frame just before it in time (or, for a sequence's first frame, just after) must
      // still explain their verified matches once adjustments moved them: repeated structure
      // can pull a frame away from its sequence through the copies' observations. Where there
      // is such a frame it decides, as at registration: the two-view rotations of pairs
      // through the copies disagree with a right pose.
      const Image* anchor = NeighbourInTime(id, options);
      if (anchor) {
        const double agreement =
            PairAgreement(id, anchor->image_id, options.abs_pose_max_epipolar_error_px);
        if (agreement < options.abs_pose_max_pair_contradiction) {
          char text[256];
          std::snprintf(
              text, sizeof(text),
              "pose no longer explains its matches with %s, its neighbour in time (%.0f %%)",
              anchor->name.c_str(), 100.0 * agreement);
          inconsistent.push_back({id, 180.0 * (1.0 - agreement), text});
        } else if (const std::optional<double> disagreement =
                       PairRotationDisagreementDeg(id, anchor->image_id, options);
                   disagreement && *disagreement > options.abs_pose_max_relative_rotation_deg) {
          inconsistent.push_back({id, *disagreement,
                                  "pose disagreed with the two-view rotation of " + anchor->name +
                                      ", its neighbour in time, by " +
                                      std::to_string(*disagreement) + " deg"});
        }
        continue;
      }
    }
    const std::optional<double> disagreement = RelativeRotationDisagreementDeg(id, options);
    if (disagreement && *disagreement > options.abs_pose_max_relative_rotation_deg) {
      inconsistent.push_back({id, *disagreement,
                              "pose disagreed with its neighbours' two-view rotations by " +
                                  std::to_string(*disagreement) + " deg"});
    }
  }
  return inconsistent;
}

size_t IncrementalMapper::TriangulateImage(image_t image_id, const MapperOptions& options) {
  const Image& image = reconstruction_->GetImage(image_id);
  PZ_CHECK(image.registered);
  const Camera& camera = reconstruction_->GetCamera(image.camera_id);
  const model_t model = ModelOf(image_id);
  size_t added = 0;
  for (point2D_t idx = 0; idx < image.points2D.size(); ++idx) {
    if (reconstruction_->GetImage(image_id).points2D[idx].HasPoint3D()) continue;
    const Eigen::Vector2d xy = image.points2D[idx].xy;
    std::vector<Correspondence> fresh;  // Registered keypoints without a point.
    std::set<point3D_t> candidates;     // Points seen by corresponding keypoints.
    for (const Correspondence& c : graph_->FindCorrespondences(image_id, idx)) {
      const Image& other = reconstruction_->GetImage(c.image_id);
      if (!other.registered || ModelOf(c.image_id) != model) continue;
      const point3D_t point3D_id = other.points2D[c.point2D_idx].point3D_id;
      if (point3D_id == kInvalidPoint3DId) {
        fresh.push_back(c);
      } else {
        candidates.insert(point3D_id);
      }
    }
    // Continue an existing track when the point reprojects onto this keypoint.
    bool continued = false;
    for (point3D_t point3D_id : candidates) {
      const Point3D& point = reconstruction_->GetPoint3D(point3D_id);
      bool seen = false;
      for (const TrackElement& e : point.track) seen |= e.image_id == image_id;
      if (seen) continue;
      if (ReprojectionErrorPx(image, camera, point.xyz, xy) <= options.tri_max_error_px) {
        reconstruction_->AddObservation(point3D_id, {image_id, idx});
        ++added;
        continued = true;
        break;
      }
    }
    if (continued || fresh.empty()) continue;

    // A new track: this keypoint and its registered correspondences without points.
    std::vector<Matrix3x4d> poses{image.cam_from_world.ToMatrix()};
    std::vector<Eigen::Vector2d> uvs{camera.CamFromImg(xy)};
    std::vector<TrackElement> track{{image_id, idx}};
    std::set<image_t> track_images{image_id};
    for (const Correspondence& c : fresh) {
      if (!track_images.insert(c.image_id).second) continue;  // One keypoint per image.
      const Image& other = reconstruction_->GetImage(c.image_id);
      const Camera& other_camera = reconstruction_->GetCamera(other.camera_id);
      poses.push_back(other.cam_from_world.ToMatrix());
      uvs.push_back(other_camera.CamFromImg(other.points2D[c.point2D_idx].xy));
      track.push_back({c.image_id, c.point2D_idx});
    }
    // Triangulate, dropping the worst observation while some are off (a wrong match among
    // them must not cost the others their point).
    std::optional<Eigen::Vector3d> xyz;
    while (track.size() >= 2) {
      xyz = TriangulateMultiViewPoint(poses, uvs);
      if (!xyz) break;
      size_t worst = 0;
      double worst_error = -1.0;
      for (size_t i = 0; i < track.size(); ++i) {
        const Image& view = reconstruction_->GetImage(track[i].image_id);
        const double error = ReprojectionErrorPx(view, reconstruction_->GetCamera(view.camera_id),
                                                 *xyz, view.points2D[track[i].point2D_idx].xy);
        if (error > worst_error) {
          worst = i;
          worst_error = error;
        }
      }
      if (worst_error <= options.tri_max_error_px) break;
      xyz.reset();
      // The others are linked only through this image's keypoint: without it, none.
      if (worst == 0) break;
      track.erase(track.begin() + static_cast<std::ptrdiff_t>(worst));
      poses.erase(poses.begin() + static_cast<std::ptrdiff_t>(worst));
      uvs.erase(uvs.begin() + static_cast<std::ptrdiff_t>(worst));
    }
    if (!xyz) continue;
    double max_angle = 0.0;
    for (size_t i = 0; i < track.size(); ++i) {
      const Eigen::Vector3d ci = reconstruction_->GetImage(track[i].image_id).ProjectionCenter();
      for (size_t j = i + 1; j < track.size(); ++j) {
        max_angle = std::max(
            max_angle,
            TriangulationAngle(ci, reconstruction_->GetImage(track[j].image_id).ProjectionCenter(),
                               *xyz));
      }
    }
    if (max_angle < options.tri_min_angle_deg * kDegToRad) continue;
    reconstruction_->AddPoint3D(*xyz, track);
    added += track.size();
  }
  return added;
}

std::vector<point3D_t> IncrementalMapper::PointIds(const std::set<point3D_t>& point3D_ids) const {
  std::vector<point3D_t> ids;
  if (point3D_ids.empty()) {
    ids.reserve(reconstruction_->Points3D().size());
    for (const auto& [id, point] : reconstruction_->Points3D()) ids.push_back(id);
  } else {
    ids.assign(point3D_ids.begin(), point3D_ids.end());
  }
  return ids;
}

size_t IncrementalMapper::CompleteTracks(const MapperOptions& options,
                                         const std::set<point3D_t>& point3D_ids) {
  size_t added = 0;
  for (const point3D_t id : PointIds(point3D_ids)) {
    if (!reconstruction_->ExistsPoint3D(id)) continue;
    const model_t model = ModelOfPoint(id);
    std::set<image_t> observers;
    for (const TrackElement& e : reconstruction_->GetPoint3D(id).track) {
      observers.insert(e.image_id);
    }
    // Breadth first through the matches of every observation, old and new.
    std::vector<TrackElement> queue = reconstruction_->GetPoint3D(id).track;
    for (size_t q = 0; q < queue.size(); ++q) {
      for (const Correspondence& c :
           graph_->FindCorrespondences(queue[q].image_id, queue[q].point2D_idx)) {
        if (observers.count(c.image_id) || ModelOf(c.image_id) != model) continue;
        const Image& other = reconstruction_->GetImage(c.image_id);
        const Point2D& keypoint = other.points2D[c.point2D_idx];
        if (keypoint.HasPoint3D()) continue;
        const Eigen::Vector3d& xyz = reconstruction_->GetPoint3D(id).xyz;
        if (ReprojectionErrorPx(other, reconstruction_->GetCamera(other.camera_id), xyz,
                                keypoint.xy) > options.complete_max_error_px) {
          continue;
        }
        reconstruction_->AddObservation(id, {c.image_id, c.point2D_idx});
        observers.insert(c.image_id);
        queue.push_back({c.image_id, c.point2D_idx});
        ++added;
      }
    }
  }
  return added;
}

size_t IncrementalMapper::CompleteTracksByProjection(
    const MapperOptions& options, const std::function<cv::Mat(image_t)>& descriptors_of) {
  const size_t min_track = static_cast<size_t>(options.projection_min_track_length);
  const auto confirmed = [&](const Point2D& keypoint) {
    return keypoint.HasPoint3D() &&
           reconstruction_->GetPoint3D(keypoint.point3D_id).track.size() >= min_track;
  };
  // The descriptors of every observation of a confirmed track, in one matrix; each point lists
  // its rows. An image whose descriptors are lost (a feature file that cannot be read back
  // gives none) or do not fit its keypoints lends none and takes none.
  size_t num_observations = 0;
  for (const auto& [image_id, model] : model_of_) {
    for (const Point2D& keypoint : reconstruction_->GetImage(image_id).points2D) {
      num_observations += confirmed(keypoint) ? 1 : 0;
    }
  }
  if (num_observations == 0) return 0;
  cv::Mat track_rows;
  std::set<image_t> left_out;  // Warned about once.
  const auto usable = [&](const Image& image, const cv::Mat& descriptors) {
    const bool fits =
        descriptors.rows == static_cast<int>(image.points2D.size()) && descriptors.rows > 0 &&
        (track_rows.empty() ||
         (descriptors.cols == track_rows.cols && descriptors.type() == track_rows.type()));
    if (!fits && left_out.insert(image.image_id).second) {
      spdlog::warn(
          "track completion by projection leaves out {}: its descriptors ({} x {}) do "
          "not fit its {} keypoints or the others' descriptors",
          image.name, descriptors.rows, descriptors.cols, image.points2D.size());
    }
    return fits;
  };
  std::unordered_map<point3D_t, std::vector<int>> rows_of;
  int next_row = 0;
  for (const auto& [image_id, model] : model_of_) {
    const Image& image = reconstruction_->GetImage(image_id);
    if (std::none_of(image.points2D.begin(), image.points2D.end(), confirmed)) continue;
    const cv::Mat descriptors = descriptors_of(image_id);
    if (!usable(image, descriptors)) continue;
    if (track_rows.empty()) {
      track_rows.create(static_cast<int>(num_observations), descriptors.cols, descriptors.type());
    }
    for (size_t idx = 0; idx < image.points2D.size(); ++idx) {
      if (!confirmed(image.points2D[idx])) continue;
      descriptors.row(static_cast<int>(idx)).copyTo(track_rows.row(next_row));
      rows_of[image.points2D[idx].point3D_id].push_back(next_row++);
    }
  }
  if (next_row == 0) return 0;
  const bool binary = track_rows.type() == CV_8U;
  const int norm = binary ? cv::NORM_HAMMING : cv::NORM_L2;
  // The window's test and the whole image's (Lowe's ratio among all its keypoints) take the
  // same bounds, for float and binary descriptors alike.
  MatchOptions distinct;
  distinct.cross_check = false;
  distinct.max_ratio = options.projection_max_ratio;
  distinct.max_distance = options.projection_max_descriptor_distance;
  distinct.max_ratio_hamming = options.projection_max_ratio;
  distinct.max_hamming_distance = options.projection_max_hamming_distance;
  const double radius = options.projection_max_error_px;
  const double max_distance = binary ? distinct.max_hamming_distance : distinct.max_distance;
  const double min_cos_angle = std::cos(options.projection_max_view_angle_deg * kDegToRad);

  std::map<image_t, Eigen::Vector3d> centres;
  for (const auto& [image_id, model] : model_of_) {
    centres[image_id] = reconstruction_->GetImage(image_id).ProjectionCenter();
  }
  // The confirmed tracks that have descriptor rows, in the model's point order (the order
  // proposals are made in, which settles ties), with their model and rows.
  struct Candidate {
    point3D_t point3D_id = kInvalidPoint3DId;
    model_t model = kNoModel;
    const std::vector<int>* rows = nullptr;
  };
  std::vector<Candidate> candidates;
  candidates.reserve(rows_of.size());
  for (const auto& [id, point] : reconstruction_->Points3D()) {
    const auto rows = rows_of.find(id);
    if (rows != rows_of.end()) candidates.push_back({id, ModelOfPoint(id), &rows->second});
  }

  // Every image is searched against the tracks as they were (what one image takes in does not
  // steer the next); the additions are applied at the end.
  std::vector<std::pair<point3D_t, TrackElement>> additions;
  for (const auto& [image_id, model] : model_of_) {
    const Image& image = reconstruction_->GetImage(image_id);
    const Camera& camera = reconstruction_->GetCamera(image.camera_id);
    // The keypoints without a point, bucketed in cells of at least twice the radius.
    const double cell = std::max(2.0 * radius, 1.0);  // Twice the radius covers it, +-1 cell.
    const int cols = static_cast<int>(std::ceil(static_cast<double>(camera.width) / cell)) + 1;
    const int rows = static_cast<int>(std::ceil(static_cast<double>(camera.height) / cell)) + 1;
    std::vector<std::vector<point2D_t>> grid(static_cast<size_t>(cols * rows));
    const auto cell_of = [&](double v, int n) {
      return std::clamp(static_cast<int>(std::floor(v / cell)), 0, n - 1);
    };
    size_t free_keypoints = 0;
    for (size_t idx = 0; idx < image.points2D.size(); ++idx) {
      const Point2D& keypoint = image.points2D[idx];
      if (keypoint.HasPoint3D()) continue;
      grid[static_cast<size_t>(cell_of(keypoint.xy.y(), rows) * cols +
                               cell_of(keypoint.xy.x(), cols))]
          .push_back(static_cast<point2D_t>(idx));
      ++free_keypoints;
    }
    if (free_keypoints == 0) continue;
    const cv::Mat descriptors = descriptors_of(image_id);
    if (!usable(image, descriptors)) continue;
    const Eigen::Vector3d& centre = centres.at(image_id);
    const std::map<image_t, size_t>& pairs = graph_->Neighbours(image_id);
    const image_t view_id = image_id;  // A structured binding cannot be captured (C++17/20).
    struct Proposal {
      point3D_t point3D_id = kInvalidPoint3DId;
      point2D_t point2D_idx = 0;
      double distance = 0.0;
      int track_row = 0;  // The track's descriptor nearest to the keypoint's.
    };
    std::vector<Proposal> proposals;
    for (const Candidate& candidate : candidates) {
      // The cheapest tests first.
      if (candidate.model != model) continue;
      const point3D_t point_id = candidate.point3D_id;
      const Point3D& point = reconstruction_->GetPoint3D(point_id);
      // Not where the view observes the point already, nor where a verified pair links the
      // view to an observer: in a verified pair the matcher (ratio test, cross-check,
      // geometric verification) already refused this keypoint.
      const bool observed_or_matched =
          std::any_of(point.track.begin(), point.track.end(), [&](const TrackElement& e) {
            return e.image_id == view_id || pairs.count(e.image_id) > 0;
          });
      if (observed_or_matched) continue;
      const Eigen::Vector3d in_cam = image.cam_from_world * point.xyz;
      if (in_cam.z() <= std::numeric_limits<double>::epsilon()) continue;
      const Eigen::Vector2d xy = camera.ImgFromCam(in_cam.hnormalized());
      if (!(xy.x() >= 0 && xy.y() >= 0 && xy.x() < static_cast<double>(camera.width) &&
            xy.y() < static_cast<double>(camera.height))) {
        continue;
      }
      const Eigen::Vector3d ray = (point.xyz - centre).normalized();
      const bool near_an_observer =
          std::any_of(point.track.begin(), point.track.end(), [&](const TrackElement& e) {
            return ray.dot((point.xyz - centres.at(e.image_id)).normalized()) >= min_cos_angle;
          });
      if (!near_an_observer) continue;
      Proposal best{point_id, 0, std::numeric_limits<double>::infinity(), 0};
      double second = best.distance;
      const int cx = cell_of(xy.x(), cols);
      const int cy = cell_of(xy.y(), rows);
      for (int y = std::max(0, cy - 1); y <= std::min(rows - 1, cy + 1); ++y) {
        for (int x = std::max(0, cx - 1); x <= std::min(cols - 1, cx + 1); ++x) {
          for (const point2D_t idx : grid[static_cast<size_t>(y * cols + x)]) {
            if ((image.points2D[idx].xy - xy).norm() > radius) continue;
            for (const int row : *candidate.rows) {
              const double distance =
                  cv::norm(descriptors.row(static_cast<int>(idx)), track_rows.row(row), norm);
              if (distance < best.distance) {
                if (idx != best.point2D_idx) second = best.distance;
                best = {point_id, idx, distance, row};
              } else if (idx != best.point2D_idx) {
                second = std::min(second, distance);
              }
            }
          }
        }
      }
      if (best.distance > max_distance || best.distance >= distinct.max_ratio * second) continue;
      proposals.push_back(best);
    }
    if (proposals.empty()) continue;
    // The keypoint must also be the track descriptor's match among all the image's keypoints
    // (weak or repeated texture gives near keypoints of similar look; measured on the
    // Middlebury temple, the window's test alone took in enough of them to turn its poses
    // from 0.7 to 2.2 deg).
    std::vector<bool> distinctive(proposals.size(), false);
    cv::Mat queries(static_cast<int>(proposals.size()), track_rows.cols, track_rows.type());
    for (size_t i = 0; i < proposals.size(); ++i) {
      track_rows.row(proposals[i].track_row).copyTo(queries.row(static_cast<int>(i)));
    }
    for (const FeatureMatch& match : MatchFeatures(queries, descriptors, distinct)) {
      distinctive[match.idx1] = match.idx2 == proposals[match.idx1].point2D_idx;
    }
    // The nearest point for each keypoint.
    std::map<point2D_t, const Proposal*> chosen;
    for (size_t i = 0; i < proposals.size(); ++i) {
      if (!distinctive[i]) continue;
      const Proposal*& slot = chosen[proposals[i].point2D_idx];
      if (slot == nullptr || proposals[i].distance < slot->distance) slot = &proposals[i];
    }
    for (const auto& [idx, proposal] : chosen) {
      additions.push_back({proposal->point3D_id, {image_id, idx}});
    }
  }
  std::set<point3D_t> extended;
  for (const auto& [point3D_id, element] : additions) {
    reconstruction_->AddObservation(point3D_id, element);
    extended.insert(point3D_id);
  }
  if (!extended.empty()) CompleteAndMergeTracks(options, extended);
  return additions.size();
}

size_t IncrementalMapper::MergeTracks(const MapperOptions& options,
                                      const std::set<point3D_t>& point3D_ids) {
  size_t merges = 0;
  std::set<std::pair<point3D_t, point3D_t>> tried;  // Pairs that failed, smaller id first.
  for (point3D_t id : PointIds(point3D_ids)) {
    bool merged = true;
    while (merged && reconstruction_->ExistsPoint3D(id)) {
      merged = false;
      const Point3D& point = reconstruction_->GetPoint3D(id);
      const model_t model = ModelOfPoint(id);
      std::set<point3D_t> linked;
      for (const TrackElement& e : point.track) {
        for (const Correspondence& c : graph_->FindCorrespondences(e.image_id, e.point2D_idx)) {
          const point3D_t other =
              reconstruction_->GetImage(c.image_id).points2D[c.point2D_idx].point3D_id;
          if (other != kInvalidPoint3DId && other != id && ModelOf(c.image_id) == model) {
            linked.insert(other);
          }
        }
      }
      for (const point3D_t other_id : linked) {
        const auto key = std::minmax(id, other_id);
        if (tried.count(key)) continue;
        const Point3D& a = reconstruction_->GetPoint3D(id);
        const Point3D& b = reconstruction_->GetPoint3D(other_id);
        std::set<image_t> images;
        bool disjoint = true;
        for (const TrackElement& e : a.track) images.insert(e.image_id);
        for (const TrackElement& e : b.track) disjoint &= !images.count(e.image_id);
        const double wa = static_cast<double>(a.track.size());
        const double wb = static_cast<double>(b.track.size());
        const Eigen::Vector3d xyz = (wa * a.xyz + wb * b.xyz) / (wa + wb);
        bool good = disjoint;
        for (const Point3D* p : {&a, &b}) {
          for (size_t i = 0; i < p->track.size() && good; ++i) {
            const Image& view = reconstruction_->GetImage(p->track[i].image_id);
            good = ReprojectionErrorPx(view, reconstruction_->GetCamera(view.camera_id), xyz,
                                       view.points2D[p->track[i].point2D_idx].xy) <=
                   options.merge_tracks_max_error_px;
          }
        }
        if (!good) {
          tried.insert(key);
          continue;
        }
        std::vector<TrackElement> track = a.track;
        track.insert(track.end(), b.track.begin(), b.track.end());
        const std::array<uint8_t, 3> color = a.track.size() >= b.track.size() ? a.color : b.color;
        reconstruction_->DeletePoint3D(id);
        reconstruction_->DeletePoint3D(other_id);
        id = reconstruction_->AddPoint3D(xyz, std::move(track), color);
        ++merges;
        merged = true;  // The merged point may link further points.
        break;
      }
    }
  }
  return merges;
}

size_t IncrementalMapper::CompleteAndMergeTracks(const MapperOptions& options,
                                                 const std::set<point3D_t>& point3D_ids) {
  size_t changes = CompleteTracks(options, point3D_ids);
  const point3D_t first_new = reconstruction_->NextPoint3DId();
  const size_t merges = MergeTracks(options, point3D_ids);
  changes += merges;
  if (merges > 0) {
    std::set<point3D_t> merged;
    for (const auto& [id, point] : reconstruction_->Points3D()) {
      if (id >= first_new) merged.insert(id);
    }
    changes += CompleteTracks(options, merged);
  }
  return changes;
}

BundleAdjustmentSummary IncrementalMapper::AdjustLocalBundle(
    image_t image_id, const MapperOptions& options, const BundleAdjustmentOptions& ba_options) {
  // The most connected registered images: those sharing the most points with this one.
  std::map<image_t, size_t> shared;
  const Image& image = reconstruction_->GetImage(image_id);
  for (const Point2D& point2D : image.points2D) {
    if (!point2D.HasPoint3D()) continue;
    for (const TrackElement& e : reconstruction_->GetPoint3D(point2D.point3D_id).track) {
      if (e.image_id != image_id) shared[e.image_id]++;
    }
  }
  std::vector<std::pair<size_t, image_t>> ranked;
  for (const auto& [other, count] : shared) ranked.emplace_back(count, other);
  std::sort(ranked.rbegin(), ranked.rend());

  BundleAdjustmentConfig config;
  config.AddImage(image_id);
  std::set<image_t> local{image_id};
  for (size_t i = 0;
       i < ranked.size() && static_cast<int>(local.size()) < options.local_ba_num_images; ++i) {
    config.AddImage(ranked[i].second);
    local.insert(ranked[i].second);
  }
  // Variable points: those of the new image (their other observations come in with
  // constant poses when outside the local set).
  for (const Point2D& point2D : image.points2D) {
    if (point2D.HasPoint3D()) config.AddVariablePoint(point2D.point3D_id);
  }
  AddGravityPriors(&config);
  AddGivenFocalLengths(&config);
  // Gauge: observers of the new image's points outside the local set stay fixed and anchor
  // the problem; with fewer than two, fix two images (the model's gauge pair when both are local,
  // else the two most connected neighbours), or the problem would be singular.
  if (ranked.empty()) return {};
  // One fixed observer pins position and orientation but not scale: two are needed.
  const size_t fixed_observers = ranked.size() + 1 - local.size();
  if (fixed_observers < 2) {
    const auto [first, second] = GaugeImages(ModelOf(image_id));
    if (local.count(first) && local.count(second)) {
      config.FixGauge(first, second);
    } else {
      config.FixGauge(ranked[0].second, ranked.size() > 1 ? ranked[1].second : image_id);
    }
  }
  return RunBundleAdjustment(ba_options, config, reconstruction_);
}

BundleAdjustmentSummary IncrementalMapper::AdjustGlobalBundle(
    const BundleAdjustmentOptions& ba_options) {
  if (model_of_.size() < 2) return {};
  return RunBundleAdjustment(ba_options, GlobalBundleConfig(), reconstruction_);
}

BundleAdjustmentConfig IncrementalMapper::GlobalBundleConfig() const {
  BundleAdjustmentConfig config;
  for (const auto& [image_id, model] : model_of_) config.AddImage(image_id);
  for (const auto& [model, size] : ModelSizes()) {
    const auto [first, second] = GaugeImages(model);
    config.FixGauge(first, second);
  }
  AddGravityPriors(&config);
  AddGivenFocalLengths(&config);
  return config;
}

void IncrementalMapper::AddGivenFocalLengths(BundleAdjustmentConfig* config) const {
  for (const auto& [camera_id, camera] : reconstruction_->Cameras()) {
    if (IsFocalLengthKnown(camera_id)) config->SetFocalLengthGiven(camera_id);
  }
}

void IncrementalMapper::AddGravityPriors(BundleAdjustmentConfig* config) const {
  // Every registered image with a measurement (the adjustment uses those in its problem),
  // grouped by model: each model has its own world frame.
  for (const auto& [image_id, gravity] : gravity_) {
    const model_t model = ModelOf(image_id);
    if (model != kNoModel) config->AddGravity(image_id, gravity, model);
  }
}

double IncrementalMapper::MaxTriangulationAngleDeg(const Point3D& point) const {
  std::vector<Eigen::Vector3d> centers;
  for (const TrackElement& e : point.track) {
    centers.push_back(reconstruction_->GetImage(e.image_id).ProjectionCenter());
  }
  double max_angle = 0.0;
  for (size_t i = 0; i < centers.size(); ++i) {
    for (size_t j = i + 1; j < centers.size(); ++j) {
      max_angle = std::max(max_angle, TriangulationAngle(centers[i], centers[j], point.xyz));
    }
  }
  return max_angle / kDegToRad;
}

std::map<model_t, size_t> IncrementalMapper::LinksToOtherModels(image_t image_id) const {
  std::map<model_t, size_t> links;
  const model_t own = ModelOf(image_id);
  const Image& image = reconstruction_->GetImage(image_id);
  for (point2D_t idx = 0; idx < image.points2D.size(); ++idx) {
    std::set<model_t> linked;
    for (const Correspondence& c : graph_->FindCorrespondences(image_id, idx)) {
      const model_t model = ModelOf(c.image_id);
      if (model == kNoModel || model == own) continue;
      if (reconstruction_->GetImage(c.image_id).points2D[c.point2D_idx].HasPoint3D()) {
        linked.insert(model);
      }
    }
    for (model_t model : linked) ++links[model];
  }
  return links;
}

void IncrementalMapper::AddBridgePairs(model_t into, model_t from, const MapperOptions& options,
                                       std::vector<Eigen::Vector3d>* src,
                                       std::vector<Eigen::Vector3d>* dst,
                                       std::vector<double>* tolerance) const {
  // Bridge images: images of one model with enough 2D-3D correspondences to the other's
  // points, the strongest few each way.
  constexpr size_t kMaxBridges = 3;
  for (const auto& [own, other] : {std::pair{into, from}, std::pair{from, into}}) {
    std::vector<std::pair<size_t, image_t>> ranked;
    for (const auto& [image_id, model] : model_of_) {
      if (model != own) continue;
      const size_t count = LinksToOtherModels(image_id)[other];
      if (static_cast<int>(count) >= options.abs_pose_min_num_inliers) {
        ranked.emplace_back(count, image_id);
      }
    }
    std::sort(ranked.rbegin(), ranked.rend());
    if (ranked.size() > kMaxBridges) ranked.resize(kMaxBridges);
    for (const auto& [count, bridge_id] : ranked) {
      const Image& bridge = reconstruction_->GetImage(bridge_id);
      const Camera& camera = reconstruction_->GetCamera(bridge.camera_id);
      // The bridge's pose in the other model.
      std::vector<std::pair<point2D_t, point3D_t>> pairs;
      for (point2D_t idx = 0; idx < bridge.points2D.size(); ++idx) {
        std::set<point3D_t> seen;
        for (const Correspondence& c : graph_->FindCorrespondences(bridge_id, idx)) {
          if (ModelOf(c.image_id) != other) continue;
          const point3D_t p =
              reconstruction_->GetImage(c.image_id).points2D[c.point2D_idx].point3D_id;
          if (p != kInvalidPoint3DId && seen.insert(p).second) pairs.emplace_back(idx, p);
        }
      }
      const AbsolutePose absolute = SolveAbsolutePose(bridge_id, pairs, options);
      if (!absolute.pose) continue;
      const Rigid3d& pose_in_other = *absolute.pose;
      // Each keypoint with a point in its own model, triangulated in the other model.
      for (point2D_t idx = 0; idx < bridge.points2D.size(); ++idx) {
        if (!bridge.points2D[idx].HasPoint3D()) continue;
        std::vector<Matrix3x4d> poses{pose_in_other.ToMatrix()};
        std::vector<Eigen::Vector2d> uvs{camera.CamFromImg(bridge.points2D[idx].xy)};
        std::vector<std::tuple<Rigid3d, const Camera*, Eigen::Vector2d>> views{
            {pose_in_other, &camera, bridge.points2D[idx].xy}};
        std::set<image_t> used{bridge_id};
        for (const Correspondence& c : graph_->FindCorrespondences(bridge_id, idx)) {
          if (ModelOf(c.image_id) != other || !used.insert(c.image_id).second) continue;
          const Image& view = reconstruction_->GetImage(c.image_id);
          const Camera& view_camera = reconstruction_->GetCamera(view.camera_id);
          const Eigen::Vector2d& xy = view.points2D[c.point2D_idx].xy;
          poses.push_back(view.cam_from_world.ToMatrix());
          uvs.push_back(view_camera.CamFromImg(xy));
          views.emplace_back(view.cam_from_world, &view_camera, xy);
        }
        if (views.size() < 2) continue;
        const std::optional<Eigen::Vector3d> xyz = TriangulateMultiViewPoint(poses, uvs);
        if (!xyz) continue;
        bool good = true;
        double max_angle = 0.0;
        const Eigen::Vector3d center = ProjectionCenter(pose_in_other);
        for (const auto& [pose, view_camera, xy] : views) {
          good &= ReprojectionErrorPx(pose, *view_camera, *xyz, xy) <= options.tri_max_error_px;
          max_angle = std::max(max_angle, TriangulationAngle(center, ProjectionCenter(pose), *xyz));
        }
        if (!good || max_angle < options.tri_min_angle_deg * kDegToRad) continue;
        const Eigen::Vector3d& own_xyz =
            reconstruction_->GetPoint3D(bridge.points2D[idx].point3D_id).xyz;
        // Tolerance in `into` units: a fraction of the point's distance to the bridge.
        if (own == into) {
          src->push_back(*xyz);
          dst->push_back(own_xyz);
          tolerance->push_back(options.merge_max_relative_error *
                               (own_xyz - bridge.ProjectionCenter()).norm());
        } else {
          src->push_back(own_xyz);
          dst->push_back(*xyz);
          tolerance->push_back(options.merge_max_relative_error * (*xyz - center).norm());
        }
      }
    }
  }
}

bool IncrementalMapper::MergeModels(model_t into, model_t from, const MapperOptions& options) {
  PZ_CHECK(into != from && into != kNoModel && from != kNoModel);
  // Point pairs (from, into) linked through verified matches, each `from` point paired with
  // the `into` point it is linked to most often.
  std::map<point3D_t, std::map<point3D_t, int>> votes;
  for (const auto& [image_id, model] : model_of_) {
    if (model != from) continue;
    const Image& image = reconstruction_->GetImage(image_id);
    for (point2D_t idx = 0; idx < image.points2D.size(); ++idx) {
      if (!image.points2D[idx].HasPoint3D()) continue;
      for (const Correspondence& c : graph_->FindCorrespondences(image_id, idx)) {
        if (ModelOf(c.image_id) != into) continue;
        const point3D_t other =
            reconstruction_->GetImage(c.image_id).points2D[c.point2D_idx].point3D_id;
        if (other != kInvalidPoint3DId) ++votes[image.points2D[idx].point3D_id][other];
      }
    }
  }
  std::vector<std::pair<point3D_t, point3D_t>> links;
  std::vector<Eigen::Vector3d> src, dst;
  std::vector<double> tolerance;  // Allowed distance, in `into` units.
  for (const auto& [from_point, candidates] : votes) {
    const auto best =
        std::max_element(candidates.begin(), candidates.end(),
                         [](const auto& a, const auto& b) { return a.second < b.second; });
    const Point3D& point = reconstruction_->GetPoint3D(best->first);
    double depth = std::numeric_limits<double>::infinity();
    for (const TrackElement& e : point.track) {
      depth = std::min(
          depth, (reconstruction_->GetImage(e.image_id).ProjectionCenter() - point.xyz).norm());
    }
    links.emplace_back(from_point, best->first);
    src.push_back(reconstruction_->GetPoint3D(from_point).xyz);
    dst.push_back(point.xyz);
    tolerance.push_back(options.merge_max_relative_error * depth);
  }
  const size_t num_linked = links.size();
  AddBridgePairs(into, from, options, &src, &dst, &tolerance);
  const size_t n = src.size();
  spdlog::trace("model {} to model {}: {} linked points, {} through bridge images", from, into,
                num_linked, n - num_linked);
  if (static_cast<int>(n) < options.merge_min_num_points) return false;

  // RANSAC over minimal samples of three pairs, then a refit on the inliers.
  auto inliers_of = [&](const Sim3d& into_from_from) {
    std::vector<size_t> inliers;
    for (size_t i = 0; i < n; ++i) {
      if ((into_from_from * src[i] - dst[i]).norm() <= tolerance[i]) inliers.push_back(i);
    }
    return inliers;
  };
  std::mt19937 rng(into * 7919u + from);
  std::uniform_int_distribution<size_t> pick(0, n - 1);
  std::vector<size_t> best_inliers;
  for (int iteration = 0; iteration < 500; ++iteration) {
    const std::array<size_t, 3> sample = {pick(rng), pick(rng), pick(rng)};
    if (sample[0] == sample[1] || sample[1] == sample[2] || sample[0] == sample[2]) continue;
    const std::array<Eigen::Vector3d, 3> a = {src[sample[0]], src[sample[1]], src[sample[2]]};
    const std::array<Eigen::Vector3d, 3> b = {dst[sample[0]], dst[sample[1]], dst[sample[2]]};
    const std::optional<Sim3d> candidate = EstimateSim3d(a, b);
    if (!candidate) continue;
    std::vector<size_t> inliers = inliers_of(*candidate);
    if (inliers.size() > best_inliers.size()) best_inliers = std::move(inliers);
  }
  std::optional<Sim3d> into_from_from;
  for (int refit = 0; refit < 2 && best_inliers.size() >= 3; ++refit) {
    std::vector<Eigen::Vector3d> a, b;
    for (size_t i : best_inliers) {
      a.push_back(src[i]);
      b.push_back(dst[i]);
    }
    into_from_from = EstimateSim3d(a, b);
    if (!into_from_from) return false;
    best_inliers = inliers_of(*into_from_from);
  }
  spdlog::debug("merging model {} into {}: {} of {} linked points agree", from, into,
                best_inliers.size(), n);
  if (!into_from_from || static_cast<int>(best_inliers.size()) < options.merge_min_num_points ||
      best_inliers.size() < options.merge_min_inlier_ratio * static_cast<double>(n)) {
    return false;
  }
  // Repeated structure can link two models by copies of one another (identical walls): the
  // frames of one phone's sequence that end up side by side in time must then contradict
  // each other. Refuse such a merge.
  for (const auto& [image_id, model] : model_of_) {
    if (!options.guard_repeated_structure) break;
    if (model != from) continue;
    const Image& image = reconstruction_->GetImage(image_id);
    const Rigid3d moved = TransformPose(*into_from_from, image.cam_from_world);
    for (const auto& [other_id, count] : graph_->Neighbours(image_id)) {
      if (ModelOf(other_id) != into) continue;
      const Image& other = reconstruction_->GetImage(other_id);
      // Twice the neighbour-in-time horizon: the frames in between may be the ones that
      // could not register.
      if (other.device_id != image.device_id || other.session_id != image.session_id ||
          std::abs(other.capture_time - image.capture_time) >
              2.0 * options.temporal_neighbour_max_seconds) {
        continue;
      }
      const double agreement = PairAgreement(image_id, moved, other_id, other.cam_from_world,
                                             options.abs_pose_max_epipolar_error_px);
      if (agreement < options.abs_pose_max_pair_contradiction) {
        spdlog::debug(
            "merge of model {} into {} refused: {} and its neighbour in time {} "
            "disagree ({:.0f} % of their matches explained)",
            from, into, image.name, other.name, 100.0 * agreement);
        return false;
      }
    }
  }

  // Move `from` into the frame of `into`: its points, then its images.
  for (auto& [id, point] : reconstruction_->Points3D()) {
    if (ModelOfPoint(id) == from) reconstruction_->GetPoint3D(id).xyz = *into_from_from * point.xyz;
  }
  for (auto& [image_id, model] : model_of_) {
    if (model != from) continue;
    Image& image = reconstruction_->GetImage(image_id);
    image.cam_from_world = TransformPose(*into_from_from, image.cam_from_world);
    model = into;
  }
  initial_pairs_.erase(from);
  // Fuse each agreeing pair into one point (keeping one keypoint per image).
  size_t fused = 0;
  for (size_t i : best_inliers) {
    if (i >= num_linked) continue;  // A bridge pair: no point of `from` to fuse.
    const auto [from_point, into_point] = links[i];
    if (!reconstruction_->ExistsPoint3D(from_point) || !reconstruction_->ExistsPoint3D(into_point))
      continue;
    const std::vector<TrackElement> track = reconstruction_->GetPoint3D(from_point).track;
    reconstruction_->DeletePoint3D(from_point);
    for (const TrackElement& e : track) {
      bool seen = false;
      for (const TrackElement& o : reconstruction_->GetPoint3D(into_point).track) {
        seen |= o.image_id == e.image_id;
      }
      if (!seen) reconstruction_->AddObservation(into_point, e);
    }
    ++fused;
  }
  spdlog::debug("merged: {} points fused", fused);
  return true;
}

Reconstruction IncrementalMapper::ExtractModel(model_t model) const {
  Reconstruction copy = *reconstruction_;
  for (const auto& [image_id, image_model] : model_of_) {
    if (image_model == model) continue;
    Image& image = copy.GetImage(image_id);
    for (point2D_t idx = 0; idx < image.points2D.size(); ++idx) {
      if (image.points2D[idx].HasPoint3D()) copy.DeleteObservation(image_id, idx);
    }
    image.registered = false;
  }
  return copy;
}

size_t IncrementalMapper::FilterPoints(const MapperOptions& options,
                                       const std::set<point3D_t>& point3D_ids) {
  size_t removed = 0;
  for (point3D_t id : PointIds(point3D_ids)) {
    if (!reconstruction_->ExistsPoint3D(id)) continue;
    const std::vector<TrackElement> track = reconstruction_->GetPoint3D(id).track;
    for (const TrackElement& e : track) {
      if (!reconstruction_->ExistsPoint3D(id)) break;
      if (reconstruction_->ReprojectionError(id, e) > options.filter_max_error_px) {
        reconstruction_->DeleteObservation(e.image_id, e.point2D_idx);
        ++removed;
      }
    }
    if (!reconstruction_->ExistsPoint3D(id)) continue;
    const Point3D& point = reconstruction_->GetPoint3D(id);
    if (MaxTriangulationAngleDeg(point) < options.filter_min_tri_angle_deg) {
      removed += point.track.size();
      reconstruction_->DeletePoint3D(id);
    }
  }
  return removed;
}

size_t IncrementalMapper::RemoveTwoViewPoints() {
  std::vector<point3D_t> two_view;
  for (const auto& [id, point] : reconstruction_->Points3D()) {
    if (point.track.size() != 2) continue;
    const bool single_pair =
        std::all_of(point.track.begin(), point.track.end(), [this](const TrackElement& e) {
          return graph_->FindCorrespondences(e.image_id, e.point2D_idx).size() == 1;
        });
    if (single_pair) two_view.push_back(id);
  }
  for (const point3D_t id : two_view) reconstruction_->DeletePoint3D(id);
  return two_view.size();
}

}  // namespace piazza
