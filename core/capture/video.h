#pragma once
// Video files: a phone replaying a recorded capture reads one (`piazza phone --video`), and
// `piazza synth --video` writes one. OpenCV's video I/O (FFmpeg, GStreamer: about a hundred
// shared libraries) lives in the module libpiazza_video.so (core/util/module.h), loaded when
// a video is first opened, so no other command loads it.

#include <opencv2/core.hpp>

#include <filesystem>
#include <memory>

namespace piazza {

class VideoReader {
 public:
  virtual ~VideoReader() = default;
  // The next frame, 8-bit BGR; false at the end.
  virtual bool Read(cv::Mat* frame) = 0;
  // Frames per second the file declares; 0 when it declares none.
  virtual double fps() const = 0;
};

class VideoWriter {
 public:
  virtual ~VideoWriter() = default;
  // Appends an 8-bit BGR frame of the video's size.
  virtual void Write(const cv::Mat& frame) = 0;
};

// Throws IoError when the file cannot be opened as a video (or the module does not load).
std::unique_ptr<VideoReader> OpenVideo(const std::filesystem::path& path);
// A Motion JPEG AVI. Throws IoError when it cannot be written.
std::unique_ptr<VideoWriter> CreateMotionJpegVideo(const std::filesystem::path& path, double fps,
                                                   cv::Size size);

}  // namespace piazza
