#include "core/scene/exif.h"

#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <iterator>
#include <vector>

#include "tests/scene/test_paths.h"

namespace piazza {
namespace {

// A minimal JPEG prefix with an EXIF block written in either byte order: IFD0 with the Exif
// IFD pointer; the Exif IFD with FocalLength, FocalLengthIn35mmFilm, FocalPlaneXResolution
// and its unit, and the pixel dimensions; then a scan marker.
class ExifWriter {
 public:
  explicit ExifWriter(bool little) : little_(little) {}

  struct Fields {
    uint32_t focal_num = 0, focal_den = 1;  // FocalLength, mm (0: absent).
    uint16_t focal_35mm = 0;                // 0: absent.
    uint32_t plane_num = 0, plane_den = 1;  // FocalPlaneXResolution (0: absent).
    uint16_t unit = 2;
    uint32_t pixel_width = 0, pixel_height = 0;
  };

  std::vector<uint8_t> Jpeg(const Fields& f) {
    tiff_.clear();
    Bytes(little_ ? "II" : "MM");
    U16(42);
    U32(8);  // IFD0 right after the header.
    // IFD0: one entry, the Exif IFD pointer, then no next IFD.
    U16(1);
    Entry(0x8769, 4, 1, 26);
    U32(0);
    // The Exif IFD at 26.
    struct Item {
      uint16_t tag, type;
      uint32_t value;  // Inline value, or the rational's index.
    };
    std::vector<Item> items;
    std::vector<std::pair<uint32_t, uint32_t>> rationals;
    if (f.focal_num) {
      items.push_back({0x920A, 5, static_cast<uint32_t>(rationals.size())});
      rationals.emplace_back(f.focal_num, f.focal_den);
    }
    if (f.plane_num) {
      items.push_back({0xA20E, 5, static_cast<uint32_t>(rationals.size())});
      rationals.emplace_back(f.plane_num, f.plane_den);
      items.push_back({0xA210, 3, f.unit});
    }
    if (f.focal_35mm) items.push_back({0xA405, 3, f.focal_35mm});
    if (f.pixel_width) items.push_back({0xA002, 4, f.pixel_width});
    if (f.pixel_height) items.push_back({0xA003, 4, f.pixel_height});
    const uint32_t rationals_at = 26 + 2 + 12 * static_cast<uint32_t>(items.size()) + 4;
    U16(static_cast<uint16_t>(items.size()));
    for (const Item& item : items) {
      if (item.type == 5) {
        Entry(item.tag, 5, 1, rationals_at + 8 * item.value);
      } else if (item.type == 3) {
        U16(item.tag);
        U16(3);
        U32(1);
        U16(static_cast<uint16_t>(item.value));  // A SHORT sits in the first two bytes.
        U16(0);
      } else {
        Entry(item.tag, item.type, 1, item.value);
      }
    }
    U32(0);
    for (const auto& [num, den] : rationals) {
      U32(num);
      U32(den);
    }
    std::vector<uint8_t> jpeg = {0xFF, 0xD8, 0xFF, 0xE0, 0x00, 0x04, 0x4A, 0x46};  // A JFIF stub.
    const size_t length = 2 + 6 + tiff_.size();
    jpeg.insert(jpeg.end(), {0xFF, 0xE1, static_cast<uint8_t>(length >> 8),
                             static_cast<uint8_t>(length & 0xFF), 'E', 'x', 'i', 'f', 0, 0});
    jpeg.insert(jpeg.end(), tiff_.begin(), tiff_.end());
    jpeg.insert(jpeg.end(), {0xFF, 0xDA, 0x00, 0x02, 0xFF, 0xD9});
    return jpeg;
  }

 private:
  void Bytes(const char* text) {
    while (*text) tiff_.push_back(static_cast<uint8_t>(*text++));
  }
  void U16(uint16_t v) {
    if (little_) {
      tiff_.insert(tiff_.end(), {static_cast<uint8_t>(v), static_cast<uint8_t>(v >> 8)});
    } else {
      tiff_.insert(tiff_.end(), {static_cast<uint8_t>(v >> 8), static_cast<uint8_t>(v)});
    }
  }
  void U32(uint32_t v) {
    if (little_) {
      U16(static_cast<uint16_t>(v));
      U16(static_cast<uint16_t>(v >> 16));
    } else {
      U16(static_cast<uint16_t>(v >> 16));
      U16(static_cast<uint16_t>(v));
    }
  }
  void Entry(uint16_t tag, uint16_t type, uint32_t count, uint32_t value) {
    U16(tag);
    U16(type);
    U32(count);
    U32(value);
  }

  bool little_;
  std::vector<uint8_t> tiff_;
};

// A 4.25 mm lens on a sensor with 1000 pixels per cm (1 um pixels).
ExifWriter::Fields LensWithPlaneResolution() {
  ExifWriter::Fields fields;
  fields.focal_num = 425;
  fields.focal_den = 100;
  fields.plane_num = 10000;
  fields.unit = 3;
  return fields;
}

TEST(ExifTest, FocalFromThePlaneResolutionInBothByteOrders) {
  for (const bool little : {true, false}) {
    SCOPED_TRACE(little ? "II" : "MM");
    ExifWriter writer(little);
    ExifWriter::Fields fields = LensWithPlaneResolution();  // Written at 4000 x 3000.
    fields.pixel_width = 4000;
    fields.pixel_height = 3000;
    fields.focal_35mm = 26;
    const auto exif = ReadExifFocal(writer.Jpeg(fields));
    ASSERT_TRUE(exif);
    EXPECT_DOUBLE_EQ(*exif->focal_mm, 4.25);
    EXPECT_DOUBLE_EQ(*exif->plane_x_per_mm, 1000.0);
    EXPECT_EQ(*exif->focal_35mm, 26.0);
    // 4.25 mm x 1000 px/mm = 4250 px at 4000 x 3000, half that for the image at 2000 x 1500.
    EXPECT_NEAR(*ExifFocalPx(*exif, 4000, 3000), 4250.0, 1e-9);
    EXPECT_NEAR(*ExifFocalPx(*exif, 2000, 1500), 2125.0, 1e-9);
    EXPECT_NEAR(*ExifFocalPx(*exif, 1500, 2000), 2125.0, 1e-9);  // Rotated.
  }
}

TEST(ExifTest, FocalFromThe35mmEquivalentByTheDiagonal) {
  ExifWriter writer(true);
  ExifWriter::Fields fields;
  fields.focal_35mm = 28;
  const auto exif = ReadExifFocal(writer.Jpeg(fields));
  ASSERT_TRUE(exif);
  EXPECT_FALSE(exif->focal_mm);
  // 3:2 image: the diagonal rule equals 28/36 of the longer side.
  EXPECT_NEAR(*ExifFocalPx(*exif, 3600, 2400), 2800.0, 0.1);
  EXPECT_NEAR(*ExifFocalPx(*exif, 1280, 720), 28.0 * std::hypot(1280.0, 720.0) / 43.2666, 1e-6);
}

TEST(ExifTest, MissingTruncatedOrImplausibleGivesNothing) {
  ExifWriter writer(false);
  const std::vector<uint8_t> good = writer.Jpeg(LensWithPlaneResolution());
  ASSERT_TRUE(ReadExifFocal(good));
  // Every truncation of the file, and every single corrupted byte: no throw, no read outside
  // the buffer (the sanitizer build would see one).
  for (size_t n = 0; n < good.size(); ++n) {
    ReadExifFocal(std::span<const uint8_t>(good.data(), n));
    std::vector<uint8_t> bad = good;
    bad[n] ^= 0xA5;
    ReadExifFocal(bad);
  }
  EXPECT_FALSE(ReadExifFocal(std::vector<uint8_t>{0xFF, 0xD8, 0xFF, 0xDA, 0, 2}));
  EXPECT_FALSE(ReadExifFocal(std::vector<uint8_t>{'P', 'N', 'G'}));
  // A focal length of 5 px for a 4000-pixel image is no lens: not used.
  ExifFocal tiny;
  tiny.focal_mm = 0.005;
  tiny.plane_x_per_mm = 1000.0;
  EXPECT_FALSE(ExifFocalPx(tiny, 4000, 3000));
  EXPECT_FALSE(ExifFocalPx(ExifFocal{}, 4000, 3000));
}

// A real photo (south_building, 3072 x 2304): its EXIF gives a focal length of a normal
// wide-angle lens, between 0.65 and 1 times the longer side.
TEST(ExifTest, SouthBuildingPhoto) {
  const auto path = testing::DatasetsDir() / "south_building" / "images" / "P1180141.JPG";
  PIAZZA_SKIP_WITHOUT(path);
  std::ifstream file(path, std::ios::binary);
  const std::vector<uint8_t> bytes((std::istreambuf_iterator<char>(file)),
                                   std::istreambuf_iterator<char>());
  const auto exif = ReadExifFocal(bytes);
  ASSERT_TRUE(exif);
  const auto focal = ExifFocalPx(*exif, 3072, 2304);
  ASSERT_TRUE(focal);
  std::printf("south_building EXIF: %.2f mm, 35 mm equivalent %.0f mm, %.1f px\n",
              exif->focal_mm.value_or(0), exif->focal_35mm.value_or(0), *focal);
  EXPECT_GT(*focal, 2000.0);
  EXPECT_LT(*focal, 3000.0);
}

}  // namespace
}  // namespace piazza
