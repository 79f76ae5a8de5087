#pragma once
// A surface from the dense cloud: screened Poisson reconstruction (Kazhdan & Hoppe, PCL's
// implementation) from the points and their normals, trimmed where the cloud does not
// support it (Poisson closes every hole with a smooth surface that nobody saw), coloured
// from the nearest points.

#include <Eigen/Core>
#include <array>
#include <filesystem>
#include <vector>

#include "core/scene/point_cloud.h"
#include "core/util/progress.h"

namespace piazza::dense {

struct MeshOptions {
  int depth = 10;  // Octree depth of the Poisson solve: 2^depth cells across the cloud.
  // Trim: a vertex stays when at least this many cloud points lie within two median point
  // spacings of it (the cloud's sample density there); faces lose a vertex -> dropped.
  int trim_min_points = 3;
  bool Check() const { return depth >= 4 && depth <= 14 && trim_min_points >= 0; }
};

struct Mesh {
  std::vector<Eigen::Vector3d> vertices;
  std::vector<std::array<uint8_t, 3>> colors;  // One per vertex (RGB), or empty.
  std::vector<std::array<int, 3>> faces;       // Counter-clockwise seen from outside.
};

struct MeshSummary {
  size_t poisson_vertices = 0;  // Before trimming.
  size_t poisson_faces = 0;
  double point_spacing = 0.0;  // Median nearest-neighbour distance of the cloud.
};

// Throws CheckError for a cloud without normals or with fewer than 100 points, and when
// Poisson returns no surface. Progress is reported by stage; cancellation between stages.
Mesh PoissonMesh(const PointCloud& cloud, const MeshOptions& options,
                 MeshSummary* summary = nullptr, const Progress& progress = {});

// Binary little-endian PLY: double vertices, uchar colours, int face lists. Atomic.
void WriteMeshPly(const std::filesystem::path& path, const Mesh& mesh);

}  // namespace piazza::dense
