#pragma once
// JPEG and PNG, the two formats Piazza reads and writes, on libjpeg-turbo and libpng
// directly. OpenCV's imgcodecs would do the same, but it brings GDAL and about 140 shared
// libraries into every program that links it, which the start of each `piazza` command paid
// for (docs/benchmarks.md, "Start-up").
//
// Pixels come as the file stores them: 8-bit BGR or grey, the row order of the file. An EXIF
// orientation tag is not applied: intrinsics belong to the sensor's pixel grid, as COLMAP
// reads images too (a phone held upright still writes landscape pixels and a tag).

#include <opencv2/core.hpp>

#include <cstdint>
#include <filesystem>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "core/image/image_header.h"

namespace piazza {

struct DecodeOptions {
  bool grey = false;  // One 8-bit channel instead of BGR.
  // Decode at 1/reduce of the size (1, 2, 4 or 8): a JPEG decodes that way at a fraction of
  // the cost; a PNG is decoded whole and then shrunk.
  int reduce = 1;
};

// The format the bytes start with, or nullopt for anything else.
std::optional<ImageFormat> SniffImageFormat(std::span<const uint8_t> bytes);

// Decodes a JPEG or PNG. Throws IoError (with `name` as the path) for anything else or for
// data the decoder refuses. Decoders fill a file cut short with grey rather than fail: callers
// that must refuse those check the header first (ReadImageHeader).
cv::Mat DecodeImage(std::span<const uint8_t> bytes, const DecodeOptions& options = {},
                    const std::filesystem::path& name = "image");
cv::Mat DecodeImage(const std::string& bytes, const DecodeOptions& options = {},
                    const std::filesystem::path& name = "image");
// Reads and decodes a file; throws IoError naming it.
cv::Mat ReadImage(const std::filesystem::path& path, const DecodeOptions& options = {});

// Encodes 8-bit BGR or grey (CV_8UC3 or CV_8UC1, any row stride). Throws CheckError for
// other pixel types.
std::vector<uint8_t> EncodeJpeg(const cv::Mat& image, int quality = 95);
std::vector<uint8_t> EncodePng(const cv::Mat& image);
// The format of a file name's extension: .jpg or .jpeg (any case) is JPEG, .png is PNG.
std::optional<ImageFormat> FormatOfExtension(const std::filesystem::path& path);
// Encodes by the extension (FormatOfExtension; IoError for any other) and writes the file
// atomically.
void WriteImage(const std::filesystem::path& path, const cv::Mat& image, int jpeg_quality = 95);

}  // namespace piazza
