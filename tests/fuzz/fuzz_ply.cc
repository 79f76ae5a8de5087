// libFuzzer target for the point-cloud readers: the input is read as a PLY file (ASCII or
// binary header, any properties) and as an XYZ text cloud. Refusals are IoErrors; a cloud
// that loads must be self-consistent (every attribute one value per point).

#include "core/scene/ply_io.h"
#include "core/util/file.h"
#include "tests/fuzz/fuzz_files.h"

namespace {

// The readers return what the file holds, NaN coordinates included (an organised scan
// marks missing points so); the tools that use a cloud refuse those (compare's CheckUsable).
void CheckCloud(const piazza::PointCloud& cloud) {
  cloud.CheckConsistent();  // Throws CheckError (a crash here) when inconsistent.
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const auto path = piazza::fuzz::ScratchDir() / "input.ply";
  piazza::fuzz::WriteInput(path, piazza::fuzz::AsText(data, size));
  try {
    CheckCloud(piazza::ReadPly(path));
  } catch (const piazza::IoError&) {
  }
  try {
    CheckCloud(piazza::ReadXyz(path));
  } catch (const piazza::IoError&) {
  }
  return 0;
}
