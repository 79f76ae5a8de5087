// libpiazza_video.so: video files on OpenCV's video I/O (core/capture/video.h). Built as a
// module so that only the commands that open a video load FFmpeg and GStreamer.

#include <opencv2/videoio.hpp>

#include <string>

#include "core/capture/video.h"

namespace piazza {
namespace {

class OpenCvVideoReader final : public VideoReader {
 public:
  explicit OpenCvVideoReader(cv::VideoCapture capture) : capture_(std::move(capture)) {}
  bool Read(cv::Mat* frame) override { return capture_.read(*frame) && !frame->empty(); }
  double fps() const override {
    const double fps = capture_.get(cv::CAP_PROP_FPS);
    return fps > 0 && fps < 1000 ? fps : 0.0;
  }

 private:
  mutable cv::VideoCapture capture_;
};

class OpenCvVideoWriter final : public VideoWriter {
 public:
  explicit OpenCvVideoWriter(cv::VideoWriter writer) : writer_(std::move(writer)) {}
  void Write(const cv::Mat& frame) override { writer_.write(frame); }

 private:
  cv::VideoWriter writer_;
};

}  // namespace
}  // namespace piazza

extern "C" __attribute__((visibility("default"))) piazza::VideoReader* piazza_open_video(
    const char* path, std::string* error) {
  try {
    cv::VideoCapture capture(path);
    if (!capture.isOpened()) {
      *error = "cannot open as a video";
      return nullptr;
    }
    return new piazza::OpenCvVideoReader(std::move(capture));
  } catch (const std::exception& e) {
    *error = std::string("cannot open as a video: ") + e.what();
    return nullptr;
  }
}

extern "C" __attribute__((visibility("default"))) piazza::VideoWriter*
piazza_create_motion_jpeg_video(const char* path, double fps, int width, int height,
                                std::string* error) {
  try {
    cv::VideoWriter writer(path, cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), fps,
                           cv::Size(width, height));
    if (!writer.isOpened()) {
      *error = "cannot write a Motion JPEG video";
      return nullptr;
    }
    return new piazza::OpenCvVideoWriter(std::move(writer));
  } catch (const std::exception& e) {
    *error = std::string("cannot write a Motion JPEG video: ") + e.what();
    return nullptr;
  }
}
