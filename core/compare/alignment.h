#pragma once
// Alignment of a cloud to a reference survey: a coarse similarity from point pairs (picked
// or given) or from the clouds' moments, then ICP with scale (Umeyama per iteration,
// trimmed to an overlap ratio, scale bounds), then an optional rigid point-to-plane
// refinement. Everything is reported (RMS, overlap, scale, the 4x4 matrix) so a surveyor
// can judge the fit; a fit that cannot be verified (too few pairs, scale at a bound, no
// convergence) says so in the result instead of passing as good.

#include <Eigen/Core>

#include <filesystem>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "core/compare/spatial_index.h"
#include "core/geometry/rigid3.h"
#include "core/scene/point_cloud.h"
#include "core/util/progress.h"

namespace piazza {

struct IcpOptions {
  bool estimate_scale = true;
  // Fraction of the (subsampled) aligned cloud's points that overlap the reference: each
  // iteration keeps that share of the closest pairs (trimmed ICP). 1 keeps all.
  double overlap = 1.0;
  double min_scale = 1e-3;  // Bounds on the scale; a fit that reaches one is flagged.
  double max_scale = 1e3;
  int max_iterations = 100;
  // Stop when the RMS changes by less than this fraction, or the transform moves a point
  // at the cloud's extent by less than this fraction of the extent.
  double rms_tolerance = 1e-7;
  // 1e-5: 0.4 mm at a 40 m extent. Point-to-plane pairs re-matched each iteration creep
  // towards the fit linearly on noisy clouds (1e-5 a step after 30 steps on a phone's dense
  // cloud); a tighter bound would call such a fit unconverged. The point-to-plane stage also
  // stops at a step under a tenth of its residuals' robust spread (noisy clouds creep on).
  double parameter_tolerance = 1e-5;
  size_t max_points = 100000;  // Of the aligned cloud used per iteration (evenly spread).
  // After the point-to-point ICP: point-to-plane iterations (with the scale too when
  // `estimate_scale`) against the reference's normals, estimated from `normal_neighbors`
  // points. They remove the bias of point-to-point pairs between two samplings of one
  // surface. 0 skips.
  // 60: on a phone's dense cloud the pairs re-matched each step creep towards the fit (a
  // step 0.93 of the one before), reaching the tolerance after 30-40 steps.
  int point_to_plane_iterations = 60;
  int normal_neighbors = 12;

  void Check() const;  // Throws CheckError for values out of range.
};

struct AlignmentResult {
  Sim3d reference_from_cloud;  // x_ref = s R x_cloud + t.
  double rms = 0.0;            // Of the kept pairs, in reference units.
  double overlap = 0.0;        // Share of the used points within the kept pairs' distance.
  size_t pairs = 0;            // Kept pairs in the last iteration.
  int iterations = 0;
  bool converged = false;
  bool scale_at_bound = false;
  std::string Summary() const;  // RMS, scale, rotation angle, iterations, convergence.
};

// From >= 3 corresponding points (cloud -> reference); nullopt when degenerate.
std::optional<Sim3d> AlignFromPairs(std::span<const Eigen::Vector3d> cloud_points,
                                    std::span<const Eigen::Vector3d> reference_points,
                                    bool estimate_scale);

// Coarse alignment without pairs: centroids, principal axes and extents (scale from the
// ratio of the extents when `estimate_scale`). The axes' sign ambiguity is resolved by
// trying the four proper rotations with a short ICP each and keeping the best.
Sim3d AlignByMoments(const SpatialIndex& reference, const PointCloud& cloud,
                     const IcpOptions& options);

// Median distance to the nearest other point, over an even sample of up to 2000 points.
double MedianPointSpacing(const SpatialIndex& index);
// The share of an even sample of up to 5000 of `points` with a point of `index` within
// `radius` (how much of a cloud another one covers).
double ShareWithin(const SpatialIndex& index, const std::vector<Eigen::Vector3d>& points,
                   double radius);
// Moments place a cloud only in a reference of the same area. A cloud of a part of a larger
// reference (one building of a site's survey) fits onto it almost anywhere after ICP, at a
// wrong scale too (ICP with scale shrinks it onto the surface), and lies on it as closely as
// the right fit: measured, a job's dense cloud fitted at scale 1.22 and 128 deg where pairs
// give 1.72 and 117 deg, with the same RMS (it covered 9 % of the survey), and a corner of
// a room fitted into the whole at scale 3.0 for 2.5, covering 46 %. Without pairs, the
// fitted cloud must cover at least this share of the reference (a cloud of the same area
// covers nearly all of it), or the fit is refused.
inline constexpr double kMinCoveredShareWithoutPairs = 0.75;

// Median distance from an even sample of up to 5000 of `points` to the nearest point of
// `index` (infinity when none has one).
double MedianDistanceTo(const SpatialIndex& index, const std::vector<Eigen::Vector3d>& points);

// Whether a fit can be trusted, judged on the moved cloud: ICP converged inside its scale
// bounds; the moved cloud lies on the reference (the median distance of its points to it
// within `allowed`: three point spacings of the sparser cloud, or 1 % of the moved cloud's
// diagonal, whichever is larger; a cloud fitted into the wrong place lies off it); and,
// for a fit from moments (no point pairs), it covers kMinCoveredShareWithoutPairs of the
// reference within `allowed`. `refusal` says which failed, with the figures; empty when
// verified.
struct AlignmentVerdict {
  std::string refusal;
  double spacing = 0.0;        // The larger of the two clouds' median point spacings.
  double off_reference = 0.0;  // Median distance of the moved cloud to the reference.
  double allowed = 0.0;
  double covered = 1.0;  // Share of the reference the moved cloud covers (without pairs).
  bool verified() const { return refusal.empty(); }
};
AlignmentVerdict VerifyAlignment(const SpatialIndex& reference, const PointCloud& moved,
                                 const AlignmentResult& result, bool from_pairs);

// ICP from `initial`. Progress is one step per iteration; cancellable.
AlignmentResult AlignIcp(const SpatialIndex& reference, const PointCloud& cloud,
                         const Sim3d& initial, const IcpOptions& options,
                         const Progress& progress = Progress());

// Reads point pairs from a CSV/text file: one pair per line "x y z X Y Z" (cloud point,
// then reference point; commas, spaces or semicolons; a header line is skipped).
// Throws IoError naming the line.
void ReadPointPairs(const std::filesystem::path& path, std::vector<Eigen::Vector3d>* cloud_points,
                    std::vector<Eigen::Vector3d>* reference_points);

// CloudCompare's transformation text: the 4x4 matrix, four rows of four numbers.
std::string FormatMatrix(const Eigen::Matrix4d& matrix);

// Applies `transform` to points and normals (in place).
void TransformCloud(const Sim3d& transform, PointCloud* cloud);

}  // namespace piazza
