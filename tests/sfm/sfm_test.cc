#include <gtest/gtest.h>

#include <opencv2/imgcodecs.hpp>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <memory>
#include <optional>
#include <random>
#include <sstream>
#include <thread>

#include <ceres/gradient_checker.h>
#include <opencv2/core.hpp>

#include "core/scene/colmap_io.h"
#include "core/scene/model_comparison.h"
#include "core/sfm/absolute_pose.h"
#include "core/sfm/bundle_adjustment.h"
#include "core/sfm/descriptor_cache.h"
#include "core/sfm/incremental_mapper.h"
#include "core/sfm/reprojection_cost.h"
#include "core/sfm/streaming_reconstructor.h"
#include "core/synthetic/dataset.h"
#include "core/synthetic/phones.h"
#include "core/util/check.h"
#include "core/util/file.h"
#include "core/util/logging.h"
#include "tests/scene/test_paths.h"
#include "tests/sfm/sfm_test_util.h"

namespace piazza {
namespace {

using piazza::testing::CompareToTruth;
using piazza::testing::PoseErrors;

// PIAZZA_LOG_LEVEL=debug shows the engine's decisions while a test runs.
[[maybe_unused]] const bool kLoggingConfigured = [] {
  if (const char* level = std::getenv("PIAZZA_LOG_LEVEL")) InitLogging(level);
  return true;
}();

std::map<std::string, Rigid3d> TruePoses(const Reconstruction& truth) {
  std::map<std::string, Rigid3d> poses;
  for (const auto& [id, image] : truth.Images()) poses[image.name] = image.cam_from_world;
  return poses;
}

// Bundle adjustment recovers a perturbed truth: poses, points and the focal lengths.
TEST(BundleAdjustmentTest, RecoversPerturbedSyntheticModel) {
  synthetic::SyntheticOptions options;
  options.preset = "object";
  options.phones.num_phones = 2;
  options.phones.frames_per_phone = 8;
  options.num_truth_points = 800;
  const synthetic::SyntheticDataset dataset = synthetic::MakeSyntheticDataset(options);
  Reconstruction model = dataset.truth;
  std::mt19937 rng(1);
  std::normal_distribution<double> noise(0.0, 1.0);
  const double scale = dataset.scene.size;
  for (const auto& [id, point] : dataset.truth.Points3D()) {
    model.GetPoint3D(id).xyz += 0.005 * scale * Eigen::Vector3d(noise(rng), noise(rng), noise(rng));
  }
  image_t first = kInvalidImageId, second = kInvalidImageId;
  for (const auto& [id, image] : dataset.truth.Images()) {
    if (first == kInvalidImageId) {
      first = id;
      continue;
    }
    if (second == kInvalidImageId) {
      second = id;
      continue;
    }
    Image& perturbed = model.GetImage(id);
    perturbed.cam_from_world.rotation =
        (Eigen::Quaterniond(Eigen::AngleAxisd(0.01 * noise(rng), Eigen::Vector3d::UnitY())) *
         perturbed.cam_from_world.rotation)
            .normalized();
    perturbed.cam_from_world.translation +=
        0.003 * scale * Eigen::Vector3d(noise(rng), noise(rng), noise(rng));
  }
  for (const auto& [id, camera] : dataset.truth.Cameras()) model.GetCamera(id).params[0] *= 1.03;

  BundleAdjustmentConfig config;
  for (const auto& [id, image] : model.Images()) config.AddImage(id);
  config.FixGauge(first, second);
  BundleAdjustmentOptions ba;
  ba.loss = BundleAdjustmentOptions::Loss::kTrivial;
  const BundleAdjustmentSummary summary = RunBundleAdjustment(ba, config, &model);
  ASSERT_TRUE(summary.usable) << summary.message;
  EXPECT_GT(summary.initial_rms_px, 5.0);
  EXPECT_LT(summary.final_rms_px, 1e-3);
  for (const auto& [id, camera] : dataset.truth.Cameras()) {
    EXPECT_NEAR(model.GetCamera(id).params[0] / camera.params[0], 1.0, 1e-5);
  }
  const PoseErrors errors = CompareToTruth(model, TruePoses(dataset.truth));
  EXPECT_LT(errors.max_rotation_deg, 1e-3);
  EXPECT_LT(errors.max_center_error, 1e-5 * scale);
}

// The evidence for distortion against an analytic case: n observations at half the
// half-diagonal and n at the corner. First term: 1 / sqrt(n (S6 - S4^2 / S2)) with S2 = 1.25,
// S4 = 1.0625, S6 = 1.015625 per pair. Two radii cannot fix a third term; one radius cannot
// tell the first from the focal length.
TEST(BundleAdjustmentTest, RadialEvidenceMatchesTheAnalyticCase) {
  RadialEvidence two_radii;
  for (int i = 0; i < 100; ++i) {
    two_radii.Add(0.5);
    two_radii.Add(1.0);
  }
  EXPECT_NEAR(two_radii.FirstTermUncertainty(),
              1.0 / std::sqrt(100 * (1.015625 - 1.0625 * 1.0625 / 1.25)), 1e-9);
  EXPECT_GT(two_radii.SecondTermUncertainty(), 1e3);  // Singular up to rounding.
  // With the focal length held, the u column drops out: 1 / sqrt(n S6) for the first term,
  // 1 / sqrt(n (S10 - S8^2 / S6)) for the second (S8 = 1.00390625, S10 = 1.0009765625).
  EXPECT_NEAR(two_radii.FirstTermUncertaintyFocalHeld(), 1.0 / std::sqrt(100 * 1.015625), 1e-9);
  EXPECT_NEAR(two_radii.SecondTermUncertaintyFocalHeld(),
              1.0 / std::sqrt(100 * (1.0009765625 - 1.00390625 * 1.00390625 / 1.015625)), 1e-9);
  RadialEvidence one_radius;
  for (int i = 0; i < 100; ++i) one_radius.Add(0.7);
  EXPECT_GT(one_radius.FirstTermUncertainty(), 1e3);
  // One radius tells the first term from nothing else once the focal length is held.
  EXPECT_NEAR(one_radius.FirstTermUncertaintyFocalHeld(), 1.0 / std::sqrt(100 * std::pow(0.7, 6)),
              1e-9);
  EXPECT_TRUE(std::isinf(RadialEvidence().FirstTermUncertainty()));
  // Spread out to the corners, both terms are fixed; near the centre only, neither.
  RadialEvidence spread, centre;
  for (int i = 0; i <= 20000; ++i) {
    spread.Add(i / 20000.0);
    centre.Add(0.45 * i / 20000.0);
  }
  EXPECT_NEAR(spread.FirstTermUncertainty(), 0.0467, 0.001);  // As computed in Python.
  EXPECT_NEAR(spread.SecondTermUncertainty(), 0.184, 0.002);
  const BundleAdjustmentOptions defaults;
  EXPECT_LT(spread.SecondTermUncertainty(), defaults.max_distortion_uncertainty);
  EXPECT_GT(centre.FirstTermUncertainty(), defaults.max_distortion_uncertainty);
  EXPECT_GT(centre.SecondTermUncertainty(), 5.0);
}

// The evidence for the principal point: `num_images` cameras on an arc of `arc_deg` around a
// cloud of 800 points (distance 10, the cloud filling the view), each looking at its
// centre through a `width` x `height` view with focal length `focal_px`; a camera sees the
// points that fall in its view within `max_radius_share` of the half-diagonal. `copies`
// independent such scenes (own cameras, own points, one calibration group) are summed.
// Poses, points and the focal length are eliminated. Observations near the centre of a
// narrow view barely tell a shifted principal point from a turn of every camera; a phone's
// wide view does.
double PrincipalPointUncertainty(int num_images, double focal_px, double width, double height,
                                 double max_radius_share = 1.0, double arc_deg = 40.0,
                                 double elevation_deg = 10.0, int copies = 1) {
  std::vector<image_t> images;
  for (int i = 0; i < num_images * copies; ++i) images.push_back(static_cast<image_t>(i));
  PrincipalPointEvidence evidence(images, {1}, /*focal_length_free=*/true);
  const double distance = 10.0;
  const double half_size = 0.5 * distance * width / focal_px;
  std::mt19937 random(7);
  std::uniform_real_distribution<double> coordinate(-half_size, half_size);
  std::vector<Eigen::Vector3d> points(800);
  for (Eigen::Vector3d& point : points) {
    point = Eigen::Vector3d(coordinate(random), coordinate(random), coordinate(random));
  }
  struct Pose {
    Eigen::Matrix3d rotation;
    Eigen::Vector3d centre;
  };
  std::vector<Pose> poses;
  for (int i = 0; i < num_images; ++i) {
    const double angle =
        (num_images == 1 ? 0.0 : arc_deg * (i / (num_images - 1.0) - 0.5)) * M_PI / 180.0;
    const double elevation = (i % 2 == 0 ? 1.0 : -1.0) * elevation_deg * M_PI / 180.0;
    const Eigen::Vector3d centre =
        distance * Eigen::Vector3d(std::sin(angle) * std::cos(elevation), std::sin(elevation),
                                   -std::cos(angle) * std::cos(elevation));
    const Eigen::Vector3d z = -centre.normalized();
    const Eigen::Vector3d x = Eigen::Vector3d::UnitY().cross(z).normalized();
    Pose& pose = poses.emplace_back();
    pose.rotation.row(0) = x;
    pose.rotation.row(1) = z.cross(x);
    pose.rotation.row(2) = z;
    pose.centre = centre;
  }
  const double max_radius = max_radius_share * 0.5 * std::hypot(width, height);
  std::vector<PrincipalPointEvidence::View> views;
  for (int copy = 0; copy < copies; ++copy) {
    for (const Eigen::Vector3d& point : points) {
      views.clear();
      for (int i = 0; i < num_images; ++i) {
        const Eigen::Vector3d in_camera = poses[i].rotation * (point - poses[i].centre);
        const Eigen::Vector2d centred = focal_px * in_camera.head<2>() / in_camera.z();
        if (std::abs(centred.x()) > width / 2 || std::abs(centred.y()) > height / 2 ||
            centred.norm() > max_radius) {
          continue;
        }
        PrincipalPointEvidence::View& view = views.emplace_back();
        view.image_id = static_cast<image_t>(copy * num_images + i);
        view.camera_id = 1;
        view.rotation = poses[i].rotation;
        view.point_in_camera = in_camera;
        view.focal_px = focal_px;
      }
      evidence.AddPoint(views);
    }
  }
  return evidence.Uncertainties().at(1);
}

TEST(BundleAdjustmentTest, PrincipalPointEvidenceTellsWideViewsFromNarrowOnes) {
  const BundleAdjustmentOptions defaults;
  // A phone's video frame (1280 x 720, focal 0.82 x the width) and the temple's camera
  // (640 x 480, focal 2.4 x the width), each with 20 images on a 40 deg arc, at heights
  // alternating +-10 deg.
  const double phone = PrincipalPointUncertainty(20, 1049.6, 1280, 720);
  const double temple = PrincipalPointUncertainty(20, 1520.4, 640, 480);
  // The phone's frames seen only within a fifth of the half-diagonal of the centre.
  const double phone_centre = PrincipalPointUncertainty(20, 1049.6, 1280, 720, 0.2);
  // Every camera at one height, turned about one axis (a critical motion for
  // self-calibration: the points move with the principal point and the turns).
  const double phone_one_axis = PrincipalPointUncertainty(20, 1049.6, 1280, 720, 1.0, 40.0, 0.0);
  std::printf(
      "principal point uncertainty: phone %.4f, temple %.4f, phone's centre %.4f, phone about "
      "one axis %.4f\n",
      phone, temple, phone_centre, phone_one_axis);
  // Twice the scene, 1 / sqrt(2) the uncertainty (the gauge of each copy damped alike).
  EXPECT_NEAR(PrincipalPointUncertainty(20, 1049.6, 1280, 720, 1.0, 40.0, 10.0, 2),
              phone / std::sqrt(2.0), 1e-3 * phone);
  EXPECT_LT(phone, defaults.max_principal_point_uncertainty);
  EXPECT_LT(temple, defaults.max_principal_point_uncertainty);
  EXPECT_GT(temple, 2.0 * phone);
  EXPECT_GT(phone_centre, defaults.max_principal_point_uncertainty);
  EXPECT_GT(phone_one_axis, 10.0 * defaults.max_principal_point_uncertainty);
}

// The distortion tests' model: the synthetic building walk's truth with every camera's
// distortion set to (k1, k2), the observations projected through it with 0.3 px of noise,
// those beyond `max_radius` of the half-diagonal from the principal point taken out. The
// start: focal lengths 3 % long, no distortion, points and poses true.
struct DistortionScene {
  Reconstruction truth;
  Reconstruction start;
  image_t first = kInvalidImageId;
  image_t second = kInvalidImageId;
};
DistortionScene MakeDistortionScene(double k1, double k2, double max_radius) {
  synthetic::SyntheticOptions options;
  options.phones.num_phones = 1;
  options.phones.frames_per_phone = 40;
  options.num_truth_points = 8000;
  DistortionScene scene;
  scene.truth = synthetic::MakeSyntheticDataset(options).truth;
  std::mt19937 rng(3);
  std::normal_distribution<double> noise(0.0, 0.3);
  for (const auto& [id, camera] : scene.truth.Cameras()) {
    Camera& lens = scene.truth.GetCamera(id);
    PZ_CHECK(lens.model_id == CameraModelId::kRadial) << "the phones' model changed";
    lens.params[3] = k1;
    lens.params[4] = k2;
  }
  std::vector<std::pair<image_t, point2D_t>> outside;
  for (const auto& [image_id, image_const] : scene.truth.Images()) {
    Image& image = scene.truth.GetImage(image_id);
    const Camera& camera = scene.truth.GetCamera(image.camera_id);
    const Eigen::Vector2d centre(camera.PrincipalPointX(), camera.PrincipalPointY());
    const double half_diagonal =
        0.5 * std::hypot(static_cast<double>(camera.width), static_cast<double>(camera.height));
    for (point2D_t idx = 0; idx < image.points2D.size(); ++idx) {
      Point2D& point2D = image.points2D[idx];
      if (!point2D.HasPoint3D()) continue;
      const Eigen::Vector3d in_cam =
          image.cam_from_world * scene.truth.GetPoint3D(point2D.point3D_id).xyz;
      point2D.xy =
          camera.ImgFromCam(in_cam.hnormalized()) + Eigen::Vector2d(noise(rng), noise(rng));
      if ((point2D.xy - centre).norm() > max_radius * half_diagonal) {
        outside.emplace_back(image_id, idx);
      }
    }
  }
  for (const auto& [image_id, idx] : outside) {
    if (scene.truth.GetImage(image_id).points2D[idx].HasPoint3D()) {
      scene.truth.DeleteObservation(image_id, idx);
    }
  }
  scene.start = scene.truth;
  for (const auto& [id, camera] : scene.truth.Cameras()) {
    Camera& lens = scene.start.GetCamera(id);
    lens.params[0] *= 1.03;
    lens.params[3] = lens.params[4] = 0.0;
  }
  for (const auto& [id, image] : scene.truth.Images()) {
    if (scene.first == kInvalidImageId) {
      scene.first = id;
    } else if (scene.second == kInvalidImageId) {
      scene.second = id;
    }
  }
  return scene;
}

// Adjusts every image and point of `scene.start` (gauge on its first two images).
Reconstruction AdjustDistortionScene(const DistortionScene& scene,
                                     const BundleAdjustmentOptions& options) {
  Reconstruction model = scene.start;
  BundleAdjustmentConfig config;
  for (const auto& [id, image] : model.Images()) config.AddImage(id);
  config.FixGauge(scene.first, scene.second);
  const BundleAdjustmentSummary summary = RunBundleAdjustment(options, config, &model);
  PZ_CHECK(summary.usable) << summary.message;
  return model;
}

// The evidence the scene's observations hold for its (single) camera's distortion.
RadialEvidence EvidenceOf(const Reconstruction& model) {
  RadialEvidence evidence;
  for (const auto& [id, image] : model.Images()) {
    const Camera& camera = model.GetCamera(image.camera_id);
    const Eigen::Vector2d centre(camera.PrincipalPointX(), camera.PrincipalPointY());
    const double half_diagonal =
        0.5 * std::hypot(static_cast<double>(camera.width), static_cast<double>(camera.height));
    for (const Point2D& point2D : image.points2D) {
      if (point2D.HasPoint3D()) evidence.Add((point2D.xy - centre).norm() / half_diagonal);
    }
  }
  return evidence;
}

// The displacement, pixels, that a RADIAL camera's distortion gives at the image's corner.
double CornerDistortionPx(const Camera& camera) {
  const double f = camera.params[0];
  const double r =
      0.5 * std::hypot(static_cast<double>(camera.width), static_cast<double>(camera.height)) / f;
  const double r2 = r * r;
  return f * r * (camera.params[3] * r2 + camera.params[4] * r2 * r2);
}

// A lens without distortion seen only near the image's centre: nothing there tells
// distortion from focal length, so no distortion term is fitted and the focal length comes
// out right. Refined regardless (the old behaviour), the terms take whatever trades best
// against the noise.
TEST(BundleAdjustmentTest, DistortionWithoutEvidenceAtTheEdgesIsHeld) {
  const DistortionScene scene = MakeDistortionScene(0.0, 0.0, 0.45);
  const double limit = BundleAdjustmentOptions().max_distortion_uncertainty;
  ASSERT_GT(EvidenceOf(scene.start).FirstTermUncertainty(), limit);  // The premise.
  const Camera& truth = scene.truth.Cameras().begin()->second;
  BundleAdjustmentOptions options;
  const Reconstruction held = AdjustDistortionScene(scene, options);
  const Camera& camera = held.GetCamera(truth.camera_id);
  options.max_distortion_uncertainty = std::numeric_limits<double>::infinity();
  const Reconstruction refined_anyway = AdjustDistortionScene(scene, options);
  const Camera& refined = refined_anyway.GetCamera(truth.camera_id);
  std::printf(
      "centre only: held f %.2f k %.4f %.4f; refined anyway f %.2f k %.4f %.4f, %.1f px at the "
      "corner (true f %.2f, no distortion)\n",
      camera.params[0], camera.params[3], camera.params[4], refined.params[0], refined.params[3],
      refined.params[4], CornerDistortionPx(refined), truth.params[0]);
  EXPECT_EQ(camera.params[3], 0.0);
  EXPECT_EQ(camera.params[4], 0.0);
  EXPECT_NEAR(camera.params[0] / truth.params[0], 1.0, 0.005);
  // What holding prevents: distortion where nothing was observed.
  EXPECT_GT(std::abs(CornerDistortionPx(refined)), 2.0);
}

// The same lens with distortion and observations to the corners: both terms are fitted.
// Seen out to 0.7 of the half-diagonal only, k1 is fitted and k2 held.
TEST(BundleAdjustmentTest, DistortionSeenAtTheEdgesIsFitted) {
  const double limit = BundleAdjustmentOptions().max_distortion_uncertainty;
  const DistortionScene full = MakeDistortionScene(-0.08, 0.02, 10.0);
  ASSERT_LT(EvidenceOf(full.start).SecondTermUncertainty(), limit);  // The premise.
  const Camera& truth = full.truth.Cameras().begin()->second;
  const Camera camera =
      AdjustDistortionScene(full, BundleAdjustmentOptions()).GetCamera(truth.camera_id);
  std::printf("full frame: f %.2f k %.4f %.4f (true f %.2f k %.4f %.4f)\n", camera.params[0],
              camera.params[3], camera.params[4], truth.params[0], truth.params[3],
              truth.params[4]);
  EXPECT_NEAR(camera.params[0] / truth.params[0], 1.0, 0.002);
  EXPECT_NEAR(camera.params[3], -0.08, 0.01);
  EXPECT_NEAR(camera.params[4], 0.02, 0.01);
  EXPECT_NEAR(CornerDistortionPx(camera), CornerDistortionPx(truth), 1.0);

  const DistortionScene inner = MakeDistortionScene(-0.08, 0.0, 0.7);
  const RadialEvidence evidence = EvidenceOf(inner.start);
  ASSERT_LT(evidence.FirstTermUncertainty(), limit);
  ASSERT_GT(evidence.SecondTermUncertainty(), limit);
  const Camera k1_only =
      AdjustDistortionScene(inner, BundleAdjustmentOptions()).GetCamera(truth.camera_id);
  std::printf("to 0.7: f %.2f k %.4f %.4f\n", k1_only.params[0], k1_only.params[3],
              k1_only.params[4]);
  EXPECT_NEAR(k1_only.params[0] / truth.params[0], 1.0, 0.003);
  EXPECT_NEAR(k1_only.params[3], -0.08, 0.01);
  EXPECT_EQ(k1_only.params[4], 0.0);
}

// The hand-written Jacobians of the reprojection residual agree with numeric
// differentiation for every camera model, with distortion and an off-centre point.
TEST(ReprojectionCostTest, JacobiansMatchNumericDifferentiation) {
  const Eigen::Quaterniond rotation =
      Eigen::Quaterniond(Eigen::AngleAxisd(0.4, Eigen::Vector3d(0.3, -1.0, 0.2).normalized()));
  std::array<double, 7> pose = {rotation.x(), rotation.y(), rotation.z(), rotation.w(),
                                0.2,          -0.1,         3.0};
  std::array<double, 3> point = {0.7, -0.4, 1.5};
  for (const CameraModelId model :
       {CameraModelId::kSimplePinhole, CameraModelId::kPinhole, CameraModelId::kSimpleRadial,
        CameraModelId::kRadial, CameraModelId::kOpenCV}) {
    SCOPED_TRACE(CameraModelName(model));
    std::vector<double> params = CameraModelInitialParams(model, 1000.0, 1280, 720);
    for (const int idx : CameraModelExtraIdxs(model)) params[idx] = 0.03 * (idx % 2 ? 1 : -1);
    VisitCameraModel(model, [&](auto camera_model) {
      const ReprojectionCost<decltype(camera_model)> cost(Eigen::Vector2d(700.0, 300.0));
      const std::vector<const ceres::Manifold*>* ambient = nullptr;  // Check all 7 pose values.
      const ceres::GradientChecker checker(&cost, ambient, ceres::NumericDiffOptions());
      const double* parameters[] = {pose.data(), point.data(), params.data()};
      ceres::GradientChecker::ProbeResults results;
      EXPECT_TRUE(checker.Probe(parameters, 1e-7, &results)) << results.error_log;
      EXPECT_LT(results.maximum_relative_error, 1e-7);
    });
  }
}

struct RenderedDataset {
  synthetic::SyntheticDataset dataset;
  std::vector<FrameInput> frames;  // Interleaved across phones in capture order.
};

// Renders every frame. With `known_cameras` each frame brings its phone's true intrinsics
// (a calibrated device); otherwise an EXIF-like focal length off by `focal_error`.
// `lens_factors` (one per phone, optional) scale each phone's true focal length, for lenses
// far from the synthetic phones' 0.78 - 0.90 x the longer side.
RenderedDataset RenderDataset(const synthetic::SyntheticOptions& options, double focal_error,
                              bool known_cameras = false,
                              const std::vector<double>& lens_factors = {}) {
  RenderedDataset rendered{synthetic::MakeSyntheticDataset(options), {}};
  for (size_t p = 0; p < lens_factors.size() && p < rendered.dataset.phones.size(); ++p) {
    Camera& camera = rendered.dataset.phones[p].camera;
    camera.params[0] *= lens_factors[p];
    rendered.dataset.truth.GetCamera(camera.camera_id).params[0] = camera.params[0];
  }
  const synthetic::Renderer renderer(rendered.dataset.scene);
  std::vector<std::pair<double, size_t>> order;
  for (size_t i = 0; i < rendered.dataset.frames.size(); ++i) {
    const auto& frame = rendered.dataset.frames[i];
    order.emplace_back(rendered.dataset.phones[frame.phone].capture_times[frame.index], i);
  }
  std::sort(order.begin(), order.end());
  for (const auto& [time, i] : order) {
    const synthetic::SyntheticFrame& frame = rendered.dataset.frames[i];
    const synthetic::VirtualPhone& phone = rendered.dataset.phones[frame.phone];
    FrameInput input;
    input.name = frame.name;
    input.image = renderer.Render(phone.camera, phone.cams_from_world[frame.index]).image;
    input.device = phone.device;
    input.session = 1;
    input.capture_time = time;
    input.gravity = phone.gravity_in_cam[frame.index];  // What the accelerometer measures.
    if (known_cameras) {
      input.camera = phone.camera;
    } else {
      input.focal_px = phone.camera.params[0] * (1.0 + focal_error);  // An EXIF-like prior.
    }
    rendered.frames.push_back(std::move(input));
  }
  return rendered;
}

// The building walked by `num_phones` phones, 22 frames over 150 degrees each (about 7
// degrees apart, as a frame selector keeping about two thirds overlap would pick);
// neighbouring phones overlap by 30 degrees.
synthetic::SyntheticOptions BuildingWalk(int num_phones) {
  synthetic::SyntheticOptions options;
  options.preset = "building";
  options.seed = 2;
  options.phones.num_phones = num_phones;
  options.phones.frames_per_phone = 22;
  options.phones.arc_degrees = 150.0;
  return options;
}

// What AddFrame returned for one frame, and the snapshots published meanwhile.
struct FrameTrace {
  FrameResult result;
  int snapshots = 0;          // Published during AddFrame.
  int first_showing_it = -1;  // Index among them of the first that contains the frame.
};

// Engine options for frames with their true intrinsics: focal lengths and distortion held.
StreamingOptions FixedIntrinsics(FeatureType features = FeatureType::kSift) {
  StreamingOptions streaming;
  streaming.features.type = features;
  streaming.bundle_adjustment.refine_focal_length = false;
  streaming.bundle_adjustment.refine_extra_params = false;
  return streaming;
}

// Streams every frame (with its true intrinsics, held fixed) step by step, tracing the
// snapshots each frame's steps publish, and finishes.
std::unique_ptr<StreamingReconstructor> ReconstructWithKnownCameras(
    const RenderedDataset& rendered, std::vector<FrameTrace>* traces = nullptr) {
  auto reconstructor = std::make_unique<StreamingReconstructor>(FixedIntrinsics());
  for (const FrameInput& frame : rendered.frames) {
    FrameTrace trace;
    reconstructor->Submit(frame);
    FrameOutcome outcome;
    while (reconstructor->Step(&outcome)) {
      if (!outcome.snapshot) continue;
      const auto& cameras = outcome.snapshot->cameras;
      const bool shown = std::any_of(cameras.begin(), cameras.end(),
                                     [&](const auto& c) { return c.name == frame.name; });
      if (shown && trace.first_showing_it < 0) trace.first_showing_it = trace.snapshots;
      ++trace.snapshots;
    }
    trace.result = reconstructor->last_frame();
    if (traces) traces->push_back(trace);
  }
  reconstructor->Finish();
  return reconstructor;
}

// Compares `model` with the truth after a similarity alignment and prints one line
// ("label: registered ..., points, error, rotation and centre errors").
PoseErrors ReportAccuracy(const char* label, const Reconstruction& model, size_t num_frames,
                          const std::map<std::string, Rigid3d>& truth, double scene_size) {
  const ModelStatistics stats = model.Statistics();
  const PoseErrors errors = CompareToTruth(model, truth);
  std::printf(
      "%s: registered %zu/%zu, points %zu, error %.3f px, median rot %.4f deg, max %.4f, max "
      "centre %.5f of size\n",
      label, stats.num_registered_images, num_frames, stats.num_points3D,
      stats.mean_reprojection_error, errors.median_rotation_deg, errors.max_rotation_deg,
      errors.max_center_error / scene_size);
  return errors;
}

// One phone with known intrinsics walking 150 degrees around the building: every frame
// registers and the poses match the truth after a similarity alignment.
TEST(StreamingReconstructorTest, OnePhoneAroundTheBuilding) {
  const RenderedDataset rendered = RenderDataset(BuildingWalk(1), 0.0, /*known_cameras=*/true);
  std::vector<FrameTrace> traces;
  const auto reconstructor = ReconstructWithKnownCameras(rendered, &traces);
  ASSERT_EQ(reconstructor->NumModels(), 1u);
  // A frame that registers on arrival is shown before its local adjustment: a first
  // snapshot with it, then the adjusted one at the end of AddFrame.
  int registered_on_arrival = 0;
  for (const FrameTrace& trace : traces) {
    if (trace.result.status != FrameStatus::kRegistered) continue;
    ++registered_on_arrival;
    SCOPED_TRACE(trace.result.image_id);
    EXPECT_EQ(trace.first_showing_it, 0);
    EXPECT_GE(trace.snapshots, 2);
    EXPECT_GT(trace.result.seconds_to_snapshot, 0.0);
    EXPECT_LT(trace.result.seconds_to_snapshot, trace.result.seconds);
  }
  EXPECT_GE(registered_on_arrival, 18);  // 22 frames; the first ones start the model.
  const Reconstruction model = reconstructor->Model();
  const ModelStatistics stats = model.Statistics();
  const double scene_size = rendered.dataset.scene.size;
  const PoseErrors errors = ReportAccuracy("one phone", model, rendered.frames.size(),
                                           TruePoses(rendered.dataset.truth), scene_size);
  EXPECT_EQ(stats.num_registered_images, rendered.frames.size());
  EXPECT_LT(stats.mean_reprojection_error, 0.5);
  EXPECT_LT(errors.max_rotation_deg, 0.5);
  EXPECT_LT(errors.max_center_error, 0.002 * scene_size);
  // The gravity prior keeps the measured gravity of every frame on one world direction,
  // which is the truth's down once aligned.
  Eigen::Vector3d down = Eigen::Vector3d::Zero();
  std::vector<Eigen::Vector3d> measured;
  for (const FrameInput& frame : rendered.frames) {
    for (const auto& [id, image] : model.Images()) {
      if (image.name != frame.name || !image.registered) continue;
      measured.push_back(image.cam_from_world.rotation.conjugate() * *frame.gravity);
      down += measured.back();
    }
  }
  down.normalize();
  double max_spread_deg = 0.0;
  for (const Eigen::Vector3d& g : measured) {
    max_spread_deg = std::max(max_spread_deg, std::acos(std::min(1.0, g.dot(down))) * 180 / M_PI);
  }
  const Eigen::Vector3d aligned_down = errors.truth_from_estimate.rotation * down;
  const double down_error_deg =
      std::acos(std::min(1.0, aligned_down.dot(-Eigen::Vector3d::UnitZ()))) * 180 / M_PI;
  std::printf("gravity: spread %.4f deg, down off the truth by %.4f deg\n", max_spread_deg,
              down_error_deg);
  EXPECT_LT(max_spread_deg, 0.1);
  EXPECT_LT(down_error_deg, 0.1);
  // The snapshot mirrors the model.
  const auto snapshot = reconstructor->LatestSnapshot();
  EXPECT_EQ(snapshot->cameras.size(), stats.num_registered_images);
  EXPECT_EQ(snapshot->points.size(), stats.num_points3D);
}

// One phone filming one facade of the building from 14 frames over 120 degrees, no gravity:
// the first pairs are planar (a homography explains every match), so the model starts from
// the homography's decompositions, the third view choosing between the two that remain.
// The engine used to wait for a non-planar pair and registered nothing here.
TEST(StreamingReconstructorTest, PlanarStartOnOneFacade) {
  synthetic::SyntheticOptions options;
  options.preset = "building";
  options.seed = 1;
  options.phones.num_phones = 1;
  options.phones.frames_per_phone = 14;
  options.phones.arc_degrees = 120.0;
  RenderedDataset rendered = RenderDataset(options, 0.0, /*known_cameras=*/true);
  for (FrameInput& frame : rendered.frames) frame.gravity.reset();
  const auto reconstructor = ReconstructWithKnownCameras(rendered);
  const Reconstruction model = reconstructor->Model();
  const ModelStatistics stats = model.Statistics();
  const PoseErrors errors = CompareToTruth(model, TruePoses(rendered.dataset.truth));
  const double scene_size = rendered.dataset.scene.size;
  std::printf(
      "planar start: registered %zu/%zu, points %zu, error %.3f px, median rot %.4f deg, "
      "max %.4f, max centre %.5f of size\n",
      stats.num_registered_images, rendered.frames.size(), stats.num_points3D,
      stats.mean_reprojection_error, errors.median_rotation_deg, errors.max_rotation_deg,
      errors.max_center_error / scene_size);
  EXPECT_GE(stats.num_registered_images, rendered.frames.size() - 1);
  EXPECT_LT(stats.mean_reprojection_error, 0.5);
  EXPECT_LT(errors.max_rotation_deg, 0.5);
  EXPECT_LT(errors.max_center_error, 0.005 * scene_size);
}

// The issue's accuracy target: three phones with different intrinsics and distortion
// (landscape and portrait), 66 frames interleaved in capture order, noise-free rendering,
// into one model. Each frame brings only an EXIF-like focal length 3 % off; focal length,
// principal point and two radial terms of each phone (one calibration group per device and
// session) are estimated from all of its frames. Registrations through wrong matches on
// repeated facade structure are caught by the pose checks against the two-view rotations.
TEST(StreamingReconstructorTest, ThreePhonesSelfCalibrateIntoOneAccurateModel) {
  const RenderedDataset rendered = RenderDataset(BuildingWalk(3), 0.03);
  // The principal points (off centre on the virtual phones) are refined by default once a
  // group's observations fix them (BundleAdjustmentOptions::max_principal_point_uncertainty).
  StreamingReconstructor reconstructor;
  for (const FrameInput& frame : rendered.frames) reconstructor.AddFrame(frame);
  reconstructor.Finish();
  ASSERT_EQ(reconstructor.NumModels(), 1u);
  const Reconstruction model = reconstructor.Model();
  const ModelStatistics stats = model.Statistics();
  const PoseErrors errors = CompareToTruth(model, TruePoses(rendered.dataset.truth));
  const double scene_size = rendered.dataset.scene.size;
  std::printf(
      "self-calibrated: registered %zu/%zu, error %.3f px, median rot %.4f deg, max %.4f, max "
      "centre %.5f of size\n",
      stats.num_registered_images, rendered.frames.size(), stats.mean_reprojection_error,
      errors.median_rotation_deg, errors.max_rotation_deg, errors.max_center_error / scene_size);
  EXPECT_EQ(stats.num_registered_images, rendered.frames.size());
  EXPECT_EQ(model.Devices().size(), 3u);
  EXPECT_EQ(model.Cameras().size(), 3u);  // One calibration group per device and session.
  EXPECT_LT(stats.mean_reprojection_error, 0.5);
  EXPECT_LT(errors.max_rotation_deg, 0.1);
  // The growing model's global adjustments ran beside the frames and were taken in (66
  // frames from 5 registered images at 1.3x growth: about ten).
  EXPECT_GE(reconstructor.stage_times().background_adjustments_applied, 5u);
  EXPECT_LT(errors.max_center_error, 0.002 * scene_size);
  for (const auto& [id, camera] : model.Cameras()) {
    for (const auto& [image_id, image] : model.Images()) {
      if (image.camera_id != id) continue;
      const int phone = std::stoi(image.name.substr(5, image.name.find('/') - 5)) - 1;
      const Camera& truth = rendered.dataset.phones[phone].camera;
      std::printf("  phone %d: f %.2f (true %.2f), c %.1f %.1f (true %.1f %.1f)\n", phone + 1,
                  camera.params[0], truth.params[0], camera.params[1], camera.params[2],
                  truth.params[1], truth.params[2]);
      EXPECT_NEAR(camera.params[0] / truth.params[0], 1.0, 0.005) << image.name;
      EXPECT_NEAR(camera.params[1], truth.params[1], 1.0) << image.name;
      EXPECT_NEAR(camera.params[2], truth.params[2], 1.0) << image.name;
      break;
    }
  }
}

// A contributor joins in a later session with a long lens (2.2 x the synthetic phones'
// focal length, about 1.8 x the longer side) and sends no focal length: the first of its
// frames to register searches for it (the 1.2 x guess is a third short). Bundle adjustment
// is told to keep focal lengths fixed, so what the model ends with is the search's. Its
// other frames pass the check that most correspondences agree with the refined pose, which
// deferred two frames of this walk that a wrong pose had otherwise let in.
TEST(StreamingReconstructorTest, AnUnknownFocalLengthIsSearchedAtRegistration) {
  const RenderedDataset first = RenderDataset(BuildingWalk(1), 0.0, /*known_cameras=*/true);
  const RenderedDataset later = RenderDataset(BuildingWalk(1), 0.0, false, {2.2});
  const double true_focal = later.dataset.phones[0].camera.params[0];
  StreamingOptions streaming;
  streaming.bundle_adjustment.refine_focal_length = false;
  StreamingReconstructor reconstructor(streaming);
  for (const FrameInput& frame : first.frames) reconstructor.AddFrame(frame);
  std::map<std::string, Rigid3d> truth = TruePoses(first.dataset.truth);
  for (FrameInput frame : later.frames) {
    frame.focal_px.reset();  // Neither EXIF nor a device registry.
    frame.session = 2;
    frame.device.device_id = 0;
    frame.device.model = "Telephoto";
    frame.device.account = "contributor";
    truth["later/" + frame.name] = truth.at(frame.name);
    frame.name = "later/" + frame.name;
    reconstructor.AddFrame(frame);
  }
  reconstructor.Finish();
  ASSERT_EQ(reconstructor.NumModels(), 1u);
  const Reconstruction model = reconstructor.Model();
  const ModelStatistics stats = model.Statistics();
  const PoseErrors errors = CompareToTruth(model, truth);
  double focal = 0.0;
  for (const auto& [id, image] : model.Images()) {
    if (image.name.rfind("later/", 0) == 0) focal = model.GetCamera(image.camera_id).params[0];
  }
  std::printf(
      "focal search: registered %zu/%zu, focal %.1f px (true %.1f, guess %.1f), error %.3f px, "
      "max rot %.3f deg\n",
      stats.num_registered_images, truth.size(), focal, true_focal,
      1.2 * static_cast<double>(later.dataset.phones[0].camera.width),
      stats.mean_reprojection_error, errors.max_rotation_deg);
  EXPECT_EQ(stats.num_registered_images, truth.size());
  // One view's PnP pins the focal length only weakly (the dolly zoom again); bundle
  // adjustment, when allowed, takes it to the 0.5 % of the self-calibration test.
  EXPECT_NEAR(focal / true_focal, 1.0, 0.05);
  EXPECT_LT(errors.max_rotation_deg, 0.5);
}

// Disjoint sessions: phone A films one side of the building and phone B the opposite side
// at the same time; they cannot see each other's frames, so they grow two models. Later, in
// a second session, phone C walks from A's side to B's: the models merge into one, and the
// result matches the truth.
TEST(StreamingReconstructorTest, DisjointSessionsAreMergedWhenABridgeArrives) {
  synthetic::SyntheticOptions sides;
  sides.preset = "building";
  sides.seed = 2;
  sides.phones.num_phones = 2;  // A starts near 0 deg, B near 180 deg.
  sides.phones.frames_per_phone = 12;
  sides.phones.arc_degrees = 66.0;
  const RenderedDataset ab = RenderDataset(sides, 0.0, /*known_cameras=*/true);

  synthetic::SyntheticOptions bridge = sides;
  bridge.phones.num_phones = 1;
  bridge.phones.frames_per_phone = 16;
  bridge.phones.start_degrees = 50.0;  // From inside A's arc to inside B's.
  bridge.phones.arc_degrees = 150.0;
  RenderedDataset c = RenderDataset(bridge, 0.0, /*known_cameras=*/true);
  std::map<std::string, Rigid3d> true_poses = TruePoses(ab.dataset.truth);
  for (FrameInput& frame : c.frames) {
    const std::string name = "phoneC/" + frame.name.substr(frame.name.find('/') + 1);
    for (const auto& [id, image] : c.dataset.truth.Images()) {
      if (image.name == frame.name) true_poses[name] = image.cam_from_world;
    }
    frame.name = name;
    frame.device.account = "surveyor3";
    frame.device.model = "Bridge phone";
    frame.session = 2;
  }

  const StreamingOptions streaming = FixedIntrinsics();
  StreamingReconstructor reconstructor(streaming);
  for (const FrameInput& frame : ab.frames) reconstructor.AddFrame(frame);
  EXPECT_EQ(reconstructor.NumModels(), 2u) << "A and B see different sides";
  EXPECT_EQ(reconstructor.LatestSnapshot()->num_models, 2u);
  for (const FrameInput& frame : c.frames) reconstructor.AddFrame(frame);
  reconstructor.Finish();

  ASSERT_EQ(reconstructor.NumModels(), 1u);
  const Reconstruction model = reconstructor.Model();
  const ModelStatistics stats = model.Statistics();
  const PoseErrors errors = CompareToTruth(model, true_poses);
  const double scene_size = ab.dataset.scene.size;
  std::printf(
      "disjoint sessions: registered %zu/%zu, points %zu, error %.3f px, max rot %.4f deg, "
      "max centre %.5f of size\n",
      stats.num_registered_images, ab.frames.size() + c.frames.size(), stats.num_points3D,
      stats.mean_reprojection_error, errors.max_rotation_deg, errors.max_center_error / scene_size);
  for (const auto& [id, reason] : reconstructor.PendingFrames()) {
    std::printf("  unregistered %s: %s\n", model.GetImage(id).name.c_str(), reason.c_str());
  }
  EXPECT_EQ(stats.num_registered_images, ab.frames.size() + c.frames.size());
  EXPECT_EQ(model.Cameras().size(), 3u);  // A and B in session 1, C in session 2.
  EXPECT_LT(stats.mean_reprojection_error, 0.5);
  EXPECT_LT(errors.max_rotation_deg, 0.1);
  EXPECT_LT(errors.max_center_error, 0.002 * scene_size);
}

// Streaming equals batch: the same frames fed in capture order by one device, and shuffled
// and split between two devices, give the same model (within tolerance).
TEST(StreamingReconstructorTest, OrderAndDevicesDoNotChangeTheModel) {
  const RenderedDataset rendered = RenderDataset(BuildingWalk(1), 0.0, /*known_cameras=*/true);
  const auto in_order = ReconstructWithKnownCameras(rendered);

  RenderedDataset shuffled = rendered;
  std::mt19937 rng(5);
  std::shuffle(shuffled.frames.begin(), shuffled.frames.end(), rng);
  for (size_t i = 0; i < shuffled.frames.size(); i += 2) {
    shuffled.frames[i].device.model += " (second unit)";  // Same lens, another device.
  }
  const auto reordered = ReconstructWithKnownCameras(shuffled);

  ASSERT_EQ(in_order->NumModels(), 1u);
  ASSERT_EQ(reordered->NumModels(), 1u);
  const Reconstruction a = in_order->Model();
  const Reconstruction b = reordered->Model();
  EXPECT_EQ(b.Devices().size(), 2u);
  EXPECT_EQ(a.Statistics().num_registered_images, rendered.frames.size());
  EXPECT_EQ(b.Statistics().num_registered_images, rendered.frames.size());
  // Poses of b against those of a, after a similarity alignment.
  const PoseErrors errors = CompareToTruth(b, TruePoses(a));
  const double scene_size = rendered.dataset.scene.size;
  std::printf("order and devices: %zu compared, max rot %.4f deg, max centre %.5f of size\n",
              errors.num_compared, errors.max_rotation_deg, errors.max_center_error / scene_size);
  EXPECT_EQ(errors.num_compared, rendered.frames.size());
  EXPECT_LT(errors.max_rotation_deg, 0.1);
  EXPECT_LT(errors.max_center_error, 0.002 * scene_size);
}

// A reconstructor checkpointed halfway and restored goes on as if never interrupted: the
// restored state equals the saved one, and the finished model matches the truth.
TEST(StreamingReconstructorTest, CheckpointResumesWhereItStopped) {
  const RenderedDataset rendered = RenderDataset(BuildingWalk(1), 0.0, /*known_cameras=*/true);
  const StreamingOptions streaming = FixedIntrinsics();
  const size_t half = rendered.frames.size() / 2;
  const auto dir = piazza::testing::FreshTempDir("checkpoint");

  StreamingReconstructor first(streaming);
  for (size_t i = 0; i < half; ++i) first.AddFrame(rendered.frames[i]);
  first.SaveCheckpoint(dir);
  const auto restored = StreamingReconstructor::LoadCheckpoint(dir, streaming);

  const auto before = first.LatestSnapshot();
  const auto after = restored->LatestSnapshot();
  EXPECT_EQ(after->version, before->version);
  EXPECT_EQ(after->num_frames, before->num_frames);
  ASSERT_EQ(after->cameras.size(), before->cameras.size());
  ASSERT_EQ(after->points.size(), before->points.size());
  for (size_t i = 0; i < before->cameras.size(); ++i) {
    EXPECT_EQ(after->cameras[i].name, before->cameras[i].name);
    EXPECT_LT(RotationAngleDeg(after->cameras[i].cam_from_world.rotation,
                               before->cameras[i].cam_from_world.rotation),
              1e-9);
    EXPECT_EQ(after->cameras[i].camera.params, before->cameras[i].camera.params);
  }
  EXPECT_EQ(restored->PendingFrames(), first.PendingFrames());
  EXPECT_EQ(restored->reconstruction().Statistics().num_observations,
            first.reconstruction().Statistics().num_observations);

  for (size_t i = half; i < rendered.frames.size(); ++i) restored->AddFrame(rendered.frames[i]);
  restored->Finish();
  restored->SaveCheckpoint(dir);  // Adds the new frames' features, rewrites the state.
  size_t feature_files = 0;
  for (const auto& entry : std::filesystem::directory_iterator(dir / "features")) {
    feature_files += entry.path().extension() == ".bin" ? 1 : 0;
  }
  EXPECT_EQ(feature_files, rendered.frames.size());

  ASSERT_EQ(restored->NumModels(), 1u);
  const Reconstruction model = restored->Model();
  const ModelStatistics stats = model.Statistics();
  const PoseErrors errors = CompareToTruth(model, TruePoses(rendered.dataset.truth));
  const double scene_size = rendered.dataset.scene.size;
  std::printf("resumed: registered %zu/%zu, error %.3f px, max rot %.4f deg, max centre %.5f\n",
              stats.num_registered_images, rendered.frames.size(), stats.mean_reprojection_error,
              errors.max_rotation_deg, errors.max_center_error / scene_size);
  EXPECT_EQ(stats.num_registered_images, rendered.frames.size());
  EXPECT_LT(errors.max_rotation_deg, 0.1);
  EXPECT_LT(errors.max_center_error, 0.002 * scene_size);
  std::filesystem::remove_all(dir);
}

// ORB features through the whole engine: one phone around the building with known cameras,
// checkpointed half way (binary descriptors stored as bytes) and resumed; every frame
// registers and the poses match the truth, less tightly than with SIFT (FAST corners are
// whole pixels at each pyramid level). The checkpoint's feature type wins over the options.
TEST(StreamingReconstructorTest, OrbFeaturesStreamCheckpointAndResume) {
  const RenderedDataset rendered = RenderDataset(BuildingWalk(1), 0.0, /*known_cameras=*/true);
  const StreamingOptions streaming = FixedIntrinsics(FeatureType::kOrb);
  const size_t half = rendered.frames.size() / 2;
  const auto dir = piazza::testing::FreshTempDir("orb_checkpoint");
  {
    StreamingReconstructor first(streaming);
    for (size_t i = 0; i < half; ++i) first.AddFrame(rendered.frames[i]);
    first.SaveCheckpoint(dir);
  }
  // Resumed with the default (SIFT) options, it goes on with the checkpoint's ORB.
  StreamingOptions sift = streaming;
  sift.features.type = FeatureType::kSift;
  const auto restored = StreamingReconstructor::LoadCheckpoint(dir, sift);
  EXPECT_EQ(restored->feature_type(), FeatureType::kOrb);
  for (size_t i = half; i < rendered.frames.size(); ++i) restored->AddFrame(rendered.frames[i]);
  restored->Finish();

  ASSERT_EQ(restored->NumModels(), 1u);
  const Reconstruction model = restored->Model();
  const ModelStatistics stats = model.Statistics();
  const double scene_size = rendered.dataset.scene.size;
  const PoseErrors errors = ReportAccuracy("ORB, resumed", model, rendered.frames.size(),
                                           TruePoses(rendered.dataset.truth), scene_size);
  EXPECT_EQ(stats.num_registered_images, rendered.frames.size());
  EXPECT_GT(stats.num_points3D, 3000u);
  EXPECT_LT(stats.mean_reprojection_error, 1.0);
  EXPECT_LT(errors.max_rotation_deg, 0.5);
  EXPECT_LT(errors.max_center_error, 0.005 * scene_size);
  std::filesystem::remove_all(dir);
}

// Truncated, corrupted or incomplete checkpoints are refused with an IoError naming the
// file; none crashes.
TEST(StreamingReconstructorTest, DamagedCheckpointsAreRefused) {
  synthetic::SyntheticOptions options = BuildingWalk(1);
  options.phones.frames_per_phone = 3;
  const RenderedDataset rendered = RenderDataset(options, 0.0, /*known_cameras=*/true);
  StreamingOptions streaming;
  streaming.features.max_num_features = 300;
  StreamingReconstructor reconstructor(streaming);
  for (const FrameInput& frame : rendered.frames) reconstructor.AddFrame(frame);
  const auto dir = piazza::testing::FreshTempDir("damaged_checkpoint");
  reconstructor.SaveCheckpoint(dir);
  ASSERT_NO_THROW(StreamingReconstructor::LoadCheckpoint(dir, streaming));

  const std::string state = ReadFileToString(dir / "state.bin");
  const size_t step = std::max<size_t>(1, state.size() / 97);
  for (size_t cut = 0; cut < state.size(); cut += step) {
    WriteFileAtomic(dir / "state.bin", state.substr(0, cut));
    EXPECT_THROW(StreamingReconstructor::LoadCheckpoint(dir, streaming), IoError) << cut;
  }
  // A changed byte is refused, or what loads is a whole engine: its reconstruction and each
  // of its models pass their consistency checks.
  std::mt19937 rng(3);
  size_t refused = 0;
  for (int trial = 0; trial < 60; ++trial) {
    std::string corrupted = state;
    corrupted[rng() % corrupted.size()] ^= static_cast<char>(1 + rng() % 255);
    WriteFileAtomic(dir / "state.bin", corrupted);
    try {
      const auto loaded = StreamingReconstructor::LoadCheckpoint(dir, streaming);
      SCOPED_TRACE("trial " + std::to_string(trial));  // Some bytes are harmless.
      EXPECT_NO_THROW(loaded->reconstruction().CheckConsistency());
      for (size_t rank = 0; rank < loaded->NumModels(); ++rank) {
        EXPECT_NO_THROW(loaded->Model(rank).CheckConsistency());
      }
    } catch (const IoError&) {
      ++refused;
    }
  }
  EXPECT_GT(refused, 0u);
  WriteFileAtomic(dir / "state.bin", state);
  {
    // A state written before the pipeline loop ("PZSTATE1") is the same records without the
    // loop's counters and background adjustment at the end: it is still read. Finished, so
    // no background adjustment is pending.
    StreamingReconstructor finished(streaming);
    for (const FrameInput& frame : rendered.frames) finished.AddFrame(frame);
    finished.Finish();
    const auto v1_dir = piazza::testing::FreshTempDir("checkpoint_v1");
    finished.SaveCheckpoint(v1_dir);
    std::string v1 = ReadFileToString(v1_dir / "state.bin");
    // structure changes, final progress (8 + 8), finishing flag (1), attempts (8 + 8 each),
    // background flag (1).
    const size_t tail = 8 + 8 + 1 + 8 + 8 * finished.state().attempts.size() + 1;
    ASSERT_GT(v1.size(), tail);
    v1.resize(v1.size() - tail);
    v1[7] = '1';
    WriteFileAtomic(v1_dir / "state.bin", v1);
    std::unique_ptr<StreamingReconstructor> restored;
    ASSERT_NO_THROW(restored = StreamingReconstructor::LoadCheckpoint(v1_dir, streaming));
    EXPECT_EQ(restored->PendingFrames(), finished.PendingFrames());
    EXPECT_EQ(restored->reconstruction().Statistics().num_observations,
              finished.reconstruction().Statistics().num_observations);
    EXPECT_EQ(restored->LatestSnapshot()->version, finished.LatestSnapshot()->version);
    std::filesystem::remove_all(v1_dir);
  }
  // Feature files written before ORB ("PZFEAT01", no descriptor type byte) are still read.
  const std::string current = ReadFileToString(dir / "features" / "1.bin");
  std::string v1 = current;
  v1[7] = '1';
  v1.erase(8 + 4 + 8 + 4, 1);  // Signature, image id, keypoint count, descriptor length.
  WriteFileAtomic(dir / "features" / "1.bin", v1);
  EXPECT_NO_THROW(StreamingReconstructor::LoadCheckpoint(dir, streaming));
  std::filesystem::remove(dir / "features" / "2.bin");
  try {
    StreamingReconstructor::LoadCheckpoint(dir, streaming);
    ADD_FAILURE() << "a missing feature file was not noticed";
  } catch (const IoError& error) {
    EXPECT_NE(std::string(error.what()).find("2.bin"), std::string::npos) << error.what();
  }
  std::filesystem::remove_all(dir);
}

// Four phones filming the building at once (arcs of 200 degrees starting 90 degrees apart,
// 16 frames each, no focal length given), their frames arriving interleaved by capture time.
// Each phone starts a model of its own; once frames link them they become one while the
// capture goes on: after 30 frames are registered the model shown holds at least 90 % of
// the registered frames at every snapshot, and every frame ends in the one model.
TEST(StreamingReconstructorTest, InterleavedPhonesShareOneLiveModel) {
  synthetic::SyntheticOptions options;
  options.phones.num_phones = 4;
  options.phones.frames_per_phone = 16;
  options.phones.arc_degrees = 200.0;
  RenderedDataset rendered = RenderDataset(options, 0.0);
  for (FrameInput& frame : rendered.frames) frame.focal_px.reset();  // Guessed, searched.
  StreamingReconstructor reconstructor;
  size_t most_models = 0;
  double lowest_share = 1.0;
  std::string lowest_at;
  for (const FrameInput& frame : rendered.frames) {
    reconstructor.Submit(frame);
    FrameOutcome outcome;
    while (reconstructor.Step(&outcome)) {
      if (!outcome.snapshot) continue;
      most_models = std::max(most_models, outcome.snapshot->num_models);
      size_t registered = 0;
      for (const auto& [id, image] : reconstructor.reconstruction().Images()) {
        registered += image.registered ? 1 : 0;
      }
      if (registered < 30) continue;
      const double share = static_cast<double>(outcome.snapshot->cameras.size()) / registered;
      if (share < lowest_share) {
        lowest_share = share;
        lowest_at = frame.name + " (" + PipelineActionName(outcome.action) + ")";
      }
    }
  }
  reconstructor.Finish();
  std::printf("live model: up to %zu models, lowest share of the registered frames %.3f at %s\n",
              most_models, lowest_share, lowest_at.c_str());
  EXPECT_GE(most_models, 2u) << "the phones start on different sides";
  EXPECT_GE(lowest_share, 0.9);
  ASSERT_EQ(reconstructor.NumModels(), 1u);
  const Reconstruction model = reconstructor.Model();
  const double scene_size = rendered.dataset.scene.size;
  const PoseErrors errors = ReportAccuracy("interleaved phones", model, rendered.frames.size(),
                                           TruePoses(rendered.dataset.truth), scene_size);
  EXPECT_EQ(model.Statistics().num_registered_images, rendered.frames.size());
  // No focal length was given: each phone's is searched and self-calibrated (0.41 deg and
  // 0.5 % of the scene at worst when written).
  EXPECT_LT(errors.max_rotation_deg, 0.6);
  EXPECT_LT(errors.max_center_error, 0.008 * scene_size);
}

// The values of a background adjustment are those of the images in its problem: a camera
// first registered after the copy was taken keeps the intrinsics it has now (its focal length
// searched at registration), not the guess the copy held. Before the fix every camera of the
// copy was written back.
TEST(StreamingReconstructorTest, BackgroundAdjustmentKeepsIntrinsicsOfLaterCameras) {
  synthetic::SyntheticOptions options = BuildingWalk(2);
  options.phones.frames_per_phone = 3;
  const synthetic::SyntheticDataset dataset = synthetic::MakeSyntheticDataset(options);
  const Reconstruction& truth = dataset.truth;
  ASSERT_EQ(truth.Cameras().size(), 2u);
  const camera_t first_camera = truth.Cameras().begin()->first;
  const camera_t later_camera = std::next(truth.Cameras().begin())->first;

  // The copy: only the first phone's images were registered when it was taken, and the
  // later camera held a guess.
  Reconstruction copy = truth;
  copy.GetCamera(later_camera).params[0] *= 1.3;
  BundleAdjustmentConfig config;
  for (const auto& [id, image] : copy.Images()) {
    if (image.camera_id == first_camera) config.AddImage(id);
  }
  copy.GetCamera(first_camera).params[0] *= 1.01;  // What the adjustment changed.
  const AdjustedValues values = ValuesOfAdjustment(copy, config);
  EXPECT_EQ(values.intrinsics.size(), 1u);
  EXPECT_TRUE(values.intrinsics.count(first_camera));

  Reconstruction live = truth;  // Meanwhile the later camera registered at its true focal.
  CorrespondenceGraph graph;
  for (const auto& [id, image] : live.Images()) graph.AddImage(id, image.points2D.size());
  TakeInAdjustment(
      values, [](image_t) { return model_t{1}; }, graph, &live);
  EXPECT_EQ(live.GetCamera(later_camera).params, truth.GetCamera(later_camera).params);
  EXPECT_DOUBLE_EQ(live.GetCamera(first_camera).params[0],
                   1.01 * truth.GetCamera(first_camera).params[0]);
}

// A background adjustment that changed its model's scale (as closing a ring does): images
// registered meanwhile, moved rigidly with their neighbour, and the points they made no longer
// fit the adjusted ones; settling them against the adjusted values restores the fit. Before the
// settling step a take-in could leave the live model several pixels off (points then filtered
// and tracks cut), and a model started meanwhile with the same camera was broken by the new
// intrinsics.
TEST(StreamingReconstructorTest, TakenInAdjustmentIsSettled) {
  synthetic::SyntheticOptions options = BuildingWalk(1);
  options.phones.frames_per_phone = 8;
  const synthetic::SyntheticDataset dataset = synthetic::MakeSyntheticDataset(options);
  const Reconstruction& truth = dataset.truth;
  std::vector<image_t> ids;
  for (const auto& [id, image] : truth.Images()) ids.push_back(id);
  ASSERT_EQ(ids.size(), 8u);
  const std::set<image_t> adjusted_ids(ids.begin(), ids.begin() + 5);  // Registered meanwhile: 3.

  // The adjusted copy: the first five images and every point, scaled by 5 % about the origin
  // (a similarity fits every observation as well as before).
  Reconstruction copy = truth;
  copy.Transform(Sim3d(1.05, Eigen::Quaterniond::Identity(), Eigen::Vector3d::Zero()));
  BundleAdjustmentConfig config;
  for (const image_t id : adjusted_ids) config.AddImage(id);
  AdjustedValues values = ValuesOfAdjustment(copy, config);
  // Points only the later images see were made meanwhile: the copy did not have them.
  for (const auto& [id, point] : truth.Points3D()) {
    bool early = false;
    for (const TrackElement& e : point.track) early |= adjusted_ids.count(e.image_id) > 0;
    if (!early) values.points.erase(id);
  }

  CorrespondenceGraph graph;
  for (const auto& [id, image] : truth.Images()) graph.AddImage(id, image.points2D.size());
  for (size_t i = 0; i + 1 < ids.size(); ++i) {  // Consecutive frames: their shared points.
    std::vector<FeatureMatch> matches;
    for (const auto& [id, point] : truth.Points3D()) {
      point2D_t a = kInvalidPoint2DIdx, b = kInvalidPoint2DIdx;
      for (const TrackElement& e : point.track) {
        if (e.image_id == ids[i]) a = e.point2D_idx;
        if (e.image_id == ids[i + 1]) b = e.point2D_idx;
      }
      if (a != kInvalidPoint2DIdx && b != kInvalidPoint2DIdx) matches.push_back({a, b});
    }
    graph.AddPair(ids[i], ids[i + 1], matches);
  }
  Reconstruction live = truth;
  const std::set<image_t> moved = TakeInAdjustment(
      values, [](image_t) { return model_t{1}; }, graph, &live);
  EXPECT_EQ(moved, std::set<image_t>(ids.begin() + 5, ids.end()));
  const double rigid_px = live.Statistics().mean_reprojection_error;
  BundleAdjustmentOptions ba;
  ba.max_num_iterations = 50;
  SettleTakenIn(values, moved, ba, &live);
  live.UpdatePointErrors();
  const double settled_px = live.Statistics().mean_reprojection_error;
  std::printf("take-in: rigid %.3f px, settled %.3f px\n", rigid_px, settled_px);
  EXPECT_GT(rigid_px, 1.0) << "the scale change must show after a rigid correction";
  EXPECT_LT(settled_px, 0.05);
  // The adjusted images and points kept their values; the later images took the new scale.
  for (const image_t id : adjusted_ids) {
    EXPECT_LT((live.GetImage(id).ProjectionCenter() - copy.GetImage(id).ProjectionCenter()).norm(),
              1e-9);
  }
  for (const image_t id : moved) {
    EXPECT_LT((live.GetImage(id).ProjectionCenter() - copy.GetImage(id).ProjectionCenter()).norm(),
              1e-3 * dataset.scene.size);
  }
}

// P3P in RANSAC with an explicit seed: 40 % outliers, the pose is found, and the same seed
// gives the same inliers and pose whatever OpenCV's global generator did in between.
TEST(AbsolutePoseTest, SeededRansacIsRepeatableAndFindsThePose) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> uniform(-1.0, 1.0);
  const Rigid3d truth(
      Eigen::Quaterniond(Eigen::AngleAxisd(0.3, Eigen::Vector3d(1, 2, 3).normalized())),
      Eigen::Vector3d(0.2, -0.1, 4.0));
  std::vector<cv::Point3d> points;
  std::vector<cv::Point2d> image_points;
  for (int i = 0; i < 200; ++i) {
    const Eigen::Vector3d xyz(uniform(rng), uniform(rng), uniform(rng));
    const Eigen::Vector3d in_cam = truth * xyz;
    Eigen::Vector2d uv = in_cam.hnormalized();
    if (i % 5 < 2) uv = Eigen::Vector2d(uniform(rng), uniform(rng)) * 0.3;  // Outlier.
    points.emplace_back(xyz.x(), xyz.y(), xyz.z());
    image_points.emplace_back(uv.x(), uv.y());
  }
  AbsolutePoseRansacOptions options;
  options.max_error = 0.002;
  options.seed = 11;
  const auto first = EstimateAbsolutePoseRansac(points, image_points, options);
  cv::theRNG().state = 12345;  // What other code may do to OpenCV's generator.
  cv::randu(cv::Mat(10, 10, CV_64F), 0, 1);
  const auto second = EstimateAbsolutePoseRansac(points, image_points, options);
  ASSERT_TRUE(first && second);
  EXPECT_EQ(first->inliers, second->inliers);
  EXPECT_EQ(first->num_iterations, second->num_iterations);
  EXPECT_EQ(first->cam_from_world.rotation.coeffs(), second->cam_from_world.rotation.coeffs());
  EXPECT_EQ(first->inliers.size(), 120u);  // Every true correspondence, no outlier.
  EXPECT_LT(RotationAngleDeg(first->cam_from_world.rotation, truth.rotation), 1e-6);
  EXPECT_LT((first->cam_from_world.translation - truth.translation).norm(), 1e-6);
  options.seed = 12;  // Another seed draws other samples and still finds it.
  const auto other = EstimateAbsolutePoseRansac(points, image_points, options);
  ASSERT_TRUE(other);
  EXPECT_EQ(other->inliers.size(), 120u);
  EXPECT_LT(RotationAngleDeg(other->cam_from_world.rotation, truth.rotation), 1e-6);
}

// A checkpoint taken after any frame k (with a background adjustment possibly in flight)
// resumes into the model the uninterrupted run builds: same frames registered, same poses
// and points within rounding.
TEST(StreamingReconstructorTest, CheckpointAtAnyFrameResumesToTheSameModel) {
  const RenderedDataset rendered = RenderDataset(BuildingWalk(1), 0.0, /*known_cameras=*/true);
  const StreamingOptions streaming = FixedIntrinsics();
  StreamingReconstructor uninterrupted(streaming);
  for (const FrameInput& frame : rendered.frames) uninterrupted.AddFrame(frame);
  uninterrupted.Finish();
  const Reconstruction expected = uninterrupted.Model();
  const double scene_size = rendered.dataset.scene.size;
  for (const size_t k : {4, 9, 15}) {
    SCOPED_TRACE(k);
    const auto dir = piazza::testing::FreshTempDir("checkpoint_k");
    {
      StreamingReconstructor first(streaming);
      for (size_t i = 0; i < k; ++i) first.AddFrame(rendered.frames[i]);
      first.SaveCheckpoint(dir);
    }
    const auto resumed = StreamingReconstructor::LoadCheckpoint(dir, streaming);
    for (size_t i = k; i < rendered.frames.size(); ++i) resumed->AddFrame(rendered.frames[i]);
    resumed->Finish();
    const Reconstruction model = resumed->Model();
    EXPECT_EQ(model.Statistics().num_registered_images,
              expected.Statistics().num_registered_images);
    EXPECT_EQ(model.Statistics().num_points3D, expected.Statistics().num_points3D);
    EXPECT_EQ(model.Statistics().num_observations, expected.Statistics().num_observations);
    const PoseErrors errors = CompareToTruth(model, TruePoses(expected));
    std::printf("resumed after frame %zu: %zu compared, max rot %.2e deg, max centre %.2e\n", k,
                errors.num_compared, errors.max_rotation_deg, errors.max_center_error / scene_size);
    EXPECT_EQ(errors.num_compared, expected.Statistics().num_registered_images);
    EXPECT_LT(errors.max_rotation_deg, 1e-6);
    EXPECT_LT(errors.max_center_error, 1e-6 * scene_size);
    std::filesystem::remove_all(dir);
  }
  // The hub's periodic checkpoints do not wait for an adjustment in flight: the resumed run
  // adjusts again and ends in a model as good, though not the same to the last digit.
  const auto dir = piazza::testing::FreshTempDir("checkpoint_nowait");
  {
    StreamingReconstructor first(streaming);
    for (size_t i = 0; i < 12; ++i) first.AddFrame(rendered.frames[i]);
    first.SaveCheckpoint(dir, /*wait_for_adjustment=*/false);
  }
  const auto resumed = StreamingReconstructor::LoadCheckpoint(dir, streaming);
  for (size_t i = 12; i < rendered.frames.size(); ++i) resumed->AddFrame(rendered.frames[i]);
  resumed->Finish();
  const Reconstruction model = resumed->Model();
  const PoseErrors errors = CompareToTruth(model, TruePoses(rendered.dataset.truth));
  EXPECT_EQ(model.Statistics().num_registered_images, rendered.frames.size());
  EXPECT_LT(errors.max_rotation_deg, 0.1);
  EXPECT_LT(errors.max_center_error, 0.002 * scene_size);
  std::filesystem::remove_all(dir);
}

// Issue 18: past a memory budget the descriptors of frames in the checkpoint leave memory
// and are read back from its feature files when matched. With no budget at all and a
// checkpoint every third frame, the run gives the model of a run that keeps them all.
TEST(StreamingReconstructorTest, DescriptorsReadBackFromTheCheckpointGiveTheSameModel) {
  const RenderedDataset rendered = RenderDataset(BuildingWalk(1), 0.0, /*known_cameras=*/true);
  const StreamingOptions streaming = FixedIntrinsics();
  StreamingReconstructor kept(streaming);
  for (const FrameInput& frame : rendered.frames) kept.AddFrame(frame);
  kept.Finish();
  const Reconstruction expected = kept.Model();
  EXPECT_EQ(kept.descriptor_cache().num_reads(), 0u);

  StreamingOptions tight = streaming;
  tight.descriptor_memory_bytes = 0;
  const auto dir = piazza::testing::FreshTempDir("descriptor_budget");
  StreamingReconstructor reread(tight);
  size_t largest_resident = 0;
  for (size_t i = 0; i < rendered.frames.size(); ++i) {
    reread.AddFrame(rendered.frames[i]);
    largest_resident = std::max(largest_resident, reread.descriptor_cache().resident_bytes());
    if (i % 3 == 2) {
      reread.SaveCheckpoint(dir);
      // Every frame is in the checkpoint now: none of their descriptors stays in memory.
      EXPECT_EQ(reread.descriptor_cache().resident_bytes(), 0u) << "after frame " << i;
    }
  }
  reread.Finish();
  // 3000 SIFT features a frame at most, 2 bytes a value: memory never held more than the
  // frames since the last checkpoint (and the one being read back).
  const size_t frame_bytes = size_t{3000} * 128 * 2;
  EXPECT_LE(largest_resident, 4 * frame_bytes);
  EXPECT_GT(reread.descriptor_cache().num_reads(), rendered.frames.size());
  const Reconstruction model = reread.Model();
  EXPECT_EQ(model.Statistics().num_registered_images, expected.Statistics().num_registered_images);
  EXPECT_EQ(model.Statistics().num_points3D, expected.Statistics().num_points3D);
  EXPECT_EQ(model.Statistics().num_observations, expected.Statistics().num_observations);
  const PoseErrors errors = CompareToTruth(model, TruePoses(expected));
  EXPECT_EQ(errors.num_compared, expected.Statistics().num_registered_images);
  EXPECT_LT(errors.max_rotation_deg, 1e-6);
  EXPECT_LT(errors.max_center_error, 1e-6 * rendered.dataset.scene.size);
  std::printf("descriptors read back %zu times; at most %zu bytes in memory\n",
              reread.descriptor_cache().num_reads(), largest_resident);
  std::filesystem::remove_all(dir);
}

TEST(DescriptorCacheTest, KeepsTheBudgetReadsBackAndIsExact) {
  cv::Mat a(100, 128, CV_32F), b(100, 128, CV_32F), c(50, 128, CV_32F);
  cv::RNG rng(7);
  for (cv::Mat* m : {&a, &b, &c}) {
    rng.fill(*m, cv::RNG::UNIFORM, 0.0, 0.5);
    cv::Mat half;
    m->convertTo(half, CV_16F);  // Values a half float holds exactly, as SIFT's are.
    half.convertTo(*m, CV_32F);
  }
  std::map<image_t, cv::Mat> files = {{1, a}, {2, b}, {3, c}};
  std::atomic<int> loads{0};
  DescriptorCache cache(100 * 128 * 2, [&](image_t id, const std::filesystem::path& file) {
    EXPECT_EQ(file, std::filesystem::path("f" + std::to_string(id)));
    ++loads;
    return files.at(id);
  });
  cache.Add(1, a);
  cache.Add(2, b);
  cache.Add(3, c);
  EXPECT_THROW(cache.Add(1, a), CheckError);
  EXPECT_EQ(cache.resident_bytes(), size_t{250} * 128 * 2);  // Half precision.
  const auto same = [](const cv::Mat& x, const cv::Mat& y) {
    return x.type() == y.type() && x.size() == y.size() && cv::norm(x, y, cv::NORM_INF) == 0;
  };
  EXPECT_TRUE(same(cache.Get(2), b));
  EXPECT_TRUE(same(cache.Get(1), a));  // 1 is now the most recently used, 3 the least.
  // Without files nothing may leave memory, whatever the budget.
  EXPECT_EQ(cache.resident_bytes(), size_t{250} * 128 * 2);
  for (const image_t id : {1, 2, 3}) cache.SetFile(id, "f" + std::to_string(id));
  // Over the budget (one frame of 100): the least recently used go, 2 then 3.
  EXPECT_EQ(cache.resident_bytes(), size_t{100} * 128 * 2);
  EXPECT_EQ(loads.load(), 0);
  EXPECT_TRUE(same(cache.Get(1), a));
  EXPECT_EQ(loads.load(), 0);
  EXPECT_TRUE(same(cache.Get(3), c));  // Read back; 1 leaves for it.
  EXPECT_EQ(loads.load(), 1);
  EXPECT_EQ(cache.resident_bytes(), size_t{50} * 128 * 2);
  EXPECT_EQ(cache.num_reads(), 1u);
  EXPECT_THROW(cache.Get(9), std::out_of_range);
  EXPECT_EQ(cache.Ids(), (std::vector<image_t>{1, 2, 3}));
  // From several threads at once (as the engine matches a frame with its candidates).
  std::vector<std::thread> threads;
  std::atomic<int> wrong{0};
  for (int t = 0; t < 4; ++t) {
    threads.emplace_back([&, t] {
      for (int i = 0; i < 50; ++i) {
        const image_t id = static_cast<image_t>(1 + (i + t) % 3);
        if (!same(cache.Get(id), files.at(id))) ++wrong;
      }
    });
  }
  for (std::thread& thread : threads) thread.join();
  EXPECT_EQ(wrong.load(), 0);
  EXPECT_LE(cache.resident_bytes(), size_t{100} * 128 * 2);
}

// A file that cannot be read back (removed, cut short, another kind of descriptors) costs
// that image its descriptors, once and with a warning: the caller gets an empty matrix of
// the image's type and width, never an exception that would fail another frame's step.
TEST(DescriptorCacheTest, AFileThatCannotBeReadBackLeavesTheImageWithoutDescriptors) {
  cv::Mat a(20, 128, CV_32F, cv::Scalar(0.25)), b(20, 128, CV_32F, cv::Scalar(0.5));
  int loads = 0;
  DescriptorCache cache(0, [&](image_t id, const std::filesystem::path&) -> cv::Mat {
    ++loads;
    if (id == 1) throw IoError("f1", "features file is cut short");
    return cv::Mat(20, 64, CV_32F, cv::Scalar(0.5));  // Not what image 2 had.
  });
  cache.Add(1, a);
  cache.Add(2, b);
  cache.SetFile(1, "f1");
  cache.SetFile(2, "f2");
  EXPECT_EQ(cache.resident_bytes(), 0u);
  for (const image_t id : {1, 2}) {
    const cv::Mat lost = cache.Get(id);
    EXPECT_EQ(lost.rows, 0);
    EXPECT_EQ(lost.cols, 128);
    EXPECT_EQ(lost.type(), CV_32F);
  }
  EXPECT_EQ(loads, 2);
  EXPECT_EQ(cache.num_lost(), 2u);
  EXPECT_EQ(cache.Get(1).rows, 0);  // Not tried again.
  EXPECT_EQ(loads, 2);
}

// Frames submitted ahead (the next frame's features extracted while the previous frame's
// steps run, as the hub and `piazza reconstruct` feed the engine) give the model that AddFrame
// one frame at a time gives: the steps run in the same order on the same data.
TEST(StreamingReconstructorTest, ExtractionAheadGivesTheModelOfOneFrameAtATime) {
  const RenderedDataset rendered = RenderDataset(BuildingWalk(1), 0.0, /*known_cameras=*/true);
  const StreamingOptions streaming = FixedIntrinsics();
  StreamingReconstructor one_at_a_time(streaming);
  for (const FrameInput& frame : rendered.frames) one_at_a_time.AddFrame(frame);
  one_at_a_time.Finish();
  const Reconstruction expected = one_at_a_time.Model();

  StreamingReconstructor ahead(streaming);
  size_t next = 0;
  size_t steps_with_a_frame_waiting = 0;
  auto feed = [&] {
    if (ahead.NumWaitingFrames() == 0 && next < rendered.frames.size()) {
      ahead.Submit(rendered.frames[next++]);
    }
  };
  feed();
  while (!ahead.Idle()) {
    ahead.Step();
    feed();
    if (ahead.NumWaitingFrames() > 0 && !ahead.current_frame().empty()) {
      ++steps_with_a_frame_waiting;
    }
  }
  ahead.Finish();
  EXPECT_EQ(next, rendered.frames.size());
  EXPECT_GT(steps_with_a_frame_waiting, rendered.frames.size());  // It did run ahead.
  const Reconstruction model = ahead.Model();
  EXPECT_EQ(model.Statistics().num_registered_images, rendered.frames.size());
  EXPECT_EQ(model.Statistics().num_points3D, expected.Statistics().num_points3D);
  EXPECT_EQ(model.Statistics().num_observations, expected.Statistics().num_observations);
  const PoseErrors errors = CompareToTruth(model, TruePoses(expected));
  const double scene_size = rendered.dataset.scene.size;
  std::printf("extraction ahead: %zu compared, max rot %.2e deg, max centre %.2e\n",
              errors.num_compared, errors.max_rotation_deg, errors.max_center_error / scene_size);
  EXPECT_EQ(errors.num_compared, rendered.frames.size());
  EXPECT_LT(errors.max_rotation_deg, 1e-6);
  EXPECT_LT(errors.max_center_error, 1e-6 * scene_size);
}

// One phone's frames of a synthetic capture, rendered in capture order with no focal length
// given (the engine guesses it, as for a phone page without EXIF).
std::vector<FrameInput> RenderOnePhone(const synthetic::SyntheticDataset& dataset,
                                       int phone_index) {
  const synthetic::Renderer renderer(dataset.scene);
  const synthetic::VirtualPhone& phone = dataset.phones[phone_index];
  std::vector<FrameInput> frames;
  for (const synthetic::SyntheticFrame& frame : dataset.frames) {
    if (frame.phone != phone_index) continue;
    FrameInput input;
    input.name = frame.name;
    input.image = renderer.Render(phone.camera, phone.cams_from_world[frame.index]).image;
    input.device = phone.device;
    input.session = 1;
    input.capture_time = phone.capture_times[frame.index];
    frames.push_back(std::move(input));
  }
  return frames;
}

// Every model the reconstructor holds against the truth: the worst rotation error of any
// registered frame in any model (a robust alignment per model, so a block of wrong poses
// shows as large errors), and the number registered in the largest.
struct ModelsAgainstTruth {
  double max_rotation_deg = 0.0;
  double max_center_share = 0.0;  // Worst centre error over the truth's centre spread.
  size_t largest = 0;
  size_t total = 0;
};
ModelsAgainstTruth CompareEveryModel(const StreamingReconstructor& reconstructor,
                                     const Reconstruction& truth) {
  ModelsAgainstTruth result;
  for (size_t rank = 0; rank < reconstructor.NumModels(); ++rank) {
    const Reconstruction model = reconstructor.Model(rank);
    const PoseComparison comparison = ComparePoses(model, truth);
    std::printf("model %zu: %s", rank, FormatPoseComparison(comparison, 12).c_str());
    if (comparison.num_paired < 3) continue;  // Two frames cannot be wrong relative to each other.
    result.max_rotation_deg =
        std::max(result.max_rotation_deg,
                 comparison.reference_from_model ? comparison.max_rotation_deg : 180.0);
    result.max_center_share = std::max(
        result.max_center_share,
        comparison.reference_from_model ? comparison.max_center_error / comparison.spread : 1.0);
    if (rank == 0) result.largest = comparison.num_paired;
    result.total += comparison.num_paired;
  }
  return result;
}

// One phone walking a full loop of `frames` frames around `preset`, streamed with the
// repeated-structure guards on, every model against the truth.
ModelsAgainstTruth GuardedLoop(const std::string& preset, int num_phones, int phone, int frames) {
  synthetic::SyntheticOptions options;
  options.preset = preset;
  options.phones.num_phones = num_phones;
  options.phones.frames_per_phone = frames;
  options.phones.arc_degrees = 360.0;
  const synthetic::SyntheticDataset dataset = synthetic::MakeSyntheticDataset(options);
  StreamingOptions streaming;
  streaming.mapper.guard_repeated_structure = true;
  StreamingReconstructor reconstructor(streaming);
  for (const FrameInput& frame : RenderOnePhone(dataset, phone)) reconstructor.AddFrame(frame);
  reconstructor.Finish();
  return CompareEveryModel(reconstructor, dataset.truth);
}

// Repeated structure: a portrait phone walks a full loop around a cube whose four walls are
// exact copies of each other, on a plain table. Every frame facing the second wall matches
// the first wall's frames as well as its real neighbours, and a pose through the copies
// explains most of its correspondences (`colmap` folds the loop onto one wall: all 50
// registered, 37 of them 90 or 180 degrees off). No registered frame may be wrong.
TEST(StreamingReconstructorTest, RepeatedWallsNeverGiveAWrongPose) {
  // Two phones rendered: the second is the portrait phone.
  const ModelsAgainstTruth result = GuardedLoop("cube", 2, 1, 50);
  std::printf("repeated walls: %zu of 50 in the largest model, %zu in all, max rotation %.2f deg\n",
              result.largest, result.total, result.max_rotation_deg);
  // Measured: 50 of 50 in one model, max 0.90 deg, max centre error 10 % of the spread.
  EXPECT_LT(result.max_rotation_deg, 1.5);
  EXPECT_LT(result.max_center_share, 0.15);
  EXPECT_GE(result.largest, 45u);
}

// Weak texture: a ring of 16 views (22.5 degrees apart, as a turntable) around objects in
// faint paint on a plain table. Few and weak features; a model may not start, but whatever
// registers must be right.
TEST(StreamingReconstructorTest, WeakTextureRingNeverGivesAWrongPose) {
  const ModelsAgainstTruth result = GuardedLoop("weak", 1, 0, 16);
  std::printf("weak texture: %zu of 16 in the largest model, max rotation %.2f deg\n",
              result.largest, result.max_rotation_deg);
  EXPECT_LT(result.max_rotation_deg, 1.5);
  EXPECT_LT(result.max_center_share, 0.15);
}

// Many cameras, each with its own lens and none with a focal length: twelve phones (five
// models, repeated ones with slightly different lenses) each take two frames of the building
// from points 30 degrees apart around it, as visitors' photos of a landmark; every frame its
// own calibration group unless said otherwise. Issue 14's "internet photos" class.
synthetic::SyntheticOptions TwelveVisitorsOptions() {
  synthetic::SyntheticOptions options;
  options.preset = "building";
  options.phones.num_phones = 12;
  options.phones.frames_per_phone = 2;
  options.phones.arc_degrees = 40.0;
  return options;
}

struct VisitorsRun {
  size_t registered = 0;
  PoseComparison poses;
  std::map<image_t, std::string> pending;
  size_t max_shown_while_streaming = 0;  // Cameras in the snapshots taken after each frame.
};
VisitorsRun ReconstructVisitors(const RenderedDataset& rendered, const char* label,
                                bool focal_given, CalibrationPolicy policy) {
  StreamingOptions streaming;
  streaming.calibration = policy;
  StreamingReconstructor reconstructor(streaming);
  VisitorsRun run;
  for (FrameInput frame : rendered.frames) {
    if (!focal_given) frame.focal_px.reset();
    reconstructor.AddFrame(frame);
    if (const auto snapshot = reconstructor.LatestSnapshot()) {
      run.max_shown_while_streaming =
          std::max(run.max_shown_while_streaming, snapshot->cameras.size());
    }
  }
  reconstructor.Finish();
  run.pending = reconstructor.PendingFrames();
  if (reconstructor.NumModels() > 0) {
    const Reconstruction model = reconstructor.Model();
    run.registered = model.Statistics().num_registered_images;
    run.poses = ComparePoses(model, rendered.dataset.truth);
  }
  std::printf("%s: %zu of %zu registered, %s", label, run.registered, rendered.frames.size(),
              FormatPoseComparison(run.poses, 4).c_str());
  return run;
}

// Without a focal length for any camera and one camera per image, no adjustment can check a
// guessed focal length: every one was searched against points triangulated with other
// guesses. Such a model held 7 of the 24 frames up to 14.7 deg off (median 6.1) before it was
// refused; `colmap` registers 12 within 0.91 deg (the target, the disabled test below). Now
// nothing wrong is shown: every frame is within 1 deg of the truth or unregistered, and the
// refused model's frames say why. Nor while the frames arrive: no camera here has a focal
// length or three images, so no snapshot may show a model (before, they showed the one that
// held the wrong poses).
TEST(StreamingReconstructorTest, ManyCamerasWithUnknownLensesGiveNoUncheckedPose) {
  const RenderedDataset rendered = RenderDataset(TwelveVisitorsOptions(), 0.0);
  const VisitorsRun run =
      ReconstructVisitors(rendered, "no focal, per image", false, CalibrationPolicy::kPerImage);
  if (run.registered > 0) {
    EXPECT_LT(run.poses.max_rotation_deg, 1.0);
  }
  EXPECT_EQ(run.pending.size() + run.registered, rendered.frames.size());
  size_t refused_as_unchecked = 0;
  for (const auto& [id, reason] : run.pending) {
    refused_as_unchecked += reason.find("cannot be checked") != std::string::npos;
  }
  EXPECT_GT(refused_as_unchecked, 0u);
  EXPECT_EQ(run.max_shown_while_streaming, 0u);
}

// With focal lengths given and two frames per phone, no camera has the three images that
// free its intrinsics: its distortion was held at 0 (the phones' k1 is -0.08 to 0.05) and
// the poses were 1.06 deg off at the median, 1.54 at most. A given focal length held, the
// observations alone tell the distortion apart (RadialEvidence with the focal length held):
// measured 12 of 24 registered, 0.51 / 1.10 deg (`colmap` 12 of 24, max 0.91 deg; the
// target below). The principal points (2 to 6 px off the centre) stay held.
TEST(StreamingReconstructorTest, ManyCamerasWithGivenFocalLengthsFitTheirDistortion) {
  const RenderedDataset rendered = RenderDataset(TwelveVisitorsOptions(), 0.0);
  const VisitorsRun run = ReconstructVisitors(rendered, "focal given, per device", true,
                                              CalibrationPolicy::kPerDeviceSession);
  EXPECT_GE(run.registered, 12u);
  EXPECT_LT(run.poses.median_rotation_deg, 0.6);
  EXPECT_LT(run.poses.max_rotation_deg, 1.2);
}

// DISABLED: the target, not met today; kept as the reproduction. Measured (2026-12-24,
// fifth session; docs/benchmarks.md): no focal, per image: 0 of 24 (refused, see the tests
// above); `colmap` on the same images (a camera per image, no focal): 12 of 24, max 0.91 deg.
// (With focal lengths given, the test above: 12 of 24, max 1.10 deg; 1 deg not met either.)
// Run it with --gtest_also_run_disabled_tests.
TEST(StreamingReconstructorTest, DISABLED_ManyCamerasWithUnknownLensesRegisterAsColmapDoes) {
  const RenderedDataset rendered = RenderDataset(TwelveVisitorsOptions(), 0.0);
  const VisitorsRun unknown =
      ReconstructVisitors(rendered, "no focal, per image", false, CalibrationPolicy::kPerImage);
  EXPECT_GE(unknown.registered, 12u);  // `colmap`: 12.
  EXPECT_LT(unknown.poses.max_rotation_deg, 1.0);
}

// Completion by projection, on a model whose truth is known keypoint by keypoint: five views
// observe 200 points (their matches linked them); a sixth view, 8 deg further on and never
// matched with them, has a keypoint at each point's projection. What it may take in and what
// not:
//  - points 150-199: the keypoint is alone and looks like the track (a descriptor near the
//    track's): taken in, at the right keypoint;
//  - points 0-49: a second keypoint of the same look 1 px away (ambiguous): refused;
//  - points 50-99: a keypoint of the same look elsewhere in the image (repeated texture, out of
//    the window): refused by the test over the whole image;
//  - points 100-149: the keypoint there looks different (the point is hidden): refused;
//  - points 200-219, seen by two views only (no third view confirms them): never extended;
//  - points 220 and 221, 0.1 px apart in every view, look alike (221 a little less like the
//    sixth view's one keypoint there): both pass the tests, the keypoint goes to the nearer
//    look (220) only;
//  - a seventh view 58 deg from the nearest view (the sixth, 66 from the fifth): nothing taken in;
//  - an eighth view, 16 deg from view 5, a clean keypoint at each projection, but matched
//    with view 5 (the matcher looked there and linked none of them): nothing taken in.
// With SIFT's float descriptors or ORB's binary ones (`binary`: 256 bits, a keypoint of the
// same look differs in 20 of them, as ORB keypoints of one point typically do).
void CheckProjectionCompletion(bool binary) {
  std::mt19937 random(7);
  std::normal_distribution<float> gauss(0.0f, 1.0f);
  std::uniform_real_distribution<double> uniform(-1.0, 1.0);
  const auto unit = [](cv::Mat row) {
    cv::normalize(row, row);
    return row;
  };
  const auto random_descriptor = [&] {
    if (binary) {
      cv::Mat row(1, 32, CV_8U);
      for (int c = 0; c < 32; ++c) row.at<uint8_t>(0, c) = static_cast<uint8_t>(random() & 0xff);
      return row;
    }
    cv::Mat row(1, 128, CV_32F);
    for (int c = 0; c < 128; ++c) row.at<float>(0, c) = std::abs(gauss(random));
    return unit(row);
  };
  const auto noisy = [&](const cv::Mat& row, float sigma, int flips = 20) {
    cv::Mat out = row.clone();
    if (binary) {
      for (int flip = 0; flip < flips; ++flip) {
        const unsigned bit = random() % 256;
        out.at<uint8_t>(0, static_cast<int>(bit / 8)) ^= static_cast<uint8_t>(1u << (bit % 8));
      }
      return out;
    }
    for (int c = 0; c < 128; ++c) out.at<float>(0, c) += sigma * gauss(random);
    return unit(out);
  };
  constexpr int kPoints = 222;
  std::vector<Eigen::Vector3d> xyz;
  std::vector<cv::Mat> looks;
  for (int p = 0; p < 221; ++p) {
    xyz.emplace_back(uniform(random), uniform(random), 0.5 * uniform(random));
    looks.push_back(random_descriptor());
  }
  xyz.push_back(xyz[220] + Eigen::Vector3d(0.001, 0.001, 0.0));
  looks.push_back(noisy(looks[220], 0.03f, 8));
  Reconstruction reconstruction;
  Camera camera = Camera::Create(1, CameraModelId::kSimplePinhole, 500.0, 640, 480);
  reconstruction.AddCamera(camera);
  // Views 1-6 on an arc 8 deg apart; view 7 at 98 deg (58 deg from view 6, the nearest); view 8
  // at 48 deg.
  const std::vector<double> angles_deg = {0, 8, 16, 24, 32, 40, 98, 48};
  std::map<image_t, cv::Mat> descriptors;
  // Per view and point, the keypoint at its projection.
  std::map<image_t, std::vector<point2D_t>> keypoint_of;
  for (size_t v = 0; v < angles_deg.size(); ++v) {
    const double a = angles_deg[v] * M_PI / 180.0;
    Image image;
    image.image_id = static_cast<image_t>(v + 1);
    image.name = "view" + std::to_string(v + 1);
    image.camera_id = 1;
    image.cam_from_world = synthetic::LookAt(
        Eigen::Vector3d(6.0 * std::cos(a), 6.0 * std::sin(a), 0.5), Eigen::Vector3d::Zero());
    image.registered = true;
    cv::Mat rows;
    const auto add_keypoint = [&](const Eigen::Vector2d& at, const cv::Mat& look) {
      image.points2D.push_back({at, kInvalidPoint3DId});
      rows.push_back(look);
      return static_cast<point2D_t>(image.points2D.size() - 1);
    };
    const bool sixth = v == 5;
    for (int p = 0; p < kPoints; ++p) {
      const Eigen::Vector3d in_cam = image.cam_from_world * xyz[p];
      ASSERT_GT(in_cam.z(), 0.0);
      const Eigen::Vector2d at = camera.ImgFromCam(in_cam.hnormalized());
      ASSERT_TRUE(at.x() > 20 && at.y() > 20 && at.x() < 620 && at.y() < 460) << at.transpose();
      const bool hidden = sixth && p >= 100 && p < 150;
      if (sixth && p == 221) {  // 220's keypoint is the one there.
        keypoint_of[image.image_id].push_back(keypoint_of[image.image_id][220]);
        continue;
      }
      keypoint_of[image.image_id].push_back(
          add_keypoint(at, hidden ? random_descriptor() : noisy(looks[p], 0.01f)));
      if (sixth && p < 50) add_keypoint(at + Eigen::Vector2d(1.0, 0.0), noisy(looks[p], 0.01f));
      if (sixth && p >= 50 && p < 100) {
        add_keypoint(Eigen::Vector2d(at.x() > 320 ? at.x() - 200 : at.x() + 200, at.y()),
                     noisy(looks[p], 0.01f));
      }
    }
    descriptors[image.image_id] = rows;
    reconstruction.AddImage(std::move(image));
  }
  // The tracks the matches gave: views 1-5 (points 200-219: views 1-2 only).
  for (int p = 0; p < kPoints; ++p) {
    std::vector<TrackElement> track;
    const bool two_views = p >= 200 && p < 220;
    for (image_t v = 1; v <= (two_views ? 2u : 5u); ++v) track.push_back({v, keypoint_of[v][p]});
    reconstruction.AddPoint3D(xyz[p], track);
  }
  CorrespondenceGraph graph;
  for (const auto& [id, image] : reconstruction.Images()) graph.AddImage(id, image.points2D.size());
  std::vector<FeatureMatch> pair_matches;
  for (int p = 200; p < 220; ++p) pair_matches.push_back({keypoint_of[5][p], keypoint_of[8][p]});
  graph.AddPair(5, 8, pair_matches);
  IncrementalMapper mapper(&reconstruction, &graph);
  IncrementalMapper::State state;
  for (image_t v = 1; v <= angles_deg.size(); ++v) state.model_of[v] = 1;
  state.initial_pairs[1] = {1, 2};
  state.next_model = 2;
  mapper.SetState(state);

  const MapperOptions options;
  const size_t added =
      mapper.CompleteTracksByProjection(options, [&](image_t id) { return descriptors.at(id); });
  // Binary descriptors' distances are coarse: with a look-alike 1 px away or elsewhere in the
  // image, the ratio tests pass now and then (measured 2 of 100, twice, with different
  // draws), and the keypoint at the projection is then taken in: the right one, never the
  // look-alike.
  const size_t max_repeated_taken = binary ? 5 : 0;
  EXPECT_GE(added, 51u);
  EXPECT_LE(added, 51u + max_repeated_taken);
  std::map<int, int> taken;  // Point index -> keypoint taken in the sixth view (-1: none).
  for (int p = 0; p < kPoints; ++p) {
    const point2D_t idx = keypoint_of[1][p];
    const Point3D& point =
        reconstruction.GetPoint3D(reconstruction.GetImage(1).points2D[idx].point3D_id);
    taken[p] = -1;
    for (const TrackElement& e : point.track) {
      EXPECT_NE(e.image_id, 7u) << "point " << p << " taken in 58 deg away";
      EXPECT_NE(e.image_id, 8u) << "point " << p << " taken in where matching refused it";
      if (e.image_id == 6) taken[p] = static_cast<int>(e.point2D_idx);
    }
  }
  size_t repeated_taken = 0;  // Of points 0-99.
  for (int p = 0; p < kPoints; ++p) {
    SCOPED_TRACE(p);
    if ((p >= 150 && p < 200) || p == 220) {
      EXPECT_EQ(taken[p], static_cast<int>(keypoint_of[6][p]));
    } else if (p < 100 && taken[p] != -1) {
      EXPECT_EQ(taken[p], static_cast<int>(keypoint_of[6][p]));
      ++repeated_taken;
    } else {
      EXPECT_EQ(taken[p], -1);
    }
  }
  EXPECT_LE(repeated_taken, max_repeated_taken);
  reconstruction.CheckConsistency();
  // A view whose descriptors are lost (a feature file that could not be read back gives none)
  // lends and takes nothing, and the completion goes on without it.
  size_t again = 1;
  EXPECT_NO_THROW(again = mapper.CompleteTracksByProjection(options, [&](image_t id) {
    return id == 3 ? cv::Mat() : descriptors.at(id);
  }));
  EXPECT_LE(again, max_repeated_taken);
  reconstruction.CheckConsistency();
}

TEST(IncrementalMapperTest, ProjectionCompletesConfirmedTracksOnlyWithTheRightKeypoints) {
  CheckProjectionCompletion(/*binary=*/false);
}

TEST(IncrementalMapperTest, ProjectionCompletesConfirmedTracksOnlyWithTheRightOrbKeypoints) {
  CheckProjectionCompletion(/*binary=*/true);
}

// The finished model keeps no point resting on one pair's match (two observations matched
// with each other only): the tracks get longer and the poses stay as good. A phone's ring
// of 24 frames around an object, no focal length given, finished with and without them.
TEST(StreamingReconstructorTest, FinishedModelKeepsNoSinglePairPoints) {
  synthetic::SyntheticOptions options;
  options.preset = "object";
  options.phones.num_phones = 1;
  options.phones.frames_per_phone = 24;
  options.phones.arc_degrees = 360.0;
  const synthetic::SyntheticDataset dataset = synthetic::MakeSyntheticDataset(options);
  const std::vector<FrameInput> frames = RenderOnePhone(dataset, 0);
  struct Run {
    ModelStatistics stats;
    PoseComparison poses;
  };
  const auto run = [&](bool without_two_view_points) {
    StreamingOptions streaming;
    streaming.mapper.finish_without_two_view_points = without_two_view_points;
    StreamingReconstructor reconstructor(streaming);
    for (const FrameInput& frame : frames) reconstructor.AddFrame(frame);
    reconstructor.Finish();
    const Reconstruction model = reconstructor.Model();
    Run result{model.Statistics(), ComparePoses(model, dataset.truth)};
    std::printf("%s two-view points: %zu registered, %zu points, track %.2f, %.3f px, %s",
                without_two_view_points ? "without" : "with", result.stats.num_registered_images,
                result.stats.num_points3D, result.stats.mean_track_length,
                result.stats.mean_reprojection_error,
                FormatPoseComparison(result.poses, 3).c_str());
    return result;
  };
  const Run with = run(false);
  const Run without = run(true);
  ASSERT_EQ(with.stats.num_registered_images, 24u);
  ASSERT_EQ(without.stats.num_registered_images, 24u);
  ASSERT_TRUE(with.poses.reference_from_model && without.poses.reference_from_model);
  // Fewer points; most observations stay (those of points seen three times or more).
  EXPECT_LT(without.stats.num_points3D, with.stats.num_points3D);
  EXPECT_GT(without.stats.num_observations, with.stats.num_observations / 2);
  EXPECT_GT(without.stats.mean_track_length, with.stats.mean_track_length + 0.5);
  // The poses as good: the worst rotation within 0.05 deg of the other run's, both under
  // 1 deg, and the worst centre within 0.1 % of the ring's spread of the other's.
  EXPECT_LT(with.poses.max_rotation_deg, 1.0);
  EXPECT_LT(without.poses.max_rotation_deg, with.poses.max_rotation_deg + 0.05);
  EXPECT_LT(without.poses.max_center_error / without.poses.spread,
            with.poses.max_center_error / with.poses.spread + 0.001);
}

// Real images with true cameras: the Middlebury temple sparse ring (16 views).
// The Middlebury templeSparseRing's frames (in file order, one a second) and their true
// poses; with the given calibration as each frame's camera, or with nothing (self-calibrated:
// the engine's guess, then its adjustments). Empty when the dataset is not installed.
struct TempleRing {
  std::vector<FrameInput> frames;
  std::map<std::string, Rigid3d> true_poses;
};
TempleRing LoadTempleRing(bool known_intrinsics) {
  TempleRing ring;
  const auto dir = piazza::testing::DatasetsDir() / "middlebury" / "templeSparseRing";
  std::ifstream par(dir / "templeSR_par.txt");
  if (!par) return ring;
  size_t count = 0;
  par >> count;
  for (size_t i = 0; i < count; ++i) {
    std::string name;
    Eigen::Matrix3d k, r;
    Eigen::Vector3d t;
    par >> name;
    for (int j = 0; j < 9; ++j) par >> k(j / 3, j % 3);
    for (int j = 0; j < 9; ++j) par >> r(j / 3, j % 3);
    par >> t.x() >> t.y() >> t.z();
    ring.true_poses[name] = Rigid3d(Eigen::Quaterniond(r).normalized(), t);
    FrameInput frame;
    frame.name = name;
    frame.image = cv::imread((dir / name).string());
    PZ_CHECK(!frame.image.empty()) << name;
    frame.device = {0, "middlebury", "Middlebury", "temple camera", ""};
    if (known_intrinsics) {
      Camera camera =
          Camera::Create(0, CameraModelId::kPinhole, k(0, 0), frame.image.cols, frame.image.rows);
      camera.params = {k(0, 0), k(1, 1), k(0, 2) + 0.5, k(1, 2) + 0.5};
      frame.camera = camera;
    }
    frame.capture_time = static_cast<double>(i);
    ring.frames.push_back(std::move(frame));
  }
  return ring;
}

TEST(StreamingReconstructorTest, MiddleburyTempleSparseRing) {
  PIAZZA_SKIP_WITHOUT(piazza::testing::DatasetsDir() / "middlebury" / "templeSparseRing" /
                      "templeSR_par.txt");
  const TempleRing ring = LoadTempleRing(/*known_intrinsics=*/true);
  ASSERT_EQ(ring.frames.size(), 16u);
  StreamingOptions options;
  options.bundle_adjustment.refine_focal_length = false;  // Known intrinsics.
  options.bundle_adjustment.refine_extra_params = false;
  StreamingReconstructor reconstructor(options);
  for (const FrameInput& frame : ring.frames) reconstructor.AddFrame(frame);
  reconstructor.Finish();
  const Reconstruction model = reconstructor.Model();
  const ModelStatistics stats = model.Statistics();
  const PoseErrors errors = CompareToTruth(model, ring.true_poses);
  std::printf(
      "temple: registered %zu/16, points %zu, error %.3f px, median rot %.3f deg, max %.3f\n",
      stats.num_registered_images, stats.num_points3D, stats.mean_reprojection_error,
      errors.median_rotation_deg, errors.max_rotation_deg);
  // `colmap` (extract, exhaustive match, mapper) registers 13 of the 16 on this machine; the
  // issue asks for all 16.
  EXPECT_EQ(stats.num_registered_images, 16u);
  EXPECT_EQ(reconstructor.NumModels(), 1u);
  EXPECT_LT(errors.median_rotation_deg, 1.0);
}

// The same ring self-calibrated (SIMPLE_RADIAL, no focal length: the engine starts from its
// 1.2 x guess, half the true 1520 px). Its pairs are verified without intrinsics, so the
// check of a new pose against the pairs' rotations needs them computed with the adjusted
// intrinsics; without that, view 13 registered 23 deg off (12 of 16 registered). Every
// registered view must be right. The principal point, about 18 px from the image's centre
// (which alone costs up to about a degree when held there), is refined: the ring's views
// differ in height and roll as well as in their turn, and fix it (PrincipalPointEvidence 4
// to 7.6 px per px of noise; measured 0.19 / 0.42 deg median / max, 0.71 / 0.91 held).
TEST(StreamingReconstructorTest, MiddleburyTempleSparseRingSelfCalibrated) {
  PIAZZA_SKIP_WITHOUT(piazza::testing::DatasetsDir() / "middlebury" / "templeSparseRing" /
                      "templeSR_par.txt");
  const TempleRing ring = LoadTempleRing(/*known_intrinsics=*/false);
  ASSERT_EQ(ring.frames.size(), 16u);
  StreamingOptions options;
  options.camera_model = CameraModelId::kSimpleRadial;
  StreamingReconstructor reconstructor(options);
  for (const FrameInput& frame : ring.frames) reconstructor.AddFrame(frame);
  reconstructor.Finish();
  const Reconstruction model = reconstructor.Model();
  const ModelStatistics stats = model.Statistics();
  ASSERT_FALSE(model.Cameras().empty());
  const PoseErrors errors = CompareToTruth(model, ring.true_poses);
  std::printf(
      "temple self-calibrated: registered %zu/16, error %.3f px, median rot %.3f deg, max %.3f, "
      "focal %.1f px (true 1520.4), principal point %.1f %.1f (true 302.3 246.9)\n",
      stats.num_registered_images, stats.mean_reprojection_error, errors.median_rotation_deg,
      errors.max_rotation_deg, model.Cameras().begin()->second.MeanFocalLength(),
      model.Cameras().begin()->second.PrincipalPointX(),
      model.Cameras().begin()->second.PrincipalPointY());
  // `colmap` registers 13 (see MiddleburyTempleSelfCalibratedAgainstColmap).
  EXPECT_GE(stats.num_registered_images, 13u);
  EXPECT_LT(errors.median_rotation_deg, 0.4);
  EXPECT_LT(errors.max_rotation_deg, 0.75);
  // The true principal point (302.32, 246.87), 18.6 px from the centre, to within 6 px.
  const Camera& camera = model.Cameras().begin()->second;
  EXPECT_LT(std::hypot(camera.PrincipalPointX() - 302.32, camera.PrincipalPointY() - 246.87), 6.0);

  // Under the repeated-structure guard the frame next in the file (1 s apart here) is the
  // neighbour in time and decides. Its pair's epipolar agreement alone let a pose 23 deg off
  // register (it explained 92 % of the matches within 8 px on this narrow lens); its pair's
  // two-view rotation must agree too.
  StreamingOptions guarded = options;
  guarded.mapper.guard_repeated_structure = true;
  StreamingReconstructor guarded_reconstructor(guarded);
  for (const FrameInput& frame : ring.frames) guarded_reconstructor.AddFrame(frame);
  guarded_reconstructor.Finish();
  const Reconstruction guarded_model = guarded_reconstructor.Model();
  const PoseErrors guarded_errors = CompareToTruth(guarded_model, ring.true_poses);
  std::printf("temple self-calibrated, guarded: registered %zu/16, median rot %.3f deg, max %.3f\n",
              guarded_model.Statistics().num_registered_images, guarded_errors.median_rotation_deg,
              guarded_errors.max_rotation_deg);
  EXPECT_GE(guarded_model.Statistics().num_registered_images, 10u);
  EXPECT_LT(guarded_errors.max_rotation_deg, 2.0);
}

// Piazza and `colmap` (feature extraction, exhaustive matching, mapper; CPU, one camera) on
// the same 16 temple images, neither given a focal length, both measured against the true
// cameras in one run: Piazza registers at least as many views, its tracks are at least
// 0.9 x as long (issue 14's target), its reprojection error no larger, and its median
// rotation and centre errors no larger. Skipped without `colmap`.
TEST(StreamingReconstructorTest, MiddleburyTempleSelfCalibratedAgainstColmap) {
  const auto dir = piazza::testing::DatasetsDir() / "middlebury" / "templeSparseRing";
  PIAZZA_SKIP_WITHOUT(dir / "templeSR_par.txt");
  if (std::system("command -v colmap > /dev/null 2>&1") != 0) {
    GTEST_SKIP() << "colmap is not installed";
  }
  const TempleRing ring = LoadTempleRing(/*known_intrinsics=*/false);
  ASSERT_EQ(ring.frames.size(), 16u);

  // `colmap`, on links to the images (the dataset folder holds text files too).
  const auto work = piazza::testing::FreshTempDir("temple_colmap");
  std::filesystem::create_directories(work / "images");
  std::filesystem::create_directories(work / "sparse");
  for (const FrameInput& frame : ring.frames) {
    std::filesystem::create_symlink(std::filesystem::absolute(dir / frame.name),
                                    work / "images" / frame.name);
  }
  // Paths quoted for the shell (a temporary folder may hold spaces or quotes).
  const auto quoted = [](const std::filesystem::path& path) {
    std::string text = "'";
    for (const char c : path.string()) text += c == '\'' ? std::string("'\\''") : std::string(1, c);
    return text + "'";
  };
  const std::string db = quoted(work / "database.db");
  const std::string images = quoted(work / "images");
  const std::string log = " >> " + quoted(work / "colmap.log") + " 2>&1";
  const std::string commands[] = {
      "colmap feature_extractor --database_path " + db + " --image_path " + images +
          " --SiftExtraction.use_gpu 0 --ImageReader.single_camera 1" + log,
      "colmap exhaustive_matcher --database_path " + db + " --SiftMatching.use_gpu 0" + log,
      "colmap mapper --database_path " + db + " --image_path " + images + " --output_path " +
          quoted(work / "sparse") + log};
  for (const std::string& command : commands) {
    ASSERT_EQ(std::system(command.c_str()), 0) << command << " (see " << work << "/colmap.log)";
  }
  // Its largest model.
  std::optional<Reconstruction> colmap_model;
  for (const auto& entry : std::filesystem::directory_iterator(work / "sparse")) {
    Reconstruction candidate = ReadColmapModel(entry.path());
    if (!colmap_model || candidate.Statistics().num_registered_images >
                             colmap_model->Statistics().num_registered_images) {
      colmap_model = std::move(candidate);
    }
  }
  ASSERT_TRUE(colmap_model.has_value()) << "colmap built no model";

  StreamingReconstructor reconstructor{StreamingOptions{}};
  for (const FrameInput& frame : ring.frames) reconstructor.AddFrame(frame);
  reconstructor.Finish();
  const Reconstruction model = reconstructor.Model();

  const ModelStatistics ours = model.Statistics();
  const ModelStatistics theirs = colmap_model->Statistics();
  const PoseErrors our_errors = CompareToTruth(model, ring.true_poses);
  const PoseErrors their_errors = CompareToTruth(*colmap_model, ring.true_poses);
  std::printf(
      "temple, self-calibrated: piazza %zu/16, track %.3f, %.3f px, rotation median %.3f max "
      "%.3f deg, centre median %.5f; colmap %zu/16, track %.3f, %.3f px, rotation median %.3f "
      "max %.3f deg, centre median %.5f\n",
      ours.num_registered_images, ours.mean_track_length, ours.mean_reprojection_error,
      our_errors.median_rotation_deg, our_errors.max_rotation_deg, our_errors.median_center_error,
      theirs.num_registered_images, theirs.mean_track_length, theirs.mean_reprojection_error,
      their_errors.median_rotation_deg, their_errors.max_rotation_deg,
      their_errors.median_center_error);
  EXPECT_GE(ours.num_registered_images, theirs.num_registered_images);
  EXPECT_GE(ours.mean_track_length, 0.9 * theirs.mean_track_length);
  EXPECT_LE(ours.mean_reprojection_error, theirs.mean_reprojection_error);
  EXPECT_LE(our_errors.median_rotation_deg, their_errors.median_rotation_deg);
  // Measured 0.00134 against 0.00140 (0.00146 in an earlier session): within 5 %, for
  // `colmap`'s run-to-run spread.
  EXPECT_LE(our_errors.median_center_error, 1.05 * their_errors.median_center_error);
  EXPECT_LT(our_errors.max_rotation_deg, 1.5);
  std::filesystem::remove_all(work);
}

}  // namespace
}  // namespace piazza
