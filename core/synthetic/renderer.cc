#include "core/synthetic/renderer.h"

#include <opencv2/imgproc.hpp>

#include <cmath>
#include <random>

#include "core/util/check.h"
#include "core/util/thread_pool.h"

namespace piazza::synthetic {

// Unit viewing rays in the camera frame for every (sub)pixel, computed once per camera:
// undistortion is iterative and the same for every frame of a phone.
struct Renderer::RayMap {
  int samples = 1;
  size_t width = 0;
  size_t height = 0;
  std::vector<Eigen::Vector3f> rays;   // Row-major, samples^2 per pixel.
  std::vector<float> footprint_scale;  // Per pixel: pixel size / distance, radians-ish.
};

Renderer::Renderer(Scene scene) : scene_(std::move(scene)) {}

std::shared_ptr<const Renderer::RayMap> Renderer::RaysFor(const Camera& camera,
                                                          int supersampling) const {
  const RayKey key{camera.model_id, camera.width, camera.height, supersampling, camera.params};
  {
    std::lock_guard lock(cache_mutex_);
    const auto it = ray_cache_.find(key);
    if (it != ray_cache_.end()) return it->second;
  }
  auto map = std::make_shared<RayMap>();
  map->samples = supersampling;
  map->width = camera.width;
  map->height = camera.height;
  const size_t per_pixel = static_cast<size_t>(supersampling * supersampling);
  map->rays.resize(camera.width * camera.height * per_pixel);
  map->footprint_scale.resize(camera.width * camera.height);
  ThreadPool::Shared().ParallelFor(0, camera.height, [&](size_t y) {
    for (size_t x = 0; x < camera.width; ++x) {
      const size_t pixel = y * camera.width + x;
      for (int sy = 0; sy < supersampling; ++sy) {
        for (int sx = 0; sx < supersampling; ++sx) {
          const Eigen::Vector2d xy(static_cast<double>(x) + (sx + 0.5) / supersampling,
                                   static_cast<double>(y) + (sy + 0.5) / supersampling);
          const Eigen::Vector2d uv = camera.CamFromImg(xy);
          map->rays[pixel * per_pixel + sy * supersampling + sx] =
              uv.homogeneous().normalized().cast<float>();
        }
      }
      // Angular size of the pixel: distance between the rays of neighbouring pixels.
      const Eigen::Vector2d uv0 = camera.CamFromImg({x + 0.0, y + 0.5});
      const Eigen::Vector2d uv1 = camera.CamFromImg({x + 1.0, y + 0.5});
      map->footprint_scale[pixel] =
          static_cast<float>((uv1 - uv0).norm() / std::sqrt(1.0 + uv0.squaredNorm()));
    }
  });
  std::lock_guard lock(cache_mutex_);
  ray_cache_[key] = map;
  return map;
}

void Renderer::RenderPass(const Camera& camera, const Rigid3d& cam_from_world, int supersampling,
                          cv::Mat* color, cv::Mat* depth) const {
  const std::shared_ptr<const RayMap> rays = RaysFor(camera, supersampling);
  const Eigen::Matrix3d world_from_cam = cam_from_world.rotation.conjugate().toRotationMatrix();
  const Eigen::Vector3d center = ProjectionCenter(cam_from_world);
  const size_t per_pixel = static_cast<size_t>(supersampling * supersampling);
  *color = cv::Mat(static_cast<int>(camera.height), static_cast<int>(camera.width), CV_32FC3);
  if (depth) {
    *depth = cv::Mat(static_cast<int>(camera.height), static_cast<int>(camera.width), CV_32FC1);
  }
  ThreadPool::Shared().ParallelFor(0, camera.height, [&](size_t y) {
    auto* color_row = color->ptr<cv::Vec3f>(static_cast<int>(y));
    float* depth_row = depth ? depth->ptr<float>(static_cast<int>(y)) : nullptr;
    for (size_t x = 0; x < camera.width; ++x) {
      const size_t pixel = y * camera.width + x;
      Eigen::Vector3f sum = Eigen::Vector3f::Zero();
      float pixel_depth = 0.0f;
      for (size_t k = 0; k < per_pixel; ++k) {
        const Eigen::Vector3d ray_in_cam = rays->rays[pixel * per_pixel + k].cast<double>();
        const Eigen::Vector3d direction = world_from_cam * ray_in_cam;
        const std::optional<RayHit> hit = scene_.Intersect(center, direction);
        if (!hit) {
          // Sky: a smooth, featureless gradient by elevation.
          const float elevation = static_cast<float>(std::clamp(direction.z(), -1.0, 1.0));
          sum += Eigen::Vector3f(0.62f, 0.74f, 0.9f) * (1.0f - 0.3f * elevation);
          continue;
        }
        const double cos_incidence =
            std::max(0.15, std::abs(scene_.quads[hit->quad].Normal().dot(direction)));
        const double footprint =
            hit->distance * rays->footprint_scale[pixel] / (cos_incidence * supersampling);
        sum += scene_.Shade(*hit, footprint);
        if (k == (per_pixel - 1) / 2 || pixel_depth == 0.0f) {
          pixel_depth = static_cast<float>(hit->distance * ray_in_cam.z());
        }
      }
      sum /= static_cast<float>(per_pixel);
      // OpenCV order: BGR.
      color_row[x] = cv::Vec3f(sum.z(), sum.y(), sum.x());
      if (depth_row) depth_row[x] = pixel_depth;
    }
  });
}

RenderedFrame Renderer::Render(const Camera& camera, const Rigid3d& cam_from_world,
                               const RenderOptions& options) const {
  PZ_CHECK(options.Check()) << "invalid render options";
  PZ_CHECK(camera.IsValid()) << "invalid camera";
  RenderedFrame frame;
  cv::Mat color;
  RenderPass(camera, cam_from_world, options.supersampling, &color, &frame.depth);
  if (options.blur_end_cam_from_world) {
    // Mean over poses interpolated along the exposure (slerp for rotation, lerp for centre).
    const Rigid3d& end = *options.blur_end_cam_from_world;
    const Eigen::Vector3d c0 = ProjectionCenter(cam_from_world);
    const Eigen::Vector3d c1 = ProjectionCenter(end);
    for (int i = 1; i < options.blur_samples; ++i) {
      const double a = static_cast<double>(i) / (options.blur_samples - 1);
      Rigid3d pose;
      pose.rotation = cam_from_world.rotation.slerp(a, end.rotation);
      pose.translation = -(pose.rotation * ((1 - a) * c0 + a * c1));
      cv::Mat sample;
      RenderPass(camera, pose, options.supersampling, &sample, nullptr);
      color += sample;
    }
    color /= static_cast<double>(options.blur_samples);
  }
  // Colours are display-referred already; to 8 bits (with optional sensor noise first).
  color *= 255.0;
  if (options.noise_sigma > 0) {
    cv::Mat noise(color.size(), color.type());
    cv::RNG rng(options.noise_seed);
    rng.fill(noise, cv::RNG::NORMAL, 0.0, options.noise_sigma);
    color += noise;
  }
  color.convertTo(frame.image, CV_8UC3);
  return frame;
}

}  // namespace piazza::synthetic
