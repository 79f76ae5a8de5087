#pragma once
// SIFT features (Lowe, "Distinctive image features from scale-invariant keypoints", IJCV
// 2004) through OpenCV, with RootSIFT descriptors (Arandjelovic & Zisserman, "Three things
// everyone should know to improve object retrieval", CVPR 2012) and keypoints in COLMAP's
// pixel convention.

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include <cstddef>
#include <vector>

namespace piazza {

struct FeatureOptions {
  // Longer image side, pixels; larger images are downscaled first (INTER_AREA).
  int max_image_size = 1600;
  // Keypoints kept, the strongest by detector response.
  int max_num_features = 3000;
  // cv::SIFT contrastThreshold, dimensionless (lower = more, weaker features).
  double contrast_threshold = 0.02;
  // RootSIFT: L1-normalise, then element-wise square root (unit L2 norm follows).
  bool root_sift = true;
  bool Check() const;
};

struct FeatureSet {
  size_t width = 0;   // Width of the original image, pixels.
  size_t height = 0;  // Height of the original image, pixels.
  // Keypoint positions in the original image in COLMAP's convention (the centre of the
  // top-left pixel is (0.5, 0.5)), pixels. Ordered by decreasing detector response.
  std::vector<Eigen::Vector2d> keypoints;
  std::vector<float> scales;  // Keypoint diameter (cv::KeyPoint::size), original pixels.
  // CV_32F, one row of 128 per keypoint, unit L2 norm (RootSIFT when asked).
  cv::Mat descriptors;
  size_t size() const { return keypoints.size(); }
};

// Detects and describes SIFT features in `image` (8-bit grey or BGR; CV_8UC4 is read as
// BGRA). Deterministic: the same image and options give the same features in the same
// order. A keypoint whose SIFT descriptor is all zero (none in practice) is dropped. Throws
// CheckError for an empty or non-8-bit image, or invalid options.
FeatureSet ExtractSiftFeatures(const cv::Mat& image, const FeatureOptions& options = {});

}  // namespace piazza
