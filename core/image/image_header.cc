#include "core/image/image_header.h"

#include <cstdint>

namespace piazza {
namespace {

uint32_t BigEndian(std::string_view bytes, size_t at, int count) {
  uint32_t value = 0;
  for (int i = 0; i < count; ++i) value = (value << 8) | static_cast<uint8_t>(bytes[at + i]);
  return value;
}

// Walks the segments from `at` to the first start-of-scan, then looks for the end-of-image
// marker: inside entropy-coded data 0xFF is followed only by 0x00 (stuffing) or a restart
// marker, so FF D9 is the end of the image (and an EXIF thumbnail's own end lies before the
// scan, inside its APP1 segment, which is skipped by its length).
bool HasEndAfterScan(std::string_view bytes, size_t at) {
  while (at + 4 <= bytes.size()) {
    if (static_cast<uint8_t>(bytes[at]) != 0xFF) return false;
    const auto marker = static_cast<uint8_t>(bytes[at + 1]);
    if (marker == 0xFF) {
      ++at;
      continue;
    }
    if (marker == 0x01 || (marker >= 0xD0 && marker <= 0xD7)) {
      at += 2;
      continue;
    }
    if (marker == 0xD9) return false;  // An end before any scan.
    const uint32_t length = BigEndian(bytes, at + 2, 2);
    if (length < 2) return false;
    if (marker == 0xDA) return bytes.find("\xFF\xD9", at + 2 + length) != std::string_view::npos;
    at += 2 + length;
  }
  return false;
}

std::optional<ImageHeader> ReadJpeg(std::string_view bytes) {
  size_t at = 2;  // After SOI.
  while (at + 4 <= bytes.size()) {
    if (static_cast<uint8_t>(bytes[at]) != 0xFF) return std::nullopt;
    const auto marker = static_cast<uint8_t>(bytes[at + 1]);
    if (marker == 0xFF) {  // Fill byte.
      ++at;
      continue;
    }
    if (marker == 0x01 || (marker >= 0xD0 && marker <= 0xD7)) {  // No length.
      at += 2;
      continue;
    }
    if (marker == 0xD9 || marker == 0xDA) return std::nullopt;  // EOI / SOS before a frame.
    const uint32_t length = BigEndian(bytes, at + 2, 2);
    if (length < 2) return std::nullopt;
    const bool frame =
        marker >= 0xC0 && marker <= 0xCF && marker != 0xC4 && marker != 0xC8 && marker != 0xCC;
    if (frame) {
      if (at + 9 > bytes.size() || length < 7) return std::nullopt;
      ImageHeader header;
      header.height = static_cast<int>(BigEndian(bytes, at + 5, 2));
      header.width = static_cast<int>(BigEndian(bytes, at + 7, 2));
      if (header.width == 0 || header.height == 0) return std::nullopt;
      header.complete = HasEndAfterScan(bytes, at + 2 + length);
      return header;
    }
    at += 2 + length;
  }
  return std::nullopt;
}

std::optional<ImageHeader> ReadPng(std::string_view bytes) {
  // Signature (8), then the first chunk must be IHDR: length (4), type (4), width, height.
  if (bytes.size() < 24 || bytes.substr(12, 4) != "IHDR") return std::nullopt;
  const uint32_t width = BigEndian(bytes, 16, 4), height = BigEndian(bytes, 20, 4);
  if (width == 0 || height == 0 || width > 0x7FFFFFFF || height > 0x7FFFFFFF) return std::nullopt;
  // IEND closes the file: a zero length, the type and its CRC (trailing bytes tolerated).
  const size_t end = bytes.rfind("IEND");
  const bool complete = end != std::string_view::npos && end >= 33 && end + 8 <= bytes.size() &&
                        BigEndian(bytes, end - 4, 4) == 0;
  return ImageHeader{ImageFormat::kPng, static_cast<int>(width), static_cast<int>(height),
                     complete};
}

}  // namespace

std::optional<ImageHeader> ReadImageHeader(std::string_view bytes) {
  if (bytes.size() >= 3 && static_cast<uint8_t>(bytes[0]) == 0xFF &&
      static_cast<uint8_t>(bytes[1]) == 0xD8 && static_cast<uint8_t>(bytes[2]) == 0xFF) {
    return ReadJpeg(bytes);
  }
  if (bytes.substr(0, 8) == std::string_view("\x89PNG\r\n\x1a\n", 8)) return ReadPng(bytes);
  return std::nullopt;
}

}  // namespace piazza
