#include "core/scene/dense_map_io.h"

#include <cmath>
#include <cstring>
#include <fstream>
#include <string>

#include "core/util/check.h"
#include "core/util/file.h"

namespace piazza {

DenseMap::DenseMap(int width_in, int height_in, int channels_in, float fill)
    : width(width_in), height(height_in), channels(channels_in) {
  PZ_CHECK(width > 0 && height > 0 && channels > 0);
  data.assign(static_cast<size_t>(width) * height * channels, fill);
}

void WriteDenseMap(const std::filesystem::path& path, const DenseMap& map) {
  PZ_CHECK_EQ(map.data.size(), static_cast<size_t>(map.width) * map.height * map.channels);
  std::string bytes = std::to_string(map.width) + "&" + std::to_string(map.height) + "&" +
                      std::to_string(map.channels) + "&";
  const size_t header = bytes.size();
  bytes.resize(header + sizeof(float) * map.data.size());
  std::memcpy(bytes.data() + header, map.data.data(), sizeof(float) * map.data.size());
  WriteFileAtomic(path, bytes);
}

DenseMap ReadDenseMap(const std::filesystem::path& path) {
  const std::string bytes = ReadFileToString(path);
  size_t offset = 0;
  long long fields[3] = {0, 0, 0};
  for (long long& field : fields) {
    const size_t amp = bytes.find('&', offset);
    if (amp == std::string::npos || amp == offset || amp - offset > 9) {
      throw IoError(path, "bad dense map header (expected width&height&channels&)");
    }
    for (size_t i = offset; i < amp; ++i) {
      if (bytes[i] < '0' || bytes[i] > '9') throw IoError(path, "bad dense map header");
    }
    field = std::stoll(bytes.substr(offset, amp - offset));
    offset = amp + 1;
  }
  const auto [width, height, channels] = fields;
  if (width <= 0 || height <= 0 || channels <= 0 || channels > 16 ||
      width * height * channels > (1LL << 28)) {
    throw IoError(path, "bad dense map size " + std::to_string(width) + "x" +
                            std::to_string(height) + "x" + std::to_string(channels));
  }
  DenseMap map(static_cast<int>(width), static_cast<int>(height), static_cast<int>(channels));
  const size_t expected = sizeof(float) * map.data.size();
  if (bytes.size() - offset != expected) {
    throw IoError(path, "dense map has " + std::to_string(bytes.size() - offset) +
                            " data bytes, expected " + std::to_string(expected));
  }
  std::memcpy(map.data.data(), bytes.data() + offset, expected);
  for (const float value : map.data) {
    if (!std::isfinite(value)) throw IoError(path, "dense map holds a non-finite value");
  }
  return map;
}

bool IsWholeDenseMap(const std::filesystem::path& path, int width, int height, int channels) {
  const std::string expected_header =
      std::to_string(width) + "&" + std::to_string(height) + "&" + std::to_string(channels) + "&";
  std::error_code error;
  const uintmax_t size = std::filesystem::file_size(path, error);
  if (error || size != expected_header.size() + sizeof(float) * static_cast<uintmax_t>(width) *
                                                    static_cast<uintmax_t>(height) *
                                                    static_cast<uintmax_t>(channels)) {
    return false;
  }
  std::ifstream in(path, std::ios::binary);
  std::string header(expected_header.size(), '\0');
  return in.read(header.data(), static_cast<std::streamsize>(header.size())) &&
         header == expected_header;
}

}  // namespace piazza
