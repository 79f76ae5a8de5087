#include "core/capture/video.h"

#include <string>

#include "core/util/file.h"
#include "core/util/module.h"

namespace piazza {

// The module's entry points (core/capture/video_module.cc): null with `error` filled in
// when the file cannot be opened or written.
using OpenVideoFunction = VideoReader*(const char* path, std::string* error);
using CreateVideoFunction = VideoWriter*(const char* path, double fps, int width, int height,
                                         std::string* error);

std::unique_ptr<VideoReader> OpenVideo(const std::filesystem::path& path) {
  std::error_code error_code;
  if (!std::filesystem::is_regular_file(path, error_code)) throw IoError(path, "no such file");
  auto* open = ModuleFunction<OpenVideoFunction>("video", "piazza_open_video");
  std::string error;
  std::unique_ptr<VideoReader> reader(open(path.c_str(), &error));
  if (!reader) throw IoError(path, error);
  return reader;
}

std::unique_ptr<VideoWriter> CreateMotionJpegVideo(const std::filesystem::path& path, double fps,
                                                   cv::Size size) {
  auto* create = ModuleFunction<CreateVideoFunction>("video", "piazza_create_motion_jpeg_video");
  std::string error;
  std::unique_ptr<VideoWriter> writer(create(path.c_str(), fps, size.width, size.height, &error));
  if (!writer) throw IoError(path, error);
  return writer;
}

}  // namespace piazza
