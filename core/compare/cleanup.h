#pragma once
// Cleanup of point clouds as index selections: every filter returns the indices it keeps
// (ascending), never a modified copy, so operations compose and an edit history is a stack
// of index sets (CloudEdit) rather than of clouds.

#include <Eigen/Core>

#include <cstddef>
#include <vector>

#include "core/compare/spatial_index.h"
#include "core/scene/point_cloud.h"
#include "core/util/progress.h"

namespace piazza {

using Indices = std::vector<size_t>;

// Statistical outlier removal (as PCL's StatisticalOutlierRemoval and CloudCompare's SOR):
// the mean distance of each point to its `k` nearest neighbours; points whose mean exceeds
// the average of those means by more than `n_sigma` standard deviations are removed.
Indices StatisticalOutlierFilter(const SpatialIndex& index, int k, double n_sigma,
                                 const Indices* subset = nullptr,
                                 const Progress& progress = Progress());

// Keeps points with at least `min_neighbors` other points within `radius`.
Indices RadiusOutlierFilter(const SpatialIndex& index, double radius, int min_neighbors,
                            const Indices* subset = nullptr, const Progress& progress = Progress());

// One point per cubic voxel of side `size` (the point nearest the voxel's centroid, so every
// kept point is a real point with its fields).
Indices VoxelFilter(const std::vector<Eigen::Vector3d>& points, double size,
                    const Indices* subset = nullptr);

// Points at least `spacing` apart (greedy in cloud order, as CloudCompare's spatial
// subsampling): used for M3C2 core points.
Indices SpacingFilter(const std::vector<Eigen::Vector3d>& points, double spacing);

// Points inside the axis-aligned box [min, max] (inclusive).
Indices CropBoxFilter(const std::vector<Eigen::Vector3d>& points, const Eigen::Vector3d& min,
                      const Eigen::Vector3d& max, const Indices* subset = nullptr);

// Points whose (x, y) is inside the polygon (even-odd rule), as a plan-view fence.
Indices CropPolygonFilter(const std::vector<Eigen::Vector3d>& points,
                          const std::vector<Eigen::Vector2d>& polygon,
                          const Indices* subset = nullptr);

// The cloud restricted to `indices` (with normals, colours and fields).
PointCloud SelectPoints(const PointCloud& cloud, const Indices& indices);
// The same in place, without a second copy of the cloud: `sorted` must be strictly increasing.
void KeepOnly(PointCloud* cloud, const Indices& sorted);

// An edit history over a cloud: the current selection of kept points, with undo and redo.
class CloudEdit {
 public:
  explicit CloudEdit(size_t size);

  const Indices& Kept() const { return history_[position_]; }
  // Replaces the kept set (e.g. by a filter's result over Kept()); clears the redo part.
  void Apply(Indices kept);
  // Removes the given point indices (a rubber-band selection) from the kept set.
  void Remove(const Indices& removed);
  bool CanUndo() const { return position_ > 0; }
  bool CanRedo() const { return position_ + 1 < history_.size(); }
  void Undo();
  void Redo();

 private:
  std::vector<Indices> history_;
  size_t position_ = 0;
};

}  // namespace piazza
