// Tests of core/dense: COLMAP dense map files, undistortion, view selection, PatchMatch
// depth maps against the renderer's true depth, the fused cloud against the true surface,
// reruns, cancellation and bad input.
#include <gtest/gtest.h>
#include <sys/resource.h>
#include <unistd.h>

#include <csignal>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <map>
#include <numeric>
#include <set>
#include <sstream>

#include "core/compare/cloud_io.h"
#include "core/compare/spatial_index.h"
#include "core/dense/densify.h"
#include "core/dense/mesh.h"
#include "core/dense/undistortion.h"
#include "core/dense/view_selection.h"
#include "core/scene/colmap_io.h"
#include "core/scene/dense_map_io.h"
#include "core/synthetic/dataset.h"
#include "core/util/check.h"
#include "core/util/file.h"

namespace piazza {
namespace {

namespace fs = std::filesystem;

fs::path TempDir(const std::string& name) {
  const fs::path dir =
      fs::temp_directory_path() / ("piazza_dense_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir;
}

double Percentile(std::vector<double> values, double q) {
  if (values.empty()) return std::numeric_limits<double>::infinity();
  const size_t k = std::min(values.size() - 1, static_cast<size_t>(q * (values.size() - 1)));
  std::nth_element(values.begin(), values.begin() + static_cast<long>(k), values.end());
  return values[k];
}

// Phone cameras scaled to `scale` of their resolution (distortion kept).
Camera ScaleCamera(const Camera& camera, double scale) {
  Camera scaled = camera;
  scaled.width = static_cast<size_t>(std::lround(camera.width * scale));
  scaled.height = static_cast<size_t>(std::lround(camera.height * scale));
  scaled.params[0] *= scale;
  scaled.params[1] *= scale;
  scaled.params[2] *= scale;
  return scaled;
}

// A synthetic capture written as images/NAME with its true model (RADIAL phone cameras).
struct DenseScene {
  synthetic::SyntheticDataset dataset;
  Reconstruction truth;
  fs::path images;
};

DenseScene MakeDenseScene(const fs::path& dir, int phones, int frames, double scale,
                          const std::string& preset = "building") {
  synthetic::SyntheticOptions options;
  options.preset = preset;
  options.seed = 7;
  options.phones.num_phones = phones;
  options.phones.frames_per_phone = frames;
  options.phones.arc_degrees = 150.0;
  DenseScene scene{synthetic::MakeSyntheticDataset(options), {}, dir / "images"};
  for (synthetic::VirtualPhone& phone : scene.dataset.phones) {
    phone.camera = ScaleCamera(phone.camera, scale);
    scene.dataset.truth.GetCamera(phone.camera.camera_id) = phone.camera;
  }
  scene.truth = scene.dataset.truth;
  const synthetic::Renderer renderer(scene.dataset.scene);
  for (const synthetic::SyntheticFrame& frame : scene.dataset.frames) {
    const synthetic::VirtualPhone& phone = scene.dataset.phones[frame.phone];
    const cv::Mat image = renderer.Render(phone.camera, phone.cams_from_world[frame.index]).image;
    const fs::path path = scene.images / frame.name;
    fs::create_directories(path.parent_path());
    cv::imwrite(path.string(), image, {cv::IMWRITE_JPEG_QUALITY, 95});
  }
  return scene;
}

double DistanceToSurface(const synthetic::Scene& scene, const Eigen::Vector3d& p) {
  double best = std::numeric_limits<double>::infinity();
  for (const synthetic::Quad& quad : scene.quads) {
    const Eigen::Vector3d d = p - quad.origin;
    const double s = std::clamp(d.dot(quad.u_axis), 0.0, quad.u_length);
    const double t = std::clamp(d.dot(quad.v_axis), 0.0, quad.v_length);
    best = std::min(best, (p - (quad.origin + s * quad.u_axis + t * quad.v_axis)).norm());
  }
  return best;
}

TEST(DenseMapTest, RoundTripChannelMajorAndErrors) {
  const fs::path dir = TempDir("map");
  DenseMap map(4, 3, 3);
  for (size_t i = 0; i < map.data.size(); ++i) map.data[i] = 0.25f * static_cast<float>(i);
  WriteDenseMap(dir / "n.bin", map);
  const std::string bytes = ReadFileToString(dir / "n.bin");
  ASSERT_EQ(bytes.substr(0, 6), "4&3&3&");
  const DenseMap back = ReadDenseMap(dir / "n.bin");
  EXPECT_EQ(back.data, map.data);
  // Channel-major as COLMAP's mvs::Mat: channel 1 of pixel (row 0, col 1) is value 12 + 1.
  EXPECT_FLOAT_EQ(back.At(0, 1, 1), 0.25f * 13);
  WriteFileAtomic(dir / "short.bin", bytes.substr(0, bytes.size() - 4));
  EXPECT_THROW(ReadDenseMap(dir / "short.bin"), IoError);
  WriteFileAtomic(dir / "header.bin", "4&-3&1&");
  EXPECT_THROW(ReadDenseMap(dir / "header.bin"), IoError);
  WriteFileAtomic(dir / "huge.bin", "100000&100000&3&");
  EXPECT_THROW(ReadDenseMap(dir / "huge.bin"), IoError);
  fs::remove_all(dir);
}

TEST(UndistortionTest, MatchesARenderingThroughThePinholeCamera) {
  synthetic::SyntheticOptions options;
  options.phones.num_phones = 1;
  options.phones.frames_per_phone = 1;
  const synthetic::SyntheticDataset dataset = synthetic::MakeSyntheticDataset(options);
  const Camera camera = ScaleCamera(dataset.phones[0].camera, 0.5);
  ASSERT_NE(camera.params[3], 0.0);  // The phone's lens has distortion.
  const Camera pinhole = dense::UndistortedCamera(camera, 0);
  EXPECT_EQ(pinhole.model_id, CameraModelId::kPinhole);
  EXPECT_EQ(pinhole.width, camera.width);
  const synthetic::Renderer renderer(dataset.scene);
  const Rigid3d& pose = dataset.phones[0].cams_from_world[0];
  synthetic::RenderOptions render;
  render.supersampling = 2;
  const cv::Mat distorted = renderer.Render(camera, pose, render).image;
  const cv::Mat straight = renderer.Render(pinhole, pose, render).image;
  const cv::Mat undistorted = dense::UndistortImage(distorted, camera, pinhole);
  // Compare away from the border (pixels of the straight image outside the lens' view).
  const cv::Rect inner(20, 20, straight.cols - 40, straight.rows - 40);
  cv::Mat a, b;
  cv::cvtColor(undistorted(inner), a, cv::COLOR_BGR2GRAY);
  cv::cvtColor(straight(inner), b, cv::COLOR_BGR2GRAY);
  cv::Mat diff;
  cv::absdiff(a, b, diff);
  const double error = cv::mean(diff)[0];
  EXPECT_LT(error, 4.0);
  // Against the rendering shifted by two pixels the difference is much larger: the
  // comparison can fail.
  cv::Mat gray_shifted;
  cv::cvtColor(straight(inner + cv::Point(2, 0)), gray_shifted, cv::COLOR_BGR2GRAY);
  cv::absdiff(a, gray_shifted, diff);
  EXPECT_GT(cv::mean(diff)[0], 2.0 * error);
  // Scaled: the focal length follows the size.
  const Camera small = dense::UndistortedCamera(camera, 320);
  EXPECT_EQ(std::max(small.width, small.height), 320u);
  EXPECT_NEAR(small.params[0] / camera.params[0], static_cast<double>(small.width) / camera.width,
              1e-12);
  EXPECT_THROW(dense::UndistortImage(distorted, ScaleCamera(camera, 0.5), pinhole), CheckError);
}

// Three phones filming the building, rendered at half resolution, densified once.
// CTest runs every test in a process of its own, so the scene's checks share one test (one
// densification) instead of repeating the run for each.
class DenseSceneTest : public ::testing::Test {
 public:
  static void SetUpTestSuite() {
    dir_ = new fs::path(TempDir("scene"));
    scene_ = new DenseScene(MakeDenseScene(*dir_, 3, 12, 0.35));
    options_ = new dense::DenseOptions();
    summary_ = new dense::DenseSummary(
        dense::Densify(scene_->truth, scene_->images, *dir_ / "dense", *options_));
  }
  static void TearDownTestSuite() {
    // PIAZZA_KEEP_TEST_OUTPUT=1 keeps the workspace for a look at the maps.
    if (std::getenv("PIAZZA_KEEP_TEST_OUTPUT") == nullptr) fs::remove_all(*dir_);
    delete summary_;
    delete options_;
    delete scene_;
    delete dir_;
  }
  static fs::path* dir_;
  static DenseScene* scene_;
  static dense::DenseOptions* options_;
  static dense::DenseSummary* summary_;
};
fs::path* DenseSceneTest::dir_ = nullptr;
DenseScene* DenseSceneTest::scene_ = nullptr;
dense::DenseOptions* DenseSceneTest::options_ = nullptr;
dense::DenseSummary* DenseSceneTest::summary_ = nullptr;

void CheckDepthMapsMatchTheTrueDepth([[maybe_unused]] fs::path* dir_,
                                     [[maybe_unused]] DenseScene* scene_,
                                     [[maybe_unused]] dense::DenseOptions* options_,
                                     [[maybe_unused]] dense::DenseSummary* summary_) {
  const fs::path workspace = *dir_ / "dense";
  const Reconstruction undistorted = ReadColmapModel(workspace / "sparse");
  ASSERT_EQ(undistorted.Images().size(), scene_->truth.Images().size());
  for (const auto& [id, camera] : undistorted.Cameras()) {
    EXPECT_EQ(camera.model_id, CameraModelId::kPinhole);
  }
  ASSERT_EQ(summary_->num_depth_maps, summary_->num_views) << summary_->skipped.size();
  const synthetic::Renderer renderer(scene_->dataset.scene);
  std::vector<double> errors;
  size_t textured = 0, valid = 0;
  double worst_view_valid = 1.0;
  for (const auto& [id, image] : undistorted.Images()) {
    const Camera& camera = undistorted.GetCamera(image.camera_id);
    const cv::Mat truth = renderer.Render(camera, image.cam_from_world).depth;
    const DenseMap map =
        ReadDenseMap(workspace / "stereo/depth_maps" / (image.name + ".geometric.bin"));
    ASSERT_EQ(map.width, truth.cols);
    ASSERT_EQ(map.height, truth.rows);
    cv::Mat gray = cv::imread((workspace / "images" / image.name).string(), cv::IMREAD_GRAYSCALE);
    ASSERT_FALSE(gray.empty());
    gray.convertTo(gray, CV_32F);
    cv::Mat mean, mean_sq;
    cv::blur(gray, mean, cv::Size(7, 7));
    cv::blur(gray.mul(gray), mean_sq, cv::Size(7, 7));
    size_t view_textured = 0, view_valid = 0;
    for (int y = 8; y < truth.rows - 8; ++y) {
      for (int x = 8; x < truth.cols - 8; ++x) {
        const float true_depth = truth.at<float>(y, x);
        if (true_depth <= 0) continue;
        const float variance =
            mean_sq.at<float>(y, x) - mean.at<float>(y, x) * mean.at<float>(y, x);
        if (variance < 9.0f) continue;  // Textured: grey-level std of 3 or more.
        ++view_textured;
        const float depth = map.At(y, x);
        if (depth <= 0) continue;
        ++view_valid;
        errors.push_back(std::abs(depth - true_depth) / true_depth);
      }
    }
    textured += view_textured;
    valid += view_valid;
    if (view_textured > 0) {
      worst_view_valid =
          std::min(worst_view_valid, static_cast<double>(view_valid) / view_textured);
    }
  }
  const double median = Percentile(errors, 0.5);
  const double p95 = Percentile(errors, 0.95);
  const double fraction = static_cast<double>(valid) / static_cast<double>(textured);
  std::printf(
      "depth maps: %zu textured pixels, %.1f %% valid (worst view %.1f %%), relative "
      "error median %.4f %% p95 %.3f %% p99 %.2f %% max %.2f %%\n",
      textured, 100 * fraction, 100 * worst_view_valid, 100 * median, 100 * p95,
      100 * Percentile(errors, 0.99), 100 * Percentile(errors, 1.0));
  EXPECT_LE(median, 0.005);
  EXPECT_LE(p95, 0.03);
  EXPECT_LE(Percentile(errors, 0.99), 0.05);  // The worst percent of pixels, bounded too.
  EXPECT_GE(fraction, 0.80);
}

void CheckFusedCloudLiesOnTheTrueSurfaceAndCoversTheFacades(
    [[maybe_unused]] fs::path* dir_, [[maybe_unused]] DenseScene* scene_,
    [[maybe_unused]] dense::DenseOptions* options_,
    [[maybe_unused]] dense::DenseSummary* summary_) {
  const PointCloud cloud = ReadCloud(summary_->cloud);
  ASSERT_GT(cloud.size(), 10000u);
  ASSERT_TRUE(cloud.HasNormals());
  ASSERT_TRUE(cloud.HasColors());
  const ScalarField* views = cloud.FindField("num_views");
  const ScalarField* devices = cloud.FindField("num_devices");
  ASSERT_NE(views, nullptr);
  ASSERT_NE(devices, nullptr);
  ASSERT_NE(cloud.FindField("confidence"), nullptr);
  const synthetic::Scene& scene = scene_->dataset.scene;
  const double extent = scene.size;
  std::vector<double> distances;
  size_t multi_device = 0;
  for (size_t i = 0; i < cloud.size(); ++i) {
    distances.push_back(DistanceToSurface(scene, cloud.points[i]));
    EXPECT_GE(views->values[i], options_->fusion.min_num_views);
    if (devices->values[i] >= 2) ++multi_device;
  }
  const double median = Percentile(distances, 0.5) / extent;
  const double p90 = Percentile(distances, 0.9) / extent;
  // Completeness over facade samples that at least three views see.
  const Reconstruction& truth = scene_->truth;
  const synthetic::Renderer renderer(scene);
  std::vector<std::pair<const Image*, cv::Mat>> depths;
  for (const auto& [id, image] : truth.Images()) {
    const Camera pinhole = dense::UndistortedCamera(truth.GetCamera(image.camera_id), 0);
    depths.emplace_back(&image, renderer.Render(pinhole, image.cam_from_world).depth);
  }
  const PointCloud samples = scene.SampleSurface(extent / 400.0, 3.0 * scene.subject_radius);
  SpatialIndex index(cloud.points, Eigen::Vector3d::Zero());
  std::vector<int> found;
  size_t seen = 0, covered = 0;
  for (size_t s = 0; s < samples.size(); ++s) {
    if (std::abs(samples.normals[s].z()) > 0.1f) continue;  // Facades only.
    int visible = 0;
    for (const auto& [image, depth] : depths) {
      const Camera pinhole = dense::UndistortedCamera(truth.GetCamera(image->camera_id), 0);
      const Eigen::Vector3d in_cam = image->cam_from_world * samples.points[s];
      if (in_cam.z() <= 0) continue;
      const Eigen::Vector2d xy = pinhole.ImgFromCam(in_cam.hnormalized());
      const int u = static_cast<int>(xy.x()), v = static_cast<int>(xy.y());
      if (u < 8 || v < 8 || u >= depth.cols - 8 || v >= depth.rows - 8) continue;
      if (std::abs(depth.at<float>(v, u) - in_cam.z()) < 0.005 * in_cam.z()) ++visible;
    }
    if (visible < 3) continue;
    ++seen;
    if (index.Radius(samples.points[s], 0.0025 * extent, &found) > 0) ++covered;
  }
  const double completeness = static_cast<double>(covered) / static_cast<double>(seen);
  std::printf(
      "fused: %zu points (%zu from two or more devices), distance to the surface "
      "median %.4f %% p90 %.4f %% p99 %.3f %% max %.3f %% of %.1f m; completeness %.1f %% of %zu "
      "facade samples\n",
      cloud.size(), multi_device, 100 * median, 100 * p90,
      100 * Percentile(distances, 0.99) / extent, 100 * Percentile(distances, 1.0) / extent, extent,
      100 * completeness, seen);
  EXPECT_LE(median, 0.001);
  EXPECT_LE(p90, 0.005);
  EXPECT_LE(Percentile(distances, 0.99) / extent, 0.01);
  EXPECT_GE(completeness, 0.80);
  EXPECT_GT(multi_device, cloud.size() / 20);
}

void CheckWorkspaceIsColmapsLayout([[maybe_unused]] fs::path* dir_,
                                   [[maybe_unused]] DenseScene* scene_,
                                   [[maybe_unused]] dense::DenseOptions* options_,
                                   [[maybe_unused]] dense::DenseSummary* summary_) {
  const fs::path workspace = *dir_ / "dense";
  const std::string cfg = ReadFileToString(workspace / "stereo/patch-match.cfg");
  const std::string fusion = ReadFileToString(workspace / "stereo/fusion.cfg");
  const Reconstruction undistorted = ReadColmapModel(workspace / "sparse");
  for (const auto& [id, image] : undistorted.Images()) {
    const Camera& camera = undistorted.GetCamera(image.camera_id);
    EXPECT_TRUE(fs::exists(workspace / "images" / image.name));
    EXPECT_NE(fusion.find(image.name + "\n"), std::string::npos);
    EXPECT_NE(cfg.find(image.name + "\n"), std::string::npos);
    const DenseMap normals =
        ReadDenseMap(workspace / "stereo/normal_maps" / (image.name + ".geometric.bin"));
    EXPECT_EQ(normals.channels, 3);
    // Normals are unit vectors facing the camera where there is a depth.
    const DenseMap depth =
        ReadDenseMap(workspace / "stereo/depth_maps" / (image.name + ".geometric.bin"));
    size_t checked = 0;
    for (int y = 0; y < depth.height; y += 7) {
      for (int x = 0; x < depth.width; x += 7) {
        if (depth.At(y, x) <= 0) continue;
        const Eigen::Vector3f n(normals.At(y, x, 0), normals.At(y, x, 1), normals.At(y, x, 2));
        EXPECT_NEAR(n.norm(), 1.0f, 1e-3f);
        const Eigen::Vector2d uv = camera.CamFromImg(Eigen::Vector2d(x + 0.5, y + 0.5));
        EXPECT_LT(n.dot(Eigen::Vector3f(uv.x(), uv.y(), 1.0f)), 0.0f);
        ++checked;
      }
    }
    EXPECT_GT(checked, 0u);
  }
}

// COLMAP's own fusion reads Piazza's workspace (maps, model, images) and agrees with
// Piazza's fusion at the same minimum number of views.
void CheckColmapFusesPiazzasWorkspace([[maybe_unused]] fs::path* dir_,
                                      [[maybe_unused]] DenseScene* scene_,
                                      [[maybe_unused]] dense::DenseOptions* options_,
                                      [[maybe_unused]] dense::DenseSummary* summary_) {
  const std::string colmap = PIAZZA_COLMAP_EXECUTABLE;
  if (colmap.empty() || colmap.ends_with("NOTFOUND")) {
    std::printf("colmap not installed: the interoperability check is skipped\n");
    return;
  }
  const fs::path workspace = *dir_ / "dense";
  const fs::path output = *dir_ / "colmap_fused.ply";
  const std::string command = colmap + " stereo_fusion --workspace_path " + workspace.string() +
                              " --input_type geometric --output_path " + output.string() +
                              " --StereoFusion.min_num_pixels " +
                              std::to_string(options_->fusion.min_num_views) + " > " +
                              (*dir_ / "colmap.log").string() + " 2>&1";
  ASSERT_EQ(std::system(command.c_str()), 0) << ReadFileToString(*dir_ / "colmap.log");
  const PointCloud theirs = ReadCloud(output);
  const PointCloud ours = ReadCloud(summary_->cloud);
  const double ratio = static_cast<double>(theirs.size()) / static_cast<double>(ours.size());
  SpatialIndex index(ours.points, Eigen::Vector3d::Zero());
  std::vector<int> nearest;
  std::vector<float> squared;
  std::vector<double> distances;
  for (const Eigen::Vector3d& point : theirs.points) {
    ASSERT_EQ(index.Nearest(point, 1, &nearest, &squared), 1u);
    distances.push_back(std::sqrt(squared[0]));
  }
  const double extent = scene_->dataset.scene.size;
  const double median = Percentile(distances, 0.5) / extent;
  std::printf(
      "colmap stereo_fusion: %zu points, Piazza %zu (ratio %.2f); median distance "
      "%.4f %% of the extent\n",
      theirs.size(), ours.size(), ratio, 100 * median);
  EXPECT_GE(ratio, 0.5);
  EXPECT_LE(ratio, 2.0);
  EXPECT_LT(median, 0.002);
}

void CheckRerunReusesEveryMap([[maybe_unused]] fs::path* dir_, [[maybe_unused]] DenseScene* scene_,
                              [[maybe_unused]] dense::DenseOptions* options_,
                              [[maybe_unused]] dense::DenseSummary* summary_) {
  const dense::DenseSummary again =
      dense::Densify(scene_->truth, scene_->images, *dir_ / "dense", *options_);
  EXPECT_EQ(again.num_reused, summary_->num_depth_maps);
  EXPECT_EQ(again.num_points, summary_->num_points);
  EXPECT_LT(again.seconds, 0.5 * summary_->seconds);
}

TEST_F(DenseSceneTest, DepthMapsCloudWorkspaceInteropAndRerun) {
  const auto run = [](const char* what, auto check) {
    SCOPED_TRACE(what);
    check(dir_, scene_, options_, summary_);
  };
  run("depth maps against the true depth", CheckDepthMapsMatchTheTrueDepth);
  run("fused cloud against the true surface",
      CheckFusedCloudLiesOnTheTrueSurfaceAndCoversTheFacades);
  run("COLMAP's workspace layout", CheckWorkspaceIsColmapsLayout);
  run("colmap stereo_fusion on the workspace", CheckColmapFusesPiazzasWorkspace);
  run("a rerun reuses every map", CheckRerunReusesEveryMap);
}

TEST(DenseTest, BadInputIsRefusedWithTheReason) {
  const fs::path dir = TempDir("bad");
  DenseScene scene = MakeDenseScene(dir, 1, 3, 0.25);
  dense::DenseOptions options;
  // A missing image: the error names it.
  const std::string name = scene.truth.Images().begin()->second.name;
  fs::rename(scene.images / name, dir / "moved.jpg");
  try {
    dense::Densify(scene.truth, scene.images, dir / "ws", options);
    ADD_FAILURE() << "a missing image was accepted";
  } catch (const IoError& error) {
    EXPECT_NE(std::string(error.what()).find(name), std::string::npos) << error.what();
  }
  // An image of another size than its camera.
  cv::Mat small = cv::imread((dir / "moved.jpg").string());
  cv::resize(small, small, cv::Size(small.cols / 2, small.rows / 2));
  cv::imwrite((scene.images / name).string(), small);
  try {
    dense::Densify(scene.truth, scene.images, dir / "ws", options);
    ADD_FAILURE() << "an image of the wrong size was accepted";
  } catch (const IoError& error) {
    EXPECT_NE(std::string(error.what()).find("but its camera"), std::string::npos) << error.what();
  }
  // Unreadable bytes.
  WriteFileAtomic(scene.images / name, "not an image");
  EXPECT_THROW(dense::Densify(scene.truth, scene.images, dir / "ws", options), IoError);
  // Fewer than two registered views.
  Reconstruction one = scene.truth;
  for (auto& [id, image] : one.Images()) {
    if (id != one.Images().begin()->first) one.GetImage(id).registered = false;
  }
  EXPECT_THROW(dense::Densify(one, scene.images, dir / "ws", options), CheckError);
  EXPECT_FALSE(fs::exists(dir / "ws" / "dense.ply"));
  fs::remove_all(dir);
}

TEST(DenseTest, CancelStopsAndKeepsFinishedMaps) {
  const fs::path dir = TempDir("cancel");
  DenseScene scene = MakeDenseScene(dir, 1, 4, 0.25);
  dense::DenseOptions options;
  CancelToken token;
  size_t maps_done = 0;
  Progress progress(
      [&](const ProgressEvent& event) {
        if (event.stage == "photometric depth maps" && event.done >= 2) {
          maps_done = event.done;
          token.Cancel();
        }
      },
      token);
  EXPECT_THROW(dense::Densify(scene.truth, scene.images, dir / "ws", options, progress), Cancelled);
  EXPECT_GE(maps_done, 2u);
  EXPECT_FALSE(fs::exists(dir / "ws" / "dense.ply"));
  size_t finished = 0;
  for (const auto& entry : fs::recursive_directory_iterator(dir / "ws" / "stereo" / "depth_maps")) {
    if (entry.path().string().ends_with(".photometric.bin")) ++finished;
  }
  EXPECT_GE(finished, 2u);
  fs::remove_all(dir);
}

// The source lists of stereo/patch-match.cfg, by reference view.
std::map<std::string, std::vector<std::string>> ReadSources(const fs::path& workspace) {
  std::map<std::string, std::vector<std::string>> sources;
  std::istringstream in(ReadFileToString(workspace / "stereo" / "patch-match.cfg"));
  std::string name, list;
  while (std::getline(in, name) && std::getline(in, list)) {
    std::vector<std::string>& names = sources[name];
    std::istringstream items(list);
    std::string item;
    while (std::getline(items, item, ','))
      names.push_back(item.substr(item.find_first_not_of(' ')));
  }
  return sources;
}

// The views whose maps of the next pass depend on `changed`: those and their users.
std::set<std::string> WithUsers(const std::map<std::string, std::vector<std::string>>& sources,
                                const std::set<std::string>& changed) {
  std::set<std::string> result = changed;
  for (const auto& [view, list] : sources) {
    for (const std::string& source : list) {
      if (changed.count(source)) result.insert(view);
    }
  }
  return result;
}

void Rotate(Image* image, double degrees) {
  image->cam_from_world.rotation =
      Eigen::Quaterniond(Eigen::AngleAxisd(degrees * M_PI / 180.0, Eigen::Vector3d::UnitY())) *
      image->cam_from_world.rotation;
}

// A rerun on a model where one view moved by 2 degrees and the others by far less than a
// pixel recomputes that view and the views that use it, pass by pass, and nothing else; a
// third run recomputes nothing; in live mode a view that moved waits for the next run.
TEST(DenseTest, RerunRecomputesOnlyTheMapsAMovedViewAffects) {
  const fs::path dir = TempDir("reuse");
  DenseScene scene = MakeDenseScene(dir, 1, 10, 0.25);
  dense::DenseOptions options;
  options.selection.max_source_views = 3;
  const fs::path workspace = dir / "ws";
  const dense::DenseSummary first = dense::Densify(scene.truth, scene.images, workspace, options);
  ASSERT_GE(first.num_depth_maps, 8u);
  EXPECT_EQ(first.num_photometric_computed, first.num_depth_maps);
  EXPECT_EQ(first.num_filtered_computed, first.num_depth_maps);
  const auto sources_before = ReadSources(workspace);

  Reconstruction moved = scene.truth;
  std::vector<image_t> ids;
  for (const auto& [id, image] : moved.Images()) ids.push_back(id);
  const image_t target = ids[ids.size() / 2];
  for (const image_t id : ids) Rotate(&moved.GetImage(id), id == target ? 2.0 : 1e-6);
  const std::string target_name = moved.GetImage(target).name;
  const dense::DenseSummary second = dense::Densify(moved, scene.images, workspace, options);
  const auto sources_after = ReadSources(workspace);
  ASSERT_EQ(second.num_depth_maps, first.num_depth_maps);
  // Expected: the moved view, the views with it as a source, and any whose list changed;
  // then each pass adds the views that use one recomputed in the pass before.
  std::set<std::string> photometric = WithUsers(sources_after, {target_name});
  for (const auto& [view, list] : sources_after) {
    if (sources_before.count(view) == 0 || sources_before.at(view) != list)
      photometric.insert(view);
  }
  const std::set<std::string> raw = WithUsers(sources_after, photometric);
  const std::set<std::string> filtered = WithUsers(sources_after, raw);
  std::printf("moved 1 of %zu views: recomputed %zu photometric, %zu geometric, %zu filtered\n",
              second.num_depth_maps, second.num_photometric_computed, second.num_geometric_computed,
              second.num_filtered_computed);
  EXPECT_EQ(second.num_photometric_computed, photometric.size());
  EXPECT_EQ(second.num_geometric_computed, raw.size());
  EXPECT_EQ(second.num_filtered_computed, filtered.size());
  EXPECT_LT(second.num_photometric_computed, second.num_depth_maps);  // Something was kept.
  EXPECT_GT(second.num_points, 0u);

  const dense::DenseSummary third = dense::Densify(moved, scene.images, workspace, options);
  EXPECT_EQ(
      third.num_photometric_computed + third.num_geometric_computed + third.num_filtered_computed,
      0u);
  EXPECT_EQ(third.num_reused, third.num_depth_maps);
  EXPECT_EQ(third.num_points, second.num_points);

  // Live mode: the view that moved again sits this run out, then joins.
  options.only_settled = true;
  Rotate(&moved.GetImage(target), -2.0);
  const dense::DenseSummary waiting = dense::Densify(moved, scene.images, workspace, options);
  EXPECT_EQ(waiting.num_unsettled, 1u);
  EXPECT_EQ(waiting.num_depth_maps, first.num_depth_maps - 1);
  EXPECT_EQ(ReadSources(workspace).count(target_name), 0u);
  const dense::DenseSummary joined = dense::Densify(moved, scene.images, workspace, options);
  EXPECT_EQ(joined.num_unsettled, 0u);
  EXPECT_EQ(joined.num_depth_maps, first.num_depth_maps);
  fs::remove_all(dir);
}

// A disk that fills up (here: a file size limit, so writes fail with EFBIG as with ENOSPC)
// while the cloud is written: a clear error naming the file, no partial dense.ply and no
// temporary file left behind; a map write fails the same way.
TEST(DenseTest, AFullDiskIsAClearErrorAndLeavesNoPartialFile) {
  const fs::path dir = TempDir("full");
  DenseScene scene = MakeDenseScene(dir, 1, 4, 0.25);
  dense::DenseOptions options;
  const fs::path workspace = dir / "ws";
  const dense::DenseSummary summary = dense::Densify(scene.truth, scene.images, workspace, options);
  const uintmax_t cloud_bytes = fs::file_size(summary.cloud);
  fs::remove(summary.cloud);
  uintmax_t largest_other = 0;  // The rerun rewrites the images and the sparse model.
  for (const auto& entry : fs::recursive_directory_iterator(workspace)) {
    if (entry.is_regular_file() && entry.path().string().find("_maps") == std::string::npos &&
        entry.path().string().find("/raw/") == std::string::npos) {
      largest_other = std::max(largest_other, entry.file_size());
    }
  }
  const uintmax_t limit = cloud_bytes / 2;
  ASSERT_GT(limit, largest_other) << "the cloud is too small for this test";

  rlimit saved{};
  ASSERT_EQ(::getrlimit(RLIMIT_FSIZE, &saved), 0);
  const auto previous_handler = std::signal(SIGXFSZ, SIG_IGN);
  rlimit limited = saved;
  limited.rlim_cur = static_cast<rlim_t>(limit);
  ASSERT_EQ(::setrlimit(RLIMIT_FSIZE, &limited), 0);
  std::string cloud_error, map_error;
  try {
    dense::Densify(scene.truth, scene.images, workspace, options);
  } catch (const IoError& error) {
    cloud_error = error.what();
  }
  try {
    WriteDenseMap(dir / "big.bin", DenseMap(1024, static_cast<int>(limit / 4096) + 8, 1));
  } catch (const IoError& error) {
    map_error = error.what();
  }
  ::setrlimit(RLIMIT_FSIZE, &saved);
  std::signal(SIGXFSZ, previous_handler);

  EXPECT_NE(cloud_error.find("dense.ply"), std::string::npos) << cloud_error;
  EXPECT_NE(cloud_error.find("too large"), std::string::npos) << cloud_error;  // EFBIG.
  EXPECT_FALSE(fs::exists(summary.cloud));
  EXPECT_NE(map_error.find("big.bin"), std::string::npos) << map_error;
  EXPECT_FALSE(fs::exists(dir / "big.bin"));
  for (const auto& entry : fs::recursive_directory_iterator(dir)) {
    EXPECT_EQ(entry.path().filename().string().find(".tmp"), std::string::npos)
        << "left behind: " << entry.path();
  }
  // With room again the same call finishes, reusing every map.
  const dense::DenseSummary again = dense::Densify(scene.truth, scene.images, workspace, options);
  EXPECT_EQ(again.num_reused, again.num_depth_maps);
  EXPECT_EQ(again.num_points, summary.num_points);
  fs::remove_all(dir);
}

// Poisson on samples of a hemisphere (outward normals): the mesh lies on the sphere, and
// trimming removes the surface Poisson invents over the open side.
TEST(MeshTest, PoissonOnAHemisphereIsTrimmedToTheSamples) {
  PointCloud cloud;
  const double radius = 2.0;
  const Eigen::Vector3d center(500.0, -300.0, 40.0);  // Away from the origin on purpose.
  for (int i = 0; i < 120; ++i) {
    for (int j = 0; j < 240; ++j) {
      const double theta = 0.5 * M_PI * (i + 0.5) / 120.0;  // Upper half only.
      const double phi = 2.0 * M_PI * j / 240.0;
      const Eigen::Vector3d n(std::sin(theta) * std::cos(phi), std::sin(theta) * std::sin(phi),
                              std::cos(theta));
      cloud.points.push_back(center + radius * n);
      cloud.normals.push_back(n.cast<float>());
      cloud.colors.push_back({200, 100, static_cast<uint8_t>(i)});
    }
  }
  dense::MeshOptions options;
  options.depth = 7;
  dense::MeshSummary summary;
  const dense::Mesh mesh = dense::PoissonMesh(cloud, options, &summary);
  ASSERT_GT(mesh.faces.size(), 1000u);
  ASSERT_EQ(mesh.colors.size(), mesh.vertices.size());
  double worst = 0.0, lowest = 1e9;
  for (const Eigen::Vector3d& v : mesh.vertices) {
    worst = std::max(worst, std::abs((v - center).norm() - radius));
    lowest = std::min(lowest, v.z() - center.z());
  }
  std::printf(
      "hemisphere mesh: %zu of %zu Poisson vertices kept, worst radial error %.4f, "
      "lowest %.3f\n",
      mesh.vertices.size(), summary.poisson_vertices, worst, lowest);
  EXPECT_LT(worst, 0.02 * radius);
  EXPECT_GT(lowest, -0.1 * radius);  // Nothing left far below the samples.
  EXPECT_LT(mesh.vertices.size(), summary.poisson_vertices);
  for (const auto& face : mesh.faces) {
    for (const int v : face) ASSERT_LT(static_cast<size_t>(v), mesh.vertices.size());
  }
  const fs::path dir = TempDir("mesh");
  dense::WriteMeshPly(dir / "mesh.ply", mesh);
  const std::string bytes = ReadFileToString(dir / "mesh.ply");
  EXPECT_NE(bytes.find("element face " + std::to_string(mesh.faces.size())), std::string::npos);
  fs::remove_all(dir);
  PointCloud bare = cloud;
  bare.normals.clear();
  EXPECT_THROW(dense::PoissonMesh(bare, options), CheckError);
}

TEST(ViewSelectionTest, SourcesShareThePointsAndTheRangeHoldsTheDepths) {
  synthetic::SyntheticOptions options;
  options.phones.frames_per_phone = 8;
  const synthetic::SyntheticDataset dataset = synthetic::MakeSyntheticDataset(options);
  dense::ViewSelectionOptions selection_options;
  const std::vector<dense::ViewSelection> selections =
      dense::SelectViews(dataset.truth, selection_options);
  ASSERT_EQ(selections.size(), dataset.truth.Images().size());
  size_t usable = 0;
  for (const dense::ViewSelection& selection : selections) {
    if (!selection.usable) {
      EXPECT_FALSE(selection.reason.empty());
      continue;
    }
    ++usable;
    EXPECT_GE(selection.sources.size(), 2u);
    EXPECT_LE(selection.sources.size(), 5u);
    EXPECT_TRUE(std::is_sorted(selection.scores.rbegin(), selection.scores.rend()));
    const Image& image = dataset.truth.GetImage(selection.image_id);
    for (const image_t source : selection.sources) EXPECT_NE(source, selection.image_id);
    // The range is the 1st to 99th percentile with a margin: nearly every point is inside.
    size_t inside = 0, total = 0;
    for (const Point2D& point : image.points2D) {
      if (!point.HasPoint3D()) continue;
      const double depth =
          (image.cam_from_world * dataset.truth.GetPoint3D(point.point3D_id).xyz).z();
      ++total;
      if (depth >= selection.depth_min && depth <= selection.depth_max) ++inside;
    }
    EXPECT_GE(static_cast<double>(inside), 0.98 * static_cast<double>(total));
  }
  EXPECT_GE(usable, selections.size() * 9 / 10);
}

}  // namespace
}  // namespace piazza
