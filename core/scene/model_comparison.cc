#include "core/scene/model_comparison.h"

#include <algorithm>
#include <cstdio>
#include <map>
#include <random>
#include <sstream>

#include "core/geometry/similarity.h"
#include "core/util/check.h"

namespace piazza {
namespace {

std::string FileName(const std::string& name) {
  const size_t slash = name.find_last_of('/');
  return slash == std::string::npos ? name : name.substr(slash + 1);
}

double Median(std::vector<double> values) {
  if (values.empty()) return 0.0;
  std::nth_element(values.begin(), values.begin() + values.size() / 2, values.end());
  return values[values.size() / 2];
}

struct Pair {
  const Image* model;
  const Image* reference;
};

// Registered images of both, paired by full name, else by file name when no full name
// matches (another program may name the same files relative to another folder).
std::vector<Pair> PairImages(const Reconstruction& model, const Reconstruction& reference) {
  for (const bool by_file_name : {false, true}) {
    const auto key = [&](const Image& image) {
      return by_file_name ? FileName(image.name) : image.name;
    };
    // A file name that two images of either side share pairs nothing (phone1/frame_0000.jpg
    // and phone2/frame_0000.jpg are different frames).
    std::map<std::string, int> in_reference, in_model;
    for (const auto& [id, image] : reference.Images()) ++in_reference[key(image)];
    for (const auto& [id, image] : model.Images()) ++in_model[key(image)];
    std::map<std::string, const Image*> by_name;
    for (const auto& [id, image] : reference.Images()) {
      if (image.registered && in_reference[key(image)] == 1) by_name[key(image)] = &image;
    }
    std::vector<Pair> pairs;
    for (const auto& [id, image] : model.Images()) {
      if (!image.registered || in_model[key(image)] != 1) continue;
      const auto it = by_name.find(key(image));
      if (it != by_name.end()) pairs.push_back({&image, it->second});
    }
    if (!pairs.empty()) return pairs;
  }
  return {};
}

std::vector<size_t> Inliers(const std::vector<Eigen::Vector3d>& src,
                            const std::vector<Eigen::Vector3d>& dst, const Sim3d& dst_from_src,
                            double threshold) {
  std::vector<size_t> inliers;
  for (size_t i = 0; i < src.size(); ++i) {
    if ((dst_from_src * src[i] - dst[i]).norm() < threshold) inliers.push_back(i);
  }
  return inliers;
}

std::optional<Sim3d> FitOn(const std::vector<Eigen::Vector3d>& src,
                           const std::vector<Eigen::Vector3d>& dst,
                           const std::vector<size_t>& subset) {
  std::vector<Eigen::Vector3d> a, b;
  for (const size_t i : subset) {
    a.push_back(src[i]);
    b.push_back(dst[i]);
  }
  return EstimateSim3d(a, b);
}

}  // namespace

PoseComparison ComparePoses(const Reconstruction& model, const Reconstruction& reference,
                            const PoseComparisonOptions& options) {
  PZ_CHECK(options.Check()) << "invalid pose comparison options";
  PoseComparison result;
  for (const auto& [id, image] : reference.Images()) result.num_reference += image.registered;
  for (const auto& [id, image] : model.Images()) result.num_estimated += image.registered;
  const std::vector<Pair> pairs = PairImages(model, reference);
  result.num_paired = pairs.size();
  if (pairs.size() < 3) return result;

  std::vector<Eigen::Vector3d> src, dst;
  for (const Pair& pair : pairs) {
    src.push_back(pair.model->ProjectionCenter());
    dst.push_back(pair.reference->ProjectionCenter());
  }
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  for (const Eigen::Vector3d& c : dst) centroid += c;
  centroid /= static_cast<double>(dst.size());
  std::vector<double> distances;
  for (const Eigen::Vector3d& c : dst) distances.push_back((c - centroid).norm());
  result.spread = Median(distances);
  const double threshold = options.inlier_fraction * std::max(result.spread, 1e-12);

  // The triple whose similarity most centres agree with, then refits on its inliers until
  // the set stops growing.
  std::mt19937 rng(options.seed);
  std::uniform_int_distribution<size_t> pick(0, pairs.size() - 1);
  std::vector<size_t> best;
  for (int trial = 0; trial < options.num_trials; ++trial) {
    const size_t i = pick(rng), j = pick(rng), k = pick(rng);
    if (i == j || j == k || i == k) continue;
    const std::optional<Sim3d> fit = FitOn(src, dst, {i, j, k});
    if (!fit) continue;
    std::vector<size_t> inliers = Inliers(src, dst, *fit, threshold);
    if (inliers.size() > best.size()) best = std::move(inliers);
    if (best.size() == pairs.size()) break;
  }
  if (best.size() < 3) return result;
  std::optional<Sim3d> fit;
  for (int round = 0; round < 10; ++round) {
    std::optional<Sim3d> refit = FitOn(src, dst, best);
    if (!refit) break;
    fit = refit;
    std::vector<size_t> inliers = Inliers(src, dst, *fit, threshold);
    if (inliers.size() <= best.size()) break;
    best = std::move(inliers);
  }
  if (!fit) return result;
  result.num_inliers = Inliers(src, dst, *fit, threshold).size();
  if (result.num_inliers < 3) return result;
  result.reference_from_model = fit;

  std::vector<double> rotations, centers;
  for (const Pair& pair : pairs) {
    const Rigid3d aligned = TransformPose(*fit, pair.model->cam_from_world);
    ImagePoseError error;
    error.name = pair.reference->name;
    error.rotation_deg =
        RotationAngleDeg(aligned.rotation, pair.reference->cam_from_world.rotation);
    error.center_error = (ProjectionCenter(aligned) - pair.reference->ProjectionCenter()).norm();
    rotations.push_back(error.rotation_deg);
    centers.push_back(error.center_error);
    result.errors.push_back(error);
  }
  std::sort(result.errors.begin(), result.errors.end(),
            [](const ImagePoseError& a, const ImagePoseError& b) {
              return a.rotation_deg > b.rotation_deg;
            });
  result.max_rotation_deg = *std::max_element(rotations.begin(), rotations.end());
  result.median_rotation_deg = Median(rotations);
  result.max_center_error = *std::max_element(centers.begin(), centers.end());
  result.median_center_error = Median(centers);
  return result;
}

std::string FormatPoseComparison(const PoseComparison& comparison, size_t num_worst) {
  std::ostringstream out;
  char line[256];
  std::snprintf(line, sizeof(line),
                "registered: %zu in the model, %zu in the reference, %zu in both\n",
                comparison.num_estimated, comparison.num_reference, comparison.num_paired);
  out << line;
  if (!comparison.reference_from_model) {
    out << "no alignment: fewer than 3 camera centres agree with the reference\n";
    return out.str();
  }
  const double spread = std::max(comparison.spread, 1e-12);
  std::snprintf(line, sizeof(line),
                "aligned on %zu of %zu centres (scale %.6g)\n"
                "rotation error: median %.3f deg, max %.3f deg\n"
                "centre error: median %.4g (%.3f %% of the spread), max %.4g (%.3f %%)\n",
                comparison.num_inliers, comparison.num_paired,
                comparison.reference_from_model->scale, comparison.median_rotation_deg,
                comparison.max_rotation_deg, comparison.median_center_error,
                100.0 * comparison.median_center_error / spread, comparison.max_center_error,
                100.0 * comparison.max_center_error / spread);
  out << line;
  for (size_t i = 0; i < std::min(num_worst, comparison.errors.size()); ++i) {
    const ImagePoseError& error = comparison.errors[i];
    std::snprintf(line, sizeof(line), "  %s: %.3f deg, centre %.4g\n", error.name.c_str(),
                  error.rotation_deg, error.center_error);
    out << line;
  }
  return out.str();
}

}  // namespace piazza
