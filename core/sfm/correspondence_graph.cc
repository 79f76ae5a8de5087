#include "core/sfm/correspondence_graph.h"

#include "core/util/check.h"

namespace piazza {

void CorrespondenceGraph::AddImage(image_t image_id, size_t num_points2D) {
  PZ_CHECK(!ExistsImage(image_id)) << "image " << image_id << " already in the graph";
  images_[image_id].correspondences.resize(num_points2D);
}

void CorrespondenceGraph::AddPair(image_t image1, image_t image2,
                                  const std::vector<FeatureMatch>& inlier_matches,
                                  const std::vector<Eigen::Quaterniond>& cam2_from_cam1_rotations) {
  PZ_CHECK_NE(image1, image2);
  ImageEntry& entry1 = images_.at(image1);
  ImageEntry& entry2 = images_.at(image2);
  const auto key = Key(image1, image2);
  PZ_CHECK(pairs_.count(key) == 0) << "pair " << image1 << "-" << image2 << " added twice";
  std::vector<FeatureMatch>& stored = pairs_[key];
  for (const FeatureMatch& match : inlier_matches) {
    PZ_CHECK_LT(match.idx1, entry1.correspondences.size());
    PZ_CHECK_LT(match.idx2, entry2.correspondences.size());
    entry1.correspondences[match.idx1].push_back({image2, match.idx2});
    entry2.correspondences[match.idx2].push_back({image1, match.idx1});
    stored.push_back(image1 < image2 ? match : FeatureMatch{match.idx2, match.idx1});
  }
  entry1.neighbours[image2] = inlier_matches.size();
  entry2.neighbours[image1] = inlier_matches.size();
  if (!cam2_from_cam1_rotations.empty()) {
    std::vector<Eigen::Quaterniond>& rotations = relative_rotations_[key];
    for (const Eigen::Quaterniond& r : cam2_from_cam1_rotations) {
      rotations.push_back(image1 < image2 ? r : r.conjugate());
    }
  }
}

std::vector<Eigen::Quaterniond> CorrespondenceGraph::RelativeRotations(image_t image1,
                                                                       image_t image2) const {
  const auto it = relative_rotations_.find(Key(image1, image2));
  if (it == relative_rotations_.end()) return {};
  std::vector<Eigen::Quaterniond> rotations = it->second;
  if (image1 > image2) {
    for (Eigen::Quaterniond& r : rotations) r = r.conjugate();
  }
  return rotations;
}

const std::vector<Correspondence>& CorrespondenceGraph::FindCorrespondences(
    image_t image_id, point2D_t point2D_idx) const {
  return images_.at(image_id).correspondences.at(point2D_idx);
}

std::vector<FeatureMatch> CorrespondenceGraph::Matches(image_t image1, image_t image2) const {
  const auto it = pairs_.find(Key(image1, image2));
  if (it == pairs_.end()) return {};
  if (image1 < image2) return it->second;
  std::vector<FeatureMatch> flipped;
  flipped.reserve(it->second.size());
  for (const FeatureMatch& match : it->second) flipped.push_back({match.idx2, match.idx1});
  return flipped;
}

size_t CorrespondenceGraph::NumMatches(image_t image1, image_t image2) const {
  const auto it = pairs_.find(Key(image1, image2));
  return it == pairs_.end() ? 0 : it->second.size();
}

const std::map<image_t, size_t>& CorrespondenceGraph::Neighbours(image_t image_id) const {
  return images_.at(image_id).neighbours;
}

std::vector<std::pair<std::pair<image_t, image_t>, size_t>> CorrespondenceGraph::Pairs() const {
  std::vector<std::pair<std::pair<image_t, image_t>, size_t>> pairs;
  pairs.reserve(pairs_.size());
  for (const auto& [key, matches] : pairs_) pairs.emplace_back(key, matches.size());
  return pairs;
}

}  // namespace piazza
