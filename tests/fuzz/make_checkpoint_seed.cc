// Writes a seed for fuzz_checkpoint: a real checkpoint of the streaming engine after a few
// synthetic frames (ORB features, few of them, so the seed stays small), as one input in the
// target's layout (state.bin, then each features file after "\n--8<--\n"). Usage:
// make_checkpoint_seed OUTPUT [orb|sift]

#include <cstdio>
#include <string>

#include "core/sfm/streaming_reconstructor.h"
#include "core/synthetic/dataset.h"
#include "core/util/file.h"

int main(int argc, char** argv) {
  const std::string type = argc == 3 ? argv[2] : "orb";
  if (argc < 2 || argc > 3 || (type != "orb" && type != "sift")) {
    std::fprintf(stderr, "usage: make_checkpoint_seed OUTPUT [orb|sift]\n");
    return 2;
  }
  using namespace piazza;
  synthetic::SyntheticOptions options;
  options.phones.num_phones = 1;
  options.preset = "object";
  options.phones.frames_per_phone = 5;
  options.phones.arc_degrees = 40;
  const synthetic::SyntheticDataset dataset = synthetic::MakeSyntheticDataset(options);
  const synthetic::Renderer renderer(dataset.scene);
  StreamingOptions streaming;
  // ORB: 32 bytes a descriptor; SIFT: 256 (16-bit floats), so fewer of them.
  streaming.features.type = type == "orb" ? FeatureType::kOrb : FeatureType::kSift;
  streaming.features.max_num_features = type == "orb" ? 400 : 100;
  StreamingReconstructor reconstructor(streaming);
  const auto& phone = dataset.phones[0];
  for (size_t i = 0; i < phone.cams_from_world.size(); ++i) {
    FrameInput frame;
    frame.name = "frame" + std::to_string(i);
    frame.image = renderer.Render(phone.camera, phone.cams_from_world[i]).image;
    frame.capture_time = 0.5 * static_cast<double>(i);
    frame.focal_px = phone.camera.params[0];
    reconstructor.AddFrame(frame);
  }
  reconstructor.Finish();
  const std::filesystem::path dir = std::filesystem::temp_directory_path() / "piazza_seed_ckpt";
  std::filesystem::remove_all(dir);
  reconstructor.SaveCheckpoint(dir);
  std::string seed = ReadFileToString(dir / "state.bin");
  for (size_t id = 1; std::filesystem::exists(dir / "features" / (std::to_string(id) + ".bin"));
       ++id) {
    seed += "\n--8<--\n" + ReadFileToString(dir / "features" / (std::to_string(id) + ".bin"));
  }
  WriteFileAtomic(argv[1], seed);
  std::printf("%zu bytes, %zu images, %zu points\n", seed.size(),
              reconstructor.reconstruction().Images().size(),
              reconstructor.reconstruction().Points3D().size());
  std::filesystem::remove_all(dir);
  return 0;
}
