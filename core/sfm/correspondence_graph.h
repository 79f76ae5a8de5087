#pragma once
// Verified feature correspondences between images: for each pair the inlier matches of its
// two-view geometry, and for each keypoint the keypoints of other images it corresponds to.

#include <map>
#include <optional>
#include <unordered_map>
#include <utility>
#include <vector>

#include <Eigen/Geometry>
#include "core/features/matching.h"

#include "core/geometry/rigid3.h"
#include "core/scene/types.h"

namespace piazza {

struct Correspondence {
  image_t image_id = kInvalidImageId;
  point2D_t point2D_idx = kInvalidPoint2DIdx;
};

class CorrespondenceGraph {
 public:
  // Registers an image with `num_points2D` keypoints; must precede its pairs.
  void AddImage(image_t image_id, size_t num_points2D);
  bool ExistsImage(image_t image_id) const { return images_.count(image_id) > 0; }
  // Adds the verified matches of a pair (idx1 in image1, idx2 in image2) and, when the pair
  // was verified with known intrinsics, the candidate relative rotations cam2_from_cam1 that
  // its two-view geometry allows. A pair is added once.
  void AddPair(image_t image1, image_t image2, const std::vector<FeatureMatch>& inlier_matches,
               const std::vector<Eigen::Quaterniond>& cam2_from_cam1_rotations = {});
  // The candidate relative rotations image2_from_image1 of the pair (empty if none).
  std::vector<Eigen::Quaterniond> RelativeRotations(image_t image1, image_t image2) const;

  const std::vector<Correspondence>& FindCorrespondences(image_t image_id,
                                                         point2D_t point2D_idx) const;
  // Inlier matches of a pair oriented as (image1, image2); empty if the pair is unknown.
  std::vector<FeatureMatch> Matches(image_t image1, image_t image2) const;
  size_t NumMatches(image_t image1, image_t image2) const;
  // Images with verified matches to `image_id`, and how many.
  const std::map<image_t, size_t>& Neighbours(image_t image_id) const;
  // Every pair (image1 < image2) with its number of matches.
  std::vector<std::pair<std::pair<image_t, image_t>, size_t>> Pairs() const;

 private:
  struct ImageEntry {
    std::vector<std::vector<Correspondence>> correspondences;  // Per keypoint.
    std::map<image_t, size_t> neighbours;
  };
  static std::pair<image_t, image_t> Key(image_t a, image_t b) {
    return a < b ? std::make_pair(a, b) : std::make_pair(b, a);
  }
  std::unordered_map<image_t, ImageEntry> images_;
  std::map<std::pair<image_t, image_t>, std::vector<FeatureMatch>> pairs_;  // Key order.
  // second_from_first in key order.
  std::map<std::pair<image_t, image_t>, std::vector<Eigen::Quaterniond>> relative_rotations_;
};

}  // namespace piazza
