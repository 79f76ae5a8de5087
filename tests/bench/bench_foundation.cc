// Benchmarks of the foundation: rendering a synthetic frame, COLMAP binary IO, PLY IO.
// Run: build/release/tests/bench/bench_foundation [--benchmark_filter=...]
// The COLMAP benchmarks read ../shared/datasets (PIAZZA_DATASETS) and skip without it.

#include <benchmark/benchmark.h>

#include <cstdlib>
#include <filesystem>

#include "core/scene/colmap_io.h"
#include "core/scene/ply_io.h"
#include "core/synthetic/dataset.h"

namespace piazza {
namespace {

namespace fs = std::filesystem;

fs::path DatasetsDir() {
  const char* dir = std::getenv("PIAZZA_DATASETS");
  return dir ? fs::path(dir) : fs::path("../shared/datasets");
}

void BM_RenderFrame1280x720(benchmark::State& state) {
  const synthetic::Scene scene = synthetic::MakeScene("building", 1);
  const std::vector<synthetic::VirtualPhone> phones =
      synthetic::MakePhones(scene, synthetic::PhoneOptions{});
  const synthetic::Renderer renderer(scene);
  const synthetic::VirtualPhone& phone = phones[0];         // 1280 x 720, radial distortion.
  renderer.Render(phone.camera, phone.cams_from_world[0]);  // Warm the ray cache.
  size_t frame = 0;
  for (auto _ : state) {
    const auto rendered = renderer.Render(
        phone.camera, phone.cams_from_world[frame++ % phone.cams_from_world.size()]);
    benchmark::DoNotOptimize(rendered.image.data);
  }
  state.counters["pixels/s"] =
      benchmark::Counter(static_cast<double>(phone.camera.width * phone.camera.height),
                         benchmark::Counter::kIsIterationInvariantRate);
}
BENCHMARK(BM_RenderFrame1280x720)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_ReadColmapBinary(benchmark::State& state) {
  const fs::path path = DatasetsDir() / "colmap_models" / "test_colmap_binary" / "sparse" / "0";
  if (!fs::exists(path)) {
    state.SkipWithError("dataset not found");
    return;
  }
  for (auto _ : state) benchmark::DoNotOptimize(ReadColmapModel(path).Points3D().size());
}
BENCHMARK(BM_ReadColmapBinary)->Unit(benchmark::kMillisecond);

void BM_WriteColmapText(benchmark::State& state) {
  const fs::path path = DatasetsDir() / "colmap_models" / "test_colmap_binary" / "sparse" / "0";
  if (!fs::exists(path)) {
    state.SkipWithError("dataset not found");
    return;
  }
  const Reconstruction model = ReadColmapModel(path);
  const fs::path out = fs::temp_directory_path() / "piazza_bench_text";
  for (auto _ : state) WriteColmapModel(model, out, ModelFormat::kText);
  fs::remove_all(out);
}
BENCHMARK(BM_WriteColmapText)->Unit(benchmark::kMillisecond);

void BM_PlyBinaryRoundTrip(benchmark::State& state) {
  const synthetic::Scene scene = synthetic::MakeScene("building", 1);
  const PointCloud cloud = scene.SampleSurface(0.05, 20.0);
  const fs::path path = fs::temp_directory_path() / "piazza_bench.ply";
  for (auto _ : state) {
    WritePly(path, cloud, PlyFormat::kBinaryLittleEndian);
    benchmark::DoNotOptimize(ReadPly(path).size());
  }
  state.counters["points"] = static_cast<double>(cloud.size());
  fs::remove(path);
}
BENCHMARK(BM_PlyBinaryRoundTrip)->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace piazza

BENCHMARK_MAIN();
