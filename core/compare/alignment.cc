#include "core/compare/alignment.h"

#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <sstream>
#include <string>
#include <unordered_map>

#include "core/compare/cloud_io.h"
#include "core/geometry/similarity.h"
#include "core/util/check.h"
#include "core/util/file.h"
#include "core/util/logging.h"
#include "core/util/thread_pool.h"

namespace piazza {
namespace {

// Indices of at most `max_points` points spread evenly over the cloud.
std::vector<size_t> Subsample(size_t size, size_t max_points) {
  std::vector<size_t> indices;
  const size_t count = std::min(size, std::max<size_t>(max_points, 1));
  indices.reserve(count);
  for (size_t i = 0; i < count; ++i) indices.push_back(i * size / count);
  return indices;
}

struct Moments {
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  Eigen::Matrix3d covariance = Eigen::Matrix3d::Zero();
};

Moments MomentsOf(const std::vector<Eigen::Vector3d>& points, const std::vector<size_t>& subset) {
  Moments m;
  for (const size_t i : subset) m.centroid += points[i];
  m.centroid /= static_cast<double>(subset.size());
  for (const size_t i : subset) {
    const Eigen::Vector3d d = points[i] - m.centroid;
    m.covariance += d * d.transpose();
  }
  m.covariance /= static_cast<double>(subset.size());
  return m;
}

// Extent of the points, for the parameter-change test.
double ExtentOf(const std::vector<Eigen::Vector3d>& points, const std::vector<size_t>& subset) {
  Eigen::Vector3d min = points[subset[0]], max = points[subset[0]];
  for (const size_t i : subset) {
    min = min.cwiseMin(points[i]);
    max = max.cwiseMax(points[i]);
  }
  return std::max((max - min).norm(), 1e-12);
}

// How far `a` and `b` move a point at distance `extent` from the cloud's centre, relative.
double ParameterChange(const Sim3d& a, const Sim3d& b, const Eigen::Vector3d& centre,
                       double extent) {
  double change = 0.0;
  for (int k = 0; k < 3; ++k) {
    for (const double sign : {-1.0, 1.0}) {
      const Eigen::Vector3d p = centre + sign * extent * Eigen::Vector3d::Unit(k);
      change = std::max(change, ((a * p) - (b * p)).norm());
    }
  }
  return change / (extent * a.scale);
}

// Clamps the scale into the bounds keeping where `anchor` (the cloud's centroid) goes: a
// clamped scale with the old translation would move the whole cloud.
void ClampScale(const IcpOptions& options, const Eigen::Vector3d& anchor, Sim3d* transform) {
  const Eigen::Vector3d target = *transform * anchor;
  transform->scale = std::clamp(transform->scale, options.min_scale, options.max_scale);
  transform->translation = target - transform->scale * (transform->rotation * anchor);
}

// The reference normal at a point from its `k` nearest neighbours (PCA); zero if degenerate
// (coincident or collinear neighbours, e.g. along one scan line).
Eigen::Vector3d NormalAt(const SpatialIndex& reference, const Eigen::Vector3d& point, int k) {
  thread_local std::vector<int> indices;
  thread_local std::vector<float> distances;
  if (reference.Nearest(point, k, &indices, &distances) < 3) return Eigen::Vector3d::Zero();
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const int i : indices) mean += reference.points()[i];
  mean /= static_cast<double>(indices.size());
  Eigen::Matrix3d covariance = Eigen::Matrix3d::Zero();
  for (const int i : indices) {
    const Eigen::Vector3d d = reference.points()[i] - mean;
    covariance += d * d.transpose();
  }
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> solver(covariance);
  if (!(solver.eigenvalues()(1) > 1e-6 * solver.eigenvalues()(2))) return Eigen::Vector3d::Zero();
  return solver.eigenvectors().col(0);
}

}  // namespace

void IcpOptions::Check() const {
  PZ_CHECK(overlap > 0.0 && overlap <= 1.0) << "overlap must be in (0, 1], got " << overlap;
  PZ_CHECK(min_scale > 0.0 && min_scale <= 1.0 && max_scale >= 1.0)
      << "scale bounds must hold 1: " << min_scale << ".." << max_scale;
  PZ_CHECK_GT(max_iterations, 0);
  PZ_CHECK(rms_tolerance >= 0.0 && parameter_tolerance >= 0.0);
  PZ_CHECK_GE(max_points, 3u);
  PZ_CHECK_GE(point_to_plane_iterations, 0);
  PZ_CHECK_GE(normal_neighbors, 3);
}

std::string AlignmentResult::Summary() const {
  const double angle =
      Eigen::AngleAxisd(reference_from_cloud.rotation).angle() * 180.0 / 3.14159265358979323846;
  char text[256];
  std::snprintf(text, sizeof(text),
                "RMS %.6g over %zu pairs (overlap %.1f %%), scale %.9g, rotation %.4f deg, %d "
                "iterations, %s%s",
                rms, pairs, 100.0 * overlap, reference_from_cloud.scale, angle, iterations,
                converged ? "converged" : "NOT converged",
                scale_at_bound ? ", SCALE AT A BOUND" : "");
  return text;
}

std::optional<Sim3d> AlignFromPairs(std::span<const Eigen::Vector3d> cloud_points,
                                    std::span<const Eigen::Vector3d> reference_points,
                                    bool estimate_scale) {
  PZ_CHECK_EQ(cloud_points.size(), reference_points.size());
  return EstimateSim3d(cloud_points, reference_points, estimate_scale);
}

AlignmentResult AlignIcp(const SpatialIndex& reference, const PointCloud& cloud,
                         const Sim3d& initial, const IcpOptions& options,
                         const Progress& progress) {
  options.Check();
  PZ_CHECK_GE(reference.size(), 3u) << "the reference has fewer than 3 points";
  PZ_CHECK_GE(cloud.size(), 3u) << "the cloud to align has fewer than 3 points";
  const std::vector<size_t> subset = Subsample(cloud.size(), options.max_points);
  const Moments moments = MomentsOf(cloud.points, subset);
  const double extent = ExtentOf(cloud.points, subset);

  AlignmentResult result;
  result.reference_from_cloud = initial;
  std::vector<int> nearest(subset.size());
  std::vector<double> distances(subset.size());
  std::vector<Eigen::Vector3d> moved(subset.size());
  std::vector<size_t> order(subset.size());
  std::vector<Eigen::Vector3d> src, dst;
  double previous_rms = std::numeric_limits<double>::infinity();
  const int total_iterations = options.max_iterations + options.point_to_plane_iterations;
  progress.BeginStage("aligning (ICP)", static_cast<size_t>(total_iterations));

  // Pairs each moved point with its nearest reference point; keeps the closest share.
  const auto match = [&](const Sim3d& transform) {
    ThreadPool::Shared().ParallelFor(0, subset.size(), [&](size_t i) {
      thread_local std::vector<int> indices;
      thread_local std::vector<float> squared;
      moved[i] = transform * cloud.points[subset[i]];
      if (reference.Nearest(moved[i], 1, &indices, &squared) == 0) {
        nearest[i] = -1;
        distances[i] = std::numeric_limits<double>::infinity();
        return;
      }
      nearest[i] = indices[0];
      distances[i] = (reference.points()[indices[0]] - moved[i]).norm();
    });
    for (size_t i = 0; i < order.size(); ++i) order[i] = i;
    const size_t keep = std::max<size_t>(
        3, static_cast<size_t>(std::ceil(options.overlap * static_cast<double>(subset.size()))));
    const size_t kept = std::min(keep, subset.size());
    std::nth_element(order.begin(), order.begin() + static_cast<long>(kept - 1), order.end(),
                     [&](size_t a, size_t b) { return distances[a] < distances[b]; });
    order.resize(kept);
    double sum = 0.0;
    for (const size_t i : order) sum += distances[i] * distances[i];
    result.pairs = kept;
    result.rms = std::sqrt(sum / static_cast<double>(kept));
    size_t within = 0;
    for (const double d : distances) within += d <= 3.0 * result.rms;
    result.overlap = static_cast<double>(within) / static_cast<double>(subset.size());
  };

  // Point-to-point pairs converge slowly near the end; when point-to-plane iterations
  // follow, they take over once the RMS settles to 0.1 %.
  const bool handover = options.point_to_plane_iterations > 0;
  const double point_rms_tolerance =
      handover ? std::max(options.rms_tolerance, 1e-3) : options.rms_tolerance;
  const double point_parameter_tolerance =
      handover ? std::max(options.parameter_tolerance, 1e-3) : options.parameter_tolerance;
  for (int iteration = 0; iteration < options.max_iterations; ++iteration) {
    progress.ThrowIfCancelled();
    order.resize(subset.size());
    match(result.reference_from_cloud);
    result.iterations = iteration + 1;
    src.clear();
    dst.clear();
    // Without scale estimation the scale stays the initial one (a rigid fit of pre-scaled
    // points).
    const double fixed_scale = options.estimate_scale ? 1.0 : initial.scale;
    for (const size_t i : order) {
      src.push_back(fixed_scale * (cloud.points[subset[i]] - moments.centroid));
      dst.push_back(reference.points()[nearest[i]] - moments.centroid);
    }
    std::optional<Sim3d> local = EstimateSim3d(src, dst, options.estimate_scale);
    if (!local) break;  // Degenerate pairs: keep the last transform (not converged).
    local->scale *= fixed_scale;
    // x_ref - c = local * (x - c)  =>  x_ref = local * x + (c - s R c).
    Sim3d next = *local;
    next.translation += moments.centroid - local->scale * (local->rotation * moments.centroid);
    result.scale_at_bound = false;
    if (next.scale < options.min_scale || next.scale > options.max_scale) {
      ClampScale(options, moments.centroid, &next);
      result.scale_at_bound = true;
    }
    const double change =
        ParameterChange(next, result.reference_from_cloud, moments.centroid, extent);
    result.reference_from_cloud = next;
    progress.Advance();
    const double rms_change = std::abs(previous_rms - result.rms) / std::max(result.rms, 1e-300);
    previous_rms = result.rms;
    spdlog::debug("ICP point-to-point {}: RMS {:.6g}, scale {:.9g}, change {:.3g}", iteration,
                  result.rms, next.scale, change);
    if (change < point_parameter_tolerance || rms_change < point_rms_tolerance) {
      result.converged = true;
      break;
    }
  }
  // The point-to-point result, kept in case the refinement below ends worse.
  const Sim3d point_fit = result.reference_from_cloud;
  const bool point_converged = result.converged;
  order.resize(subset.size());
  match(point_fit);
  const double point_rms = result.rms;
  if (options.point_to_plane_iterations > 0) result.converged = false;  // Decided below.
  Sim3d two_back = result.reference_from_cloud;
  std::vector<double> residuals, magnitudes;
  // Normals of the reference points paired so far (the pairs change little from one
  // iteration to the next), keyed by point: memory grows with the pairs, not the reference.
  std::unordered_map<size_t, Eigen::Vector3d> reference_normals;
  std::vector<size_t> missing;
  std::vector<Eigen::Vector3d> computed;

  // Point-to-plane refinement (linearised, Gauss-Newton) with the same degrees of freedom:
  // point-to-point pairs between two samplings of a surface are biased by the spacing of
  // the points (a few millimetres of scale on a terrain); distances to the tangent planes
  // are not.
  for (int iteration = 0; iteration < options.point_to_plane_iterations; ++iteration) {
    progress.ThrowIfCancelled();
    order.resize(subset.size());
    match(result.reference_from_cloud);
    missing.clear();
    for (const size_t i : order) {
      const auto r = static_cast<size_t>(nearest[i]);
      if (reference_normals.emplace(r, Eigen::Vector3d::Zero()).second) missing.push_back(r);
    }
    computed.resize(missing.size());
    ThreadPool::Shared().ParallelFor(0, missing.size(), [&](size_t m) {
      computed[m] = NormalAt(reference, reference.points()[missing[m]], options.normal_neighbors);
    });
    for (size_t m = 0; m < missing.size(); ++m) reference_normals[missing[m]] = computed[m];
    const Eigen::Vector3d centre = result.reference_from_cloud * moments.centroid;
    constexpr int kMaxDof = 7;  // Rotation, translation, log scale.
    const int dof = options.estimate_scale ? 7 : 6;
    Eigen::Matrix<double, kMaxDof, kMaxDof> lhs = Eigen::Matrix<double, kMaxDof, kMaxDof>::Zero();
    Eigen::Matrix<double, kMaxDof, 1> rhs = Eigen::Matrix<double, kMaxDof, 1>::Zero();
    // Huber weights at twice the residuals' robust spread: pairs far off their tangent
    // plane (a real change, a point beyond the reference's edge) cannot drag the fit.
    residuals.assign(order.size(), std::numeric_limits<double>::quiet_NaN());
    magnitudes.clear();
    for (size_t k = 0; k < order.size(); ++k) {
      const Eigen::Vector3d& n = reference_normals.at(static_cast<size_t>(nearest[order[k]]));
      if (n.isZero()) continue;
      residuals[k] = (moved[order[k]] - reference.points()[nearest[order[k]]]).dot(n);
      magnitudes.push_back(std::abs(residuals[k]));
    }
    // Too few tangent planes to fix 6-7 parameters: stop, not converged.
    if (magnitudes.size() < std::max<size_t>(100, order.size() / 10)) break;
    std::nth_element(magnitudes.begin(), magnitudes.begin() + magnitudes.size() / 2,
                     magnitudes.end());
    // The moved cloud's extent, in the reference's units (`extent` is the cloud's own).
    const double moved_extent = result.reference_from_cloud.scale * std::max(extent, 1e-300);
    const double huber =
        std::max(2.0 * 1.4826 * magnitudes[magnitudes.size() / 2], 1e-12 * moved_extent);
    double full_scale_information = 0.0;  // What the scale's row would hold on a sphere.
    for (size_t k = 0; k < order.size(); ++k) {
      if (std::isnan(residuals[k])) continue;
      const Eigen::Vector3d& n = reference_normals.at(static_cast<size_t>(nearest[order[k]]));
      const Eigen::Vector3d p = moved[order[k]] - centre;
      Eigen::Matrix<double, kMaxDof, 1> jacobian;
      jacobian << p.cross(n), n, p.dot(n);
      const double weight = std::abs(residuals[k]) <= huber ? 1.0 : huber / std::abs(residuals[k]);
      lhs += weight * jacobian * jacobian.transpose();
      rhs -= weight * jacobian * residuals[k];
      full_scale_information += weight * p.squaredNorm();
    }
    // Tangent planes alone say little about the scale when the surface is a plane (the
    // scale's derivative p.n is then the residual itself: shrinking to the centre "fits")
    // or a few planes (a facade over the ground: a scale about their common line moves
    // neither). This step keeps the point-to-point scale when what the planes tell of it,
    // once rotation and translation are fitted, is under a quarter of its own row (the
    // rest is confounded with them: 0.11 on a building's facade and ground, where a free
    // scale walked 2.4 % off) or under 0.3 % of what a sphere about the centre would tell
    // (a floor: 0.0003; a street front 0.0016; hilly terrain 0.006 keeps it free).
    int step_dof = dof;
    if (dof == 7) {
      const Eigen::Matrix<double, 6, 1> coupling = lhs.block<6, 1>(0, 6);
      const double conditional =
          lhs(6, 6) - coupling.dot(lhs.topLeftCorner<6, 6>().ldlt().solve(coupling));
      const double own = conditional / std::max(lhs(6, 6), 1e-300);
      const double of_sphere = conditional / std::max(full_scale_information, 1e-300);
      if (!(own > 0.25 && of_sphere > 0.003)) step_dof = 6;
      spdlog::debug("ICP point-to-plane: scale information {:.4f} of its row, {:.4f} of a sphere's",
                    own, of_sphere);
    }
    // Directions the planes do not fix (along a single plane, down a corridor) get no step:
    // a small damping per block of parameters keeps the solve defined there.
    Eigen::Matrix<double, kMaxDof, kMaxDof> damped = lhs;
    const double rotation_mean = lhs.diagonal().head<3>().mean();
    const double translation_mean = lhs.diagonal().segment<3>(3).mean();
    for (int i = 0; i < step_dof; ++i) {
      const double mean = i < 3 ? rotation_mean : i < 6 ? translation_mean : lhs(6, 6);
      damped(i, i) += 1e-9 * mean + 1e-300;
    }
    Eigen::Matrix<double, kMaxDof, 1> delta = Eigen::Matrix<double, kMaxDof, 1>::Zero();
    delta.head(step_dof) =
        damped.topLeftCorner(step_dof, step_dof).ldlt().solve(rhs.head(step_dof));
    if (!delta.allFinite()) break;
    // A refinement takes small steps: at most 0.05 rad, 5 % in scale and 5 % of the extent.
    const double step_size = std::max({delta.head<3>().norm() / 0.05, std::abs(delta(6)) / 0.05,
                                       delta.segment<3>(3).norm() / (0.05 * moved_extent), 1.0});
    delta /= step_size;
    const double angle = delta.head<3>().norm();
    const Eigen::Quaterniond rotation =
        angle > 0.0 ? Eigen::Quaterniond(Eigen::AngleAxisd(angle, delta.head<3>() / angle))
                    : Eigen::Quaterniond::Identity();
    // Around the centre: x' = c + e^sigma R (x - c) + t.
    const double scale = std::exp(delta(6));
    const Sim3d step(scale, rotation, centre - scale * (rotation * centre) + delta.segment<3>(3));
    Sim3d next = step * result.reference_from_cloud;
    if (next.scale < options.min_scale || next.scale > options.max_scale) {
      ClampScale(options, moments.centroid, &next);
      result.scale_at_bound = true;
    }
    const double change =
        ParameterChange(next, result.reference_from_cloud, moments.centroid, extent);
    const Sim3d previous = result.reference_from_cloud;
    result.reference_from_cloud = next;
    result.iterations += 1;
    progress.Advance();
    spdlog::debug("ICP point-to-plane {}: RMS {:.6g}, scale {:.9g}, change {:.3g}, spread {:.3g}",
                  iteration, result.rms, next.scale, change, 0.5 * huber / moved_extent);
    // Converged, or alternating between two sets of pairs that fit equally well. On noisy
    // clouds the re-matched pairs keep creeping by steps far below their own spread, the
    // scale walking past the truth (a phone's dense cloud against a noisy copy: 1e-5 to
    // 3e-5 of the extent a step for 60 steps, called unconverged, with the residuals 4e-4
    // of the extent off their planes): a step that moves no point by a tenth of the
    // residuals' robust spread ends it too.
    const double noise_tolerance = 0.1 * (0.5 * huber) / moved_extent;
    const double tolerance = std::max(options.parameter_tolerance, noise_tolerance);
    const double cycle = ParameterChange(next, two_back, moments.centroid, extent);
    two_back = previous;
    if (change < tolerance || cycle < tolerance) {
      result.converged = true;
      break;
    }
  }
  order.resize(subset.size());
  match(result.reference_from_cloud);  // Report the final transform's RMS and overlap.
  // A refinement that ends with pairs much farther apart than the point-to-point fit left
  // them went astray (too few planes, a degenerate surface): the point-to-point fit stands.
  if (options.point_to_plane_iterations > 0 && !(result.rms <= 1.5 * point_rms)) {
    spdlog::debug("ICP point-to-plane ended at RMS {:.6g} against {:.6g}: undone", result.rms,
                  point_rms);
    result.reference_from_cloud = point_fit;
    // The point-to-point stage stopped at the hand-over's loose tolerance: not a converged
    // fit to report as verified.
    result.converged = point_converged && !handover;
    order.resize(subset.size());
    match(result.reference_from_cloud);
  }
  // Of the transform returned, not of a step on the way.
  result.scale_at_bound = result.reference_from_cloud.scale <= options.min_scale ||
                          result.reference_from_cloud.scale >= options.max_scale;
  progress.EndStage();
  return result;
}

double MedianPointSpacing(const SpatialIndex& index) {
  const std::vector<Eigen::Vector3d>& points = index.points();
  const size_t step = std::max<size_t>(1, points.size() / 2000);
  std::vector<double> distances;
  std::vector<int> indices;
  std::vector<float> squared;
  for (size_t i = 0; i < points.size(); i += step) {
    if (index.Nearest(points[i], 2, &indices, &squared) == 2) {
      distances.push_back(std::sqrt(static_cast<double>(squared[1])));
    }
  }
  if (distances.empty()) return 0.0;
  std::nth_element(distances.begin(), distances.begin() + distances.size() / 2, distances.end());
  return distances[distances.size() / 2];
}

double ShareWithin(const SpatialIndex& index, const std::vector<Eigen::Vector3d>& points,
                   double radius) {
  if (points.empty() || index.size() == 0) return 0.0;
  const size_t step = std::max<size_t>(1, points.size() / 5000);
  const double squared_radius = radius * radius;
  size_t sampled = 0, within = 0;
  std::vector<int> indices;
  std::vector<float> squared;
  for (size_t i = 0; i < points.size(); i += step) {
    ++sampled;
    if (index.Nearest(points[i], 1, &indices, &squared) == 1 &&
        static_cast<double>(squared[0]) <= squared_radius) {
      ++within;
    }
  }
  return static_cast<double>(within) / static_cast<double>(sampled);
}

double MedianDistanceTo(const SpatialIndex& index, const std::vector<Eigen::Vector3d>& points) {
  const size_t step = std::max<size_t>(1, points.size() / 5000);
  std::vector<double> distances;
  std::vector<int> indices;
  std::vector<float> squared;
  for (size_t i = 0; i < points.size(); i += step) {
    if (index.Nearest(points[i], 1, &indices, &squared) == 1) {
      distances.push_back(std::sqrt(static_cast<double>(squared[0])));
    }
  }
  if (distances.empty()) return std::numeric_limits<double>::infinity();
  std::nth_element(distances.begin(), distances.begin() + distances.size() / 2, distances.end());
  return distances[distances.size() / 2];
}

AlignmentVerdict VerifyAlignment(const SpatialIndex& reference, const PointCloud& moved,
                                 const AlignmentResult& result, bool from_pairs) {
  AlignmentVerdict verdict;
  if (!result.converged || result.scale_at_bound) {
    verdict.refusal = !result.converged ? "ICP did not converge" : "the scale hit a bound";
    return verdict;
  }
  if (moved.points.empty()) {
    verdict.refusal = "no point of the cloud is left to compare";
    return verdict;
  }
  const SpatialIndex moved_index(moved.points, GlobalShiftFor(moved));
  verdict.spacing = std::max(MedianPointSpacing(reference), MedianPointSpacing(moved_index));
  verdict.off_reference = MedianDistanceTo(reference, moved.points);
  Eigen::Vector3d low = moved.points.front(), high = moved.points.front();
  for (const Eigen::Vector3d& p : moved.points) {
    low = low.cwiseMin(p);
    high = high.cwiseMax(p);
  }
  verdict.allowed = std::max(3.0 * verdict.spacing, 0.01 * (high - low).norm());
  char text[256];
  if (!(verdict.off_reference <= verdict.allowed)) {
    std::snprintf(text, sizeof(text),
                  "the cloud lies off the reference: median distance %.6g, allowed %.6g",
                  verdict.off_reference, verdict.allowed);
    verdict.refusal = text;
    return verdict;
  }
  if (!from_pairs) {
    verdict.covered = ShareWithin(moved_index, reference.points(), verdict.allowed);
    if (verdict.covered < kMinCoveredShareWithoutPairs) {
      std::snprintf(text, sizeof(text),
                    "without point pairs the fit comes from the clouds' moments, which place a "
                    "cloud only in a reference of the same area, and the fitted cloud covers "
                    "%ld %% of the reference",
                    std::lround(100.0 * verdict.covered));
      verdict.refusal = text;
    }
  }
  return verdict;
}

Sim3d AlignByMoments(const SpatialIndex& reference, const PointCloud& cloud,
                     const IcpOptions& options) {
  options.Check();
  PZ_CHECK_GE(reference.size(), 3u);
  PZ_CHECK_GE(cloud.size(), 3u);
  const Moments ref =
      MomentsOf(reference.points(), Subsample(reference.size(), options.max_points));
  const Moments own = MomentsOf(cloud.points, Subsample(cloud.size(), options.max_points));
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> ref_axes(ref.covariance);
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> own_axes(own.covariance);
  double scale = 1.0;
  if (options.estimate_scale && own.covariance.trace() > 0.0) {
    scale = std::sqrt(ref.covariance.trace() / own.covariance.trace());
    scale = std::clamp(scale, options.min_scale, options.max_scale);
  }
  // The principal axes fix the frame up to their signs and, for a cloud whose two largest
  // extents are alike (a square terrain patch), up to a turn about the smallest axis: try
  // 12 turns about it, each with the smallest axis up and down. Each candidate gets a very
  // short ICP on few points (queries far from the surface are the expensive ones), the
  // three best a longer one.
  Eigen::Matrix3d own_basis = own_axes.eigenvectors();  // Columns: smallest axis first.
  Eigen::Matrix3d ref_basis = ref_axes.eigenvectors();
  if (own_basis.determinant() < 0) own_basis.col(2) *= -1.0;
  if (ref_basis.determinant() < 0) ref_basis.col(2) *= -1.0;
  IcpOptions screen = options;
  screen.max_iterations = 6;
  screen.point_to_plane_iterations = 0;
  screen.max_points = std::min<size_t>(options.max_points, 500);
  std::vector<AlignmentResult> trials;
  constexpr int kTurns = 12;
  for (const double flip : {0.0, M_PI}) {
    for (int turn = 0; turn < kTurns; ++turn) {
      const Eigen::Matrix3d in_axes =
          (Eigen::AngleAxisd(2.0 * M_PI * turn / kTurns, Eigen::Vector3d::UnitX()) *
           Eigen::AngleAxisd(flip, Eigen::Vector3d::UnitZ()))
              .toRotationMatrix();
      const Eigen::Quaterniond q(Eigen::Matrix3d(ref_basis * in_axes * own_basis.transpose()));
      const Sim3d candidate(scale, q.normalized(), ref.centroid - scale * (q * own.centroid));
      trials.push_back(AlignIcp(reference, cloud, candidate, screen));
    }
  }
  constexpr size_t kRefined = 3;
  std::partial_sort(
      trials.begin(), trials.begin() + kRefined, trials.end(),
      [](const AlignmentResult& a, const AlignmentResult& b) { return a.rms < b.rms; });
  IcpOptions refine = screen;
  refine.max_iterations = 15;
  refine.max_points = std::min<size_t>(options.max_points, 2000);
  Sim3d best;
  double best_rms = std::numeric_limits<double>::infinity();
  for (size_t t = 0; t < kRefined; ++t) {
    const AlignmentResult trial =
        AlignIcp(reference, cloud, trials[t].reference_from_cloud, refine);
    if (trial.rms < best_rms) {
      best_rms = trial.rms;
      best = trial.reference_from_cloud;
    }
  }
  return best;
}

void ReadPointPairs(const std::filesystem::path& path, std::vector<Eigen::Vector3d>* cloud_points,
                    std::vector<Eigen::Vector3d>* reference_points) {
  const std::string text = ReadFileToString(path);
  std::istringstream lines(text);
  std::string line;
  cloud_points->clear();
  reference_points->clear();
  for (size_t number = 1; std::getline(lines, line); ++number) {
    if (number == 1 && line.starts_with("\xEF\xBB\xBF")) line.erase(0, 3);  // A UTF-8 mark.
    const size_t first = line.find_first_not_of(" \t\r");
    if (first == std::string::npos || line[first] == '#') continue;
    std::replace_if(
        line.begin(), line.end(), [](char c) { return c == ',' || c == ';' || c == '\t'; }, ' ');
    std::istringstream fields(line);
    std::vector<double> values;
    std::string token;
    bool numeric = true;
    while (fields >> token) {
      char* end = nullptr;
      const double value = std::strtod(token.c_str(), &end);
      numeric = numeric && end != token.c_str() && *end == '\0' && std::isfinite(value);
      values.push_back(value);
    }
    if (values.empty()) continue;
    if (!numeric && cloud_points->empty()) continue;  // A header line before the pairs.
    if (!numeric || values.size() != 6) {
      throw IoError(path,
                    "line " + std::to_string(number) +
                        ": expected six numbers 'x y z X Y Z' (cloud point, reference point)");
    }
    cloud_points->emplace_back(values[0], values[1], values[2]);
    reference_points->emplace_back(values[3], values[4], values[5]);
  }
  if (cloud_points->size() < 3) {
    throw IoError(path,
                  "needs at least 3 point pairs, found " + std::to_string(cloud_points->size()));
  }
}

std::string FormatMatrix(const Eigen::Matrix4d& matrix) {
  std::string text;
  char number[64];
  for (int r = 0; r < 4; ++r) {
    for (int c = 0; c < 4; ++c) {
      std::snprintf(number, sizeof(number), "%.12f", matrix(r, c) + 0.0);  // + 0.0: no -0.
      text += number;
      text += c < 3 ? " " : "\n";
    }
  }
  return text;
}

void TransformCloud(const Sim3d& transform, PointCloud* cloud) {
  for (Eigen::Vector3d& p : cloud->points) p = transform * p;
  const Eigen::Matrix3f rotation = transform.rotation.toRotationMatrix().cast<float>();
  for (Eigen::Vector3f& n : cloud->normals) n = rotation * n;
}

}  // namespace piazza
