// The frame selector on synthetic frames: sharp against blurred, a still camera against a
// moving one, and the forced frame after the maximum interval.

#include <gtest/gtest.h>

#include <opencv2/imgproc.hpp>

#include "core/capture/frame_selector.h"

namespace piazza {
namespace {

// A wide textured panorama; frames are windows into it, so moving the window is a camera
// that pans.
cv::Mat Panorama() {
  cv::Mat image(480, 4000, CV_8UC3);
  cv::RNG rng(11);
  rng.fill(image, cv::RNG::UNIFORM, 0, 255);
  cv::GaussianBlur(image, image, cv::Size(0, 0), 2.0);
  for (int i = 0; i < 400; ++i) {
    const cv::Point centre(rng.uniform(0, image.cols), rng.uniform(0, image.rows));
    cv::circle(image, centre, rng.uniform(5, 30),
               cv::Scalar(rng.uniform(0, 255), rng.uniform(0, 255), rng.uniform(0, 255)),
               cv::FILLED);
  }
  return image;
}

cv::Mat Window(const cv::Mat& panorama, int x) {
  return panorama(cv::Rect(x, 0, 640, 480)).clone();
}

cv::Mat Blurred(const cv::Mat& frame) {
  cv::Mat blurred;
  cv::GaussianBlur(frame, blurred, cv::Size(0, 0), 4.0);
  return blurred;
}

TEST(FrameSelectorTest, SharpnessRanksBlurredFramesLower) {
  const cv::Mat frame = Window(Panorama(), 0);
  cv::Mat grey, blurred;
  cv::cvtColor(frame, grey, cv::COLOR_BGR2GRAY);
  cv::cvtColor(Blurred(frame), blurred, cv::COLOR_BGR2GRAY);
  EXPECT_GT(FrameSelector::Sharpness(grey), 5.0 * FrameSelector::Sharpness(blurred));
}

TEST(FrameSelectorTest, AStillCameraSendsOnlyAtTheMaximumInterval) {
  FrameSelectorOptions options;
  options.max_interval_s = 3.0;
  FrameSelector selector(options);
  const cv::Mat frame = Window(Panorama(), 100);
  size_t selected = 0;
  for (int i = 0; i < 300; ++i) {  // 10 s at 30 frames per second.
    const FrameDecision decision = selector.Offer(frame, i / 30.0);
    if (decision.selected) {
      ++selected;
      EXPECT_TRUE(decision.reason == "first" || decision.reason == "interval") << decision.reason;
    } else if (decision.reason == "not novel") {
      EXPECT_GT(decision.overlap, 0.9);
    } else {
      EXPECT_EQ(decision.reason, "too soon");
    }
  }
  EXPECT_EQ(selected, 4u);  // At 0, 3, 6 and 9 s.
}

TEST(FrameSelectorTest, AMovingCameraSendsNovelFramesAndSkipsBlurredOnes) {
  const cv::Mat panorama = Panorama();
  FrameSelector selector;
  std::vector<int> selected_at;
  size_t blurred_selected = 0, blurred_offered = 0;
  for (int i = 0; i < 200; ++i) {  // Pans 15 px per frame: 3000 px in all.
    const cv::Mat sharp = Window(panorama, 15 * i);
    const bool blur = i % 5 == 2;  // Every fifth frame has motion blur.
    const FrameDecision decision = selector.Offer(blur ? Blurred(sharp) : sharp, i / 30.0);
    blurred_offered += blur;
    if (!decision.selected) continue;
    blurred_selected += blur;
    selected_at.push_back(15 * i);
  }
  EXPECT_EQ(blurred_selected, 0u);
  EXPECT_GT(blurred_offered, 30u);
  // Novel frames follow the motion: a selection every few hundred pixels, never a gap of a
  // whole frame width (which would leave no overlap to match).
  ASSERT_GE(selected_at.size(), 6u);
  EXPECT_LE(selected_at.size(), 40u);
  for (size_t i = 1; i < selected_at.size(); ++i) {
    EXPECT_LT(selected_at[i] - selected_at[i - 1], 500) << "between selections " << i - 1;
  }
}

TEST(FrameSelectorTest, InvalidOptionsAreRefused) {
  FrameSelectorOptions options;
  options.max_overlap = 0.0;
  EXPECT_ANY_THROW(FrameSelector{options});
}

}  // namespace
}  // namespace piazza
