#pragma once
// CPU ray-casting renderer for synthetic scenes: images through a real camera model
// (including radial distortion), with the true depth of every pixel. No GPU needed; rows are
// rendered in parallel on the shared thread pool.

#include <opencv2/core.hpp>

#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <tuple>
#include <vector>

#include "core/geometry/rigid3.h"
#include "core/scene/camera.h"
#include "core/synthetic/scene.h"

namespace piazza::synthetic {

struct RenderOptions {
  // Samples per pixel along each axis (1 = one ray through the pixel centre).
  int supersampling = 1;
  // Pose at the end of the exposure; when set, the frame is the mean of `blur_samples`
  // renders along the way from cam_from_world to this pose (motion blur). The depth map is
  // that of the start pose.
  std::optional<Rigid3d> blur_end_cam_from_world;
  int blur_samples = 8;
  // Standard deviation of Gaussian sensor noise, in 8-bit grey levels (0 = none).
  double noise_sigma = 0.0;
  uint32_t noise_seed = 1;
  bool Check() const { return supersampling >= 1 && blur_samples >= 2 && noise_sigma >= 0; }
};

struct RenderedFrame {
  cv::Mat image;  // CV_8UC3, BGR (OpenCV's order), camera.width x camera.height.
  cv::Mat depth;  // CV_32FC1: z of the surface in the camera frame (metres); 0 for sky.
};

class Renderer {
 public:
  explicit Renderer(Scene scene);
  const Scene& scene() const { return scene_; }

  // Renders `camera` at pose cam_from_world. Thread-safe.
  RenderedFrame Render(const Camera& camera, const Rigid3d& cam_from_world,
                       const RenderOptions& options = {}) const;

 private:
  struct RayMap;
  std::shared_ptr<const RayMap> RaysFor(const Camera& camera, int supersampling) const;
  void RenderPass(const Camera& camera, const Rigid3d& cam_from_world, int supersampling,
                  cv::Mat* color, cv::Mat* depth) const;

  Scene scene_;
  mutable std::mutex cache_mutex_;
  // What determines the rays: model, size, supersampling and parameters.
  using RayKey = std::tuple<CameraModelId, size_t, size_t, int, std::vector<double>>;
  mutable std::map<RayKey, std::shared_ptr<const RayMap>> ray_cache_;
};

}  // namespace piazza::synthetic
