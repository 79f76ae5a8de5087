#include "core/synthetic/dataset.h"

#include <nlohmann/json.hpp>

#include <cmath>
#include <cstring>
#include <fstream>
#include <random>
#include <sstream>

#include "core/image/codec.h"
#include "core/scene/colmap_io.h"
#include "core/scene/dense_map_io.h"
#include "core/scene/ply_io.h"
#include "core/util/check.h"
#include "core/util/file.h"
#include "core/util/timer.h"

namespace piazza::synthetic {
namespace {

namespace fs = std::filesystem;

std::string FrameName(int phone, int index) {
  char name[64];
  std::snprintf(name, sizeof(name), "phone%d/frame_%04d.jpg", phone + 1, index);
  return name;
}

// Picks `count` random points on the quads near the focus, area-weighted.
std::vector<std::pair<Eigen::Vector3d, Eigen::Vector3f>> SampleRandomSurfacePoints(
    const Scene& scene, int count, double max_range, std::mt19937& rng) {
  std::vector<double> areas;
  for (const Quad& quad : scene.quads) {
    // Clip the ground's contribution to the range around the focus.
    areas.push_back(std::min(quad.Area(), 4.0 * max_range * max_range));
  }
  std::discrete_distribution<int> pick_quad(areas.begin(), areas.end());
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  std::vector<std::pair<Eigen::Vector3d, Eigen::Vector3f>> points;
  int attempts = 0;
  while (static_cast<int>(points.size()) < count && attempts < 20 * count) {
    ++attempts;
    const int quad_index = pick_quad(rng);
    const Quad& quad = scene.quads[quad_index];
    const double s = unit(rng) * quad.u_length;
    const double t = unit(rng) * quad.v_length;
    const Eigen::Vector3d point = quad.origin + s * quad.u_axis + t * quad.v_axis;
    if ((point - scene.focus).head<2>().norm() > max_range) continue;
    points.emplace_back(point, scene.Albedo(quad_index, s, t, 0.0));
  }
  return points;
}

std::array<uint8_t, 3> ToRgb8(const Eigen::Vector3f& color) {
  std::array<uint8_t, 3> rgb{};
  for (int c = 0; c < 3; ++c) {
    rgb[c] = static_cast<uint8_t>(std::lround(255.0f * std::clamp(color[c], 0.0f, 1.0f)));
  }
  return rgb;
}

}  // namespace

bool SyntheticOptions::Check() const {
  return phones.Check() && render.Check() && num_truth_points >= 0 && surface_spacing >= 0 &&
         jpeg_quality >= 1 && jpeg_quality <= 100;
}

SyntheticDataset MakeSyntheticDataset(const SyntheticOptions& options) {
  PZ_CHECK(options.Check()) << "invalid synthetic dataset options";
  SyntheticDataset dataset;
  dataset.options = options;
  dataset.scene = MakeScene(options.preset, options.seed);
  PhoneOptions phone_options = options.phones;
  phone_options.seed = options.seed * 7919u + 13u;
  dataset.phones = MakePhones(dataset.scene, phone_options);

  Reconstruction& truth = dataset.truth;
  image_t next_image_id = 1;
  for (size_t p = 0; p < dataset.phones.size(); ++p) {
    const VirtualPhone& phone = dataset.phones[p];
    truth.AddDevice(phone.device);
    truth.AddCamera(phone.camera);
    for (size_t f = 0; f < phone.cams_from_world.size(); ++f) {
      Image image;
      image.image_id = next_image_id++;
      image.name = FrameName(static_cast<int>(p), static_cast<int>(f));
      image.camera_id = phone.camera.camera_id;
      image.cam_from_world = phone.cams_from_world[f];
      image.registered = true;
      image.device_id = phone.device.device_id;
      image.session_id = 1;
      image.capture_time = phone.capture_times[f];
      dataset.frames.push_back(
          {image.image_id, static_cast<int>(p), static_cast<int>(f), image.name});
      truth.AddImage(std::move(image));
    }
  }

  // True points: random surface samples, observed (as exact projections) in every frame
  // that sees them unoccluded; kept when seen by at least two frames.
  std::mt19937 rng(options.seed * 104729u + 7u);
  const double max_range = 3.0 * dataset.scene.subject_radius;
  for (const auto& [point, color] :
       SampleRandomSurfacePoints(dataset.scene, options.num_truth_points, max_range, rng)) {
    std::vector<std::pair<image_t, Eigen::Vector2d>> observations;
    for (const auto& [image_id, image] : truth.Images()) {
      const Camera& camera = truth.GetCamera(image.camera_id);
      const Eigen::Vector3d in_cam = image.cam_from_world * point;
      if (in_cam.z() <= 0) continue;
      const Eigen::Vector2d xy = camera.ImgFromCam(in_cam.hnormalized());
      if (xy.x() < 0.5 || xy.y() < 0.5 || xy.x() > camera.width - 0.5 ||
          xy.y() > camera.height - 0.5) {
        continue;
      }
      const Eigen::Vector3d center = image.ProjectionCenter();
      const double distance = (point - center).norm();
      const std::optional<RayHit> hit =
          dataset.scene.Intersect(center, (point - center) / distance);
      if (!hit || std::abs(hit->distance - distance) > 1e-6 * (1.0 + distance)) continue;
      observations.emplace_back(image_id, xy);
    }
    if (observations.size() < 2) continue;
    std::vector<TrackElement> track;
    for (const auto& [image_id, xy] : observations) {
      Image& image = truth.GetImage(image_id);
      image.points2D.push_back({xy, kInvalidPoint3DId});
      track.push_back({image_id, static_cast<point2D_t>(image.points2D.size() - 1)});
    }
    truth.AddPoint3D(point, std::move(track), ToRgb8(color));
  }
  truth.UpdatePointErrors();
  return dataset;
}

void WriteDepthMap(const fs::path& path, const cv::Mat& depth) {
  PZ_CHECK_EQ(depth.type(), CV_32FC1);
  DenseMap map(depth.cols, depth.rows, 1);
  for (int y = 0; y < depth.rows; ++y) {
    std::memcpy(&map.At(y, 0), depth.ptr<float>(y), sizeof(float) * depth.cols);
  }
  WriteDenseMap(path, map);
}

cv::Mat ReadDepthMap(const fs::path& path) {
  DenseMap map = ReadDenseMap(path);
  if (map.channels != 1) throw IoError(path, "a depth map has one channel");
  cv::Mat depth(map.height, map.width, CV_32FC1);
  std::memcpy(depth.data, map.data.data(), sizeof(float) * map.data.size());
  return depth;
}

bool EnsureDemoScene(const fs::path& dir, const Progress& progress) {
  if (fs::is_regular_file(dir / "scene.json") && DetectModelFormat(dir / "sparse")) return false;
  WriteSyntheticDataset(MakeSyntheticDataset(SyntheticOptions{}), dir, progress);
  return true;
}

WriteSummary WriteSyntheticDataset(const SyntheticDataset& dataset, const fs::path& dir,
                                   const Progress& progress) {
  const SyntheticOptions& options = dataset.options;
  EnsureDirectory(dir);
  WriteSummary summary;
  const Renderer renderer(dataset.scene);

  std::ostringstream frames_csv;
  frames_csv.precision(9);
  frames_csv << "name,device_id,manufacturer,model,os,capture_time_s,gravity_x,gravity_y,"
                "gravity_z\n";
  progress.BeginStage("rendering frames", dataset.frames.size());
  Timer render_timer;
  for (const SyntheticFrame& frame : dataset.frames) {
    progress.ThrowIfCancelled();
    const VirtualPhone& phone = dataset.phones[frame.phone];
    const Rigid3d& pose = phone.cams_from_world[frame.index];
    const RenderedFrame rendered = renderer.Render(phone.camera, pose, options.render);

    std::vector<uint8_t> jpeg = EncodeJpeg(rendered.image, options.jpeg_quality);
    const fs::path image_path = dir / "images" / frame.name;
    EnsureDirectory(image_path.parent_path());
    WriteFileAtomic(image_path,
                    std::string_view(reinterpret_cast<const char*>(jpeg.data()), jpeg.size()));
    if (options.write_depth) {
      const fs::path depth_path = dir / "depth" / (frame.name + ".bin");
      EnsureDirectory(depth_path.parent_path());
      WriteDepthMap(depth_path, rendered.depth);
    }
    if (options.write_blurred) {
      // Blur along part of the way to the neighbouring frame's pose: a fast pan.
      const int count = static_cast<int>(phone.cams_from_world.size());
      const int neighbour =
          frame.index + 1 < count ? frame.index + 1 : std::max(frame.index - 1, 0);
      const Rigid3d& end = phone.cams_from_world[neighbour];
      Rigid3d partial;
      partial.rotation = pose.rotation.slerp(0.35, end.rotation);
      partial.translation =
          -(partial.rotation * (0.65 * ProjectionCenter(pose) + 0.35 * ProjectionCenter(end)));
      RenderOptions blur = options.render;
      blur.blur_end_cam_from_world = partial;
      const RenderedFrame blurred = renderer.Render(phone.camera, pose, blur);
      jpeg = EncodeJpeg(blurred.image, options.jpeg_quality);
      const fs::path blurred_path = dir / "blurred" / frame.name;
      EnsureDirectory(blurred_path.parent_path());
      WriteFileAtomic(blurred_path,
                      std::string_view(reinterpret_cast<const char*>(jpeg.data()), jpeg.size()));
    }
    const Eigen::Vector3d& gravity = phone.gravity_in_cam[frame.index];
    frames_csv << frame.name << "," << phone.device.device_id << "," << phone.device.manufacturer
               << "," << phone.device.model << "," << phone.device.os << ","
               << phone.capture_times[frame.index] << "," << gravity.x() << "," << gravity.y()
               << "," << gravity.z() << "\n";
    ++summary.num_frames;
    progress.Advance();
  }
  summary.render_seconds = render_timer.ElapsedSeconds();
  progress.EndStage();

  progress.BeginStage("writing truth", 3);
  WriteColmapModel(dataset.truth, dir / "sparse", ModelFormat::kBinary);
  progress.Advance();
  const double spacing =
      options.surface_spacing > 0 ? options.surface_spacing : dataset.scene.size / 200.0;
  const PointCloud surface =
      dataset.scene.SampleSurface(spacing, 3.0 * dataset.scene.subject_radius);
  WritePly(dir / "surface.ply", surface, PlyFormat::kBinaryLittleEndian, true);
  summary.num_surface_points = surface.size();
  progress.Advance();
  WriteFileAtomic(dir / "frames.csv", frames_csv.str());

  nlohmann::json scene_json = {
      {"format", "piazza-synthetic"},
      {"version", 1},
      {"preset", options.preset},
      {"seed", options.seed},
      {"scene_size_m", dataset.scene.size},
      {"subject_radius_m", dataset.scene.subject_radius},
      {"focus", {dataset.scene.focus.x(), dataset.scene.focus.y(), dataset.scene.focus.z()}},
      {"num_phones", dataset.phones.size()},
      {"frames_per_phone", options.phones.frames_per_phone},
      {"surface_spacing_m", spacing},
  };
  WriteFileAtomic(dir / "scene.json", scene_json.dump(2) + "\n");
  progress.EndStage();
  return summary;
}

}  // namespace piazza::synthetic
