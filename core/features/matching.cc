#include "core/features/matching.h"

#include <opencv2/core.hpp>

#include <algorithm>
#include <cmath>
#include <limits>

#include "core/util/check.h"

namespace piazza {
namespace {

constexpr int kNoMatch = -1;

struct NearestTwo {
  int best = kNoMatch;
  float best_squared = std::numeric_limits<float>::max();  // Squared L2 distances.
  float second_squared = std::numeric_limits<float>::max();

  void Offer(int index, float squared) {
    if (squared >= second_squared) return;  // The common case: neither of the two nearest.
    if (squared < best_squared) {
      second_squared = best_squared;
      best_squared = squared;
      best = index;
    } else if (squared < second_squared) {
      second_squared = squared;
    }
  }
  // Lowe's ratio test and the absolute distance test on L2 distances.
  int Accepted(const MatchOptions& options, bool has_second) const {
    if (best == kNoMatch) return kNoMatch;
    const double best_distance = std::sqrt(std::max(0.0f, best_squared));
    if (best_distance > options.max_distance) return kNoMatch;
    if (has_second &&
        best_distance >= options.max_ratio * std::sqrt(std::max(0.0f, second_squared))) {
      return kNoMatch;
    }
    return best;
  }
};

std::vector<float> SquaredNorms(const cv::Mat& descriptors) {
  std::vector<float> norms(descriptors.rows);
  for (int i = 0; i < descriptors.rows; ++i) {
    norms[i] = static_cast<float>(descriptors.row(i).dot(descriptors.row(i)));
  }
  return norms;
}

// Nearest neighbours in both directions by brute force on |a - b|^2 = |a|^2 + |b|^2 - 2 a.b:
// dot products come from a GEMM over blocks of rows of the first set (a small reused
// buffer, so no large matrix is allocated per pair); each block is scanned once for the
// rows' two nearest and once to update the columns' two nearest.
void NearestNeighboursBothWays(const cv::Mat& descriptors1, const cv::Mat& descriptors2,
                               const MatchOptions& options, std::vector<int>* forward,
                               std::vector<int>* backward) {
  constexpr int kBlockRows = 256;
  const std::vector<float> norms1 = SquaredNorms(descriptors1);
  const std::vector<float> norms2 = SquaredNorms(descriptors2);
  std::vector<NearestTwo> columns(descriptors2.rows);
  std::vector<float> squared(descriptors2.rows);
  forward->assign(descriptors1.rows, kNoMatch);
  thread_local cv::Mat dots;
  for (int start = 0; start < descriptors1.rows; start += kBlockRows) {
    const int stop = std::min(descriptors1.rows, start + kBlockRows);
    cv::gemm(descriptors1.rowRange(start, stop), descriptors2, 1.0, cv::noArray(), 0.0, dots,
             cv::GEMM_2_T);
    for (int i = start; i < stop; ++i) {
      const float* row = dots.ptr<float>(i - start);
      for (int j = 0; j < descriptors2.rows; ++j)
        squared[j] = norms1[i] + norms2[j] - 2.0f * row[j];
      NearestTwo best;
      for (int j = 0; j < descriptors2.rows; ++j) {
        best.Offer(j, squared[j]);
        columns[j].Offer(i, squared[j]);
      }
      (*forward)[i] = best.Accepted(options, descriptors2.rows > 1);
    }
  }
  backward->assign(descriptors2.rows, kNoMatch);
  for (int j = 0; j < descriptors2.rows; ++j) {
    (*backward)[j] = columns[j].Accepted(options, descriptors1.rows > 1);
  }
}

}  // namespace

bool MatchOptions::Check() const { return max_ratio > 0 && max_ratio <= 1 && max_distance > 0; }

std::vector<FeatureMatch> MatchFeatures(const cv::Mat& descriptors1, const cv::Mat& descriptors2,
                                        const MatchOptions& options) {
  PZ_CHECK(options.Check()) << "invalid match options";
  if (descriptors1.empty() || descriptors2.empty()) return {};
  PZ_CHECK_EQ(descriptors1.type(), CV_32F) << "descriptors must be CV_32F";
  PZ_CHECK_EQ(descriptors2.type(), CV_32F) << "descriptors must be CV_32F";
  PZ_CHECK_EQ(descriptors1.cols, descriptors2.cols) << "descriptor lengths differ";
  PZ_CHECK_LE(static_cast<size_t>(std::max(descriptors1.rows, descriptors2.rows)),
              static_cast<size_t>(std::numeric_limits<point2D_t>::max()));

  std::vector<int> forward, backward;
  NearestNeighboursBothWays(descriptors1, descriptors2, options, &forward, &backward);

  std::vector<FeatureMatch> matches;
  for (size_t i = 0; i < forward.size(); ++i) {
    const int j = forward[i];
    if (j == kNoMatch) continue;
    if (options.cross_check && backward[j] != static_cast<int>(i)) continue;
    matches.push_back({static_cast<point2D_t>(i), static_cast<point2D_t>(j)});
  }
  return matches;
}

}  // namespace piazza
