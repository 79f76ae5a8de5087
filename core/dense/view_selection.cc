#include "core/dense/view_selection.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <string>

#include "core/util/check.h"

namespace piazza::dense {
namespace {

// MVSNet's weight of a shared point by its triangulation angle: a Gaussian rising steeply
// below the ideal angle and falling slowly above it.
double AngleWeight(double angle_deg, double ideal_deg) {
  const double sigma = angle_deg <= ideal_deg ? 1.0 : 10.0;
  const double d = angle_deg - ideal_deg;
  return std::exp(-d * d / (2.0 * sigma * sigma));
}

double Percentile(std::vector<double> values, double q) {
  PZ_CHECK(!values.empty());
  const size_t k = std::min(values.size() - 1, static_cast<size_t>(q * (values.size() - 1)));
  std::nth_element(values.begin(), values.begin() + static_cast<long>(k), values.end());
  return values[k];
}

}  // namespace

std::vector<ViewSelection> SelectViews(const Reconstruction& model,
                                       const ViewSelectionOptions& options) {
  PZ_CHECK(options.Check());
  std::map<image_t, Eigen::Vector3d> centers;
  for (const auto& [id, image] : model.Images()) {
    if (image.registered) centers[id] = image.ProjectionCenter();
  }
  // Per ordered pair: the summed angle weights and the angles of the shared points.
  struct PairStats {
    double score = 0.0;
    std::vector<double> angles;
  };
  std::map<std::pair<image_t, image_t>, PairStats> pairs;
  std::map<image_t, std::vector<double>> depths;
  for (const auto& [point_id, point] : model.Points3D()) {
    std::vector<image_t> seen;
    for (const TrackElement& element : point.track) {
      if (centers.count(element.image_id)) seen.push_back(element.image_id);
    }
    std::sort(seen.begin(), seen.end());
    seen.erase(std::unique(seen.begin(), seen.end()), seen.end());
    for (const image_t id : seen) {
      const double depth = (model.GetImage(id).cam_from_world * point.xyz).z();
      if (depth > 0) depths[id].push_back(depth);
    }
    for (size_t a = 0; a < seen.size(); ++a) {
      const Eigen::Vector3d ray_a = (point.xyz - centers[seen[a]]).normalized();
      for (size_t b = a + 1; b < seen.size(); ++b) {
        const Eigen::Vector3d ray_b = (point.xyz - centers[seen[b]]).normalized();
        const double angle = std::acos(std::clamp(ray_a.dot(ray_b), -1.0, 1.0)) * 180.0 / M_PI;
        PairStats& stats = pairs[{seen[a], seen[b]}];
        stats.score += AngleWeight(angle, options.ideal_triangulation_deg);
        stats.angles.push_back(angle);
      }
    }
  }
  std::map<image_t, std::vector<std::pair<double, image_t>>> candidates;
  for (auto& [key, stats] : pairs) {
    if (static_cast<int>(stats.angles.size()) < options.min_shared_points) continue;
    if (Percentile(stats.angles, 0.5) < options.min_triangulation_deg) continue;
    candidates[key.first].emplace_back(stats.score, key.second);
    candidates[key.second].emplace_back(stats.score, key.first);
  }
  std::vector<ViewSelection> selections;
  for (const auto& [id, center] : centers) {
    ViewSelection selection;
    selection.image_id = id;
    auto& list = candidates[id];
    std::sort(list.begin(), list.end(), [](const auto& a, const auto& b) {
      return a.first != b.first ? a.first > b.first : a.second < b.second;
    });
    for (size_t i = 0; i < list.size() && static_cast<int>(i) < options.max_source_views; ++i) {
      selection.scores.push_back(list[i].first);
      selection.sources.push_back(list[i].second);
    }
    const std::vector<double>& view_depths = depths[id];
    if (selection.sources.empty()) {
      selection.reason = "no other view shares enough sparse points at a useful angle";
    } else if (static_cast<int>(view_depths.size()) < options.min_depth_points) {
      selection.reason = "sees " + std::to_string(view_depths.size()) +
                         " sparse points, too few to bound its depths";
    } else {
      selection.depth_min = Percentile(view_depths, 0.01) * (1.0 - options.depth_margin);
      selection.depth_max = Percentile(view_depths, 0.99) * (1.0 + options.depth_margin);
      selection.usable = selection.depth_min > 0 && selection.depth_max > selection.depth_min;
      if (!selection.usable) selection.reason = "degenerate depth range";
    }
    selections.push_back(std::move(selection));
  }
  return selections;
}

}  // namespace piazza::dense
