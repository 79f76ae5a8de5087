#include <gtest/gtest.h>

#include <random>

#include "core/geometry/camera_models.h"
#include "core/geometry/rigid3.h"
#include "core/geometry/similarity.h"
#include "core/geometry/triangulation.h"
#include "core/util/check.h"

namespace piazza {
namespace {

Eigen::Quaterniond RandomRotation(std::mt19937& rng) {
  std::normal_distribution<double> gauss;
  return Eigen::Quaterniond(gauss(rng), gauss(rng), gauss(rng), gauss(rng)).normalized();
}

Eigen::Vector3d RandomVector(std::mt19937& rng, double scale) {
  std::uniform_real_distribution<double> uniform(-scale, scale);
  return {uniform(rng), uniform(rng), uniform(rng)};
}

TEST(Rigid3Test, ComposeInverseAndCenter) {
  std::mt19937 rng(1);
  const Rigid3d b_from_a(RandomRotation(rng), RandomVector(rng, 5));
  const Rigid3d c_from_b(RandomRotation(rng), RandomVector(rng, 5));
  const Eigen::Vector3d x = RandomVector(rng, 3);
  EXPECT_LT(((c_from_b * b_from_a) * x - c_from_b * (b_from_a * x)).norm(), 1e-12);
  EXPECT_LT((b_from_a.Inverse() * (b_from_a * x) - x).norm(), 1e-12);
  // The projection centre maps to the camera origin.
  EXPECT_LT((b_from_a * ProjectionCenter(b_from_a)).norm(), 1e-12);
  // 3x4 matrix form agrees.
  EXPECT_LT((b_from_a.ToMatrix() * x.homogeneous() - b_from_a * x).norm(), 1e-12);
}

TEST(Sim3Test, ComposeInverseAndTransformPose) {
  std::mt19937 rng(2);
  const Sim3d b_from_a(2.5, RandomRotation(rng), RandomVector(rng, 4));
  const Eigen::Vector3d x = RandomVector(rng, 3);
  EXPECT_LT((b_from_a.Inverse() * (b_from_a * x) - x).norm(), 1e-12);
  EXPECT_LT(((b_from_a.ToMatrix() * x.homogeneous()).head<3>() - b_from_a * x).norm(), 1e-12);
  const Rigid3d cam_from_a(RandomRotation(rng), RandomVector(rng, 2));
  const Rigid3d cam_from_b = TransformPose(b_from_a, cam_from_a);
  // The point seen from the moved camera is the scaled point seen from the original one.
  EXPECT_LT((cam_from_b * (b_from_a * x) - b_from_a.scale * (cam_from_a * x)).norm(), 1e-10);
  // Projection centres move with the similarity.
  EXPECT_LT((ProjectionCenter(cam_from_b) - b_from_a * ProjectionCenter(cam_from_a)).norm(), 1e-10);
}

TEST(CameraModelTest, NamesIdsAndParameterCountsMatchColmap) {
  struct Expected {
    CameraModelId id;
    int colmap_id;
    const char* name;
    int num_params;
  };
  for (const Expected& e : {Expected{CameraModelId::kSimplePinhole, 0, "SIMPLE_PINHOLE", 3},
                            Expected{CameraModelId::kPinhole, 1, "PINHOLE", 4},
                            Expected{CameraModelId::kSimpleRadial, 2, "SIMPLE_RADIAL", 4},
                            Expected{CameraModelId::kRadial, 3, "RADIAL", 5},
                            Expected{CameraModelId::kOpenCV, 4, "OPENCV", 8}}) {
    EXPECT_EQ(static_cast<int>(e.id), e.colmap_id);
    EXPECT_EQ(CameraModelName(e.id), e.name);
    EXPECT_EQ(CameraModelNumParams(e.id), e.num_params);
    EXPECT_EQ(CameraModelFromName(e.name), e.id);
  }
  EXPECT_FALSE(CameraModelFromName("FISHEYE_MAGIC").has_value());
  EXPECT_FALSE(IsValidCameraModelId(17));
  EXPECT_THROW(CameraModelNumParams(static_cast<CameraModelId>(17)), CheckError);
}

TEST(CameraModelTest, AnalyticProjections) {
  // SIMPLE_RADIAL: x = f (u (1 + k r^2)) + cx.
  const std::vector<double> simple_radial = {100.0, 50.0, 40.0, 0.1};
  const Eigen::Vector2d xy =
      CameraModelImgFromCam(CameraModelId::kSimpleRadial, simple_radial, {0.2, -0.1});
  const double r2 = 0.04 + 0.01;
  EXPECT_NEAR(xy.x(), 100.0 * 0.2 * (1 + 0.1 * r2) + 50.0, 1e-12);
  EXPECT_NEAR(xy.y(), 100.0 * -0.1 * (1 + 0.1 * r2) + 40.0, 1e-12);
  // PINHOLE with different focal lengths.
  const Eigen::Vector2d pinhole = CameraModelImgFromCam(
      CameraModelId::kPinhole, std::vector<double>{200, 100, 10, 20}, {0.5, 0.25});
  EXPECT_NEAR(pinhole.x(), 110.0, 1e-12);
  EXPECT_NEAR(pinhole.y(), 45.0, 1e-12);
  // OPENCV tangential terms: u = 0.1, v = 0, p1 = 0.01, p2 = 0.02, no radial.
  const std::vector<double> opencv = {100, 100, 0, 0, 0, 0, 0.01, 0.02};
  const Eigen::Vector2d t = CameraModelImgFromCam(CameraModelId::kOpenCV, opencv, {0.1, 0.0});
  // du = p2 (r2 + 2u^2) = 0.02 * 0.03, dv = p1 (r2) = 0.01 * 0.01.
  EXPECT_NEAR(t.x(), 100 * (0.1 + 0.02 * 0.03), 1e-12);
  EXPECT_NEAR(t.y(), 100 * (0.01 * 0.01), 1e-12);
  EXPECT_THROW(CameraModelImgFromCam(CameraModelId::kRadial, simple_radial, {0, 0}), CheckError);
}

TEST(CameraModelTest, UnprojectInvertsProjectOverTheImage) {
  const std::vector<std::pair<CameraModelId, std::vector<double>>> cameras = {
      {CameraModelId::kSimplePinhole, {1000, 640, 360}},
      {CameraModelId::kPinhole, {1000, 990, 641, 359}},
      {CameraModelId::kSimpleRadial, {1000, 640, 360, -0.08}},
      {CameraModelId::kRadial, {1050, 646, 356, -0.045, 0.012}},
      {CameraModelId::kOpenCV, {1000, 1005, 640, 360, -0.1, 0.03, 0.001, -0.0015}},
  };
  for (const auto& [id, params] : cameras) {
    double worst = 0.0;
    for (double x = 0; x <= 1280; x += 64) {
      for (double y = 0; y <= 720; y += 48) {
        const Eigen::Vector2d uv = CameraModelCamFromImg(id, params, {x, y});
        const Eigen::Vector2d back = CameraModelImgFromCam(id, params, uv);
        worst = std::max(worst, (back - Eigen::Vector2d(x, y)).norm());
      }
    }
    EXPECT_LT(worst, 1e-8) << CameraModelName(id);  // Pixels.
  }
}

TEST(CameraModelTest, InitialParamsCentreThePrincipalPoint) {
  const std::vector<double> params =
      CameraModelInitialParams(CameraModelId::kOpenCV, 800, 1024, 768);
  EXPECT_EQ(params, (std::vector<double>{800, 800, 512, 384, 0, 0, 0, 0}));
}

class TriangulationTest : public ::testing::Test {
 protected:
  void SetUp() override {
    std::mt19937 rng(3);
    for (int i = 0; i < 5; ++i) {
      const Eigen::Vector3d center(4.0 * std::cos(0.3 * i), 4.0 * std::sin(0.3 * i), 0.5 * i);
      // Look roughly at the origin.
      const Eigen::Vector3d forward = -center.normalized();
      const Eigen::Vector3d right = forward.cross(Eigen::Vector3d::UnitZ()).normalized();
      Eigen::Matrix3d r;
      r.row(0) = right;
      r.row(1) = forward.cross(right);
      r.row(2) = forward;
      Rigid3d pose(Eigen::Quaterniond(r), Eigen::Vector3d::Zero());
      pose.translation = -(pose.rotation * center);
      poses_.push_back(pose.ToMatrix());
      centers_.push_back(center);
    }
  }
  std::vector<Eigen::Vector2d> Observe(const Eigen::Vector3d& point) const {
    std::vector<Eigen::Vector2d> uvs;
    for (const Matrix3x4d& pose : poses_) uvs.push_back((pose * point.homogeneous()).hnormalized());
    return uvs;
  }
  std::vector<Matrix3x4d> poses_;
  std::vector<Eigen::Vector3d> centers_;
};

TEST_F(TriangulationTest, ExactObservationsGiveTheExactPoint) {
  const Eigen::Vector3d truth(0.3, -0.2, 0.7);
  const std::vector<Eigen::Vector2d> uvs = Observe(truth);
  const auto two_view = TriangulatePoint(poses_[0], poses_[3], uvs[0], uvs[3]);
  ASSERT_TRUE(two_view.has_value());
  EXPECT_LT((*two_view - truth).norm(), 1e-9);
  const auto multi = TriangulateMultiViewPoint(poses_, uvs);
  ASSERT_TRUE(multi.has_value());
  EXPECT_LT((*multi - truth).norm(), 1e-9);
  for (const Matrix3x4d& pose : poses_) EXPECT_TRUE(HasPositiveDepth(pose, truth));
}

TEST_F(TriangulationTest, NoisyObservationsAreRefined) {
  std::mt19937 rng(4);
  std::normal_distribution<double> noise(0.0, 1e-3);  // About one pixel at f = 1000.
  const Eigen::Vector3d truth(-0.4, 0.1, 0.2);
  std::vector<Eigen::Vector2d> uvs = Observe(truth);
  for (Eigen::Vector2d& uv : uvs) uv += Eigen::Vector2d(noise(rng), noise(rng));
  const auto point = TriangulateMultiViewPoint(poses_, uvs);
  ASSERT_TRUE(point.has_value());
  // Five views about 4 m away, 1 mrad noise: error well under a centimetre.
  EXPECT_LT((*point - truth).norm(), 0.01);
  // Refinement does not increase the reprojection error of the linear solution.
  double error = 0.0;
  for (size_t i = 0; i < uvs.size(); ++i) {
    error += ((poses_[i] * point->homogeneous()).hnormalized() - uvs[i]).squaredNorm();
  }
  EXPECT_LT(std::sqrt(error / uvs.size()), 2e-3);
}

TEST_F(TriangulationTest, AngleOfKnownConfiguration) {
  // Two centres at (+-1, 0, 0) seeing the point (0, 1, 0): 90 degrees.
  EXPECT_NEAR(TriangulationAngle({1, 0, 0}, {-1, 0, 0}, {0, 1, 0}), M_PI / 2, 1e-12);
  EXPECT_NEAR(TriangulationAngle({0, 0, 0}, {0, 0, 0}, {0, 1, 0}), 0.0, 1e-6);
  EXPECT_FALSE(HasPositiveDepth(poses_[0], 2.0 * centers_[0]));  // Behind the camera.
}

TEST(SimilarityTest, RecoversAKnownSimilarity) {
  std::mt19937 rng(5);
  const Sim3d truth(0.37, RandomRotation(rng), RandomVector(rng, 10));
  std::vector<Eigen::Vector3d> src, dst;
  for (int i = 0; i < 20; ++i) {
    src.push_back(RandomVector(rng, 5));
    dst.push_back(truth * src.back());
  }
  const auto estimate = EstimateSim3d(src, dst);
  ASSERT_TRUE(estimate.has_value());
  EXPECT_NEAR(estimate->scale, truth.scale, 1e-12);
  EXPECT_LT(RotationAngleDeg(estimate->rotation, truth.rotation), 1e-9);
  EXPECT_LT((estimate->translation - truth.translation).norm(), 1e-10);
  const auto rigid = EstimateSim3d(src, src, false);
  ASSERT_TRUE(rigid.has_value());
  EXPECT_DOUBLE_EQ(rigid->scale, 1.0);
}

TEST(SimilarityTest, ReflectionIsNotReturnedAsRotation) {
  // A mirrored point set: the best proper rotation, never a reflection.
  std::vector<Eigen::Vector3d> src = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}, {1, 1, 1}};
  std::vector<Eigen::Vector3d> dst;
  for (const auto& p : src) dst.emplace_back(-p.x(), p.y(), p.z());
  const auto estimate = EstimateSim3d(src, dst);
  ASSERT_TRUE(estimate.has_value());
  EXPECT_NEAR(estimate->rotation.toRotationMatrix().determinant(), 1.0, 1e-12);
}

TEST(SimilarityTest, DegenerateInputsGiveNullopt) {
  std::vector<Eigen::Vector3d> two = {{0, 0, 0}, {1, 0, 0}};
  EXPECT_FALSE(EstimateSim3d(two, two).has_value());
  std::vector<Eigen::Vector3d> collinear = {{0, 0, 0}, {1, 0, 0}, {2, 0, 0}, {3, 0, 0}};
  EXPECT_FALSE(EstimateSim3d(collinear, collinear).has_value());
  std::vector<Eigen::Vector3d> same(5, Eigen::Vector3d(1, 2, 3));
  EXPECT_FALSE(EstimateSim3d(same, same).has_value());
}

}  // namespace
}  // namespace piazza
