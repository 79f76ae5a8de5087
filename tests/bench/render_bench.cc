// Rendering speed of the desktop panes with large clouds (Google Benchmark, run under Xvfb:
// Mesa's llvmpipe on the CPU here, no GPU). Measures what navigation costs: one render
// and read-back of the Sparse pane at 1280x800 for N points (a camera rotation between
// renders, as a drag does; still and while dragging), and applying a new snapshot of N points to
// the pane.
//
//   xvfb-run -a build/release/tests/bench/render_bench

#include <benchmark/benchmark.h>
#include <vtkCamera.h>
#include <vtkRenderer.h>

#include <QApplication>

#include <random>

#include "core/sfm/streaming_reconstructor.h"
#include "ui/sparse_pane.h"

namespace {

std::shared_ptr<piazza::ModelSnapshot> RandomSnapshot(size_t num_points, size_t num_devices) {
  auto snapshot = std::make_shared<piazza::ModelSnapshot>();
  std::mt19937 random(7);
  std::normal_distribution<double> gauss(0.0, 3.0);
  std::uniform_int_distribution<uint32_t> device(1, static_cast<uint32_t>(num_devices));
  for (uint32_t d = 1; d <= num_devices; ++d) snapshot->devices[d].device_id = d;
  snapshot->points.resize(num_points);
  for (size_t i = 0; i < num_points; ++i) {
    auto& p = snapshot->points[i];
    p.id = i;
    p.xyz = {gauss(random), gauss(random), 0.3 * gauss(random)};
    p.color = {120, 120, 120};
    p.devices = {device(random)};
    if (i % 5 == 0) p.devices.push_back(p.devices[0] % num_devices + 1);
    p.track_length = 3;
    p.error = 0.5f;
  }
  for (uint32_t i = 0; i < 200; ++i) {
    piazza::ModelSnapshot::CameraView camera{};
    camera.image_id = i + 1;
    camera.device_id = i % num_devices + 1;
    const double angle = i * 2 * M_PI / 200;
    const Eigen::Vector3d centre(20 * std::cos(angle), 20 * std::sin(angle), 2);
    const Eigen::Vector3d z = -centre.normalized();
    const Eigen::Vector3d x = z.cross(Eigen::Vector3d::UnitZ()).normalized();
    Eigen::Matrix3d r;
    r << x.transpose(), z.cross(x).transpose(), z.transpose();
    camera.cam_from_world = piazza::Rigid3d(Eigen::Quaterniond(r), -(r * centre));
    camera.camera =
        piazza::Camera::Create(1, piazza::CameraModelId::kSimpleRadial, 1000, 1280, 720);
    snapshot->cameras.push_back(camera);
  }
  return snapshot;
}

// Exposes the drag state, so a render "while dragging" can be timed.
struct Pane : piazza::ui::SparsePane {
  using piazza::ui::SparsePane::SetInteracting;
};

// range(1) = 1: as while the user drags (the pane draws its lighter level of detail).
void BM_RenderSparse(benchmark::State& state) {
  Pane pane;
  pane.SetSnapshot(RandomSnapshot(static_cast<size_t>(state.range(0)), 3));
  pane.Flush();
  pane.SetInteracting(state.range(1) == 1);
  pane.ResetCamera();
  for (auto _ : state) {
    pane.renderer()->GetActiveCamera()->Azimuth(2.0);
    benchmark::DoNotOptimize(pane.RenderImage(QSize(1280, 800)));
  }
  state.SetItemsProcessed(state.iterations() * state.range(0));
}
BENCHMARK(BM_RenderSparse)
    ->Args({100000, 0})
    ->Args({1000000, 0})
    ->Args({1000000, 1})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();

void BM_ApplySnapshot(benchmark::State& state) {
  piazza::ui::SparsePane pane;
  const auto a = RandomSnapshot(static_cast<size_t>(state.range(0)), 3);
  const auto b = RandomSnapshot(static_cast<size_t>(state.range(0)), 3);
  bool flip = false;
  for (auto _ : state) {
    pane.SetSnapshot((flip = !flip) ? a : b);
    pane.Flush();
  }
  state.SetItemsProcessed(state.iterations() * state.range(0));
}
BENCHMARK(BM_ApplySnapshot)
    ->Arg(100000)
    ->Arg(1000000)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();

}  // namespace

int main(int argc, char** argv) {
  QApplication application(argc, argv);
  benchmark::Initialize(&argc, argv);
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
