#pragma once
// M3C2 (Multiscale Model to Model Cloud Comparison, Lague, Brodu and Leroux 2013): signed
// distances between two clouds along local normals, measured in a cylinder around each core
// point, with a level of detection (LoD95) from the local roughness and point counts.
//
// Conventions follow CloudCompare's M3C2 plugin so results can be checked there:
// - sizes here are RADII and a HALF-length (CloudCompare's dialog speaks diameters: normal
//   scale D -> normal radius D/2, projection scale d -> cylinder radius d/2; its "max depth"
//   is the half-length), the command line accepts either spelling explicitly;
// - distance = mean (or median) of cloud 2's points along the normal minus cloud 1's, so a
//   positive distance means cloud 2 lies on the side the normal points to;
// - spread: population standard deviation (mean mode) or interquartile range (median
//   mode); LoD95 = 1.96 * (sqrt(s1^2 / n1 + s2^2 / n2) + registration error), computed
//   when both cylinders hold at least `min_points_for_stats` points; significant when
//   |distance| > LoD95;
// - progressive search (CloudCompare's default): the cylinder grows from one radius by one
//   radius at a time up to the half-length, stopping once both clouds hold enough points and
//   |mean| + 2 std fits in the current length;
// - multi-scale normals: per core point the scale where the cloud is most planar (Brodu's
//   criterion, as CloudCompare's plugin computes it);
// - NaN distance where a cylinder is empty in either cloud or a normal cannot be estimated
//   (fewer than 3 points within the normal radius).
// Field names: "M3C2 distance", "distance uncertainty", "significant change",
// "Npoints_cloud1", "Npoints_cloud2", "STD_cloud1"/"STD_cloud2" (median mode: "IQR_...").

#include <Eigen/Core>

#include <filesystem>
#include <string>
#include <vector>

#include "core/scene/point_cloud.h"
#include "core/util/progress.h"

namespace piazza {

enum class NormalOrientation {
  kPlusX,
  kMinusX,
  kPlusY,
  kMinusY,
  kPlusZ,
  kMinusZ,
  kTowardsOrigin,   // Towards `origin`.
  kAwayFromOrigin,  // Away from `origin`.
  kTowardsSensors,  // Towards the nearest of `sensors` (e.g. Piazza's camera centres).
};

// "+x", "-x", ..., "-z", "origin", "away", "sensors"; throws CheckError for anything else.
NormalOrientation ParseNormalOrientation(const std::string& text);

struct M3c2Options {
  // One radius: normals at that scale. Several: multi-scale, the most planar per core point.
  std::vector<double> normal_radii;
  double cylinder_radius = 0.0;
  double cylinder_half_length = 0.0;
  bool progressive = true;
  // Normals from the core points' own neighbourhood instead of cloud 1's (CloudCompare's
  // "use core points for normal calculation").
  bool normals_from_core = false;
  NormalOrientation orientation = NormalOrientation::kPlusZ;
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  std::vector<Eigen::Vector3d> sensors;
  bool median = false;
  double registration_error = 0.0;
  int min_points_for_stats = 5;

  void Check() const;  // Throws CheckError naming the bad value.
};

// Returns the core points with the fields above and their normals (cloud.normals; NaN
// where none). `cloud1` is the reference epoch, `cloud2` the compared one. Multi-threaded
// over core points; progress per core point; cancellable.
PointCloud ComputeM3c2(const PointCloud& cloud1, const PointCloud& cloud2,
                       const std::vector<Eigen::Vector3d>& core_points, const M3c2Options& options,
                       const Progress& progress = Progress());

// The field `name` ("M3C2 distance") of a result, also when read back from a PLY that
// spells it CloudCompare's way ("M3C2_distance"); nullptr when absent.
const ScalarField* FindM3c2Field(const PointCloud& result, const std::string& name);

struct M3c2Summary {
  size_t core_points = 0;
  size_t valid = 0;     // Finite distance.
  size_t with_lod = 0;  // Finite uncertainty.
  size_t significant = 0;
  double mean = 0.0, std = 0.0, median = 0.0, min = 0.0, max = 0.0;
  double mean_lod = 0.0;
  std::vector<double> histogram_edges;  // bins + 1 edges over [min, max].
  std::vector<size_t> histogram;
};

// Throws CheckError when `result` has no M3C2 distance (the other fields may be absent).
M3c2Summary SummarizeM3c2(const PointCloud& result, int bins = 20);
std::string FormatM3c2Summary(const M3c2Summary& summary);

// One row per core point in core order: x,y,z, the fields above, NormalX,NormalY,NormalZ
// ("nan" for missing values), as CloudCompare's ASCII export names them.
void WriteM3c2Csv(const std::filesystem::path& path, const PointCloud& result);

}  // namespace piazza
