// Benchmarks of the per-frame feature work of the engine: SIFT and ORB on a rendered
// 1280 x 720 frame, and matching two frames' descriptors of each kind (the engine matches
// each new frame with about eleven others), and widening half-float descriptors to float.
// Run: build/release/tests/bench/features_bench [--benchmark_filter=...]

#include <benchmark/benchmark.h>

#include "core/features/extraction.h"
#include "core/features/matching.h"
#include "core/synthetic/dataset.h"

namespace piazza {
namespace {

// Two neighbouring frames of the building scene's first phone (1280 x 720).
const std::pair<cv::Mat, cv::Mat>& Frames() {
  static const std::pair<cv::Mat, cv::Mat> frames = [] {
    const synthetic::Scene scene = synthetic::MakeScene("building", 1);
    const auto phones = synthetic::MakePhones(scene, synthetic::PhoneOptions{});
    const synthetic::Renderer renderer(scene);
    const auto& phone = phones[0];
    return std::make_pair(renderer.Render(phone.camera, phone.cams_from_world[3]).image,
                          renderer.Render(phone.camera, phone.cams_from_world[4]).image);
  }();
  return frames;
}

FeatureOptions OptionsOf(FeatureType type) {
  FeatureOptions options;
  options.type = type;
  return options;
}

void BM_Extract1280x720(benchmark::State& state, FeatureType type) {
  const cv::Mat& image = Frames().first;
  size_t features = 0;
  for (auto _ : state) features = ExtractFeatures(image, OptionsOf(type)).size();
  state.counters["features"] = static_cast<double>(features);
}
BENCHMARK_CAPTURE(BM_Extract1280x720, sift, FeatureType::kSift)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();
BENCHMARK_CAPTURE(BM_Extract1280x720, orb, FeatureType::kOrb)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();

void BM_MatchTwoFrames(benchmark::State& state, FeatureType type, MatchKernel kernel) {
  MatchOptions options;
  options.kernel = kernel;
  if (!MatchKernelAvailable(kernel)) {
    state.SkipWithError("kernel not available on this CPU");
    return;
  }
  const FeatureSet a = ExtractFeatures(Frames().first, OptionsOf(type));
  const FeatureSet b = ExtractFeatures(Frames().second, OptionsOf(type));
  size_t matches = 0;
  for (auto _ : state) matches = MatchFeatures(a.descriptors, b.descriptors, options).size();
  state.counters["features"] = static_cast<double>(a.size());
  state.counters["matches"] = static_cast<double>(matches);
}
// sift: the kernel the engine uses on this CPU; the others pinned for comparison.
BENCHMARK_CAPTURE(BM_MatchTwoFrames, sift, FeatureType::kSift, MatchKernel::kAuto)
    ->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(BM_MatchTwoFrames, sift_amx, FeatureType::kSift, MatchKernel::kAmx)
    ->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(BM_MatchTwoFrames, sift_avx512, FeatureType::kSift, MatchKernel::kAvx512)
    ->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(BM_MatchTwoFrames, sift_avx2, FeatureType::kSift, MatchKernel::kAvx2)
    ->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(BM_MatchTwoFrames, sift_portable, FeatureType::kSift, MatchKernel::kPortable)
    ->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(BM_MatchTwoFrames, orb, FeatureType::kOrb, MatchKernel::kAuto)
    ->Unit(benchmark::kMillisecond);

// The engine keeps SIFT descriptors as half floats and widens a frame's to float for each
// pair it matches (StreamingReconstructor::Descriptors): the cost of that widening, to set
// beside BM_MatchTwoFrames/sift.
void BM_WidenHalfDescriptors(benchmark::State& state) {
  const FeatureSet a = ExtractFeatures(Frames().first, OptionsOf(FeatureType::kSift));
  cv::Mat half;
  a.descriptors.convertTo(half, CV_16F);
  cv::Mat full;
  for (auto _ : state) {
    half.convertTo(full, CV_32F);
    benchmark::DoNotOptimize(full.data);
  }
  state.counters["features"] = static_cast<double>(a.size());
}
BENCHMARK(BM_WidenHalfDescriptors)->Unit(benchmark::kMicrosecond);

}  // namespace
}  // namespace piazza

BENCHMARK_MAIN();
