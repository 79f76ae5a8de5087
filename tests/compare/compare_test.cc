// core/compare: M3C2 against analytic answers and a brute-force cylinder, ICP with scale
// against a known similarity, LAS and text IO round trips, cleanup filters and bad input.

#include <gtest/gtest.h>
#include <unistd.h>

#include <Eigen/Geometry>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <numeric>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "core/compare/alignment.h"
#include "core/compare/cleanup.h"
#include "core/compare/cloud_io.h"
#include "core/compare/las_io.h"
#include "core/compare/m3c2.h"
#include "core/compare/spatial_index.h"
#include "core/util/check.h"
#include "core/util/file.h"

namespace piazza {
namespace {

namespace fs = std::filesystem;

fs::path TempPath(const std::string& name) {
  const fs::path dir =
      fs::temp_directory_path() / ("piazza_compare_test_" + std::to_string(getpid()));
  fs::create_directories(dir);
  return dir / name;
}

// A square grid of `step` in x, y over [-half, half]^2 at height z, with Gaussian noise in z.
PointCloud NoisyPlane(double half, double step, double z, double sigma, uint32_t seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> noise(0.0, sigma);
  std::uniform_real_distribution<double> jitter(-0.25 * step, 0.25 * step);
  PointCloud cloud;
  for (double x = -half; x <= half + 1e-9; x += step) {
    for (double y = -half; y <= half + 1e-9; y += step) {
      cloud.points.emplace_back(x + jitter(rng), y + jitter(rng), z + noise(rng));
    }
  }
  return cloud;
}

// Random points on a sphere of `radius` around `centre`, with radial noise.
PointCloud NoisySphere(const Eigen::Vector3d& centre, double radius, size_t count, double sigma,
                       uint32_t seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> normal(0.0, 1.0);
  PointCloud cloud;
  for (size_t i = 0; i < count; ++i) {
    const Eigen::Vector3d direction =
        Eigen::Vector3d(normal(rng), normal(rng), normal(rng)).normalized();
    cloud.points.push_back(centre + (radius + sigma * normal(rng)) * direction);
  }
  return cloud;
}

const std::vector<double>& Field(const PointCloud& cloud, const std::string& name) {
  const ScalarField* field = cloud.FindField(name);
  EXPECT_NE(field, nullptr) << name;
  static const std::vector<double> kEmpty;
  return field != nullptr ? field->values : kEmpty;
}

M3c2Options PlaneOptions() {
  M3c2Options options;
  options.normal_radii = {0.5};
  options.cylinder_radius = 0.25;
  options.cylinder_half_length = 1.0;
  options.orientation = NormalOrientation::kPlusZ;
  return options;
}

TEST(M3c2Test, TwoNoisyPlanesATenthApartGiveATenthWithTheSampleLevelOfDetection) {
  const PointCloud cloud1 = NoisyPlane(5.0, 0.05, 0.0, 0.01, 1);
  const PointCloud cloud2 = NoisyPlane(5.0, 0.05, 0.1, 0.01, 2);
  std::vector<Eigen::Vector3d> core;
  for (double x = -4.0; x <= 4.0; x += 0.5) {
    for (double y = -4.0; y <= 4.0; y += 0.5) core.emplace_back(x, y, 0.0);
  }
  const M3c2Options options = PlaneOptions();
  const PointCloud result = ComputeM3c2(cloud1, cloud2, core, options);
  ASSERT_EQ(result.size(), core.size());
  const auto& distance = Field(result, "M3C2 distance");
  const auto& lod = Field(result, "distance uncertainty");
  const auto& n1 = Field(result, "Npoints_cloud1");
  const auto& n2 = Field(result, "Npoints_cloud2");
  const auto& s1 = Field(result, "STD_cloud1");
  const auto& s2 = Field(result, "STD_cloud2");
  const auto& significant = Field(result, "significant change");
  double sum = 0.0;
  for (size_t i = 0; i < core.size(); ++i) {
    ASSERT_TRUE(std::isfinite(distance[i])) << i;
    sum += distance[i];
    EXPECT_NEAR(distance[i], 0.1, 0.01) << i;  // A cylinder of ~80 points, sigma 0.01 each.
    EXPECT_GT(result.normals[i].z(), 0.99f);   // Oriented +Z.
    EXPECT_EQ(significant[i], 1.0);
    // The level of detection is the formula applied to the reported samples.
    const double expected = 1.96 * std::sqrt(s1[i] * s1[i] / n1[i] + s2[i] * s2[i] / n2[i]);
    EXPECT_NEAR(lod[i], expected, 1e-12) << i;
    EXPECT_NEAR(s1[i], 0.01, 0.004) << i;
  }
  EXPECT_NEAR(sum / static_cast<double>(core.size()), 0.100, 0.002);

  // One core point checked against a brute-force cylinder with the known normal (+Z).
  const size_t probe = core.size() / 2;
  const Eigen::Vector3d p = core[probe];
  std::vector<double> a1, a2;
  for (const auto& [cloud, along] : {std::pair{&cloud1, &a1}, std::pair{&cloud2, &a2}}) {
    for (const Eigen::Vector3d& q : cloud->points) {
      const Eigen::Vector3d d = q - p;
      if (d.head<2>().norm() <= options.cylinder_radius && std::abs(d.z()) <= 1.0) {
        along->push_back(d.z());
      }
    }
  }
  EXPECT_NEAR(n1[probe], static_cast<double>(a1.size()), 2.0);  // The normal is not exactly +Z.
  EXPECT_NEAR(n2[probe], static_cast<double>(a2.size()), 2.0);
  const auto mean = [](const std::vector<double>& v) {
    return std::accumulate(v.begin(), v.end(), 0.0) / static_cast<double>(v.size());
  };
  EXPECT_NEAR(distance[probe], mean(a2) - mean(a1), 1e-3);
}

TEST(M3c2Test, MedianModeUsesTheInterquartileRange) {
  // Points exactly on two planes but with known along-normal values: cloud 2 at heights
  // 1, 2, ..., 9 in a tiny cluster, cloud 1 a flat plane at 0.
  PointCloud cloud1 = NoisyPlane(2.0, 0.1, 0.0, 0.0, 3);
  PointCloud cloud2;
  for (int k = 1; k <= 9; ++k) cloud2.points.emplace_back(0.01 * k, 0.0, 0.1 * k);
  M3c2Options options;
  options.normal_radii = {0.5};
  options.cylinder_radius = 0.2;
  options.cylinder_half_length = 2.0;
  options.median = true;
  options.progressive = false;
  const PointCloud result = ComputeM3c2(cloud1, cloud2, {Eigen::Vector3d::Zero()}, options);
  EXPECT_NEAR(Field(result, "M3C2 distance")[0], 0.5, 1e-9);  // Median of 0.1..0.9.
  // CloudCompare's quartiles of 9 values: medians of the first 5 and of the 5 from index 4.
  EXPECT_NEAR(Field(result, "IQR_cloud2")[0], 0.7 - 0.3, 1e-9);
  EXPECT_EQ(Field(result, "IQR_cloud1")[0], 0.0);
  EXPECT_EQ(Field(result, "Npoints_cloud2")[0], 9.0);
}

TEST(M3c2Test, ASphereAgainstALargerSphereGivesTheRadiusDifference) {
  const Eigen::Vector3d centre(3.0, -2.0, 1.0);
  const PointCloud inner = NoisySphere(centre, 2.0, 60000, 0.002, 4);
  const PointCloud outer = NoisySphere(centre, 2.05, 60000, 0.002, 5);
  std::vector<Eigen::Vector3d> core;
  for (size_t i = 0; i < inner.size(); i += 200) core.push_back(inner.points[i]);
  M3c2Options options;
  options.normal_radii = {0.3};
  options.cylinder_radius = 0.1;
  options.cylinder_half_length = 0.3;
  options.orientation = NormalOrientation::kAwayFromOrigin;
  options.origin = centre;
  const PointCloud result = ComputeM3c2(inner, outer, core, options);
  const auto& distance = Field(result, "M3C2 distance");
  double worst = 0.0;
  for (size_t i = 0; i < core.size(); ++i) {
    ASSERT_TRUE(std::isfinite(distance[i])) << i;
    worst = std::max(worst, std::abs(distance[i] - 0.05));
    const Eigen::Vector3d radial = (core[i] - centre).normalized();
    EXPECT_GT(result.normals[i].cast<double>().dot(radial), 0.99) << i;
  }
  // Curvature over a cylinder of radius 0.1 on a sphere of 2 biases the means by < 1 mm.
  EXPECT_LT(worst, 0.004);
}

TEST(M3c2Test, EmptyCylindersAndMissingNormalsGiveNaN) {
  const PointCloud cloud1 = NoisyPlane(2.0, 0.1, 0.0, 0.001, 6);
  PointCloud cloud2 = NoisyPlane(2.0, 0.1, 0.2, 0.001, 7);
  // Cloud 2 only covers x < 0.
  cloud2 = SelectPoints(cloud2, CropBoxFilter(cloud2.points, {-10, -10, -10}, {0, 10, 10}));
  const std::vector<Eigen::Vector3d> core = {
      {-1.0, 0.0, 0.0},   // Both clouds: a distance.
      {1.0, 0.0, 0.0},    // Cloud 2 missing: NaN distance, cloud 1 counted.
      {50.0, 50.0, 0.0},  // Outside both: no normal, NaN everything.
  };
  M3c2Options options = PlaneOptions();
  const PointCloud result = ComputeM3c2(cloud1, cloud2, core, options);
  const auto& distance = Field(result, "M3C2 distance");
  EXPECT_NEAR(distance[0], 0.2, 0.002);
  EXPECT_TRUE(std::isnan(distance[1]));
  EXPECT_GT(Field(result, "Npoints_cloud1")[1], 10.0);
  EXPECT_EQ(Field(result, "Npoints_cloud2")[1], 0.0);
  EXPECT_TRUE(std::isnan(Field(result, "distance uncertainty")[1]));
  EXPECT_EQ(Field(result, "significant change")[1], 0.0);
  EXPECT_TRUE(std::isnan(distance[2]));
  EXPECT_TRUE(std::isnan(result.normals[2].x()));
  EXPECT_EQ(Field(result, "Npoints_cloud1")[2], 0.0);
  const M3c2Summary summary = SummarizeM3c2(result);
  EXPECT_EQ(summary.valid, 1u);
  EXPECT_EQ(summary.core_points, 3u);
}

TEST(M3c2Test, ProgressiveSearchStopsAtTheNearestSurface) {
  const PointCloud cloud1 = NoisyPlane(2.0, 0.05, 0.0, 0.005, 8);
  PointCloud cloud2 = NoisyPlane(2.0, 0.05, 1.0, 0.005, 9);
  const PointCloud behind = NoisyPlane(2.0, 0.05, 3.0, 0.005, 10);  // A second surface.
  cloud2.points.insert(cloud2.points.end(), behind.points.begin(), behind.points.end());
  M3c2Options options = PlaneOptions();
  options.cylinder_half_length = 4.0;
  const std::vector<Eigen::Vector3d> core = {Eigen::Vector3d::Zero()};
  options.progressive = true;
  EXPECT_NEAR(Field(ComputeM3c2(cloud1, cloud2, core, options), "M3C2 distance")[0], 1.0, 0.005);
  options.progressive = false;  // The whole cylinder averages both surfaces.
  EXPECT_NEAR(Field(ComputeM3c2(cloud1, cloud2, core, options), "M3C2 distance")[0], 2.0, 0.05);
}

TEST(M3c2Test, MultiScaleNormalsPickThePlanarScale) {
  // A plane tilted 30 deg with a narrow ridge: at the small scale the ridge's flank is
  // picked up, at the large scale the plane; the plane is the most planar everywhere away
  // from the ridge.
  PointCloud cloud = NoisyPlane(3.0, 0.05, 0.0, 0.002, 11);
  const Eigen::AngleAxisd tilt(30.0 * M_PI / 180.0, Eigen::Vector3d::UnitX());
  for (Eigen::Vector3d& p : cloud.points) p = tilt * p;
  M3c2Options options;
  options.normal_radii = {0.15, 0.5, 1.0};
  options.cylinder_radius = 0.2;
  options.cylinder_half_length = 0.5;
  const PointCloud result =
      ComputeM3c2(cloud, cloud, {tilt * Eigen::Vector3d(0.5, 0.5, 0)}, options);
  const Eigen::Vector3d expected = tilt * Eigen::Vector3d::UnitZ();
  EXPECT_GT(std::abs(result.normals[0].cast<double>().dot(expected)), 0.999);
  EXPECT_NEAR(Field(result, "M3C2 distance")[0], 0.0, 1e-9);  // A cloud against itself.
}

TEST(M3c2Test, GeoreferencedCoordinatesGiveTheSameDistances) {
  // UTM-sized coordinates (10^5 - 10^6 m): in float they would be quantised to 6 cm; the
  // global shift keeps the millimetres.
  PointCloud cloud1 = NoisyPlane(3.0, 0.05, 0.0, 0.003, 23);
  PointCloud cloud2 = NoisyPlane(3.0, 0.05, 0.02, 0.003, 24);
  std::vector<Eigen::Vector3d> core = {{0, 0, 0}, {1, -1, 0}, {-2, 1.5, 0}};
  const M3c2Options options = PlaneOptions();
  const PointCloud local = ComputeM3c2(cloud1, cloud2, core, options);
  const Eigen::Vector3d utm(512345.0, 5412345.0, 312.0);
  for (PointCloud* cloud : {&cloud1, &cloud2}) {
    for (Eigen::Vector3d& p : cloud->points) p += utm;
  }
  for (Eigen::Vector3d& p : core) p += utm;
  EXPECT_NE(GlobalShiftFor(cloud1), Eigen::Vector3d::Zero());
  const PointCloud shifted = ComputeM3c2(cloud1, cloud2, core, options);
  for (size_t i = 0; i < core.size(); ++i) {
    EXPECT_NEAR(Field(shifted, "M3C2 distance")[i], Field(local, "M3C2 distance")[i], 1e-6);
    EXPECT_EQ(Field(shifted, "Npoints_cloud2")[i], Field(local, "Npoints_cloud2")[i]);
    EXPECT_EQ(shifted.points[i], core[i]);  // Written back in the coordinates given.
  }
}

TEST(M3c2Test, NormalsPointTowardsTheSensorsOrAnOrigin) {
  // A vertical wall (x = 0) seen from cameras at x = -5: normals towards the sensors point
  // to -x, and a wall 5 cm closer to the cameras (x = -0.05) is a positive distance.
  PointCloud wall1, wall2;
  for (double y = -2.0; y <= 2.0; y += 0.05) {
    for (double z = 0.0; z <= 3.0; z += 0.05) {
      wall1.points.emplace_back(0.0005 * std::sin(9 * y + 5 * z), y, z);
      wall2.points.emplace_back(-0.05 + 0.0005 * std::sin(9 * y + 5 * z), y + 0.01, z);
    }
  }
  M3c2Options options = PlaneOptions();
  options.orientation = NormalOrientation::kTowardsSensors;
  options.sensors = {{-5.0, -3.0, 1.5}, {-5.0, 3.0, 1.5}, {-6.0, 0.0, 1.0}};
  const std::vector<Eigen::Vector3d> core = {{0, 0, 1.5}, {0, 1, 0.5}, {0, -1.5, 2.5}};
  const PointCloud result = ComputeM3c2(wall1, wall2, core, options);
  for (size_t i = 0; i < core.size(); ++i) {
    EXPECT_LT(result.normals[i].x(), -0.99f) << i;
    EXPECT_NEAR(Field(result, "M3C2 distance")[i], 0.05, 0.002) << i;
  }
  options.orientation = NormalOrientation::kAwayFromOrigin;
  options.origin = Eigen::Vector3d(-5, 0, 1.5);  // Away from the cameras' side: +x.
  const PointCloud away = ComputeM3c2(wall1, wall2, core, options);
  for (size_t i = 0; i < core.size(); ++i) {
    EXPECT_GT(away.normals[i].x(), 0.99f) << i;
    EXPECT_NEAR(Field(away, "M3C2 distance")[i], -0.05, 0.002) << i;
  }
}

TEST(M3c2Test, BadOptionsAreRefused) {
  M3c2Options options = PlaneOptions();
  options.normal_radii.clear();
  EXPECT_THROW(options.Check(), CheckError);
  options = PlaneOptions();
  options.cylinder_radius = -1.0;
  EXPECT_THROW(options.Check(), CheckError);
  options = PlaneOptions();
  options.orientation = NormalOrientation::kTowardsSensors;  // No sensors given.
  EXPECT_THROW(options.Check(), CheckError);
  EXPECT_THROW(ParseNormalOrientation("up"), CheckError);
  EXPECT_EQ(ParseNormalOrientation("-y"), NormalOrientation::kMinusY);
}

TEST(M3c2Test, SharedPlanesDatasetShowsATenthDown) {
  const char* root = std::getenv("PIAZZA_DATASETS");
  const fs::path dir = fs::path(root != nullptr ? root : "") / "m3c2_planes";
  if (root == nullptr || !fs::exists(dir / "plane_horizontal_t1.xyz")) {
    GTEST_SKIP() << "shared dataset m3c2_planes not found (set PIAZZA_DATASETS)";
  }
  const PointCloud cloud1 = ReadCloud(dir / "plane_horizontal_t1.xyz");
  const PointCloud cloud2 = ReadCloud(dir / "plane_horizontal_t2.xyz");
  M3c2Options options;
  // A 1 m grid: normals and cylinders must each hold a few grid points.
  options.normal_radii = {2.0};
  options.cylinder_radius = 1.5;
  options.cylinder_half_length = 1.0;
  const PointCloud result = ComputeM3c2(cloud1, cloud2, cloud1.points, options);
  const M3c2Summary summary = SummarizeM3c2(result);
  EXPECT_EQ(summary.valid, cloud1.size());
  EXPECT_NEAR(summary.mean, -0.100, 0.003);
  EXPECT_NEAR(summary.median, -0.100, 0.003);
  EXPECT_LT(summary.max - summary.min, 0.02);
  EXPECT_GT(summary.significant, cloud1.size() * 9 / 10);
}

// A numeric cross-check with two peers on PDAL's public test data (PDAL/PDAL,
// test/data/autzen/: two epochs of a LAS 1.4 point format 7 survey written by PDAL, 103 core
// points, PDAL's filters.m3c2 result and a CloudCompare qM3C2 export of the same core points).
// The files are not in this repository: docs/benchmarks.md says how to extract them; point
// PIAZZA_M3C2_PEER_DIR at their folder. PDAL's test parameters: normal radius 1.390432,
// cylinder radius 2.890432, half-length 5.5, +z, one pass (CloudCompare: normal scale 2.78,
// projection scale 5.78, max depth 5.5, as diameters).
TEST(M3c2PeerTest, AgreesWithCloudCompareAndPdalOnPdalsAutzenData) {
  const char* root = std::getenv("PIAZZA_M3C2_PEER_DIR");
  const fs::path dir = root != nullptr ? fs::path(root) : fs::path();
  if (root == nullptr || !fs::exists(dir / "autzen-bmx-cc.txt")) {
    GTEST_SKIP() << "PDAL's autzen M3C2 test files not found (set PIAZZA_M3C2_PEER_DIR)";
  }
  const PointCloud cloud1 = ReadCloud(dir / "autzen-bmx-2010.las");
  const PointCloud cloud2 = ReadCloud(dir / "autzen-bmx-2023.las");
  const PointCloud core = ReadCloud(dir / "autzen-bmx-largersample.txt");
  const PointCloud cloudcompare = ReadCloud(dir / "autzen-bmx-cc.txt");
  const PointCloud pdal = ReadCloud(dir / "autzen-bmx-m3c2.txt");
  ASSERT_EQ(cloud1.size(), 829u);
  ASSERT_EQ(cloud2.size(), 687u);
  ASSERT_EQ(core.size(), cloudcompare.size());
  ASSERT_EQ(core.size(), pdal.size());
  M3c2Options options;
  options.normal_radii = {1.390432};
  options.cylinder_radius = 2.890432;
  options.cylinder_half_length = 5.5;
  options.progressive = false;
  const PointCloud result = ComputeM3c2(cloud1, cloud2, core.points, options);
  const auto& d = Field(result, "M3C2 distance");
  const auto& lod = Field(result, "distance uncertainty");
  const auto& significant = Field(result, "significant change");
  const auto& n1 = Field(result, "Npoints_cloud1");
  const auto& n2 = Field(result, "Npoints_cloud2");
  const auto& cc_d = Field(cloudcompare, "M3C2 distance");
  const auto& cc_lod = Field(cloudcompare, "distance uncertainty");
  const auto& cc_significant = Field(cloudcompare, "significant change");
  const auto& cc_n1 = Field(cloudcompare, "Npoints_cloud1");
  const auto& cc_n2 = Field(cloudcompare, "Npoints_cloud2");
  const auto& cc_nz = Field(cloudcompare, "NormalZ");
  const auto& pdal_d = Field(pdal, "m3c2_distance");
  const auto& pdal_n1 = Field(pdal, "m3c2_count1");
  const auto& pdal_n2 = Field(pdal, "m3c2_count2");
  size_t compared = 0, same_counts = 0, pdal_compared = 0;
  double worst = 0.0, worst_lod = 0.0, worst_pdal = 0.0;
  for (size_t i = 0; i < core.size(); ++i) {
    // CloudCompare writes 0 (and a zero normal) where it has no normal, and NaN for an empty
    // cylinder; Piazza gives NaN for both.
    const bool cc_none = !std::isfinite(cc_d[i]) || cc_nz[i] == 0.0;
    EXPECT_EQ(std::isfinite(d[i]), !cc_none) << "core point " << i;
    if (cc_none || !std::isfinite(d[i])) continue;
    ++compared;
    // Points on a cylinder's boundary (coordinates rounded to centimetres in the files)
    // may fall either side: compare the values where both counted the same points.
    if (n1[i] != cc_n1[i] || n2[i] != cc_n2[i]) continue;
    ++same_counts;
    worst = std::max(worst, std::abs(d[i] - cc_d[i]));
    worst_lod = std::max(worst_lod, std::abs(lod[i] - cc_lod[i]));
    EXPECT_EQ(significant[i], cc_significant[i]) << "core point " << i;
    // PDAL leaves one point out of cloud 1's cylinder where it is the core point itself.
    if (n1[i] == pdal_n1[i] && n2[i] == pdal_n2[i]) {
      ++pdal_compared;
      worst_pdal = std::max(worst_pdal, std::abs(d[i] - pdal_d[i]));
    }
  }
  // Measured: 91 compared, 87 with the same counts; worst 0.0024 (distance), 0.0016 (LoD)
  // against CloudCompare's 3-decimal export, 0.0005 against PDAL's.
  EXPECT_GE(compared, 85u);
  EXPECT_GE(same_counts, compared * 9 / 10);
  EXPECT_LT(worst, 0.005);
  EXPECT_LT(worst_lod, 0.005);
  EXPECT_GE(pdal_compared, same_counts * 8 / 10);
  EXPECT_LT(worst_pdal, 0.002);
}

// Splits a CSV line at commas.
std::vector<std::string> SplitCsv(const std::string& line) {
  std::vector<std::string> cells;
  size_t start = 0;
  while (start <= line.size()) {
    const size_t end = std::min(line.find(',', start), line.size());
    cells.push_back(line.substr(start, end - start));
    start = end + 1;
  }
  return cells;
}

TEST(CloudCompareInteropTest, CloudCompareReadsTheM3c2FieldsOfPiazzasPly) {
  const std::string cloudcompare = PIAZZA_CLOUDCOMPARE_EXECUTABLE;
  if (cloudcompare.empty() || cloudcompare.ends_with("NOTFOUND")) {
    GTEST_SKIP() << "CloudCompare is not installed";
  }
  const PointCloud cloud1 = NoisyPlane(2.0, 0.1, 0.0, 0.005, 21);
  const PointCloud cloud2 = NoisyPlane(2.0, 0.1, 0.05, 0.005, 22);
  std::vector<Eigen::Vector3d> core = {{0, 0, 0}, {1, 1, 0}, {-1, 0.5, 0}, {30, 30, 0}};
  M3c2Options options = PlaneOptions();
  const PointCloud result = ComputeM3c2(cloud1, cloud2, core, options);
  const fs::path dir = TempPath("cloudcompare");
  fs::remove_all(dir);
  fs::create_directories(dir);
  WriteCloud(dir / "m3c2.ply", result);
  const std::string command = "cd '" + dir.string() + "' && QT_QPA_PLATFORM=offscreen '" +
                              cloudcompare +
                              "' -SILENT -AUTO_SAVE OFF -O m3c2.ply -C_EXPORT_FMT ASC -PREC 12 "
                              "-SEP COMMA -ADD_HEADER -SAVE_CLOUDS > cloudcompare.log 2>&1";
  ASSERT_EQ(std::system(command.c_str()), 0) << ReadFileToString(dir / "cloudcompare.log");
  fs::path exported;
  for (const auto& entry : fs::directory_iterator(dir)) {
    if (entry.path().extension() == ".asc") exported = entry.path();
  }
  ASSERT_FALSE(exported.empty()) << ReadFileToString(dir / "cloudcompare.log");
  std::istringstream lines(ReadFileToString(exported));
  std::string line;
  ASSERT_TRUE(std::getline(lines, line));
  ASSERT_TRUE(line.starts_with("//"));
  const std::vector<std::string> header = SplitCsv(line.substr(2));
  // CloudCompare shows "scalar_M3C2_distance" as "M3C2 distance", as its plugin names it.
  const auto column = [&](const std::string& name) {
    const auto it = std::find(header.begin(), header.end(), name);
    EXPECT_NE(it, header.end()) << name << " not in " << line;
    return static_cast<size_t>(it - header.begin());
  };
  const size_t distance = column("M3C2 distance");
  const size_t uncertainty = column("distance uncertainty");
  const size_t count1 = column("Npoints cloud1");
  column("significant change");
  column("STD cloud2");
  const auto& ours = Field(result, "M3C2 distance");
  const auto& our_lod = Field(result, "distance uncertainty");
  const auto& our_count = Field(result, "Npoints_cloud1");
  for (size_t i = 0; i < core.size(); ++i) {
    ASSERT_TRUE(std::getline(lines, line)) << "row " << i;
    const std::vector<std::string> cells = SplitCsv(line);
    ASSERT_EQ(cells.size(), header.size());
    EXPECT_NEAR(std::stod(cells[0]), core[i].x(), 1e-6);
    const auto same = [](double a, double b) {
      return (std::isnan(a) && std::isnan(b)) || std::abs(a - b) <= 1e-6 * (1 + std::abs(b));
    };
    EXPECT_TRUE(same(std::stod(cells[distance]), ours[i])) << i << ": " << line;
    EXPECT_TRUE(same(std::stod(cells[uncertainty]), our_lod[i])) << i << ": " << line;
    EXPECT_EQ(std::stod(cells[count1]), our_count[i]) << i;
  }
  fs::remove_all(dir);
}

// A terrain with bumps of several sizes, so that no shift or rotation of it fits itself.
double Terrain(double x, double y) {
  return 0.8 * std::exp(-((x - 3) * (x - 3) + (y - 4) * (y - 4)) / 2.0) +
         0.5 * std::exp(-((x - 7) * (x - 7) + (y - 2) * (y - 2)) / 0.8) +
         0.3 * std::sin(0.9 * x) * std::cos(0.6 * y) + 0.05 * x +
         0.6 * std::exp(-((x - 10) * (x - 10) + (y - 7) * (y - 7)) / 1.5);
}

PointCloud TerrainPatch(double x0, double x1, double step, double sigma, uint32_t seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> noise(0.0, sigma);
  std::uniform_real_distribution<double> jitter(-0.4 * step, 0.4 * step);
  PointCloud cloud;
  for (double x = x0; x <= x1; x += step) {
    for (double y = 0.0; y <= 10.0; y += step) {
      const double px = x + jitter(rng), py = y + jitter(rng);
      cloud.points.emplace_back(px, py, Terrain(px, py) + noise(rng));
    }
  }
  return cloud;
}

struct SimilarityErrors {
  double scale = 0.0, rotation = 0.0, translation = 0.0;
};

SimilarityErrors Compare(const Sim3d& estimate, const Sim3d& truth, double extent) {
  SimilarityErrors e;
  e.scale = std::abs(estimate.scale / truth.scale - 1.0);
  e.rotation = estimate.rotation.angularDistance(truth.rotation);
  e.translation = (estimate.translation - truth.translation).norm() / (truth.scale * extent);
  return e;
}

TEST(AlignmentTest, IcpWithScaleRecoversAKnownSimilarityAtThirtyPercentOverlap) {
  const PointCloud reference = TerrainPatch(0.0, 10.0, 0.05, 0.002, 12);
  // The cloud covers x in [7, 17]: 30 % of each cloud overlaps the other.
  PointCloud cloud = TerrainPatch(7.0, 17.0, 0.07, 0.002, 13);
  const Sim3d truth(1.7,
                    Eigen::Quaterniond(Eigen::AngleAxisd(
                        20.0 * M_PI / 180.0, Eigen::Vector3d(0.3, -0.5, 1.0).normalized())),
                    Eigen::Vector3d(12.0, -4.0, 2.5));
  // The cloud lives in its own frame: x_cloud = truth^-1 * x_ref.
  TransformCloud(truth.Inverse(), &cloud);
  // Three picked pairs in the overlap, each off by ~5 cm (a user's click).
  std::mt19937 rng(14);
  std::normal_distribution<double> click(0.0, 0.05);
  std::vector<Eigen::Vector3d> picked_cloud, picked_reference;
  for (const Eigen::Vector2d& xy :
       {Eigen::Vector2d(7.5, 1.0), Eigen::Vector2d(9.5, 5.0), Eigen::Vector2d(8.0, 9.0)}) {
    const Eigen::Vector3d p(xy.x(), xy.y(), Terrain(xy.x(), xy.y()));
    picked_reference.push_back(p + Eigen::Vector3d(click(rng), click(rng), click(rng)));
    picked_cloud.push_back(truth.Inverse() * p);
  }
  const std::optional<Sim3d> coarse = AlignFromPairs(picked_cloud, picked_reference, true);
  ASSERT_TRUE(coarse.has_value());
  const SpatialIndex index(reference.points, GlobalShiftFor(reference));
  IcpOptions options;
  options.overlap = 0.3;
  const AlignmentResult result = AlignIcp(index, cloud, *coarse, options);
  ASSERT_TRUE(result.converged) << result.Summary();
  EXPECT_FALSE(result.scale_at_bound);
  const SimilarityErrors e = Compare(result.reference_from_cloud, truth, 10.0);
  EXPECT_LT(e.scale, 1e-3) << result.Summary();
  EXPECT_LT(e.rotation, 1e-3) << result.Summary();
  EXPECT_LT(e.translation, 1e-3) << result.Summary();
  // Point-to-point RMS: the spacing of the reference (5 cm) bounds it from below.
  EXPECT_LT(result.rms, 0.05);

  // Point-to-point pairs alone converge too, but biased by the point spacing (percent-level
  // scale): the point-to-plane stage is what reaches 1e-3.
  options.point_to_plane_iterations = 0;
  const AlignmentResult point_to_point = AlignIcp(index, cloud, *coarse, options);
  EXPECT_TRUE(point_to_point.converged);
  EXPECT_LT(Compare(point_to_point.reference_from_cloud, truth, 10.0).scale, 0.02);
  // Rigid (scale fixed to the truth's) point-to-plane keeps the answer.
  options.estimate_scale = false;
  options.point_to_plane_iterations = 30;
  Sim3d rigid_start = *coarse;
  rigid_start.scale = truth.scale;
  const AlignmentResult rigid = AlignIcp(index, cloud, rigid_start, options);
  const SimilarityErrors r = Compare(rigid.reference_from_cloud, truth, 10.0);
  EXPECT_EQ(rigid.reference_from_cloud.scale, truth.scale);
  EXPECT_LT(r.rotation, 1e-3) << rigid.Summary();
  EXPECT_LT(r.translation, 1e-3) << rigid.Summary();
}

// A facade over the ground, as a phone reconstruction of a street front gives it: the two
// planes leave the scale to the clouds' edges (a scale about their common line moves
// neither plane), and the reconstruction's facade sits 3 cm proud. Point-to-plane steps with
// the scale walked it away from the truth (2.4 % on the hub's synthetic building); with it
// the scale stays where the point-to-point pairs put it.
TEST(AlignmentTest, AFacadeOverTheGroundKeepsItsScale) {
  std::mt19937 rng(21);
  std::normal_distribution<double> noise(0.0, 0.01);
  auto street = [&](double step, double proud) {
    PointCloud cloud;
    for (double x = 0.0; x <= 12.0; x += step) {
      for (double y = 0.0; y <= 8.0; y += step) cloud.points.emplace_back(x, y, noise(rng));
      for (double z = step; z <= 9.0; z += step) {
        cloud.points.emplace_back(x, 8.0 - proud + noise(rng), z);
      }
    }
    return cloud;
  };
  const PointCloud reference = street(0.08, 0.0);
  PointCloud cloud = street(0.1, 0.03);
  const Sim3d truth(
      1.7, Eigen::Quaterniond(Eigen::AngleAxisd(2.0, Eigen::Vector3d(0.3, 1.0, 0.2).normalized())),
      Eigen::Vector3d(13.0, 0.7, 1.6));
  TransformCloud(truth.Inverse(), &cloud);
  Sim3d coarse = truth;
  coarse.scale *= 1.01;  // From a few pairs, a percent off.
  const SpatialIndex index(reference.points, GlobalShiftFor(reference));
  const AlignmentResult result = AlignIcp(index, cloud, coarse, IcpOptions());
  ASSERT_TRUE(result.converged) << result.Summary();
  // Before: 6.8 % off and not converged; now 0.56 %, no farther than the coarse fit's 1 %.
  EXPECT_LT(Compare(result.reference_from_cloud, truth, 12.0).scale, 0.01) << result.Summary();
}

// A flat, noisy floor: point-to-plane says nothing of the scale (its derivative is the
// residual itself, so shrinking the cloud to its centre would "fit"); the scale must stay
// where the point-to-point pairs put it, not collapse.
TEST(AlignmentTest, AFlatSurveyKeepsItsScale) {
  std::mt19937 rng(23);
  std::normal_distribution<double> noise(0.0, 0.005);
  auto floor = [&](double step) {
    PointCloud cloud;
    for (double x = 0.0; x <= 10.0; x += step) {
      for (double y = 0.0; y <= 10.0; y += step) cloud.points.emplace_back(x, y, noise(rng));
    }
    return cloud;
  };
  const PointCloud reference = floor(0.08);
  PointCloud cloud = floor(0.1);
  const Sim3d truth(1.7, Eigen::Quaterniond(Eigen::AngleAxisd(0.4, Eigen::Vector3d::UnitZ())),
                    Eigen::Vector3d(2.0, -1.0, 0.5));
  TransformCloud(truth.Inverse(), &cloud);
  Sim3d coarse = truth;
  coarse.scale *= 1.01;
  const SpatialIndex index(reference.points, GlobalShiftFor(reference));
  const AlignmentResult result = AlignIcp(index, cloud, coarse, IcpOptions());
  EXPECT_FALSE(result.scale_at_bound) << result.Summary();
  EXPECT_LT(Compare(result.reference_from_cloud, truth, 10.0).scale, 0.02) << result.Summary();
}

TEST(AlignmentTest, MomentsThenIcpRecoverAFullOverlapWithoutPairs) {
  const PointCloud reference = TerrainPatch(0.0, 10.0, 0.08, 0.002, 15);
  PointCloud cloud = TerrainPatch(0.0, 10.0, 0.1, 0.002, 16);
  const Sim3d truth(
      0.6, Eigen::Quaterniond(Eigen::AngleAxisd(2.5, Eigen::Vector3d(0.2, 0.1, 1.0).normalized())),
      Eigen::Vector3d(-3.0, 8.0, 1.0));
  TransformCloud(truth.Inverse(), &cloud);
  const SpatialIndex index(reference.points, Eigen::Vector3d::Zero());
  IcpOptions options;
  const Sim3d coarse = AlignByMoments(index, cloud, options);
  const AlignmentResult result = AlignIcp(index, cloud, coarse, options);
  ASSERT_TRUE(result.converged) << result.Summary();
  const SimilarityErrors e = Compare(result.reference_from_cloud, truth, 10.0);
  EXPECT_LT(e.scale, 1e-3) << result.Summary();
  EXPECT_LT(e.rotation, 1e-3) << result.Summary();
  EXPECT_LT(e.translation, 1e-3) << result.Summary();
}

// A survey of the same surface as the cloud, noisier than the cloud's spacing (every other
// point with 0.1 % of the extent of isotropic noise, as a scanner's cloud of a phone's dense
// area), the cloud denser in one part than elsewhere. Re-matched point-to-plane pairs then
// creep on by steps far below the residuals' spread, the scale walking past the truth: on a
// phone's dense cloud 1e-5 to 3e-5 of the extent a step for 60 steps against residuals 4e-4
// of it (called unconverged); here 26 steps, the scale 2.9e-4 off where step 6 had 0.7e-4.
// A step that moves no point by a tenth of that spread ends the refinement.
TEST(AlignmentTest, ANoisySurveyOfTheSameSurfaceConvergesAtItsScale) {
  PointCloud surface = TerrainPatch(0.0, 3.0, 0.015, 0.003, 31);
  for (const Eigen::Vector3d& p : TerrainPatch(3.0, 10.0, 0.06, 0.003, 33).points) {
    surface.points.push_back(p);
  }
  const double extent = 14.2;
  std::mt19937 rng(32);
  std::normal_distribution<double> noise(0.0, 0.001 * extent);
  const Sim3d truth(0.35, Eigen::Quaterniond(Eigen::AngleAxisd(0.5, Eigen::Vector3d::UnitZ())),
                    Eigen::Vector3d(500000.0, 5200000.0, 300.0));
  PointCloud reference;
  for (size_t i = 0; i < surface.size(); i += 2) {
    const Eigen::Vector3d p =
        surface.points[i] + Eigen::Vector3d(noise(rng), noise(rng), noise(rng));
    reference.points.push_back(truth * p);
  }
  const SpatialIndex index(reference.points, GlobalShiftFor(reference));
  IcpOptions options;
  const Sim3d coarse = AlignByMoments(index, surface, options);
  const AlignmentResult result = AlignIcp(index, surface, coarse, options);
  ASSERT_TRUE(result.converged) << result.Summary();
  const SimilarityErrors e = Compare(result.reference_from_cloud, truth, extent);
  EXPECT_LT(result.iterations, 15) << result.Summary();
  EXPECT_LT(e.scale, 1.5e-4) << result.Summary();
  EXPECT_LT(e.rotation, 1e-3) << result.Summary();
  EXPECT_LT(e.translation, 5e-4) << result.Summary();
}

// The one check of a fit both the hub's inspection and `piazza align` use.
TEST(AlignmentTest, AFitIsVerifiedOnlyOnTheReferenceAndCoveringItWithoutPairs) {
  const PointCloud reference = TerrainPatch(0.0, 10.0, 0.08, 0.002, 41);
  const SpatialIndex index(reference.points, GlobalShiftFor(reference));
  AlignmentResult converged;
  converged.converged = true;
  // The same surface sampled again lies on the reference.
  const PointCloud same = TerrainPatch(0.0, 10.0, 0.1, 0.002, 42);
  const AlignmentVerdict on = VerifyAlignment(index, same, converged, /*from_pairs=*/false);
  EXPECT_TRUE(on.verified()) << on.refusal;
  EXPECT_LT(on.off_reference, 0.05);
  EXPECT_GT(on.covered, 0.95);
  // Lifted by half a metre (over the 1 % of its 14 m diagonal and three spacings): off it.
  PointCloud lifted = same;
  for (Eigen::Vector3d& p : lifted.points) p.z() += 0.5;
  const AlignmentVerdict off = VerifyAlignment(index, lifted, converged, /*from_pairs=*/true);
  EXPECT_FALSE(off.verified());
  EXPECT_NE(off.refusal.find("lies off the reference"), std::string::npos) << off.refusal;
  // A third of the area lies on it: with pairs that is a fit of a part, from moments not.
  const PointCloud part = TerrainPatch(0.0, 3.3, 0.1, 0.002, 43);
  EXPECT_TRUE(VerifyAlignment(index, part, converged, /*from_pairs=*/true).verified());
  const AlignmentVerdict unpaired = VerifyAlignment(index, part, converged, /*from_pairs=*/false);
  EXPECT_FALSE(unpaired.verified());
  EXPECT_LT(unpaired.covered, 0.5);
  // Not converged, or at a scale bound: refused whatever the clouds.
  AlignmentResult loose = converged;
  loose.converged = false;
  EXPECT_NE(VerifyAlignment(index, same, loose, true).refusal.find("did not converge"),
            std::string::npos);
  AlignmentResult bound = converged;
  bound.scale_at_bound = true;
  EXPECT_NE(VerifyAlignment(index, same, bound, true).refusal.find("bound"), std::string::npos);
}

TEST(AlignmentTest, AScaleAtItsBoundIsFlaggedAndKeepsTheCloudInPlace) {
  // Georeferenced: the reference in UTM-sized coordinates, the cloud the same terrain
  // scaled by 1 / 1.7 about the UTM origin (so its own coordinates are large too).
  const Eigen::Vector3d utm(500000, 5000000, 10);
  PointCloud reference = TerrainPatch(0.0, 10.0, 0.1, 0.002, 25);
  for (Eigen::Vector3d& p : reference.points) p += utm;
  PointCloud cloud = TerrainPatch(0.0, 10.0, 0.12, 0.002, 26);
  for (Eigen::Vector3d& p : cloud.points) p = (p + utm) / 1.7;
  const Sim3d truth(1.7, Eigen::Quaterniond::Identity(), Eigen::Vector3d::Zero());
  const SpatialIndex index(reference.points, GlobalShiftFor(reference));
  IcpOptions options;
  options.max_scale = 1.5;  // Below the truth: the fit must say so.
  options.max_iterations = 3;
  options.point_to_plane_iterations = 0;
  const AlignmentResult result = AlignIcp(index, cloud, truth, options);
  EXPECT_TRUE(result.scale_at_bound) << result.Summary();
  EXPECT_EQ(result.reference_from_cloud.scale, 1.5);
  // Clamping keeps the cloud's centre on the reference; with the unclamped translation it
  // would land 600 km away.
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  for (const Eigen::Vector3d& p : cloud.points) centre += p;
  centre /= static_cast<double>(cloud.size());
  EXPECT_LT((result.reference_from_cloud * centre - truth * centre).norm(), 1.0);
}

TEST(AlignmentTest, PointPairsFileAndMatrixText) {
  const fs::path path = TempPath("pairs.csv");
  WriteFileAtomic(path, "x,y,z,X,Y,Z\n0,0,0,1,0,0\n1,0,0,3,0,0\n0,1,0,1,2,0\n0,0,1,1,0,2\n");
  std::vector<Eigen::Vector3d> from, to;
  ReadPointPairs(path, &from, &to);
  ASSERT_EQ(from.size(), 4u);
  const std::optional<Sim3d> fit = AlignFromPairs(from, to, true);
  ASSERT_TRUE(fit.has_value());
  EXPECT_NEAR(fit->scale, 2.0, 1e-12);
  EXPECT_NEAR((fit->translation - Eigen::Vector3d(1, 0, 0)).norm(), 0.0, 1e-12);
  const std::string matrix = FormatMatrix(fit->ToMatrix());
  EXPECT_EQ(std::count(matrix.begin(), matrix.end(), '\n'), 4);
  EXPECT_TRUE(matrix.ends_with("0.000000000000 0.000000000000 0.000000000000 1.000000000000\n"))
      << matrix;
  WriteFileAtomic(path, "0,0,0,1,0,0\n1,0,0\n");
  EXPECT_THROW(ReadPointPairs(path, &from, &to), IoError);
  // A byte order mark, comments (also indented) and blank lines are fine.
  WriteFileAtomic(path,
                  "\xEF\xBB\xBF# picked in the GUI\n0 0 0 1 0 0\n  # second\n\n1 0 0 3 0 0\n"
                  "0 1 0 1 2 0\n");
  ReadPointPairs(path, &from, &to);
  EXPECT_EQ(from.size(), 3u);
  fs::remove(path);
}

// A cloud with every LAS attribute the point formats carry.
PointCloud LasCloud(size_t count, const Eigen::Vector3d& origin, bool colors) {
  std::mt19937 rng(17);
  std::uniform_real_distribution<double> coord(0.0, 100.0);
  PointCloud cloud;
  for (size_t i = 0; i < count; ++i) {
    // On the millimetre grid, so the round trip is exact.
    cloud.points.push_back(
        origin +
        (Eigen::Vector3d(coord(rng), coord(rng), coord(rng)) * 1000.0).array().round().matrix() /
            1000.0);
    if (colors) {
      cloud.colors.push_back({static_cast<uint8_t>(i % 256), static_cast<uint8_t>(3 * i % 256),
                              static_cast<uint8_t>(255 - i % 256)});
    }
  }
  cloud.AddField("intensity");
  cloud.AddField("classification");
  cloud.AddField("return_number");
  cloud.AddField("number_of_returns");
  cloud.AddField("gps_time");
  cloud.AddField("point_source_id");
  for (size_t i = 0; i < count; ++i) {
    cloud.fields[0].values[i] = static_cast<double>((i * 37) % 65536);
    cloud.fields[1].values[i] = static_cast<double>(i % 19);
    cloud.fields[2].values[i] = static_cast<double>(1 + i % 3);
    cloud.fields[3].values[i] = 3.0;
    cloud.fields[4].values[i] = 4.1e8 + 0.000123 * static_cast<double>(i);  // Adjusted GPS time.
    cloud.fields[5].values[i] = 7.0;
  }
  return cloud;
}

void ExpectSamePoints(const PointCloud& expected, const PointCloud& actual, double tolerance) {
  ASSERT_EQ(actual.size(), expected.size());
  for (size_t i = 0; i < expected.size(); ++i) {
    ASSERT_LE((actual.points[i] - expected.points[i]).cwiseAbs().maxCoeff(), tolerance) << i;
  }
}

TEST(LasIoTest, EveryPointFormatRoundTripsItsAttributes) {
  const Eigen::Vector3d utm(512345.0, 5412345.0, 300.0);  // Georeferenced: mm must survive.
  for (int format = 0; format <= 10; ++format) {
    const bool colors =
        format == 2 || format == 3 || format == 5 || format == 7 || format == 8 || format == 10;
    const bool gps = format != 0 && format != 2;
    PointCloud cloud = LasCloud(500, utm, colors);
    if (!gps) cloud.fields.erase(cloud.fields.begin() + 4);
    LasWriteOptions options;
    options.point_format = format;
    options.scale = Eigen::Vector3d::Constant(0.001);
    const fs::path path = TempPath("format" + std::to_string(format) + ".las");
    WriteLas(path, cloud, options);
    LasHeader header;
    const PointCloud back = ReadLas(path, &header);
    constexpr int kWithoutWaves[] = {0, 1, 2, 3, 1, 3, 6, 7, 8, 6, 8};
    EXPECT_EQ(header.point_format, kWithoutWaves[format]);
    EXPECT_EQ(header.version_minor, format <= 5 ? 2 : 4);
    EXPECT_EQ(header.point_count, 500u);
    ExpectSamePoints(cloud, back, 1e-9);
    if (colors) {
      ASSERT_TRUE(back.HasColors()) << format;
      EXPECT_EQ(back.colors, cloud.colors) << format;
    }
    for (const ScalarField& field : cloud.fields) {
      const ScalarField* read = back.FindField(field.name);
      ASSERT_NE(read, nullptr) << "format " << format << " field " << field.name;
      for (size_t i = 0; i < cloud.size(); ++i) {
        ASSERT_EQ(read->values[i], field.values[i]) << format << " " << field.name << " " << i;
      }
    }
    fs::remove(path);
  }
}

TEST(LasIoTest, ExtraFieldsAndCoordinateSystemRecordsSurvive) {
  PointCloud cloud = LasCloud(100, Eigen::Vector3d(1000, 2000, 30), true);
  ScalarField& distance = cloud.AddField("M3C2 distance");
  for (size_t i = 0; i < cloud.size(); ++i) {
    distance.values[i] = i % 7 == 0 ? std::nan("") : 0.001 * static_cast<double>(i) - 0.05;
  }
  LasWriteOptions options;
  options.vlrs.push_back({"LASF_Projection", 2112, "OGC WKT", "PROJCS[\"WGS 84 / UTM 32N\"]"});
  const fs::path path = TempPath("extra.las");
  WriteLas(path, cloud, options);
  LasHeader header;
  const PointCloud back = ReadLas(path, &header);
  ExpectSamePoints(cloud, back, 1e-4);  // Default scale 0.1 mm.
  const ScalarField* read = back.FindField("M3C2 distance");
  ASSERT_NE(read, nullptr);
  for (size_t i = 0; i < cloud.size(); ++i) {
    if (std::isnan(distance.values[i])) {
      EXPECT_TRUE(std::isnan(read->values[i]));
    } else {
      EXPECT_EQ(read->values[i], distance.values[i]);
    }
  }
  ASSERT_EQ(header.vlrs.size(), 1u);
  EXPECT_EQ(header.vlrs[0].user_id, "LASF_Projection");
  EXPECT_EQ(header.vlrs[0].record_id, 2112);
  EXPECT_EQ(header.vlrs[0].data, "PROJCS[\"WGS 84 / UTM 32N\"]");
  // Written again like the file it came from: same format, scale, offset and records.
  const fs::path again = TempPath("again.las");
  WriteCloud(again, back, &header);
  LasHeader header2;
  const PointCloud back2 = ReadLas(again, &header2);
  EXPECT_EQ(header2.point_format, header.point_format);
  EXPECT_EQ(header2.scale, header.scale);
  EXPECT_EQ(header2.offset, header.offset);
  EXPECT_EQ(header2.vlrs.size(), 1u);
  ExpectSamePoints(back, back2, 0.0);
  fs::remove(path);
  fs::remove(again);
}

TEST(LasIoTest, SixteenBitColoursVersionsAndExtendedRecordsSurvive) {
  PointCloud cloud = LasCloud(64, Eigen::Vector3d(100, 200, 10), true);
  for (size_t i = 0; i < cloud.size(); ++i) {
    const auto v = static_cast<uint16_t>(0x1234 + 977 * i);
    cloud.colors16.push_back({v, static_cast<uint16_t>(v ^ 0x0f0f), static_cast<uint16_t>(~v)});
    for (int c = 0; c < 3; ++c)
      cloud.colors[i][c] = static_cast<uint8_t>(cloud.colors16[i][c] >> 8);
  }
  // An extra field with a standard attribute's name stays an extra field.
  cloud.fields.erase(cloud.fields.begin() + 1);  // No "classification" attribute...
  LasWriteOptions options;
  options.point_format = 3;
  options.version_minor = 3;
  const fs::path path = TempPath("colours16.las");
  WriteLas(path, cloud, options);
  LasHeader header;
  PointCloud back = ReadLas(path, &header);
  EXPECT_EQ(header.version_minor, 3);
  EXPECT_EQ(back.colors16, cloud.colors16);  // Every bit of the 16-bit colours.
  EXPECT_EQ(back.colors, cloud.colors);
  // Written again (as `piazza clean` does): the same 16 bits.
  const fs::path again = TempPath("colours16_again.las");
  WriteCloud(again, SelectPoints(back, {0, 5, 63}), &header);
  const PointCloud three = ReadLas(again);
  EXPECT_EQ(three.colors16[2], cloud.colors16[63]);

  // A LAS 1.4 file whose coordinate system is an extended record after the points.
  PointCloud plain = LasCloud(10, Eigen::Vector3d::Zero(), false);
  options = LasWriteOptions();
  options.point_format = 6;
  WriteLas(path, plain, options);
  std::string bytes = ReadFileToString(path);
  const uint64_t evlr_start = bytes.size();
  const std::string wkt = "GEOGCS[\"WGS 84\"]";
  std::string evlr(60, '\0');
  std::memcpy(evlr.data() + 2, "LASF_Projection", 15);
  const uint16_t record_id = 2112;
  std::memcpy(evlr.data() + 18, &record_id, 2);
  const uint64_t length = wkt.size();
  std::memcpy(evlr.data() + 20, &length, 8);
  bytes += evlr + wkt;
  std::memcpy(bytes.data() + 235, &evlr_start, 8);
  const uint32_t one = 1;
  std::memcpy(bytes.data() + 243, &one, 4);
  WriteFileAtomic(path, bytes);
  LasHeader with_evlr;
  EXPECT_EQ(ReadLas(path, &with_evlr).size(), 10u);
  ASSERT_EQ(with_evlr.vlrs.size(), 1u);
  EXPECT_EQ(with_evlr.vlrs[0].data, wkt);
  // An extended record pointer past the end is refused, not followed.
  const uint64_t beyond = bytes.size() + 10;
  std::memcpy(bytes.data() + 235, &beyond, 8);
  WriteFileAtomic(path, bytes);
  EXPECT_THROW(ReadLas(path), IoError);
  fs::remove(path);
  fs::remove(again);
}

TEST(LasIoTest, AnExtraFieldNamedLikeAStandardAttributeStaysApart) {
  PointCloud cloud;
  for (int i = 0; i < 5; ++i) cloud.points.emplace_back(i, 2 * i, 3 * i);
  cloud.AddField("classification").values = {1, 2, 3, 4, 5};  // Goes to the record byte.
  const fs::path path = TempPath("names.las");
  WriteLas(path, cloud);
  // Patch the file: an extra bytes field called "classification" would shadow the record
  // byte; read as "extra_classification".
  PointCloud with_extra = cloud;
  with_extra.AddField("user_value").values = {9, 9, 9, 9, 9};
  WriteLas(path, with_extra);
  std::string bytes = ReadFileToString(path);
  const size_t name = bytes.find("user_value");
  ASSERT_NE(name, std::string::npos);
  std::memcpy(bytes.data() + name, "classification", 15);
  WriteFileAtomic(path, bytes);
  const PointCloud back = ReadLas(path);
  ASSERT_NE(back.FindField("extra_classification"), nullptr);
  EXPECT_EQ(back.FindField("extra_classification")->values[0], 9.0);
  EXPECT_EQ(back.FindField("classification")->values[4], 5.0);
  fs::remove(path);
}

TEST(LasIoTest, DamagedAndUnsupportedFilesGiveClearErrors) {
  const PointCloud cloud = LasCloud(50, Eigen::Vector3d::Zero(), false);
  const fs::path path = TempPath("good.las");
  WriteLas(path, cloud);
  const std::string bytes = ReadFileToString(path);
  const auto expect_error = [&](const std::string& data, const std::string& name,
                                const std::string& words) {
    const fs::path bad = TempPath(name);
    WriteFileAtomic(bad, data);
    try {
      ReadCloud(bad);
      ADD_FAILURE() << name << " was read";
    } catch (const IoError& error) {
      EXPECT_NE(std::string(error.what()).find(words), std::string::npos)
          << name << ": " << error.what();
    }
    fs::remove(bad);
  };
  expect_error(bytes.substr(0, bytes.size() - 30), "truncated.las", "header says 50 points");
  std::string lying = bytes;
  lying[107] = static_cast<char>(200);  // Legacy point count 50 -> 200.
  expect_error(lying, "lying.las", "header says 200 points");
  std::string compressed = bytes;
  compressed[104] = static_cast<char>(compressed[104] | 0x80);
  expect_error(compressed, "compressed.las", "LAZ");
  expect_error(bytes, "cloud.laz", "LAZ");
  expect_error("whatever", "scan.e57", "E57 is not supported");
  expect_error("LASX" + bytes.substr(4), "signature.las", "not a LAS file");
  expect_error(bytes.substr(0, 100), "short.las", "not a LAS file");
  std::string header_size = bytes;
  header_size[94] = 10;
  header_size[95] = 0;
  expect_error(header_size, "header_size.las", "header size");
  expect_error(std::string(bytes.begin(), bytes.begin() + 227), "no_points.las", "");
  // Every single-byte corruption of the header either reads a consistent cloud or throws.
  for (size_t offset = 0; offset < 227; ++offset) {
    std::string damaged = bytes;
    damaged[offset] = static_cast<char>(damaged[offset] ^ 0x5a);
    const fs::path bad = TempPath("damaged.las");
    WriteFileAtomic(bad, damaged);
    try {
      const PointCloud read = ReadLas(bad);
      read.CheckConsistent();
      EXPECT_LE(read.size(), 50u) << offset;
    } catch (const IoError&) {
    }
  }
  fs::remove(path);
}

TEST(CloudIoTest, TextCloudsWithQuotedHeadersAndEmptyOrNaNInput) {
  const fs::path csv = TempPath("cloud.csv");
  WriteFileAtomic(csv,
                  "\"X\",\"Y\",\"Z\",\"Intensity\",\"Classification\"\n"
                  "1.5,2.5,3.5,100,2\n4,5,6,200,6\n");
  const PointCloud cloud = ReadCloud(csv);
  ASSERT_EQ(cloud.size(), 2u);
  EXPECT_EQ(cloud.points[1], Eigen::Vector3d(4, 5, 6));
  ASSERT_NE(cloud.FindField("Intensity"), nullptr);
  EXPECT_EQ(cloud.FindField("Classification")->values, (std::vector<double>{2, 6}));

  const fs::path semicolons = TempPath("cloud.txt");
  WriteFileAtomic(semicolons, "x;y;z;M3C2 distance\n0;0;0;0.25\n");
  EXPECT_EQ(ReadCloud(semicolons).FindField("M3C2 distance")->values[0], 0.25);

  // Written as CSV and read back: names with spaces, NaN kept.
  PointCloud result = cloud;
  result.AddField("M3C2 distance").values = {std::nan(""), -0.1};
  const fs::path out = TempPath("out.csv");
  WriteCloud(out, result);
  const PointCloud back = ReadCloud(out);
  EXPECT_TRUE(std::isnan(back.FindField("M3C2 distance")->values[0]));
  EXPECT_EQ(back.FindField("M3C2 distance")->values[1], -0.1);
  // PLY gets CloudCompare's prefix and underscores; the prefix goes on reading.
  const fs::path ply = TempPath("out.ply");
  WriteCloud(ply, result);
  EXPECT_NE(ReadFileToString(ply).find("property double scalar_M3C2_distance\n"),
            std::string::npos);
  EXPECT_NE(ReadCloud(ply).FindField("M3C2_distance"), nullptr);

  WriteFileAtomic(csv, "x,y,z\n");
  EXPECT_THROW(ReadCloud(csv), IoError);  // No points.
  WriteFileAtomic(csv, "1,2,3\nnan,2,3\n");
  EXPECT_THROW(ReadCloud(csv), IoError);  // A NaN coordinate.
  EXPECT_THROW(ReadCloud(TempPath("cloud.obj")), IoError);
  for (const fs::path& p : {csv, semicolons, out, ply}) fs::remove(p);
}

// The k-d tree against a brute-force scan: clustered points with exact duplicates, on a
// plane (one axis of zero extent) and at UTM-sized coordinates, queried inside, on points,
// between clusters and far outside.
TEST(SpatialIndexTest, NearestAndRadiusAgreeWithABruteForceScan) {
  std::mt19937 rng(7);
  std::normal_distribution<double> noise(0.0, 1.0);
  std::uniform_real_distribution<double> uniform(-50.0, 50.0);
  const Eigen::Vector3d utm(512345.0, 5123456.0, 250.0);
  for (const bool flat : {false, true}) {
    std::vector<Eigen::Vector3d> points;
    for (int cluster = 0; cluster < 20; ++cluster) {
      const Eigen::Vector3d centre(uniform(rng), uniform(rng), flat ? 0.0 : uniform(rng));
      const double spread = cluster % 2 == 0 ? 0.05 : 2.0;
      for (int i = 0; i < 400; ++i) {
        const Eigen::Vector3d p(noise(rng), noise(rng), flat ? 0.0 : noise(rng));
        points.push_back(utm + centre + spread * p);
      }
    }
    for (int i = 0; i < 50; ++i) points.push_back(points[static_cast<size_t>(i) * 37]);
    const SpatialIndex index(points, utm);
    ASSERT_EQ(index.size(), points.size());
    std::vector<Eigen::Vector3d> queries;
    for (int i = 0; i < 60; ++i) queries.push_back(points[static_cast<size_t>(i) * 131]);
    for (int i = 0; i < 60; ++i) {
      queries.push_back(utm + Eigen::Vector3d(uniform(rng), uniform(rng), uniform(rng)));
    }
    queries.push_back(utm + Eigen::Vector3d(1000.0, -800.0, 300.0));
    for (const Eigen::Vector3d& q : queries) {
      std::vector<double> distances;
      for (const Eigen::Vector3d& p : points) distances.push_back((p - q).norm());
      std::vector<double> sorted = distances;
      std::sort(sorted.begin(), sorted.end());
      for (const int k : {1, 7, 64}) {
        std::vector<int> found;
        std::vector<float> squared;
        ASSERT_EQ(index.Nearest(q, k, &found, &squared), static_cast<size_t>(k));
        for (int j = 0; j < k; ++j) {
          // Float after the shift: coordinates up to ~60 m carry 4 um of rounding each.
          const double tolerance = 2e-5 + 1e-6 * sorted[static_cast<size_t>(j)];
          EXPECT_NEAR(std::sqrt(squared[static_cast<size_t>(j)]), sorted[static_cast<size_t>(j)],
                      tolerance);
          EXPECT_NEAR(distances[static_cast<size_t>(found[static_cast<size_t>(j)])],
                      sorted[static_cast<size_t>(j)], tolerance);
          if (j > 0) {
            EXPECT_LE(squared[static_cast<size_t>(j) - 1], squared[static_cast<size_t>(j)]);
          }
        }
      }
      for (const double radius : {0.1, 3.0, 25.0}) {
        std::vector<int> found;
        index.Radius(q, radius, &found);
        std::sort(found.begin(), found.end());
        EXPECT_TRUE(std::adjacent_find(found.begin(), found.end()) == found.end());
        for (const int i : found) EXPECT_LE(distances[static_cast<size_t>(i)], radius + 1e-5);
        size_t inside = 0;
        for (const double d : distances) inside += d < radius - 1e-5 ? 1 : 0;
        EXPECT_GE(found.size(), inside) << "radius " << radius;
      }
    }
  }
  // A cloud large enough for the two-thread build (over 200 000 points).
  std::vector<Eigen::Vector3d> many;
  for (int i = 0; i < 300000; ++i) many.emplace_back(uniform(rng), uniform(rng), 0.1 * noise(rng));
  const SpatialIndex big(many, Eigen::Vector3d::Zero());
  for (int i = 0; i < 20; ++i) {
    const Eigen::Vector3d q(uniform(rng), uniform(rng), 0.0);
    std::vector<double> distances;
    for (const Eigen::Vector3d& p : many) distances.push_back((p - q).norm());
    std::nth_element(distances.begin(), distances.begin() + 4, distances.end());
    std::sort(distances.begin(), distances.begin() + 5);
    std::vector<int> found;
    std::vector<float> squared;
    ASSERT_EQ(big.Nearest(q, 5, &found, &squared), 5u);
    for (size_t j = 0; j < 5; ++j) {
      EXPECT_NEAR((many[static_cast<size_t>(found[j])] - q).norm(), distances[j], 2e-5);
    }
  }
  EXPECT_THROW(
      SpatialIndex(std::vector<Eigen::Vector3d>{{0, 0, 0}, {NAN, 0, 0}}, Eigen::Vector3d::Zero()),
      CheckError);
  // Fewer points than asked for, one point, none.
  const std::vector<Eigen::Vector3d> three = {{0, 0, 0}, {1, 0, 0}, {0, 2, 0}};
  const SpatialIndex small(three, Eigen::Vector3d::Zero());
  std::vector<int> found;
  std::vector<float> squared;
  EXPECT_EQ(small.Nearest({0.9, 0, 0}, 10, &found, &squared), 3u);
  EXPECT_EQ(found, (std::vector<int>{1, 0, 2}));
  const std::vector<Eigen::Vector3d> none;
  const SpatialIndex empty(none, Eigen::Vector3d::Zero());
  EXPECT_EQ(empty.Nearest({0, 0, 0}, 3, &found, &squared), 0u);
  EXPECT_EQ(empty.Radius({0, 0, 0}, 1.0, &found), 0u);
}

TEST(CleanupTest, FiltersKeepWhatTheyShould) {
  PointCloud cloud = NoisyPlane(2.0, 0.05, 0.0, 0.001, 18);
  const size_t plane = cloud.size();
  // 20 isolated outliers well above the plane.
  for (int i = 0; i < 20; ++i) cloud.points.emplace_back(-1.5 + 0.15 * i, 0.3, 1.0 + 0.2 * i);
  const SpatialIndex index(cloud.points, Eigen::Vector3d::Zero());
  const Indices sor = StatisticalOutlierFilter(index, 8, 2.0);
  EXPECT_TRUE(std::none_of(sor.begin(), sor.end(), [&](size_t i) { return i >= plane; }));
  EXPECT_GT(sor.size(), plane * 97 / 100);
  const Indices radius = RadiusOutlierFilter(index, 0.1, 3);
  EXPECT_EQ(radius.size(), plane);
  const Indices voxels = VoxelFilter(cloud.points, 0.5);
  EXPECT_GE(voxels.size(), 64u);  // 8 x 8 cells over the plane, plus the outliers' cells.
  EXPECT_LE(voxels.size(), 81u + 20u);
  const Indices box = CropBoxFilter(cloud.points, {-1, -1, -1}, {1, 1, 1});
  for (const size_t i : box) EXPECT_LE(cloud.points[i].cwiseAbs().maxCoeff(), 1.0);
  const Indices triangle =
      CropPolygonFilter(cloud.points, {{-2, -2}, {2, -2}, {-2, 2}});  // Half the square.
  EXPECT_NEAR(static_cast<double>(triangle.size()) / plane, 0.5, 0.05);
  EXPECT_THROW(VoxelFilter(cloud.points, 1e-12), CheckError);  // Cells that cannot be indexed.
  const Indices spaced = SpacingFilter(cloud.points, 0.3);
  for (size_t a = 0; a < spaced.size(); ++a) {
    for (size_t b = a + 1; b < spaced.size(); ++b) {
      ASSERT_GE((cloud.points[spaced[a]] - cloud.points[spaced[b]]).norm(), 0.3);
    }
  }

  CloudEdit edit(cloud.size());
  edit.Apply(sor);
  edit.Remove({sor[0], sor[1]});
  EXPECT_EQ(edit.Kept().size(), sor.size() - 2);
  edit.Undo();
  EXPECT_EQ(edit.Kept(), sor);
  edit.Undo();
  EXPECT_EQ(edit.Kept().size(), cloud.size());
  EXPECT_FALSE(edit.CanUndo());
  edit.Redo();
  edit.Redo();
  EXPECT_EQ(edit.Kept().size(), sor.size() - 2);
  EXPECT_FALSE(edit.CanRedo());
  const PointCloud kept = SelectPoints(cloud, edit.Kept());
  EXPECT_EQ(kept.size(), edit.Kept().size());
}

}  // namespace
}  // namespace piazza
