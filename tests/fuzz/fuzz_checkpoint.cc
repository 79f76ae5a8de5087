// libFuzzer target for the engine's checkpoint reader (a job resumed after a crash or a
// restart reads it). Input: state.bin, then the features files of images 1, 2, ... each after
// the line "\n--8<--\n" (tests/fuzz/make_checkpoint_seed.cc writes such inputs from a real
// run). Refusals are IoErrors; a checkpoint that loads must pass the reconstruction's
// consistency check and give its models.

#include <string>
#include <string_view>

#include "core/sfm/streaming_reconstructor.h"
#include "core/util/file.h"
#include "core/util/logging.h"
#include "tests/fuzz/fuzz_files.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const bool quiet = [] {
    spdlog::set_level(spdlog::level::off);
    return true;
  }();
  (void)quiet;
  const auto dir = piazza::fuzz::ScratchDir() / "checkpoint";
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir / "features");
  std::string_view rest = piazza::fuzz::AsText(data, size);
  constexpr std::string_view kSeparator = "\n--8<--\n";
  for (int part = 0; !rest.empty() || part == 0; ++part) {
    const size_t end = rest.find(kSeparator);
    const auto path =
        part == 0 ? dir / "state.bin" : dir / "features" / (std::to_string(part) + ".bin");
    piazza::fuzz::WriteInput(path, rest.substr(0, end));
    rest =
        end == std::string_view::npos ? std::string_view() : rest.substr(end + kSeparator.size());
  }
  try {
    const auto reconstructor = piazza::StreamingReconstructor::LoadCheckpoint(dir);
    reconstructor->reconstruction().CheckConsistency();
    for (size_t rank = 0; rank < reconstructor->NumModels(); ++rank) {
      reconstructor->Model(rank).CheckConsistency();
    }
  } catch (const piazza::IoError&) {
  }
  return 0;
}
