#include <gtest/gtest.h>

#include "core/scene/reconstruction.h"
#include "core/util/check.h"

namespace piazza {
namespace {

// Two cameras looking down +Z from x = -1 and x = +1, three keypoints each.
Reconstruction TwoViewModel() {
  Reconstruction model;
  model.AddCamera(Camera::Create(1, CameraModelId::kSimpleRadial, 500, 640, 480));
  for (image_t id : {1u, 2u}) {
    Image image;
    image.image_id = id;
    image.name = "img" + std::to_string(id) + ".jpg";
    image.camera_id = 1;
    image.registered = true;
    image.cam_from_world.translation = Eigen::Vector3d(id == 1 ? 1.0 : -1.0, 0, 0);
    image.points2D.resize(3);
    model.AddImage(image);
  }
  return model;
}

TEST(ReconstructionTest, PointsKeepTracksAndKeypointsConsistent) {
  Reconstruction model = TwoViewModel();
  const point3D_t a = model.AddPoint3D({0, 0, 5}, {{1, 0}, {2, 0}});
  const point3D_t b = model.AddPoint3D({0, 1, 5}, {{1, 1}, {2, 1}});
  EXPECT_NO_THROW(model.CheckConsistency());
  EXPECT_EQ(model.GetImage(1).points2D[0].point3D_id, a);
  EXPECT_EQ(model.GetImage(2).NumPoints3D(), 2u);
  // A keypoint can observe one point only.
  EXPECT_THROW(model.AddPoint3D({0, 0, 6}, {{1, 0}, {2, 2}}), CheckError);
  EXPECT_NO_THROW(model.CheckConsistency());  // The failed add changed nothing.

  // Deleting one of two observations deletes the point and unlinks both keypoints.
  model.DeleteObservation(1, 1);
  EXPECT_FALSE(model.ExistsPoint3D(b));
  EXPECT_FALSE(model.GetImage(2).points2D[1].HasPoint3D());
  EXPECT_NO_THROW(model.CheckConsistency());

  model.AddObservation(a, {1, 2});
  EXPECT_EQ(model.GetPoint3D(a).track.size(), 3u);
  model.DeleteObservation(1, 2);
  EXPECT_EQ(model.GetPoint3D(a).track.size(), 2u);
  model.DeletePoint3D(a);
  EXPECT_EQ(model.Points3D().size(), 0u);
  EXPECT_EQ(model.GetImage(1).NumPoints3D(), 0u);
  EXPECT_NO_THROW(model.CheckConsistency());
}

TEST(ReconstructionTest, CheckConsistencyFindsBrokenLinks) {
  Reconstruction model = TwoViewModel();
  Point3D point;
  point.track = {{1, 0}, {2, 0}};
  model.InsertPoint3D(7, point);  // Keypoints do not refer back.
  EXPECT_THROW(model.CheckConsistency(), CheckError);
  model.GetImage(1).points2D[0].point3D_id = 7;
  model.GetImage(2).points2D[0].point3D_id = 7;
  EXPECT_NO_THROW(model.CheckConsistency());
  model.GetImage(2).points2D[2].point3D_id = 99;  // Missing point.
  EXPECT_THROW(model.CheckConsistency(), CheckError);
}

TEST(ReconstructionTest, StatisticsAndReprojectionErrors) {
  Reconstruction model = TwoViewModel();
  const Camera& camera = model.GetCamera(1);
  const Eigen::Vector3d x(0.2, -0.1, 4.0);
  for (image_t id : {1u, 2u}) {
    Image& image = model.GetImage(id);
    image.points2D[0].xy = camera.ImgFromCam((image.cam_from_world * x).hnormalized());
  }
  image_t shifted = 2;
  model.GetImage(shifted).points2D[0].xy += Eigen::Vector2d(3, 4);  // 5 px off.
  const point3D_t id = model.AddPoint3D(x, {{1, 0}, {2, 0}});
  model.UpdatePointErrors();
  EXPECT_NEAR(model.GetPoint3D(id).error, 2.5, 1e-9);  // Mean of 0 and 5 pixels.
  const ModelStatistics stats = model.Statistics();
  EXPECT_EQ(stats.num_cameras, 1u);
  EXPECT_EQ(stats.num_registered_images, 2u);
  EXPECT_EQ(stats.num_points3D, 1u);
  EXPECT_EQ(stats.num_observations, 2u);
  EXPECT_EQ(stats.num_points2D, 6u);
  EXPECT_DOUBLE_EQ(stats.mean_track_length, 2.0);
  EXPECT_DOUBLE_EQ(stats.mean_observations_per_image, 1.0);
  EXPECT_NEAR(stats.mean_reprojection_error, 2.5, 1e-9);
  EXPECT_NE(FormatStatistics(stats).find("Mean track length: 2.000000"), std::string::npos);
}

TEST(ReconstructionTest, SimilarityTransformKeepsReprojections) {
  Reconstruction model = TwoViewModel();
  const Camera& camera = model.GetCamera(1);
  const Eigen::Vector3d x(0.3, 0.2, 6.0);
  for (image_t id : {1u, 2u}) {
    Image& image = model.GetImage(id);
    image.points2D[1].xy = camera.ImgFromCam((image.cam_from_world * x).hnormalized());
  }
  const point3D_t id = model.AddPoint3D(x, {{1, 1}, {2, 1}});
  const Sim3d new_from_old(
      3.0, Eigen::Quaterniond(Eigen::AngleAxisd(0.7, Eigen::Vector3d(1, 2, 3).normalized())),
      Eigen::Vector3d(5, -2, 1));
  model.Transform(new_from_old);
  EXPECT_LT((model.GetPoint3D(id).xyz - new_from_old * x).norm(), 1e-12);
  model.UpdatePointErrors();
  EXPECT_LT(model.GetPoint3D(id).error, 1e-9);
}

TEST(ReconstructionTest, AddRejectsDuplicatesAndMissingReferences) {
  Reconstruction model = TwoViewModel();
  EXPECT_THROW(model.AddCamera(Camera::Create(1, CameraModelId::kPinhole, 1, 2, 2)), CheckError);
  Image orphan;
  orphan.image_id = 9;
  orphan.camera_id = 42;
  EXPECT_THROW(model.AddImage(orphan), CheckError);
  EXPECT_THROW(model.GetImage(77), CheckError);
  EXPECT_EQ(model.NextImageId(), 3u);
  EXPECT_EQ(model.NextCameraId(), 2u);
}

TEST(DeviceTest, StableKeyIgnoresCaseAndSpaces) {
  Device a{1, "Alice", "Apple ", "iPhone 12", "iOS 17"};
  Device b{2, "alice", "apple", " IPHONE 12", "ios 17"};
  EXPECT_EQ(a.StableKey(), b.StableKey());
  b.os = "iOS 18";
  EXPECT_NE(a.StableKey(), b.StableKey());
  EXPECT_EQ(a.DisplayName(), "Apple  iPhone 12");
}

TEST(CalibrationGroupsTest, PerDeviceSessionSharesAndPerImageDoesNot) {
  CalibrationGroups groups(CalibrationPolicy::kPerDeviceSession);
  EXPECT_EQ(groups.Find(1, 1), kInvalidCameraId);
  groups.Assign(1, 1, 10);
  groups.Assign(1, 2, 11);
  EXPECT_EQ(groups.Find(1, 1), 10u);
  EXPECT_EQ(groups.Find(1, 2), 11u);
  EXPECT_EQ(groups.Find(2, 1), kInvalidCameraId);
  CalibrationGroups per_image(CalibrationPolicy::kPerImage);
  per_image.Assign(1, 1, 10);
  EXPECT_EQ(per_image.Find(1, 1), kInvalidCameraId);
  EXPECT_EQ(CalibrationPolicyFromName("per-image"), CalibrationPolicy::kPerImage);
  EXPECT_THROW(CalibrationPolicyFromName("per-planet"), CheckError);
}

}  // namespace
}  // namespace piazza
