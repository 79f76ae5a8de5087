#include <gtest/gtest.h>

#include <cmath>

#include "core/scene/model_comparison.h"
#include "core/util/check.h"

namespace piazza {
namespace {

// A ring of cameras looking at the origin, named "ring/img_<k>.jpg".
Reconstruction Ring(int count, double radius) {
  Reconstruction model;
  model.AddCamera(Camera::Create(1, CameraModelId::kSimplePinhole, 800.0, 640, 480));
  for (int k = 0; k < count; ++k) {
    const double angle = 2.0 * M_PI * k / count;
    const Eigen::Vector3d center(radius * std::cos(angle), radius * std::sin(angle), 0.3 * (k % 2));
    const Eigen::Vector3d forward = -center.normalized();
    const Eigen::Vector3d right = forward.cross(Eigen::Vector3d::UnitZ()).normalized();
    Eigen::Matrix3d rotation;
    rotation.row(0) = right;
    rotation.row(1) = forward.cross(right);
    rotation.row(2) = forward;
    Image image;
    image.image_id = static_cast<image_t>(k + 1);
    image.name = "ring/img_" + std::to_string(k) + ".jpg";
    image.camera_id = 1;
    image.cam_from_world.rotation = Eigen::Quaterniond(rotation).normalized();
    image.cam_from_world.translation = -(image.cam_from_world.rotation * center);
    image.registered = true;
    model.AddImage(image);
  }
  return model;
}

TEST(ModelComparisonTest, ASimilarityCopyHasNoError) {
  const Reconstruction truth = Ring(20, 5.0);
  Reconstruction copy = truth;
  const Sim3d moved(
      0.3, Eigen::Quaterniond(Eigen::AngleAxisd(0.7, Eigen::Vector3d(1, 2, 3).normalized())),
      Eigen::Vector3d(4, -1, 2));
  for (auto& [id, image] : copy.Images()) {
    copy.GetImage(id).cam_from_world = TransformPose(moved, image.cam_from_world);
  }
  const PoseComparison comparison = ComparePoses(copy, truth);
  ASSERT_TRUE(comparison.reference_from_model.has_value());
  EXPECT_EQ(comparison.num_paired, 20u);
  EXPECT_EQ(comparison.num_inliers, 20u);
  EXPECT_NEAR(comparison.reference_from_model->scale, 1.0 / 0.3, 1e-9);
  EXPECT_LT(comparison.max_rotation_deg, 1e-6);
  EXPECT_LT(comparison.max_center_error, 1e-9);
}

// A block of wrong poses shows as large errors on exactly those images; a plain least-squares
// fit would spread the error over every image.
TEST(ModelComparisonTest, ABlockOfWrongPosesStandsOut) {
  const Reconstruction truth = Ring(24, 5.0);
  Reconstruction estimate = truth;
  const Sim3d turn(1.0, Eigen::Quaterniond(Eigen::AngleAxisd(M_PI / 2, Eigen::Vector3d::UnitZ())),
                   Eigen::Vector3d::Zero());
  for (image_t id = 1; id <= 6; ++id) {  // Six frames turned by 90 degrees about the ring axis.
    Image& image = estimate.GetImage(id);
    image.cam_from_world = TransformPose(turn, image.cam_from_world);
  }
  const PoseComparison comparison = ComparePoses(estimate, truth);
  ASSERT_TRUE(comparison.reference_from_model.has_value());
  EXPECT_EQ(comparison.num_inliers, 18u);
  EXPECT_LT(comparison.median_rotation_deg, 1e-6);
  EXPECT_NEAR(comparison.max_rotation_deg, 90.0, 1e-6);
  ASSERT_EQ(comparison.errors.size(), 24u);
  for (size_t i = 0; i < 6; ++i) EXPECT_NEAR(comparison.errors[i].rotation_deg, 90.0, 1e-6);
  EXPECT_LT(comparison.errors[6].rotation_deg, 1e-6);
}

TEST(ModelComparisonTest, NamesPairByFileNameAndTooFewImagesGiveNoAlignment) {
  const Reconstruction truth = Ring(8, 2.0);
  Reconstruction renamed = truth;
  for (auto& [id, image] : renamed.Images()) {
    renamed.GetImage(id).name = image.name.substr(image.name.find('/') + 1);  // "img_<k>.jpg"
  }
  EXPECT_EQ(ComparePoses(renamed, truth).num_paired, 8u);
  // Two reference images with one file name (ring/img_0.jpg, other/img_0.jpg) pair nothing.
  Reconstruction doubled = truth;
  doubled.GetImage(2).name = "other/img_0.jpg";
  EXPECT_EQ(ComparePoses(renamed, doubled).num_paired, 6u);

  Reconstruction two = truth;
  for (image_t id = 3; id <= 8; ++id) two.GetImage(id).registered = false;
  const PoseComparison comparison = ComparePoses(two, truth);
  EXPECT_EQ(comparison.num_paired, 2u);
  EXPECT_FALSE(comparison.reference_from_model.has_value());
  EXPECT_NE(FormatPoseComparison(comparison).find("no alignment"), std::string::npos);

  PoseComparisonOptions bad;
  bad.inlier_fraction = 0.0;
  EXPECT_THROW(ComparePoses(truth, truth, bad), CheckError);
}

}  // namespace
}  // namespace piazza
