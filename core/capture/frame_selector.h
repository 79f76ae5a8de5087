#pragma once
// Frame selection on the phone side, as in the paper: of the frames of a video, send those
// that are sharp and novel. Sharpness is the variance of the Laplacian of the grey image
// at a fixed analysis width, compared with the sharpest recent frame (so the measure adapts
// to the scene's texture). Novelty is the share of ORB keypoints of the last selected frame
// found again (Hamming distance, mutual best match) in the new one: below `max_overlap` the
// frame shows enough that is new. A frame is sent anyway after `max_interval_s`.

#include <opencv2/core.hpp>

#include <deque>
#include <string>
#include <vector>

namespace piazza {

struct FrameSelectorOptions {
  int analysis_width = 640;          // Frames are downscaled to this width first.
  double min_sharpness_ratio = 0.6;  // Of the sharpest of the last `sharpness_window` frames.
  double min_sharpness = 2.0;        // Absolute floor (Laplacian variance), e.g. a lens cap.
  int sharpness_window = 15;
  double max_overlap = 0.7;     // Novel when fewer of the last selection's keypoints match.
  double min_interval_s = 0.2;  // Never two selections closer than this.
  double max_interval_s = 3.0;  // A sharp-enough frame is sent after this long regardless.
  int num_orb_features = 500;
  int max_hamming_distance = 50;
  bool Check() const;
};

struct FrameDecision {
  bool selected = false;
  std::string reason;  // "first", "novel", "interval", "blurred", "not novel", "too soon"
  double sharpness = 0;
  double overlap = 0;  // With the last selected frame; 0 for the first.
};

class FrameSelector {
 public:
  explicit FrameSelector(const FrameSelectorOptions& options = {});
  // Offers the next frame (8-bit BGR or grey) captured at `time_s` (non-decreasing).
  FrameDecision Offer(const cv::Mat& frame, double time_s);
  size_t num_selected() const { return num_selected_; }

  // Variance of the Laplacian of a grey image (the sharpness measure).
  static double Sharpness(const cv::Mat& grey);

 private:
  FrameSelectorOptions options_;
  std::deque<double> recent_sharpness_;
  std::vector<cv::KeyPoint> last_keypoints_;
  cv::Mat last_descriptors_;
  double last_time_ = 0;
  size_t num_selected_ = 0;
};

}  // namespace piazza
