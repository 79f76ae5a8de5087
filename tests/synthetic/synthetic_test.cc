#include <gtest/gtest.h>
#include <unistd.h>

#include <opencv2/calib3d.hpp>
#include <opencv2/features2d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <filesystem>

#include "core/scene/colmap_io.h"
#include "core/scene/ply_io.h"
#include "core/synthetic/dataset.h"
#include "core/util/check.h"
#include "core/util/file.h"

namespace piazza::synthetic {
namespace {

namespace fs = std::filesystem;

SyntheticOptions SmallOptions(const std::string& preset = "building") {
  SyntheticOptions options;
  options.preset = preset;
  options.seed = 3;
  options.phones.num_phones = 3;
  options.phones.frames_per_phone = 6;
  options.num_truth_points = 1500;
  return options;
}

double Median(std::vector<double> values) {
  std::nth_element(values.begin(), values.begin() + values.size() / 2, values.end());
  return values[values.size() / 2];
}

TEST(SyntheticSceneTest, PresetsAndUnknownPreset) {
  for (const std::string& preset : ScenePresets()) {
    const Scene scene = MakeScene(preset, 1);
    EXPECT_GE(scene.quads.size(), 6u) << preset;
    EXPECT_GT(scene.size, 0.0);
  }
  EXPECT_THROW(MakeScene("castle", 1), CheckError);
}

TEST(SyntheticSceneTest, RayHitsTheNearestSurface) {
  const Scene scene = MakeScene("building", 1);
  // Straight down from 20 m above the building centre: the roof at 9 m, 11 m away.
  const auto roof = scene.Intersect({0, 0, 20}, {0, 0, -1});
  ASSERT_TRUE(roof.has_value());
  EXPECT_NEAR(roof->distance, 11.0, 1e-9);
  EXPECT_EQ(scene.quads[roof->quad].name, "building/top");
  // Horizontally towards the south facade (y = -4) from y = -20 at 2 m height.
  const auto facade = scene.Intersect({0, -20, 2}, {0, 1, 0});
  ASSERT_TRUE(facade.has_value());
  EXPECT_NEAR(facade->distance, 16.0, 1e-9);
  EXPECT_EQ(scene.quads[facade->quad].name, "building/south");
  // Upwards: sky.
  EXPECT_FALSE(scene.Intersect({0, -20, 2}, {0, 0, 1}).has_value());
}

TEST(SyntheticSceneTest, SurfaceSamplesLieOnTheScene) {
  const Scene scene = MakeScene("object", 2);
  const PointCloud cloud = scene.SampleSurface(0.02, 3 * scene.subject_radius);
  ASSERT_GT(cloud.size(), 1000u);
  ASSERT_EQ(cloud.normals.size(), cloud.size());
  for (size_t i = 0; i < cloud.size(); i += 97) {
    // A ray arriving against the normal hits the sample itself.
    const Eigen::Vector3d normal = cloud.normals[i].cast<double>();
    const auto hit = scene.Intersect(cloud.points[i] + 0.01 * normal, -normal);
    ASSERT_TRUE(hit.has_value());
    EXPECT_NEAR(hit->distance, 0.01, 1e-9);
  }
}

TEST(VirtualPhonesTest, DifferentIntrinsicsOrientationsAndPosesLookingAtTheSubject) {
  const Scene scene = MakeScene("building", 1);
  PhoneOptions options;
  options.num_phones = 3;
  options.frames_per_phone = 10;
  const std::vector<VirtualPhone> phones = MakePhones(scene, options);
  ASSERT_EQ(phones.size(), 3u);
  bool portrait = false, landscape = false;
  for (const VirtualPhone& phone : phones) {
    portrait |= phone.camera.height > phone.camera.width;
    landscape |= phone.camera.width > phone.camera.height;
    EXPECT_EQ(phone.camera.model_id, CameraModelId::kRadial);
    EXPECT_NE(phone.camera.params[3], 0.0);  // Radial distortion present.
    for (size_t f = 0; f < phone.cams_from_world.size(); ++f) {
      const Eigen::Vector3d focus_in_cam = phone.cams_from_world[f] * scene.focus;
      ASSERT_GT(focus_in_cam.z(), 0);
      const Eigen::Vector2d xy = phone.camera.ImgFromCam(focus_in_cam.hnormalized());
      EXPECT_GT(xy.x(), 0);
      EXPECT_LT(xy.x(), phone.camera.width);
      EXPECT_GT(xy.y(), 0);
      EXPECT_LT(xy.y(), phone.camera.height);
      // Gravity points down in the world.
      const Eigen::Vector3d down =
          phone.cams_from_world[f].rotation.conjugate() * phone.gravity_in_cam[f];
      EXPECT_LT((down - Eigen::Vector3d(0, 0, -1)).norm(), 1e-9);
    }
  }
  EXPECT_TRUE(portrait);
  EXPECT_TRUE(landscape);
  EXPECT_NE(phones[0].camera.params[0], phones[1].camera.params[0]);
}

TEST(RendererTest, DeterministicFromTheSeed) {
  const Scene scene = MakeScene("object", 5);
  const std::vector<VirtualPhone> phones = MakePhones(scene, PhoneOptions{});
  const Renderer renderer(scene);
  const RenderedFrame a = renderer.Render(phones[0].camera, phones[0].cams_from_world[0]);
  const RenderedFrame b = renderer.Render(phones[0].camera, phones[0].cams_from_world[0]);
  EXPECT_EQ(cv::norm(a.image, b.image, cv::NORM_INF), 0.0);
  const Renderer other(MakeScene("object", 6));
  const RenderedFrame c = other.Render(phones[0].camera, phones[0].cams_from_world[0]);
  EXPECT_GT(cv::norm(a.image, c.image, cv::NORM_L1) / a.image.total(), 5.0);
}

TEST(RendererTest, TruePointsLandOnPixelsWhoseDepthMatches) {
  const SyntheticDataset dataset = MakeSyntheticDataset(SmallOptions());
  const Renderer renderer(dataset.scene);
  std::vector<double> relative_errors;
  for (const SyntheticFrame& frame : dataset.frames) {
    if (frame.index % 3 != 0) continue;
    const Image& image = dataset.truth.GetImage(frame.image_id);
    const Camera& camera = dataset.truth.GetCamera(image.camera_id);
    const RenderedFrame rendered = renderer.Render(camera, image.cam_from_world);
    ASSERT_EQ(rendered.depth.cols, static_cast<int>(camera.width));
    for (const Point2D& point2D : image.points2D) {
      ASSERT_TRUE(point2D.HasPoint3D());
      const Eigen::Vector3d in_cam =
          image.cam_from_world * dataset.truth.GetPoint3D(point2D.point3D_id).xyz;
      // Inverse depth is an affine function of the pixel on a plane: interpolate it
      // bilinearly between the four pixel centres around the point (centres at +0.5).
      const double fx = point2D.xy.x() - 0.5;
      const double fy = point2D.xy.y() - 0.5;
      const int x0 = std::clamp(static_cast<int>(std::floor(fx)), 0, rendered.depth.cols - 2);
      const int y0 = std::clamp(static_cast<int>(std::floor(fy)), 0, rendered.depth.rows - 2);
      const double ax = std::clamp(fx - x0, 0.0, 1.0);
      const double ay = std::clamp(fy - y0, 0.0, 1.0);
      auto inverse = [&](int x, int y) { return 1.0 / rendered.depth.at<float>(y, x); };
      const double inverse_depth =
          (1 - ay) * ((1 - ax) * inverse(x0, y0) + ax * inverse(x0 + 1, y0)) +
          ay * ((1 - ax) * inverse(x0, y0 + 1) + ax * inverse(x0 + 1, y0 + 1));
      const double depth = 1.0 / inverse_depth;
      relative_errors.push_back(std::abs(depth - in_cam.z()) / in_cam.z());
    }
  }
  ASSERT_GT(relative_errors.size(), 500u);
  // Exact on planes up to float precision; only points within a pixel of a depth edge (a
  // silhouette) mix two surfaces.
  EXPECT_LT(Median(relative_errors), 1e-5);
  const size_t close = std::count_if(relative_errors.begin(), relative_errors.end(),
                                     [](double e) { return e < 1e-3; });
  EXPECT_GT(static_cast<double>(close) / relative_errors.size(), 0.97);
}

TEST(RendererTest, TexturesGiveManyCorrectSiftMatches) {
  // Consecutive frames of a phone filming at the pace of a video selection: 5 degrees apart.
  const Scene scene = MakeScene("building", 3);
  PhoneOptions phone_options;
  phone_options.frames_per_phone = 41;
  const std::vector<VirtualPhone> phones = MakePhones(scene, phone_options);
  const Renderer renderer(scene);
  const VirtualPhone& phone = phones[0];
  const RenderedFrame a = renderer.Render(phone.camera, phone.cams_from_world[10]);
  const RenderedFrame b = renderer.Render(phone.camera, phone.cams_from_world[11]);
  cv::Mat grey_a, grey_b;
  cv::cvtColor(a.image, grey_a, cv::COLOR_BGR2GRAY);
  cv::cvtColor(b.image, grey_b, cv::COLOR_BGR2GRAY);

  auto sift = cv::SIFT::create(4000);
  std::vector<cv::KeyPoint> keys_a, keys_b;
  cv::Mat desc_a, desc_b;
  sift->detectAndCompute(grey_a, cv::noArray(), keys_a, desc_a);
  sift->detectAndCompute(grey_b, cv::noArray(), keys_b, desc_b);
  EXPECT_GT(keys_a.size(), 800u);  // Sky and distant ground carry no features.
  auto orb = cv::ORB::create(3000);
  std::vector<cv::KeyPoint> orb_keys;
  orb->detect(grey_a, orb_keys);
  EXPECT_GT(orb_keys.size(), 1500u);

  cv::BFMatcher matcher(cv::NORM_L2);
  std::vector<std::vector<cv::DMatch>> knn;
  matcher.knnMatch(desc_a, desc_b, knn, 2);
  // Check each ratio-test match against the true geometry: its epipolar distance under the
  // true relative pose, in undistorted normalised coordinates scaled to pixels.
  const Rigid3d b_from_a = phone.cams_from_world[11] * phone.cams_from_world[10].Inverse();
  Eigen::Matrix3d t_cross;
  const Eigen::Vector3d t = b_from_a.translation;
  t_cross << 0, -t.z(), t.y(), t.z(), 0, -t.x(), -t.y(), t.x(), 0;
  const Eigen::Matrix3d essential = t_cross * b_from_a.rotation.toRotationMatrix();
  const double focal = phone.camera.params[0];
  size_t matches = 0, correct = 0;
  for (const auto& pair : knn) {
    if (pair.size() < 2 || pair[0].distance > 0.8 * pair[1].distance) continue;
    ++matches;
    const cv::Point2f pa = keys_a[pair[0].queryIdx].pt;
    const cv::Point2f pb = keys_b[pair[0].trainIdx].pt;
    const Eigen::Vector3d xa = phone.camera.CamFromImg({pa.x + 0.5, pa.y + 0.5}).homogeneous();
    const Eigen::Vector3d xb = phone.camera.CamFromImg({pb.x + 0.5, pb.y + 0.5}).homogeneous();
    const Eigen::Vector3d line = essential * xa;
    const double distance_px = focal * std::abs(xb.dot(line)) / line.head<2>().norm();
    correct += distance_px < 2.0 ? 1 : 0;
  }
  EXPECT_GT(matches, 300u);
  // Repeated windows and bricks and T-junctions at silhouettes give some wrong matches, as
  // real facades do; geometric verification has to remove them.
  EXPECT_GT(static_cast<double>(correct) / matches, 0.8);
}

TEST(RendererTest, MotionBlurLowersSharpness) {
  const Scene scene = MakeScene("building", 1);
  const std::vector<VirtualPhone> phones = MakePhones(scene, PhoneOptions{});
  const VirtualPhone& phone = phones[0];
  const Renderer renderer(scene);
  RenderOptions blur;
  Rigid3d end = phone.cams_from_world[0];
  end.rotation =
      (Eigen::Quaterniond(Eigen::AngleAxisd(0.02, Eigen::Vector3d::UnitY())) * end.rotation)
          .normalized();
  blur.blur_end_cam_from_world = end;
  auto sharpness = [](const cv::Mat& image) {
    cv::Mat grey, laplacian;
    cv::cvtColor(image, grey, cv::COLOR_BGR2GRAY);
    cv::Laplacian(grey, laplacian, CV_64F);
    cv::Scalar mean, stddev;
    cv::meanStdDev(laplacian, mean, stddev);
    return stddev[0] * stddev[0];
  };
  const double sharp = sharpness(renderer.Render(phone.camera, phone.cams_from_world[0]).image);
  const double blurred =
      sharpness(renderer.Render(phone.camera, phone.cams_from_world[0], blur).image);
  EXPECT_LT(blurred, 0.5 * sharp);
}

TEST(SyntheticDatasetTest, TruthIsConsistentAndExact) {
  const SyntheticDataset dataset = MakeSyntheticDataset(SmallOptions("object"));
  const Reconstruction& truth = dataset.truth;
  EXPECT_NO_THROW(truth.CheckConsistency());
  const ModelStatistics stats = truth.Statistics();
  EXPECT_EQ(stats.num_cameras, 3u);
  EXPECT_EQ(stats.num_registered_images, 18u);
  EXPECT_EQ(truth.Devices().size(), 3u);
  EXPECT_GT(stats.num_points3D, 500u);
  EXPECT_GT(stats.mean_track_length, 3.0);
  EXPECT_LT(stats.mean_reprojection_error, 1e-6);
  for (const auto& [id, image] : truth.Images()) {
    EXPECT_GT(image.points2D.size(), 50u) << image.name;
    EXPECT_NE(image.device_id, kInvalidDeviceId);
  }
}

TEST(SyntheticDatasetTest, WritesEverythingAndHonoursCancel) {
  SyntheticOptions options = SmallOptions("object");
  options.phones.num_phones = 2;
  options.phones.frames_per_phone = 2;
  options.write_blurred = true;
  const SyntheticDataset dataset = MakeSyntheticDataset(options);
  const fs::path dir =
      fs::temp_directory_path() / ("piazza_synthetic_write_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  size_t events = 0;
  const Progress progress([&](const ProgressEvent&) { ++events; }, CancelToken());
  const WriteSummary summary = WriteSyntheticDataset(dataset, dir, progress);
  EXPECT_EQ(summary.num_frames, 4u);
  EXPECT_GT(events, 4u);
  for (const SyntheticFrame& frame : dataset.frames) {
    const cv::Mat image = cv::imread((dir / "images" / frame.name).string());
    ASSERT_FALSE(image.empty()) << frame.name;
    EXPECT_FALSE(cv::imread((dir / "blurred" / frame.name).string()).empty());
    const cv::Mat depth = ReadDepthMap(dir / "depth" / (frame.name + ".bin"));
    EXPECT_EQ(depth.size(), image.size());
  }
  const Reconstruction model = ReadColmapModel(dir / "sparse");
  EXPECT_EQ(model.Statistics().num_points3D, dataset.truth.Statistics().num_points3D);
  EXPECT_EQ(model.Devices().size(), 2u);
  EXPECT_EQ(ReadPly(dir / "surface.ply").size(), summary.num_surface_points);
  EXPECT_TRUE(fs::exists(dir / "frames.csv"));
  EXPECT_TRUE(fs::exists(dir / "scene.json"));

  CancelToken token;
  token.Cancel();
  EXPECT_THROW(WriteSyntheticDataset(dataset, dir / "cancelled", Progress({}, token)), Cancelled);
  fs::remove_all(dir);
}

TEST(DepthMapTest, RoundTripAndErrors) {
  cv::Mat depth(3, 4, CV_32FC1);
  for (int i = 0; i < 12; ++i) depth.at<float>(i / 4, i % 4) = 0.5f * i;
  const fs::path path =
      fs::temp_directory_path() / ("piazza_depth_" + std::to_string(::getpid()) + ".bin");
  WriteDepthMap(path, depth);
  EXPECT_EQ(cv::norm(ReadDepthMap(path), depth, cv::NORM_INF), 0.0);
  std::string data = ReadFileToString(path);
  WriteFileAtomic(path, data.substr(0, data.size() - 1));
  EXPECT_THROW(ReadDepthMap(path), IoError);
  WriteFileAtomic(path, "4&x&1&");
  EXPECT_THROW(ReadDepthMap(path), IoError);
  fs::remove(path);
}

}  // namespace
}  // namespace piazza::synthetic
