#include "core/dense/mesh.h"

#include <pcl/point_types.h>
#include <pcl/surface/poisson.h>

#include <algorithm>
#include <cstring>
#include <string>

#include "core/compare/spatial_index.h"
#include "core/util/check.h"
#include "core/util/file.h"

namespace piazza::dense {

Mesh PoissonMesh(const PointCloud& cloud, const MeshOptions& options, MeshSummary* summary,
                 const Progress& progress) {
  PZ_CHECK(options.Check());
  cloud.CheckConsistent();
  if (!cloud.HasNormals()) throw CheckError("meshing needs a cloud with normals");
  if (cloud.size() < 100) {
    throw CheckError("meshing needs at least 100 points; the cloud has " +
                     std::to_string(cloud.size()));
  }
  // Poisson works in float: centre the cloud first so georeferenced coordinates keep
  // their precision.
  Eigen::Vector3d center = Eigen::Vector3d::Zero();
  for (const Eigen::Vector3d& p : cloud.points) center += p;
  center /= static_cast<double>(cloud.size());
  pcl::PointCloud<pcl::PointNormal>::Ptr input(new pcl::PointCloud<pcl::PointNormal>);
  input->reserve(cloud.size());
  for (size_t i = 0; i < cloud.size(); ++i) {
    pcl::PointNormal p;
    const Eigen::Vector3f local = (cloud.points[i] - center).cast<float>();
    p.x = local.x();
    p.y = local.y();
    p.z = local.z();
    p.normal_x = cloud.normals[i].x();
    p.normal_y = cloud.normals[i].y();
    p.normal_z = cloud.normals[i].z();
    input->push_back(p);
  }
  progress.BeginStage("poisson surface", 0);
  pcl::Poisson<pcl::PointNormal> poisson;
  poisson.setDepth(options.depth);
  poisson.setInputCloud(input);
  pcl::PointCloud<pcl::PointNormal> vertices;
  std::vector<pcl::Vertices> polygons;
  poisson.reconstruct(vertices, polygons);
  progress.EndStage();
  progress.ThrowIfCancelled();
  if (vertices.empty() || polygons.empty()) throw CheckError("Poisson returned no surface");

  progress.BeginStage("trimming", vertices.size());
  SpatialIndex index(cloud.points, center);
  // The median spacing from a spread sample of points.
  std::vector<double> spacings;
  std::vector<int> found;
  std::vector<float> squared;
  const size_t stride = std::max<size_t>(1, cloud.size() / 2000);
  for (size_t i = 0; i < cloud.size(); i += stride) {
    if (index.Nearest(cloud.points[i], 2, &found, &squared) == 2) {
      spacings.push_back(std::sqrt(static_cast<double>(squared[1])));
    }
  }
  std::nth_element(spacings.begin(), spacings.begin() + static_cast<long>(spacings.size() / 2),
                   spacings.end());
  const double spacing = spacings.empty() ? 0.0 : spacings[spacings.size() / 2];
  Mesh mesh;
  std::vector<int> remap(vertices.size(), -1);
  for (size_t v = 0; v < vertices.size(); ++v) {
    const Eigen::Vector3d world =
        Eigen::Vector3d(vertices[v].x, vertices[v].y, vertices[v].z) + center;
    if (options.trim_min_points > 0 &&
        static_cast<int>(index.Radius(world, 2.0 * spacing, &found)) < options.trim_min_points) {
      continue;
    }
    remap[v] = static_cast<int>(mesh.vertices.size());
    mesh.vertices.push_back(world);
    if (cloud.HasColors()) {
      index.Nearest(world, 1, &found, &squared);
      mesh.colors.push_back(found.empty() ? std::array<uint8_t, 3>{128, 128, 128}
                                          : cloud.colors[found[0]]);
    }
    if (v % 4096 == 0) progress.Advance(std::min<size_t>(4096, vertices.size() - v));
  }
  for (const pcl::Vertices& polygon : polygons) {
    if (polygon.vertices.size() != 3) continue;
    const int a = remap[polygon.vertices[0]], b = remap[polygon.vertices[1]],
              c = remap[polygon.vertices[2]];
    if (a >= 0 && b >= 0 && c >= 0) mesh.faces.push_back({a, b, c});
  }
  progress.EndStage();
  if (summary != nullptr) {
    summary->poisson_vertices = vertices.size();
    summary->poisson_faces = polygons.size();
    summary->point_spacing = spacing;
  }
  return mesh;
}

void WriteMeshPly(const std::filesystem::path& path, const Mesh& mesh) {
  PZ_CHECK(mesh.colors.empty() || mesh.colors.size() == mesh.vertices.size());
  std::string out = "ply\nformat binary_little_endian 1.0\ncomment written by Piazza\n";
  out += "element vertex " + std::to_string(mesh.vertices.size()) + "\n";
  out += "property double x\nproperty double y\nproperty double z\n";
  if (!mesh.colors.empty())
    out += "property uchar red\nproperty uchar green\nproperty uchar blue\n";
  out += "element face " + std::to_string(mesh.faces.size()) + "\n";
  out += "property list uchar int vertex_indices\nend_header\n";
  auto append = [&out](const void* data, size_t size) {
    out.append(static_cast<const char*>(data), size);
  };
  for (size_t v = 0; v < mesh.vertices.size(); ++v) {
    append(mesh.vertices[v].data(), 3 * sizeof(double));
    if (!mesh.colors.empty()) append(mesh.colors[v].data(), 3);
  }
  for (const std::array<int, 3>& face : mesh.faces) {
    const uint8_t count = 3;
    append(&count, 1);
    append(face.data(), 3 * sizeof(int));
  }
  WriteFileAtomic(path, out);
}

}  // namespace piazza::dense
