// libFuzzer target for the COLMAP model readers. Input: one byte choosing text (even) or
// binary (odd), then the three files cameras, images and points3D separated by the line
// "\n--8<--\n" (missing parts are empty files). Refusals are IoErrors; a model that loads
// must pass the reconstruction's own consistency check.

#include <string>
#include <string_view>

#include "core/scene/colmap_io.h"
#include "core/util/file.h"
#include "tests/fuzz/fuzz_files.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size == 0) return 0;
  const bool binary = (data[0] & 1) != 0;
  std::string_view rest = piazza::fuzz::AsText(data + 1, size - 1);
  constexpr std::string_view kSeparator = "\n--8<--\n";
  const auto dir = piazza::fuzz::ScratchDir() / "model";
  std::filesystem::create_directories(dir);
  const char* extension = binary ? ".bin" : ".txt";
  for (const char* name : {"cameras", "images", "points3D"}) {
    const size_t end = rest.find(kSeparator);
    piazza::fuzz::WriteInput(dir / (std::string(name) + extension), rest.substr(0, end));
    rest =
        end == std::string_view::npos ? std::string_view() : rest.substr(end + kSeparator.size());
  }
  // Only this input's format is in the folder.
  for (const char* name : {"cameras", "images", "points3D"}) {
    std::filesystem::remove(dir / (std::string(name) + (binary ? ".txt" : ".bin")));
  }
  try {
    const piazza::Reconstruction model = piazza::ReadColmapModel(
        dir, binary ? piazza::ModelFormat::kBinary : piazza::ModelFormat::kText);
    model.CheckConsistency();
    (void)model.Statistics();
  } catch (const piazza::IoError&) {
  }
  return 0;
}
