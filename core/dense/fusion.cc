#include "core/dense/fusion.h"

#include "core/dense/patch_match.h"

#include <Eigen/LU>

#include <algorithm>
#include <cmath>
#include <deque>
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
    Eigen::Vector3f point;  // World frame.
    Eigen::Vector3f normal;
  };
  struct Pending {
    int view;
    int x, y;
    int level;
  };
  auto back_project = [&](int v, int x, int y, Eigen::Vector3f* point, Eigen::Vector3f* normal) {
    const FusionView& view = views[v];
    const float depth = view.depth.at<float>(y, x);
    const Eigen::Vector3f in_cam =
        depth * (inverses[v] * Eigen::Vector3f(static_cast<float>(x), static_cast<float>(y), 1));
    *point = view.rotation.transpose() * (in_cam - view.translation);
    const cv::Vec3f n = view.normal.at<cv::Vec3f>(y, x);
    *normal = view.rotation.transpose() * Eigen::Vector3f(n[0], n[1], n[2]);
  };
  std::vector<Member> members;
  std::deque<Pending> queue;
  std::vector<float> xs, ys, zs;
  std::set<int> member_views;
  progress.BeginStage("fusing depth maps", views.size());
  for (size_t i = 0; i < views.size(); ++i) {
    progress.ThrowIfCancelled();
    const FusionView& first = views[i];
    for (int y = 0; y < first.depth.rows; ++y) {
      for (int x = 0; x < first.depth.cols; ++x) {
        if (first.depth.at<float>(y, x) <= 0 || used[i].at<uint8_t>(y, x)) continue;
        // Grow the cluster from this pixel through the views that overlap, as COLMAP's
        // fusion does: every member agrees with the first pixel's point and normal.
        members.clear();
        queue.clear();
        queue.push_back({static_cast<int>(i), x, y, 0});
        while (!queue.empty()) {
          const Pending pending = queue.front();
          queue.pop_front();
          const FusionView& view = views[pending.view];
          if (used[pending.view].at<uint8_t>(pending.y, pending.x)) continue;
          const float depth = view.depth.at<float>(pending.y, pending.x);
          if (depth <= 0) continue;
          Member member{pending.view, pending.x, pending.y, {}, {}};
          back_project(pending.view, pending.x, pending.y, &member.point, &member.normal);
          if (!members.empty()) {
            const Member& ref = members.front();
            const Eigen::Vector3f in_view = view.rotation * ref.point + view.translation;
            if (in_view.z() <= 0) continue;
            if (std::abs(in_view.z() - depth) > options.max_relative_depth * depth) continue;
            const Eigen::Vector3f p = view.calibration * in_view;
            if (std::hypot(p.x() / p.z() - pending.x, p.y() / p.z() - pending.y) >
                options.max_reprojection_px) {
              continue;
            }
            if (member.normal.dot(ref.normal) < min_cos) continue;
          }
          used[pending.view].at<uint8_t>(pending.y, pending.x) = 1;
          members.push_back(member);
          if (pending.level >= options.max_traversal_depth) continue;
          for (const int j : view.neighbors) {
            const FusionView& other = views[j];
            const Eigen::Vector3f in_other = other.rotation * member.point + other.translation;
            if (in_other.z() <= 0) continue;
            const Eigen::Vector3f p = other.calibration * in_other;
            const int u = static_cast<int>(std::lround(p.x() / p.z()));
            const int v = static_cast<int>(std::lround(p.y() / p.z()));
            if (u < 0 || v < 0 || u >= other.depth.cols || v >= other.depth.rows) continue;
            if (used[j].at<uint8_t>(v, u) || other.depth.at<float>(v, u) <= 0) continue;
            queue.push_back({j, u, v, pending.level + 1});
          }
        }
        member_views.clear();
        for (const Member& m : members) member_views.insert(m.view);
        if (static_cast<int>(member_views.size()) < options.min_num_views) continue;
        // The point is the per-coordinate median (robust to a stray member), as COLMAP's.
        xs.clear();
        ys.clear();
        zs.clear();
        Eigen::Vector3d sum_normal = Eigen::Vector3d::Zero(), sum_color = Eigen::Vector3d::Zero();
        double sum_ncc = 0.0;
        int num_costs = 0;
        std::set<device_t> devices;
        for (const Member& m : members) {
          const FusionView& view = views[m.view];
          xs.push_back(m.point.x());
          ys.push_back(m.point.y());
          zs.push_back(m.point.z());
          sum_normal += m.normal.cast<double>();
          const cv::Vec3b bgr = view.color.at<cv::Vec3b>(m.y, m.x);
          sum_color += Eigen::Vector3d(bgr[2], bgr[1], bgr[0]);
          if (!view.cost.empty()) {
            sum_ncc += 1.0 - view.cost.at<float>(m.y, m.x);
            ++num_costs;
          }
          devices.insert(view.device_id);
        }
        auto median = [](std::vector<float>& values) {
          const auto mid = values.begin() + static_cast<long>(values.size() / 2);
          std::nth_element(values.begin(), mid, values.end());
          return static_cast<double>(*mid);
        };
        cloud.points.emplace_back(median(xs), median(ys), median(zs));
        cloud.normals.push_back(sum_normal.normalized().cast<float>());
        const Eigen::Vector3d color = sum_color / static_cast<double>(members.size());
        cloud.colors.push_back({static_cast<uint8_t>(std::lround(color.x())),
                                static_cast<uint8_t>(std::lround(color.y())),
                                static_cast<uint8_t>(std::lround(color.z()))});
        num_views.values.push_back(static_cast<double>(member_views.size()));
        num_devices.values.push_back(static_cast<double>(devices.size()));
        confidence.values.push_back(num_costs > 0 ? std::clamp(sum_ncc / num_costs, 0.0, 1.0)
                                                  : 0.0);
      }
    }
    progress.Advance();
  }
  progress.EndStage();
  cloud.fields = {std::move(num_views), std::move(num_devices), std::move(confidence)};
  return cloud;
}

}  // namespace piazza::dense
