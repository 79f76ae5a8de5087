#pragma once
// The focal length a photo's EXIF block records, in pixels: the intrinsics prior for frames
// that bring none (photos copied off a camera or phone, `piazza reconstruct`). Reads only
// what that needs from a JPEG's APP1 segment (TIFF header, IFD0, the Exif IFD); everything
// else in the file is skipped. Malformed or truncated data gives nullopt, never a throw or a
// read outside the buffer.

#include <cstdint>
#include <optional>
#include <span>

namespace piazza {

struct ExifFocal {
  std::optional<double> focal_mm;        // FocalLength (0x920A).
  std::optional<double> focal_35mm;      // FocalLengthIn35mmFilm (0xA405).
  std::optional<double> plane_x_per_mm;  // FocalPlaneXResolution (0xA20E) per millimetre.
  std::optional<uint32_t> pixel_width;   // PixelXDimension (0xA002): what the plane
  std::optional<uint32_t> pixel_height;  // resolution refers to; PixelYDimension (0xA003).
};

// The focal fields of a JPEG file's bytes; nullopt when there is no readable EXIF block.
std::optional<ExifFocal> ReadExifFocal(std::span<const uint8_t> jpeg);

// Focal length in pixels for an image of width x height: from the focal plane resolution
// when given (scaled to the image when it was resized), else from the 35 mm equivalent
// (by the diagonal, 43.27 mm for the 36 x 24 mm frame). nullopt when neither is usable.
std::optional<double> ExifFocalPx(const ExifFocal& exif, size_t width, size_t height);

}  // namespace piazza
