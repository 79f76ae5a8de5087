// Benchmarks of bundle adjustment, the largest share of the engine's per-frame time: a
// global adjustment of a ring of cameras (the shape of a phone walking around a building)
// and a local one (a new image, its five best neighbours and its points), both from a
// perturbed start and with a fixed number of iterations, so the figure is the cost of one
// iteration times ten whatever the convergence.
// Run: build/release/tests/bench/ba_bench [--benchmark_filter=...]

#include <benchmark/benchmark.h>

#include <Eigen/Geometry>
#include <random>

#include "core/sfm/bundle_adjustment.h"

namespace piazza {
namespace {

// `num_images` RADIAL cameras (1280 x 720) on a circle of radius 10, each looking at the
// centre, around points on the wall of a cylinder of radius 3 and height 3 (a building). A
// point is observed, with 0.3 px of noise, by the cameras within three ring steps of its own
// azimuth (tracks of about seven, as in a phone's walk). Poses and points start perturbed.
Reconstruction MakeRing(int num_images, int num_points) {
  std::mt19937 rng(7);
  std::normal_distribution<double> noise(0.0, 1.0);
  std::uniform_real_distribution<double> uniform(-1.0, 1.0);
  Reconstruction model;
  Camera camera = Camera::Create(1, CameraModelId::kRadial, 1050.0, 1280, 720);
  camera.params[3] = -0.05;
  camera.params[4] = 0.02;
  model.AddCamera(camera);
  const double step = 2.0 * M_PI / num_images;
  std::vector<double> azimuths(static_cast<size_t>(num_points));
  std::vector<Eigen::Vector3d> points(azimuths.size());
  for (size_t p = 0; p < points.size(); ++p) {
    azimuths[p] = M_PI * uniform(rng);
    points[p] = {3.0 * std::cos(azimuths[p]), 1.5 * uniform(rng), 3.0 * std::sin(azimuths[p])};
  }
  std::vector<std::vector<TrackElement>> tracks(points.size());
  for (int i = 0; i < num_images; ++i) {
    const double angle = step * i;
    const Eigen::Vector3d center(10.0 * std::cos(angle), 0.0, 10.0 * std::sin(angle));
    const Eigen::Vector3d z = -center.normalized();
    const Eigen::Vector3d x = Eigen::Vector3d::UnitY().cross(z).normalized();
    const Eigen::Vector3d y = z.cross(x);
    Eigen::Matrix3d rotation;
    rotation << x.transpose(), y.transpose(), z.transpose();
    Image image;
    image.image_id = static_cast<image_t>(i + 1);
    image.camera_id = 1;
    image.registered = true;
    image.cam_from_world = Rigid3d(Eigen::Quaterniond(rotation), -rotation * center);
    for (size_t p = 0; p < points.size(); ++p) {
      const double apart = std::remainder(azimuths[p] - angle, 2.0 * M_PI);
      if (std::abs(apart) > 3.5 * step) continue;
      const Eigen::Vector3d in_cam = image.cam_from_world * points[p];
      const Eigen::Vector2d xy = camera.ImgFromCam(in_cam.head<2>() / in_cam.z());
      if (xy.x() < 0 || xy.y() < 0 || xy.x() >= 1280 || xy.y() >= 720) continue;
      tracks[p].push_back({image.image_id, static_cast<point2D_t>(image.points2D.size())});
      image.points2D.push_back(
          {xy + 0.3 * Eigen::Vector2d(noise(rng), noise(rng)), kInvalidPoint3DId});
    }
    // Perturbed start: about 0.2 deg and 1 cm.
    const Eigen::Vector3d axis = Eigen::Vector3d(noise(rng), noise(rng), noise(rng)).normalized();
    image.cam_from_world.rotation =
        Eigen::Quaterniond(Eigen::AngleAxisd(0.0035, axis)) * image.cam_from_world.rotation;
    if (i > 1) image.cam_from_world.translation += 0.01 * Eigen::Vector3d::Random();
    model.AddImage(std::move(image));
  }
  for (size_t p = 0; p < points.size(); ++p) {
    if (tracks[p].size() < 2) continue;
    model.AddPoint3D(points[p] + 0.01 * Eigen::Vector3d(noise(rng), noise(rng), noise(rng)),
                     tracks[p]);
  }
  return model;
}

BundleAdjustmentOptions TenIterations() {
  BundleAdjustmentOptions options;
  options.max_num_iterations = 10;
  options.function_tolerance = 0.0;
  options.gradient_tolerance = 0.0;
  options.parameter_tolerance = 0.0;
  return options;
}

// Times ten iterations on a fresh copy of `start` per round (the copy is not timed).
void AdjustCopies(benchmark::State& state, const Reconstruction& start,
                  const BundleAdjustmentConfig& config) {
  BundleAdjustmentSummary summary;
  for (auto _ : state) {
    state.PauseTiming();
    Reconstruction model = start;
    state.ResumeTiming();
    summary = RunBundleAdjustment(TenIterations(), config, &model);
  }
  state.counters["residuals"] = summary.num_residual_blocks;
  state.counters["iterations"] = summary.num_iterations;
  state.counters["rms_px"] = summary.final_rms_px;
}

void BM_GlobalBundle(benchmark::State& state) {
  const Reconstruction start =
      MakeRing(static_cast<int>(state.range(0)), 400 * static_cast<int>(state.range(0)));
  BundleAdjustmentConfig config;
  for (const auto& [id, image] : start.Images()) config.AddImage(id);
  config.FixGauge(1, 2);
  AdjustCopies(state, start, config);
}
BENCHMARK(BM_GlobalBundle)
    ->Arg(60)
    ->Arg(120)
    ->Arg(240)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();

void BM_LocalBundle(benchmark::State& state) {
  // Image 60 of a 120-image ring with 48 000 points, like the engine's local adjustment.
  const Reconstruction start = MakeRing(120, 48000);
  const image_t newest = 60;
  BundleAdjustmentConfig config;
  for (image_t id = newest - 3; id <= newest + 2; ++id) config.AddImage(id);
  for (const Point2D& p : start.GetImage(newest).points2D) {
    if (p.HasPoint3D()) config.AddVariablePoint(p.point3D_id);
  }
  AdjustCopies(state, start, config);
}
BENCHMARK(BM_LocalBundle)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace
}  // namespace piazza

BENCHMARK_MAIN();
