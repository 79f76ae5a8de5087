#pragma once
// Reconstructing image folders with the streaming engine, as `piazza reconstruct` and the
// desktop app's File > Reconstruct folder do: each folder is a device (a folder of
// subfolders, as `piazza synth` writes them, is one device per subfolder); frames go in in
// capture order (devices interleaved, each in name order); the largest model is written to
// OUTPUT/sparse (COLMAP binary), models that could not be merged with it to
// OUTPUT/sparse_extra/N, and OUTPUT/report.json holds the counts, the error, the stage
// times, per-frame latency and the frames that failed and why.

#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include "core/features/extraction.h"
#include "core/scene/camera.h"
#include "core/scene/device.h"
#include "core/util/progress.h"

namespace piazza {

struct FolderReconstructionOptions {
  std::vector<std::filesystem::path> images;  // Folders, one device each (see above).
  std::vector<std::string> devices;           // Names for the folders (default: folder name).
  std::filesystem::path output;
  CameraModelId camera_model = CameraModelId::kRadial;
  CalibrationPolicy calibration = CalibrationPolicy::kPerDeviceSession;
  double focal_px = 0.0;  // A focal length prior for every frame (0: none).
  int max_image_size = 1600;
  int max_features = 0;  // 0: FeatureOptions' budgets; else this budget for every image.
  bool guard_repeated_structure = false;  // MapperOptions::guard_repeated_structure.
  FeatureType features = FeatureType::kSift;
  bool force = false;  // Overwrite OUTPUT/sparse.
};

// One frame done, for progress lines.
struct FolderFrame {
  size_t index = 0, total = 0;  // 1-based index among all frames.
  std::string name;
  bool unreadable = false;  // The image did not decode: skipped, the rest is not set.
  std::string status;       // The engine's (FrameResult::Describe), or "unreadable image, skipped".
  size_t num_features = 0, num_pairs = 0;
  double seconds = 0.0;
  size_t model_images = 0, model_points = 0;
};

struct FolderReconstructionSummary {
  size_t images_total = 0, images_registered = 0, points = 0;
  double mean_reprojection_error_px = 0.0;
  double seconds = 0.0;
  std::filesystem::path model_dir;  // OUTPUT/sparse
  std::filesystem::path report;     // OUTPUT/report.json
  // The folder image names are relative to, when every source shares one (else empty).
  std::filesystem::path images_root;
};

// True for the image extensions read (.jpg, .jpeg, .png, .tif, .tiff, .ppm, .pgm, .bmp).
bool IsImageFile(const std::filesystem::path& path);

// Runs the reconstruction; `on_frame` is called after each frame. Throws IoError for a
// missing folder, a folder without images or an existing model without `force`, Cancelled
// when the progress is cancelled (between frames; nothing is written then).
FolderReconstructionSummary ReconstructFolders(
    const FolderReconstructionOptions& options,
    const std::function<void(const FolderFrame&)>& on_frame = {}, const Progress& progress = {});

}  // namespace piazza
