#pragma once
// Local features through OpenCV, keypoints in COLMAP's pixel convention:
// - SIFT (Lowe, "Distinctive image features from scale-invariant keypoints", IJCV 2004) with
//   RootSIFT descriptors (Arandjelovic & Zisserman, "Three things everyone should know to
//   improve object retrieval", CVPR 2012): 128 floats per keypoint.
// - ORB (Rublee, Rabaud, Konolige & Bradski, "ORB: an efficient alternative to SIFT or
//   SURF", ICCV 2011): FAST corners on an image pyramid with rotated BRIEF, 256 bits per
//   keypoint, several times faster to extract and to match; kept spread over the image by
//   a grid (as ORB-SLAM does), since plain ORB bunches its corners on the strongest texture.

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include <cstddef>
#include <optional>
#include <string>
#include <vector>

namespace piazza {

enum class FeatureType {
  kSift,  // Float descriptors (CV_32F, 128 columns), matched by L2 distance.
  kOrb,   // Binary descriptors (CV_8U, 32 columns), matched by Hamming distance.
};

// "sift" / "orb" (as on the command line); nullopt for anything else.
std::optional<FeatureType> FeatureTypeFromName(const std::string& name);
std::string FeatureTypeName(FeatureType type);

struct FeatureOptions {
  FeatureType type = FeatureType::kSift;
  // Longer image side, pixels; larger images are downscaled first (INTER_AREA).
  int max_image_size = 1600;
  // Keypoints kept, the strongest by detector response: `max_num_features` for video frames
  // and small photos, `max_num_features_photo` for images of `photo_min_pixels` or more
  // (6-12 MP photos lose views with the video budget: e.g. south_building 14 of 20 at 3000,
  // 20 of 20 at 8192, COLMAP's default).
  int max_num_features = 3000;
  int max_num_features_photo = 8192;
  int photo_min_pixels = 4000000;
  // The budget for an image of width x height (original size).
  int FeatureBudget(int width, int height) const;
  // cv::SIFT contrastThreshold, dimensionless (lower = more, weaker features).
  double contrast_threshold = 0.02;
  // RootSIFT: L1-normalise, then element-wise square root (unit L2 norm follows).
  bool root_sift = true;
  // ORB: FAST threshold (grey levels; OpenCV's and ORB-SLAM's 20) and the grid (cells along
  // the longer side) over which the kept corners are spread.
  int orb_fast_threshold = 20;
  int orb_grid_cells = 8;
  bool Check() const;
};

struct FeatureSet {
  size_t width = 0;   // Width of the original image, pixels.
  size_t height = 0;  // Height of the original image, pixels.
  // Keypoint positions in the original image in COLMAP's convention (the centre of the
  // top-left pixel is (0.5, 0.5)), pixels. Ordered by decreasing detector response.
  std::vector<Eigen::Vector2d> keypoints;
  std::vector<float> scales;  // Keypoint diameter (cv::KeyPoint::size), original pixels.
  // One row per keypoint. SIFT: CV_32F, 128 columns, unit L2 norm (RootSIFT when asked).
  // ORB: CV_8U, 32 columns (256 bits).
  cv::Mat descriptors;
  size_t size() const { return keypoints.size(); }
};

// Detects and describes SIFT features in `image` (8-bit grey or BGR; CV_8UC4 is read as
// BGRA). Deterministic: the same image and options give the same features in the same
// order. A keypoint whose SIFT descriptor is all zero (none in practice) is dropped. Throws
// CheckError for an empty or non-8-bit image, or invalid options.
FeatureSet ExtractSiftFeatures(const cv::Mat& image, const FeatureOptions& options = {});

// Detects and describes ORB features in `image` (as above): the strongest corners by Harris
// score, taken round-robin from the cells of a grid so every textured part of the image
// keeps some. Deterministic. Throws CheckError as above.
FeatureSet ExtractOrbFeatures(const cv::Mat& image, const FeatureOptions& options = {});

// The extractor of options.type.
FeatureSet ExtractFeatures(const cv::Mat& image, const FeatureOptions& options = {});

}  // namespace piazza
