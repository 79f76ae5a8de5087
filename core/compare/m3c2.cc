#include "core/compare/m3c2.h"

#include <Eigen/Eigenvalues>

#include <algorithm>
#include <array>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <limits>

#include "core/compare/cloud_io.h"
#include "core/compare/spatial_index.h"
#include "core/util/check.h"
#include "core/util/file.h"
#include "core/util/thread_pool.h"

namespace piazza {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

constexpr const char* kDistance = "M3C2 distance";
constexpr const char* kUncertainty = "distance uncertainty";
constexpr const char* kSignificant = "significant change";
constexpr const char* kCount1 = "Npoints_cloud1";
constexpr const char* kCount2 = "Npoints_cloud2";

struct Statistic {
  double value = kNaN;  // Mean or median.
  double spread = 0.0;  // Population standard deviation or interquartile range.
};

double MedianOfSorted(const double* values, size_t n) {
  return n % 2 == 1 ? values[n / 2] : 0.5 * (values[n / 2 - 1] + values[n / 2]);
}

// `values` are reordered (sorted) in median mode.
Statistic ComputeStatistic(std::vector<double>& values, bool median) {
  Statistic s;
  const size_t n = values.size();
  if (n == 0) return s;
  if (median) {
    std::sort(values.begin(), values.end());
    s.value = MedianOfSorted(values.data(), n);
    if (n > 1) {
      const size_t half = (n + 1) / 2;
      s.spread = MedianOfSorted(values.data() + n / 2, half) - MedianOfSorted(values.data(), half);
    }
    return s;
  }
  double sum = 0.0, sum2 = 0.0;
  for (const double v : values) {
    sum += v;
    sum2 += v * v;
  }
  s.value = sum / static_cast<double>(n);
  s.spread = std::sqrt(std::abs(sum2 / static_cast<double>(n) - s.value * s.value));
  return s;
}

// The unit normal of the points of `index` within `radii` of `point` (multi-scale when
// several), NaN when fewer than 3 points are in reach.
Eigen::Vector3d EstimateNormal(const SpatialIndex& index, const Eigen::Vector3d& point,
                               const std::vector<double>& radii_descending) {
  thread_local std::vector<int> neighbors;
  thread_local std::vector<double> squared;
  const Eigen::Vector3d none = Eigen::Vector3d::Constant(kNaN);
  if (index.Radius(point, radii_descending.front(), &neighbors) < 3) return none;
  squared.resize(neighbors.size());
  for (size_t j = 0; j < neighbors.size(); ++j) {
    squared[j] = (index.points()[neighbors[j]] - point).squaredNorm();
  }
  Eigen::Vector3d best = none;
  double best_planarity = -std::numeric_limits<double>::infinity();
  for (const double radius : radii_descending) {
    const double r2 = radius * radius;
    Eigen::Vector3d mean = Eigen::Vector3d::Zero();
    size_t n = 0;
    for (size_t j = 0; j < neighbors.size(); ++j) {
      if (squared[j] > r2) continue;
      mean += index.points()[neighbors[j]] - point;
      ++n;
    }
    if (n < 3) break;  // Smaller scales hold even fewer points.
    mean /= static_cast<double>(n);
    Eigen::Matrix3d covariance = Eigen::Matrix3d::Zero();
    for (size_t j = 0; j < neighbors.size(); ++j) {
      if (squared[j] > r2) continue;
      const Eigen::Vector3d d = index.points()[neighbors[j]] - point - mean;
      covariance += d * d.transpose();
    }
    covariance /= static_cast<double>(n);
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> solver(covariance);
    if (solver.info() != Eigen::Success) continue;
    // Brodu's dimensionality criterion as CloudCompare's plugin evaluates it: squared
    // eigenvalues normalised to sum 1, largest first; b = 2 s0 + 4 s1 - 2 peaks (1) for a plane.
    const Eigen::Vector3d l = solver.eigenvalues().cwiseAbs2();  // Ascending.
    const double total = l.sum();
    if (!(total > 0.0)) continue;  // All points coincide.
    const double planarity = 2.0 * l(2) / total + 4.0 * l(1) / total - 2.0;
    if (radii_descending.size() == 1 || planarity > best_planarity) {
      best_planarity = planarity;
      best = solver.eigenvectors().col(0);
    }
  }
  return best;
}

Eigen::Vector3d Orient(const Eigen::Vector3d& normal, const Eigen::Vector3d& point,
                       const M3c2Options& options) {
  Eigen::Vector3d preferred = Eigen::Vector3d::UnitZ();
  switch (options.orientation) {
    case NormalOrientation::kPlusX:
      preferred = Eigen::Vector3d::UnitX();
      break;
    case NormalOrientation::kMinusX:
      preferred = -Eigen::Vector3d::UnitX();
      break;
    case NormalOrientation::kPlusY:
      preferred = Eigen::Vector3d::UnitY();
      break;
    case NormalOrientation::kMinusY:
      preferred = -Eigen::Vector3d::UnitY();
      break;
    case NormalOrientation::kPlusZ:
      preferred = Eigen::Vector3d::UnitZ();
      break;
    case NormalOrientation::kMinusZ:
      preferred = -Eigen::Vector3d::UnitZ();
      break;
    case NormalOrientation::kTowardsOrigin:
      preferred = options.origin - point;
      break;
    case NormalOrientation::kAwayFromOrigin:
      preferred = point - options.origin;
      break;
    case NormalOrientation::kTowardsSensors: {
      const Eigen::Vector3d* nearest = &options.sensors.front();
      for (const Eigen::Vector3d& sensor : options.sensors) {
        if ((sensor - point).squaredNorm() < (*nearest - point).squaredNorm()) nearest = &sensor;
      }
      preferred = *nearest - point;
      break;
    }
  }
  return normal.dot(preferred) < 0.0 ? Eigen::Vector3d(-normal) : normal;
}

// Signed positions along `normal` of the points of `index` in the cylinder of `radius` and
// half-length `half_length` around `point`. Long cylinders are searched as a stack of
// slabs, each with a ball just large enough for it, so a thin deep cylinder does not fetch
// a ball of its whole length.
void GatherCylinder(const SpatialIndex& index, const Eigen::Vector3d& point,
                    const Eigen::Vector3d& normal, double radius, double half_length,
                    std::vector<double>* along) {
  thread_local std::vector<int> neighbors;
  along->clear();
  const int slabs = std::max(1, static_cast<int>(std::ceil(2.0 * half_length / radius)));
  const double thickness = 2.0 * half_length / slabs;
  const double ball = std::sqrt(radius * radius + 0.25 * thickness * thickness);
  const double r2 = radius * radius;
  for (int k = 0; k < slabs; ++k) {
    // Bounds computed the same way for a slab and its neighbour, so they tile exactly.
    const double low = -half_length + thickness * k;
    const double high = k + 1 == slabs ? half_length : -half_length + thickness * (k + 1);
    index.Radius(point + (low + 0.5 * thickness) * normal, ball * (1.0 + 1e-9), &neighbors);
    for (const int j : neighbors) {
      const Eigen::Vector3d d = index.points()[j] - point;
      const double a = d.dot(normal);
      // Half-open slabs [low, high), the last one closed, so no point is counted twice.
      if (a < low || (a >= high && k + 1 < slabs) || a > high) continue;
      if (d.squaredNorm() - a * a > r2) continue;
      along->push_back(a);
    }
  }
}

// The statistic of one cloud's cylinder, with CloudCompare's progressive search when set.
Statistic CylinderStatistic(std::vector<double>& along, const M3c2Options& options, size_t* count) {
  if (!options.progressive || along.empty()) {
    *count = along.size();
    return ComputeStatistic(along, options.median);
  }
  std::sort(along.begin(), along.end(),
            [](double a, double b) { return std::abs(a) < std::abs(b); });
  const double radius = options.cylinder_radius;
  const double max_length = options.cylinder_half_length;
  double length = std::min(radius, max_length);
  std::vector<double> subset;
  size_t taken = 0;
  for (;;) {
    while (taken < along.size() && std::abs(along[taken]) <= length) ++taken;
    subset.assign(along.begin(), along.begin() + static_cast<long>(taken));
    const bool last = length >= max_length;
    if (taken >= static_cast<size_t>(options.min_points_for_stats) || last) {
      const Statistic s = ComputeStatistic(subset, options.median);
      if (last || std::abs(s.value) + 2.0 * s.spread < length) {
        *count = taken;
        return s;
      }
    }
    length += radius;
    if (max_length - length < 0.5 * radius) length = max_length;
  }
}

}  // namespace

NormalOrientation ParseNormalOrientation(const std::string& text) {
  static const std::pair<const char*, NormalOrientation> kNames[] = {
      {"+x", NormalOrientation::kPlusX},
      {"-x", NormalOrientation::kMinusX},
      {"+y", NormalOrientation::kPlusY},
      {"-y", NormalOrientation::kMinusY},
      {"+z", NormalOrientation::kPlusZ},
      {"-z", NormalOrientation::kMinusZ},
      {"origin", NormalOrientation::kTowardsOrigin},
      {"away", NormalOrientation::kAwayFromOrigin},
      {"sensors", NormalOrientation::kTowardsSensors}};
  for (const auto& [name, orientation] : kNames) {
    if (text == name) return orientation;
  }
  PZ_CHECK(false) << "unknown normal orientation '" << text
                  << "' (use +x, -x, +y, -y, +z, -z, origin, away or sensors)";
  return NormalOrientation::kPlusZ;
}

void M3c2Options::Check() const {
  PZ_CHECK(!normal_radii.empty()) << "M3C2 needs a normal radius";
  for (const double r : normal_radii) {
    PZ_CHECK(r > 0.0 && std::isfinite(r)) << "normal radius must be positive, got " << r;
  }
  PZ_CHECK(cylinder_radius > 0.0 && std::isfinite(cylinder_radius))
      << "cylinder radius must be positive, got " << cylinder_radius;
  PZ_CHECK(cylinder_half_length > 0.0 && std::isfinite(cylinder_half_length))
      << "cylinder half-length must be positive, got " << cylinder_half_length;
  PZ_CHECK(registration_error >= 0.0) << "registration error must be >= 0";
  PZ_CHECK_GE(min_points_for_stats, 1);
  PZ_CHECK(orientation != NormalOrientation::kTowardsSensors || !sensors.empty())
      << "orientation towards sensors needs sensor positions";
  // Slabs of one radius: a cylinder 10^6 radii long is a mistake, not a measurement.
  PZ_CHECK_LE(cylinder_half_length / cylinder_radius, 1e5)
      << "cylinder half-length is more than 10^5 radii";
}

PointCloud ComputeM3c2(const PointCloud& cloud1, const PointCloud& cloud2,
                       const std::vector<Eigen::Vector3d>& core_points, const M3c2Options& options,
                       const Progress& progress) {
  options.Check();
  PZ_CHECK(!cloud1.empty() && !cloud2.empty()) << "M3C2 needs two non-empty clouds";
  const Eigen::Vector3d shift = GlobalShiftFor(cloud1);
  const SpatialIndex index1(cloud1.points, shift);
  const SpatialIndex index2(cloud2.points, shift);
  std::unique_ptr<SpatialIndex> core_index;
  if (options.normals_from_core) core_index = std::make_unique<SpatialIndex>(core_points, shift);
  std::vector<double> radii = options.normal_radii;
  std::sort(radii.begin(), radii.end(), std::greater<>());

  const size_t n = core_points.size();
  PointCloud result;
  result.points = core_points;
  result.normals.assign(n, Eigen::Vector3f::Constant(std::numeric_limits<float>::quiet_NaN()));
  std::vector<double> distance(n, kNaN), uncertainty(n, kNaN), significant(n, 0.0);
  std::vector<double> count1(n, 0.0), count2(n, 0.0), spread1(n, kNaN), spread2(n, kNaN);

  progress.BeginStage("M3C2 distances", n);
  constexpr size_t kChunk = 256;
  ThreadPool::Shared().ParallelFor(0, (n + kChunk - 1) / kChunk, [&](size_t chunk) {
    progress.ThrowIfCancelled();
    thread_local std::vector<double> along1, along2;
    const size_t end = std::min(n, (chunk + 1) * kChunk);
    for (size_t i = chunk * kChunk; i < end; ++i) {
      const Eigen::Vector3d& p = core_points[i];
      Eigen::Vector3d normal = EstimateNormal(core_index ? *core_index : index1, p, radii);
      if (!normal.allFinite()) continue;
      normal = Orient(normal, p, options);
      result.normals[i] = normal.cast<float>();
      GatherCylinder(index1, p, normal, options.cylinder_radius, options.cylinder_half_length,
                     &along1);
      GatherCylinder(index2, p, normal, options.cylinder_radius, options.cylinder_half_length,
                     &along2);
      size_t n1 = 0, n2 = 0;
      const Statistic s1 = CylinderStatistic(along1, options, &n1);
      const Statistic s2 = CylinderStatistic(along2, options, &n2);
      count1[i] = static_cast<double>(n1);
      count2[i] = static_cast<double>(n2);
      if (n1 > 0) spread1[i] = s1.spread;
      if (n2 > 0) spread2[i] = s2.spread;
      if (n1 == 0 || n2 == 0) continue;
      distance[i] = s2.value - s1.value;
      const auto min_points = static_cast<size_t>(options.min_points_for_stats);
      if (n1 >= min_points && n2 >= min_points) {
        const double lod = 1.96 * (std::sqrt(s1.spread * s1.spread / static_cast<double>(n1) +
                                             s2.spread * s2.spread / static_cast<double>(n2)) +
                                   options.registration_error);
        uncertainty[i] = lod;
        significant[i] = std::abs(distance[i]) > lod ? 1.0 : 0.0;
      }
    }
    progress.Advance(end - chunk * kChunk);
  });
  progress.EndStage();
  const std::string spread = options.median ? "IQR" : "STD";
  result.fields.push_back({kDistance, std::move(distance)});
  result.fields.push_back({kUncertainty, std::move(uncertainty)});
  result.fields.push_back({kSignificant, std::move(significant)});
  result.fields.push_back({kCount1, std::move(count1)});
  result.fields.push_back({kCount2, std::move(count2)});
  result.fields.push_back({spread + "_cloud1", std::move(spread1)});
  result.fields.push_back({spread + "_cloud2", std::move(spread2)});
  return result;
}

const ScalarField* FindM3c2Field(const PointCloud& result, const std::string& name) {
  if (const ScalarField* field = result.FindField(name)) return field;
  std::string underscored = name;
  std::replace(underscored.begin(), underscored.end(), ' ', '_');
  return result.FindField(underscored);
}

M3c2Summary SummarizeM3c2(const PointCloud& result, int bins) {
  M3c2Summary summary;
  summary.core_points = result.size();
  const ScalarField* distance = FindM3c2Field(result, kDistance);
  const ScalarField* uncertainty = FindM3c2Field(result, kUncertainty);
  const ScalarField* significant = FindM3c2Field(result, kSignificant);
  PZ_CHECK(distance != nullptr) << "not an M3C2 result (no '" << kDistance << "' field)";
  std::vector<double> valid;
  double lod_sum = 0.0;
  for (size_t i = 0; i < result.size(); ++i) {
    if (std::isfinite(distance->values[i])) valid.push_back(distance->values[i]);
    if (uncertainty != nullptr && std::isfinite(uncertainty->values[i])) {
      ++summary.with_lod;
      lod_sum += uncertainty->values[i];
    }
    summary.significant += significant != nullptr && significant->values[i] > 0.5;
  }
  summary.valid = valid.size();
  if (summary.with_lod > 0) summary.mean_lod = lod_sum / static_cast<double>(summary.with_lod);
  if (valid.empty()) return summary;
  double sum = 0.0;
  for (const double v : valid) sum += v;
  summary.mean = sum / static_cast<double>(valid.size());
  double var = 0.0;
  for (const double v : valid) var += (v - summary.mean) * (v - summary.mean);
  summary.std = std::sqrt(var / static_cast<double>(valid.size()));
  std::sort(valid.begin(), valid.end());
  summary.median = MedianOfSorted(valid.data(), valid.size());
  summary.min = valid.front();
  summary.max = valid.back();
  bins = std::max(bins, 1);
  summary.histogram.assign(static_cast<size_t>(bins), 0);
  const double width = (summary.max - summary.min) / bins;
  for (int b = 0; b <= bins; ++b) summary.histogram_edges.push_back(summary.min + b * width);
  for (const double v : valid) {
    const int b = width > 0.0 ? std::min(bins - 1, static_cast<int>((v - summary.min) / width)) : 0;
    ++summary.histogram[static_cast<size_t>(b)];
  }
  return summary;
}

std::string FormatM3c2Summary(const M3c2Summary& s) {
  std::string text;
  char line[256];
  const double share = s.core_points > 0 ? 100.0 / static_cast<double>(s.core_points) : 0.0;
  std::snprintf(line, sizeof(line),
                "core points %zu, with a distance %zu (%.1f %%), with a level of detection %zu, "
                "significant %zu (%.1f %%)\n",
                s.core_points, s.valid, s.valid * share, s.with_lod, s.significant,
                s.significant * share);
  text += line;
  if (s.valid == 0) return text + "no core point has points of both clouds in its cylinder\n";
  std::snprintf(line, sizeof(line),
                "M3C2 distance: mean %.6g, std %.6g, median %.6g, min %.6g, max %.6g; mean "
                "LoD95 %.6g\n",
                s.mean, s.std, s.median, s.min, s.max, s.mean_lod);
  text += line;
  const size_t peak = *std::max_element(s.histogram.begin(), s.histogram.end());
  for (size_t b = 0; b < s.histogram.size(); ++b) {
    const int bar = peak > 0 ? static_cast<int>(40.0 * s.histogram[b] / peak) : 0;
    std::snprintf(line, sizeof(line), "  [%11.5g, %11.5g) %8zu %s\n", s.histogram_edges[b],
                  s.histogram_edges[b + 1], s.histogram[b], std::string(bar, '#').c_str());
    text += line;
  }
  return text;
}

void WriteM3c2Csv(const std::filesystem::path& path, const PointCloud& result) {
  result.CheckConsistent();
  std::string out = "x,y,z";
  for (const ScalarField& field : result.fields) out += "," + field.name;
  out += ",NormalX,NormalY,NormalZ\n";
  std::array<char, 32> buffer;
  const auto append = [&](double value) {
    if (std::isnan(value)) {
      out += "nan";
      return;
    }
    const auto end = std::to_chars(buffer.data(), buffer.data() + buffer.size(), value).ptr;
    out.append(buffer.data(), end);
  };
  for (size_t i = 0; i < result.size(); ++i) {
    for (int k = 0; k < 3; ++k) {
      if (k > 0) out += ',';
      append(result.points[i][k]);
    }
    for (const ScalarField& field : result.fields) {
      out += ',';
      append(field.values[i]);
    }
    for (int k = 0; k < 3; ++k) {
      out += ',';
      append(result.HasNormals() ? static_cast<double>(result.normals[i][k]) : kNaN);
    }
    out += '\n';
  }
  WriteFileAtomic(path, out);
}

}  // namespace piazza
