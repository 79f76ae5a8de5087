#include "core/features/extraction.h"

#include <opencv2/features2d.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>
#include <numeric>
#include <tuple>

#include "core/util/check.h"

namespace piazza {
namespace {

constexpr int kDescriptorSize = 128;

// Strongest first; ties broken by position, size and angle so the order does not depend on
// the order OpenCV's threads produced the keypoints in.
bool StrongerKeypoint(const cv::KeyPoint& a, const cv::KeyPoint& b) {
  return std::make_tuple(-a.response, a.pt.y, a.pt.x, -a.size, a.angle, a.octave) <
         std::make_tuple(-b.response, b.pt.y, b.pt.x, -b.size, b.angle, b.octave);
}

cv::Mat ToGrey(const cv::Mat& image) {
  PZ_CHECK(!image.empty()) << "feature extraction: empty image";
  PZ_CHECK_EQ(image.depth(), CV_8U) << "feature extraction: the image must be 8-bit";
  cv::Mat grey;
  switch (image.channels()) {
    case 1:
      grey = image;
      break;
    case 3:
      cv::cvtColor(image, grey, cv::COLOR_BGR2GRAY);
      break;
    case 4:
      cv::cvtColor(image, grey, cv::COLOR_BGRA2GRAY);
      break;
    default:
      PZ_CHECK(false) << "feature extraction: unsupported channel count " << image.channels();
  }
  return grey;
}

// The grey image downscaled so its longer side is at most max_image_size. Area resampling
// maps the image edges onto each other, so COLMAP pixel coordinates scale by the size ratio
// (scale_x, scale_y: original pixels per detection pixel).
struct DetectionImage {
  cv::Mat grey;    // Full resolution.
  cv::Mat detect;  // Downscaled (or the same).
  double scale_x = 1.0;
  double scale_y = 1.0;

  // A set for the original image's size, with room for `count` keypoints.
  FeatureSet EmptySet(size_t count) const {
    FeatureSet features;
    features.width = static_cast<size_t>(grey.cols);
    features.height = static_cast<size_t>(grey.rows);
    features.keypoints.reserve(count);
    features.scales.reserve(count);
    return features;
  }
  // Appends a keypoint of the detection image in original pixels (COLMAP convention).
  void Append(const cv::KeyPoint& key, FeatureSet* features) const {
    features->keypoints.emplace_back((key.pt.x + 0.5) * scale_x, (key.pt.y + 0.5) * scale_y);
    features->scales.push_back(static_cast<float>(key.size * (0.5 * (scale_x + scale_y))));
  }
};

DetectionImage PrepareDetection(const cv::Mat& image, const FeatureOptions& options) {
  PZ_CHECK(options.Check()) << "invalid feature options";
  DetectionImage out;
  out.grey = ToGrey(image);
  out.detect = out.grey;
  const int longer = std::max(out.grey.cols, out.grey.rows);
  if (longer > options.max_image_size) {
    const double factor = static_cast<double>(options.max_image_size) / longer;
    const int width = std::max(1, static_cast<int>(std::lround(out.grey.cols * factor)));
    const int height = std::max(1, static_cast<int>(std::lround(out.grey.rows * factor)));
    cv::resize(out.grey, out.detect, cv::Size(width, height), 0, 0, cv::INTER_AREA);
    out.scale_x = static_cast<double>(out.grey.cols) / width;
    out.scale_y = static_cast<double>(out.grey.rows) / height;
  }
  return out;
}

}  // namespace

std::optional<FeatureType> FeatureTypeFromName(const std::string& name) {
  if (name == "sift") return FeatureType::kSift;
  if (name == "orb") return FeatureType::kOrb;
  return std::nullopt;
}

std::string FeatureTypeName(FeatureType type) { return type == FeatureType::kOrb ? "orb" : "sift"; }

bool FeatureOptions::Check() const {
  return max_image_size >= 16 && max_num_features >= 1 && max_num_features_photo >= 1 &&
         photo_min_pixels >= 1 && contrast_threshold > 0 && orb_fast_threshold >= 1 &&
         orb_fast_threshold <= 255 && orb_grid_cells >= 1;
}

int FeatureOptions::FeatureBudget(int width, int height) const {
  return static_cast<int64_t>(width) * height >= photo_min_pixels ? max_num_features_photo
                                                                  : max_num_features;
}

FeatureSet ExtractFeatures(const cv::Mat& image, const FeatureOptions& options) {
  return options.type == FeatureType::kOrb ? ExtractOrbFeatures(image, options)
                                           : ExtractSiftFeatures(image, options);
}

FeatureSet ExtractSiftFeatures(const cv::Mat& image, const FeatureOptions& options) {
  const DetectionImage prepared = PrepareDetection(image, options);
  const cv::Mat& detect_image = prepared.detect;

  const int budget = options.FeatureBudget(image.cols, image.rows);
  const cv::Ptr<cv::SIFT> sift =
      cv::SIFT::create(budget, /*nOctaveLayers=*/3, options.contrast_threshold);
  std::vector<cv::KeyPoint> keypoints;
  cv::Mat raw_descriptors;
  sift->detectAndCompute(detect_image, cv::noArray(), keypoints, raw_descriptors);
  PZ_CHECK_EQ(static_cast<size_t>(raw_descriptors.rows), keypoints.size());
  // SIFT's own nfeatures limit keeps ties (a location with several orientations shares one
  // response), so sort and truncate here.
  std::vector<size_t> order(keypoints.size());
  std::iota(order.begin(), order.end(), size_t{0});
  std::sort(order.begin(), order.end(),
            [&](size_t a, size_t b) { return StrongerKeypoint(keypoints[a], keypoints[b]); });
  if (order.size() > static_cast<size_t>(budget)) {
    order.resize(budget);
  }

  FeatureSet features = prepared.EmptySet(order.size());
  features.descriptors.create(static_cast<int>(order.size()), kDescriptorSize, CV_32F);
  int num_kept = 0;
  for (const size_t i : order) {
    const cv::Mat raw = raw_descriptors.row(static_cast<int>(i));
    cv::Mat out = features.descriptors.row(num_kept);
    raw.convertTo(out, CV_32F);
    if (options.root_sift) {
      const double l1 = cv::norm(out, cv::NORM_L1);
      if (!(l1 > 0)) continue;
      out /= l1;
      cv::sqrt(out, out);
    } else {
      const double l2 = cv::norm(out, cv::NORM_L2);
      if (!(l2 > 0)) continue;
      out /= l2;
    }
    prepared.Append(keypoints[i], &features);
    ++num_kept;
  }
  features.descriptors = features.descriptors.rowRange(0, num_kept).clone();
  return features;
}

FeatureSet ExtractOrbFeatures(const cv::Mat& image, const FeatureOptions& options) {
  const DetectionImage prepared = PrepareDetection(image, options);
  const cv::Mat& detect_image = prepared.detect;

  // Twice the wanted corners, then spread over the grid: each round takes the strongest
  // remaining corner of every cell, until enough are kept.
  const int budget = options.FeatureBudget(image.cols, image.rows);
  const cv::Ptr<cv::ORB> orb = cv::ORB::create(2 * budget, /*scaleFactor=*/1.2f,
                                               /*nlevels=*/8, /*edgeThreshold=*/31,
                                               /*firstLevel=*/0, /*WTA_K=*/2, cv::ORB::HARRIS_SCORE,
                                               /*patchSize=*/31, options.orb_fast_threshold);
  std::vector<cv::KeyPoint> keypoints;
  cv::Mat raw_descriptors;
  orb->detectAndCompute(detect_image, cv::noArray(), keypoints, raw_descriptors);
  PZ_CHECK_EQ(static_cast<size_t>(raw_descriptors.rows), keypoints.size());

  const int longer = std::max(detect_image.cols, detect_image.rows);
  const double cell = static_cast<double>(longer) / options.orb_grid_cells;
  const int cells_x = std::max(1, static_cast<int>(std::ceil(detect_image.cols / cell)));
  const int cells_y = std::max(1, static_cast<int>(std::ceil(detect_image.rows / cell)));
  std::vector<std::vector<size_t>> cells(static_cast<size_t>(cells_x) * cells_y);
  for (size_t i = 0; i < keypoints.size(); ++i) {
    const int cx = std::clamp(static_cast<int>(keypoints[i].pt.x / cell), 0, cells_x - 1);
    const int cy = std::clamp(static_cast<int>(keypoints[i].pt.y / cell), 0, cells_y - 1);
    cells[static_cast<size_t>(cy) * cells_x + cx].push_back(i);
  }
  for (std::vector<size_t>& members : cells) {
    std::sort(members.begin(), members.end(),
              [&](size_t a, size_t b) { return StrongerKeypoint(keypoints[a], keypoints[b]); });
  }
  const size_t wanted = std::min(keypoints.size(), static_cast<size_t>(budget));
  std::vector<size_t> kept;
  kept.reserve(wanted);
  for (size_t round = 0; kept.size() < wanted; ++round) {
    for (const std::vector<size_t>& members : cells) {
      if (round < members.size() && kept.size() < wanted) kept.push_back(members[round]);
    }
  }
  std::sort(kept.begin(), kept.end(),
            [&](size_t a, size_t b) { return StrongerKeypoint(keypoints[a], keypoints[b]); });

  FeatureSet features = prepared.EmptySet(kept.size());
  constexpr int kOrbBytes = 32;
  PZ_CHECK(raw_descriptors.empty() || raw_descriptors.cols == kOrbBytes);
  features.descriptors.create(static_cast<int>(kept.size()), kOrbBytes, CV_8U);
  for (size_t k = 0; k < kept.size(); ++k) {
    prepared.Append(keypoints[kept[k]], &features);
    raw_descriptors.row(static_cast<int>(kept[k]))
        .copyTo(features.descriptors.row(static_cast<int>(k)));
  }
  return features;
}

}  // namespace piazza
