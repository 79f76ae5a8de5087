#pragma once
// Descriptor matching: brute-force nearest neighbours with Lowe's ratio test (Lowe, IJCV
// 2004), an absolute distance bound and an optional mutual (cross) check. Float descriptors
// (SIFT) by L2 distance, binary ones (ORB) by Hamming distance.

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

// Kernels for the dot products of float descriptors. kAuto takes the fastest the CPU has;
// tests and benchmarks pin one to compare them (Check() fails for one the CPU lacks).
enum class MatchKernel {
  kAuto,
  kPortable,  // OpenCV's GEMM.
  kAvx2,      // AVX2 + FMA, 3 x 4 blocks of dot products.
  kAvx512,    // AVX-512F, 12 x 32 blocks against packed columns (a GEMM micro-kernel).
  // Intel AMX tiles: each descriptor split into two bfloat16 parts (16 significant bits in
  // all), three tile products per pair of blocks, summed in float.
  kAmx,
};
bool MatchKernelAvailable(MatchKernel kernel);

struct MatchOptions {
  // Lowe's ratio test: best / second-best L2 distance must be below this (0, 1].
  double max_ratio = 0.8;
  // Largest accepted L2 descriptor distance (descriptors of unit norm: in [0, 2]).
  double max_distance = 0.7;
  // Binary descriptors: the ratio test's bound (their distances are coarser and closer
  // together than SIFT's; ORB-SLAM uses 0.9 as well), and the largest accepted Hamming
  // distance, bits (of 256 for ORB).
  double max_ratio_hamming = 0.9;
  int max_hamming_distance = 64;
  // Keep only mutual nearest neighbours, each passing both tests in its own direction.
  bool cross_check = true;
  MatchKernel kernel = MatchKernel::kAuto;
  bool Check() const;
};

// Matches the rows of `descriptors1` to the rows of `descriptors2` (both CV_32F or both
// CV_8U, same number of columns) by brute force. CV_32F: one GEMM gives every L2 distance,
// scanned for the two nearest neighbours in both directions. CV_8U (a multiple of 8 bytes
// per row): XOR and population count give every Hamming distance, scanned the same way;
// the ratio test compares Hamming distances. A row of the other set with a single row
// passes the ratio test.
// Deterministic. Returns matches sorted by idx1, each idx1 at most once (and each idx2 at
// most once when cross-checking); empty if either set is empty. Throws CheckError for
// invalid options or descriptor types.
std::vector<FeatureMatch> MatchFeatures(const cv::Mat& descriptors1, const cv::Mat& descriptors2,
                                        const MatchOptions& options = {});

}  // namespace piazza
