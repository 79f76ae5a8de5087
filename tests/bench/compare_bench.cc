// Benchmarks of core/compare. Two uses:
//   compare_bench generate DIR   writes the synthetic survey clouds that
//                                tests/bench/compare_bench.sh times with `piazza` and
//                                CloudCompare (same files for both);
//   compare_bench [gbench flags] the interactive cleanup operations (SOR preview on a
//                                subsample, voxel filter) on a 5 M-point cloud.

#include <benchmark/benchmark.h>

#include <Eigen/Geometry>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <random>
#include <string>

#include "core/compare/alignment.h"
#include "core/compare/cleanup.h"
#include "core/compare/cloud_io.h"
#include "core/compare/spatial_index.h"

namespace piazza {
namespace {

namespace fs = std::filesystem;

// A 100 x 100 m terrain with hills and a 10 cm rise over a 20 m patch in epoch 2.
double Terrain(double x, double y, int epoch) {
  // Hills, a mound and metre-scale undulations, as a real site has features at every scale.
  double z = 3.0 * std::sin(0.05 * x) * std::cos(0.07 * y) + 0.02 * x +
             2.0 * std::exp(-((x - 60) * (x - 60) + (y - 30) * (y - 30)) / 200.0) +
             0.3 * std::sin(0.6 * x + 0.2 * y) * std::cos(0.45 * y);
  if (epoch == 2 && x > 20 && x < 40 && y > 50 && y < 70) z += 0.1;
  return z;
}

PointCloud TerrainCloud(size_t count, int epoch, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> coord(0.0, 100.0);
  std::normal_distribution<double> noise(0.0, 0.005);
  PointCloud cloud;
  cloud.points.reserve(count);
  for (size_t i = 0; i < count; ++i) {
    const double x = coord(rng), y = coord(rng);
    cloud.points.emplace_back(x, y, Terrain(x, y, epoch) + noise(rng));
  }
  return cloud;
}

int Generate(const fs::path& dir) {
  fs::create_directories(dir);
  const PointCloud epoch1 = TerrainCloud(2'000'000, 1, 1);
  const PointCloud epoch2 = TerrainCloud(2'000'000, 2, 2);
  WriteCloud(dir / "epoch1.ply", epoch1);
  WriteCloud(dir / "epoch2.ply", epoch2);
  PointCloud core;
  for (size_t i = 0; i < epoch1.size(); i += 20) core.points.push_back(epoch1.points[i]);
  WriteCloud(dir / "core.ply", core);  // 100 000 core points.
  // 1 M points of epoch 2 moved by a known similarity, for the alignment.
  PointCloud moving;
  const Sim3d truth(1.02,
                    Eigen::Quaterniond(Eigen::AngleAxisd(
                        5.0 * M_PI / 180.0, Eigen::Vector3d(0.1, 0.2, 1).normalized())),
                    Eigen::Vector3d(1.5, -2.0, 0.3));
  for (size_t i = 0; i < epoch2.size(); i += 2) {
    moving.points.push_back(truth.Inverse() * epoch2.points[i]);
  }
  WriteCloud(dir / "moving.ply", moving);
  // 5 M points with 1 % scattered outliers, for the cleanup.
  PointCloud noisy = TerrainCloud(5'000'000, 1, 3);
  std::mt19937 rng(4);
  std::uniform_real_distribution<double> lift(0.5, 5.0);
  for (size_t i = 0; i < noisy.size(); i += 100) noisy.points[i].z() += lift(rng);
  WriteCloud(dir / "noisy5m.ply", noisy);
  std::printf(
      "wrote epoch1.ply, epoch2.ply (2 M each), core.ply (100 k), moving.ply (1 M), "
      "noisy5m.ply (5 M) to %s\n",
      dir.string().c_str());
  return 0;
}

const PointCloud& Noisy5M() {
  static const PointCloud cloud = [] {
    PointCloud c = TerrainCloud(5'000'000, 1, 3);
    for (size_t i = 0; i < c.size(); i += 100) c.points[i].z() += 2.0;
    return c;
  }();
  return cloud;
}

// The GUI's SOR preview: the filter on an evenly spread subsample of 250 k points.
void BM_SorPreviewOnSubsample(benchmark::State& state) {
  const PointCloud& cloud = Noisy5M();
  const size_t sample = static_cast<size_t>(state.range(0));
  for (auto _ : state) {
    std::vector<Eigen::Vector3d> points;
    points.reserve(sample);
    for (size_t i = 0; i < sample; ++i) points.push_back(cloud.points[i * cloud.size() / sample]);
    const SpatialIndex index(points, Eigen::Vector3d::Zero());
    const Indices kept = StatisticalOutlierFilter(index, 6, 1.0);
    benchmark::DoNotOptimize(kept.data());
  }
  state.SetItemsProcessed(state.iterations() * static_cast<int64_t>(sample));
}
BENCHMARK(BM_SorPreviewOnSubsample)->Arg(250'000)->Unit(benchmark::kMillisecond);

// The two parts of the preview apart: the k-d tree over the subsample, and the filter on it.
std::vector<Eigen::Vector3d> Subsample(size_t sample) {
  const PointCloud& cloud = Noisy5M();
  std::vector<Eigen::Vector3d> points;
  points.reserve(sample);
  for (size_t i = 0; i < sample; ++i) points.push_back(cloud.points[i * cloud.size() / sample]);
  return points;
}

void BM_SorPreviewIndexOnly(benchmark::State& state) {
  const std::vector<Eigen::Vector3d> points = Subsample(static_cast<size_t>(state.range(0)));
  for (auto _ : state) {
    const SpatialIndex index(points, Eigen::Vector3d::Zero());
    benchmark::DoNotOptimize(&index);
  }
}
BENCHMARK(BM_SorPreviewIndexOnly)->Arg(250'000)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_SorPreviewFilterOnly(benchmark::State& state) {
  const std::vector<Eigen::Vector3d> points = Subsample(static_cast<size_t>(state.range(0)));
  const SpatialIndex index(points, Eigen::Vector3d::Zero());
  for (auto _ : state) {
    const Indices kept = StatisticalOutlierFilter(index, 6, 1.0);
    benchmark::DoNotOptimize(kept.data());
  }
}
BENCHMARK(BM_SorPreviewFilterOnly)->Arg(250'000)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_VoxelFilter5M(benchmark::State& state) {
  const PointCloud& cloud = Noisy5M();
  for (auto _ : state) {
    const Indices kept = VoxelFilter(cloud.points, 0.5);
    benchmark::DoNotOptimize(kept.data());
  }
  state.SetItemsProcessed(state.iterations() * static_cast<int64_t>(cloud.size()));
}
BENCHMARK(BM_VoxelFilter5M)->Unit(benchmark::kMillisecond)->Iterations(2);

void BM_CropBox5M(benchmark::State& state) {
  const PointCloud& cloud = Noisy5M();
  for (auto _ : state) {
    const Indices kept = CropBoxFilter(cloud.points, {10, 10, -10}, {60, 60, 10});
    benchmark::DoNotOptimize(kept.data());
  }
  state.SetItemsProcessed(state.iterations() * static_cast<int64_t>(cloud.size()));
}
BENCHMARK(BM_CropBox5M)->Unit(benchmark::kMillisecond);

void BM_KdTreeBuild5M(benchmark::State& state) {
  const PointCloud& cloud = Noisy5M();
  for (auto _ : state) {
    const SpatialIndex index(cloud.points, Eigen::Vector3d::Zero());
    benchmark::DoNotOptimize(&index);
  }
  state.SetItemsProcessed(state.iterations() * static_cast<int64_t>(cloud.size()));
}
BENCHMARK(BM_KdTreeBuild5M)->Unit(benchmark::kMillisecond)->Iterations(2);

}  // namespace
}  // namespace piazza

int main(int argc, char** argv) {
  if (argc == 3 && std::strcmp(argv[1], "generate") == 0) return piazza::Generate(argv[2]);
  benchmark::Initialize(&argc, argv);
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
