#include "core/compare/cleanup.h"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <unordered_map>

#include "core/util/check.h"
#include "core/util/thread_pool.h"

namespace piazza {
namespace {

Indices AllOrSubset(size_t size, const Indices* subset) {
  if (subset != nullptr) return *subset;
  Indices all(size);
  std::iota(all.begin(), all.end(), size_t{0});
  return all;
}

struct VoxelKey {
  int64_t x, y, z;
  bool operator==(const VoxelKey&) const = default;
};

struct VoxelHash {
  size_t operator()(const VoxelKey& key) const {  // Unsigned: wrapping is defined.
    return static_cast<size_t>(static_cast<uint64_t>(key.x) * 73856093u ^
                               static_cast<uint64_t>(key.y) * 19349663u ^
                               static_cast<uint64_t>(key.z) * 83492791u);
  }
};

// Refuses a cell size so small against the points' extent that cell indices would not fit
// (or the grid would be one cell per point many times over).
void CheckCellSize(const std::vector<Eigen::Vector3d>& points, const Indices& subset, double size,
                   const char* what) {
  if (subset.empty()) return;
  Eigen::Vector3d min = points[subset[0]], max = min;
  for (const size_t i : subset) {
    min = min.cwiseMin(points[i]);
    max = max.cwiseMax(points[i]);
  }
  PZ_CHECK((max - min).maxCoeff() / size < 1e9)
      << what << " " << size << " is too small for the cloud's extent " << (max - min).maxCoeff();
}

// fn(i) for i in [0, n) on the shared pool in chunks; progress per chunk; cancellable.
template <typename Fn>
void ForEachInChunks(size_t n, const Progress& progress, Fn fn) {
  constexpr size_t kChunk = 4096;
  ThreadPool::Shared().ParallelFor(0, (n + kChunk - 1) / kChunk, [&](size_t chunk) {
    progress.ThrowIfCancelled();
    const size_t end = std::min(n, (chunk + 1) * kChunk);
    for (size_t i = chunk * kChunk; i < end; ++i) fn(i);
    progress.Advance(end - chunk * kChunk);
  });
}

// The candidates of a neighbourhood filter: the subset, else every point in the tree's order
// (not spelled out as an index list, 40 MB for 5 M points; about 2x faster than file order,
// since consecutive queries then find their neighbours in warm caches).
auto CandidateOf(const SpatialIndex& index, const Indices* subset) {
  return [subset, &index](size_t c) {
    return subset != nullptr ? (*subset)[c] : index.TreeOrderId(c);
  };
}

VoxelKey KeyOf(const Eigen::Vector3d& point, const Eigen::Vector3d& origin, double size) {
  const Eigen::Vector3d cell = ((point - origin) / size).array().floor();
  return {static_cast<int64_t>(cell.x()), static_cast<int64_t>(cell.y()),
          static_cast<int64_t>(cell.z())};
}

}  // namespace

Indices StatisticalOutlierFilter(const SpatialIndex& index, int k, double n_sigma,
                                 const Indices* subset, const Progress& progress) {
  PZ_CHECK(k > 0 && k <= 10000) << "SOR needs 1 to 10000 neighbours, got " << k;
  PZ_CHECK(n_sigma >= 0.0) << "SOR needs n_sigma >= 0";
  const size_t count = subset != nullptr ? subset->size() : index.size();
  const auto candidate = CandidateOf(index, subset);
  std::vector<double> mean_distance(count, 0.0);
  progress.BeginStage("statistical outlier filter", count);
  ForEachInChunks(count, progress, [&](size_t c) {
    thread_local std::vector<int> neighbors;
    thread_local std::vector<float> squared;
    // k + 1: the point itself comes first.
    index.Nearest(index.points()[candidate(c)], k + 1, &neighbors, &squared);
    double sum = 0.0;
    int used = 0;
    for (size_t j = 0; j < neighbors.size(); ++j) {
      if (static_cast<size_t>(neighbors[j]) == candidate(c)) continue;
      sum += std::sqrt(static_cast<double>(squared[j]));
      if (++used == k) break;
    }
    mean_distance[c] = used > 0 ? sum / used : 0.0;
  });
  progress.EndStage();
  if (count == 0) return {};
  const double mean =
      std::accumulate(mean_distance.begin(), mean_distance.end(), 0.0) / static_cast<double>(count);
  double variance = 0.0;
  for (const double d : mean_distance) variance += (d - mean) * (d - mean);
  variance /= std::max<double>(1.0, static_cast<double>(count) - 1.0);
  const double threshold = mean + n_sigma * std::sqrt(variance);
  Indices kept;
  for (size_t c = 0; c < count; ++c) {
    if (mean_distance[c] <= threshold) kept.push_back(candidate(c));
  }
  std::sort(kept.begin(), kept.end());
  return kept;
}

Indices RadiusOutlierFilter(const SpatialIndex& index, double radius, int min_neighbors,
                            const Indices* subset, const Progress& progress) {
  PZ_CHECK(radius > 0.0) << "radius filter needs a positive radius";
  PZ_CHECK(min_neighbors >= 0 && min_neighbors <= 1000000)
      << "radius filter needs 0 to 10^6 neighbours, got " << min_neighbors;
  const size_t count = subset != nullptr ? subset->size() : index.size();
  const auto candidate = CandidateOf(index, subset);
  std::vector<char> keep(count, 0);
  progress.BeginStage("radius outlier filter", count);
  ForEachInChunks(count, progress, [&](size_t c) {
    thread_local std::vector<int> neighbors;
    const size_t found = index.Radius(index.points()[candidate(c)], radius, &neighbors);
    keep[c] = found >= static_cast<size_t>(min_neighbors) + 1;  // Itself included.
  });
  progress.EndStage();
  Indices kept;
  for (size_t c = 0; c < count; ++c) {
    if (keep[c]) kept.push_back(candidate(c));
  }
  std::sort(kept.begin(), kept.end());
  return kept;
}

Indices VoxelFilter(const std::vector<Eigen::Vector3d>& points, double size,
                    const Indices* subset) {
  PZ_CHECK(size > 0.0) << "voxel size must be positive";
  const Indices candidates = AllOrSubset(points.size(), subset);
  if (candidates.empty()) return {};
  CheckCellSize(points, candidates, size, "voxel size");
  // The grid starts at the bounding box's corner (as PCL's VoxelGrid does).
  Eigen::Vector3d origin = points[candidates[0]];
  for (const size_t i : candidates) origin = origin.cwiseMin(points[i]);
  struct Voxel {
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    size_t count = 0;
    size_t best = 0;
    double best_distance = 0.0;
  };
  std::unordered_map<VoxelKey, Voxel, VoxelHash> voxels;
  for (const size_t i : candidates) {
    Voxel& voxel = voxels[KeyOf(points[i], origin, size)];
    voxel.sum += points[i];
    ++voxel.count;
  }
  for (auto& [key, voxel] : voxels) voxel.best_distance = std::numeric_limits<double>::infinity();
  for (const size_t i : candidates) {
    Voxel& voxel = voxels[KeyOf(points[i], origin, size)];
    const double d = (points[i] - voxel.sum / static_cast<double>(voxel.count)).squaredNorm();
    if (d < voxel.best_distance) {
      voxel.best_distance = d;
      voxel.best = i;
    }
  }
  Indices kept;
  kept.reserve(voxels.size());
  for (const auto& [key, voxel] : voxels) kept.push_back(voxel.best);
  std::sort(kept.begin(), kept.end());
  return kept;
}

Indices SpacingFilter(const std::vector<Eigen::Vector3d>& points, double spacing) {
  PZ_CHECK(spacing > 0.0) << "core point spacing must be positive";
  if (points.empty()) return {};
  CheckCellSize(points, AllOrSubset(points.size(), nullptr), spacing, "spacing");
  const Eigen::Vector3d origin = points[0];
  std::unordered_map<VoxelKey, std::vector<size_t>, VoxelHash> grid;
  Indices kept;
  const double squared = spacing * spacing;
  for (size_t i = 0; i < points.size(); ++i) {
    const VoxelKey key = KeyOf(points[i], origin, spacing);
    bool free = true;
    for (int64_t dx = -1; dx <= 1 && free; ++dx) {
      for (int64_t dy = -1; dy <= 1 && free; ++dy) {
        for (int64_t dz = -1; dz <= 1 && free; ++dz) {
          const auto cell = grid.find({key.x + dx, key.y + dy, key.z + dz});
          if (cell == grid.end()) continue;
          for (const size_t j : cell->second) {
            if ((points[j] - points[i]).squaredNorm() < squared) {
              free = false;
              break;
            }
          }
        }
      }
    }
    if (!free) continue;
    grid[key].push_back(i);
    kept.push_back(i);
  }
  return kept;
}

Indices CropBoxFilter(const std::vector<Eigen::Vector3d>& points, const Eigen::Vector3d& min,
                      const Eigen::Vector3d& max, const Indices* subset) {
  PZ_CHECK((min.array() <= max.array()).all()) << "crop box minimum above its maximum";
  Indices kept;
  for (const size_t i : AllOrSubset(points.size(), subset)) {
    if ((points[i].array() >= min.array()).all() && (points[i].array() <= max.array()).all()) {
      kept.push_back(i);
    }
  }
  return kept;
}

Indices CropPolygonFilter(const std::vector<Eigen::Vector3d>& points,
                          const std::vector<Eigen::Vector2d>& polygon, const Indices* subset) {
  PZ_CHECK_GE(polygon.size(), 3u) << "a crop polygon needs at least 3 vertices";
  Indices kept;
  for (const size_t i : AllOrSubset(points.size(), subset)) {
    const double x = points[i].x(), y = points[i].y();
    bool inside = false;
    for (size_t a = 0, b = polygon.size() - 1; a < polygon.size(); b = a++) {
      const Eigen::Vector2d& p = polygon[a];
      const Eigen::Vector2d& q = polygon[b];
      if ((p.y() > y) != (q.y() > y) &&
          x < (q.x() - p.x()) * (y - p.y()) / (q.y() - p.y()) + p.x()) {
        inside = !inside;
      }
    }
    if (inside) kept.push_back(i);
  }
  return kept;
}

PointCloud SelectPoints(const PointCloud& cloud, const Indices& indices) {
  PointCloud out;
  out.points.reserve(indices.size());
  for (const size_t i : indices) {
    PZ_CHECK_LT(i, cloud.size());
    out.points.push_back(cloud.points[i]);
  }
  if (cloud.HasNormals()) {
    for (const size_t i : indices) out.normals.push_back(cloud.normals[i]);
  }
  if (cloud.HasColors()) {
    for (const size_t i : indices) out.colors.push_back(cloud.colors[i]);
  }
  if (!cloud.colors16.empty()) {
    for (const size_t i : indices) out.colors16.push_back(cloud.colors16[i]);
  }
  for (const ScalarField& field : cloud.fields) {
    ScalarField& copy = out.fields.emplace_back();
    copy.name = field.name;
    copy.values.reserve(indices.size());
    for (const size_t i : indices) copy.values.push_back(field.values[i]);
  }
  return out;
}

namespace {

template <typename T>
void Compact(std::vector<T>* values, const Indices& sorted) {
  if (values->empty()) return;
  for (size_t j = 0; j < sorted.size(); ++j)
    (*values)[j] = (*values)[sorted[j]];  // sorted[j] >= j.
  values->resize(sorted.size());          // No shrink_to_fit: it would copy into a second buffer.
}

}  // namespace

void KeepOnly(PointCloud* cloud, const Indices& sorted) {
  for (size_t j = 0; j < sorted.size(); ++j) {
    PZ_CHECK_LT(sorted[j], cloud->size());
    PZ_CHECK(j == 0 || sorted[j - 1] < sorted[j]) << "KeepOnly needs increasing indices";
  }
  Compact(&cloud->points, sorted);
  Compact(&cloud->normals, sorted);
  Compact(&cloud->colors, sorted);
  Compact(&cloud->colors16, sorted);
  for (ScalarField& field : cloud->fields) Compact(&field.values, sorted);
}

CloudEdit::CloudEdit(size_t size) { history_.push_back(AllOrSubset(size, nullptr)); }

void CloudEdit::Apply(Indices kept) {
  std::sort(kept.begin(), kept.end());
  history_.resize(position_ + 1);
  history_.push_back(std::move(kept));
  ++position_;
}

void CloudEdit::Remove(const Indices& removed) {
  Indices sorted = removed;
  std::sort(sorted.begin(), sorted.end());
  Indices kept;
  std::set_difference(Kept().begin(), Kept().end(), sorted.begin(), sorted.end(),
                      std::back_inserter(kept));
  Apply(std::move(kept));
}

void CloudEdit::Undo() {
  if (CanUndo()) --position_;
}

void CloudEdit::Redo() {
  if (CanRedo()) ++position_;
}

}  // namespace piazza
