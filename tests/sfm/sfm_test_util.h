#pragma once
// Helpers for engine tests: feeding synthetic datasets through the streaming reconstructor
// and measuring a model against the truth after a similarity alignment.

#include <gtest/gtest.h>

#include <algorithm>
#include <limits>
#include <map>
#include <vector>

#include "core/geometry/similarity.h"
#include "core/sfm/streaming_reconstructor.h"
#include "core/synthetic/dataset.h"

namespace piazza::testing {

// Errors start at +infinity: when nothing can be compared (fewer than 3 registered images,
// a degenerate alignment) every bound on them fails instead of passing on zeros.
struct PoseErrors {
  static constexpr double kNone = std::numeric_limits<double>::infinity();
  size_t num_compared = 0;
  double max_rotation_deg = kNone;
  double median_rotation_deg = kNone;
  double max_center_error = kNone;  // In the truth's units.
  double median_center_error = kNone;
  std::vector<std::pair<double, std::string>> worst;  // Largest rotation errors, deg.
  Sim3d truth_from_estimate;                          // The alignment used.
};

inline double MedianOf(std::vector<double> values) {
  if (values.empty()) return 0.0;
  std::nth_element(values.begin(), values.begin() + values.size() / 2, values.end());
  return values[values.size() / 2];
}

// Aligns the estimated camera centres to the true ones (Umeyama, all registered images
// matched by name) and returns rotation and centre errors.
inline PoseErrors CompareToTruth(const Reconstruction& estimate,
                                 const std::map<std::string, Rigid3d>& true_poses) {
  std::vector<Eigen::Vector3d> src, dst;
  std::vector<const Image*> images;
  for (const auto& [id, image] : estimate.Images()) {
    if (!image.registered || !true_poses.count(image.name)) continue;
    src.push_back(image.ProjectionCenter());
    dst.push_back(ProjectionCenter(true_poses.at(image.name)));
    images.push_back(&image);
  }
  PoseErrors errors;
  errors.num_compared = images.size();
  const std::optional<Sim3d> truth_from_estimate = EstimateSim3d(src, dst);
  if (!truth_from_estimate) return errors;
  errors.truth_from_estimate = *truth_from_estimate;
  std::vector<double> rotations, centers;
  for (size_t i = 0; i < images.size(); ++i) {
    const Rigid3d aligned = TransformPose(*truth_from_estimate, images[i]->cam_from_world);
    const Rigid3d& truth = true_poses.at(images[i]->name);
    rotations.push_back(RotationAngleDeg(aligned.rotation, truth.rotation));
    centers.push_back((ProjectionCenter(aligned) - ProjectionCenter(truth)).norm());
  }
  errors.max_rotation_deg = *std::max_element(rotations.begin(), rotations.end());
  errors.median_rotation_deg = MedianOf(rotations);
  errors.max_center_error = *std::max_element(centers.begin(), centers.end());
  errors.median_center_error = MedianOf(centers);
  for (size_t i = 0; i < images.size(); ++i)
    errors.worst.emplace_back(rotations[i], images[i]->name);
  std::sort(errors.worst.rbegin(), errors.worst.rend());
  if (errors.worst.size() > 8) errors.worst.resize(8);
  return errors;
}

}  // namespace piazza::testing
