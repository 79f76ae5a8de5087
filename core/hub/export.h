#pragma once
// Exports of a job's model: COLMAP text or binary, or the sparse cloud as PLY (colour, track
// length, reprojection error and the number of observing devices per point).

#include <filesystem>
#include <string>

#include "core/scene/point_cloud.h"
#include "core/scene/reconstruction.h"

namespace piazza::hub {

enum class ExportFormat { kColmapText, kColmapBinary, kPly };
// "colmap-txt", "colmap-bin" or "ply"; throws HubError(kBadRequest) otherwise.
ExportFormat ExportFormatFromName(const std::string& name);

// The model's points with colours and per-point fields.
PointCloud SparseCloud(const Reconstruction& model);
// COLMAP formats write a folder at `path`; PLY writes a file.
void ExportModel(const Reconstruction& model, ExportFormat format,
                 const std::filesystem::path& path);

}  // namespace piazza::hub
