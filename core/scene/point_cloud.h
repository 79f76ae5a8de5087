#pragma once
// A point cloud with optional normals, colours and any number of named per-point scalar
// fields (e.g. "m3c2_distance", "reprojection_error"), as read from and written to PLY.

#include <Eigen/Core>

#include <array>
#include <cstdint>
#include <string>
#include <vector>

namespace piazza {

struct ScalarField {
  std::string name;
  std::vector<double> values;  // One per point; double so GPS times and counts stay exact.
};

struct PointCloud {
  std::vector<Eigen::Vector3d> points;
  std::vector<Eigen::Vector3f> normals;        // Empty or one per point (unit length).
  std::vector<std::array<uint8_t, 3>> colors;  // Empty or one per point (RGB).
  // The full 16-bit RGB a LAS file carried (empty otherwise), so that writing the points
  // back loses nothing; `colors` holds their top bytes. Writers that take it check that
  // it still has one entry per point.
  std::vector<std::array<uint16_t, 3>> colors16;
  std::vector<ScalarField> fields;  // Each with one value per point.

  size_t size() const { return points.size(); }
  bool empty() const { return points.empty(); }
  bool HasNormals() const { return !normals.empty(); }
  bool HasColors() const { return !colors.empty(); }

  // nullptr when absent.
  const ScalarField* FindField(const std::string& name) const;
  // Adds a field filled with `fill`, or returns the existing one with that name.
  ScalarField& AddField(const std::string& name, double fill = 0.0);

  // Throws CheckError if normals, colours or fields do not have one entry per point.
  void CheckConsistent() const;
};

}  // namespace piazza
