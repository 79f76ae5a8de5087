#include "core/capture/frame_selector.h"

#include <opencv2/features2d.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>

#include "core/util/check.h"

namespace piazza {

bool FrameSelectorOptions::Check() const {
  return analysis_width >= 64 && min_sharpness_ratio >= 0 && min_sharpness_ratio <= 1 &&
         min_sharpness >= 0 && sharpness_window >= 1 && max_overlap > 0 && max_overlap <= 1 &&
         min_interval_s >= 0 && max_interval_s > min_interval_s && num_orb_features >= 10 &&
         max_hamming_distance > 0;
}

FrameSelector::FrameSelector(const FrameSelectorOptions& options) : options_(options) {
  PZ_CHECK(options.Check()) << "invalid frame selector options";
}

double FrameSelector::Sharpness(const cv::Mat& grey) {
  cv::Mat laplacian;
  cv::Laplacian(grey, laplacian, CV_32F);
  cv::Scalar mean, stddev;
  cv::meanStdDev(laplacian, mean, stddev);
  return stddev[0] * stddev[0];
}

FrameDecision FrameSelector::Offer(const cv::Mat& frame, double time_s) {
  PZ_CHECK(!frame.empty() && frame.depth() == CV_8U) << "frames are 8-bit images";
  cv::Mat grey;
  if (frame.channels() == 3) {
    cv::cvtColor(frame, grey, cv::COLOR_BGR2GRAY);
  } else {
    grey = frame;
  }
  if (grey.cols > options_.analysis_width) {
    const double scale = static_cast<double>(options_.analysis_width) / grey.cols;
    cv::resize(grey, grey, cv::Size(), scale, scale, cv::INTER_AREA);
  }
  FrameDecision decision;
  decision.sharpness = Sharpness(grey);
  const double recent_max = recent_sharpness_.empty() ? decision.sharpness
                                                      : *std::max_element(recent_sharpness_.begin(),
                                                                          recent_sharpness_.end());
  recent_sharpness_.push_back(decision.sharpness);
  if (recent_sharpness_.size() > static_cast<size_t>(options_.sharpness_window)) {
    recent_sharpness_.pop_front();
  }
  const bool sharp = decision.sharpness >= options_.min_sharpness &&
                     decision.sharpness >= options_.min_sharpness_ratio * recent_max;
  if (!sharp) {
    decision.reason = "blurred";
    return decision;
  }
  const bool first = num_selected_ == 0;
  if (!first && time_s - last_time_ < options_.min_interval_s) {
    decision.reason = "too soon";
    return decision;
  }
  std::vector<cv::KeyPoint> keypoints;
  cv::Mat descriptors;
  cv::ORB::create(options_.num_orb_features)
      ->detectAndCompute(grey, cv::noArray(), keypoints, descriptors);
  if (!first) {
    size_t matched = 0;
    if (!descriptors.empty() && !last_descriptors_.empty()) {
      std::vector<cv::DMatch> matches;
      cv::BFMatcher(cv::NORM_HAMMING, /*crossCheck=*/true)
          .match(last_descriptors_, descriptors, matches);
      for (const cv::DMatch& match : matches) {
        matched += match.distance <= options_.max_hamming_distance;
      }
    }
    decision.overlap = last_keypoints_.empty() ? 0.0
                                               : static_cast<double>(matched) /
                                                     static_cast<double>(last_keypoints_.size());
    if (decision.overlap < options_.max_overlap) {
      decision.reason = "novel";
    } else if (time_s - last_time_ >= options_.max_interval_s) {
      decision.reason = "interval";
    } else {
      decision.reason = "not novel";
      return decision;
    }
  } else {
    decision.reason = "first";
  }
  decision.selected = true;
  last_keypoints_ = std::move(keypoints);
  last_descriptors_ = descriptors;
  last_time_ = time_s;
  ++num_selected_;
  return decision;
}

}  // namespace piazza
