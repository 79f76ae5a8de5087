#pragma once
// COLMAP sparse models: cameras, images and points3D as text (.txt) or binary (.bin), in
// the layouts of COLMAP 3.8 (readable by `colmap model_analyzer` and `model_converter`).
// COLMAP files hold registered images only. Piazza's provenance (devices, and each
// image's device, session and capture time) goes into a sidecar `provenance.json` beside
// them, which COLMAP ignores.
//
// Readers throw IoError naming the file and the problem for a missing, malformed or
// truncated file; they never crash. Writers write each file atomically.

#include <filesystem>
#include <optional>

#include "core/scene/reconstruction.h"

namespace piazza {

enum class ModelFormat { kText, kBinary };

// Binary when cameras.bin, images.bin and points3D.bin exist; text when the .txt files do;
// nullopt otherwise.
std::optional<ModelFormat> DetectModelFormat(const std::filesystem::path& dir);

// Reads a model in either format (binary preferred when both are present), plus the
// provenance sidecar when present. Throws IoError when `dir` holds no model.
Reconstruction ReadColmapModel(const std::filesystem::path& dir);
Reconstruction ReadColmapModel(const std::filesystem::path& dir, ModelFormat format);

// Writes registered images, their cameras and all points; creates `dir` if needed. Writes
// the provenance sidecar when the model has devices or image provenance.
void WriteColmapModel(const Reconstruction& reconstruction, const std::filesystem::path& dir,
                      ModelFormat format);

}  // namespace piazza
