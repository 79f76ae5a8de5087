// libFuzzer target for the EXIF reader (JPEG APP1 segments, TIFF IFDs in either byte order,
// rational values): it must never read outside the buffer, and a focal length it derives
// must be finite and positive.

#include <cmath>
#include <cstdlib>
#include <span>

#include "core/scene/exif.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const auto exif = piazza::ReadExifFocal(std::span<const uint8_t>(data, size));
  if (!exif) return 0;
  for (const auto& [width, height] : {std::pair<size_t, size_t>{4032, 3024}, {1, 1}, {0, 0}}) {
    const auto focal = piazza::ExifFocalPx(*exif, width, height);
    if (focal && !(std::isfinite(*focal) && *focal > 0)) std::abort();
  }
  return 0;
}
