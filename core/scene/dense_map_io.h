#pragma once
// COLMAP's dense map files (stereo/depth_maps/*.bin, stereo/normal_maps/*.bin): a text
// header "width&height&channels&" followed by little-endian float32 values, channel-major
// (all of channel 0 row by row, then channel 1, ...), as COLMAP's mvs::Mat writes them.
// Depth maps have one channel (0 = no depth), normal maps three.

#include <filesystem>
#include <vector>

namespace piazza {

struct DenseMap {
  int width = 0;
  int height = 0;
  int channels = 0;
  std::vector<float> data;  // width * height * channels values, channel-major.

  DenseMap() = default;
  DenseMap(int width, int height, int channels, float fill = 0.0f);
  float& At(int row, int col, int channel = 0) {
    return data[(static_cast<size_t>(channel) * height + row) * width + col];
  }
  float At(int row, int col, int channel = 0) const {
    return data[(static_cast<size_t>(channel) * height + row) * width + col];
  }
};

// Writes atomically (no partial file is left on failure). Throws IoError.
void WriteDenseMap(const std::filesystem::path& path, const DenseMap& map);
// Throws IoError naming the file for a bad header, a size of more than 2^28 values, a data
// size that does not match the header, or a non-finite value.
DenseMap ReadDenseMap(const std::filesystem::path& path);
// True when `path` holds a map of this size whose data is all there (header and file size
// only, not the values: cheap enough to ask for every map of a workspace).
bool IsWholeDenseMap(const std::filesystem::path& path, int width, int height, int channels);

}  // namespace piazza
