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
  PZ_CHECK(!image.empty()) << "ExtractSiftFeatures: empty image";
  PZ_CHECK_EQ(image.depth(), CV_8U) << "ExtractSiftFeatures: the image must be 8-bit";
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
      PZ_CHECK(false) << "ExtractSiftFeatures: unsupported channel count " << image.channels();
  }
  return grey;
}

}  // namespace

bool FeatureOptions::Check() const {
  return max_image_size >= 16 && max_num_features >= 1 && contrast_threshold > 0;
}

FeatureSet ExtractSiftFeatures(const cv::Mat& image, const FeatureOptions& options) {
  PZ_CHECK(options.Check()) << "invalid feature options";
  const cv::Mat grey = ToGrey(image);

  // Downscale so the longer side is at most max_image_size. Area resampling maps the image
  // edges onto each other, so COLMAP pixel coordinates scale by the size ratio.
  cv::Mat detect_image = grey;
  double scale_x = 1.0;
  double scale_y = 1.0;
  const int longer = std::max(grey.cols, grey.rows);
  if (longer > options.max_image_size) {
    const double factor = static_cast<double>(options.max_image_size) / longer;
    const int width = std::max(1, static_cast<int>(std::lround(grey.cols * factor)));
    const int height = std::max(1, static_cast<int>(std::lround(grey.rows * factor)));
    cv::resize(grey, detect_image, cv::Size(width, height), 0, 0, cv::INTER_AREA);
    scale_x = static_cast<double>(grey.cols) / width;
    scale_y = static_cast<double>(grey.rows) / height;
  }

  const cv::Ptr<cv::SIFT> sift =
      cv::SIFT::create(options.max_num_features, /*nOctaveLayers=*/3, options.contrast_threshold);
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
  if (order.size() > static_cast<size_t>(options.max_num_features)) {
    order.resize(options.max_num_features);
  }

  FeatureSet features;
  features.width = static_cast<size_t>(grey.cols);
  features.height = static_cast<size_t>(grey.rows);
  features.keypoints.reserve(keypoints.size());
  features.scales.reserve(keypoints.size());
  features.descriptors.create(static_cast<int>(order.size()), kDescriptorSize, CV_32F);
  const double size_scale = 0.5 * (scale_x + scale_y);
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
    const cv::KeyPoint& key = keypoints[i];
    features.keypoints.emplace_back((key.pt.x + 0.5) * scale_x, (key.pt.y + 0.5) * scale_y);
    features.scales.push_back(static_cast<float>(key.size * size_scale));
    ++num_kept;
  }
  features.descriptors = features.descriptors.rowRange(0, num_kept).clone();
  return features;
}

}  // namespace piazza
