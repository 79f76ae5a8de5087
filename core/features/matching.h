#pragma once
// Descriptor matching: brute-force nearest neighbours with Lowe's ratio test (Lowe, IJCV
// 2004), an absolute distance bound and an optional mutual (cross) check.

#include <opencv2/core.hpp>

#include <vector>

#include "core/scene/types.h"

namespace piazza {

// A putative correspondence: keypoint idx1 of the first image, idx2 of the second.
struct FeatureMatch {
  point2D_t idx1 = 0;
  point2D_t idx2 = 0;
  bool operator==(const FeatureMatch&) const = default;
};

struct MatchOptions {
  // Lowe's ratio test: best / second-best L2 distance must be below this (0, 1].
  double max_ratio = 0.8;
  // Largest accepted L2 descriptor distance (descriptors of unit norm: in [0, 2]).
  double max_distance = 0.7;
  // Keep only mutual nearest neighbours, each passing both tests in its own direction.
  bool cross_check = true;
  bool Check() const;
};

// Matches the rows of `descriptors1` to the rows of `descriptors2` (CV_32F, same number of
// columns) by brute force: one GEMM gives every L2 distance, scanned for the two nearest
// neighbours in both directions. A row of the other set with a single row passes the ratio test.
// Deterministic. Returns matches sorted by idx1, each idx1 at most once (and each idx2 at
// most once when cross-checking); empty if either set is empty. Throws CheckError for
// invalid options or descriptor types.
std::vector<FeatureMatch> MatchFeatures(const cv::Mat& descriptors1, const cv::Mat& descriptors2,
                                        const MatchOptions& options = {});

}  // namespace piazza
