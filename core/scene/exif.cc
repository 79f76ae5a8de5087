#include "core/scene/exif.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <vector>

namespace piazza {
namespace {

// Bounds-checked reads from a TIFF block in its byte order.
class TiffReader {
 public:
  TiffReader(std::span<const uint8_t> data, bool little_endian)
      : data_(data), little_(little_endian) {}

  bool U16(size_t offset, uint16_t* value) const {
    if (offset > data_.size() || data_.size() - offset < 2) return false;
    const uint8_t* p = data_.data() + offset;
    *value = little_ ? static_cast<uint16_t>(p[0] | (p[1] << 8))
                     : static_cast<uint16_t>((p[0] << 8) | p[1]);
    return true;
  }
  bool U32(size_t offset, uint32_t* value) const {
    if (offset > data_.size() || data_.size() - offset < 4) return false;
    const uint8_t* p = data_.data() + offset;
    *value =
        little_
            ? (uint32_t{p[0]} | uint32_t{p[1]} << 8 | uint32_t{p[2]} << 16 | uint32_t{p[3]} << 24)
            : (uint32_t{p[0]} << 24 | uint32_t{p[1]} << 16 | uint32_t{p[2]} << 8 | uint32_t{p[3]});
    return true;
  }

 private:
  std::span<const uint8_t> data_;
  bool little_;
};

constexpr uint16_t kTypeShort = 3, kTypeLong = 4, kTypeRational = 5;

struct Entry {
  uint16_t tag = 0, type = 0;
  uint32_t count = 0;
  size_t value_at = 0;  // Offset of the entry's 4-byte value field.
};

// An unsigned number from a SHORT or LONG entry (stored in the value field).
std::optional<uint32_t> Integer(const TiffReader& tiff, const Entry& e) {
  if (e.count != 1) return std::nullopt;
  if (e.type == kTypeShort) {
    uint16_t v;
    if (tiff.U16(e.value_at, &v)) return v;
  } else if (e.type == kTypeLong) {
    uint32_t v;
    if (tiff.U32(e.value_at, &v)) return v;
  }
  return std::nullopt;
}

// A positive RATIONAL entry (its 8 bytes are at the offset in the value field).
std::optional<double> Rational(const TiffReader& tiff, const Entry& e) {
  uint32_t offset, num, den;
  if (e.type != kTypeRational || e.count != 1 || !tiff.U32(e.value_at, &offset) ||
      !tiff.U32(offset, &num) || !tiff.U32(size_t{offset} + 4, &den) || den == 0 || num == 0) {
    return std::nullopt;
  }
  return static_cast<double>(num) / static_cast<double>(den);
}

// The entries of the IFD at `offset`; false when it does not fit the block.
bool ReadIfd(const TiffReader& tiff, uint32_t offset, std::vector<Entry>* entries) {
  uint16_t count;
  if (!tiff.U16(offset, &count)) return false;
  for (uint16_t i = 0; i < count; ++i) {
    const size_t at = size_t{offset} + 2 + 12 * size_t{i};
    Entry e;
    uint32_t value;
    if (!tiff.U16(at, &e.tag) || !tiff.U16(at + 2, &e.type) || !tiff.U32(at + 4, &e.count) ||
        !tiff.U32(at + 8, &value)) {
      return false;
    }
    e.value_at = at + 8;
    entries->push_back(e);
  }
  return true;
}

std::optional<ExifFocal> ParseTiff(std::span<const uint8_t> block) {
  if (block.size() < 8) return std::nullopt;
  bool little;
  if (block[0] == 'I' && block[1] == 'I') {
    little = true;
  } else if (block[0] == 'M' && block[1] == 'M') {
    little = false;
  } else {
    return std::nullopt;
  }
  const TiffReader tiff(block, little);
  uint16_t magic;
  uint32_t ifd0;
  if (!tiff.U16(2, &magic) || magic != 42 || !tiff.U32(4, &ifd0)) return std::nullopt;
  std::vector<Entry> entries;
  if (!ReadIfd(tiff, ifd0, &entries)) return std::nullopt;
  std::optional<uint32_t> exif_ifd;
  for (const Entry& e : entries) {
    if (e.tag == 0x8769) exif_ifd = Integer(tiff, e);
  }
  if (!exif_ifd) return std::nullopt;
  entries.clear();
  if (!ReadIfd(tiff, *exif_ifd, &entries)) return std::nullopt;

  ExifFocal exif;
  std::optional<double> plane_x_resolution;
  uint32_t unit = 2;  // FocalPlaneResolutionUnit: inches unless given.
  for (const Entry& e : entries) {
    switch (e.tag) {
      case 0x920A:
        exif.focal_mm = Rational(tiff, e);
        break;
      case 0xA405:
        if (const auto v = Integer(tiff, e); v && *v > 0) exif.focal_35mm = *v;
        break;
      case 0xA20E:
        plane_x_resolution = Rational(tiff, e);
        break;
      case 0xA210:
        unit = Integer(tiff, e).value_or(2);
        break;
      case 0xA002:
        exif.pixel_width = Integer(tiff, e);
        break;
      case 0xA003:
        exif.pixel_height = Integer(tiff, e);
        break;
      default:
        break;
    }
  }
  // Units: 2 inch, 3 centimetre; 4 millimetre and 5 micrometre are written by some cameras.
  const double unit_mm = unit == 3 ? 10.0 : unit == 4 ? 1.0 : unit == 5 ? 1e-3 : 25.4;
  if (plane_x_resolution) exif.plane_x_per_mm = *plane_x_resolution / unit_mm;
  return exif;
}

}  // namespace

std::optional<ExifFocal> ReadExifFocal(std::span<const uint8_t> jpeg) {
  if (jpeg.size() < 4 || jpeg[0] != 0xFF || jpeg[1] != 0xD8) return std::nullopt;
  size_t pos = 2;
  while (pos + 4 <= jpeg.size()) {
    if (jpeg[pos] != 0xFF) return std::nullopt;
    const uint8_t marker = jpeg[pos + 1];
    if (marker == 0xFF) {  // Fill byte.
      ++pos;
      continue;
    }
    if (marker == 0xD9 || marker == 0xDA) return std::nullopt;  // End, or the scan: no EXIF.
    const size_t length = (size_t{jpeg[pos + 2]} << 8) | jpeg[pos + 3];
    if (length < 2 || pos + 2 + length > jpeg.size()) return std::nullopt;
    const std::span<const uint8_t> data = jpeg.subspan(pos + 4, length - 2);
    static constexpr uint8_t kExifHeader[] = {'E', 'x', 'i', 'f', 0, 0};
    if (marker == 0xE1 && data.size() >= sizeof(kExifHeader) &&
        std::memcmp(data.data(), kExifHeader, sizeof(kExifHeader)) == 0) {
      return ParseTiff(data.subspan(sizeof(kExifHeader)));
    }
    pos += 2 + length;
  }
  return std::nullopt;
}

std::optional<double> ExifFocalPx(const ExifFocal& exif, size_t width, size_t height) {
  if (width == 0 || height == 0) return std::nullopt;
  const double longer = static_cast<double>(std::max(width, height));
  const auto plausible = [&](double f) -> std::optional<double> {
    // Wider than about 150 deg or narrower than about 6 deg is not a phone or camera lens.
    if (std::isfinite(f) && f > 0.15 * longer && f < 10.0 * longer) return f;
    return std::nullopt;
  };
  if (exif.focal_mm && exif.plane_x_per_mm) {
    double focal = *exif.focal_mm * *exif.plane_x_per_mm;
    // The resolution refers to the pixel dimensions the camera wrote; scale to this image.
    if (exif.pixel_width && exif.pixel_height && *exif.pixel_width > 0 && *exif.pixel_height > 0) {
      focal *= longer / static_cast<double>(std::max(*exif.pixel_width, *exif.pixel_height));
    }
    if (const auto f = plausible(focal)) return f;
  }
  if (exif.focal_35mm) {
    constexpr double kFullFrameDiagonalMm = 43.2666;  // 36 x 24 mm.
    const double diagonal = std::hypot(static_cast<double>(width), static_cast<double>(height));
    return plausible(*exif.focal_35mm * diagonal / kFullFrameDiagonalMm);
  }
  return std::nullopt;
}

}  // namespace piazza
