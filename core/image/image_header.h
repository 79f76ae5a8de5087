#pragma once
// The size an uploaded image claims, read from its header without decoding it: a JPEG's
// start-of-frame segment or a PNG's IHDR chunk. The hub refuses an image whose header claims
// more pixels than it will decode (a few hundred bytes can claim 20000 x 20000), and any
// format other than these two.

#include <optional>
#include <string_view>

namespace piazza {

enum class ImageFormat { kJpeg, kPng };

struct ImageHeader {
  ImageFormat format = ImageFormat::kJpeg;
  int width = 0;
  int height = 0;
  // The image's end is there: a JPEG's end-of-image marker after its first scan, a PNG's
  // IEND chunk. False for a file cut short (an interrupted upload), which decoders fill in
  // with grey instead of failing.
  bool complete = false;
};

// nullopt when `bytes` is neither a JPEG with a frame header nor a PNG with an IHDR chunk,
// or when the header is cut short or claims a zero size.
std::optional<ImageHeader> ReadImageHeader(std::string_view bytes);

}  // namespace piazza
