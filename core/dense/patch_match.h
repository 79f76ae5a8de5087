#pragma once
// PatchMatch multi-view stereo on the CPU, in the style of ACMH/ACMM (Xu & Tao 2019): a
// depth and a normal per pixel of the reference view, scored by a bilateral-weighted NCC
// over a sparse window against each source view through the plane's homography; red-black
// checkerboard propagation from the best neighbour of eight regions; per-pixel view
// selection from the cost matrix of those candidates; random perturbation and refinement;
// coarse-to-fine over an image pyramid; an optional geometric-consistency pass that adds
// the forward-backward reprojection error through the source views' depth maps.
//
// Pixel coordinates here are OpenCV's (centre of the first pixel at 0, 0); the calibration
// matrices of StereoView follow that convention.

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include <vector>

#include "core/util/progress.h"

namespace piazza::dense {

struct PatchMatchOptions {
  int window_radius = 5;        // The window spans 2 * radius + 1 pixels ...
  int window_step = 2;          // ... of which every step-th is sampled (ACMH's sparse window).
  float sigma_spatial = 5.0f;   // Bilateral weight: exp(-r / (2 s^2) - |dI| / (2 c^2)).
  float sigma_color = 3.0f;     // Grey levels (0..255).
  int num_iterations = 3;       // Red-black sweeps at the coarsest level.
  int num_fine_iterations = 1;  // Sweeps at each finer level (started from the coarser map).
  int num_geometric_iterations = 1;  // Sweeps of the geometric pass.
  int coarse_max_size = 400;         // The pyramid adds levels until the coarsest fits this.
  // ACMH's view selection: a source view counts for a pixel when more than `min_good` of
  // the candidate hypotheses score below `good_cost` on it and fewer than `max_bad` above
  // `bad_cost`; its weight is exp(-cost^2 / (2 weight_sigma^2)) averaged over the good ones.
  float good_cost = 0.8f;
  float bad_cost = 1.2f;
  int min_good = 2;
  int max_bad = 3;
  float weight_sigma = 0.3f;
  float perturbation = 0.05f;  // Relative depth / normal perturbation of the first sweep.
  // Geometric consistency (ACMM): cost += geom_weight * min(forward-backward error, max).
  float geom_weight = 0.2f;
  float geom_max_error = 3.0f;  // Pixels.
  int threads = 0;              // <= 0: the machine's cores.
  bool Check() const {
    return window_radius >= 1 && window_step >= 1 && window_step <= window_radius &&
           sigma_spatial > 0 && sigma_color > 0 && num_iterations >= 1 &&
           num_fine_iterations >= 0 && num_geometric_iterations >= 1 && coarse_max_size >= 32 &&
           good_cost < bad_cost && min_good >= 0 && max_bad >= 1 && weight_sigma > 0 &&
           perturbation > 0 && geom_weight >= 0 && geom_max_error > 0;
  }
};

// One undistorted view at the working resolution.
struct StereoView {
  cv::Mat gray;                                               // CV_32FC1, grey levels 0..255.
  Eigen::Matrix3f calibration = Eigen::Matrix3f::Identity();  // OpenCV pixel convention.
  Eigen::Matrix3f rotation = Eigen::Matrix3f::Identity();     // cam_from_world.
  Eigen::Vector3f translation = Eigen::Vector3f::Zero();
  cv::Mat depth;  // CV_32FC1 or empty: this view's depth map, for geometric consistency.
};

// The result for a reference view: z-depth (0 where none), unit normal in the reference
// camera frame (facing the camera), and the aggregated matching cost (1 - weighted NCC,
// 0..2, plus the geometric term in a geometric pass).
struct DepthNormalMap {
  cv::Mat depth;   // CV_32FC1
  cv::Mat normal;  // CV_32FC3
  cv::Mat cost;    // CV_32FC1
};

// Photometric PatchMatch from random hypotheses, coarse to fine. `sources` must not be
// empty; depths are searched in [depth_min, depth_max]. Cancellation is checked between
// sweeps.
DepthNormalMap EstimateDepthMap(const StereoView& reference, const std::vector<StereoView>& sources,
                                float depth_min, float depth_max, const PatchMatchOptions& options,
                                const Progress& progress = {});

// The geometric pass: `initial` (this view's photometric map) refined for
// `num_geometric_iterations` sweeps with the geometric term; every source needs its depth
// map.
DepthNormalMap RefineGeometric(const StereoView& reference, const std::vector<StereoView>& sources,
                               const DepthNormalMap& initial, float depth_min, float depth_max,
                               const PatchMatchOptions& options, const Progress& progress = {});

// The depth of `depth` (CV_32FC1, 0 = none) at the continuous pixel (u, v): bilinear
// between the four neighbours when all have a depth within 5 % of each other (one surface),
// else the nearest pixel's; 0 outside the map or where there is none.
float SampleDepth(const cv::Mat& depth, float u, float v);

struct DepthFilterOptions {
  float max_cost = 0.5f;             // Photometric part of the aggregated cost, at most.
  int min_consistent_views = 2;      // Sources whose depth maps agree with the pixel.
  float max_reprojection_px = 1.0f;  // Forward-backward error of an agreeing source.
  float max_relative_depth = 0.01f;  // Relative depth difference of an agreeing source.
  bool Check() const {
    return max_cost > 0 && min_consistent_views >= 0 && max_reprojection_px > 0 &&
           max_relative_depth > 0;
  }
};

// Sets depth and normal to 0 where the cost is too high or fewer than
// `min_consistent_views` sources (each with its depth map) agree. Returns the pixels kept.
size_t FilterDepthMap(DepthNormalMap* map, const StereoView& reference,
                      const std::vector<StereoView>& sources, const DepthFilterOptions& options);

}  // namespace piazza::dense
