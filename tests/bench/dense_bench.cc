// Timed run of one PatchMatch depth map: a reference view of the synthetic building and
// four source views (the nearest frames of the same phone and of the next phone), rendered
// through PINHOLE cameras at a given size, photometric pass then the geometric pass against
// the sources' own photometric maps. Prints seconds per stage and the accuracy against the
// renderer's true depth.
//
//   dense_bench [WIDTH HEIGHT]      (default 1280 x 800, about 1 MP)

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <vector>

#include "core/dense/patch_match.h"
#include "core/synthetic/dataset.h"
#include "core/util/timer.h"

using namespace piazza;

namespace {

dense::StereoView MakeView(const synthetic::Renderer& renderer, const Camera& camera,
                           const Rigid3d& pose, cv::Mat* true_depth) {
  const synthetic::RenderedFrame frame = renderer.Render(camera, pose);
  dense::StereoView view;
  cv::Mat gray;
  cv::cvtColor(frame.image, gray, cv::COLOR_BGR2GRAY);
  gray.convertTo(view.gray, CV_32FC1);
  Eigen::Matrix3d k = camera.CalibrationMatrix();
  k(0, 2) -= 0.5;
  k(1, 2) -= 0.5;
  view.calibration = k.cast<float>();
  view.rotation = pose.rotation.toRotationMatrix().cast<float>();
  view.translation = pose.translation.cast<float>();
  if (true_depth != nullptr) *true_depth = frame.depth;
  return view;
}

}  // namespace

int main(int argc, char** argv) {
  const int width = argc > 2 ? std::atoi(argv[1]) : 1280;
  const int height = argc > 2 ? std::atoi(argv[2]) : 800;
  synthetic::SyntheticOptions options;
  options.phones.frames_per_phone = 20;
  const synthetic::SyntheticDataset dataset = synthetic::MakeSyntheticDataset(options);
  const synthetic::Renderer renderer(dataset.scene);
  Camera camera = Camera::Create(1, CameraModelId::kPinhole, 0.82 * width, width, height);
  const auto& phone = dataset.phones[0];
  const int ref = 10;
  cv::Mat truth;
  const dense::StereoView reference =
      MakeView(renderer, camera, phone.cams_from_world[ref], &truth);
  std::vector<dense::StereoView> sources;
  for (const int i : {ref - 2, ref - 1, ref + 1, ref + 2}) {
    sources.push_back(MakeView(renderer, camera, phone.cams_from_world[i], nullptr));
  }
  float depth_min = 1e9f, depth_max = 0.0f;
  for (int y = 0; y < truth.rows; ++y) {
    for (int x = 0; x < truth.cols; ++x) {
      const float d = truth.at<float>(y, x);
      if (d > 0) {
        depth_min = std::min(depth_min, d);
        depth_max = std::max(depth_max, d);
      }
    }
  }
  depth_min *= 0.75f;
  depth_max *= 1.25f;
  const dense::PatchMatchOptions pm;
  Timer timer;
  const dense::DepthNormalMap photometric =
      dense::EstimateDepthMap(reference, sources, depth_min, depth_max, pm);
  const double photometric_s = timer.ElapsedSeconds();
  // The geometric pass needs the sources' maps; estimate them too (not timed per map).
  std::vector<dense::StereoView> with_depth = sources;
  for (size_t s = 0; s < sources.size(); ++s) {
    std::vector<dense::StereoView> others = {reference};
    for (size_t o = 0; o < sources.size(); ++o) {
      if (o != s) others.push_back(sources[o]);
    }
    others.resize(4);
    with_depth[s].depth =
        dense::EstimateDepthMap(sources[s], others, depth_min, depth_max, pm).depth;
  }
  timer.Restart();
  const dense::DepthNormalMap geometric =
      dense::RefineGeometric(reference, with_depth, photometric, depth_min, depth_max, pm);
  const double geometric_s = timer.ElapsedSeconds();
  auto accuracy = [&](const cv::Mat& depth, const char* label) {
    std::vector<float> errors;
    size_t surface = 0;
    for (int y = 0; y < truth.rows; ++y) {
      for (int x = 0; x < truth.cols; ++x) {
        if (truth.at<float>(y, x) <= 0) continue;
        ++surface;
        if (depth.at<float>(y, x) <= 0) continue;
        errors.push_back(std::abs(depth.at<float>(y, x) - truth.at<float>(y, x)) /
                         truth.at<float>(y, x));
      }
    }
    std::sort(errors.begin(), errors.end());
    const size_t within =
        static_cast<size_t>(std::lower_bound(errors.begin(), errors.end(), 0.01f) - errors.begin());
    std::printf("%s: median relative error %.4f %%, %.1f %% of surface pixels within 1 %%\n", label,
                errors.empty() ? 0.0 : 100.0 * errors[errors.size() / 2],
                100.0 * static_cast<double>(within) / static_cast<double>(surface));
  };
  std::printf("%d x %d (%.2f MP), 4 sources: photometric %.2f s, geometric %.2f s, total %.2f s\n",
              width, height, width * height / 1e6, photometric_s, geometric_s,
              photometric_s + geometric_s);
  accuracy(photometric.depth, "photometric");
  accuracy(geometric.depth, "geometric");
  return 0;
}
