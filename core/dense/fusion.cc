#include "core/dense/fusion.h"

#include "core/dense/patch_match.h"

#include <Eigen/LU>

#include <algorithm>
#include <cmath>
#include <set>

#include "core/util/check.h"

namespace piazza::dense {

PointCloud FuseDepthMaps(const std::vector<FusionView>& views, const FusionOptions& options,
                         const Progress& progress) {
  PZ_CHECK(options.Check());
  const double min_cos = std::cos(options.max_normal_deg * M_PI / 180.0);
  std::vector<cv::Mat> used;
  std::vector<Eigen::Matrix3f> inverses;
  for (const FusionView& view : views) {
    PZ_CHECK(!view.depth.empty() && view.depth.type() == CV_32FC1);
    PZ_CHECK(view.normal.size() == view.depth.size() && view.normal.type() == CV_32FC3);
    PZ_CHECK(view.color.size() == view.depth.size() && view.color.type() == CV_8UC3);
    PZ_CHECK(view.cost.empty() || view.cost.size() == view.depth.size());
    used.push_back(cv::Mat::zeros(view.depth.size(), CV_8UC1));
    inverses.push_back(view.calibration.inverse());
  }
  PointCloud cloud;
  ScalarField num_views{"num_views", {}};
  ScalarField num_devices{"num_devices", {}};
  ScalarField confidence{"confidence", {}};
  struct Member {
    int view;
    int x, y;
    Eigen::Vector3d point;
    Eigen::Vector3d normal;
  };
  std::vector<Member> members;
  progress.BeginStage("fusing depth maps", views.size());
  for (size_t i = 0; i < views.size(); ++i) {
    progress.ThrowIfCancelled();
    const FusionView& ref = views[i];
    const Eigen::Matrix3f ref_rotation_t = ref.rotation.transpose();
    for (int y = 0; y < ref.depth.rows; ++y) {
      for (int x = 0; x < ref.depth.cols; ++x) {
        const float depth = ref.depth.at<float>(y, x);
        if (depth <= 0 || used[i].at<uint8_t>(y, x)) continue;
        const Eigen::Vector3f in_ref =
            depth * (inverses[i] * Eigen::Vector3f(static_cast<float>(x), static_cast<float>(y), 1));
        const Eigen::Vector3f world = ref_rotation_t * (in_ref - ref.translation);
        const cv::Vec3f n = ref.normal.at<cv::Vec3f>(y, x);
        const Eigen::Vector3f normal = ref_rotation_t * Eigen::Vector3f(n[0], n[1], n[2]);
        members.clear();
        members.push_back({static_cast<int>(i), x, y, world.cast<double>(), normal.cast<double>()});
        for (const int j : ref.neighbors) {
          const FusionView& other = views[j];
          const Eigen::Vector3f in_other = other.rotation * world + other.translation;
          if (in_other.z() <= 0) continue;
          const Eigen::Vector3f p = other.calibration * in_other;
          const int u = static_cast<int>(std::lround(p.x() / p.z()));
          const int v = static_cast<int>(std::lround(p.y() / p.z()));
          if (u < 0 || v < 0 || u >= other.depth.cols || v >= other.depth.rows) continue;
          if (used[j].at<uint8_t>(v, u)) continue;
          const float other_depth = other.depth.at<float>(v, u);
          if (other_depth <= 0) continue;
          // The depth check at the projection itself, not at the pixel centre: on a slanted
          // surface the centre's depth differs by the slope.
          const float depth_there = SampleDepth(other.depth, p.x() / p.z(), p.y() / p.z());
          if (std::abs(depth_there - in_other.z()) > options.max_relative_depth * depth_there) continue;
          const Eigen::Vector3f other_cam =
              other_depth * (inverses[j] * Eigen::Vector3f(static_cast<float>(u), static_cast<float>(v), 1));
          const Eigen::Vector3f other_world = other.rotation.transpose() * (other_cam - other.translation);
          const Eigen::Vector3f back = ref.calibration * (ref.rotation * other_world + ref.translation);
          if (back.z() <= 0) continue;
          const float dx = back.x() / back.z() - static_cast<float>(x);
          const float dy = back.y() / back.z() - static_cast<float>(y);
          if (std::hypot(dx, dy) > options.max_reprojection_px) continue;
          const cv::Vec3f on = other.normal.at<cv::Vec3f>(v, u);
          const Eigen::Vector3f other_normal = other.rotation.transpose() * Eigen::Vector3f(on[0], on[1], on[2]);
          if (other_normal.dot(normal) < min_cos) continue;
          members.push_back({j, u, v, other_world.cast<double>(), other_normal.cast<double>()});
        }
        if (static_cast<int>(members.size()) < options.min_num_views) continue;
        Eigen::Vector3d sum_point = Eigen::Vector3d::Zero(), sum_normal = Eigen::Vector3d::Zero();
        Eigen::Vector3d sum_color = Eigen::Vector3d::Zero();
        double sum_ncc = 0.0;
        int num_costs = 0;
        std::set<device_t> devices;
        for (const Member& m : members) {
          const FusionView& view = views[m.view];
          used[m.view].at<uint8_t>(m.y, m.x) = 1;
          sum_point += m.point;
          sum_normal += m.normal;
          const cv::Vec3b bgr = view.color.at<cv::Vec3b>(m.y, m.x);
          sum_color += Eigen::Vector3d(bgr[2], bgr[1], bgr[0]);
          if (!view.cost.empty()) {
            sum_ncc += 1.0 - view.cost.at<float>(m.y, m.x);
            ++num_costs;
          }
          devices.insert(view.device_id);
        }
        const double count = static_cast<double>(members.size());
        cloud.points.push_back(sum_point / count);
        const Eigen::Vector3d mean_normal = sum_normal.normalized();
        cloud.normals.push_back(mean_normal.cast<float>());
        const Eigen::Vector3d color = sum_color / count;
        cloud.colors.push_back({static_cast<uint8_t>(std::lround(color.x())),
                                static_cast<uint8_t>(std::lround(color.y())),
                                static_cast<uint8_t>(std::lround(color.z()))});
        num_views.values.push_back(count);
        num_devices.values.push_back(static_cast<double>(devices.size()));
        confidence.values.push_back(num_costs > 0 ? std::clamp(sum_ncc / num_costs, 0.0, 1.0) : 0.0);
      }
    }
    progress.Advance();
  }
  progress.EndStage();
  cloud.fields = {std::move(num_views), std::move(num_devices), std::move(confidence)};
  return cloud;
}

}  // namespace piazza::dense
