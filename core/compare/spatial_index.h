#pragma once
// A k-d tree over a cloud's points, in float after a global shift so georeferenced
// coordinates keep their precision (a balanced median-split tree of our own: PCL's FLANN
// tree entered an OpenMP region on every query and kept two more copies of the cloud; see
// docs/benchmarks.md). Queries are const and may run from several threads at once.

#include <Eigen/Core>

#include <memory>
#include <vector>

namespace piazza {

class SpatialIndex {
 public:
  // `points` must outlive the index. `shift` is subtracted before the float conversion
  // (see GlobalShiftFor); queries take and distances return unshifted units.
  SpatialIndex(const std::vector<Eigen::Vector3d>& points, const Eigen::Vector3d& shift);
  ~SpatialIndex();
  SpatialIndex(const SpatialIndex&) = delete;
  SpatialIndex& operator=(const SpatialIndex&) = delete;

  size_t size() const { return points_.size(); }
  // The index of the k-th point in the tree's own order (k in [0, size())): neighbours lie
  // close in it, so queries about every point run in this order hit warm caches.
  size_t TreeOrderId(size_t k) const;
  const std::vector<Eigen::Vector3d>& points() const { return points_; }

  // Indices of the points within `radius` of `query` (any order), appended to nothing:
  // `indices` is overwritten. Returns their count.
  size_t Radius(const Eigen::Vector3d& query, double radius, std::vector<int>* indices) const;
  // The `k` nearest points, nearest first, and their squared distances.
  size_t Nearest(const Eigen::Vector3d& query, int k, std::vector<int>* indices,
                 std::vector<float>* squared_distances) const;

 private:
  struct Tree;
  const std::vector<Eigen::Vector3d>& points_;
  Eigen::Vector3d shift_;
  std::unique_ptr<Tree> tree_;
};

}  // namespace piazza
