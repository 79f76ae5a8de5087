#include <gtest/gtest.h>

#include <opencv2/features2d.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <bitset>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <map>
#include <numeric>
#include <random>
#include <set>
#include <tuple>

#include "core/features/extraction.h"
#include "core/features/matching.h"
#include "core/features/retrieval.h"
#include "core/features/two_view_geometry.h"
#include "core/geometry/rigid3.h"
#include "core/synthetic/phones.h"
#include "core/synthetic/renderer.h"
#include "core/synthetic/scene.h"
#include "core/util/check.h"

namespace piazza {
namespace {

double Percentile(std::vector<double> values, double fraction) {
  PZ_CHECK(!values.empty());
  const auto nth = values.begin() + static_cast<std::ptrdiff_t>(fraction * (values.size() - 1));
  std::nth_element(values.begin(), nth, values.end());
  return *nth;
}

double AngleDeg(const Eigen::Vector3d& a, const Eigen::Vector3d& b) {
  return std::atan2(a.cross(b).norm(), a.dot(b)) * 180.0 / M_PI;
}

Eigen::Matrix3d CrossMatrix(const Eigen::Vector3d& t) {
  Eigen::Matrix3d m;
  m << 0, -t.z(), t.y(), t.z(), 0, -t.x(), -t.y(), t.x(), 0;
  return m;
}

// Distance in pixels of x2 to the epipolar line F x1 (both in pixels).
double EpipolarDistancePx(const Eigen::Matrix3d& f, const Eigen::Vector2d& x1,
                          const Eigen::Vector2d& x2) {
  const Eigen::Vector3d line = f * x1.homogeneous();
  return std::abs(x2.homogeneous().dot(line)) / line.head<2>().norm();
}

// Camera pose rotated by `degrees` about its own y axis, the centre unchanged.
Rigid3d RotateAboutCameraY(const Rigid3d& cam_from_world, double degrees) {
  const Eigen::Vector3d center = ProjectionCenter(cam_from_world);
  Rigid3d rotated;
  rotated.rotation =
      (Eigen::Quaterniond(Eigen::AngleAxisd(degrees * M_PI / 180.0, Eigen::Vector3d::UnitY())) *
       cam_from_world.rotation)
          .normalized();
  rotated.translation = -(rotated.rotation * center);
  return rotated;
}

// Phone 0 filming the building, 41 frames over a 200 degree arc (about 5 degrees apart):
// frames 10 and 11 (a single facade fills the view), frame 10 turned by 10 degrees about the
// camera's y axis, and frames 26 and 27 (a corner: two facades, the ground and a low wall),
// the latter also through a distortion-free lens. Each view is rendered and described on
// first use only, so a test (run alone by CTest) pays for the views it needs.
struct PairData {
  synthetic::Scene scene;
  Camera camera;          // The phone's RADIAL camera (1280 x 720).
  Camera pinhole_camera;  // SIMPLE_PINHOLE with the same f, cx, cy.
  Rigid3d pose10, pose11, pose_rotated, pose26, pose27;
};

const PairData& Pair() {
  static const PairData data = [] {
    PairData d;
    d.scene = synthetic::MakeScene("building", 1);
    synthetic::PhoneOptions phone_options;
    phone_options.frames_per_phone = 41;
    const std::vector<synthetic::VirtualPhone> phones =
        synthetic::MakePhones(d.scene, phone_options);
    d.camera = phones[0].camera;
    d.pinhole_camera = d.camera;
    d.pinhole_camera.model_id = CameraModelId::kSimplePinhole;
    d.pinhole_camera.params.resize(3);
    d.pose10 = phones[0].cams_from_world[10];
    d.pose11 = phones[0].cams_from_world[11];
    d.pose_rotated = RotateAboutCameraY(d.pose10, 10.0);
    d.pose26 = phones[0].cams_from_world[26];
    d.pose27 = phones[0].cams_from_world[27];
    return d;
  }();
  return data;
}

enum class ViewId { kFrame10, kFrame11, kRotated, kFrame26, kFrame27, kPinhole26, kPinhole27 };

struct View {
  cv::Mat image;
  FeatureSet features;  // With the default FeatureOptions.
};

const View& GetView(ViewId id) {
  static const synthetic::Renderer renderer(Pair().scene);
  static std::map<ViewId, View> views;
  const auto found = views.find(id);
  if (found != views.end()) return found->second;
  const PairData& pair = Pair();
  const std::map<ViewId, std::pair<const Camera*, const Rigid3d*>> sources = {
      {ViewId::kFrame10, {&pair.camera, &pair.pose10}},
      {ViewId::kFrame11, {&pair.camera, &pair.pose11}},
      {ViewId::kRotated, {&pair.camera, &pair.pose_rotated}},
      {ViewId::kFrame26, {&pair.camera, &pair.pose26}},
      {ViewId::kFrame27, {&pair.camera, &pair.pose27}},
      {ViewId::kPinhole26, {&pair.pinhole_camera, &pair.pose26}},
      {ViewId::kPinhole27, {&pair.pinhole_camera, &pair.pose27}}};
  const auto [camera, pose] = sources.at(id);
  View view;
  view.image = renderer.Render(*camera, *pose).image;
  view.features = ExtractSiftFeatures(view.image);
  return views.emplace(id, std::move(view)).first->second;
}

const FeatureSet& Features(ViewId id) { return GetView(id).features; }

// ---------------------------------------------------------------------------------------
// Extraction

TEST(FeatureExtractionTest, ManyUnitNormFeaturesInsideTheImage) {
  const FeatureSet& features = Features(ViewId::kFrame10);
  std::printf("[ extraction ] %zu features on a 1280x720 frame\n", features.size());
  EXPECT_GT(features.size(), 800u);  // Sky and distant ground carry no features.
  EXPECT_LE(features.size(), static_cast<size_t>(FeatureOptions{}.max_num_features));
  EXPECT_EQ(features.width, 1280u);
  EXPECT_EQ(features.height, 720u);
  ASSERT_EQ(features.scales.size(), features.size());
  ASSERT_EQ(features.descriptors.rows, static_cast<int>(features.size()));
  ASSERT_EQ(features.descriptors.cols, 128);
  ASSERT_EQ(features.descriptors.type(), CV_32F);
  for (size_t i = 0; i < features.size(); ++i) {
    const Eigen::Vector2d& x = features.keypoints[i];
    EXPECT_TRUE(x.x() >= 0 && x.x() <= 1280 && x.y() >= 0 && x.y() <= 720) << x.transpose();
    EXPECT_GT(features.scales[i], 0.0f);
    const cv::Mat row = features.descriptors.row(static_cast<int>(i));
    EXPECT_NEAR(cv::norm(row, cv::NORM_L2), 1.0, 1e-5);
    double min_value = 0;
    cv::minMaxLoc(row, &min_value);
    EXPECT_GE(min_value, 0.0);  // RootSIFT of non-negative SIFT.
  }
}

TEST(FeatureExtractionTest, DeterministicAndLimitedToTheStrongest) {
  const cv::Mat& image = GetView(ViewId::kFrame10).image;
  const FeatureSet& original = Features(ViewId::kFrame10);
  const FeatureSet again = ExtractSiftFeatures(image, {});
  ASSERT_EQ(again.size(), original.size());
  EXPECT_EQ(again.keypoints, original.keypoints);
  EXPECT_EQ(cv::norm(again.descriptors, original.descriptors, cv::NORM_INF), 0.0);

  FeatureOptions few;
  few.max_num_features = 300;
  few.root_sift = false;
  const FeatureSet strongest = ExtractSiftFeatures(image, few);
  EXPECT_EQ(strongest.size(), 300u);
  for (int i = 0; i < strongest.descriptors.rows; ++i) {
    EXPECT_NEAR(cv::norm(strongest.descriptors.row(i), cv::NORM_L2), 1.0, 1e-5);
  }
  // The strongest 300 are among the keypoints of the full set (a keypoint that is strong in
  // the full set stays strong); allow for a few that moved by less than a pixel.
  size_t found = 0;
  for (const Eigen::Vector2d& x : strongest.keypoints) {
    for (const Eigen::Vector2d& y : original.keypoints) {
      if ((x - y).norm() < 0.5) {
        ++found;
        break;
      }
    }
  }
  EXPECT_GT(found, 290u);
}

TEST(FeatureExtractionTest, DownscaledImageGivesKeypointsInOriginalPixels) {
  const cv::Mat& image = GetView(ViewId::kFrame10).image;
  const FeatureSet& original = Features(ViewId::kFrame10);
  // A 2x upscaled copy, downscaled back to 1280 x 720 inside the extractor.
  cv::Mat large;
  cv::resize(image, large, cv::Size(2560, 1440), 0, 0, cv::INTER_LINEAR);
  FeatureOptions options;
  options.max_image_size = 1280;
  const FeatureSet features = ExtractSiftFeatures(large, options);
  EXPECT_EQ(features.width, 2560u);
  EXPECT_EQ(features.height, 1440u);
  const double count_ratio =
      static_cast<double>(features.size()) / static_cast<double>(original.size());
  // Keypoint i of the large image, halved, lands on a keypoint of the original frame.
  std::vector<double> distances;
  for (size_t i = 0; i < features.size(); ++i) {
    const Eigen::Vector2d& x = features.keypoints[i];
    EXPECT_TRUE(x.x() >= 0 && x.x() <= 2560 && x.y() >= 0 && x.y() <= 1440) << x.transpose();
    double nearest = 1e9;
    for (const Eigen::Vector2d& y : original.keypoints) {
      nearest = std::min(nearest, (0.5 * x - y).norm());
    }
    distances.push_back(nearest);
  }
  const double median = Percentile(distances, 0.5);
  const double within_one = static_cast<double>(std::count_if(distances.begin(), distances.end(),
                                                              [](double d) { return d < 1.0; })) /
                            static_cast<double>(distances.size());
  const double mean_scale_ratio =
      std::accumulate(features.scales.begin(), features.scales.end(), 0.0) /
      std::accumulate(original.scales.begin(), original.scales.end(), 0.0) / count_ratio;
  std::printf(
      "[ extraction ] 2x upscaled: %zu features (%.2f of the original), median offset %.3f px, "
      "%.0f%% within 1 px, mean size ratio %.2f\n",
      features.size(), count_ratio, median, 100 * within_one, mean_scale_ratio);
  EXPECT_GT(count_ratio, 0.8);
  EXPECT_LT(count_ratio, 1.25);
  // In original pixels; a half-pixel convention error would show as 0.5 px.
  EXPECT_LT(median, 0.25);
  EXPECT_GT(within_one, 0.6);
  EXPECT_NEAR(mean_scale_ratio, 2.0, 0.2);
}

// Video frames and small photos get the video budget, 6-12 MP photos the photo budget; the
// budget follows the original size, not the downscaled detection image.
TEST(FeatureExtractionTest, LargePhotosGetThePhotoBudget) {
  const FeatureOptions options;
  EXPECT_EQ(options.FeatureBudget(1920, 1080), options.max_num_features);  // 1080p video.
  EXPECT_EQ(options.FeatureBudget(1600, 1200), options.max_num_features);
  EXPECT_EQ(options.FeatureBudget(3072, 2304), options.max_num_features_photo);  // 7 MP.
  EXPECT_EQ(options.FeatureBudget(4032, 3024), options.max_num_features_photo);  // 12 MP.
  EXPECT_GT(options.max_num_features_photo, options.max_num_features);
  // A textured 12 MP image keeps more than the video budget.
  const cv::Mat small = GetView(ViewId::kFrame10).image;
  cv::Mat large;
  cv::resize(small, large, cv::Size(4000, 3000), 0, 0, cv::INTER_CUBIC);
  cv::Mat noise(large.size(), large.type());
  cv::randn(noise, cv::Scalar::all(0), cv::Scalar::all(12));
  large += noise;  // Texture at every scale, so the detector has more than enough.
  FeatureOptions budget;
  budget.max_num_features = 500;
  budget.max_num_features_photo = 1500;
  EXPECT_EQ(ExtractSiftFeatures(large, budget).size(), 1500u);
  EXPECT_EQ(ExtractSiftFeatures(small, budget).size(), 500u);
}

TEST(FeatureExtractionTest, RejectsEmptyImagesAndInvalidOptions) {
  EXPECT_THROW(ExtractSiftFeatures(cv::Mat(), {}), CheckError);
  EXPECT_THROW(ExtractSiftFeatures(cv::Mat(10, 10, CV_32F, cv::Scalar(0)), {}), CheckError);
  FeatureOptions invalid;
  invalid.max_num_features = 0;
  EXPECT_THROW(ExtractSiftFeatures(GetView(ViewId::kFrame10).image, invalid), CheckError);
  // A featureless image is not an error.
  const FeatureSet none = ExtractSiftFeatures(cv::Mat(100, 100, CV_8UC1, cv::Scalar(128)), {});
  EXPECT_EQ(none.size(), 0u);
  EXPECT_EQ(none.descriptors.rows, 0);
}

// ORB: binary descriptors, spread over the image by the grid, deterministic, in original
// pixels when downscaled.
FeatureOptions OrbOptions() {
  FeatureOptions options;
  options.type = FeatureType::kOrb;
  return options;
}

// Cells of a grid of `cell`-pixel squares holding at least one keypoint.
size_t OccupiedCells(const std::vector<Eigen::Vector2d>& keypoints, double cell) {
  std::set<std::pair<int, int>> cells;
  for (const Eigen::Vector2d& x : keypoints) {
    cells.insert({static_cast<int>(x.x() / cell), static_cast<int>(x.y() / cell)});
  }
  return cells.size();
}

TEST(OrbExtractionTest, BinaryFeaturesSpreadOverTheImage) {
  const cv::Mat& image = GetView(ViewId::kFrame10).image;
  const FeatureSet orb = ExtractFeatures(image, OrbOptions());
  EXPECT_GT(orb.size(), 1500u);
  EXPECT_LE(orb.size(), static_cast<size_t>(FeatureOptions{}.max_num_features));
  EXPECT_EQ(orb.width, 1280u);
  EXPECT_EQ(orb.height, 720u);
  ASSERT_EQ(orb.scales.size(), orb.size());
  ASSERT_EQ(orb.descriptors.rows, static_cast<int>(orb.size()));
  ASSERT_EQ(orb.descriptors.cols, 32);
  ASSERT_EQ(orb.descriptors.type(), CV_8U);
  for (size_t i = 0; i < orb.size(); ++i) {
    const Eigen::Vector2d& x = orb.keypoints[i];
    EXPECT_TRUE(x.x() >= 0 && x.x() <= 1280 && x.y() >= 0 && x.y() <= 720) << x.transpose();
    EXPECT_GE(orb.scales[i], 31.0f);  // The patch size at the finest level.
  }
  const FeatureSet again = ExtractFeatures(image, OrbOptions());
  EXPECT_EQ(again.keypoints, orb.keypoints);
  EXPECT_EQ(cv::norm(again.descriptors, orb.descriptors, cv::NORM_INF), 0.0);

  // Spread: keeping 800 of them, OpenCV's ORB alone leaves more of the image empty (its
  // corners bunch on the strongest texture) than the grid does.
  FeatureOptions few = OrbOptions();
  few.max_num_features = 800;
  const FeatureSet spread = ExtractFeatures(image, few);
  ASSERT_EQ(spread.size(), 800u);
  const cv::Ptr<cv::ORB> plain =
      cv::ORB::create(800, 1.2f, 8, 31, 0, 2, cv::ORB::HARRIS_SCORE, 31, few.orb_fast_threshold);
  std::vector<cv::KeyPoint> plain_keypoints;
  plain->detect(image, plain_keypoints);
  std::vector<Eigen::Vector2d> plain_xy;
  for (const cv::KeyPoint& k : plain_keypoints) plain_xy.emplace_back(k.pt.x + 0.5, k.pt.y + 0.5);
  const double cell = 40.0;
  const size_t grid_cells = OccupiedCells(spread.keypoints, cell);
  const size_t plain_cells = OccupiedCells(plain_xy, cell);
  std::printf("[ orb ] %zu features; of 800, occupied 40 px cells: grid %zu, plain ORB %zu (%zu)\n",
              orb.size(), grid_cells, plain_cells, plain_keypoints.size());
  EXPECT_GT(grid_cells, plain_cells * 11 / 10);

  // Downscaled inside the extractor: keypoints in original pixels.
  cv::Mat large;
  cv::resize(image, large, cv::Size(2560, 1440), 0, 0, cv::INTER_LINEAR);
  FeatureOptions downscale = OrbOptions();
  downscale.max_image_size = 1280;
  const FeatureSet scaled = ExtractFeatures(large, downscale);
  EXPECT_EQ(scaled.width, 2560u);
  std::vector<double> distances;
  for (const Eigen::Vector2d& x : scaled.keypoints) {
    double nearest = 1e9;
    for (const Eigen::Vector2d& y : orb.keypoints)
      nearest = std::min(nearest, (0.5 * x - y).norm());
    distances.push_back(nearest);
  }
  const double median = Percentile(distances, 0.5);
  std::printf("[ orb ] 2x upscaled: %zu features, median offset %.3f px\n", scaled.size(), median);
  EXPECT_LT(median, 0.25);  // A half-pixel convention error would show as 0.5 px.

  EXPECT_THROW(ExtractFeatures(cv::Mat(), OrbOptions()), CheckError);
  const FeatureSet none =
      ExtractFeatures(cv::Mat(100, 100, CV_8UC1, cv::Scalar(128)), OrbOptions());
  EXPECT_EQ(none.size(), 0u);
  EXPECT_EQ(FeatureTypeFromName("orb"), FeatureType::kOrb);
  EXPECT_EQ(FeatureTypeFromName("sift"), FeatureType::kSift);
  EXPECT_FALSE(FeatureTypeFromName("surf").has_value());
}

// ---------------------------------------------------------------------------------------
// Matching

cv::Mat UnitRows(const std::vector<std::vector<std::pair<int, float>>>& rows) {
  cv::Mat mat(static_cast<int>(rows.size()), 128, CV_32F, cv::Scalar(0));
  for (size_t r = 0; r < rows.size(); ++r) {
    for (const auto& [index, value] : rows[r]) mat.at<float>(static_cast<int>(r), index) = value;
    cv::Mat row = mat.row(static_cast<int>(r));
    row /= cv::norm(row);
  }
  return mat;
}

TEST(FeatureMatchingTest, RatioDistanceAndCrossChecks) {
  const cv::Mat descriptors2 = UnitRows({{{0, 1.f}, {5, 0.1f}},    // 0
                                         {{1, 1.f}},               // 1
                                         {{2, 1.f}},               // 2
                                         {{3, 1.f}},               // 3
                                         {{4, 1.f}}});             // 4
  const cv::Mat descriptors1 = UnitRows({{{0, 1.f}},               // 0: -> 0, distance 0.1
                                         {{1, 1.f}, {9, 0.1f}},    // 1: -> 1, distance 0.1
                                         {{2, 1.f}, {3, 0.9f}},    // 2: 2 or 3, ratio 0.88
                                         {{4, 1.f}, {7, 1.f}},     // 3: -> 4 at distance 0.77
                                         {{0, 1.f}, {8, 0.6f}}});  // 4: -> 0, but 0 prefers 0
  MatchOptions options;
  EXPECT_EQ(MatchFeatures(descriptors1, descriptors2, options),
            (std::vector<FeatureMatch>{{0, 0}, {1, 1}}));
  options.cross_check = false;
  EXPECT_EQ(MatchFeatures(descriptors1, descriptors2, options),
            (std::vector<FeatureMatch>{{0, 0}, {1, 1}, {4, 0}}));
  options.max_distance = 1.0;
  EXPECT_EQ(MatchFeatures(descriptors1, descriptors2, options),
            (std::vector<FeatureMatch>{{0, 0}, {1, 1}, {3, 4}, {4, 0}}));
  options.max_ratio = 0.95;
  EXPECT_EQ(MatchFeatures(descriptors1, descriptors2, options),
            (std::vector<FeatureMatch>{{0, 0}, {1, 1}, {2, 2}, {3, 4}, {4, 0}}));
  options.cross_check = true;
  EXPECT_EQ(MatchFeatures(descriptors1, descriptors2, options),
            (std::vector<FeatureMatch>{{0, 0}, {1, 1}, {2, 2}, {3, 4}}));

  EXPECT_TRUE(MatchFeatures(cv::Mat(), descriptors2, {}).empty());
  EXPECT_TRUE(MatchFeatures(descriptors1, cv::Mat(0, 128, CV_32F), {}).empty());
  EXPECT_THROW(MatchFeatures(descriptors1, cv::Mat(3, 64, CV_32F, cv::Scalar(0)), {}), CheckError);
  MatchOptions invalid;
  invalid.max_ratio = 1.5;
  EXPECT_THROW(MatchFeatures(descriptors1, descriptors2, invalid), CheckError);
}

// The matcher (an AVX2 kernel on CPUs that have it, OpenCV's GEMM otherwise) against a
// plain search in double precision, on sizes that leave partial blocks: the same matches.
TEST(FeatureMatchingTest, AgreesWithAPlainSearchInDoublePrecision) {
  cv::RNG rng(11);
  auto unit_rows = [&](int rows) {
    cv::Mat mat(rows, 128, CV_32F);
    rng.fill(mat, cv::RNG::UNIFORM, 0.0, 1.0);
    for (int r = 0; r < rows; ++r) mat.row(r) /= cv::norm(mat.row(r));
    return mat;
  };
  const cv::Mat descriptors1 = unit_rows(301);
  cv::Mat descriptors2 = unit_rows(259);
  for (int r = 0; r < 200; ++r) {  // 200 noisy copies of rows of the first set.
    cv::Mat noisy = descriptors1.row(r) + 0.02 * unit_rows(1);
    noisy /= cv::norm(noisy);
    noisy.copyTo(descriptors2.row(r + 40));
  }
  const MatchOptions options;
  auto nearest_two = [](const cv::Mat& from, int row, const cv::Mat& to) {
    std::vector<std::pair<double, int>> distances;
    for (int j = 0; j < to.rows; ++j) {
      double squared = 0;
      for (int k = 0; k < 128; ++k) {
        const double d = double(from.at<float>(row, k)) - double(to.at<float>(j, k));
        squared += d * d;
      }
      distances.emplace_back(std::sqrt(squared), j);
    }
    std::partial_sort(distances.begin(), distances.begin() + 2, distances.end());
    return std::make_pair(distances[0], distances[1].first);
  };
  auto accepted = [&](const cv::Mat& from, int row, const cv::Mat& to) {
    const auto [best, second] = nearest_two(from, row, to);
    const bool ok = best.first <= options.max_distance && best.first < options.max_ratio * second;
    return ok ? best.second : -1;
  };
  std::vector<FeatureMatch> expected;
  for (int i = 0; i < descriptors1.rows; ++i) {
    const int j = accepted(descriptors1, i, descriptors2);
    if (j >= 0 && accepted(descriptors2, j, descriptors1) == i) {
      expected.push_back({static_cast<point2D_t>(i), static_cast<point2D_t>(j)});
    }
  }
  EXPECT_GE(expected.size(), 190u);
  EXPECT_EQ(MatchFeatures(descriptors1, descriptors2, options), expected);
  // Every kernel this CPU has gives the same matches, on whole and on partial blocks (301 and
  // 259 rows are no multiples of the kernels' 3 x 4, 12 x 32 and 256-row blocks), and on
  // rows that are not contiguous in memory (the portable path).
  int kernels = 0;
  for (const MatchKernel kernel :
       {MatchKernel::kPortable, MatchKernel::kAvx2, MatchKernel::kAvx512, MatchKernel::kAmx}) {
    if (!MatchKernelAvailable(kernel)) continue;
    ++kernels;
    MatchOptions pinned = options;
    pinned.kernel = kernel;
    EXPECT_EQ(MatchFeatures(descriptors1, descriptors2, pinned), expected)
        << "kernel " << static_cast<int>(kernel);
  }
  EXPECT_GE(kernels, 1);
  // The first half of a 256-column matrix: rows not contiguous.
  cv::Mat doubled(descriptors1.rows, 256, CV_32F, cv::Scalar(0));
  descriptors1.copyTo(doubled.colRange(0, 128));
  const cv::Mat wide = doubled.colRange(0, 128);
  ASSERT_FALSE(wide.isContinuous());
  MatchOptions avx = options;
  avx.kernel =
      MatchKernelAvailable(MatchKernel::kAvx512) ? MatchKernel::kAvx512 : MatchKernel::kAuto;
  EXPECT_EQ(MatchFeatures(wide, descriptors2, avx), expected);
}

// The AMX kernel splits each descriptor into two bfloat16 parts, which hold the engine's
// half-precision descriptors exactly, and leaves out only the product of the two low parts
// (below 2^-16 of a component's product): on real SIFT descriptors of two rendered frames,
// rounded to half precision as the engine does, it finds the float kernel's matches.
TEST(FeatureMatchingTest, AmxFindsTheFloatKernelsMatches) {
  if (!MatchKernelAvailable(MatchKernel::kAmx) || !MatchKernelAvailable(MatchKernel::kAvx512)) {
    GTEST_SKIP() << "no AMX on this CPU";
  }
  auto half = [](const cv::Mat& in) {
    cv::Mat rounded, out;
    in.convertTo(rounded, CV_16F);
    rounded.convertTo(out, CV_32F);
    return out;
  };
  const cv::Mat a = half(Features(ViewId::kFrame10).descriptors);
  const cv::Mat b = half(Features(ViewId::kFrame11).descriptors);
  ASSERT_GT(a.rows, 1000);
  MatchOptions amx, reference;
  amx.kernel = MatchKernel::kAmx;
  reference.kernel = MatchKernel::kAvx512;
  const std::vector<FeatureMatch> expected = MatchFeatures(a, b, reference);
  EXPECT_GT(expected.size(), 100u);
  EXPECT_EQ(MatchFeatures(a, b, amx), expected);
  // Odd sizes: partial 32-row blocks on both sides.
  const cv::Mat a_part = a.rowRange(0, 1001).clone(), b_part = b.rowRange(3, 970).clone();
  EXPECT_EQ(MatchFeatures(a_part, b_part, amx), MatchFeatures(a_part, b_part, reference));
}

TEST(FeatureMatchingTest, MutualMatchesAreASubsetOfOneWayMatchesAndMostlyCorrect) {
  const PairData& pair = Pair();
  MatchOptions one_way_options;
  one_way_options.cross_check = false;
  const std::vector<FeatureMatch> one_way =
      MatchFeatures(Features(ViewId::kFrame10).descriptors, Features(ViewId::kFrame11).descriptors,
                    one_way_options);
  const std::vector<FeatureMatch> mutual = MatchFeatures(
      Features(ViewId::kFrame10).descriptors, Features(ViewId::kFrame11).descriptors, {});
  auto by_idx1 = [](const FeatureMatch& a, const FeatureMatch& b) { return a.idx1 < b.idx1; };
  auto lexicographic = [](const FeatureMatch& a, const FeatureMatch& b) {
    return std::tie(a.idx1, a.idx2) < std::tie(b.idx1, b.idx2);
  };
  EXPECT_TRUE(std::is_sorted(one_way.begin(), one_way.end(), by_idx1));
  EXPECT_TRUE(std::adjacent_find(one_way.begin(), one_way.end(), [](auto& a, auto& b) {
                return a.idx1 == b.idx1;
              }) == one_way.end());
  EXPECT_TRUE(
      std::includes(one_way.begin(), one_way.end(), mutual.begin(), mutual.end(), lexicographic));
  std::vector<point2D_t> idx2s;
  for (const FeatureMatch& match : mutual) idx2s.push_back(match.idx2);
  std::sort(idx2s.begin(), idx2s.end());
  EXPECT_TRUE(std::adjacent_find(idx2s.begin(), idx2s.end()) == idx2s.end());

  // A stricter ratio keeps a subset.
  MatchOptions strict;
  strict.max_ratio = 0.6;
  const std::vector<FeatureMatch> strict_matches = MatchFeatures(
      Features(ViewId::kFrame10).descriptors, Features(ViewId::kFrame11).descriptors, strict);
  EXPECT_TRUE(std::includes(mutual.begin(), mutual.end(), strict_matches.begin(),
                            strict_matches.end(), lexicographic));
  EXPECT_LT(strict_matches.size(), mutual.size());

  // Against the truth: epipolar distance under the true relative pose, in pixels of the
  // undistorted image.
  const Rigid3d truth = pair.pose11 * pair.pose10.Inverse();
  const Eigen::Matrix3d essential =
      CrossMatrix(truth.translation) * truth.rotation.toRotationMatrix();
  const double focal = pair.camera.MeanFocalLength();
  auto correct_fraction = [&](const std::vector<FeatureMatch>& matches) {
    size_t correct = 0;
    for (const FeatureMatch& match : matches) {
      const Eigen::Vector2d u1 =
          pair.camera.CamFromImg(Features(ViewId::kFrame10).keypoints[match.idx1]);
      const Eigen::Vector2d u2 =
          pair.camera.CamFromImg(Features(ViewId::kFrame11).keypoints[match.idx2]);
      correct += focal * EpipolarDistancePx(essential, u1, u2) < 2.0 ? 1 : 0;
    }
    return static_cast<double>(correct) / static_cast<double>(matches.size());
  };
  const double one_way_correct = correct_fraction(one_way);
  const double mutual_correct = correct_fraction(mutual);
  std::printf(
      "[ matching ] one-way %zu (%.1f%% correct), mutual %zu (%.1f%% correct), ratio 0.6 %zu\n",
      one_way.size(), 100 * one_way_correct, mutual.size(), 100 * mutual_correct,
      strict_matches.size());
  EXPECT_GT(mutual.size(), 400u);
  EXPECT_GT(mutual_correct, 0.85);
  EXPECT_GE(mutual_correct, one_way_correct);
}

// Binary descriptors: 256 random bits, and copies with chosen bits flipped.
using Bits = std::bitset<256>;

Bits RandomBits(std::mt19937& rng) {
  Bits bits;
  for (size_t k = 0; k < bits.size(); ++k) bits[k] = (rng() & 1) != 0;
  return bits;
}

Bits Flipped(Bits bits, size_t first, size_t count) {
  for (size_t k = first; k < first + count; ++k) bits.flip(k);
  return bits;
}

cv::Mat BinaryRows(const std::vector<Bits>& rows) {
  cv::Mat mat(static_cast<int>(rows.size()), 32, CV_8U, cv::Scalar(0));
  for (size_t r = 0; r < rows.size(); ++r) {
    for (size_t k = 0; k < 256; ++k) {
      if (rows[r][k]) mat.at<uint8_t>(static_cast<int>(r), static_cast<int>(k / 8)) |= 1 << (k % 8);
    }
  }
  return mat;
}

TEST(FeatureMatchingTest, HammingRatioDistanceAndCrossChecks) {
  std::mt19937 rng(5);
  const Bits r0 = RandomBits(rng), r1 = RandomBits(rng), r2 = RandomBits(rng);
  const Bits r3 = Flipped(r2, 0, 20);  // 20 bits from r2.
  const cv::Mat descriptors2 = BinaryRows({r0, r1, r2, r3, RandomBits(rng)});
  const cv::Mat descriptors1 = BinaryRows({
      Flipped(r0, 100, 5),  // 0: -> 0 at 5 bits.
      Flipped(r1, 0, 70),   // 1: -> 1 at 70 bits, beyond the distance bound.
      Flipped(r2, 0, 9),    // 2: 9 bits from r2, 11 from r3: ratio 0.82.
      Flipped(r0, 200, 8),  // 3: -> 0 at 8 bits, but 0 prefers 0.
  });
  MatchOptions options;
  EXPECT_EQ(MatchFeatures(descriptors1, descriptors2, options),
            (std::vector<FeatureMatch>{{0, 0}, {2, 2}}));
  options.cross_check = false;
  EXPECT_EQ(MatchFeatures(descriptors1, descriptors2, options),
            (std::vector<FeatureMatch>{{0, 0}, {2, 2}, {3, 0}}));
  options.max_hamming_distance = 80;
  EXPECT_EQ(MatchFeatures(descriptors1, descriptors2, options),
            (std::vector<FeatureMatch>{{0, 0}, {1, 1}, {2, 2}, {3, 0}}));
  options.max_ratio_hamming = 0.8;  // Row 2 is now ambiguous.
  EXPECT_EQ(MatchFeatures(descriptors1, descriptors2, options),
            (std::vector<FeatureMatch>{{0, 0}, {1, 1}, {3, 0}}));

  EXPECT_TRUE(MatchFeatures(descriptors1, cv::Mat(0, 32, CV_8U), {}).empty());
  EXPECT_THROW(MatchFeatures(descriptors1, cv::Mat(3, 32, CV_32F, cv::Scalar(0)), {}),
               CheckError);  // Binary against float.
  EXPECT_THROW(
      MatchFeatures(cv::Mat(3, 12, CV_8U, cv::Scalar(0)), cv::Mat(3, 12, CV_8U, cv::Scalar(0)), {}),
      CheckError);  // Not whole 64-bit words.
}

// The Hamming matcher (POPCNT and AVX2 on CPUs that have them) against a plain search with
// std::bitset: the same matches, on sizes that are not multiples of any lane count.
TEST(FeatureMatchingTest, HammingAgreesWithAPlainSearch) {
  std::mt19937 rng(17);
  std::vector<Bits> set1, set2;
  for (int i = 0; i < 301; ++i) set1.push_back(RandomBits(rng));
  for (int j = 0; j < 259; ++j) set2.push_back(RandomBits(rng));
  for (int r = 0; r < 200; ++r) {  // 200 noisy copies (0 to 59 bits flipped at random).
    Bits copy = set1[r];
    const int flips = static_cast<int>(rng() % 60);
    for (int f = 0; f < flips; ++f) copy.flip(rng() % 256);
    set2[r + 40] = copy;
  }
  const MatchOptions options;
  auto accepted = [&](const std::vector<Bits>& from, size_t row, const std::vector<Bits>& to) {
    std::vector<std::pair<int, int>> distances;
    for (size_t j = 0; j < to.size(); ++j) {
      distances.emplace_back(static_cast<int>((from[row] ^ to[j]).count()), static_cast<int>(j));
    }
    std::partial_sort(distances.begin(), distances.begin() + 2, distances.end());
    const bool ok = distances[0].first <= options.max_hamming_distance &&
                    distances[0].first < options.max_ratio_hamming * distances[1].first;
    return ok ? distances[0].second : -1;
  };
  std::vector<FeatureMatch> expected;
  for (size_t i = 0; i < set1.size(); ++i) {
    const int j = accepted(set1, i, set2);
    if (j >= 0 && accepted(set2, static_cast<size_t>(j), set1) == static_cast<int>(i)) {
      expected.push_back({static_cast<point2D_t>(i), static_cast<point2D_t>(j)});
    }
  }
  EXPECT_GE(expected.size(), 180u);
  EXPECT_EQ(MatchFeatures(BinaryRows(set1), BinaryRows(set2), options), expected);
}

// On two neighbouring rendered frames, ORB's mutual matches are mostly right.
TEST(FeatureMatchingTest, OrbMatchesOfNeighbouringFramesAreMostlyCorrect) {
  const PairData& pair = Pair();
  const FeatureSet a = ExtractFeatures(GetView(ViewId::kFrame10).image, OrbOptions());
  const FeatureSet b = ExtractFeatures(GetView(ViewId::kFrame11).image, OrbOptions());
  const std::vector<FeatureMatch> matches = MatchFeatures(a.descriptors, b.descriptors, {});
  const Rigid3d truth = pair.pose11 * pair.pose10.Inverse();
  const Eigen::Matrix3d essential =
      CrossMatrix(truth.translation) * truth.rotation.toRotationMatrix();
  const double focal = pair.camera.MeanFocalLength();
  size_t correct = 0;
  for (const FeatureMatch& match : matches) {
    const Eigen::Vector2d u1 = pair.camera.CamFromImg(a.keypoints[match.idx1]);
    const Eigen::Vector2d u2 = pair.camera.CamFromImg(b.keypoints[match.idx2]);
    correct += focal * EpipolarDistancePx(essential, u1, u2) < 2.0 ? 1 : 0;
  }
  const double fraction = static_cast<double>(correct) / static_cast<double>(matches.size());
  std::printf("[ matching ] ORB mutual %zu (%.1f%% correct)\n", matches.size(), 100 * fraction);
  EXPECT_GT(matches.size(), 150u);
  EXPECT_GT(correct, 100u);
  EXPECT_GT(fraction, 0.5);
}

// ---------------------------------------------------------------------------------------
// Two-view geometry

struct PoseErrors {
  double rotation_deg = 0.0;
  double translation_deg = 0.0;  // Angle between the translation directions.
};

PoseErrors RelativePoseErrors(const Rigid3d& estimate, const Rigid3d& truth) {
  return {RotationAngleDeg(estimate.rotation, truth.rotation),
          AngleDeg(estimate.translation, truth.translation)};
}

bool IsOrderedSubset(const std::vector<FeatureMatch>& subset,
                     const std::vector<FeatureMatch>& set) {
  auto lexicographic = [](const FeatureMatch& a, const FeatureMatch& b) {
    return std::tie(a.idx1, a.idx2) < std::tie(b.idx1, b.idx2);
  };
  return std::is_sorted(subset.begin(), subset.end(), lexicographic) &&
         std::includes(set.begin(), set.end(), subset.begin(), subset.end(), lexicographic);
}

TEST(TwoViewGeometryTest, CalibratedPairFiveDegreesApartAtACorner) {
  const PairData& pair = Pair();
  const std::vector<FeatureMatch> matches =
      MatchFeatures(Features(ViewId::kFrame26).descriptors, Features(ViewId::kFrame27).descriptors);
  const TwoViewGeometry geometry =
      EstimateTwoViewGeometry(pair.camera, Features(ViewId::kFrame26).keypoints, pair.camera,
                              Features(ViewId::kFrame27).keypoints, matches, /*calibrated=*/true);
  const Rigid3d truth = pair.pose27 * pair.pose26.Inverse();
  const PoseErrors errors = RelativePoseErrors(geometry.cam2_from_cam1, truth);
  std::printf(
      "[ two-view ] frames 26-27 (corner), calibrated: %zu matches, %zu inliers, %zu homography "
      "inliers, rotation %.2f deg (error %.3f deg), translation direction error %.3f deg, "
      "median triangulation angle %.2f deg\n",
      matches.size(), geometry.inlier_matches.size(), geometry.num_homography_inliers,
      RotationAngleDeg(pair.pose26.rotation, pair.pose27.rotation), errors.rotation_deg,
      errors.translation_deg, geometry.median_triangulation_angle_deg);
  EXPECT_EQ(geometry.config, TwoViewGeometry::Config::kCalibrated);
  EXPECT_GT(geometry.inlier_matches.size(), 200u);
  EXPECT_LT(errors.rotation_deg, 0.5);
  EXPECT_LT(errors.translation_deg, 3.0);
  EXPECT_NEAR(geometry.cam2_from_cam1.translation.norm(), 1.0, 1e-9);
  EXPECT_LT(static_cast<double>(geometry.num_homography_inliers),
            0.8 * static_cast<double>(geometry.inlier_matches.size()));
  // The cameras are 5 degrees apart around the subject and closer to the facades than to
  // its centre: rays meet at a few degrees.
  EXPECT_GT(geometry.median_triangulation_angle_deg, 2.0);
  EXPECT_LT(geometry.median_triangulation_angle_deg, 12.0);
  EXPECT_TRUE(IsOrderedSubset(geometry.inlier_matches, matches));
  // E agrees with the pose: E ~ [t]x R up to scale and sign.
  const Eigen::Matrix3d from_pose = CrossMatrix(geometry.cam2_from_cam1.translation) *
                                    geometry.cam2_from_cam1.rotation.toRotationMatrix();
  const Eigen::Matrix3d e = geometry.E / geometry.E.norm();
  const Eigen::Matrix3d p = from_pose / from_pose.norm();
  EXPECT_LT(std::min((e - p).norm(), (e + p).norm()), 1e-6);

  // Repeatable, and the caller's OpenCV RNG state is left alone.
  cv::theRNG().state = 12345;
  const TwoViewGeometry again =
      EstimateTwoViewGeometry(pair.camera, Features(ViewId::kFrame26).keypoints, pair.camera,
                              Features(ViewId::kFrame27).keypoints, matches, /*calibrated=*/true);
  EXPECT_EQ(cv::theRNG().state, 12345u);
  EXPECT_EQ(again.inlier_matches, geometry.inlier_matches);
  EXPECT_EQ((again.E - geometry.E).norm(), 0.0);
}

TEST(TwoViewGeometryTest, SingleFacadeIsPlanarButKeepsItsPoseAndParallax) {
  // Frames 10 and 11 see (almost) only one facade: a homography explains the matches, so
  // the pair is planar; E still gives the pose, and the triangulation angle tells a plane
  // seen with parallax from a pure rotation.
  const PairData& pair = Pair();
  const std::vector<FeatureMatch> matches =
      MatchFeatures(Features(ViewId::kFrame10).descriptors, Features(ViewId::kFrame11).descriptors);
  const TwoViewGeometry geometry =
      EstimateTwoViewGeometry(pair.camera, Features(ViewId::kFrame10).keypoints, pair.camera,
                              Features(ViewId::kFrame11).keypoints, matches, /*calibrated=*/true);
  const PoseErrors errors =
      RelativePoseErrors(geometry.cam2_from_cam1, pair.pose11 * pair.pose10.Inverse());
  std::printf(
      "[ two-view ] frames 10-11 (one facade), calibrated: %zu matches, %zu inliers, %zu "
      "homography inliers, rotation error %.3f deg, translation direction error %.3f deg, "
      "median triangulation angle %.2f deg\n",
      matches.size(), geometry.inlier_matches.size(), geometry.num_homography_inliers,
      errors.rotation_deg, errors.translation_deg, geometry.median_triangulation_angle_deg);
  EXPECT_EQ(geometry.config, TwoViewGeometry::Config::kPlanarOrPanoramic);
  EXPECT_GT(geometry.inlier_matches.size(), 200u);
  EXPECT_LT(errors.rotation_deg, 0.5);
  EXPECT_LT(errors.translation_deg, 3.0);
  EXPECT_GT(geometry.median_triangulation_angle_deg, 2.0);
  EXPECT_TRUE(IsOrderedSubset(geometry.inlier_matches, matches));
}

TEST(TwoViewGeometryTest, PureRotationIsPlanarOrPanoramic) {
  const PairData& pair = Pair();
  const std::vector<FeatureMatch> matches = MatchFeatures(
      Features(ViewId::kFrame10).descriptors, Features(ViewId::kRotated).descriptors, {});
  const TwoViewGeometry geometry =
      EstimateTwoViewGeometry(pair.camera, Features(ViewId::kFrame10).keypoints, pair.camera,
                              Features(ViewId::kRotated).keypoints, matches, /*calibrated=*/true);
  const Rigid3d truth = pair.pose_rotated * pair.pose10.Inverse();
  const double rotation_error = RotationAngleDeg(geometry.cam2_from_cam1.rotation, truth.rotation);
  std::printf(
      "[ two-view ] rotation by 10 deg: %zu matches, %zu inliers, %zu homography inliers, "
      "rotation error %.3f deg, median triangulation angle %.3f deg\n",
      matches.size(), geometry.inlier_matches.size(), geometry.num_homography_inliers,
      rotation_error, geometry.median_triangulation_angle_deg);
  EXPECT_EQ(geometry.config, TwoViewGeometry::Config::kPlanarOrPanoramic);
  EXPECT_GT(geometry.inlier_matches.size(), 200u);
  EXPECT_LT(rotation_error, 1.0);
  EXPECT_LT(geometry.median_triangulation_angle_deg, 0.5);

  // Without the lens model the homography is fitted on distorted pixels, and the rotation
  // is still recognised.
  const TwoViewGeometry uncalibrated =
      EstimateTwoViewGeometry(pair.camera, Features(ViewId::kFrame10).keypoints, pair.camera,
                              Features(ViewId::kRotated).keypoints, matches, /*calibrated=*/false);
  std::printf("[ two-view ] rotation, uncalibrated: %zu inliers, %zu homography inliers\n",
              uncalibrated.inlier_matches.size(), uncalibrated.num_homography_inliers);
  EXPECT_EQ(uncalibrated.config, TwoViewGeometry::Config::kPlanarOrPanoramic);
}

TEST(TwoViewGeometryTest, UncalibratedInliersFitTheTrueFundamentalMatrix) {
  const PairData& pair = Pair();
  const FeatureSet& features1 = Features(ViewId::kPinhole26);
  const FeatureSet& features2 = Features(ViewId::kPinhole27);
  const std::vector<FeatureMatch> matches =
      MatchFeatures(features1.descriptors, features2.descriptors, {});
  TwoViewOptions options;
  options.max_error_px = 2.0;
  const TwoViewGeometry geometry =
      EstimateTwoViewGeometry(Camera(), features1.keypoints, Camera(), features2.keypoints, matches,
                              /*calibrated=*/false, options);
  ASSERT_EQ(geometry.config, TwoViewGeometry::Config::kUncalibrated);
  // The true F of the distortion-free pair, in COLMAP pixels: K^-T [t]x R K^-1.
  const Rigid3d truth = pair.pose27 * pair.pose26.Inverse();
  const Eigen::Matrix3d k_inverse = pair.pinhole_camera.CalibrationMatrix().inverse();
  const Eigen::Matrix3d true_f = k_inverse.transpose() * CrossMatrix(truth.translation) *
                                 truth.rotation.toRotationMatrix() * k_inverse;
  std::vector<double> true_distances, estimated_distances;
  for (const FeatureMatch& match : geometry.inlier_matches) {
    const Eigen::Vector2d& x1 = features1.keypoints[match.idx1];
    const Eigen::Vector2d& x2 = features2.keypoints[match.idx2];
    true_distances.push_back(EpipolarDistancePx(true_f, x1, x2));
    estimated_distances.push_back(EpipolarDistancePx(geometry.F, x1, x2));
  }
  const double median = Percentile(true_distances, 0.5);
  const double p95 = Percentile(true_distances, 0.95);
  std::printf(
      "[ two-view ] frames 26-27 through a pinhole lens, uncalibrated: %zu matches, %zu inliers, "
      "epipolar distance under the true F: "
      "median %.3f px, 95%% %.3f px; under the estimate: median %.3f px\n",
      matches.size(), geometry.inlier_matches.size(), median, p95,
      Percentile(estimated_distances, 0.5));
  EXPECT_GT(geometry.inlier_matches.size(), 200u);
  EXPECT_LT(median, 0.5);
  EXPECT_LT(p95, 2.0);
  EXPECT_LT(Percentile(estimated_distances, 0.95), 2.0);
  EXPECT_EQ(geometry.E, Eigen::Matrix3d::Zero());
}

TEST(TwoViewGeometryTest, TooFewMatchesAreDegenerateAndBadIndicesThrow) {
  const PairData& pair = Pair();
  std::vector<FeatureMatch> matches = MatchFeatures(Features(ViewId::kFrame10).descriptors,
                                                    Features(ViewId::kFrame11).descriptors, {});
  matches.resize(10);
  const TwoViewGeometry few =
      EstimateTwoViewGeometry(pair.camera, Features(ViewId::kFrame10).keypoints, pair.camera,
                              Features(ViewId::kFrame11).keypoints, matches, true, {});
  EXPECT_EQ(few.config, TwoViewGeometry::Config::kDegenerate);
  EXPECT_FALSE(few.IsValid());
  EXPECT_TRUE(few.inlier_matches.empty());

  // Scrambled correspondences: no geometry explains them.
  std::vector<FeatureMatch> scrambled;
  for (point2D_t i = 0; i < 300; ++i) scrambled.push_back({i, (i * 7919u + 13u) % 300u});
  const TwoViewGeometry random =
      EstimateTwoViewGeometry(pair.camera, Features(ViewId::kFrame10).keypoints, pair.camera,
                              Features(ViewId::kFrame11).keypoints, scrambled, true, {});
  std::printf("[ two-view ] scrambled matches: config %d, %zu inliers\n",
              static_cast<int>(random.config), random.inlier_matches.size());
  EXPECT_EQ(random.config, TwoViewGeometry::Config::kDegenerate);

  matches.push_back({static_cast<point2D_t>(Features(ViewId::kFrame10).size()), 0});
  EXPECT_THROW(
      EstimateTwoViewGeometry(pair.camera, Features(ViewId::kFrame10).keypoints, pair.camera,
                              Features(ViewId::kFrame11).keypoints, matches, true, {}),
      CheckError);
  EXPECT_THROW(EstimateTwoViewGeometry(Camera(), Features(ViewId::kFrame10).keypoints, pair.camera,
                                       Features(ViewId::kFrame11).keypoints, {}, true, {}),
               CheckError);
}

// ---------------------------------------------------------------------------------------
// Retrieval

// Three phones walking overlapping 200 degree arcs around the building, 12 frames each,
// rendered at half resolution and described on first use.
class RetrievalData {
 public:
  RetrievalData() : scene_(synthetic::MakeScene("building", 1)), renderer_(scene_) {
    synthetic::PhoneOptions phone_options;
    phone_options.num_phones = 3;
    phone_options.frames_per_phone = 12;
    for (const synthetic::VirtualPhone& phone : synthetic::MakePhones(scene_, phone_options)) {
      Camera half = phone.camera;
      half.width /= 2;
      half.height /= 2;
      for (int p = 0; p < 3; ++p) half.params[p] /= 2;
      for (const Rigid3d& pose : phone.cams_from_world) {
        const Eigen::Vector3d center = ProjectionCenter(pose) - scene_.focus;
        ids.push_back(static_cast<image_t>(ids.size() + 1));
        azimuths_deg.push_back(std::atan2(center.y(), center.x()) * 180.0 / M_PI);
        cameras_.push_back(half);
        poses_.push_back(pose);
      }
    }
  }

  // Of frame i (image id i + 1).
  const cv::Mat& Descriptors(size_t i, FeatureType type = FeatureType::kSift) const {
    std::vector<cv::Mat>& cache = descriptors_[type];
    cache.resize(ids.size());
    if (cache[i].empty()) {
      FeatureOptions options;
      options.type = type;
      cache[i] =
          ExtractFeatures(renderer_.Render(cameras_[i], poses_[i]).image, options).descriptors;
    }
    return cache[i];
  }

  std::vector<image_t> ids;
  std::vector<double> azimuths_deg;  // Of the camera centre around the focus.

 private:
  synthetic::Scene scene_;
  synthetic::Renderer renderer_;
  std::vector<Camera> cameras_;
  std::vector<Rigid3d> poses_;
  mutable std::map<FeatureType, std::vector<cv::Mat>> descriptors_;
};

const RetrievalData& Retrieval() {
  static const RetrievalData data;
  return data;
}

double AzimuthDistanceDeg(double a, double b) {
  const double d = std::fmod(std::abs(a - b), 360.0);
  return std::min(d, 360.0 - d);
}

void ExpectNearestImagesSeeTheSameSide(FeatureType type) {
  const RetrievalData& data = Retrieval();
  RetrievalOptions options;
  options.max_training_descriptors = 20000;
  ImageRetrieval retrieval(options);
  for (size_t i = 0; i < data.ids.size(); ++i) {
    retrieval.Add(data.ids[i], data.Descriptors(i, type));
  }
  EXPECT_TRUE(retrieval.IsTrained());
  EXPECT_EQ(retrieval.size(), data.ids.size());

  double sum_top = 0.0, sum_all = 0.0, sum_best = 0.0;
  size_t num_top = 0, num_all = 0, top1_close = 0;
  for (size_t q = 0; q < data.ids.size(); ++q) {
    const auto results = retrieval.Query(data.Descriptors(q, type), 3, {data.ids[q]});
    ASSERT_EQ(results.size(), 3u);
    EXPECT_GE(results[0].second, results[1].second);
    EXPECT_GE(results[1].second, results[2].second);
    for (const auto& [id, similarity] : results) {
      ASSERT_NE(id, data.ids[q]);
      sum_top += AzimuthDistanceDeg(data.azimuths_deg[q], data.azimuths_deg[id - 1]);
      ++num_top;
    }
    top1_close +=
        AzimuthDistanceDeg(data.azimuths_deg[q], data.azimuths_deg[results[0].first - 1]) < 45.0
            ? 1
            : 0;
    std::vector<double> distances;
    for (size_t j = 0; j < data.ids.size(); ++j) {
      if (j == q) continue;
      distances.push_back(AzimuthDistanceDeg(data.azimuths_deg[q], data.azimuths_deg[j]));
      sum_all += distances.back();
      ++num_all;
    }
    std::partial_sort(distances.begin(), distances.begin() + 3, distances.end());
    sum_best += distances[0] + distances[1] + distances[2];
  }
  const double mean_top = sum_top / num_top;
  const double mean_all = sum_all / num_all;
  std::printf(
      "[ retrieval ] %s, %zu images: mean azimuth distance of the top 3 %.1f deg (the 3 nearest "
      "by azimuth: %.1f deg), of all %.1f deg; top 1 within 45 deg for %zu\n",
      FeatureTypeName(type).c_str(), data.ids.size(), mean_top, sum_best / num_top, mean_all,
      top1_close);
  EXPECT_LT(mean_top, 0.4 * mean_all);
  EXPECT_GE(top1_close, data.ids.size() * 9 / 10);

  // An image added before is its own best match.
  const auto self = retrieval.Query(data.Descriptors(5, type), 1);
  ASSERT_EQ(self.size(), 1u);
  EXPECT_EQ(self[0].first, data.ids[5]);
  EXPECT_NEAR(self[0].second, 1.0, 1e-5);
}

TEST(ImageRetrievalTest, NearestImagesSeeTheSameSide) {
  ExpectNearestImagesSeeTheSameSide(FeatureType::kSift);
}

// Binary descriptors, embedded as +-1 per bit, rank as well.
TEST(ImageRetrievalTest, NearestImagesSeeTheSameSideWithOrb) {
  ExpectNearestImagesSeeTheSameSide(FeatureType::kOrb);
  // Binary and float descriptors do not mix in one index.
  ImageRetrieval retrieval;
  retrieval.Add(1, Retrieval().Descriptors(0, FeatureType::kOrb));
  EXPECT_THROW(retrieval.Add(2, Retrieval().Descriptors(1, FeatureType::kSift)), CheckError);
}

TEST(ImageRetrievalTest, TrainsOnFirstQueryAddsAfterTrainingAndIsDeterministic) {
  const RetrievalData& data = Retrieval();
  RetrievalOptions options;
  options.min_training_images = 100;
  ImageRetrieval retrieval(options);
  EXPECT_TRUE(retrieval.Query(data.Descriptors(0), 5).empty());
  retrieval.Add(1, data.Descriptors(0));
  // One image cannot train a vocabulary worth the name: returned unranked.
  const auto single = retrieval.Query(data.Descriptors(0), 5);
  ASSERT_EQ(single.size(), 1u);
  EXPECT_EQ(single[0], (std::pair<image_t, double>(1, 0.0)));
  EXPECT_FALSE(retrieval.IsTrained());
  retrieval.Add(2, data.Descriptors(1));
  retrieval.Add(3, data.Descriptors(8));
  EXPECT_FALSE(retrieval.IsTrained());
  const auto first = retrieval.Query(data.Descriptors(0), 2, {1});
  EXPECT_TRUE(retrieval.IsTrained());
  ASSERT_EQ(first.size(), 2u);
  EXPECT_EQ(first[0].first, 2u);  // The next frame (5 degrees on) before one 40 degrees on.
  EXPECT_GT(first[0].second, first[1].second);
  retrieval.Add(4, data.Descriptors(2));  // After training: VLAD directly.
  EXPECT_EQ(retrieval.size(), 4u);
  const auto second = retrieval.Query(data.Descriptors(2), 1);
  ASSERT_EQ(second.size(), 1u);
  EXPECT_EQ(second[0].first, 4u);
  EXPECT_THROW(retrieval.Add(4, data.Descriptors(3)), CheckError);
  EXPECT_THROW(retrieval.Add(5, cv::Mat(3, 64, CV_32F, cv::Scalar(0))), CheckError);

  // Add() trains once min_training_images are in; the same additions give the same
  // vocabulary and ranking.
  RetrievalOptions small;
  small.min_training_images = 4;
  small.max_training_descriptors = 5000;
  ImageRetrieval a(small), b(small);
  for (size_t i = 0; i < 12; i += 2) {
    EXPECT_EQ(a.IsTrained(), i >= 8) << i;
    a.Add(data.ids[i], data.Descriptors(i));
    b.Add(data.ids[i], data.Descriptors(i));
  }
  EXPECT_TRUE(a.IsTrained());
  const auto ranking = a.Query(data.Descriptors(1), 10);
  EXPECT_EQ(ranking.size(), 6u);
  EXPECT_EQ(ranking, b.Query(data.Descriptors(1), 10));

  RetrievalOptions invalid;
  invalid.num_words = 0;
  EXPECT_THROW(ImageRetrieval{invalid}, CheckError);
}

}  // namespace
}  // namespace piazza
