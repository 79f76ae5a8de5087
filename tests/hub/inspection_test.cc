// The hub's inspection job against analytic scenes: a survey of a floor and two walls in
// georeferenced coordinates, and the "job's cloud" of the same surfaces in a model frame
// of another scale and orientation, with a patch of floor raised by a known height.
#include <gtest/gtest.h>

#include <Eigen/Geometry>

#include <chrono>
#include <cmath>
#include <optional>
#include <random>
#include <thread>

#include "core/compare/cloud_io.h"
#include "core/hub/errors.h"
#include "core/hub/inspection_job.h"
#include "core/util/file.h"
#include "tests/scene/test_paths.h"

namespace piazza {
namespace {

const Eigen::Vector3d kOrigin(512345.0, 5201234.0, 312.0);  // UTM-like survey coordinates.
constexpr double kRaise = 0.05;                             // The patch's change, metres.

bool InPatch(double x, double y) { return x > 1.0 && x < 2.0 && y > 1.0 && y < 2.0; }

// Floor z = 0 over [0, 4]^2, a wall x = 0 and a wall y = 4 (2 m high), sampled every
// `spacing` with Gaussian noise; `raise` lifts the floor's patch.
PointCloud Room(double spacing, double noise, double raise, unsigned seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> jitter(0.0, noise);
  PointCloud cloud;
  const int n = static_cast<int>(std::lround(4.0 / spacing));
  const int m = static_cast<int>(std::lround(2.0 / spacing));
  for (int i = 0; i <= n; ++i) {
    for (int j = 0; j <= n; ++j) {
      const double x = i * spacing, y = j * spacing;
      cloud.points.push_back(kOrigin +
                             Eigen::Vector3d(x, y, (InPatch(x, y) ? raise : 0.0) + jitter(rng)));
    }
    for (int k = 1; k <= m; ++k) {
      cloud.points.push_back(kOrigin + Eigen::Vector3d(jitter(rng), i * spacing, k * spacing));
      cloud.points.push_back(kOrigin +
                             Eigen::Vector3d(i * spacing, 4.0 + jitter(rng), k * spacing));
    }
  }
  // A block on the floor, [2.8, 3.4] x [0.6, 1.2] x [0, 0.6]: the floor and the walls alone
  // meet in a corner that a scale about it leaves in place.
  const int b = static_cast<int>(std::lround(0.6 / spacing));
  for (int i = 0; i <= b; ++i) {
    for (int j = 0; j <= b; ++j) {
      const double u = i * spacing, v = j * spacing;
      cloud.points.push_back(kOrigin + Eigen::Vector3d(2.8 + u, 0.6 + v, 0.6 + jitter(rng)));
      cloud.points.push_back(kOrigin + Eigen::Vector3d(2.8 + jitter(rng), 0.6 + u, v));
      cloud.points.push_back(kOrigin + Eigen::Vector3d(3.4 + jitter(rng), 0.6 + u, v));
      cloud.points.push_back(kOrigin + Eigen::Vector3d(2.8 + u, 0.6 + jitter(rng), v));
      cloud.points.push_back(kOrigin + Eigen::Vector3d(2.8 + u, 1.2 + jitter(rng), v));
    }
  }
  return cloud;
}

Sim3d SurveyFromModel() {
  return Sim3d(2.5,
               Eigen::Quaterniond(Eigen::AngleAxisd(0.6, Eigen::Vector3d(1, 2, 3).normalized())),
               kOrigin + Eigen::Vector3d(3.0, -1.0, 0.5));
}

hub::InspectionInput ModelFrameInput(PointCloud cloud) {
  const Sim3d model_from_survey = SurveyFromModel().Inverse();
  for (Eigen::Vector3d& p : cloud.points) p = model_from_survey * p;
  hub::InspectionInput input;
  input.cloud = std::move(cloud);
  // Cameras above the floor, in front of the walls.
  for (const Eigen::Vector3d& c :
       {Eigen::Vector3d(2, 2, 3), Eigen::Vector3d(3, 1, 2.5), Eigen::Vector3d(1, 3, 2.5)}) {
    input.sensors.push_back(model_from_survey * (kOrigin + c));
  }
  input.version = 7;
  return input;
}

hub::InspectionStatus WaitForRun(const hub::InspectionJob& job) {
  hub::InspectionStatus status;
  for (int i = 0; i < 1200; ++i) {
    status = job.Status();
    if (!status.running) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  return status;
}

class InspectionJobTest : public ::testing::Test {
 protected:
  void SetUp() override { dir_ = testing::FreshTempDir("inspection"); }
  void TearDown() override { std::filesystem::remove_all(dir_); }

  void UploadSurvey(hub::InspectionJob& job) {
    WriteCloud(dir_ / "site.ply", Room(0.04, 0.001, 0.0, 1));
    const hub::SurveyInfo info = job.SetSurvey("site.ply", ReadFileToString(dir_ / "site.ply"));
    EXPECT_TRUE(info.present);
    EXPECT_EQ(info.name, "site.ply");
    EXPECT_GT(info.points, 10000u);
  }

  std::filesystem::path dir_;
  hub::EventBus events_;
};

TEST_F(InspectionJobTest, FindsTheRaisedPatchAfterAligningWithScale) {
  hub::InspectionJob job(events_, 1, dir_);
  UploadSurvey(job);
  hub::InspectionRequest request;
  request.overlap = 0.9;               // The raised patch (3 % of the cloud) is real change.
  request.registration_error = 0.002;  // What is left of the fit, as a surveyor states it.
  job.Start(ModelFrameInput(Room(0.05, 0.002, kRaise, 2)), request);
  const hub::InspectionStatus status = WaitForRun(job);
  ASSERT_FALSE(status.running);
  ASSERT_TRUE(status.has_result) << status.error;
  EXPECT_TRUE(status.error.empty()) << status.error;
  const nlohmann::json& alignment = status.result["alignment"];
  EXPECT_NEAR(alignment["survey_from_model"]["scale"].get<double>(), 2.5, 2.5e-3);
  // Point-to-point pairs between a 4 cm and a 5 cm grid: below half the survey's spacing.
  EXPECT_LT(alignment["rms"].get<double>(), 0.02);
  EXPECT_LT(alignment["median_distance"].get<double>(), 0.02);  // To the nearest survey point.
  EXPECT_EQ(status.result["parameters"]["orientation"], "sensors");
  EXPECT_EQ(status.result["version"], 7);

  // In the survey's frame (the PLY): +0.05 on the patch, 0 elsewhere on the floor.
  const PointCloud deviation = ReadCloud(job.DeviationPath());
  const hub::DeviationMap map = job.MapInModelFrame();
  ASSERT_EQ(map.points.size(), deviation.size());
  const nlohmann::json& fitted = alignment["survey_from_model"];
  const nlohmann::json& q = fitted["rotation_wxyz"];
  const nlohmann::json& t = fitted["translation"];
  const Sim3d model_from_survey =
      Sim3d(fitted["scale"].get<double>(),
            Eigen::Quaterniond(q[0].get<double>(), q[1].get<double>(), q[2].get<double>(),
                               q[3].get<double>()),
            Eigen::Vector3d(t[0].get<double>(), t[1].get<double>(), t[2].get<double>()))
          .Inverse();
  size_t patch = 0, floor = 0, significant_floor = 0, significant_patch = 0;
  double worst_patch = 0.0, worst_floor = 0.0, worst_frame = 0.0;
  for (size_t i = 0; i < deviation.size(); ++i) {
    const Eigen::Vector3d local = deviation.points[i] - kOrigin;
    worst_frame =
        std::max(worst_frame, (map.points[i] - model_from_survey * deviation.points[i]).norm());
    if (std::abs(local.z()) > 0.01 || !std::isfinite(map.distance[i])) continue;  // Floor only.
    // Away from the patch's edges and the walls, where cylinders straddle two surfaces.
    const double x = local.x(), y = local.y();
    const bool inside = x > 1.2 && x < 1.8 && y > 1.2 && y < 1.8;
    const bool near_block = x > 2.5 && x < 3.7 && y > 0.3 && y < 1.5;
    const bool outside =
        !(x > 0.8 && x < 2.2 && y > 0.8 && y < 2.2) && !near_block && x > 0.5 && y < 3.5;
    if (inside) {
      ++patch;
      worst_patch = std::max(worst_patch, std::abs(map.distance[i] - kRaise));
      significant_patch += map.significant[i];
    } else if (outside) {
      ++floor;
      worst_floor = std::max(worst_floor, std::abs(map.distance[i]));
      significant_floor += map.significant[i];
    }
  }
  EXPECT_LT(worst_frame, 1e-6);  // The viewer's copy is the same map in the model frame.
  EXPECT_GT(patch, 5u);
  EXPECT_GT(floor, 100u);
  EXPECT_LT(worst_patch, 0.005) << patch << " core points on the patch";
  EXPECT_LT(worst_floor, 0.005) << floor << " core points on the floor";
  EXPECT_EQ(significant_patch, patch);
  EXPECT_LT(significant_floor, floor / 20);
}

TEST_F(InspectionJobTest, ACloudThatDoesNotFitTheSurveyGivesNoMap) {
  hub::InspectionJob job(events_, 1, dir_);
  UploadSurvey(job);
  // A ball of random points: ICP settles somewhere, but the points lie off the survey.
  std::mt19937 rng(3);
  std::normal_distribution<double> normal(0.0, 1.0);
  PointCloud blob;
  for (int i = 0; i < 5000; ++i) blob.points.emplace_back(normal(rng), normal(rng), normal(rng));
  hub::InspectionInput input;
  input.cloud = blob;
  job.Start(std::move(input), hub::InspectionRequest());
  const hub::InspectionStatus status = WaitForRun(job);
  EXPECT_FALSE(status.has_result);
  EXPECT_NE(status.error.find("not verified"), std::string::npos) << status.error;
  EXPECT_FALSE(std::filesystem::exists(job.DeviationPath()));
  EXPECT_THROW(job.MapInModelFrame(), hub::HubError);
}

// A cloud of a corner of the surveyed room (a fifth of the floor, half of each wall), no
// pairs: the moments of a part say nothing about where it lies in the whole, so whatever ICP
// settles on is refused rather than mapped.
TEST_F(InspectionJobTest, APartOfTheSurveyWithoutPairsIsRefused) {
  hub::InspectionJob job(events_, 1, dir_);
  UploadSurvey(job);
  PointCloud corner;
  for (const Eigen::Vector3d& p : Room(0.05, 0.002, 0.0, 2).points) {
    const Eigen::Vector3d local = p - kOrigin;
    if (local.x() < 1.8 && local.y() > 2.2) corner.points.push_back(p);
  }
  ASSERT_GT(corner.size(), 1000u);
  job.Start(ModelFrameInput(corner), hub::InspectionRequest());
  const hub::InspectionStatus status = WaitForRun(job);
  EXPECT_FALSE(status.has_result);
  EXPECT_NE(status.error.find("not verified"), std::string::npos) << status.error;
  EXPECT_FALSE(std::filesystem::exists(job.DeviationPath()));
}

TEST_F(InspectionJobTest, BadSurveysAreRefusedWithTheReaderMessage) {
  hub::InspectionJob job(events_, 1, dir_);
  auto kind_of = [&](const std::string& name,
                     const std::string& bytes) -> std::optional<hub::ErrorKind> {
    try {
      job.SetSurvey(name, bytes);
    } catch (const hub::HubError& error) {
      EXPECT_EQ(std::string(error.what()).find(dir_.string()), std::string::npos)
          << "the hub's path leaks: " << error.what();
      return error.kind();
    }
    return std::nullopt;  // Accepted.
  };
  EXPECT_EQ(kind_of("site.laz", "LASF"), hub::ErrorKind::kUnprocessable);
  EXPECT_EQ(kind_of("site.e57", "ASTM-E57"), hub::ErrorKind::kUnprocessable);
  EXPECT_EQ(kind_of("site.las", std::string(300, 'x')), hub::ErrorKind::kUnprocessable);
  EXPECT_EQ(kind_of("site.xyz", "1 2 nan\n"), hub::ErrorKind::kUnprocessable);
  EXPECT_EQ(kind_of("site.ply", ""), hub::ErrorKind::kUnprocessable);
  EXPECT_EQ(kind_of("survey", "1 2 3\n"), hub::ErrorKind::kBadRequest);
  EXPECT_FALSE(job.Status().survey.present);  // Nothing kept of any of them.
  EXPECT_THROW(job.Start(ModelFrameInput(Room(0.1, 0.0, 0.0, 1)), hub::InspectionRequest()),
               hub::HubError);  // No survey.

  // A good survey, then a bad one: the good one stays.
  UploadSurvey(job);
  EXPECT_EQ(kind_of("other.las", "LASF"), hub::ErrorKind::kUnprocessable);
  EXPECT_EQ(job.Status().survey.name, "site.ply");
  // It survives a restart of the hub (a new job object on the same folder).
  hub::InspectionJob again(events_, 1, dir_);
  EXPECT_EQ(again.Status().survey.name, "site.ply");
  EXPECT_GT(again.Status().survey.points, 10000u);
}

TEST(InspectionRequestTest, FieldsAreChecked) {
  using nlohmann::json;
  EXPECT_NO_THROW(hub::InspectionRequestFromJson(json::object()));
  const hub::InspectionRequest request = hub::InspectionRequestFromJson(
      {{"source", "sparse"},
       {"cylinder_radius", 0.1},
       {"pairs", {{0, 0, 0, 1, 1, 1}, {1, 0, 0, 2, 1, 1}, {0, 1, 0, 1, 2, 1}}}});
  EXPECT_EQ(request.source, "sparse");
  EXPECT_EQ(request.pairs.size(), 3u);
  for (const json& bad :
       {json{{"source", "mesh"}}, json{{"cylinder_radius", -1}}, json{{"overlap", 0}},
        json{{"overlap", 1.5}}, json{{"radius", 1}}, json{{"pairs", {{0, 0, 0, 1, 1, 1}}}},
        json{{"pairs", {{0, 0, 0}}}}, json{{"median", "yes"}}, json{{"max_core_points", -5}}}) {
    EXPECT_THROW(hub::InspectionRequestFromJson(bad), hub::HubError) << bad.dump();
  }
}

}  // namespace
}  // namespace piazza
