#pragma once
// Fusion of filtered depth maps into one point cloud, as COLMAP's stereo_fusion does: from
// each unused pixel a cluster grows through the overlapping views (the pixel a member
// projects to joins when its depth, reprojection and normal agree with the first pixel's),
// and a cluster seen by enough views becomes one point (the median of its members). Every
// pixel joins at most one cluster.

#include <opencv2/core.hpp>

#include <Eigen/Core>
#include <vector>

#include "core/scene/point_cloud.h"
#include "core/scene/types.h"
#include "core/util/progress.h"

namespace piazza::dense {

struct FusionOptions {
  // Distinct views in a cluster. Each pixel of a filtered map already agrees with two of
  // its sources (DepthFilterOptions::min_consistent_views), so two views here mean at least
  // three views saw the surface. (COLMAP counts pixels, 5 by default, with 10-20 sources
  // per map and no such filter.)
  int min_num_views = 2;
  double max_reprojection_px = 2.0;  // COLMAP's default.
  double max_relative_depth = 0.01;  // COLMAP's default.
  double max_normal_deg = 10.0;      // COLMAP's default.
  int max_traversal_depth = 100;     // COLMAP's default.
  bool Check() const {
    return min_num_views >= 1 && max_traversal_depth >= 0 && max_reprojection_px > 0 &&
           max_relative_depth > 0 && max_normal_deg > 0 && max_normal_deg <= 180;
  }
};

// One view's filtered maps (OpenCV pixel convention, as in patch_match.h).
struct FusionView {
  Eigen::Matrix3f calibration = Eigen::Matrix3f::Identity();
  Eigen::Matrix3f rotation = Eigen::Matrix3f::Identity();  // cam_from_world
  Eigen::Vector3f translation = Eigen::Vector3f::Zero();
  cv::Mat depth;   // CV_32FC1, 0 = none
  cv::Mat normal;  // CV_32FC3, camera frame
  cv::Mat cost;    // CV_32FC1 photometric cost (1 - NCC), or empty
  cv::Mat color;   // CV_8UC3 BGR, the undistorted image at the maps' size
  device_t device_id = kInvalidDeviceId;
  std::vector<int> neighbors;  // Indices of the views to check against.
};

// The fused cloud: points, normals (world frame), RGB colours, and the fields "num_views",
// "num_devices" and "confidence" (the mean NCC of the merged pixels). Reports progress
// per view and honours cancellation between views.
PointCloud FuseDepthMaps(const std::vector<FusionView>& views, const FusionOptions& options,
                         const Progress& progress = {});

}  // namespace piazza::dense
