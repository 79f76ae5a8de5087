#include "core/compare/spatial_index.h"

#include <pcl/kdtree/kdtree_flann.h>
#include <pcl/point_types.h>

namespace piazza {

struct SpatialIndex::Tree {
  pcl::KdTreeFLANN<pcl::PointXYZ> kdtree{/*sorted=*/false};
};

namespace {

pcl::PointXYZ ToPcl(const Eigen::Vector3d& point, const Eigen::Vector3d& shift) {
  const Eigen::Vector3f local = (point - shift).cast<float>();
  return {local.x(), local.y(), local.z()};
}

}  // namespace

SpatialIndex::SpatialIndex(const std::vector<Eigen::Vector3d>& points, const Eigen::Vector3d& shift)
    : points_(points), shift_(shift), tree_(std::make_unique<Tree>()) {
  if (points.empty()) return;
  auto cloud = std::make_shared<pcl::PointCloud<pcl::PointXYZ>>();
  cloud->resize(points.size());
  for (size_t i = 0; i < points.size(); ++i) (*cloud)[i] = ToPcl(points[i], shift);
  tree_->kdtree.setInputCloud(cloud);
}

SpatialIndex::~SpatialIndex() = default;

size_t SpatialIndex::Radius(const Eigen::Vector3d& query, double radius,
                            std::vector<int>* indices) const {
  indices->clear();
  if (points_.empty() || !(radius > 0.0)) return 0;
  thread_local std::vector<float> squared_distances;
  tree_->kdtree.radiusSearch(ToPcl(query, shift_), radius, *indices, squared_distances);
  return indices->size();
}

size_t SpatialIndex::Nearest(const Eigen::Vector3d& query, int k, std::vector<int>* indices,
                             std::vector<float>* squared_distances) const {
  indices->clear();
  squared_distances->clear();
  if (points_.empty() || k <= 0) return 0;
  indices->resize(static_cast<size_t>(k));
  squared_distances->resize(static_cast<size_t>(k));
  const int found =
      tree_->kdtree.nearestKSearch(ToPcl(query, shift_), k, *indices, *squared_distances);
  indices->resize(static_cast<size_t>(std::max(found, 0)));
  squared_distances->resize(indices->size());
  return indices->size();
}

}  // namespace piazza
